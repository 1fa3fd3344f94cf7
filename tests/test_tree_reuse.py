"""One spatial index, passed down: algorithms given a prebuilt k-d tree answer as without one and build none.

Oracles: the same call without ``tree=`` (identical results), and the build counter of
:mod:`mks.spatial.kdtree`, whose expected counts follow from the clouds each call looks at.
"""
from __future__ import annotations

import numpy as np
import pytest

import mks.io
from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.clustering import EuclideanClustering, euclidean_clusters
from mks.geometry.icp import icp
from mks.geometry.normals import estimate_normals, estimate_normals_array
from mks.models.ppf import PPFDetector
from mks.spatial.kdtree import KDIndex, build_tree, check_tree, count_tree_builds, tree_builds


def _plane_and_bump(rng, n=3000):
    xy = rng.uniform(-1, 1, (n, 2))
    z = 0.2 * np.exp(-4 * (xy ** 2).sum(axis=1)) + rng.normal(0, 1e-3, n)
    return np.column_stack([xy, z])


def test_counter_and_check_tree(rng):
    P = rng.uniform(size=(50, 3))
    before = tree_builds()
    with count_tree_builds() as built:
        tree = build_tree(P)
        KDIndex(P, backend="scipy")
    assert built() == 2 and tree_builds() == before + 2
    assert check_tree(KDIndex(P, backend="scipy"), 50).n == 50
    with pytest.raises(InputError, match="indexes 50 points, but 49"):
        check_tree(tree, 49)
    with pytest.raises(InputError, match="cKDTree"):
        check_tree(object(), 50)


def test_normals_with_a_tree_are_the_same_and_build_nothing(rng):
    P = _plane_and_bump(rng)
    P[7] = np.nan  # the tree indexes the finite rows
    tree = build_tree(P[np.isfinite(P).all(axis=1)])
    for kw in ({"k": 12}, {"radius": 0.08}, {"radius": 0.08, "max_nn": 10}):
        ref, ref_c = estimate_normals_array(P, **kw)
        with count_tree_builds() as built:
            got, got_c = estimate_normals_array(P, tree=tree, **kw)
        assert built() == 0, kw
        np.testing.assert_allclose(got, ref, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(got_c, ref_c, atol=1e-12, equal_nan=True)
    frame = Frame.from_xyz(P)
    with count_tree_builds() as built:
        out = estimate_normals(frame, k=12, tree=tree)
    assert built() == 0
    np.testing.assert_allclose(out.normals, estimate_normals(frame, k=12).normals, atol=1e-6, equal_nan=True)
    with pytest.raises(InputError, match="tree indexes"):
        estimate_normals_array(P, k=12, tree=build_tree(P[10:20]))


def test_clustering_with_a_tree(rng):
    P = np.concatenate([rng.normal(c, 0.02, (200, 3)) for c in ((0, 0, 0), (1, 0, 0), (0, 1, 0))])
    tree = build_tree(P)
    with count_tree_builds() as built:
        a = euclidean_clusters(P, tolerance=0.05, tree=tree)
        b = EuclideanClustering(tolerance=0.05, dbscan=True, min_samples=4).fit(P, tree=tree).labels_
    assert built() == 0
    np.testing.assert_array_equal(a, euclidean_clusters(P, tolerance=0.05))
    np.testing.assert_array_equal(b, EuclideanClustering(tolerance=0.05, dbscan=True, min_samples=4).fit(P).labels_)


def test_icp_with_a_tree(rng):
    target = _plane_and_bump(rng)
    normals, _ = estimate_normals_array(target, k=12, viewpoint=(0, 0, 5))
    T = np.eye(4)
    T[:3, 3] = [0.01, -0.02, 0.005]
    source = target[::3] - T[:3, 3]
    tree = build_tree(target)
    ref = icp(source, target, target_normals=normals, max_correspondence_distance=0.1)
    with count_tree_builds() as built:
        got = icp(source, target, target_normals=normals, max_correspondence_distance=0.1, tree=tree)
    assert built() == 0
    np.testing.assert_allclose(got.T_target_source, ref.T_target_source, atol=1e-12)
    np.testing.assert_allclose(got.T_target_source[:3, 3], T[:3, 3], atol=2e-3)
    # Without normals and without a tree, one tree serves the normal estimation and the matching.
    with count_tree_builds() as built:
        icp(source, target, max_correspondence_distance=0.1, max_iterations=3)
    assert built() == 1
    bad = target.copy()
    bad[0] = np.nan
    with pytest.raises(InputError, match="all-finite target"):
        icp(source, bad, target_normals=normals, tree=tree)


@pytest.fixture(scope="module")
def bunnies(shared_data):
    return mks.io.read(shared_data / "pcl" / "bun0.pcd"), mks.io.read(shared_data / "pcl" / "bun4.pcd")


def test_tree_builds_per_detect_call(bunnies):
    """bun4 has no normals: they are estimated on the dense level through its tree, which ICP and verification
    share; the dense points whose normals failed are dropped, and that smaller cloud gets one tree of its own.
    Before the index was passed down, this call built 8 trees."""
    model, scene = bunnies
    det = PPFDetector().fit(model)
    with count_tree_builds() as built:
        res = det.detect(scene)
    assert res.instances
    assert res.tree_builds == built() == 2
    # A scene with its own normals: one tree over it (orienting them) and one over its dense level.
    normals, _ = estimate_normals_array(scene.xyz, k=12)
    with_normals = np.hstack([np.asarray(scene.xyz, dtype=np.float64), normals])
    res = det.detect(with_normals)
    assert res.tree_builds == 2
    res = det.detect(with_normals, tree=build_tree(with_normals[:, :3]))
    assert res.tree_builds == 1
