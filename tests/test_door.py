"""The door and door-handle detector: its handle model against the simulator's mesh, poses on synthetic walls
against their construction, ambiguous scenes reported not found, and seeded DRC scenes right or not found."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError, InputError
from mks.models.door import (DoorGeometry, DoorSettings, detect_door, handle_offset, handle_points,
                             handle_template)
from mks.transform import rotation_angle_deg, transform_points

G = DoorGeometry()


def _pose(yaw_deg, xyz):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def _grid(x0, x1, z0, z1, step):
    x, z = np.meshgrid(np.arange(x0, x1, step), np.arange(z0, z1, step))
    return x.ravel(), z.ravel()


def synthetic_wall(T_world_door, *, face=1, recess=0.055, gap=0.025, handle=True, noise=0.002, step=0.006,
                   seed=0, second_leaf=None):
    """Points of a wall with a closed door (door frame ``T_world_door``), seen from the ``face`` side: the wall
    face ``recess`` in front of the leaf, gaps of ``gap`` around it, and the lever handle; ``second_leaf``: the
    x of a second leaf (without a handle) in the same wall."""
    rng = np.random.default_rng(seed)
    t2 = G.thickness / 2
    starts = [0.0] + ([] if second_leaf is None else [second_leaf])
    x, z = _grid(-1.2, max(starts) + G.width + 1.2, 0.0, 2.4, step)
    out = z > G.height + gap
    for x0 in starts:
        out |= (x < x0 - gap) | (x > x0 + G.width + gap)
    if len(starts) == 2:
        out = (z > G.height + gap) | ~np.any([(x >= x0 - gap) & (x <= x0 + G.width + gap) for x0 in starts], axis=0)
    parts = [np.c_[x[out], np.full(out.sum(), t2 + recess), z[out]]]
    for x0 in starts:
        x, z = _grid(x0, x0 + G.width, 0.0, G.height, step)
        parts.append(np.c_[x, np.full(x.shape, t2), z])
    if handle:
        h = handle_points(G, spacing=0.003)
        on_lever = np.abs(h[:, 1] - G.lever_offset) <= G.lever_radius + 1e-9
        h = h[~on_lever | (h[:, 1] >= G.lever_offset)]          # the lever's front half is what a sensor sees
        parts.append(transform_points(handle_offset(G, 1), h))
    p = np.concatenate(parts)
    p[:, 1] *= face                                              # the -y face mirrors the +y one
    p += rng.normal(0.0, noise, p.shape)
    viewpoint = transform_points(T_world_door, np.array([[G.width / 2, face * 3.0, 1.6]]))[0]
    return transform_points(T_world_door, p), viewpoint


def test_handle_template_matches_the_simulators_door_mesh():
    """The handle model's height map against the library door's mesh, ray cast straight at its +y face."""
    from mks.sim.objects import library_mesh
    from mks.sim.raycast import RayCaster

    mesh = library_mesh("door", width=G.width, height=G.height)
    cell = 0.005
    tmpl, r0, c0 = handle_template(G, cell=cell)
    rows, cols = np.indices(tmpl.shape)
    u = (cols - c0) * cell + G.handle_x
    z = (rows - r0) * cell + G.handle_height
    # (a tenth of a millimetre off the cell centres, which fall on the mesh's vertices and edges)
    origins = np.c_[u.ravel() + 1e-4, np.full(u.size, 1.0), z.ravel() + 1e-4]
    dirs = np.tile([0.0, -1.0, 0.0], (u.size, 1))
    hits = RayCaster(mesh).cast(origins, dirs)
    cast = (1.0 - np.asarray(hits.t) - G.thickness / 2).reshape(tmpl.shape)
    # Cells on the boundary of a part sample its edge; the rest agree to a few millimetres. A few rays around
    # the rose pass through the mesh (the union leaves a crack where the rose meets the leaf).
    seen = np.isfinite(cast)
    assert seen.mean() > 0.9
    assert (np.abs(cast - tmpl)[seen] < 0.003).mean() > 0.9
    assert cast[seen].max() == pytest.approx(tmpl.max(), abs=0.002)
    # The lever points from the rose towards the hinges (-x): most of its cells lie at negative u.
    lever = seen & (cast > G.lever_offset)
    assert (u[lever] < G.handle_x).mean() > 0.8


def test_handle_correlation_matches_brute_force():
    """The FFT correlation of the handle search against a direct Pearson correlation over the seen cells."""
    from mks.models.door import _match_handle

    rng = np.random.default_rng(3)
    H = rng.normal(size=(14, 20))
    W = (rng.random(H.shape) > 0.2).astype(float)
    t = rng.random((4, 6))
    got = _match_handle(H, W, t, coverage=0.5)
    assert got.shape == (14 - 4 + 1, 20 - 6 + 1)
    for r in range(got.shape[0]):
        for c in range(got.shape[1]):
            seen = W[r:r + 4, c:c + 6] > 0
            if seen.sum() < 0.5 * t.size:
                assert got[r, c] == -1.0
                continue
            want = np.corrcoef(H[r:r + 4, c:c + 6][seen], t[seen])[0, 1]
            assert got[r, c] == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("yaw, face", [(90.0, 1), (-30.0, 1), (200.0, -1)])
def test_synthetic_door_pose_matches_its_construction(yaw, face):
    T = _pose(yaw, (1.3, -0.7, 0.0))
    pts, vp = synthetic_wall(T, face=face)
    res = detect_door(pts, viewpoint=vp)
    assert res.door_found and res.handle_found, res.reason
    assert res.face == face
    assert rotation_angle_deg(res.T_scene_door, T) < 0.5
    c = np.array([G.width / 2, 0.0, G.height / 2, 1.0])
    assert np.linalg.norm((res.T_scene_door @ c - T @ c)[:3]) < 0.005
    T_handle = T @ handle_offset(G, face)
    assert np.linalg.norm(res.T_scene_handle[:3, 3] - T_handle[:3, 3]) < 0.005
    assert np.allclose(res.T_scene_handle, res.T_scene_door @ handle_offset(G, face))


def test_flush_featureless_door_is_not_found():
    pts, vp = synthetic_wall(_pose(0.0, (0, 0, 0)), recess=0.0, gap=0.0)
    res = detect_door(pts, viewpoint=vp)
    assert not res.door_found and not res.handle_found
    assert res.T_scene_door is None and res.reason


def test_door_without_a_handle_is_not_found():
    """Without the handle the hinge side is unknown (a 180 degree ambiguity): not found, never a guess."""
    pts, vp = synthetic_wall(_pose(45.0, (0.5, 0.2, 0)), handle=False)
    res = detect_door(pts, viewpoint=vp)
    assert res.leaf is not None                                  # the leaf itself was seen
    assert not res.door_found and not res.handle_found and res.T_scene_door is None
    assert res.handle_score < DoorSettings().min_handle_score or "rival" in res.reason


def test_two_door_wide_leaves_are_ambiguous():
    pts, vp = synthetic_wall(_pose(0.0, (0, 0, 0)), second_leaf=2.0)
    res = detect_door(pts, viewpoint=vp)
    assert not res.door_found and "ambiguous" in res.reason


def test_bad_input_is_a_clear_error():
    pts, vp = synthetic_wall(_pose(0.0, (0, 0, 0)))
    with pytest.raises(InputError, match="viewpoint"):
        detect_door(pts, viewpoint=[0.0, np.nan, 1.0])
    with pytest.raises(InputError, match="up"):
        detect_door(pts, viewpoint=vp, up=(0, 0, 0))
    with pytest.raises(InputError):
        detect_door(np.zeros((0, 3)), viewpoint=vp)
    with pytest.raises(ConfigError, match="column"):
        DoorSettings(column=0.0)
    with pytest.raises(ConfigError, match="smooth"):
        DoorSettings(smooth=2)
    with pytest.raises(ConfigError, match="handle"):
        DoorGeometry(handle_inset=2.0)
    with pytest.raises(ConfigError, match="face"):
        handle_offset(G, 0)


def _sim_view(seed):
    from mks.sim import RGBDCamera, load_scene, look_at

    scene = load_scene("drc", seed=seed)
    frame = RGBDCamera().capture(scene, look_at(scene.view["eye"], scene.view["target"]), seed=seed)
    return scene, np.asarray(frame.xyz[frame.finite_mask()], dtype=np.float64), np.asarray(frame.sensor_origin)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 7, 15])
def test_drc_door_and_handle_right_or_not_found(seed):
    """On the DRC work site (640x480 RGB-D, 3 m from the door): right within 5 deg and 1 cm, or not found."""
    from mks.apps.orc_door import true_handle_pose

    scene, pts, vp = _sim_view(seed)
    res = detect_door(pts, viewpoint=vp)
    T = np.asarray(scene.object("door").T_world_object)
    if res.door_found:
        c = np.array([G.width / 2, 0.0, G.height / 2, 1.0])
        assert rotation_angle_deg(res.T_scene_door, T) < 5
        assert np.linalg.norm((res.T_scene_door @ c - T @ c)[:3]) < 0.01
    if res.handle_found:
        Th = true_handle_pose(T, vp)
        assert rotation_angle_deg(res.T_scene_handle, Th) < 5
        assert np.linalg.norm(res.T_scene_handle[:3, 3] - Th[:3, 3]) < 0.01
    assert res.door_found == res.handle_found


@pytest.mark.slow
def test_door_entries_report_keys():
    from mks.apps.orc_door import door_entries

    scene, pts, vp = _sim_view(0)
    entries = door_entries(pts, vp, scene)
    assert [e["object"] for e in entries] == ["door", "door_handle"]
    for e in entries:
        assert {"object", "class", "found"} <= set(e)
        if e["found"]:
            assert {"T_world_object", "score", "error"} <= set(e)
            assert set(e["error"]) == {"rotation_deg", "translation_m"}
            assert np.asarray(e["T_world_object"]).shape == (4, 4)
        else:
            assert "best_rejected_score" in e
    # Without a door in the scene: both listed as not found, with the best rejected score.
    far = pts[pts[:, 0] < 1.0]
    missing = door_entries(far, vp, scene)
    assert [e["found"] for e in missing] == [False, False]
    assert all(isinstance(e["best_rejected_score"], float) for e in missing)
