"""Bad places to write and bad options: ``drr`` outputs, ``phantom --out``, ``report`` on a
broken session folder. Where a failure could strike after some output was written (the PNG
before the raw array, the CT before its plans), the case checks nothing was left."""

from __future__ import annotations

import json

from . import case, control
from .fixtures import CT, SESSION, VIEW, copy_session, write_ct_nifti, write_dicom_series, write_nrrd
from .fixtures import ct_hu


def drr(*extra) -> list[str]:
    return ["drr", "--ct", CT, "--view", VIEW, *extra]


# ---------------------------------------------------------------- drr outputs and options

@case("drr-output", "--out is not a .png", (".png",))
def drr_out_not_png(d):
    return drr("--out", "out.jpg")


@case("drr-output", "--out into a folder that does not exist", ("folder does not exist",))
def drr_out_no_folder(d):
    return drr("--out", "no/such/out.png")


@case("drr-output", "--out inside a regular file", ("not a folder",))
def drr_out_parent_is_file(d):
    (d / "file.txt").write_text("x\n")
    return drr("--out", "file.txt/out.png")


@case("drr-output", "--out names an existing folder", ("is a folder",))
def drr_out_is_folder(d):
    (d / "out.png").mkdir()
    return drr("--out", "out.png")


@case("drr-output", "--raw names an existing folder (the PNG must not be left behind)", ("is a folder",))
def drr_raw_is_folder(d):
    (d / "out.npy").mkdir()
    return drr("--out", "out.png", "--raw", "out.npy")


@case("drr-output", "--raw is not .npy", (".npy",))
def drr_raw_not_npy(d):
    return drr("--out", "out.png", "--raw", "out.txt")


@case("drr-output", "--raw and --out the same file", (".npy", "same file"))
def drr_raw_same_as_out(d):
    return drr("--out", "out.png", "--raw", "out.png")


@case("drr-option", "--step 0", ("--step",))
def drr_step_zero(d):
    return drr("--out", "out.png", "--step", "0")


@case("drr-option", "--step nan", ("--step",))
def drr_step_nan(d):
    return drr("--out", "out.png", "--step", "nan")


@case("drr-option", "--step -1", ("--step",))
def drr_step_negative(d):
    return drr("--out", "out.png", "--step=-1")


@case("drr-option", "--repeat 0", ("--repeat",))
def drr_repeat_zero(d):
    return drr("--out", "out.png", "--repeat", "0")


@case("drr-option", "--threads two", ("--threads",))
def drr_threads_word(d):
    return drr("--out", "out.png", "--threads", "two")


@case("drr-option", "--kvp 70 (not a tabulated spectrum)", ("--kvp",))
def drr_kvp_unknown(d):
    return drr("--out", "out.png", "--kvp", "70")


@case("drr-option", "--mode fancy", ("--mode",))
def drr_mode_unknown(d):
    return drr("--out", "out.png", "--mode", "fancy")


@case("drr-option", "--seed -3", ("--seed",))
def drr_seed_negative(d):
    return drr("--out", "out.png", "--noise", "--seed=-3")


@case("drr-option", "--ct missing", ("--ct",))
def drr_no_ct(d):
    return ["drr", "--view", VIEW, "--out", "out.png"]


# ---------------------------------------------------------------- phantom --out

def phantom(out: str, *extra) -> list[str]:
    return ["phantom", "--out", out, "--voxel", "4", *extra]


@case("phantom", "--out without a NIfTI suffix", ("--out",))
def phantom_out_suffix(d):
    return phantom("ct.png")


@case("phantom", "--out into a folder that does not exist", ("folder does not exist",))
def phantom_out_no_folder(d):
    return phantom("missing/ct.nii.gz")


@case("phantom", "--out inside a regular file", ("not a folder",))
def phantom_out_parent_is_file(d):
    (d / "file.txt").write_text("x\n")
    return phantom("file.txt/ct.nii.gz")


@case("phantom", "--out names an existing folder", ("is a folder",))
def phantom_out_is_folder(d):
    (d / "ct.nii.gz").mkdir()
    return phantom("ct.nii.gz")


@case("phantom", "the plans file beside --out is a folder (the CT must not be left alone)", ("is a folder",))
def phantom_plans_is_folder(d):
    (d / "ct.plans.json").mkdir()
    return phantom("ct.nii.gz")


@case("phantom", "a markup file beside --out is a folder", ("is a folder",))
def phantom_markup_is_folder(d):
    (d / "ct.right.mrk.json").mkdir()
    return phantom("ct.nii.gz")


@case("phantom", "--voxel 0.1 mm (too fine to build)", ("--voxel",))
def phantom_voxel_too_small(d):
    return ["phantom", "--out", "ct.nii.gz", "--voxel", "0.1"]


@case("phantom", "--voxel nan", ("--voxel",))
def phantom_voxel_nan(d):
    return ["phantom", "--out", "ct.nii.gz", "--voxel", "nan"]


@case("phantom", "--voxel big", ("--voxel",))
def phantom_voxel_word(d):
    return ["phantom", "--out", "ct.nii.gz", "--voxel", "big"]


# ---------------------------------------------------------------- report on broken sessions

def report(folder: str = "session", *extra) -> list[str]:
    return ["report", folder, *extra]


@case("report", "the session folder does not exist", ("no such session",))
def report_missing_folder(d):
    return report("absent")


@case("report", "the session path is a file", ("no such session",))
def report_folder_is_file(d):
    (d / "session").write_text("x\n")
    return report()


@case("report", "an empty folder (no session.json)", ("not a session",))
def report_empty_folder(d):
    (d / "session").mkdir()
    return report()


@case("report", "session.json is not JSON", ("unreadable",))
def report_header_garbage(d):
    s = copy_session(d)
    (s / "session.json").write_text("{not json")
    return report()


@case("report", "session.json is empty", ("unreadable",))
def report_header_empty(d):
    s = copy_session(d)
    (s / "session.json").write_text("")
    return report()


@case("report", "session.json is binary", ("unreadable",))
def report_header_binary(d):
    s = copy_session(d)
    (s / "session.json").write_bytes(b"\xff\xfe\x00garbage")
    return report()


@case("report", "session.json is a JSON list", ("not a session header",))
def report_header_list(d):
    s = copy_session(d)
    (s / "session.json").write_text("[1, 2]")
    return report()


@case("report", "session.json of another schema", ("not a session header",))
def report_header_wrong_schema(d):
    s = copy_session(d)
    header = json.loads((s / "session.json").read_text())
    header["schema"] = "something/9"
    (s / "session.json").write_text(json.dumps(header))
    return report()


@case("report", "session.json with a workflow section of the wrong type", ("session.json", "workflow"))
def report_header_bad_workflow(d):
    s = copy_session(d)
    header = json.loads((s / "session.json").read_text())
    header["workflow"] = "fast"
    (s / "session.json").write_text(json.dumps(header))
    return report()


@case("report", "session.json with a non-numeric exposure", ("session.json", "exposure"))
def report_header_bad_exposure(d):
    s = copy_session(d)
    header = json.loads((s / "session.json").read_text())
    header["workflow"]["exposure_s"] = "long"
    (s / "session.json").write_text(json.dumps(header))
    return report()


@case("report", "--export into a regular file (nothing written)", ("cannot write",))
def report_export_to_file(d):
    copy_session(d)
    (d / "file.txt").write_text("x\n")
    return report("session", "--export", "file.txt/out")


@case("report", "--export into a folder whose report.html is a folder (json and csv not left)",
      ("cannot write", "is a folder"))
def report_export_html_is_folder(d):
    copy_session(d)
    (d / "out" / "report.html").mkdir(parents=True)
    return report("session", "--export", "out")


# ---------------------------------------------------------------- controls: must be accepted

@control("control", "drr on the real-CT-like NIfTI (uint16 + intercept, anisotropic)")
def control_drr_nifti(d):
    return ["drr", "--ct", CT, "--view", VIEW, "--out", "out.png", "--raw", "out.npy",
            "--backend", "cpu", "--step", "2"]


@control("control", "drr on the same CT as an int16 NRRD")
def control_drr_nrrd(d):
    write_nrrd(d / "ct.nrrd", ct_hu())
    return ["drr", "--ct", "ct.nrrd", "--view", VIEW, "--out", "out.png", "--backend", "cpu", "--step", "2"]


@control("control", "drr on the same CT as a DICOM series (uint16, RescaleIntercept -1024)")
def control_drr_dicom(d):
    write_dicom_series(d / "ct")
    return ["drr", "--ct", "ct", "--view", VIEW, "--out", "out.png", "--backend", "cpu", "--step", "2"]


@control("control", "the built-in phantom written at 4 mm")
def control_phantom(d):
    return ["phantom", "--out", "ct.nii.gz", "--voxel", "4"]


@control("control", "a cropped CT without air, loaded with ct.allow_non_ct: true")
def control_allow_non_ct(d):
    write_ct_nifti(d / "crop.nii.gz", hu=ct_hu()[20:30, 15:25, :])      # tissue and bone only
    (d / "research.yaml").write_text("ct: {allow_non_ct: true}\n")
    return ["--config", "research.yaml", "drr", "--ct", "crop.nii.gz", "--view", VIEW, "--out", "out.png",
            "--backend", "cpu", "--step", "2"]


@control("control", "report on the good session")
def control_report(d):
    return ["report", SESSION, "--json"]
