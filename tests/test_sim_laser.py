"""The spinning laser: spindle geometry re-derived independently, planar box faces, range noise, organisation."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError
from mks.sim import Scene, SceneObject, SpinningLaser
from mks.sim.poses import pose_from_xyz_rpy
from mks.sim.primitives import primitive_mesh

# coarse settings keep the tests fast: 1 degree steps, 80 lines
FAST = dict(step_deg=1.0, spindle_speed_deg_s=90.0)

ROOM_C, ROOM_S = np.array([0.5, 0.2, 0.3]), np.array([6.0, 4.0, 3.0])
BOX_C, BOX_S, BOX_YAW = np.array([2.0, 0.5, -0.2]), np.array([0.6, 0.8, 0.5]), 25.0


def _scene() -> Scene:
    room = SceneObject("room", "wall", primitive_mesh("box", size=ROOM_S.tolist()), pose_from_xyz_rpy(ROOM_C))
    box = SceneObject("box", "box", primitive_mesh("box", size=BOX_S.tolist()),
                      pose_from_xyz_rpy(BOX_C, [0, 0, BOX_YAW]))
    return Scene([room, box])


T_WS = pose_from_xyz_rpy([0.3, -0.1, 0.2], [5.0, 10.0, 20.0])
T_SL = pose_from_xyz_rpy([0.02, 0.03, 0.05], [0.0, 0.0, 3.0])


def _box_planes(center, size, R):
    """(normal, offset) of the 6 faces: n . p = offset."""
    out = []
    for axis in range(3):
        for sign in (1, -1):
            n = sign * R[:, axis]
            out.append((n, n @ center + size[axis] / 2))
    return out


def _fit_plane(p):
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[2]
    resid = (p - c) @ n
    return n, n @ c, resid


def test_spindle_geometry_matches_independent_derivation():
    """Oracle: each return lies at its range along R_ws Rx(phi) R_sl (cos th, sin th, 0) from the laser origin
    R_ws Rx(phi) t_sl + t_ws, with phi read from the point's spindle_angle field and th from its column."""
    laser = SpinningLaser(**FAST, T_spindle_laser=T_SL).ideal()
    frame = laser.capture(_scene(), T_WS)
    L, B = laser.n_lines, laser.n_beams
    assert frame.shape == (L, B) == (80, 271)
    phi = frame["spindle_angle"].astype(np.float64)
    theta = np.tile(np.radians(np.linspace(-135, 135, B)), L)
    ok = frame.finite_mask()
    assert ok.mean() > 0.95  # a closed room: nearly every beam returns
    Rx = Rotation.from_rotvec(np.outer(phi, [1.0, 0.0, 0.0])).as_matrix()
    beam = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    d = np.einsum("ij,njk,kl,nl->ni", T_WS[:3, :3], Rx, T_SL[:3, :3], beam)
    o = np.einsum("ij,njk,k->ni", T_WS[:3, :3], Rx, T_SL[:3, 3]) + T_WS[:3, 3]
    expect = o + d * frame["range"].astype(np.float64)[:, None]
    np.testing.assert_allclose(frame.xyz[ok], expect[ok], atol=2e-5)
    # the spindle turns speed / rate per line, and keeps turning during each scan (3/4 of the period for 270 deg)
    ang = phi.reshape(L, B)
    step = np.radians(90.0 / 40.0)
    np.testing.assert_allclose(np.diff(ang[:, 0]), step, rtol=1e-5)
    np.testing.assert_allclose(ang[:, -1] - ang[:, 0], step * 0.75, rtol=1e-4)
    np.testing.assert_allclose(frame.meta["line_spindle_angle"], ang[:, 0], rtol=1e-6)
    t = frame["time"].reshape(L, B)
    np.testing.assert_allclose(t[1:, 0] - t[:-1, 0], 1 / 40.0, rtol=1e-5)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_box_faces_come_out_planar_and_in_place(noise):
    """Oracle: the box's and the room's faces are known planes; fitted planes match their normal and offset.

    With range noise sigma, the points scatter about each face by at most sigma (the incidence cosine helps).
    """
    laser = SpinningLaser(**FAST, T_spindle_laser=T_SL, range_noise=noise, range_resolution=0.0)
    frame = laser.capture(_scene(), T_WS, seed=2)
    # which face each beam hits, from the noise-free sweep (so that noise cannot move points across an edge)
    ideal = laser.ideal().capture(_scene(), T_WS)
    keep = frame.finite_mask() & ideal.finite_mask()
    R_box = pose_from_xyz_rpy(BOX_C, [0, 0, BOX_YAW])[:3, :3]
    for obj_id, planes in ((0, _box_planes(ROOM_C, ROOM_S, np.eye(3))), (1, _box_planes(BOX_C, BOX_S, R_box))):
        sel = keep & (frame["object"] == obj_id)
        p = frame.xyz[sel].astype(np.float64)
        p0 = ideal.xyz[sel].astype(np.float64)
        face = np.abs(np.stack([p0 @ n - off for n, off in planes], axis=1)).argmin(axis=1)
        seen = 0
        for k, (n, off) in enumerate(planes):
            q = p[face == k]
            if len(q) < 30:
                continue
            seen += 1
            n_fit, off_fit, resid = _fit_plane(q)
            if n_fit @ n < 0:
                n_fit, off_fit = -n_fit, -off_fit
            assert np.degrees(np.arccos(min(1.0, n_fit @ n))) < (0.01 if noise == 0 else 0.5)
            # distances to the true face: unbiased, and no wider than the range noise
            dist = q @ n - off
            assert abs(dist.mean()) < 1e-5 + 4 * noise / np.sqrt(len(q))
            assert dist.std() < max(noise, 1e-5)
            if noise == 0:
                assert abs(off_fit - off) < 1e-5 and resid.std() < 1e-5
        assert seen == (6 if obj_id == 0 else 3) or (obj_id == 1 and seen >= 2)


def test_range_noise_matches_the_model():
    """Oracle: against the ideal capture of the same beams, range residuals have std = range_noise (within 5 %)."""
    scene = _scene()
    sigma = 0.02
    noisy = SpinningLaser(**FAST, range_noise=sigma, range_resolution=0.0).capture(scene, T_WS, seed=5)
    ideal = SpinningLaser(**FAST).ideal().capture(scene, T_WS)
    both = noisy.finite_mask() & ideal.finite_mask()
    r = noisy["range"][both].astype(np.float64) - ideal["range"][both]
    assert both.sum() > 15000
    assert r.std() == pytest.approx(sigma, rel=0.05)
    assert abs(r.mean()) < 4 * sigma / np.sqrt(both.sum())


def test_default_hokuyo_settings_and_range_window():
    """Oracle: the UTM-30LX-EW's 270 degrees at 0.25 degrees is 1081 beams; half a turn at 30 deg/s and 40 Hz is
    240 lines; nothing beyond max_range returns."""
    laser = SpinningLaser()
    assert laser.n_beams == 1081 and laser.n_lines == 240
    far = Scene([SceneObject("far", "wall", primitive_mesh("box", size=[200.0, 200.0, 200.0]))])
    frame = SpinningLaser(step_deg=2.0, spindle_speed_deg_s=180.0, max_range=30.0).capture(far, np.eye(4))
    assert not frame.finite_mask().any()
    assert (frame["object"] == -1).all() and np.isnan(frame["range"]).all()


def test_laser_is_deterministic_and_validates_settings():
    scene = _scene()
    a = SpinningLaser(**FAST).capture(scene, T_WS, seed=1)
    b = SpinningLaser(**FAST).capture(scene, T_WS, seed=1)
    c = SpinningLaser(**FAST).capture(scene, T_WS, seed=2)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert not np.array_equal(a["range"], c["range"])
    with pytest.raises(ConfigError, match="fov_deg"):
        SpinningLaser(fov_deg=400)
    with pytest.raises(ConfigError, match="spindle_speed"):
        SpinningLaser(spindle_speed_deg_s=0)
    with pytest.raises(ConfigError, match="min_range"):
        SpinningLaser(min_range=40.0)
