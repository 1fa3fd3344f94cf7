"""The tactile pad (analytic contact geometry) and render_views (viewpoints, ground truth, seeds)."""
from __future__ import annotations

import numpy as np
import pytest

from mks.errors import ConfigError, InputError
from mks.sim import Scene, SceneObject, StereoCamera, TactilePad, render_views, touch_pose
from mks.sim.poses import pose_from_xyz_rpy
from mks.sim.primitives import primitive_mesh

TOP = 0.5  # top face of the test block


def _block_scene() -> Scene:
    block = SceneObject("block", "box", primitive_mesh("box", size=[0.4, 0.4, 0.5]), pose_from_xyz_rpy([0, 0, 0.25]))
    ball = SceneObject("ball", "sphere", primitive_mesh("sphere", radius=0.05), pose_from_xyz_rpy([0.5, 0, 0.05]))
    return Scene([block, ball])


def _pad_down(x, y, z, tilt_deg=0.0) -> np.ndarray:
    """A pad at (x, y, z) facing down (+z of the pad = world -z), tilted about the world x axis."""
    return pose_from_xyz_rpy([x, y, z], [180.0 + tilt_deg, 0.0, 0.0])


def test_flat_press_gives_uniform_pressure():
    """Oracle: pressing a flat pad d into a flat face compresses every taxel by d: pressure = stiffness * d(mm)."""
    pad = TactilePad(pressure_noise=0.0)
    press = 0.0015
    f = pad.capture(_block_scene(), _pad_down(0.05, -0.02, TOP - press))
    assert f.shape == (10, 10) and f.finite_mask().all()
    np.testing.assert_allclose(f["pressure"], 25.0 * 1.5, rtol=1e-4)
    np.testing.assert_allclose(f["z"], TOP, atol=1e-6)
    np.testing.assert_allclose(f.normals, np.tile([0, 0, 1.0], (100, 1)), atol=1e-6)
    assert (f["object"] == 0).all() and (f["class"] == _block_scene().classes["box"]).all()
    # taxel points are the pad's grid projected on the face
    xy = np.column_stack([f["x"], f["y"]])
    assert np.ptp(xy[:, 0]) == pytest.approx(9 * 0.0025, abs=1e-6)


def test_tilted_press_pressure_is_linear_across_the_pad():
    """Oracle: a pad tilted by a about x: along its normal, the face is pitch tan(a) farther each row, so the
    compression (and pressure) is linear in the taxel's row with that slope."""
    pad = TactilePad(pressure_noise=0.0, rows=12, cols=4)
    f = pad.capture(_block_scene(), _pad_down(0.0, 0.0, TOP - 0.001, tilt_deg=8.0))
    p = f.image("pressure")
    contact = f.finite_mask().reshape(12, 4)
    assert contact.any() and not contact.all()
    rows = np.flatnonzero(contact.all(axis=1))
    slope = np.diff(p[rows, 0])
    expected = 25.0 * 1e3 * 0.0025 * np.tan(np.radians(8.0))
    np.testing.assert_allclose(np.abs(slope), expected, rtol=1e-3)
    assert (p[~contact] == 0).all()


def test_no_contact_above_the_surface():
    """Oracle: a pad 5 mm above the face touches nothing."""
    f = TactilePad().capture(_block_scene(), _pad_down(0.0, 0.0, TOP + 0.005))
    assert not f.finite_mask().any()
    assert (f["pressure"] == 0).all() and (f["object"] == -1).all()


def test_sphere_contact_patch_radius():
    """Oracle: a plane pressed p into a sphere of radius r touches a disc of radius sqrt(2 r p) (p << r); taxels
    within contact_tolerance of the surface count as touching, so p is the press plus that tolerance."""
    r, p = 0.05, 0.001
    pad = TactilePad(rows=31, cols=31, pitch=0.001, pressure_noise=0.0)
    f = pad.capture(_block_scene(), _pad_down(0.5, 0.0, 2 * r - p))
    n = f.finite_mask().sum()
    a = np.sqrt(2 * r * (p + pad.contact_tolerance))
    assert n == pytest.approx(np.pi * a ** 2 / 0.001 ** 2, rel=0.1)
    centre = f.image("pressure")[15, 15]
    assert centre == pytest.approx(25.0 * 1.0, rel=0.05)
    assert (f["object"][f.finite_mask()] == 1).all()


def test_touch_pose_presses_the_named_object():
    """Oracle: touch_pose puts the pad ``press`` beyond the first surface on the target."""
    scene = _block_scene()
    T = touch_pose(scene, "ball", press=0.002)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)
    assert T[2, 3] == pytest.approx(0.1 - 0.002, abs=2e-4)
    f = TactilePad(pressure_noise=0.0).capture(scene, T)
    assert f.finite_mask().any() and (f["object"][f.finite_mask()] == 1).all()
    with pytest.raises(InputError, match="no object"):
        touch_pose(scene, "cup")


def test_tactile_is_seeded_and_validated():
    scene = _block_scene()
    T = _pad_down(0.0, 0.0, TOP - 0.001)
    a, b = TactilePad().capture(scene, T, seed=3), TactilePad().capture(scene, T, seed=3)
    c = TactilePad().capture(scene, T, seed=4)
    np.testing.assert_array_equal(a["pressure"], b["pressure"])
    assert not np.array_equal(a["pressure"], c["pressure"])
    with pytest.raises(ConfigError, match="rows"):
        TactilePad(rows=0)
    with pytest.raises(ConfigError, match="pitch"):
        TactilePad(pitch=-1.0)


def test_render_views_of_a_library_object():
    """Oracle: every view sees only object 0 at the sampled distance, looking at the object's centre."""
    views = render_views("drill", 3, seed=5)
    assert len(views) == 3
    mesh_centre = None
    for f in views:
        assert f.is_organized and f.meta["objects"][0]["class"] == "drill"
        ids = np.unique(f["object"][f.finite_mask()])
        assert ids.tolist() == [0]
        assert f.finite_mask().sum() > 300
        if mesh_centre is None:
            from mks.sim import library_mesh
            mesh_centre = library_mesh("drill").bounds.mean(axis=0)
        v = f.meta["view"]
        assert np.linalg.norm(f.sensor_origin - mesh_centre) == pytest.approx(v["distance"], rel=1e-9)
        assert 10 <= v["elevation_deg"] <= 70
        np.testing.assert_allclose(f.T_frame_sensor[:3, 2],
                                   (mesh_centre - f.sensor_origin) / v["distance"], atol=1e-9)
    again = render_views("drill", 3, seed=5)
    np.testing.assert_array_equal(views[2].xyz, again[2].xyz)
    other = render_views("drill", 1, seed=6, sensor=StereoCamera(width=160, height=120, fx=120.0, fy=120.0))
    assert other[0].shape == (120, 160)
    with pytest.raises(ConfigError, match="n_views"):
        render_views("drill", 0)
    with pytest.raises(ConfigError, match="unknown library object"):
        render_views("spanner", 1)
