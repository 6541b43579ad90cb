"""Broken YAML configs (engine/config.py, engine/configschema.py). Each is given to a ``drr``
run on good inputs, so an accepted config would write ``out.png``."""

from __future__ import annotations

from . import case
from .fixtures import CT, VIEW


def with_config(name: str = "bad.yaml") -> list[str]:
    return ["--config", name, "drr", "--ct", CT, "--view", VIEW, "--out", "out.png"]


def _yaml(what: str, text: str, expect, name: str):
    """Register a case whose input is the YAML ``text`` (bad.yaml in the case folder)."""
    def make(d):
        (d / "bad.yaml").write_text(text)
        return with_config()
    make.__name__ = name.replace("-", "_")
    case("config", what, expect, name=name)(make)


for _name, _what, _text, _expect in [
    ("config-yaml-syntax", "unbalanced bracket", "carm: {sdd_mm: 1020\n", ("line",)),
    ("config-yaml-tab-indent", "a tab in the indentation", "carm:\n\tsdd_mm: 1020\n", ("line",)),
    ("config-top-level-list", "the top level is a list", "- carm\n- drr\n", ("mapping",)),
    ("config-top-level-scalar", "the top level is a number", "42\n", ("mapping",)),
    ("config-section-scalar", "a section given as a number", "carm: 5\n", ("carm", "mapping")),
    ("config-unknown-section", "an unknown top-level section", "camera: {sdd_mm: 1000}\n", ("unknown key",)),
    ("config-unknown-key-typo", "a misspelt key (sdd instead of sdd_mm)", "carm: {sdd: 1000}\n",
     ("did you mean",)),
    ("config-meta-key", "a key the loader fills itself", "sha256: abc\n", ("unknown key",)),
    ("config-duplicate-section", "the carm section given twice (YAML would keep the last silently)",
     "carm: {sdd_mm: 1020}\ndrr: {mode: mono}\ncarm: {sdd_mm: 900}\n", ("duplicate key",)),
    ("config-duplicate-key", "a key given twice in one section",
     "drr:\n  step_mm: 1.0\n  step_mm: 0.5\n", ("duplicate key",)),
    ("config-wrong-type-number", "a number given as a word", "carm: {sdd_mm: far}\n", ("must be a number",)),
    ("config-wrong-type-bool-string", "a bool given as a quoted string", "drr: {bone_dark: \"yes\"}\n",
     ("true or false",)),
    ("config-bool-for-number", "true where a number belongs", "carm: {sdd_mm: true}\n", ("must be a number",)),
    ("config-float-for-int", "a fraction where an integer belongs", "carm: {detector_px: 1536.5}\n",
     ("integer",)),
    ("config-string-for-path", "a list where a path belongs", "ct: {path: [a, b]}\n", ("string",)),
    ("config-out-of-range", "a negative source-to-detector distance", "carm: {sdd_mm: -5}\n", (">=",)),
    ("config-zero-threads", "zero CPU threads", "threads: {numba: 0}\n", (">=",)),
    ("config-nan", "NaN for a distance", "carm: {sdd_mm: .nan}\n", ("finite",)),
    ("config-inf", "infinity for a latency", "xray: {latency_s: .inf}\n", ("finite",)),
    ("config-bad-choice", "a choice not on the list", "drr: {mode: polychromatic}\n", ("one of",)),
    ("config-bad-nrrd-space", "an unsupported NRRD space", "ct: {nrrd_space: XYZ}\n", ("one of",)),
    ("config-inconsistent", "source-to-isocentre beyond the detector",
     "carm: {sdd_mm: 500, source_to_isocenter_mm: 900}\n", ("smaller than",)),
    ("config-not-rigid", "a scaled T_C_Source",
     "carm:\n  T_C_Source: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", ("rigid",)),
    ("config-matrix-shape", "a 3x3 where a 4x4 belongs",
     "carm:\n  T_C_Source: [[1,0,0],[0,1,0],[0,0,1]]\n", ("shape",)),
    ("config-matrix-nan", "NaN inside T_P_Pre",
     "registration:\n  state: known\n  T_P_Pre: [[1,0,0,.nan],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n",
     ("nan",)),
    ("config-known-without-matrix", "registration known but no T_P_Pre",
     "registration: {state: known}\n", ("required",)),
    ("config-vec3-length", "a tool tip with two coordinates", "tool: {tip_mm: [1, 2]}\n", ("3 numbers",)),
    ("config-axis-not-unit", "a cannula axis that is not a unit vector", "tool: {n_tool: [0, 0, 2]}\n",
     ("unit vector",)),
    ("config-bad-source", "an unknown tracking source", "tracking: {source: usb}\n", ("source",)),
    ("config-missing-ct", "ct.path names a file that does not exist", "ct: {path: scans/none.nii.gz}\n",
     ("ct.path", "not found")),
    ("config-missing-recording", "tracking.source replays a missing recording",
     "tracking: {source: \"replay:rec/none.jsonl\"}\n", ("recording not found",)),
]:
    _yaml(_what, _text, _expect, _name)


@case("config", "the config file does not exist", ("cannot read",))
def config_file_missing(d):
    return with_config("absent.yaml")


@case("config", "the config path is a folder", ("cannot read",))
def config_is_folder(d):
    (d / "bad.yaml").mkdir()
    return with_config()


@case("config", "binary, not UTF-8", ("utf-8",))
def config_not_utf8(d):
    (d / "bad.yaml").write_bytes(b"\xff\xfe\x00\x01carm: 1\n")
    return with_config()


@case("config", "a billion-laughs alias bomb under an unknown key", ("unknown key",))
def config_alias_bomb(d):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{n}: &a{n} [" + ", ".join([f"*a{n - 1}"] * 10) + "]" for n in range(1, 9)]
    (d / "bad.yaml").write_text("\n".join(lines) + "\n")
    return with_config()
