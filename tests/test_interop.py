"""Frames from and to numpy arrays and Open3D point clouds (legacy and tensor), every field round-tripped."""
from __future__ import annotations

import numpy as np
import pytest

from mks import Frame
from mks.errors import InputError


def _frame(rng, n=50):
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return Frame.from_numpy(xyz, rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8), normals=nrm.astype(np.float32),
                            intensity=rng.random(n), label=rng.integers(0, 9, n).astype(np.uint32),
                            curvature=rng.random(n).astype(np.float32), frame_id="camera")


def test_from_numpy_keywords_and_to_numpy_round_trip(rng):
    f = _frame(rng)
    assert f.names == ["x", "y", "z", "rgb", "normal_x", "normal_y", "normal_z", "intensity", "label", "curvature"]
    arrays = f.to_numpy()
    assert set(arrays) == {"xyz", "normals", "rgb", "intensity", "label", "curvature"}
    g = Frame.from_numpy(**arrays)
    for name in f.names:
        np.testing.assert_array_equal(g[name], f[name])
        assert g.schema[name] == f.schema[name]


def test_from_numpy_float_colours_and_organized_images(rng):
    f = Frame.from_numpy(np.zeros((2, 3, 3)), rgb=np.array([[0.0, 0.5, 1.0]] * 6), label=np.arange(6).reshape(2, 3))
    assert f.shape == (2, 3)
    assert f["rgb"][0].tolist() == [0, 128, 255]
    assert f["label"].tolist() == list(range(6))


def test_from_xyz_takes_rgb_too(rng):
    f = Frame.from_xyz(np.zeros((3, 3)), rgb=np.full((3, 3), 9, np.uint8))
    assert f["rgb"].tolist() == [[9, 9, 9]] * 3


@pytest.mark.parametrize("kw, match", [({"rgb": np.full((4, 3), 1.5)}, "in \\[0, 1\\]"),
                                       ({"rgb": np.zeros((4, 2))}, "rgb must have shape \\(4, 3\\)"),
                                       ({"normals": np.zeros((3, 3))}, "normals must have shape \\(4, 3\\)"),
                                       ({"intensity": np.zeros(5)}, "intensity must have shape \\(4,\\)")])
def test_from_numpy_bad_shapes_name_the_keyword(kw, match):
    with pytest.raises(InputError, match=match):
        Frame.from_numpy(np.zeros((4, 3)), **kw)


def test_legacy_open3d_round_trip(rng):
    o3d = pytest.importorskip("open3d")
    f = _frame(rng)
    with pytest.warns(UserWarning, match="intensity, label, curvature"):
        pcd = f.to_open3d()
    assert isinstance(pcd, o3d.geometry.PointCloud)
    np.testing.assert_array_equal(np.asarray(pcd.points), f.xyz.astype(np.float64))
    np.testing.assert_allclose(np.asarray(pcd.colors), f["rgb"] / 255.0)
    g = Frame.from_open3d(pcd, frame_id="camera")
    np.testing.assert_array_equal(g.xyz, f.xyz)
    np.testing.assert_array_equal(g.normals, f.normals)
    np.testing.assert_array_equal(g["rgb"], f["rgb"])
    assert g.frame_id == "camera"


def test_tensor_open3d_round_trips_every_field(rng):
    o3d = pytest.importorskip("open3d")
    f = _frame(rng)
    pcd = f.to_open3d(tensor=True)
    assert isinstance(pcd, o3d.t.geometry.PointCloud)
    assert set(pcd.point) == {"positions", "normals", "colors", "intensity", "label", "curvature"}
    g = Frame.from_open3d(pcd)
    assert sorted(g.names) == sorted(f.names)
    for name in f.names:
        np.testing.assert_array_equal(g[name], f[name])
        assert g[name].dtype == f[name].dtype, name


def test_open3d_legacy_cloud_made_by_open3d_itself(rng):
    o3d = pytest.importorskip("open3d")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.random((20, 3))))
    pcd.estimate_normals()
    f = Frame.from_open3d(pcd)
    assert f.has_normals and f.n == 20 and "rgb" not in f
    np.testing.assert_allclose(np.linalg.norm(f.normals, axis=1), 1.0, atol=1e-6)


def test_from_open3d_rejects_other_objects():
    pytest.importorskip("open3d")
    with pytest.raises(InputError, match="expected an Open3D PointCloud"):
        Frame.from_open3d(np.zeros((3, 3)))
