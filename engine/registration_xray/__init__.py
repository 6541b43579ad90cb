"""2D/3D registration of the CT to the patient marker from X-rays of known source pose.

Public API (import from here):
- :class:`XrayShot` — one X-ray (image, ``K``, ``T_P_source``, kind, field-of-view mask);
  ``XrayShot.from_xray_image(name, XRayImage, T_P_source)`` for a session's shots,
  :func:`read_shot_folder` for the CLI's folders.
- :func:`register_xray` ``(volume, shots, T_P_Pre_init, cfg.registration_xray, threads=,
  backend=, progress=, cancel=, clock=) -> XrayRegistrationResult`` — seconds of CPU: run
  it off the GUI thread; ``progress(Progress)`` and ``cancel() -> bool`` are called on the
  calling thread; cancelling raises :class:`RegistrationCancelled`.
- :class:`XrayRegistrationResult` — ``T_P_Pre``, ``accepted`` and ``reasons``, the
  similarity per shot, seconds, evaluations.
- :func:`drr_for_shot` — the DRR at a result, in a shot's geometry; :func:`edge_overlay`
  (its edges, to draw on the shot) and :func:`checkerboard` (shot and DRR alternating), for
  the operator to accept or reject the result.
"""

from engine.registration_xray.driver import ShotResult, XrayRegistrationResult, register_xray
from engine.registration_xray.search import Progress, RegistrationCancelled
from engine.registration_xray.shots import XrayShot, read_shot_folder
from engine.registration_xray.overlay import checkerboard, drr_for_shot, edge_overlay

__all__ = ["checkerboard", "Progress", "RegistrationCancelled", "ShotResult", "XrayRegistrationResult",
           "XrayShot", "drr_for_shot", "edge_overlay", "read_shot_folder", "register_xray"]
