"""Simulated RGB-D, stereo and image cameras: analytic geometry, the noise models, dropouts, ground truth, seeds.

Images are small (160x120) to keep the tests fast.
"""
from __future__ import annotations

import numpy as np
import pytest

from mks.errors import ConfigError, InputError
from mks.sim import Camera, RGBDCamera, Scene, SceneObject, StereoCamera, look_at
from mks.sim.poses import T_BODY_OPTICAL, optical_from_body, pose_from_xyz_rpy
from mks.sim.primitives import paint, primitive_mesh
from mks.sim.rgbd import depth_edges

SMALL = dict(width=160, height=120, fx=131.25, fy=131.25)


def _obj(name, cls, kind, T=None, color=(200, 100, 50), **params):
    mesh = paint(primitive_mesh(kind, **params), color)
    return SceneObject(name, cls, mesh, np.eye(4) if T is None else T)


def _wall_scene(distance: float, size: float = 40.0) -> Scene:
    """A plane facing the camera at the origin, which looks along world +x (optical z)."""
    T = pose_from_xyz_rpy([distance, 0, 0], [0, -90, 0])  # plane normal +z turned to -x
    return Scene([_obj("wall", "wall", "plane", T, size=[size, size])])


def _camera_pose_x() -> np.ndarray:
    return optical_from_body(np.eye(4))  # at the origin, looking along +x


def _depth(frame) -> np.ndarray:
    """Depth along the optical axis of each pixel (NaN where there is no return)."""
    T = np.linalg.inv(frame.T_frame_sensor)
    p = frame.xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return p[:, 2]


@pytest.mark.parametrize("d", [0.8, 2.0, 3.7])
def test_rgbd_plane_at_known_distance_has_that_depth_everywhere(d):
    """Oracle: a fronto-parallel plane at distance d has depth z = d at every pixel (ideal sensor)."""
    frame = RGBDCamera(**SMALL).ideal().capture(_wall_scene(d), _camera_pose_x())
    z = _depth(frame)
    assert frame.shape == (120, 160) and frame.is_organized
    assert np.isfinite(z).all()
    np.testing.assert_allclose(z, d, atol=2e-6 * d)
    # and every point lies on the plane x = d in the world
    np.testing.assert_allclose(frame.xyz[:, 0], d, atol=2e-6 * d)


def test_rgbd_range_limits_and_quantisation():
    """Oracle: the range window of the model, and rounding of depth to 1 mm steps."""
    near = RGBDCamera(**SMALL).ideal().capture(_wall_scene(0.3), _camera_pose_x())
    far = RGBDCamera(**SMALL).ideal().capture(_wall_scene(5.0), _camera_pose_x())
    assert not near.finite_mask().any() and not far.finite_mask().any()
    cam = RGBDCamera(**SMALL, depth_noise=0.0, edge_dropout=0.0, grazing_dropout=0.0, rgb_noise=0.0)
    z = _depth(cam.capture(_wall_scene(1.23456), _camera_pose_x()))
    np.testing.assert_allclose(z, 1.235, atol=1e-5)


def test_rgbd_noise_std_grows_with_z_squared():
    """Oracle: the model sigma_z = k z^2; sample std over ~19k pixels per distance within 4 %."""
    k = 1.5e-3
    cam = RGBDCamera(**SMALL, depth_noise=k, depth_resolution=0.0, edge_dropout=0.0, grazing_dropout=0.0)
    stds = []
    for d in (1.0, 2.0, 4.0):
        z = _depth(cam.capture(_wall_scene(d), _camera_pose_x(), seed=7))
        z = z[np.isfinite(z)]
        assert abs(z.mean() - d) < 4 * k * d * d / np.sqrt(len(z))  # unbiased
        stds.append(z.std())
        assert stds[-1] == pytest.approx(k * d * d, rel=0.04)
    # quadrupling per doubling of z: the z^2 law itself
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.06)
    assert stds[2] / stds[1] == pytest.approx(4.0, rel=0.06)


def test_rgbd_sphere_points_lie_on_the_sphere_within_noise():
    """Oracle: |p - c| = r for every return, to within 4 sigma of the depth noise plus the mesh's chord error."""
    c, r = np.array([1.6, 0.1, -0.05]), 0.3
    scene = Scene([_obj("ball", "sphere", "sphere", pose_from_xyz_rpy(c), radius=r)])
    cam = RGBDCamera(**SMALL, depth_resolution=0.0, edge_dropout=0.0, grazing_dropout=0.0)
    frame = cam.capture(scene, _camera_pose_x(), seed=3)
    p = frame.finite().xyz.astype(np.float64)
    assert len(p) > 500
    resid = np.linalg.norm(p - c, axis=1) - r
    # tessellation error: how far inside the true sphere the mesh's faces come (at their centres)
    m = scene.objects[0].world_mesh()
    chord = r - np.min(np.einsum("ij,ij->i", m.face_normals, m.triangles[:, 0] - c))
    sigma = cam.depth_sigma(1.6)
    # depth noise is along the ray, so the radial residual is at most the depth error
    assert np.abs(resid).max() < 4.5 * sigma + chord + 1e-4
    assert abs(resid.mean()) < chord + 0.2 * sigma
    ideal = cam.ideal().capture(scene, _camera_pose_x())
    q = ideal.finite().xyz.astype(np.float64)
    assert np.abs(np.linalg.norm(q - c, axis=1) - r).max() < chord + 1e-5


def test_rgbd_grazing_surfaces_drop_out():
    """Oracle: the ramp model: none lost below grazing_start_deg, all lost beyond grazing_end_deg."""
    def plane_at(angle_deg):
        # a plane through (2, 0, 0) tilted about the world z axis: incidence ~ angle_deg near the centre
        T = pose_from_xyz_rpy([2, 0, 0], [0, -90, 0])
        R = pose_from_xyz_rpy([0, 0, 0], [0, 0, angle_deg])
        T = pose_from_xyz_rpy([2, 0, 0]) @ R @ pose_from_xyz_rpy([-2, 0, 0]) @ T
        return Scene([_obj("p", "plane", "plane", T, size=[3.0, 3.0])])
    cam = RGBDCamera(width=40, height=30, fx=300, fy=300, edge_dropout=0.0, grazing_start_deg=60,
                     grazing_end_deg=80)
    f30 = cam.capture(plane_at(30), _camera_pose_x(), seed=1)
    f89 = cam.capture(plane_at(86), _camera_pose_x(), seed=1)
    f70 = cam.capture(plane_at(70), _camera_pose_x(), seed=1)
    assert f30.finite_mask().all()
    assert not f89.finite_mask().any()
    assert 0.25 < f70.finite_mask().mean() < 0.75  # about half at the ramp's middle


def test_rgbd_projector_shadows_exactly_where_the_projector_is_blocked():
    """Oracle: a segment-box slab test: a wall pixel is shadowed iff the line to the projector crosses the box."""
    box_c, box_s = np.array([1.2, 0.0, 0.0]), np.array([0.2, 0.3, 0.3])
    scene = Scene([_wall_scene(2.5).objects[0],
                   _obj("box", "box", "box", pose_from_xyz_rpy(box_c), size=box_s.tolist())])
    cam = RGBDCamera(**SMALL).ideal()
    T = _camera_pose_x()
    with_shadow = cam.capture(scene, T)
    no_shadow = RGBDCamera(**SMALL, projector_offset=(0, 0, 0)).ideal().capture(scene, T)
    assert no_shadow.finite_mask().all()
    projector = T[:3, :3] @ np.array([0.075, 0, 0]) + T[:3, 3]
    p = no_shadow.xyz.astype(np.float64)
    lo, hi = box_c - box_s / 2, box_c + box_s / 2
    vec = p - projector
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - projector) / vec, (hi - projector) / vec
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    blocked = (tmax >= tmin) & (tmin < 1 - 1e-6) & (tmax > 0)
    assert 50 < blocked.sum() < 2000
    # pixels on the shadow boundary may go either way by a hair: allow 1 % of the image
    assert np.mean(blocked == ~with_shadow.finite_mask()) > 0.99


def test_depth_edges_mark_discontinuities_only():
    """Oracle: a hand-made depth image with one step and one hole."""
    z = np.full((6, 8), 2.0)
    z[:, 4:] = 3.0
    z[0, 0] = np.inf
    e = depth_edges(z, 0.04)
    assert e[:, 3].all() and e[:, 4].all()
    assert e[0, 1] and e[1, 0] and not e[0, 0]
    assert not e[2:, :3].any() and not e[:, 5:].any()


def test_stereo_plane_depth_and_quantisation():
    """Oracle: z = f B / d with d the rounded true disparity (ideal: exact; quantised: d to 1/16 px)."""
    cam = StereoCamera(**SMALL)
    d = 2.2
    z = _depth(cam.ideal().capture(_wall_scene(d), _camera_pose_x()))
    u = np.tile(np.arange(160), 120)
    disp = cam.fx * cam.baseline / d
    visible = u - disp >= 0  # the right camera sees these
    assert np.isfinite(z[visible]).all() and not np.isfinite(z[~visible]).any()
    np.testing.assert_allclose(z[visible], d, rtol=1e-6)
    q = StereoCamera(**SMALL, disparity_noise=0.0, grazing_dropout=0.0, rgb_noise=0.0)
    zq = _depth(q.capture(_wall_scene(d), _camera_pose_x()))
    fb = q.fx * q.baseline
    np.testing.assert_allclose(zq[visible], fb / (np.round(disp * 16) / 16), rtol=1e-6)


def test_stereo_depth_error_follows_disparity_noise():
    """Oracle: first-order error propagation sigma_z = z^2 sigma_d / (f B) (within 6 %), so std ratio ~ z^2."""
    cam = StereoCamera(**SMALL, disparity_noise=0.2, disparity_step=0.0, grazing_dropout=0.0, max_disparity=200.0)
    stds = {}
    for d in (1.0, 2.0):
        z = _depth(cam.capture(_wall_scene(d), _camera_pose_x(), seed=11))
        z = z[np.isfinite(z)]
        stds[d] = z.std()
        assert stds[d] == pytest.approx(cam.depth_sigma(d), rel=0.06)
    assert stds[2.0] / stds[1.0] == pytest.approx(4.0, rel=0.1)


def test_stereo_half_occlusion_is_missing():
    """Oracle: wall pixels hidden from the right camera (baseline along +x optical) by a box get no depth."""
    box_c = np.array([1.0, 0.0, 0.0])
    scene = Scene([_wall_scene(2.0).objects[0], _obj("box", "box", "box", pose_from_xyz_rpy(box_c),
                                                     size=[0.1, 0.2, 0.2])])
    T = _camera_pose_x()
    f = StereoCamera(**SMALL).ideal().capture(scene, T)
    obj = f.image("object")
    # the right camera looks past the box's right side: the wall just left of the box in the left image is
    # hidden from it, by the disparity difference f B (1/z_box - 1/z_wall) = 4.9 px
    rows = slice(55, 65)
    box_cols = np.flatnonzero((obj[rows] == 1).all(axis=0))
    assert len(box_cols) > 5
    ok = f.finite_mask().reshape(120, 160)[rows]
    assert not ok[:, box_cols[0] - 4: box_cols[0]].any()
    assert ok[:, box_cols[0] - 8: box_cols[0] - 6].all() and ok[:, box_cols[-1] + 1: box_cols[-1] + 4].all()


def test_ground_truth_ids_match_independent_ray_hits():
    """Oracle: casting the pixel rays with the brute-force numpy engine gives the same object per return."""
    scene = Scene([
        _wall_scene(3.0, size=6.0).objects[0],
        _obj("ball", "sphere", "sphere", pose_from_xyz_rpy([2.0, 0.3, 0.1]), radius=0.25, sections=16),
        _obj("box", "box", "box", pose_from_xyz_rpy([2.2, -0.4, -0.1], [0, 0, 30]), size=[0.3, 0.3, 0.5]),
    ])
    scene = Scene([o for o in scene.objects], classes={"wall": 5, "sphere": 7})
    T = _camera_pose_x()
    cam = RGBDCamera(width=48, height=36, fx=40.0, fy=40.0).ideal()
    frame = cam.capture(scene, T)
    origin, rays = T[:3, 3], cam.intrinsics.rays() @ T[:3, :3].T
    truth = scene.cast(origin, rays, engine="numpy")
    ok = frame.finite_mask()
    assert ok.sum() > 1000
    agree = frame["object"][ok] == truth.object[ok]
    assert agree.mean() > 0.995
    assert set(np.unique(frame["object"])) == {-1, 0, 1, 2} or set(np.unique(frame["object"])) == {0, 1, 2}
    np.testing.assert_array_equal(frame["class"][ok], scene.object_class_ids[frame["object"][ok]])
    assert scene.classes["wall"] == 5 and scene.classes["sphere"] == 7
    assert (frame["object"][~ok] == -1).all() and (frame["class"][~ok] == -1).all()
    # ground-truth poses travel with the frame
    assert [o["name"] for o in frame.meta["objects"]] == ["wall", "ball", "box"]
    np.testing.assert_allclose(frame.meta["objects"][1]["T_world_object"], scene.objects[1].T_world_object)
    assert frame.frame_id == "world"
    np.testing.assert_allclose(frame.T_frame_sensor, T)


@pytest.mark.parametrize("sensor", [RGBDCamera(**SMALL), StereoCamera(**SMALL), Camera(**SMALL)])
def test_captures_are_deterministic_under_a_seed(sensor):
    """Oracle: identical seeds give identical frames; another seed gives other noise."""
    scene = Scene([_wall_scene(2.0).objects[0],
                   _obj("ball", "sphere", "sphere", pose_from_xyz_rpy([1.5, 0, 0]), radius=0.2)])
    T = _camera_pose_x()
    a, b, c = (sensor.capture(scene, T, seed=s) for s in (4, 4, 5))
    for name in a.names:
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["rgb"], c["rgb"])


def test_camera_frame_is_an_image_with_intrinsics_and_ground_truth():
    """Oracle: the RGB-D camera with the same intrinsics sees the same objects; a point projects to its pixel."""
    c = np.array([2.0, -0.2, 0.15])
    scene = Scene([_wall_scene(3.0).objects[0],
                   _obj("ball", "sphere", "sphere", pose_from_xyz_rpy(c), color=(10, 200, 30), radius=0.2)])
    T = _camera_pose_x()
    img = Camera(**SMALL, rgb_noise=0.0).capture(scene, T)
    assert not img.has_xyz and img.is_organized and img.shape == (120, 160)
    assert set(img.names) == {"rgb", "object", "class"}
    intr = img.meta["intrinsics"]
    assert intr["width"] == 160 and intr["fx"] == 131.25
    depth = RGBDCamera(**SMALL, projector_offset=(0, 0, 0)).ideal().capture(scene, T)
    np.testing.assert_array_equal(img["object"], depth["object"])
    # project the sphere's centre with K: that pixel sees the sphere, coloured green
    K = np.asarray(intr["K"])
    p = np.linalg.inv(T) @ np.append(c, 1.0)
    u, v = (K @ p[:3])[:2] / p[2]
    assert img.image("object")[round(v), round(u)] == 1
    rgb = img.image("rgb")[round(v), round(u)].astype(int)
    assert rgb[1] > 150 and rgb[0] < 40


def test_roi_captures_only_what_is_inside():
    """Oracle: the full ideal frame restricted to the box equals the aimed frame; fewer rays are cast."""
    scene = Scene([_wall_scene(3.0).objects[0],
                   _obj("ball", "sphere", "sphere", pose_from_xyz_rpy([2.0, 0.0, 0.0]), radius=0.3)])
    T = _camera_pose_x()
    cam = RGBDCamera(**SMALL).ideal()
    full = cam.capture(scene, T)
    roi = (np.array([1.5, -0.4, -0.4]), np.array([2.5, 0.4, 0.4]))
    aimed = cam.capture(scene, T, roi=roi)
    assert aimed.meta["rays_cast"] < full.meta["rays_cast"] / 2
    inside = full.finite_mask() & np.all((full.xyz >= roi[0]) & (full.xyz <= roi[1]), axis=1)
    np.testing.assert_array_equal(aimed.finite_mask(), inside)
    np.testing.assert_array_equal(aimed.xyz[inside], full.xyz[inside])
    with pytest.raises(InputError, match="roi"):
        cam.capture(scene, T, roi=([1, 1, 1], [0, 0, 0]))


def test_look_at_poses():
    """Oracle: the optical z axis points at the target, x is level (no roll), and body = optical rotated."""
    eye, target = np.array([1.0, 2.0, 1.5]), np.array([-0.5, 0.3, 0.2])
    T = look_at(eye, target)
    f = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(T[:3, 2], f, atol=1e-12)
    assert abs(T[2, 0]) < 1e-12 and T[2, 1] < 0  # x level; y (image down) points down in the world
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    B = look_at(eye, target, optical=False)
    np.testing.assert_allclose(B @ T_BODY_OPTICAL, T, atol=1e-12)
    np.testing.assert_allclose(B[:3, 0], f, atol=1e-12)
    with pytest.raises(InputError):
        look_at(eye, eye)


def test_bad_sensor_settings_are_reported():
    with pytest.raises(ConfigError, match="min_range"):
        RGBDCamera(min_range=5.0, max_range=1.0)
    with pytest.raises(ConfigError, match="width"):
        RGBDCamera(width=0)
    with pytest.raises(ConfigError, match="baseline"):
        StereoCamera(baseline=-0.1)
    with pytest.raises(ConfigError, match="grazing"):
        RGBDCamera(grazing_start_deg=80, grazing_end_deg=70)
    with pytest.raises(ConfigError, match="seed"):
        RGBDCamera(**SMALL).capture(_wall_scene(2.0), _camera_pose_x(), seed=-1)
    with pytest.raises(InputError, match="T_world_sensor"):
        RGBDCamera(**SMALL).capture(_wall_scene(2.0), np.eye(3))
