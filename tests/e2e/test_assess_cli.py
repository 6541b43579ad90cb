"""``main.py assess`` as a user runs it: the phantom's plans assessed from a NIfTI and from
``--ct phantom`` (the second run from the cache), JSON per the schema, bad input exit 2."""

import json

import pytest


@pytest.fixture(scope="module")
def setup(tmp_path_factory, main_cli):
    d = tmp_path_factory.mktemp("assess")
    cfg = d / "c.yaml"
    cfg.write_text(f"ct: {{cache_folder: {d / 'ct'}, phantom_voxel_mm: 2.0}}\n"
                   f"assessment: {{cache_folder: {d / 'dm'}}}\n")
    r = main_cli.run("phantom", "--out", d / "p.nii.gz", "--voxel", "2", config=cfg)
    assert r.returncode == 0, r.stderr
    plans = json.loads((d / "p.plans.json").read_text())
    return d, cfg, plans, main_cli


def vec(p):
    return ",".join(f"{v:g}" for v in p)


def test_assess_json_on_the_phantom_plan(setup):
    d, cfg, plans, cli = setup
    left = plans["left"]
    args = ("assess", "--ct", d / "p.nii.gz", f"--entry={vec(left['entry'])}",
            f"--target={vec(left['target'])}", "--json")
    first = cli.run(*args, config=cfg)
    assert first.returncode == 0, first.stderr
    doc = json.loads(first.stdout)
    schema = json.loads((cli.root / "resources" / "schemas" / "assess.schema.json").read_text())
    assert doc["schema"] == "assess/1" and set(schema["required"]) <= set(doc)
    item = schema["properties"]["results"]["items"]
    assert [r["length_mm"] for r in doc["results"]] == [60, 90]
    for r in doc["results"]:
        assert set(item["required"]) <= set(r)
        # the designed corridor clearance, less what 2 mm voxels cost (see test_planning)
        assert 2 * left["clearance_mm"] - 4.0 <= r["max_safe_diameter_mm"] <= 2 * left["clearance_mm"] + 1.0
        assert 20 <= r["narrowest_at_mm"] <= r["length_mm"]
    assert doc["distance_map"]["cached"] is False
    second = cli.run(*args, config=cfg)
    again = json.loads(second.stdout)
    assert again["distance_map"]["cached"] is True and again["results"] == doc["results"]
    assert len(list((d / "dm").iterdir())) == 1


def test_assess_text_on_the_builtin_phantom(setup):
    d, cfg, plans, cli = setup
    right = plans["right"]
    r = cli.run("assess", "--ct", "phantom", f"--entry={vec(right['entry'])}",
            f"--target={vec(right['target'])}", "--lengths", "60", config=cfg)
    assert r.returncode == 0, r.stderr
    assert "60 mm: max safe diameter" in r.stdout and "90 mm" not in r.stdout


@pytest.mark.parametrize("entry,target,lengths,expect", [
    ("1,2,3", "1,2,3", "60,90", "same point"),
    ("nan,2,3", "1,2,4", "60,90", "finite"),
    ("1,2", "1,2,4", "60,90", "3 comma-separated"),
    ("1,2,3", "1,2,4", "10", "not longer than"),
])
def test_bad_vectors_are_exit_2_one_line(setup, entry, target, lengths, expect):
    d, cfg, _, cli = setup
    line = cli.one_error_line(cli.run("assess", "--ct", d / "p.nii.gz", f"--entry={entry}",
                              f"--target={target}", "--lengths", lengths, config=cfg))
    assert expect in line


def test_missing_ct_is_exit_2_one_line(setup, tmp_path):
    d, cfg, _, cli = setup
    line = cli.one_error_line(cli.run("assess", "--ct", tmp_path / "nope.nii.gz", "--entry=1,2,3",
                              "--target=4,5,6", config=cfg))
    assert "not found" in line
