"""The X-ray source interface: :class:`XRayImage` in the detector frame, :class:`XRaySource`.

Every source (simulated C-arm, DICOM file/folder, frame grabber, OpenIGTLink IMAGE) delivers
``XRayImage``s through a non-blocking ``poll()``; the simulated C-arm also fires on request
(``shoot()``). Before anything else each source applies its configured ``image_to_detector``
step (DESIGN.md "X-ray images into the detector frame"), and the image's ``K`` follows
that step (:func:`into_detector`), so geometry downstream never sees display orientation.

Conventions of ``XRayImage.image``: (H, W), float32 or uint16, pixel (u, v) = (column, row)
as seen from the source; **larger values mean more attenuation** (bone bright: raw
−ln(I/I0), or a MONOCHROME2 radiograph). The simulated C-arm and the frame grabber set the
pixels outside the detector's circular field of view to 0 (``meta["fov_circle_px"]``);
DICOM and IGTL images come as the device made them. ``t_exposure``: the exposure, seconds on
the console's clock — the one every tracking sample is on (DESIGN.md "Time"); each source
maps its own timing onto it (a DICOM file: first sight minus ``xray.latency_s``).

Threads: ``start``/``stop``/``poll``/``shoot`` belong to one owner (the procedure thread);
sources with a reader thread hand images over through a lock; ``stats()`` from any thread.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from engine.config import CArmModel, ImageTransform
from engine.imagetransform import apply_to_image, apply_to_points

log = logging.getLogger(__name__)

_LOG_EVERY_S = 5.0


class XRaySourceError(RuntimeError):
    """A source that cannot run (bad device, missing folder, not started): ``source``, ``reason``."""

    def __init__(self, source: str, reason: str):
        self.source, self.reason = source, reason
        super().__init__(f"X-ray source {source}: {reason}")


class XRayImportError(ValueError):
    """One input (file, message) that is not a usable X-ray: ``what`` and a one-line ``reason``.

    ``what`` may be a file path: show it to the operator, never log it (exporters put
    patient names in file names); logs use :func:`anonymous_name`.
    """

    def __init__(self, what, reason: str):
        self.what, self.reason = str(what), reason
        super().__init__(f"{self.what}: {reason}")


def anonymous_name(name: str) -> str:
    """A stable short tag for a file name, for logs (``file-3f2a9c1b``)."""
    return "file-" + hashlib.sha256(str(name).encode("utf-8", "replace")).hexdigest()[:8]


@dataclass(frozen=True, eq=False)
class XRayImage:
    """One X-ray in the detector frame (immutable; the arrays are read-only).

    ``K``: 3x3 intrinsics for this image's size (pixels). ``exposure_s``: the exposure's
    duration (counted into fluoroscopy time). ``source``: "sim", "dicom", "grabber", "igtl".
    ``meta``: facts from the source (DICOM geometry tags, the FOV circle ``fov_circle_px``,
    ``warnings``: list of one-line strings); ``meta["patient"]`` (a redacted-repr dict) only
    where the input carried patient identity — never log it.
    """

    image: np.ndarray
    K: np.ndarray
    t_exposure: float
    exposure_s: float
    source: str
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        img = np.asarray(self.image)
        if img.ndim != 2 or min(img.shape) < 1:
            raise ValueError(f"XRayImage: image must be a non-empty 2D array, got shape {img.shape}")
        if img.dtype not in (np.float32, np.uint16):
            raise ValueError(f"XRayImage: image must be float32 or uint16, got {img.dtype}")
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError("XRayImage: K must be a finite 3x3 matrix")
        img = np.array(img, order="C")          # our own copy: nobody else can change it
        img.setflags(write=False)
        K.setflags(write=False)
        meta = dict(self.meta)
        meta["warnings"] = list(meta.get("warnings", []))
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "meta", meta)

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def warnings(self) -> list[str]:
        return self.meta["warnings"]


@dataclass(frozen=True)
class XRayStats:
    """Counters: images delivered, inputs rejected (bad files / messages), the last reason."""

    images: int = 0
    rejected: int = 0
    last_error: str = ""


# -- geometry helpers ------------------------------------------------------------------

def detector_K(carm: CArmModel, base_shape: tuple[int, int], tf: ImageTransform,
               pixel_mm: float | None = None, centre=None, K_base=None) -> np.ndarray:
    """Intrinsics of an image of ``base_shape`` (H, W) after ``tf``.

    ``K_base``: the base image's own intrinsics (a DICOM file's tags). Without it the base
    image (as the source delivers it, before ``image_to_detector``) spans the detector's
    width: its pixel is ``detector_mm / W`` and its principal point the image centre —
    unless the C-arm's calibration measured ``K_detector`` (``calibrate-carm --refine-k``),
    which then wins; ``pixel_mm`` / ``centre`` (u, v) override both (a grabbed screen,
    scaled by its FOV circle). The crop/flip/rotation move the principal point (a 90° turn
    swaps the focal lengths), the scale multiplies them.
    """
    h, w = base_shape[:2]
    if K_base is not None:
        Kb = np.asarray(K_base, dtype=np.float64)
        fu, fv, c0 = Kb[0, 0], Kb[1, 1], [Kb[0, 2], Kb[1, 2]]
    elif carm.K_detector is not None and pixel_mm is None and centre is None:
        Kc = carm.K(w)                     # a calibrated K wins
        fu, fv, c0 = Kc[0, 0], Kc[1, 1], [Kc[0, 2], Kc[1, 2] + (h - w) / 2.0]
    else:
        px = carm.detector_mm / w if pixel_mm is None else float(pixel_mm)
        c0 = [(w - 1) / 2.0, (h - 1) / 2.0] if centre is None else list(centre)
        fu = fv = carm.sdd_mm / px
    if tf.rotate_deg in (90, 270):
        fu, fv = fv, fu
    c = apply_to_points([c0], tf, (h, w))[0]
    return np.array([[fu * tf.scale, 0.0, c[0]], [0.0, fv * tf.scale, c[1]], [0.0, 0.0, 1.0]])


def into_detector(img: np.ndarray, tf: ImageTransform, carm: CArmModel,
                  fov_circle: tuple[float, float, float] | None = None, pixel_mm: float | None = None,
                  centre=None, K_base=None):
    """Apply the ``image_to_detector`` step: ``(image, K, fov_circle)`` in the detector frame.

    ``fov_circle`` (cx, cy, r) in base-image pixels is carried along (None stays None);
    ``pixel_mm`` / ``centre`` / ``K_base`` as for :func:`detector_K`.
    """
    out = apply_to_image(img, tf)
    K = detector_K(carm, img.shape, tf, pixel_mm, centre, K_base)
    circle = None
    if fov_circle is not None:
        c = apply_to_points([fov_circle[:2]], tf, img.shape[:2])[0]
        circle = (float(c[0]), float(c[1]), float(fov_circle[2]) * tf.scale)
    return out, K, circle


def default_fov_circle(carm: CArmModel, shape: tuple[int, int]) -> tuple[float, float, float]:
    """The detector's field of view (``fov_diameter_mm``) on an image spanning the detector."""
    h, w = shape[:2]
    r = carm.fov_diameter_mm / 2.0 / (carm.detector_mm / w)
    return (w - 1) / 2.0, (h - 1) / 2.0, r


def fov_mask(shape: tuple[int, int], circle: tuple[float, float, float]) -> np.ndarray:
    """Boolean (H, W): True inside the circle (cx, cy, r) — pixel centres, in pixels."""
    h, w = shape[:2]
    cx, cy, r = circle
    v, u = np.ogrid[:h, :w]
    return (u - cx) ** 2 + (v - cy) ** 2 <= r * r


def geometry_warnings(carm: CArmModel, sdd_mm, spacing_mm, width_px: int, tol: float) -> list[str]:
    """Warnings where an image's own SDD / pixel spacing disagree with the configured C-arm by
    more than ``tol`` (relative). The expected spacing is that of a ``width_px``-pixel image
    spanning the configured detector (``detector_mm / width_px``: binned exports scale it)."""
    out = []
    if sdd_mm is not None and abs(sdd_mm / carm.sdd_mm - 1.0) > tol:
        out.append(f"source-to-detector distance {sdd_mm:.1f} mm in the image, "
                   f"{carm.sdd_mm:.1f} mm configured ({100 * (sdd_mm / carm.sdd_mm - 1):+.1f} %)")
    expected = carm.detector_mm / width_px
    for s in ([] if spacing_mm is None else list(spacing_mm)):
        if abs(s / expected - 1.0) > tol:
            out.append(f"pixel spacing {s:.4f} mm in the image, {expected:.4f} mm expected for a "
                       f"{width_px}-pixel image of the configured {carm.detector_mm:.1f} mm detector "
                       f"({100 * (s / expected - 1):+.1f} %)")
            break
    return out


# -- the interface ---------------------------------------------------------------------

class XRaySource(ABC):
    """Base of all X-ray sources. Construct, then ``start()``; ``stop()`` when done.

    Subclasses call :meth:`_deliver` (queue an image, count it) and :meth:`_reject` (count a
    bad input and log its reason, rate-limited) so counting and logging are uniform.
    """

    can_shoot = False

    def __init__(self, name: str):
        self.name = name
        self._queue: deque[XRayImage] = deque()
        self._lock = threading.Lock()
        self._images = 0
        self._rejected = 0
        self._last_error = ""
        self._last_log: dict[str, tuple[float, int]] = {}

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    def poll(self) -> list[XRayImage]:
        """Every image delivered since the previous poll, oldest first; never blocks."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def shoot(self, **kwargs) -> XRayImage:
        """Fire an exposure now (only sources with ``can_shoot``)."""
        raise XRaySourceError(self.name, "this source cannot be fired from the console")

    def stats(self) -> XRayStats:
        with self._lock:
            return XRayStats(self._images, self._rejected, self._last_error)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # -- for subclasses --------------------------------------------------------------
    def _deliver(self, img: XRayImage, queue: bool = True) -> XRayImage:
        with self._lock:
            self._images += 1
            n = self._images
            if queue:
                self._queue.append(img)
        for w in img.warnings:
            self._log_limited(w, "%s: image %d: %s", self.name, n, w)
        return img

    def _reject(self, reason: str, tag: str = "") -> None:
        """Count a bad input; ``tag`` (never a file name or patient datum) names it in the log."""
        with self._lock:
            self._rejected += 1
            self._last_error = reason
        self._log_limited(reason, "%s: rejected %s: %s", self.name, tag or "input", reason)

    def _log_limited(self, key: str, fmt: str, *args) -> None:
        # First of a kind at once, then at most one line every few seconds with a count,
        # so a stream of bad messages (or a warning on every streamed image) cannot flood the log.
        key = key.split(" (")[0]
        now = time.monotonic()
        with self._lock:
            last, n = self._last_log.get(key, (-1e18, 0))
            emit = now - last >= _LOG_EVERY_S
            self._last_log[key] = (now, 0) if emit else (last, n + 1)
        if emit:
            log.warning(fmt + (" (%d more like it since)" if n else ""), *args, *((n,) if n else ()))
