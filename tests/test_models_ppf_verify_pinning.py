"""The residual-weighted ("soft") inlier score and the pinning test of PPFDetector: a pose that keeps its score when
slid along the model's axes is explained by a longer surface than the object, and is not reported."""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mks.errors import ConfigError
from mks.models.ppf import MatchSettings, PPFDetector
from mks.models.ppf.detector import principal_axes
from mks.models.ppf.verify import verify_pose


def test_soft_score_against_brute_force(rng):
    """Oracle: the definition evaluated point by point with a brute-force nearest neighbour."""
    model = rng.uniform(-0.1, 0.1, size=(300, 3))
    normals = np.tile([0.0, 0.0, 1.0], (300, 1))
    scene = model + rng.normal(scale=0.004, size=model.shape)
    scene_n = normals.copy()
    scene_n[::7] = [1.0, 0.0, 0.0]  # disagreeing normals never count
    eps = 0.006
    ver = verify_pose(np.eye(4), model, normals, cKDTree(scene), scene_n, inlier_distance=eps,
                      normal_cos=math.cos(math.radians(30)), viewpoint=None, step=0.01)
    d = np.linalg.norm(model[:, None, :] - scene[None, :, :], axis=2)
    j = d.argmin(axis=1)
    dist = d[np.arange(len(model)), j]
    ok = (dist <= eps) & (scene_n[j] @ [0.0, 0.0, 1.0] >= math.cos(math.radians(30)))
    assert ver.score == pytest.approx(ok.mean())
    assert ver.soft == pytest.approx(np.sum(1.0 - (dist[ok] / eps) ** 2) / len(model))
    assert 0 < ver.soft < ver.score


def test_principal_axes_are_the_covariance_eigenvectors(rng):
    pts = rng.normal(size=(400, 3)) * [0.02, 0.1, 0.3]
    A = principal_axes(pts)
    np.testing.assert_allclose(A.T @ A, np.eye(3), atol=1e-12)
    assert abs(A[:, 2] @ [0.0, 0.0, 1.0]) > 0.99  # largest variance last
    assert abs(A[:, 0] @ [1.0, 0.0, 0.0]) > 0.99


def _rod(length: float, radius: float = 0.03) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=48)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))  # axis along x
    return m


def _view(mesh: trimesh.Trimesh, n: int, seed: int) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    return np.asarray(pts)


@pytest.mark.slow
def test_a_rod_inside_a_longer_pipe_is_refused_and_found_on_its_own():
    """Oracle: construction. A 0.3 m rod matches every stretch of a 1.2 m pipe of its radius equally well, so
    the pose is not pinned and nothing is reported; the same rod alone, with its end caps, is found where it is."""
    det = PPFDetector().fit(_rod(0.3))
    alone = det.detect(_view(_rod(0.3), 6000, 1), viewpoint=None)
    assert alone.instances, alone.best_rejected
    d = alone.instances[0]
    assert d.slide_drop is not None and d.slide_drop >= det.match_settings.min_slide_drop
    assert np.linalg.norm(d.T_scene_model[:3, 3]) < 0.01
    assert abs((d.T_scene_model[:3, :3] @ [1.0, 0.0, 0.0])[0]) > 0.99  # along the rod's axis

    pipe = det.detect(_view(_rod(1.2), 24000, 2), viewpoint=None)
    assert pipe.instances == []
    b = pipe.best_rejected
    assert b is not None and b.slide_drop is not None and b.slide_drop < det.match_settings.min_slide_drop
    # Without the test the pipe gives a confident "instance" somewhere along it.
    off = PPFDetector(match_settings=MatchSettings(min_slide_drop=0.0, min_margin=0.0)).fit(det.model_)
    assert off.detect(_view(_rod(1.2), 24000, 2), viewpoint=None).instances


def test_new_settings_are_checked():
    for bad in ({"min_slide_drop": -0.1}, {"min_slide_drop": 2.0}, {"slide_distance": 0.0},
                {"min_flip_margin": -1.0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            MatchSettings(**bad)
