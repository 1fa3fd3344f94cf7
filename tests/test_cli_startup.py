"""The command line starts without importing heavy libraries; commands import them only when they run."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HEAVY = ("sklearn", "numba", "trimesh", "embreex", "matplotlib", "scipy.spatial", "skops", "open3d", "rerun",
         "laspy", "pye57", "pooch")
DATA = Path(__file__).parent / "data"


def _imported_after(code: str) -> list[str]:
    probe = (code + "\nimport json, sys\n"
             f"print(json.dumps(sorted({{m for m in sys.modules for h in {HEAVY!r} "
             "if m == h or m.startswith(h + '.')})))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cli(argv: list[str]) -> str:
    return ("import contextlib, io\nfrom mks.cli import main\nwith contextlib.redirect_stdout(io.StringIO()):\n"
            f"    try:\n        main({argv!r})\n    except SystemExit:\n        pass")


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["info", str(DATA / "pcl" / "milk.pcd")],
                                  ["classify", "--help"], ["view", "--help"], ["data", "--help"]])
def test_cli_start_imports_no_heavy_module(argv):
    assert _imported_after(_cli(argv)) == []


def test_import_mks_io_is_cheap():
    assert _imported_after("import mks, mks.io, mks.frame, mks.schema") == []


def test_classify_train_help_still_names_the_model_defaults(capsys):
    from mks.cli import main
    from mks.models.classifier import ShapeClassifier

    with pytest.raises(SystemExit):
        main(["classify", "train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {ShapeClassifier().descriptor})" in text
    assert f"(default {ShapeClassifier().kernel})" in text


def test_quaternion_pose_matches_scipy(rng):
    from scipy.spatial.transform import Rotation

    from mks.transform import from_quaternion

    for q in rng.normal(size=(50, 4)):
        T = from_quaternion(q, [1.0, 2.0, 3.0])
        np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
        np.testing.assert_array_equal(T[:3, 3], [1.0, 2.0, 3.0])
