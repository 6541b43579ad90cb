"""The autopilot's set-up results as the calibration files a lab keeps: ``SOURCE.yaml``,
``TOOL.yaml`` and ``REG.yaml`` (``engine.calibration.files``), loadable by a config with
``carm.calibration_file``, ``tool.calibration_file`` and ``registration.file``. Each record
carries the errors and says that the measurement was made in the simulated OR. Written
atomically; any thread.
"""

from __future__ import annotations

from pathlib import Path

from engine.calibration.files import base_record, write_calibration_file


def write_setup_files(folder: Path, setup: dict, cfg) -> dict:
    """Write the three files for ``setup`` (``LabSetup.run``'s dict) into ``folder``; returns
    ``{"carm": path, "tool": path, "registration": path}`` (strings)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    c, t, r = setup["carm"], setup["tool"], setup["registration"]
    where = "simulated OR (autopilot)"
    files = {
        "carm": write_calibration_file(
            folder / "SOURCE.yaml", "carm", {"T_C_Source": c["T_C_Source"]},
            base_record("calibrate-carm", source=where, rms_px=c["rms_px"], rms_mm_iso=c["rms_mm_iso"],
                        shots_used=c["shots_used"], c_arm_model=cfg.carm.name, image_px=c["image_px"]),
            what="C-arm source calibration", command="autopilot"),
        "tool": write_calibration_file(
            folder / "TOOL.yaml", "tool", {"tip_mm": t["tip_mm"], "n_tool": t["n_tool"]},
            base_record("calibrate-pivot", source=where, pivot_rms_mm=t["pivot_rms_mm"],
                        spin_rms_deg=t["spin_rms_deg"], check_error_mm=t["check_error_mm"], tool=cfg.tool.name),
            what="Cannula pivot and spin calibration", command="autopilot"),
        "registration": write_calibration_file(
            folder / "REG.yaml", "registration", {"state": "known", "T_P_Pre": r["T_P_Pre"]},
            base_record("register-markers", source=where, fre_mm=r["fre_mm"], marker_sha256=r["marker_sha256"]),
            what="CT-to-patient registration", command="autopilot"),
    }
    return {k: str(v) for k, v in files.items()}
