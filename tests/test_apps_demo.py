"""The ORC demo end to end (issue: `mks demo` finds the drill).

Oracle: the simulator's ground-truth pose of the drill (the scene's own object list, rebuilt from the seed).
"""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mks.apps.orc import DemoSettings, run_demo
from mks.cli import main

VIEWS = 12  # fewer training views than the default keep the test short; the cache makes later runs cheap


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("demo")


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_drill_found_within_5_deg_and_1_cm(demo_dir, seed):
    # All seeds share one model cache: the models do not depend on the scene's seed.
    result = run_demo(demo_dir / f"seed{seed}", DemoSettings(seed=seed, views_per_class=VIEWS),
                      models_dir=demo_dir / "models")
    rep = result.report
    assert rep["found"], f"seed {seed}: drill not found; objects {rep['objects']}"
    err = rep["detections"][0]["error"]
    assert err["rotation_deg"] < 5.0, err
    assert err["translation_m"] < 0.01, err
    T = np.asarray(rep["detections"][0]["T_world_object"])
    T_true = np.asarray(rep["truth"]["T_world_object"])
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.05


def test_cli_report_matches_print_and_picture(demo_dir, capsys):
    out = demo_dir / "cli"
    assert main(["demo", "--out", str(out), "--views", str(VIEWS), "--seed", "0",
                 "--models", str(demo_dir / "models")]) == 0
    printed = capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    det = rep["detections"][0]
    m = re.search(r"rotation ([0-9.]+) deg, translation ([0-9.]+) cm", printed)
    assert m, printed
    assert float(m.group(1)) == pytest.approx(det["error"]["rotation_deg"], abs=0.006)
    assert float(m.group(2)) == pytest.approx(det["error"]["translation_m"] * 100, abs=0.006)
    for o in rep["objects"]:
        assert re.search(rf"^\s*{o['segment']}\s+{re.escape(str(o['class']))}\s", printed, re.M)
    for stage in ("acquire", "segment", "classify", "detect"):
        assert f"{stage} {rep['seconds'][stage]:.2f} s" in printed
    # The picture shows several segment colours, not a blank or single-colour canvas.
    from PIL import Image

    img = np.asarray(Image.open(out / "scene.png").convert("RGB")).reshape(-1, 3)
    colours, counts = np.unique(img // 16, axis=0, return_counts=True)
    saturated = colours[(colours.max(axis=1) - colours.min(axis=1) >= 4) & (counts >= 30)]
    assert len(saturated) >= 4, f"only {len(saturated)} saturated colours in scene.png"


def test_bad_output_folder_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "no" / "such" / "dir"
    assert main(["demo", "--out", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
