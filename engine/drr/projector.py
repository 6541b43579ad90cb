"""The DRR projector: a Volume and a View in, line integrals out (CPU kernel or torch).

    with Projector(volume, backend="auto", threads=2, mode="poly", step_mm=1.0) as p:
        img = p.render(view)            # DrrImage: img.raw float32 (H, W)

``raw`` is ∫μ dl (mono, μ = 0.0206 mm⁻¹ · max(0, 1 + HU/1000)) or −ln(I/I0) of the
noise-free polychromatic intensity (poly). Rays that miss the volume give 0.

Sampling (see ``layout``): planes across the rays' main volume axis, ``step_mm`` apart
along that axis, each holding the slab average of the volume's linear interpolant, sampled
bilinearly (Joseph's method generalised to any step). One resampled copy per main axis and
step is made on first use and cached (``max_cached_layouts``; 4 bytes per voxel per
field at 1 mm for 0.7 mm voxels ≈ 0.7 of the CT's float32 size; poly has two fields).
Poly: one pass gives each ray's soft-tissue and bone mass (g/cm²), then −ln(I/I0) over the
spectrum — on the CPU by bilinear lookup in a table of the exact sum (error ~10⁻⁶), on
torch by the exact sum.

Threads: the CPU backend uses ``threads`` numba threads, set on each render for the
calling thread. One thread at a time may call ``render`` (the preview worker, or a shot behind the stack's lock).
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.ct.volume import Volume
from engine.drr.physics import MaterialModel, NeglogTable, PolyModel, check_labels
from engine.drr.view import View

BACKENDS = ("auto", "cpu", "torch")
MODES = ("poly", "mono")


@dataclass(frozen=True, eq=False)
class DrrImage:
    """One rendered DRR (immutable by convention; arrays are not shared with the projector).

    ``raw`` float32 (H, W): mono ∫μ dl, poly −ln(I/I0). ``paths_g_cm2`` (poly): (2, H, W)
    soft-tissue-equivalent (air folded in) and bone mass along each ray, g/cm².
    """

    raw: np.ndarray
    mode: str
    view: View
    step_mm: float
    backend: str
    render_ms: float
    paths_g_cm2: np.ndarray | None = None

    def transmission(self) -> np.ndarray:
        """I/I0 = exp(−raw), float32."""
        return np.exp(-self.raw)


def cuda_available() -> bool:
    """True when torch can use a CUDA device; checks for a driver before importing torch."""
    if importlib.util.find_spec("torch") is None:
        return False
    if not (Path("/proc/driver/nvidia/version").exists() or Path("/dev/nvidia0").exists()):
        return False
    import torch

    return bool(torch.cuda.is_available())


def _check_step(step_mm) -> float:
    try:
        s = float(step_mm)
    except (TypeError, ValueError):
        raise ValueError(f"step_mm must be a number, not {step_mm!r}") from None
    if not (math.isfinite(s) and 0.01 <= s <= 50):
        raise ValueError(f"step_mm must be between 0.01 and 50 mm, got {step_mm}")
    return s


def _check_mode(mode) -> str:
    if mode not in MODES:
        raise ValueError(f"mode must be 'poly' or 'mono', not {mode!r}")
    return mode


class Projector:
    """Renders DRRs of one volume. Construct, render, ``close()`` (or use ``with``).

    ``backend``: "cpu" (numba), "torch" (CUDA when available, else torch on the CPU) or
    "auto" (torch on CUDA when available, else cpu). ``kvp``: 60, 90 or 120 (poly).
    ``labels``: optional label map (0 air, 1 soft tissue, 2 bone) instead of thresholds.
    """

    def __init__(self, volume: Volume, *, backend: str = "auto", threads: int = 2,
                 mode: str = "poly", step_mm: float = 1.0, kvp: int = 90,
                 materials: MaterialModel | None = None, labels: np.ndarray | None = None,
                 spectrum_bin_kev: float = 1.0, max_cached_layouts: int = 4,
                 torch_device: str | None = None):
        if not isinstance(volume, Volume):
            raise TypeError(f"volume must be an engine.ct.Volume, not {type(volume).__name__}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be 'auto', 'cpu' or 'torch', not {backend!r}")
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads must be a positive integer, not {threads!r}")
        if volume.hu.dtype.kind == "f" and not np.isfinite(volume.hu).all():
            raise ValueError("the CT holds NaN or infinite values")
        self.volume = volume
        self.mode = _check_mode(mode)
        self.step_mm = _check_step(step_mm)
        self.threads = int(threads)
        self.materials = materials or MaterialModel()
        self.labels = None if labels is None else check_labels(labels, volume.shape)
        self.poly = PolyModel.for_kvp(kvp, spectrum_bin_kev)
        self.max_cached_layouts = max(1, int(max_cached_layouts))
        self._index_from_lps = np.linalg.inv(volume.affine)
        self._layouts: OrderedDict[tuple, lay_mod.Layout] = OrderedDict()
        self._table: NeglogTable | None = None
        self._torch = None
        if backend == "torch" or (backend == "auto" and cuda_available()):
            from engine.drr.torch_backend import TorchBackend

            self._torch = TorchBackend(torch_device, threads=self.threads)
            self.backend = self._torch.name
        else:
            self.backend = "cpu"

    # -- lifecycle -----------------------------------------------------------------------
    def close(self) -> None:
        """Drop cached layouts and device buffers."""
        self._layouts.clear()
        if self._torch is not None:
            self._torch.close()

    def __enter__(self) -> "Projector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- geometry ------------------------------------------------------------------------
    def main_axis(self, view: View) -> int:
        """The volume axis this view's rays run most nearly along."""
        from engine.drr import layout as lay_mod

        d_idx = (self._index_from_lps[:3, :3] @ view.T_pre_source.R @ view.corner_directions().T).T
        return lay_mod.main_axis_for(d_idx, self.volume.spacing)

    def layout(self, kind: str, main_axis: int, step_mm: float) -> lay_mod.Layout:
        """The cached (or newly built) layout for a mode kind, main axis and step."""
        from engine.drr import layout as lay_mod

        n = self.volume.shape[main_axis]
        P = lay_mod.plane_count(n, float(self.volume.spacing[main_axis]), step_mm)
        key = (kind, main_axis, P)
        if key in self._layouts:
            self._layouts.move_to_end(key)
            return self._layouts[key]
        while len(self._layouts) >= self.max_cached_layouts:
            _, old = self._layouts.popitem(last=False)
            if self._torch is not None:
                self._torch.forget(old)
        hu = self.volume.hu
        sp = self.volume.spacing
        if kind == "mono":
            lay = lay_mod.build_mono(hu, sp, main_axis, step_mm)
        else:
            lay = lay_mod.build_poly(hu, sp, main_axis, step_mm, self.materials,
                                     self.poly.air_as_soft, self.labels)
        self._layouts[key] = lay
        return lay

    def cached_layout_bytes(self) -> int:
        return sum(v.nbytes for v in self._layouts.values())

    def ray_geometry(self, view: View, lay: lay_mod.Layout) -> tuple[np.ndarray, np.ndarray]:
        """(G 3x4 source frame -> layout coordinates, K⁻¹) for the kernels."""
        G = lay.index_to_layout @ self._index_from_lps @ view.T_pre_source.matrix
        return np.ascontiguousarray(G[:3]), np.ascontiguousarray(np.linalg.inv(view.K))

    # -- rendering -----------------------------------------------------------------------
    def render(self, view: View, *, step_mm: float | None = None,
               mode: str | None = None) -> DrrImage:
        """Render ``view``; ``step_mm`` / ``mode`` override the projector's settings."""
        if not isinstance(view, View):
            raise TypeError(f"view must be an engine.drr.View, not {type(view).__name__}")
        mode = self.mode if mode is None else _check_mode(mode)
        step = self.step_mm if step_mm is None else _check_step(step_mm)
        lay = self.layout(mode, self.main_axis(view), step)
        G, kinv = self.ray_geometry(view, lay)
        H, W = view.height, view.width
        t0 = time.perf_counter()
        paths = None
        if self._torch is not None:
            if mode == "mono":
                raw = self._torch.render_mono(lay, G, kinv, H, W)
            else:
                raw, paths = self._torch.render_poly(lay, G, kinv, H, W, self.poly.mu_rho_two(),
                                                     self.poly.weights)
        else:
            raw, paths = self._render_cpu(lay, mode, G, kinv, H, W)
        ms = (time.perf_counter() - t0) * 1e3
        return DrrImage(raw, mode, view, step, self.backend, ms, paths)

    def _render_cpu(self, lay, mode, G, kinv, H, W):
        import numba

        from engine.drr import cpu_kernel as ck

        numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        na, nb = lay.shape_ab
        if mode == "mono":
            raw = np.empty((H, W), np.float32)
            ck.render_mono(lay.fields[0].reshape(-1), na, nb, lay.n_planes, G, kinv, raw)
            return raw, None
        paths = np.empty((2, H, W), np.float32)
        ck.render_poly_paths(lay.fields[0].reshape(-1), lay.fields[1].reshape(-1),
                             lay.occupancy, na, nb, lay.n_planes, G, kinv, paths)
        table = self._neglog_table(lay)
        raw = np.empty((H, W), np.float32)
        ck.neglog_lookup(paths, table.values, table.soft_max, table.bone_max, raw)
        return raw, paths

    def _neglog_table(self, lay: lay_mod.Layout) -> NeglogTable:
        """A −ln(I/I0) table covering every ray through the volume (built once)."""
        diag_cm = 0.1 * float(np.linalg.norm(self.volume.spacing * np.array(self.volume.shape)))
        soft_max = max(lay.field_max[0] * diag_cm, 1e-3)
        bone_max = max(lay.field_max[1] * diag_cm, 1e-3)
        if self._table is None or not self._table.covers(soft_max, bone_max):
            self._table = self.poly.table(soft_max * 1.05, bone_max * 1.05)
        return self._table

    def count_samples(self, view: View, step_mm: float | None = None,
                      mode: str | None = None) -> int:
        """Plane samples per field the CPU kernel takes for ``view`` (for samples/s)."""
        from engine.drr import cpu_kernel as ck

        mode = self.mode if mode is None else _check_mode(mode)
        step = self.step_mm if step_mm is None else _check_step(step_mm)
        lay = self.layout(mode, self.main_axis(view), step)
        G, kinv = self.ray_geometry(view, lay)
        na, nb = lay.shape_ab
        return int(ck.count_samples(na, nb, lay.n_planes, G, kinv, view.height, view.width))


def warm_up(threads: int = 1) -> float:
    """Load the CPU kernels (numba's disk cache, or a first compile) by rendering a tiny
    volume once in both modes; returns the seconds it took. Run it on a thread of its own
    while a CT is being read, so the first preview of that CT does not wait for it."""
    t0 = time.perf_counter()
    hu = np.full((8, 8, 8), -1000.0, np.float32)
    hu[2:6, 2:6, 2:6] = 400.0
    vol = Volume(hu, np.diag([4.0, 4.0, 4.0, 1.0]))
    from engine.geometry import intrinsics, look_at

    view = View.create(intrinsics(40.0, 7.5, 7.5), 16, 16, look_at([14.0, 14.0, -200.0], [14.0, 14.0, 14.0],
                                                                     up_hint=[0.0, -1.0, 0.0]))
    with Projector(vol, backend="cpu", threads=threads) as p:
        p.render(view, mode="mono")
        p.render(view, mode="poly")
    return time.perf_counter() - t0


def projector_from_config(volume: Volume, drr, threads: int, labels=None) -> Projector:
    """A Projector from ``engine.config.DRRConfig``-like settings (backend, mode, step_mm,
    kvp, air_threshold_hu, bone_threshold_hu) and the config's numba thread count."""
    materials = MaterialModel(air_below_hu=drr.air_threshold_hu, bone_from_hu=drr.bone_threshold_hu)
    return Projector(volume, backend=drr.backend, threads=threads, mode=drr.mode,
                     step_mm=drr.step_mm, kvp=drr.kvp, materials=materials, labels=labels)
