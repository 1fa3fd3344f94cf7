"""Tests of ``mks classify train|predict|eval`` (in-process through mks.cli.main) and the segments npz reader."""
from __future__ import annotations

import json

import numpy as np
import pytest

import _shape_samples as shapes
from mks.cli import main
from mks.errors import FormatError
from mks.frame import Frame
from mks.io import write
from mks.models.shape_data import load_segments, save_segments

PARAMS = ["--param", "n_points=200,max_pairs=3000"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A training and a test segments npz of generated boxes and spheres (ground-truth labels), and one cloud."""
    tmp = tmp_path_factory.mktemp("classify")
    rng = np.random.default_rng(3)
    for name, per in (("train", 5), ("test", 3)):
        clouds, labels = [], []
        for _ in range(per):
            clouds.append(shapes.random_pose(rng, shapes.box(rng, rng.uniform(0.1, 0.25, 3), 600)))
            labels.append("box")
            clouds.append(shapes.random_pose(rng, shapes.sphere(rng, rng.uniform(0.04, 0.1), 600)))
            labels.append("sphere")
        save_segments(tmp / f"{name}.npz", clouds, labels, groups=np.arange(len(clouds)) // 2)
    write(Frame.from_xyz(shapes.sphere(rng, 0.06, 600).astype(np.float32)), tmp / "ball.pcd")
    return tmp


@pytest.fixture(scope="module")
def model(files):
    path = files / "model.skops"
    assert main(["classify", "train", str(files / "train.npz"), "--out", str(path), *PARAMS]) == 0
    return path


def test_train_summary_and_refusal(files, model, capsys):
    # Oracle: the training data's known composition; an existing output is never overwritten without --force.
    code = main(["classify", "train", str(files / "train.npz"), "--out", str(files / "m2.skops"), "--cv", "2",
                 "--kernel", "rbf", "--json", *PARAMS])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["classes"] == {"box": 5, "sphere": 5} and summary["kernel"] == "rbf"
    assert len(summary["cv_folds"]) == 2 and summary["cv_accuracy"] >= 0.8
    before = model.read_bytes()
    assert main(["classify", "train", str(files / "train.npz"), "--out", str(model), *PARAMS]) == 2
    assert "already exists" in capsys.readouterr().err
    assert model.read_bytes() == before


def test_predict(files, model, capsys):
    # Oracle: ground truth: ball.pcd is a sphere; test.npz alternates box, sphere.
    assert main(["classify", "predict", str(model), str(files / "ball.pcd"), str(files / "test.npz"),
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["label"] == "sphere" and set(rows[0]["proba"]) == {"box", "sphere"}
    assert sum(rows[0]["proba"].values()) == pytest.approx(1.0)
    assert [r["label"] for r in rows[1:]] == ["box", "sphere"] * 3
    assert main(["classify", "predict", str(model), str(files / "ball.pcd")]) == 0
    assert capsys.readouterr().out.startswith(f"{files / 'ball.pcd'}: sphere (p=")


def test_eval_json_and_plot(files, model, capsys):
    # Oracle: ground-truth labels; LABEL=FILE adds one cloud of the stated class.
    plot = files / "cm.png"
    assert main(["classify", "eval", str(model), str(files / "test.npz"), f"sphere={files / 'ball.pcd'}",
                 "--json", "--plot", str(plot)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n"] == 7 and report["accuracy"] >= 6 / 7
    assert set(report["per_class"]) == {"box", "sphere"}
    assert report["per_class"]["sphere"]["support"] == 4
    assert sum(map(sum, report["confusion"])) == 7
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["classify", "eval", str(model), str(files / "test.npz"), "--plot", str(plot)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["classify", "eval", str(model), str(files / "test.npz")]) == 0
    text = capsys.readouterr().out
    assert text.startswith("accuracy ") and "precision" in text and "recall" in text


@pytest.mark.parametrize("item,message", [
    ("nothing-here.npz", "no such file"),
    ("=x.pcd", "LABEL=FILE"),
    ("box=missing.pcd", "missing.pcd"),
])
def test_bad_data_items(files, model, capsys, item, message):
    assert main(["classify", "eval", str(model), item]) == 2
    assert message in capsys.readouterr().err


def test_bad_options(files, model, capsys):
    args = ["classify", "train", str(files / "train.npz"), "--out", str(files / "never.skops")]
    assert main([*args, "--param", "n_angle_bins=many"]) == 2
    assert "n_angle_bins" in capsys.readouterr().err
    assert main([*args, "--descriptor", "shot"]) == 2
    assert "unknown descriptor" in capsys.readouterr().err
    assert main([*args, "--cv", "99", *PARAMS]) == 2
    assert "--cv" in capsys.readouterr().err
    assert not (files / "never.skops").exists()
    assert main(["classify", "predict", str(files / "train.npz"), str(files / "ball.pcd")]) == 2
    assert "train.npz" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- segments npz reader
def test_segments_npz_layout(shared_data, tmp_path):
    # Oracle: the shared file's documented layout (76 segments, 38 boxes and 38 cylinders, offsets slicing).
    path = shared_data / "classify" / "mosd_learn_segments_box_vs_cylinder.npz"
    data = load_segments(path)
    raw = np.load(path)
    assert (data.labels == "box").sum() == 38 and (data.labels == "cylinder").sum() == 38
    np.testing.assert_array_equal(data.clouds[5], raw["points"][raw["offsets"][5]:raw["offsets"][6]])
    assert data.groups[0] == f"{path.name}:{raw['scene'][0]}"
    # Written and read back: same clouds (float32), labels and grouping.
    save_segments(tmp_path / "copy.npz", data.clouds[:4], data.labels[:4], groups=data.groups[:4])
    back = load_segments(tmp_path / "copy.npz")
    assert list(back.labels) == list(data.labels[:4])
    np.testing.assert_array_equal(back.clouds[3], data.clouds[3])
    assert len(set(back.groups)) == len(set(data.groups[:4]))


@pytest.mark.parametrize("arrays,message", [
    ({"offsets": np.array([0, 2])}, "no array 'points'"),
    ({"points": np.zeros((4, 3)), "offsets": np.array([0, 2, 2, 4]), "cls": np.zeros(3, int),
      "class_names": np.array(["a"])}, "segment 1 is empty"),
    ({"points": np.zeros((4, 3)), "offsets": np.array([0, 4]), "cls": np.array([3]),
      "class_names": np.array(["a"])}, "outside 0..0"),
    ({"points": np.zeros((4, 2)), "offsets": np.array([0, 4]), "cls": np.array([0]),
      "class_names": np.array(["a"])}, "'points' must be numeric with shape"),
])
def test_segments_npz_errors(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match=message) as info:
        load_segments(path)
    assert "bad.npz" in str(info.value)
