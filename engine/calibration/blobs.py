"""Sphere shadows in an X-ray: the circular field of view, round blobs, sub-pixel centres.

Input: a detector-frame image, 8 or 16 bit (or float), either polarity (the shadows darker or
brighter than their surroundings; ``polarity="auto"`` picks the one with round blobs). The
background (a heel-effect gradient, a base plate) may vary across the image as long as it is
smooth over a few shadow diameters.

Found with OpenCV: a difference of Gaussians over the FOV only (normalised convolution, so
its edge makes no ridge; a band-pass matched to the expected shadow size, searched per octave
of the expected range and then again at the size seen, blind to smooth backgrounds); its
local maxima above ``min_snr`` times its noise are candidates (two touching shadows are two
maxima), each measured at 40 % of its peak. A candidate is a sphere shadow when its size is in
range and it is round (axis ratio, fill); one touching the FOV edge with a sphere's contrast
is "cut". Centres are the intensity-weighted centroid above a plane fitted to the ring around
it (sub-pixel). The attenuation centroid of a ball's shadow is not exactly the projection of
its centre: the difference is radial, ~(r/z)^2 of the distance from the principal point, and
the calibration absorbs it as ~0.07 mm of source depth (``bench/calibration_bench.py``).
Pixels (u, v) = (column, row). Any thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EDGE_PX = 3.0            # a shadow within this of the FOV edge is "cut"
MIN_ROUNDNESS = 0.75     # minor / major axis of the component's equivalent ellipse
MIN_FILL = 0.8           # component area / area of that ellipse


@dataclass(frozen=True)
class Blob:
    """A round shadow: centre (u, v) px, radius px (from its area), peak signal-to-noise."""

    u: float
    v: float
    radius_px: float
    snr: float


@dataclass(frozen=True)
class BlobDetection:
    """What :func:`find_sphere_shadows` saw. ``blobs``: complete round shadows (strongest
    first); ``cut``: (u, v) of shadows touching the FOV edge; ``rejected``: one line per
    sphere-sized component that was not round; ``fov``: (cx, cy, r) px or None (whole
    image); ``polarity``: "dark" (shadows darker) or "bright"."""

    blobs: tuple[Blob, ...]
    cut: tuple[tuple[float, float], ...]
    rejected: tuple[str, ...]
    fov: tuple[float, float, float] | None
    polarity: str
    noise: float

    @property
    def uv(self) -> np.ndarray:
        return np.array([[b.u, b.v] for b in self.blobs], dtype=np.float64).reshape(-1, 2)


def to_float_image(image) -> np.ndarray:
    """A 2D float32 copy of an 8/16-bit or float image (colour is averaged to grey)."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].mean(axis=2)
    if a.ndim != 2 or min(a.shape) < 8:
        raise ValueError(f"expected a 2D image of at least 8x8 pixels, got shape {a.shape}")
    out = a.astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise ValueError("image contains NaN or infinity")
    return out


def detect_fov(img: np.ndarray) -> tuple[float, float, float] | None:
    """The circular field of view (cx, cy, r) px, where the image outside it is one constant
    value (what C-arms and our shots store); None when the corners are not constant."""
    import cv2
    from scipy import ndimage as ndi

    h, w = img.shape
    corners = np.concatenate([img[:3, :3].ravel(), img[:3, -3:].ravel(),
                              img[-3:, :3].ravel(), img[-3:, -3:].ravel()])
    if np.ptp(corners) > 1e-6 * max(1.0, float(np.abs(img).max())):
        return None
    outside = np.abs(img - corners[0]) <= 1e-6 * max(1.0, abs(float(corners[0])))
    inside = ndi.binary_fill_holes(ndi.binary_opening(~outside, iterations=2))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inside.astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    inside = labels == big
    if not 0.2 * h * w < inside.sum() < 0.98 * h * w:
        return None                                      # no mask, or only blobs differ
    edge = inside & ~ndi.binary_erosion(inside)
    vv, uu = np.nonzero(edge)
    keep = (uu > 0) & (uu < w - 1) & (vv > 0) & (vv < h - 1)   # not where the image clips it
    if keep.sum() < 20:
        return None
    uu, vv = uu[keep].astype(np.float64), vv[keep].astype(np.float64)
    # algebraic (Kasa) circle fit: u^2 + v^2 + a u + b v + c = 0
    A = np.column_stack([uu, vv, np.ones_like(uu)])
    a, b, c = np.linalg.lstsq(A, -(uu ** 2 + vv ** 2), rcond=None)[0]
    cx, cy = -a / 2, -b / 2
    r = float(np.sqrt(max(cx * cx + cy * cy - c, 0.0))) + 0.5   # edge pixel centres lie inside
    return float(cx), float(cy), r


def _inside(shape, fov, shrink: float = 0.0) -> np.ndarray:
    h, w = shape
    if fov is None and shrink <= 0:
        return np.ones(shape, bool)
    if fov is None:
        m = np.zeros(shape, bool)
        s = int(np.ceil(shrink))
        m[s:h - s, s:w - s] = True
        return m
    v, u = np.ogrid[:h, :w]
    r = fov[2] - shrink
    return (u - fov[0]) ** 2 + (v - fov[1]) ** 2 <= r * r


def _filled(img: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """The image with everything outside ``inside`` replaced by the nearest inside value, so
    filters see no step at the FOV edge."""
    from scipy import ndimage as ndi

    _, idx = ndi.distance_transform_edt(~inside, return_indices=True)
    return img[idx[0], idx[1]]


def _centroid(fg: np.ndarray, u: float, v: float, R: float, others) -> tuple[float, float]:
    """Intensity-weighted centroid in a disc of 1.25 R above a plane fitted to the ring
    1.5-2 R around it (what a gradient leaves would pull the centroid), iterated. Pixels
    within 1.1 radii of ``others`` (other shadows' (u, v, R)) are left out of both."""
    h, w = fg.shape
    for _ in range(5):
        r_out = 2.0 * R
        u0, u1 = max(0, int(u - r_out)), min(w, int(u + r_out) + 2)
        v0, v1 = max(0, int(v - r_out)), min(h, int(v + r_out) + 2)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        d2 = (uu - u) ** 2 + (vv - v) ** 2
        patch = fg[v0:v1, u0:u1].astype(np.float64)
        free = np.ones(patch.shape, bool)
        for ou, ov, oR in others:
            free &= (uu - ou) ** 2 + (vv - ov) ** 2 > (1.1 * oR) ** 2
        ring = (d2 >= (1.5 * R) ** 2) & (d2 <= r_out ** 2) & free
        disc = (d2 <= (1.25 * R) ** 2) & free
        plane = np.zeros(int(disc.sum()))
        if ring.sum() > 10:
            A = np.column_stack([uu[ring] - u, vv[ring] - v, np.ones(int(ring.sum()))])
            coef = np.linalg.lstsq(A, patch[ring], rcond=None)[0]
            plane = coef[0] * (uu[disc] - u) + coef[1] * (vv[disc] - v) + coef[2]
        wgt = patch[disc] - plane
        tot = float(wgt.sum())
        if tot <= 0:
            break
        nu, nv = float((uu[disc] * wgt).sum() / tot), float((vv[disc] * wgt).sum() / tot)
        done = abs(nu - u) + abs(nv - v) < 1e-4
        u, v = nu, nv
        if done:
            break
    return u, v


def _core(dog, pu: int, pv: int, r_hi: float):
    """The connected region >= 40 % of the local maximum (pu, pv) of ``dog`` around it:
    (mask, (x0, y0) of the mask's window, peak)."""
    from scipy import ndimage as ndi

    h, w = dog.shape
    peak = float(dog[pv, pu])
    pad = int(np.ceil(2.0 * r_hi))
    x0, y0 = max(0, pu - pad), max(0, pv - pad)
    win = dog[y0:min(h, pv + pad + 1), x0:min(w, pu + pad + 1)]
    lab, _ = ndi.label(win >= 0.4 * peak)
    return lab == lab[pv - y0, pu - x0], (x0, y0), peak


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur; wide ones on a downsampled copy (the result is smooth anyway)."""
    import cv2

    k = int(sigma // 4)
    if k < 2:
        return cv2.GaussianBlur(a, (0, 0), sigmaX=sigma)
    h, w = a.shape
    small = cv2.resize(a, (max(4, w // k), max(4, h // k)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=sigma / k)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _dog(img: np.ndarray, inside: np.ndarray, r_lo: float, r_hi: float) -> np.ndarray:
    """Difference of Gaussians tuned to shadows of radius r_lo..r_hi, by normalised
    convolution over the FOV only (its edge makes no ridge); 0 outside."""
    s1 = max(0.7, 0.2 * r_lo)
    s2 = max(3.0 * s1, 1.5 * r_hi)
    m = inside.astype(np.float32)
    fm = np.where(inside, img, 0.0).astype(np.float32)
    dog = [_blur(fm, s) / np.maximum(_blur(m, s), 1e-6) for s in (s1, s2)]
    return np.where(inside, dog[0] - dog[1], 0.0).astype(np.float32)


def _shadows(fg, dog, inside, edge_ring, r_lo, r_hi, min_snr):
    """Round shadows of one polarity (``fg`` = the image signed so shadows are positive,
    ``dog`` its band-pass): (blobs, cut, rejected, score, noise). Candidates are the local
    maxima of ``dog`` above ``min_snr`` times its noise (two touching shadows are two maxima)."""
    import cv2

    vals = dog[inside]
    sample = vals[::7]                                   # a sample is enough for the MAD
    # floor: a noise-free image (synthetic) still gets a threshold at a few % of the peak
    noise = max(float(1.4826 * np.median(np.abs(sample - np.median(sample)))), 0.01 * float(vals.max()), 1e-9)
    size = 2 * int(max(1.0, 0.6 * r_lo)) + 1
    local_max = cv2.dilate(dog, np.ones((size, size), np.uint8))
    peaks = (dog >= local_max) & (dog > min_snr * noise) & inside
    cand, cut, rejected, cores = [], [], [], []
    for pv, pu in sorted(zip(*np.nonzero(peaks)), key=lambda p: -dog[p]):
        if any(c[pv - y0, pu - x0] for c, (x0, y0) in cores
               if 0 <= pv - y0 < c.shape[0] and 0 <= pu - x0 < c.shape[1]):
            continue                                     # a ripple on a shadow already taken
        core, (x0, y0), peak = _core(dog, int(pu), int(pv), r_hi)
        cores.append((core, (x0, y0)))
        vv, uu = np.nonzero(core)
        area = float(len(uu))
        if area < np.pi * (0.4 * r_lo) ** 2:
            continue                                     # a noise speckle
        R = np.sqrt(area / np.pi) / 0.9                  # a ball's 40 % level lies near 0.9 R
        uu, vv = uu + x0, vv + y0
        cu, cv = float(uu.mean()), float(vv.mean())
        where = f"({cu:.0f}, {cv:.0f})"
        if edge_ring[vv, uu].any():
            if R <= 1.5 * r_hi:
                cut.append((cu, cv, peak))
            continue
        if not (0.6 * r_lo <= R <= 1.5 * r_hi):
            if 1.5 * r_hi < R < 4 * r_hi:
                rejected.append(f"shadow at {where} too large for a sphere "
                                f"(radius {R:.0f} px, expected {r_lo:.0f}-{r_hi:.0f})")
            continue
        ev = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(np.vstack([uu, vv]).astype(float))), 1e-12))
        roundness = float(ev[0] / ev[1])
        fill = area / (np.pi * 4.0 * ev[0] * ev[1])      # a uniform ellipse's semi-axes: 2 sqrt(eig)
        if roundness < MIN_ROUNDNESS or fill < MIN_FILL:
            rejected.append(f"shadow at {where} is not round (axis ratio {roundness:.2f}, fill "
                            f"{fill:.2f}): two shadows overlapping?")
            continue
        cand.append(Blob(cu, cv, float(R), peak / noise))
    blobs = sorted(cand, key=lambda b: -b.snr)
    if blobs:    # a cut shadow has a sphere's contrast, not a dark corner's or a ripple's
        typical = float(np.median([b.snr for b in blobs])) * noise
        cut = [c for c in cut if c[2] >= 0.5 * typical]
    cut = [(u, v) for u, v, _ in cut]
    score = sum(b.snr for b in blobs) + min_snr * len(cut)
    return tuple(blobs), tuple(cut), tuple(rejected), score, noise


def find_sphere_shadows(image, radius_px: tuple[float, float], *, fov="auto",
                        polarity: str = "auto", min_snr: float = 6.0) -> BlobDetection:
    """Find the round shadows of radius within ``radius_px`` = (lo, hi) pixels.

    ``fov``: "auto" (:func:`detect_fov`), None (the whole image) or (cx, cy, r) px;
    ``polarity``: "auto", "dark" or "bright". Raises ValueError for a malformed image.
    """
    if polarity not in ("auto", "dark", "bright"):
        raise ValueError(f"polarity must be 'auto', 'dark' or 'bright', not {polarity!r}")
    img = to_float_image(image)
    r_lo, r_hi = float(max(2.0, min(radius_px))), float(max(2.0, max(radius_px)))
    circle = detect_fov(img) if fov == "auto" else (None if fov is None else tuple(map(float, fov)))
    inside = _inside(img.shape, circle, shrink=1.0)
    edge_ring = inside & ~_inside(img.shape, circle, shrink=1.0 + EDGE_PX)
    filled = _filled(img, inside)
    # the band-pass is tuned to a size: search octaves of the expected range, then once more
    # around the shadows actually seen
    bands, lo = [], r_lo
    while True:
        bands.append((lo, min(r_hi, 2.0 * lo)))
        if 2.0 * lo >= r_hi:
            break
        lo *= 2.0
    pol, res = max((_best_polarity(filled, inside, edge_ring, a, b, min_snr, polarity) for a, b in bands),
                   key=lambda pr: pr[1][3])
    if res[0]:
        r = float(np.median([b.radius_px for b in res[0]]))
        lo, hi = max(r_lo, 0.75 * r), min(r_hi, 1.33 * r)
        if hi > lo:
            pol, res = _best_polarity(filled, inside, edge_ring, lo, hi, min_snr, pol)
    blobs, cut, rejected, _, noise = res
    fg = -filled if pol == "dark" else filled
    refined = []
    for b in blobs:
        others = [(o.u, o.v, o.radius_px) for o in blobs if o is not b
                  and np.hypot(o.u - b.u, o.v - b.v) < 2.0 * b.radius_px + 1.1 * o.radius_px]
        u, v = _centroid(fg, b.u, b.v, b.radius_px, others)
        refined.append(Blob(u, v, b.radius_px, b.snr))
    return BlobDetection(tuple(refined), cut, rejected, circle, pol, noise)


def _best_polarity(filled, inside, edge_ring, r_lo, r_hi, min_snr, polarity):
    """(polarity, _shadows result) of the polarity whose round shadows are stronger."""
    dog = _dog(filled, inside, r_lo, r_hi)
    best = None
    for pol in (("dark", "bright") if polarity == "auto" else (polarity,)):
        sign = -1.0 if pol == "dark" else 1.0
        res = _shadows((sign * filled).astype(np.float32), sign * dog, inside, edge_ring,
                       r_lo, r_hi, min_snr)
        if best is None or res[3] > best[1][3]:
            best = (pol, res)
    return best
