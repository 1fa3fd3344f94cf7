"""Hough shape models: the accumulator against a brute-force count, and shapes of known parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mks.errors import ConfigError, InputError
from mks.models.hough import HoughSettings, hemisphere_directions, hough_shapes, line_accumulator


def test_line_accumulator_matches_brute_force(rng):
    p = rng.uniform(-1, 1, (40, 2))
    acc, theta, rho_min = line_accumulator(p, distance_step=0.1, angle_bins=12)
    brute = np.zeros_like(acc)
    for x, y in p:
        for k in range(12):
            t = k * math.pi / 12
            brute[k, int(math.floor((x * math.cos(t) + y * math.sin(t) - rho_min) / 0.1))] += 1
    np.testing.assert_array_equal(acc, brute)
    np.testing.assert_allclose(theta, np.arange(12) * math.pi / 12)
    assert acc.sum() == 40 * 12


def test_two_lines_among_clutter(rng):
    t = rng.uniform(-1, 1, 300)
    a = np.column_stack([t, 0.5 * t + 0.2]) + rng.normal(0, 0.002, (300, 2))
    b = np.column_stack([np.full(200, -0.3), rng.uniform(-1, 1, 200)]) + rng.normal(0, 0.002, (200, 2))
    clutter = rng.uniform(-1, 1, (100, 2))
    shapes = hough_shapes(np.vstack([a, b, clutter]) + [5.0, -3.0], HoughSettings(shape="line", min_votes=80))
    assert len(shapes) == 2
    first, second = shapes  # most inliers first
    # y = 0.5 x + 0.2 moved by (5, -3): normal (-0.5, 1) / |.|, rho = n . (5, 0.2 - 3)
    n = np.array([-0.5, 1.0]) / math.hypot(0.5, 1.0)
    s = np.sign(first.params["normal"] @ n)
    np.testing.assert_allclose(s * first.params["normal"], n, atol=5e-3)
    assert s * first.params["rho"] == pytest.approx(n @ [5.0, -2.8], abs=5e-3)
    assert len(first.inliers) >= 290 and np.mean(first.inliers < 300) > 0.97
    np.testing.assert_allclose(np.abs(second.params["normal"]), [1, 0], atol=5e-3)
    assert abs(abs(second.params["rho"]) - 4.7) < 5e-3
    d = first.to_dict()
    assert d["shape"] == "line" and d["inliers"] == len(first.inliers)


def test_circles_of_two_radii(rng):
    ang = rng.uniform(0, 2 * np.pi, 300)
    c1 = np.column_stack([0.3 + 0.2 * np.cos(ang), -0.1 + 0.2 * np.sin(ang)])
    ang = rng.uniform(0, 2 * np.pi, 200)
    c2 = np.column_stack([-0.5 + 0.1 * np.cos(ang), 0.4 + 0.1 * np.sin(ang)])
    pts = np.vstack([c1, c2, rng.uniform(-1, 1, (60, 2))]) + rng.normal(0, 0.001, (560, 2))
    shapes = hough_shapes(pts, HoughSettings(shape="circle", radius_min=0.05, radius_max=0.25, radius_step=0.01,
                                             distance_step=0.01, min_votes=60))
    assert len(shapes) == 2
    got = sorted(shapes, key=lambda h: -h.params["radius"])
    np.testing.assert_allclose(got[0].params["center"], [0.3, -0.1], atol=2e-3)
    assert got[0].params["radius"] == pytest.approx(0.2, abs=2e-3)
    np.testing.assert_allclose(got[1].params["center"], [-0.5, 0.4], atol=2e-3)
    assert got[1].params["radius"] == pytest.approx(0.1, abs=2e-3)
    assert got[0].rms < 0.003


def test_planes_of_a_box_corner(rng):
    floor = np.column_stack([rng.uniform(0, 1, (800, 2)), np.full(800, 0.1)])
    wall = np.column_stack([rng.uniform(0, 1, 500), np.full(500, 0.9), rng.uniform(0.1, 1, 500)])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    pts = np.vstack([floor, wall]) @ R.T + rng.normal(0, 0.001, (1300, 3))
    shapes = hough_shapes(pts, HoughSettings(shape="plane", min_votes=200, directions=3000))
    assert len(shapes) == 2
    n0, n1 = (R @ [0, 0, 1.0]), (R @ [0, 1.0, 0])
    for sh, n, d, count in ((shapes[0], n0, -0.1, 800), (shapes[1], n1, -0.9, 500)):
        s = 1.0 if sh.params["normal"] @ n > 0 else -1.0
        np.testing.assert_allclose(s * sh.params["normal"], n, atol=3e-3)
        assert s * sh.params["d"] == pytest.approx(d, abs=3e-3)
        assert abs(len(sh.inliers) - count) <= 25  # floor points within 1 cm of the wall go to either


def test_table_plane_agrees_with_ransac(shared_data):
    """A real Kinect scene: the largest Hough plane is the table RANSAC finds (an independent algorithm)."""
    import mks.io
    from mks.geometry.ransac import fit_plane

    f = mks.io.read(shared_data / "pcl" / "table_scene_mug_stereo_textured.pcd")
    p = np.asarray(f.xyz, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)][::10]
    h = hough_shapes(p, HoughSettings(shape="plane", max_shapes=1, distance_step=0.01, threshold=0.01))[0]
    r = fit_plane(p, threshold=0.01, seed=0)
    n_r = np.asarray(r.model[:3])
    s = 1.0 if h.params["normal"] @ n_r > 0 else -1.0
    assert math.degrees(math.acos(min(1.0, s * h.params["normal"] @ n_r))) < 2.0
    assert abs(s * h.params["d"] - r.model[3]) < 0.01
    assert len(h.inliers) > 0.5 * len(p)


def test_hemisphere_and_bad_input():
    d = hemisphere_directions(500)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d[:, 2].min() >= 0
    with pytest.raises(ConfigError):
        HoughSettings(shape="ellipse")
    with pytest.raises(ConfigError):
        HoughSettings(radius_min=0.5, radius_max=0.1)
    with pytest.raises(InputError):
        hough_shapes(np.zeros((10, 2)), HoughSettings(shape="plane"))
    with pytest.raises(ConfigError):
        hough_shapes(np.array([[0, 0], [1e6, 1e6]] * 3, dtype=float), HoughSettings(shape="line",
                                                                                    distance_step=1e-6, min_votes=3))
    assert hough_shapes(np.full((5, 3), np.nan)) == []


def test_kernel_hough_kind_finds_floor_and_wall():
    """The bundled spec with a ``kind = "hough"`` model: the planes of the simulated work site include the
    floor (z = 0) and the wall (its plane x = 1.6 - 0.075 faces the camera, drc.toml)."""
    from mks.sensors.kernel import Kernel
    from mks.sensors.spec import HoughModelSpec, example_path

    with Kernel.load(example_path("hough-planes")) as kernel:
        assert isinstance(kernel.models["planes"], HoughModelSpec)
        res = kernel.run_task()
    shapes = res.matches["planes"]
    assert len(shapes) >= 2 and all(s["shape"] == "plane" for s in shapes)

    def plane_like(n, d):
        return any(abs(abs(np.dot(s["normal"], n)) - 1) < 0.01 and abs(abs(s["d"]) - d) < 0.02 for s in shapes)

    assert plane_like([0, 0, 1], 0.0)
    assert plane_like([1, 0, 0], 1.525)


def test_spec_rejects_bad_hough_model(tmp_path):
    from mks.sensors.kernel import Kernel

    spec = tmp_path / "bad.toml"
    spec.write_text('[spec]\nname = "x"\n[physical.c]\ndriver = "sim"\n[physical.c.params]\nsensor = "rgbd"\n'
                    'scene = "drc"\n[models.m]\nkind = "hough"\nsensor = "c"\nshape = "ellipse"\n')
    with pytest.raises(ConfigError, match="shape"):
        Kernel.load(spec)
