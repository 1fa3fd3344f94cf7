"""Horizontal surfaces and the stairs model: synthetic stairs with known treads, and the simulator's rubble scene."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mks.errors import ConfigError
from mks.geometry.horizontal import (HorizontalSettings, StairsSettings, fit_stairs, horizontal_surfaces,
                                     segment_horizontal)


def _stairs_cloud(rng, steps=4, rise=0.17, run=0.3, width=0.8, spacing=0.01, noise=0.002, x0=1.0):
    """Tread tops, risers and a ground patch in front, sampled on a grid, with normals from the construction."""
    pts, nrm = [], []
    for i in range(steps):
        x = np.arange(x0 + i * run, x0 + (i + 1) * run, spacing)
        y = np.arange(-width / 2, width / 2, spacing)
        X, Y = np.meshgrid(x, y)
        pts.append(np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, (i + 1) * rise)]))
        nrm.append(np.tile([0.0, 0.0, 1.0], (X.size, 1)))
        z = np.arange(i * rise, (i + 1) * rise, spacing)
        Y, Z = np.meshgrid(y, z)
        pts.append(np.column_stack([np.full(Y.size, x0 + i * run), Y.ravel(), Z.ravel()]))
        nrm.append(np.tile([-1.0, 0.0, 0.0], (Y.size, 1)))
    x = np.arange(-0.5, x0 - 0.05, spacing)
    X, Y = np.meshgrid(x, np.arange(-1, 1, spacing))
    pts.append(np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)]))
    nrm.append(np.tile([0.0, 0.0, 1.0], (X.size, 1)))
    p = np.vstack(pts)
    p[:, 2] += rng.normal(0, noise, len(p))
    return p, np.vstack(nrm)


def test_treads_of_synthetic_stairs(rng):
    p, n = _stairs_cloud(rng)
    labels, surfaces = horizontal_surfaces(p, normals=n)
    heights = sorted(s.height for s in surfaces)
    np.testing.assert_allclose(heights, [0.0, 0.17, 0.34, 0.51, 0.68], atol=1e-3)
    # Risers are vertical: never labelled.
    assert np.all(labels[np.abs(n[:, 0]) > 0.5] == -1)
    tread = min(surfaces, key=lambda s: abs(s.height - 0.34))
    assert tread.area == pytest.approx(0.3 * 0.8, rel=0.1)
    assert tread.tilt_deg < 1.0
    np.testing.assert_allclose(tread.extent[:, 0], [1.3, 1.59], atol=0.011)
    st = fit_stairs(surfaces)
    assert st is not None and len(st.treads) == 4
    np.testing.assert_allclose(st.heights, [0.17, 0.34, 0.51, 0.68], atol=1e-3)
    assert st.rise == pytest.approx(0.17, abs=1e-3) and st.depth == pytest.approx(0.3, abs=0.005)
    np.testing.assert_allclose(st.direction, [1, 0, 0], atol=0.02)


def test_estimated_normals_and_tilted_up(rng):
    """The same stairs rotated: with the rotated up vector, the same treads come back."""
    from scipy.spatial.transform import Rotation

    p, _ = _stairs_cloud(rng, steps=3)
    R = Rotation.from_euler("xy", [30, -20], degrees=True).as_matrix()
    up = R @ [0.0, 0.0, 1.0]
    seg = segment_horizontal(p @ R.T, HorizontalSettings(up=tuple(up)))
    heights = sorted(s.height for s in seg.surfaces)
    np.testing.assert_allclose(heights, [0.0, 0.17, 0.34, 0.51], atol=2e-3)
    assert seg.stairs is not None and seg.stairs.rise == pytest.approx(0.17, abs=2e-3)


def test_no_stairs_among_unrelated_surfaces():
    from mks.geometry.horizontal import HorizontalSurface

    def surf(i, h, xy, axis=(0.0, 1.0, 0.0), length=1.0, width=0.3):
        c = np.array([*xy, h])
        return HorizontalSurface(i, h, np.array([0, 0, 1.0]), 0.1, np.stack([c, c]), c, 100, 0.0,
                                 np.array(axis), length, width)

    treads = [surf(0, 0.18, (0, 0)), surf(1, 0.36, (0.3, 0)), surf(2, 0.54, (0.6, 0.1))]
    st = fit_stairs(treads)
    assert st.treads == [0, 1, 2] and st.depth == pytest.approx(0.3)
    np.testing.assert_allclose(st.direction, [1, 0, 0])
    # Heights rise like stairs but the surfaces jump sideways by metres, turn, or one is a wide floor.
    assert fit_stairs([surf(0, 0.0, (0, 0)), surf(1, 0.18, (0, 3)), surf(2, 0.36, (4, 0))]) is None
    assert fit_stairs([treads[0], surf(1, 0.36, (0.3, 0), axis=(1.0, 0, 0))]) is None
    assert fit_stairs([surf(0, 0.0, (0, 0), width=5.0), treads[0]]) is None
    with pytest.raises(ConfigError):
        StairsSettings(min_rise=0.3, max_rise=0.2)
    with pytest.raises(ConfigError):
        HorizontalSettings(max_tilt_deg=95)
    with pytest.raises(ConfigError):
        HorizontalSettings(up=(0, 0, 0))


def test_rubble_scene_stair_treads_within_1cm():
    """The bundled rubble scene through the simulated RGB-D camera: treads at (i + 1) * rise of the stairs."""
    from mks.sim import RGBDCamera, load_scene, look_at

    scene = load_scene("rubble", seed=0)
    cam = RGBDCamera(width=320, height=240, fx=262.5, fy=262.5)
    frame = cam.capture(scene, look_at(scene.view["eye"], scene.view["target"]), seed=0)
    seg = segment_horizontal(frame, HorizontalSettings(min_points=60))
    st = seg.stairs
    assert st is not None and len(st.treads) >= 3
    base = scene.object("stairs").T_world_object[2, 3]
    rise, run = 0.18, 0.28  # rubble.toml
    for h in st.heights:
        k = round((h - base) / rise)
        assert k >= 1 and abs(h - base - k * rise) < 0.01
    assert abs(st.rise - rise) < 0.01 and abs(st.depth - run) < 0.02
    # The tread points are the stairs' own.
    stairs_id = scene.index("stairs")
    for t in st.treads:
        assert np.mean(frame["object"][seg.labels == t] == stairs_id) > 0.95


def test_cli_segment_horizontal(tmp_path, rng):
    import mks.io
    from mks.cli import main
    from mks.frame import Frame

    p, n = _stairs_cloud(rng, steps=3)
    src = tmp_path / "stairs.pcd"
    mks.io.write(Frame.from_numpy(p, normals=n), src)
    out, js = tmp_path / "seg.pcd", tmp_path / "seg.json"
    assert main(["segment", str(src), str(out), "--method", "horizontal", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["method"] == "horizontal" and len(d["segments"]) == 4
    for s in d["segments"]:
        assert {"height", "normal", "area", "extent"} <= set(s)
    assert d["stairs"]["steps"] == 3 and abs(d["stairs"]["rise"] - 0.17) < 2e-3
    seg = mks.io.read(out)["segment"]
    assert seg.dtype == np.int32 and seg.max() == 3
    assert main(["segment", str(src), str(out), "--method", "planes", "--max-tilt", "5", "--force"]) == 2


def test_kernel_stairs_example_matches_the_treads():
    """The bundled spec: program horizontal_surfaces feeds the stairs model; its matches are the treads of the
    simulated stairs, each at (k + 1) * 0.18 m within 1 cm."""
    from mks.sensors.kernel import Kernel
    from mks.sensors.spec import example_path

    with Kernel.load(example_path("stairs")) as kernel:
        res = kernel.run_task()
        rows = kernel.acquire("surfaces")
    treads = rows.select(np.asarray(rows["tread"]) >= 0)
    assert treads.n >= 3
    h = np.asarray(treads["height"], dtype=np.float64)
    assert np.all(np.abs(h - 0.18 * np.round(h / 0.18)) < 0.01)
    assert np.allclose(treads["rise"], 0.18, atol=0.01) and np.allclose(treads["depth"], 0.28, atol=0.02)
    assert len(res.matches["tread"]) == treads.n
