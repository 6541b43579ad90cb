"""The simulated C-arm: shots rendered from the *true* source pose, with noise and the round FOV.

On ``shoot()`` the injected renderer draws the X-ray from where the source really is
(``SimOR.true_T_S_Source()``, which differs from the tracked ``T_S_C · T_C_Source`` by the
configured calibration error) relative to where the anatomy really is:
``T_pre_source = inv(T_S_Pre) · true_T_S_Source`` with ``T_S_Pre = T_S_P · T_P_Pre``
(the simulated OR's truth). The image is ``xray.image_px`` square over the whole detector
(``K = cfg.carm.K(image_px)``); pixels outside the detector's circular field of view are
0. Each shot is one exposure of ``xray.exposure_s``.

The device is emulated as mounted the way ``xray.image_to_detector`` undoes: the rendered
detector-frame image is flipped/rotated by that step's inverse ("what the C-arm outputs"),
then, as for every source, the step itself is applied. The config allows no crop or scale
for ``sim``.

Renderer: ``render(T_pre_source, K, width, height, rng, scene) -> (H, W) float`` of
−ln(I/I0) (noise included; ``rng`` seeds it; ``scene`` the instruments in the beam at their
true poses, ``SimOR.instrument_scene()``: the cannula, the K-wire, drilled channels, the
calibration phantom's spheres; without the patient when it is not on the table).
:func:`make_drr_renderer` builds one from an ``engine.drr.Projector`` (polychromatic,
instruments by ``engine.xray.instruments``, quantum noise). Each shot's noise is seeded by
(``seed``, shot number): reproducible. Thread: the owner (the procedure thread) calls ``shoot``.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from engine.config import Config
from engine.geometry import RigidTransform
from engine.xray.source import (XRayImage, XRaySource, XRaySourceError, default_fov_circle,
                                fov_mask, into_detector)

Renderer = Callable[[RigidTransform, np.ndarray, int, int, np.random.Generator], np.ndarray]


def true_T_pre_source(sim_or) -> RigidTransform:
    """The true source pose in the CT frame: ``inv(T_S_P · T_P_Pre) · true_T_S_Source``."""
    T_S_Pre = sim_or.T_S_P() @ sim_or.T_P_Pre_true
    return T_S_Pre.inverse() @ sim_or.true_T_S_Source()


def make_drr_renderer(projector, photons_per_pixel: float, electronic_sigma: float = 3.0) -> Renderer:
    """A renderer on an ``engine.drr.Projector``: its polychromatic mode with the scene's
    instruments, plus Poisson quantum noise at ``photons_per_pixel`` and Gaussian read
    noise (``engine.drr.noise``)."""
    from engine.drr import NoiseSettings, View, add_noise
    from engine.xray.instruments import add_instruments

    noise = NoiseSettings(photons_per_pixel=photons_per_pixel, electronic_sigma=electronic_sigma)

    def render(T_pre_source: RigidTransform, K, width: int, height: int,
               rng: np.random.Generator, scene=None) -> np.ndarray:
        if scene is not None and not scene.patient:     # the table cleared: instruments in air
            raw, paths = np.zeros((height, width), np.float32), np.zeros((2, height, width), np.float32)
        else:
            img = projector.render(View.create(K, width, height, T_pre_source), mode="poly")
            raw, paths = img.raw, img.paths_g_cm2
        if scene is not None and not scene.empty:
            raw = add_instruments(raw, paths, T_pre_source, K, scene, projector.poly,
                                  projector.volume, projector.materials)
        return add_noise(raw, noise, rng)

    return render


def _device_output(img: np.ndarray, tf) -> np.ndarray:
    """The inverse of ``apply_to_image``'s flips-then-rotation: what a C-arm mounted that way shows."""
    a = np.rot90(img, k=-(tf.rotate_deg // 90)) if tf.rotate_deg else img
    if tf.flip_vertical:
        a = a[::-1, :]
    if tf.flip_horizontal:
        a = a[:, ::-1]
    return np.ascontiguousarray(a)


class SimCArm(XRaySource):
    """Fires on request; every shot is also queued for ``poll()``."""

    can_shoot = True

    def __init__(self, cfg: Config, sim_or, render: Renderer,
                 clock: Callable[[], float] | None = None, seed: int | None = None):
        super().__init__("sim")
        tf = cfg.xray.image_to_detector
        if tf.crop is not None or tf.scale != 1.0:
            raise XRaySourceError("sim", "image_to_detector: only flips and rotations are simulated")
        self.cfg = cfg
        self.sim_or = sim_or
        self.render = render
        self.clock = clock or getattr(sim_or, "clock", time.monotonic)
        self.seed = cfg.tracking.sim.seed if seed is None else int(seed)
        self.n_px = cfg.xray.image_px
        self._shots = 0
        self._started = False

    def start(self) -> None:
        self._started = True

    def stop(self) -> None:
        self._started = False
        self.poll()                    # drop what nobody collected

    def shoot(self, **meta) -> XRayImage:
        """Expose now (tracking clock); returns the image and queues it. ``meta`` (e.g. the
        workflow's view and side) is copied into the image's meta."""
        if not self._started:
            raise XRaySourceError(self.name, "not started")
        cfg, n = self.cfg, self.n_px
        t = float(self.clock())
        T = true_T_pre_source(self.sim_or)
        K = cfg.carm.K(n)
        rng = np.random.default_rng([self.seed, self._shots, 0x5C4A])
        scene = self.sim_or.instrument_scene() if hasattr(self.sim_or, "instrument_scene") else None
        raw = np.asarray(self.render(T, K, n, n, rng, scene), dtype=np.float32)
        if raw.shape != (n, n):
            raise XRaySourceError(self.name, f"renderer returned shape {raw.shape}, not {(n, n)}")
        raw = np.where(np.isfinite(raw), raw, 0.0).astype(np.float32)
        circle = default_fov_circle(cfg.carm, raw.shape)
        raw[~fov_mask(raw.shape, circle)] = 0.0
        tf = cfg.xray.image_to_detector
        shown = _device_output(raw, tf)      # flips/rotations keep the centred circle centred
        img, K_det, circle_det = into_detector(shown, tf, cfg.carm,
                                               default_fov_circle(cfg.carm, shown.shape))
        self._shots += 1
        out = XRayImage(img, K_det, t, cfg.xray.exposure_s, "sim",
                        {**meta, "shot": self._shots, "fov_circle_px": list(circle_det),
                         "T_pre_source_true": T.to_list()})
        return self._deliver(out)

