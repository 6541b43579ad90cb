"""Cross-check a C-arm's own angle readout (DICOM positioner angles) against the tracked C-arm.

A DICOM X-ray may carry (0018,1510/1511) Positioner Primary/Secondary Angles: the C-arm's
own encoders. They are relative to the patient table, the tracked pose relative to the
patient marker, so only *changes* can be compared without knowing how the patient lies:
between two shots, the angle the beam turned by per the file and per the tracker must
agree. A disagreement beyond the tolerance means the wrong file, a wrong pose, or a
mis-configured tracker — the operator is warned, the shot is kept.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from engine.geometry import RigidTransform
from engine.xray.dicom_geometry import angle_between_deg, positioner_direction


class PositionerCheck:
    """Remembers the last shot with angles; :meth:`check` compares the next one with it."""

    def __init__(self, tolerance_deg: float):
        self.tolerance_deg = float(tolerance_deg)
        self._last: Optional[tuple[np.ndarray, np.ndarray]] = None

    def check(self, positioner_deg, T_P_source: RigidTransform) -> Optional[str]:
        """A warning when the beam's turn since the last checked shot differs by more than
        the tolerance between the file's angles and the tracked pose; else None."""
        file_dir = positioner_direction(float(positioner_deg[0]), float(positioner_deg[1]))
        tracked_dir = T_P_source.R[:, 2]                # the principal ray, source to detector
        last, self._last = self._last, (file_dir, tracked_dir)
        if last is None:
            return None
        turn_file = angle_between_deg(last[0], file_dir)
        turn_tracked = angle_between_deg(last[1], tracked_dir)
        if abs(turn_file - turn_tracked) > self.tolerance_deg:
            return (f"the C-arm's angles say it turned {turn_file:.1f}° since the last shot, the tracker "
                    f"{turn_tracked:.1f}°: check the C-arm's tracking marker and its calibration")
        return None
