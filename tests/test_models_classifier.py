"""Tests of ShapeClassifier, model files, evaluation and classify_segments (mks.models.classifier)."""
from __future__ import annotations

import numpy as np
import pytest
import skops.io as sio
from sklearn.base import clone
from sklearn.model_selection import GridSearchCV, StratifiedGroupKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer

import _shape_samples as shapes
from mks.errors import ConfigError, FormatError, InputError
from mks.frame import Frame
from mks.models.classifier import (ShapeClassifier, classify_segments, evaluation_report, load_model,
                                   save_model)
from mks.models.descriptors import describe_many
from mks.models.shape_data import load_segments

FAST = {"n_points": 250, "max_pairs": 3000}


@pytest.fixture(scope="module")
def synthetic():
    """Boxes, cylinders and spheres of random size and pose (labels are ground truth), train and test sets."""
    rng = np.random.default_rng(7)
    train = shapes.dataset(rng, per_class=6, n=700)
    test = shapes.dataset(rng, per_class=3, n=700)
    return train, test


@pytest.fixture(scope="module")
def fitted(synthetic):
    (X, y), _ = synthetic
    return ShapeClassifier(descriptor_params=FAST).fit(X, y)


def test_multiclass_accuracy_and_probabilities(synthetic, fitted):
    # Oracle: the generating shape of each held-out sample.
    _, (Xt, yt) = synthetic
    assert list(fitted.classes_) == ["box", "cylinder", "sphere"]
    pred = fitted.predict(Xt)
    assert np.mean(pred == yt) >= 0.85
    proba = fitted.predict_proba(Xt)
    assert proba.shape == (len(Xt), 3)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    # predict is the most probable class, so labels and probabilities never disagree.
    np.testing.assert_array_equal(fitted.classes_[proba.argmax(axis=1)], pred)
    assert fitted.decision_function(Xt).shape == (len(Xt), 3)


def test_rbf_kernel_and_frames(synthetic):
    # Oracle: ground-truth shapes; Frames and arrays of the same points give the same descriptors.
    (X, y), (Xt, yt) = synthetic
    model = ShapeClassifier(kernel="rbf", C=10.0, descriptor_params=FAST).fit([Frame.from_xyz(p) for p in X], y)
    assert np.mean(model.predict(Xt) == yt) >= 0.85
    np.testing.assert_array_equal(model.transform(Xt[:2]), model.transform([Frame.from_xyz(p) for p in Xt[:2]]))


def test_sklearn_clone_cross_validation_and_grid_search(synthetic):
    # Oracle: scikit-learn's own estimator contract (clone keeps parameters; CV and grid search run) and the
    # ground-truth labels (CV accuracy on separable shapes well above chance, 1/3).
    (X, y), _ = synthetic
    model = ShapeClassifier(descriptor="csh", kernel="linear", C=2.0, descriptor_params=FAST)
    twin = clone(model)
    assert twin.get_params() == model.get_params() and twin is not model
    scores = cross_val_score(model, X, y, cv=3)
    assert scores.mean() >= 0.8
    F = describe_many(X, "csh", FAST)
    search = GridSearchCV(ShapeClassifier(descriptor="precomputed"), {"C": [0.1, 10.0], "kernel": KERNELS},
                          cv=3).fit(F, y)
    assert search.best_score_ >= 0.8
    # A Pipeline step before it receives and passes on the list of clouds untouched.
    pipe = make_pipeline(FunctionTransformer(lambda clouds: clouds), clone(model)).fit(X, y)
    assert pipe.score(X, y) >= 0.9


KERNELS = ["linear", "rbf"]


def test_real_segments_unseen_scenes(shared_data):
    # Oracle: the mOSD ground-truth labels (box / cylinder) of segments from scenes the model never saw; the
    # issue's goal is >= 95 % with the default settings.
    data = load_segments(shared_data / "classify" / "mosd_learn_segments_box_vs_cylinder.npz")
    assert len(data) == 76 and data.classes == ["box", "cylinder"]
    train, test = next(StratifiedGroupKFold(2, shuffle=True, random_state=1).split(
        data.clouds, data.labels, data.groups))
    assert not set(data.groups[train]) & set(data.groups[test])
    model = ShapeClassifier().fit([data.clouds[i] for i in train], data.labels[train])
    accuracy = np.mean(model.predict([data.clouds[i] for i in test]) == data.labels[test])
    assert accuracy >= 0.95


# ----------------------------------------------------------------------------------------- model files
def test_model_file_roundtrip(tmp_path, synthetic, fitted):
    # Oracle: the loaded model must give exactly the probabilities of the saved one.
    _, (Xt, _) = synthetic
    path = save_model(fitted, tmp_path / "m.skops")
    loaded = load_model(path)
    assert loaded.get_params() == fitted.get_params()
    np.testing.assert_array_equal(loaded.predict_proba(Xt[:3]), fitted.predict_proba(Xt[:3]))
    with pytest.raises(InputError, match="already exists"):
        save_model(fitted, path)
    save_model(fitted, path, force=True)


class _Gadget:
    """A type no allowlist knows: stands for arbitrary code a hostile model file might try to build."""

    def __init__(self):
        self.payload = 1


def test_model_file_trust(tmp_path, fitted):
    # Oracle: the documented trust model: untrusted types are refused before anything is built.
    hostile = tmp_path / "hostile.skops"
    sio.dump({"model": _Gadget()}, hostile)
    with pytest.raises(FormatError, match="not trusted"):
        load_model(hostile)
    other = tmp_path / "other.skops"
    sio.dump({"a": np.arange(3)}, other)
    with pytest.raises(FormatError, match="not a ShapeClassifier"):
        load_model(other)
    junk = tmp_path / "junk.skops"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(FormatError, match="junk.skops"):
        load_model(junk)
    with pytest.raises(InputError, match="no such file"):
        load_model(tmp_path / "missing.skops")
    with pytest.raises(Exception, match="not fitted"):
        save_model(ShapeClassifier(), tmp_path / "unfitted.skops")


# ------------------------------------------------------------------------------------ kernel program
def test_classify_segments(fitted):
    # Oracle: each segment is a generated shape of known class; a 5-point segment and unlabelled points (-1)
    # stay unclassified.
    rng = np.random.default_rng(11)
    parts = [shapes.random_pose(rng, shapes.box(rng, (0.2, 0.12, 0.1), 700)),
             shapes.random_pose(rng, shapes.sphere(rng, 0.07, 700)),
             rng.normal(size=(5, 3)), rng.normal(size=(30, 3))]
    seg = np.concatenate([np.full(700, 4), np.full(700, 9), np.full(5, 2), np.full(30, -1)]).astype(np.int32)
    frame = Frame.from_xyz(np.concatenate(parts), fields={"segment": seg})
    out = classify_segments(frame, fitted)
    np.testing.assert_array_equal(out["segments"], [4, 9])
    assert list(out["labels"]) == ["box", "sphere"]
    assert out["proba"].shape == (2, 3)
    classes = list(out["classes"])
    assert (out["point_class"][seg == 4] == classes.index("box")).all()
    assert (out["point_class"][seg == 9] == classes.index("sphere")).all()
    assert (out["point_class"][seg < 0] == -1).all() and (out["point_class"][seg == 2] == -1).all()
    assert (out["point_confidence"][seg == 4] > 0.5).all()
    with pytest.raises(InputError, match="no field 'segment'"):
        classify_segments(Frame.from_xyz(parts[0]), fitted)


# ------------------------------------------------------------------------------------------- errors
def test_bad_parameters_and_inputs(synthetic):
    (X, y), _ = synthetic
    with pytest.raises(ConfigError, match="kernel"):
        ShapeClassifier(kernel="poly").fit(X, y)
    with pytest.raises(ConfigError, match="C must be"):
        ShapeClassifier(C=0).fit(X, y)
    with pytest.raises(ConfigError, match="unknown setting"):
        ShapeClassifier(descriptor_params={"bins": 3}).fit(X, y)
    with pytest.raises(InputError, match="two classes"):
        ShapeClassifier(descriptor_params=FAST).fit(X[:4], ["box"] * 4)
    with pytest.raises(InputError, match="one training segment"):
        ShapeClassifier(descriptor_params=FAST).fit(X[:3], ["a", "a", "b"])
    with pytest.raises(InputError, match="one label per segment"):
        ShapeClassifier(descriptor_params=FAST).fit(X[:4], y[:3])
    with pytest.raises(InputError, match="wrap a single cloud"):
        ShapeClassifier(descriptor_params=FAST).fit(X[0], y)
    with pytest.raises(InputError, match="segment 1"):
        ShapeClassifier(descriptor_params=FAST).fit([X[0], np.zeros((3, 3))], ["a", "b"])


def test_evaluation_report():
    # Oracle: counts done by hand. True a a a b b c; predicted a a b b b a.
    r = evaluation_report(list("aaabbc"), list("aabbba"), classes=["a", "b", "c"])
    assert r["accuracy"] == pytest.approx(4 / 6)
    assert r["confusion"] == [[2, 1, 0], [0, 2, 0], [1, 0, 0]]
    assert r["per_class"]["a"] == pytest.approx({"precision": 2 / 3, "recall": 2 / 3, "f1": 2 / 3, "support": 3})
    assert r["per_class"]["b"]["precision"] == pytest.approx(2 / 3) and r["per_class"]["b"]["recall"] == 1.0
    assert r["per_class"]["c"] == {"precision": None, "recall": 0.0, "f1": None, "support": 1}
