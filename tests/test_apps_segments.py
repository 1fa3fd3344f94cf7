"""Joining the pieces of one object (mks.geometry.joining) against brute-force oracles, and the ORC demo's
segments and classes on fixed seeds (floors well below the benchmark's figures)."""
from __future__ import annotations

import numpy as np
import pytest

from mks.apps.orc_segments import segmentation_errors
from mks.errors import InputError
from mks.geometry.joining import (JoinSettings, closest_points, flat_segments, hidden_fraction, join_segments,
                                  skirt_points, unsupported_segments)


def _grid(x0, x1, y0, y1, z0, z1, step=0.01):
    xs, ys, zs = (np.arange(a, b + step / 2, step) for a, b in ((x0, x1), (y0, y1), (z0, z1)))
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)


def test_closest_points_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = rng.normal(size=(rng.integers(1, 40), 3)), rng.normal(size=(rng.integers(1, 40), 3)) + 1.0
        d, i, j = closest_points(a, b)
        full = np.linalg.norm(a[:, None] - b[None], axis=2)
        assert d == pytest.approx(full.min())
        assert full[i, j] == pytest.approx(full.min())
    assert closest_points(np.zeros((1, 3)), np.ones((1, 3)), upper=0.5)[0] == np.inf


def test_unsupported_segments_matches_brute_force():
    rng = np.random.default_rng(4)
    labels = rng.integers(-1, 6, size=300)
    heights = rng.uniform(0.0, 0.5, size=300)
    heights[rng.random(300) < 0.1] = np.nan
    got = set(unsupported_segments(labels, heights, 0.1).tolist())
    want = {k for k in range(6) if np.isfinite(heights[labels == k]).any()
            and np.nanmin(heights[labels == k]) > 0.1}
    assert got == want


def test_skirt_points_match_brute_force():
    rng = np.random.default_rng(7)
    pts = rng.uniform(0.0, 0.2, size=(500, 3))
    labels = rng.integers(-1, 3, size=500)
    heights = pts[:, 2].copy()
    heights[::17] = np.nan
    got = skirt_points(pts, labels, heights, 0.05, 0.03, 2)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    others = ((d <= 0.03) & (labels[None] >= 0)).sum(axis=1) - 1
    with np.errstate(invalid="ignore"):
        want = (labels >= 0) & (heights < 0.05) & (others < 2)
    assert np.array_equal(got, want)
    # A dense base keeps its points; a sparse ring of support noise around it is dropped.
    base = _grid(0.0, 0.1, 0.0, 0.1, 0.0, 0.02, step=0.005)
    ring = np.column_stack([0.05 + 0.2 * np.cos(np.arange(20) * 0.3), 0.05 + 0.2 * np.sin(np.arange(20) * 0.3),
                            np.full(20, 0.015)])
    pts = np.vstack([base, ring])
    mask = skirt_points(pts, np.zeros(len(pts), dtype=int), pts[:, 2], 0.025, 0.01, 3)
    assert not mask[:len(base)].any() and mask[len(base):].all()


def test_hidden_fraction_matches_brute_force():
    rng = np.random.default_rng(5)
    vp = np.zeros(3)
    pts = rng.uniform([1.0, -0.3, -0.3], [2.5, 0.3, 0.3], size=(400, 3))
    owners = rng.integers(-1, 3, size=400)
    p, q = np.array([2.0, -0.1, 0.0]), np.array([2.2, 0.1, 0.05])
    radius, margin, n = 0.03, 0.02, 9
    got = hidden_fraction(p, q, vp, pts, owners, {0}, samples=n, margin=margin, radius=radius)
    u = pts / np.linalg.norm(pts, axis=1)[:, None]
    hidden = 0
    for t in (np.arange(n) + 1) / (n + 1):
        s = p + t * (q - p)
        ang = np.arccos(np.clip(u @ (s / np.linalg.norm(s)), -1, 1))
        hidden += bool(((ang <= radius) & (np.linalg.norm(pts, axis=1) < np.linalg.norm(s) - margin)
                        & (owners != 0)).any())
    assert got == pytest.approx(hidden / n)


def test_floating_piece_joins_the_nearest_cluster():
    pillar = _grid(0.0, 0.04, 0.0, 0.04, 0.02, 0.5)             # stands on the support (z = 0)
    ring = _grid(0.08, 0.1, -0.1, 0.1, 0.3, 0.45)                # floats 0.3 m up, 4 cm from the pillar
    other = _grid(0.5, 0.6, 0.0, 0.1, 0.02, 0.1)                 # another object, standing
    pts = np.vstack([pillar, ring, other])
    labels = np.repeat([0, 1, 2], [len(pillar), len(ring), len(other)])
    out = join_segments(pts, labels, heights=pts[:, 2], settings=JoinSettings(flat_thickness=None, skirt_height=0.0))
    assert len(set(out[labels < 2])) == 1 and out[labels == 2][0] != out[0]
    # Without heights, nothing joins.
    assert len(np.unique(join_segments(pts, labels, settings=JoinSettings(flat_thickness=None)))) == 3


def test_gap_in_a_third_objects_shadow_joins_and_own_shadow_does_not():
    vp = np.zeros(3)
    left = _grid(2.0, 2.1, -0.3, -0.03, -0.1, 0.1)
    right = _grid(2.0, 2.1, 0.03, 0.3, -0.1, 0.1)
    post = _grid(1.0, 1.02, -0.02, 0.02, -0.2, 0.2, step=0.005)  # its shadow at x = 2 covers |y| < 0.04
    pts = np.vstack([left, right, post])
    labels = np.repeat([0, 1, 2], [len(left), len(right), len(post)])
    s = JoinSettings(flat_thickness=None, angular_radius=0.01)
    out = join_segments(pts, labels, viewpoint=vp, settings=s)
    assert out[labels == 0][0] == out[labels == 1][0] != out[labels == 2][0]
    # Without the post the gap is seen empty: the two stay apart.
    keep = labels < 2
    out = join_segments(pts[keep], labels[keep], viewpoint=vp, settings=s)
    assert len(np.unique(out)) == 2
    # An object right behind another is in the front one's shadow only: no join.
    front = _grid(1.5, 1.55, -0.1, 0.1, -0.1, 0.1)
    back = _grid(1.62, 1.7, -0.2, 0.2, -0.1, 0.1)
    back = back[np.abs(back[:, 1] / back[:, 0]) > 0.1 / 1.5]     # what the front one hides is not seen
    pts = np.vstack([front, back])
    labels = np.repeat([0, 1], [len(front), len(back)])
    assert len(np.unique(join_segments(pts, labels, viewpoint=vp, settings=s))) == 2


def test_flat_leftover_of_the_support_is_dropped():
    rng = np.random.default_rng(6)
    sheet = np.column_stack([rng.uniform(0, 1.5, 3000), rng.uniform(0, 0.8, 3000), rng.normal(0.03, 0.006, 3000)])
    box = _grid(0.0, 0.2, 0.0, 0.1, 0.02, 0.15)
    pts = np.vstack([sheet, box + [2.0, 0, 0]])
    labels = np.repeat([0, 1], [len(sheet), len(box)])
    assert flat_segments(pts, labels, [[0, 0, 1.0]], 0.006, np.deg2rad(15), ratio=0.05).tolist() == [0]
    out = join_segments(pts, labels, support_normals=[[0, 0, 1.0]])
    assert (out[labels == 0] == -1).all() and (out[labels == 1] == 0).all()
    # A sheet standing upright is no leftover of a horizontal support.
    assert flat_segments(pts[:, [2, 1, 0]], labels, [[0, 0, 1.0]], 0.006, np.deg2rad(15), ratio=0.05).size == 0


def test_join_segments_rejects_bad_input():
    with pytest.raises(InputError, match="points must be"):
        join_segments(np.zeros((3, 2)), np.zeros(3, dtype=int))
    with pytest.raises(InputError, match="hidden_fraction"):
        JoinSettings(hidden_fraction=0.0)


def test_segmentation_errors_counts_over_and_under():
    names, classes = ["table", "a", "b", "c"], ["table", "box", "box", "cylinder"]
    truth = np.repeat([0, 1, 1, 2, 3], 100)
    segment = np.repeat([0, 0, 1, 2, 2], 100)                    # a split in two; b and c in one segment
    got = {e["object"]: e for e in segmentation_errors(segment, truth, names, classes)}
    assert set(got) == {"a", "b", "c"}
    assert got["a"]["segments"] == 2 and got["a"]["merged"] == 0
    assert got["b"]["segments"] == 1 and got["b"]["merged"] == 1 and got["c"]["merged"] == 1


@pytest.fixture(scope="module")
def small_classifier(tmp_path_factory):
    """The demo's classifier trained on few views (a floor test, not the benchmark)."""
    from mks.apps.orc_models import train_shape_classifier
    from mks.models.classifier import save_model

    path = tmp_path_factory.mktemp("models") / "shapes.skops"
    save_model(train_shape_classifier(views_per_class=8, seed=7), path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_demo_segments_keep_objects_whole_and_classes_are_mostly_right(seed, small_classifier):
    """The valve wheel and the table objects are one segment each on seeds where clustering alone cut them, and
    most segments get their true class (the benchmark measures 93 % over seeds 0-11 with 24 views per class)."""
    import mks.paths
    from mks.apps.orc import DemoSettings, bundled_spec
    from mks.apps.orc_acquire import acquire, configure_kernel
    from mks.apps.orc_evaluate import classification_accuracy, describe_segments
    from mks.models.classifier import load_model
    from mks.progress import StageTimer
    from mks.sensors import Kernel

    s = DemoSettings(seed=seed)
    with mks.paths.allowed_paths([small_classifier.parent]), Kernel.load(bundled_spec()) as kernel:
        configure_kernel(kernel, s, small_classifier, bundled_spec())
        acquired = acquire(kernel, s, StageTimer(None))
    truth = acquired.truth.objects
    errors = segmentation_errors(acquired.objects["segment"], acquired.objects["object"], [o.name for o in truth],
                                 [o.cls for o in truth])
    table = {e["object"]: e for e in errors if e["object"] in ("drill", "valve", "nozzle", "toolbox", "bottle")}
    assert table["valve"]["segments"] == 1
    assert sum(e["segments"] != 1 or e["merged"] for e in table.values()) <= 1
    segments = describe_segments(acquired, [str(c) for c in load_model(small_classifier).classes_])
    acc = classification_accuracy(segments, acquired)
    assert acc["segments"] >= 5 and acc["accuracy"] >= 0.5


def test_render_views_with_occluders_hides_parts_of_the_object():
    from mks.sim import StereoCamera, render_views

    cam = StereoCamera(width=120, height=120, fx=200.0, fy=200.0)
    plain = render_views("valve_wheel", 4, sensor=cam, seed=3, distance=1.5, elevation_deg=(20.0, 30.0))
    hidden = render_views("valve_wheel", 4, sensor=cam, seed=3, distance=1.5, elevation_deg=(20.0, 30.0),
                          occluders=3, occluder_size=((0.2, 0.3), (0.3, 0.4)))
    ids = np.concatenate([np.asarray(v["object"]) for v in hidden])
    assert ids.max() >= 1                                        # some occluder was seen
    seen_plain = sum(int((np.asarray(v["object"]) == 0).sum()) for v in plain)
    seen_hidden = sum(int((np.asarray(v["object"]) == 0).sum()) for v in hidden)
    assert seen_hidden < seen_plain


def test_floating_piece_behind_a_nearer_object_is_not_joined_to_it():
    vp = np.array([0.0, 0.0, 0.5])
    piece = _grid(1.2, 1.25, -0.05, 0.05, 0.45, 0.5)            # floats in view: its column is behind the box
    s = JoinSettings(flat_thickness=None, skirt_height=0.0, support_distance=0.3, angular_radius=0.012)
    for top, joined in ((0.48, False), (0.3, True)):            # a lower box leaves the column in view
        box = _grid(1.0, 1.1, -0.1, 0.1, 0.02, top)
        pts = np.vstack([box, piece])
        labels = np.repeat([0, 1], [len(box), len(piece)])
        out = join_segments(pts, labels, heights=pts[:, 2], support_normals=[[0, 0, 1.0]], viewpoint=vp,
                            settings=s)
        assert (len(np.unique(out)) == 1) == joined


@pytest.mark.parametrize("turn_deg, flip, want", [(90.0, False, 0.0), (37.0, False, 0.0), (0.0, True, 180.0)])
def test_symmetric_error_counts_the_axis_not_the_turn_about_it(turn_deg, flip, want):
    """A body of revolution about x turned about x is right (rotation_deg about 0, the full rotation kept
    beside it); turned end to end it is wrong (180 degrees). Oracle: the constructed rotations."""
    from mks.apps.orc_evaluate import symmetric_pose_error
    from mks.apps.orc_report import format_report
    from mks.transform import from_rotation_translation

    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.1, 0.1, 400), 0.02 * np.cos(np.linspace(0, 6.28, 400)),
                0.02 * np.sin(np.linspace(0, 6.28, 400))]
    T_true = from_rotation_translation(np.eye(3), (0.3, -0.2, 0.8))
    a = np.radians(turn_deg)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    if flip:
        R = np.diag([-1.0, -1.0, 1.0]) @ R
    err = symmetric_pose_error(T_true @ from_rotation_translation(R, (0, 0, 0)), T_true, pts, np.array([1.0, 0, 0]))
    assert err["rotation_deg"] == pytest.approx(want, abs=1e-6) and err["axis_deg"] == err["rotation_deg"]
    assert err["full_rotation_deg"] == pytest.approx(180.0 if flip else turn_deg, abs=1e-6)
    report = {"detections": [{"object": "nozzle", "found": True, "score": 0.9, "T_world_object": T_true.tolist(),
                              "error": err}], "seconds": {}, "scene": "drc", "seed": 0, "objects": [],
              "points": {"filtered": 400}}
    assert f"rotation {want:.2f} deg (of its symmetry axis; ADD-S" in format_report(report)


def test_object_detectors_take_their_settings_and_the_model_cache_follows_them(tmp_path, monkeypatch):
    """The nozzle's and the drill's detectors take the segment test and the occlusion-aware flip test (off by
    default), the drill the seen-through cap; any other object gets the defaults; a change of an object's model
    settings retrains its cached model."""
    import trimesh

    from mks.apps import orc_models
    from mks.models.ppf import MatchSettings

    box = trimesh.creation.box((0.1, 0.06, 0.03))
    for name in ("nozzle", "drill"):  # mostly hidden in the demo: the flips are judged against the whole scene
        ms = orc_models.object_detector(name, box).match_settings
        assert ms.min_occlusion_flip_margin > 0 and ms.min_segment_explained > 0
        assert ms == MatchSettings(**orc_models.DETECTOR_SETTINGS[name]["match"])
    assert MatchSettings().min_occlusion_flip_margin == 0.0 and MatchSettings().min_segment_explained == 0.0
    assert orc_models.object_detector("drill", box).match_settings.max_violation_fraction == 0.25
    assert MatchSettings().max_violation_fraction == 1.0
    assert orc_models.object_detector("valve", box).match_settings == MatchSettings()
    assert orc_models.object_detector("valve", box, min_margin=0.0).match_settings.min_margin == 0.0
    paths = orc_models.prepare_object_models(tmp_path, ["valve"])
    key = (tmp_path / "objects.key").read_text()
    monkeypatch.setitem(orc_models.DETECTOR_SETTINGS, "valve", {"model": {"sampling_step": 0.06}})
    orc_models.prepare_object_models(tmp_path, ["valve"])
    assert (tmp_path / "objects.key").read_text() != key
    from mks.models.ppf import PPFModel

    assert PPFModel.load(paths["valve"]).settings.sampling_step == 0.06


def test_the_demo_classifier_keeps_each_segment_s_size(small_classifier):
    """Oracle: scaling. The demo's classifier measures pair distances in metres (``TrainingViews``), so a segment
    and its copy twice as large get different descriptors, where the histogram of distances relative to the
    extent gives both the same one."""
    from mks.apps.orc_models import TrainingViews
    from mks.models.classifier import load_model
    from mks.models.descriptors import describe

    model = load_model(small_classifier)
    v = TrainingViews()
    assert model.descriptor_params == {"distance": v.pair_distance, "max_distance": v.pair_max_distance,
                                       "n_distance_bins": v.pair_distance_bins}
    assert v.pair_distance == "absolute"
    rng = np.random.default_rng(3)
    d = rng.normal(size=(800, 3)) * [0.03, 0.02, 0.01]
    cloud = d / np.linalg.norm(d, axis=1, keepdims=True) * [0.06, 0.04, 0.02]  # an ellipsoid's surface
    a, b = model.transform([cloud, 2.0 * cloud])
    assert not np.allclose(a, b)
    rel = {**model.descriptor_params, "distance": "normalized"}
    np.testing.assert_allclose(describe(cloud, "ppf", rel), describe(2.0 * cloud, "ppf", rel), atol=1e-9)


@pytest.mark.parametrize("field, value", [("pair_distance", "metres"), ("pair_distance_bins", 0),
                                          ("pair_max_distance", -0.3), ("descriptor", "shot"), ("width", 2.5),
                                          ("distance", (2.2, 1.3)), ("elevation_deg", (20.0,)),
                                          ("voxel_size", float("nan")), ("min_points", 0), ("base_cut", -0.01)])
def test_bad_training_views_name_the_field(field, value):
    """A bad setting of the classifier's training views is refused when it is made, naming its own field (not the
    descriptor's name for it)."""
    from mks.apps.orc_models import TrainingViews
    from mks.errors import ConfigError

    with pytest.raises(ConfigError, match=rf"TrainingViews\.{field} must be"):
        TrainingViews(**{field: value})
