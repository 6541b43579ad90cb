"""The patient reference frame as a CT shows it, for test CTs and the demo phantom.

The frame (DESIGN.md "The built-in demo"): four 11.5 mm spheres on a star, on a pin into the
iliac crest. In the paper's lab the tracked spheres are retro-reflective plastic, which a CT
barely shows; for the CT scan CT-visible spheres of the same size sit on the same posts
(as navigation vendors supply). Chosen here, from published CT numbers: spheres of a
radio-opaque ceramic-filled polymer at +2500 HU; the star and posts PEEK / carbon fibre at
+300 HU (radiolucent: below the detection threshold); the pin a 5 mm titanium Schanz pin at
+3000 HU (a 12-bit CT's ceiling is 3071).

``PATIENT_MARKER`` is the geometry in the marker frame P (MARKER.json's format): planar and
asymmetric (pairwise distances 50-88 mm, every one different by >= 4.9 mm), P's origin at
sphere 0 and its x axis the star's normal (toward the tracker). :func:`add_reference_frame`
draws it, partial-volume correct (supersampled), into a copy of a Volume at any pose
``T_Pre_P``; :func:`default_frame_pose` puts it above the left iliac crest (the tests' and
the bench's CTs; the built-in phantom carries it at ``engine.ct.phantom.REFERENCE_FRAME_POSE``,
placed out of the way of its standard views). Any thread.
"""

from __future__ import annotations

import numpy as np

from engine.geometry import RigidTransform

PATIENT_MARKER = {"spheres_mm": [[0.0, 0.0, 0.0], [0.0, 41.0, 28.6], [0.0, 88.0, 0.0], [0.0, 40.5, -44.3]],
                  "sphere_diameter_mm": 11.5}
SPHERE_HU = 2500.0
POST_HU = 300.0
PIN_HU = 3000.0
POST_DIAMETER_MM = 4.0
PIN_DIAMETER_MM = 5.0
PIN_LENGTH_MM = 125.0


def default_frame_pose() -> RigidTransform:
    """A ``T_Pre_P`` above the left iliac crest (test and bench CTs): the star 135 mm posterior
    (prone: up, toward the tracker), facing posterior, spheres spread left-right; the pin runs
    anterior from the star's hub toward (63, 10, 72) LPS."""
    R = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # P's x, y, z in LPS
    return RigidTransform.from_rt(R, [21.0, 135.0, 68.0])


def _paint(hu, affine_inv, affine, lo_mm, hi_mm, inside, value: float, ss: int) -> None:
    """Blend ``value`` into ``hu`` by the fraction of ``ss``^3 sub-voxel samples for which
    ``inside(points (..., 3) LPS)`` holds, in the voxels of the LPS box [lo, hi]."""
    corners = np.array([[x, y, z] for x in (lo_mm[0], hi_mm[0]) for y in (lo_mm[1], hi_mm[1])
                        for z in (lo_mm[2], hi_mm[2])])
    ijk = corners @ affine_inv[:3, :3].T + affine_inv[:3, 3]
    lo = np.maximum(np.floor(ijk.min(axis=0)).astype(int) - 1, 0)
    hi = np.minimum(np.ceil(ijk.max(axis=0)).astype(int) + 2, hu.shape)
    if np.any(hi <= lo):
        return
    grids = np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij")
    base = np.stack(grids, axis=-1).astype(np.float64)
    off = (np.arange(ss) + 0.5) / ss - 0.5
    frac = np.zeros(base.shape[:3])
    for dx in off:
        for dy in off:
            for dz in off:
                p = (base + [dx, dy, dz]) @ affine[:3, :3].T + affine[:3, 3]
                frac += inside(p)
    frac /= ss ** 3
    sub = tuple(slice(a, b) for a, b in zip(lo, hi))
    blend = hu[sub] * (1.0 - frac) + value * frac
    if np.issubdtype(hu.dtype, np.integer):          # painted in place: no float copy of the CT
        info = np.iinfo(hu.dtype)
        blend = np.clip(np.rint(blend), info.min, info.max)
    hu[sub] = blend


def _ball(c, r):
    return lambda p: np.sum((p - c) ** 2, axis=-1) <= r * r


def _rod(a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    L2 = float(d @ d)

    def inside(p):
        t = np.clip(((p - a) @ d) / L2, 0.0, 1.0)
        q = a + t[..., None] * d
        within = ((p - a) @ d >= 0) & ((p - a) @ d <= L2)
        return within & (np.sum((p - q) ** 2, axis=-1) <= r * r)
    return inside


def _box(points, margin):
    p = np.atleast_2d(points)
    return p.min(axis=0) - margin, p.max(axis=0) + margin


def add_reference_frame(volume, T_Pre_P: RigidTransform, marker: dict = PATIENT_MARKER, *,
                        sphere_hu: float = SPHERE_HU, posts: bool = True, pin: bool = True,
                        pin_length_mm: float = PIN_LENGTH_MM, supersample: int = 3):
    """A copy of ``volume`` (engine.ct.Volume) with the frame drawn at ``T_Pre_P`` (an int16
    CT stays int16: painted in its own dtype). The pin runs from the hub ``pin_length_mm``
    against the star's normal. Raises ValueError when a sphere falls outside the grid."""
    from engine.ct.volume import Volume

    sph = T_Pre_P @ np.asarray(marker["spheres_mm"], dtype=np.float64)
    r = float(marker["sphere_diameter_mm"]) / 2.0
    aff = np.asarray(volume.affine)
    inv = np.linalg.inv(aff)
    ijk = sph @ inv[:3, :3].T + inv[:3, 3]
    margin = r / volume.spacing
    if np.any(ijk - margin < -0.5) or np.any(ijk + margin > np.array(volume.shape) - 0.5):
        raise ValueError("the reference frame's spheres do not all lie inside the CT's grid")
    src = np.asarray(volume.hu)
    hu = src.copy() if np.issubdtype(src.dtype, np.integer) else src.astype(np.float32)
    hub = sph.mean(axis=0)
    normal = T_Pre_P.apply_vector([1.0, 0.0, 0.0])
    if pin:
        a, b = hub - 5.0 * normal, hub - float(pin_length_mm) * normal
        _paint(hu, inv, aff, *_box([a, b], PIN_DIAMETER_MM), _rod(a, b, PIN_DIAMETER_MM / 2), PIN_HU, supersample)
    if posts:
        for c in sph:
            a, b = hub, c - (r - 0.5) * (c - hub) / np.linalg.norm(c - hub)
            _paint(hu, inv, aff, *_box([a, b], POST_DIAMETER_MM), _rod(a, b, POST_DIAMETER_MM / 2),
                   POST_HU, supersample)
    for c in sph:
        _paint(hu, inv, aff, *_box(c, r + 1.0), _ball(c, r), sphere_hu, supersample)
    return Volume(hu, aff, dict(volume.meta, reference_frame=True))
