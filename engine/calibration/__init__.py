"""Set-up measurements a lab makes once per device (DESIGN.md, paper sec. 2.1-2.3).

- ``carm``: the X-ray source in the C-arm's gantry-marker frame (``T_C_Source``) from X-rays
  of a tracked 4-sphere phantom (``blobs`` finds the sphere shadows); ``carm_shots`` reads a
  shots folder; ``synthetic`` renders test shots.
- ``pivot``: the cannula tip (pivot), its drilling axis (spin) and a divot check.
- ``registration``: CT to patient marker (``T_P_Pre``) from the reference frame's spheres in
  the CT (``ct_spheres`` finds them; ``marker_ct`` puts a frame into a CT) or from touched
  fiducials.
- ``files``: the SOURCE.yaml / TOOL.yaml / REG.yaml files the config loads.

Every function is Qt-free and thread-agnostic; refusals are :class:`CalibrationError`.
Importing this package is cheap (no OpenCV, no SciPy).
"""

from __future__ import annotations


class CalibrationError(ValueError):
    """Input a calibration cannot use: ``what`` (the step or file) and a one-line ``reason``."""

    def __init__(self, what: str, reason: str):
        self.what = str(what)
        self.reason = reason
        super().__init__(f"{self.what}: {reason}")


def read_json(path) -> dict:
    """A JSON object from ``path``; CalibrationError(path, reason) when unreadable or not one."""
    import json
    from pathlib import Path

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CalibrationError(p, f"cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(p, f"not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CalibrationError(p, "must be a JSON object")
    return data
