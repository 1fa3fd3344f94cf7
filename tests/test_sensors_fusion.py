"""Fusion: frames into the base frame, precision coerced to the coarser, camera features by projection.

Oracles: hand-computed transforms and rounding (numpy), a per-point pinhole projection written out in a loop
(brute force), and an explicit Sobel convolution.
"""
from __future__ import annotations

import numpy as np
import pytest

import mks.io
from mks.frame import Frame
from mks.schema import FieldSchema
from mks.sensors.fusion import edge_strength, fuse, project_features
from mks.sensors.kernel import Kernel
from mks.sensors.spec import parse_spec
from mks.sim.poses import look_at
from mks.transform import from_rotation_translation


def _frame(pts, res, intensity=None, imax=np.inf, frame_id="s"):
    sch = [FieldSchema(c, "float64", unit="m", resolution=res) for c in "xyz"]
    fields = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    if intensity is not None:
        fields["intensity"] = intensity
        sch.append(FieldSchema("intensity", "float32", valid_min=0, valid_max=imax, resolution=1.0 if
                               np.isfinite(imax) and imax > 255 else 0.0))
    return Frame(fields, schema=sch, frame_id=frame_id)


def test_fuse_coerces_to_the_coarser_precision(rng):
    """Laser: 1 mm, intensity 0..1000 in steps of 1; stereo: 1 cm, intensity 0..255 at full precision.
    Fused: x y z at 1 cm for every row; intensity in 0..255, steps of 1 (laser's 700 clipped to 255)."""
    a = rng.uniform(-1, 1, (50, 3))
    b = rng.uniform(-1, 1, (30, 3))
    laser = _frame(a, 0.001, np.linspace(0, 1000, 50).astype(np.float32), 1000.0, "laser")
    stereo = _frame(b, 0.01, np.linspace(0, 250, 30).astype(np.float32), 255.0, "stereo")
    T_l = from_rotation_translation(np.eye(3), [0.5, 0, 0])
    T_s = from_rotation_translation(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]), [0, 0, 1])
    out = fuse([laser, stereo], [T_l, T_s], base_frame="base")
    assert out.frame_id == "base" and out.n == 80
    for c in "xyz":
        assert out.schema[c].resolution == 0.01
    expect = np.vstack([a + [0.5, 0, 0], b @ T_s[:3, :3].T + [0, 0, 1]])
    np.testing.assert_allclose(out.xyz, np.round(expect / 0.01) * 0.01, atol=1e-12)
    fi = out.schema["intensity"]
    assert (fi.valid_min, fi.valid_max, fi.resolution) == (0.0, 255.0, 1.0)
    want = np.round(np.clip(np.r_[np.linspace(0, 1000, 50), np.linspace(0, 250, 30)], 0, 255))
    np.testing.assert_allclose(out["intensity"], want.astype(np.float32), atol=1e-4)
    assert out.meta["sources"] == [("laser", 50), ("stereo", 30)]


def test_fuse_keeps_common_fields_and_names_missing():
    a = Frame.from_xyz(np.zeros((2, 3)), fields={"rgb": np.zeros((2, 3), dtype=np.uint8)})
    b = Frame.from_xyz(np.ones((3, 3)))
    out = fuse([a, b], [np.eye(4), np.eye(4)])
    assert out.names == ["x", "y", "z"] and out.n == 5
    with pytest.raises(Exception, match=r"lacks \['rgb'\]"):
        fuse([a, b], [np.eye(4), np.eye(4)], fields=["x", "y", "z", "rgb"])


def test_kernel_fusion_infers_and_delivers_the_coarser_vector(tmp_path, rng):
    """The fused sensor's output vector, known before any data flows, is the coarser schema, and the frames
    it delivers carry exactly it."""
    mks.io.write(Frame.from_xyz(rng.random((10, 3))), tmp_path / "a.npz")
    mks.io.write(Frame.from_xyz(rng.random((8, 3))), tmp_path / "b.npz")
    fine = [{"name": c, "dtype": "float64", "resolution": 0.001} for c in "xyz"]
    coarse = [{"name": c, "dtype": "float64", "resolution": 0.02} for c in "xyz"]
    doc = {"physical": {"laser": {"driver": "file", "params": {"path": "a.npz"}, "output": fine},
                        "stereo": {"driver": "file", "params": {"path": "b.npz"}, "output": coarse,
                                   "pose": {"translation": [0, 0, 1]}}},
           "logical": {"fused": {"inputs": ["laser", "stereo"], "program": "fuse"}}}
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    vec = k.output_vector("fused")
    assert [vec[c].resolution for c in "xyz"] == [0.02] * 3
    out = k.acquire("fused")
    assert out.schema == vec
    assert np.allclose(out.xyz / 0.02, np.round(out.xyz / 0.02), atol=1e-9)


def _pinhole_loop(points_base, T_base_cam, K, h, w):
    """Brute force: per point, into the camera, z > 0, u = fx x/z + cx, v = fy y/z + cy, rounded pixel."""
    T_cam_base = np.linalg.inv(T_base_cam)
    out = []
    for p in points_base:
        q = T_cam_base @ np.r_[p, 1.0]
        if q[2] <= 0:
            out.append(None)
            continue
        u = K[0, 0] * q[0] / q[2] + K[0, 2]
        v = K[1, 1] * q[1] / q[2] + K[1, 2]
        c, r = int(np.rint(u)), int(np.rint(v))
        out.append((r, c) if 0 <= r < h and 0 <= c < w else None)
    return out


def test_project_features_matches_brute_force_pinhole(rng):
    """Colour of each 3-D point = the image pixel it projects to; points outside the image are dropped."""
    h, w = 48, 64
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    T_base_cam = look_at([0.2, -0.1, 2.0], [0.0, 0.0, 0.0], up=[0, 1, 0])
    rows, cols = np.mgrid[0:h, 0:w]
    rgb = np.stack([rows * 5, cols * 3, (rows + cols) % 256], axis=-1).astype(np.uint8).reshape(-1, 3)
    image = Frame({"rgb": rgb}, shape=(h, w), frame_id="cam")
    pts = np.column_stack([rng.uniform(-1.5, 1.5, 400), rng.uniform(-1.5, 1.5, 400), np.zeros(400)])
    cloud = Frame.from_xyz(pts, frame_id="base")
    out = project_features(cloud, image, K=K, T_base_cloud=np.eye(4), T_base_camera=T_base_cam,
                           occlusion_tolerance=None)
    want = _pinhole_loop(pts, T_base_cam, K, h, w)
    seen = [i for i, rc in enumerate(want) if rc is not None]
    assert 50 < len(seen) < 400
    np.testing.assert_array_equal(out.source_index, seen)
    np.testing.assert_array_equal(out["rgb"], [rgb[want[i][0] * w + want[i][1]] for i in seen])
    kept = project_features(cloud, image, K=K, T_base_cloud=np.eye(4), T_base_camera=T_base_cam,
                            occlusion_tolerance=None, drop_unseen=False)
    assert kept.n == 400 and kept["seen"].sum() == len(seen)


def test_project_features_occlusion():
    """Two points on one viewing ray: only the nearer takes the pixel's colour."""
    K = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    image = Frame({"intensity": np.arange(100, dtype=np.float32)}, shape=(10, 10))
    cloud = Frame.from_xyz(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.1, 0.0, 2.0]]))
    out = project_features(cloud, image, K=K, T_base_cloud=np.eye(4), T_base_camera=np.eye(4),
                           fields=("intensity",), occlusion_tolerance=0.05)
    assert out.source_index.tolist() == [0, 2]
    # (0, 0, 1) -> pixel (4.5, 4.5) rounds to (4, 4) (banker's rounding of .5); (0.1, 0, 2) -> u = 5.
    assert out["intensity"].tolist() == [44.0, 45.0]


def _sobel_loop(img):
    """Explicit Sobel with edge replication, per pixel."""
    kx = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=float)
    p = np.pad(img, 1, mode="edge")
    out = np.zeros_like(img, dtype=float)
    for r in range(img.shape[0]):
        for c in range(img.shape[1]):
            win = p[r:r + 3, c:c + 3]
            out[r, c] = np.hypot((win * kx).sum(), (win * kx.T).sum())
    return out


def test_edge_strength_is_sobel_magnitude(rng):
    img = rng.random((9, 11)).astype(np.float32)
    np.testing.assert_allclose(edge_strength(img), _sobel_loop(img), rtol=1e-5, atol=1e-5)


def test_camera_and_laser_integration_in_the_kernel(tmp_path, rng):
    """A laser cloud and a camera image, both file sensors with poses: 'project' attaches the pixel intensity
    and its edge strength to each laser point the camera sees (oracle: the brute-force pinhole)."""
    h, w = 40, 50
    img = np.zeros((h, w), dtype=np.float32)
    img[:, 25:] = 1.0  # a vertical step edge
    mks.io.write(Frame({"intensity": img.reshape(-1)}, shape=(h, w)), tmp_path / "cam.npz")
    pts_laser = np.column_stack([rng.uniform(-0.8, 0.8, 300), rng.uniform(-0.6, 0.6, 300), np.zeros(300)])
    mks.io.write(Frame.from_xyz(pts_laser), tmp_path / "laser.npz")
    T_base_cam = look_at([0.0, 0.0, 1.5], [0, 0, 0], up=[0, 1, 0])
    K = [40.0, 40.0, 24.5, 19.5]
    doc = {
        "physical": {
            "laser": {"driver": "file", "params": {"path": "laser.npz"}, "pose": {"translation": [0, 0, 0.0]},
                      "output": ["x", "y", "z"]},
            "camera": {"driver": "file", "params": {"path": "cam.npz"}, "pose": {"matrix": T_base_cam.tolist()},
                       "output": ["intensity"]},
        },
        "logical": {
            "edges": {"inputs": ["camera"], "program": "edges"},
            "coloured": {"inputs": {"cloud": "laser", "image": "edges"}, "program": "project",
                         "params": {"fields": ["intensity", "edge"], "K": K}},
        },
    }
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    assert list(k.output_vector("coloured")) == ["x", "y", "z", "intensity", "edge"]
    out = k.acquire("coloured")
    Km = np.array([[40.0, 0, 24.5], [0, 40.0, 19.5], [0, 0, 1]])
    want = _pinhole_loop(pts_laser, T_base_cam, Km, h, w)
    seen = [i for i, rc in enumerate(want) if rc is not None]
    np.testing.assert_array_equal(out.source_index, seen)
    edge = _sobel_loop(img)
    np.testing.assert_allclose(out["intensity"], [img[want[i]] for i in seen])
    np.testing.assert_allclose(out["edge"], [edge[want[i]] for i in seen], atol=1e-5)
    assert out["edge"].max() > 0 and (out["edge"] == 0).any()
