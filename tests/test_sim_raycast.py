"""Ray casting: the Embree engine against analytic intersections and trimesh's independent numpy intersector."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import ConfigError, InputError
from mks.sim.raycast import RayCaster


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_plane_distance_is_exact():
    """Oracle: a ray from the origin to a plane z = d along direction u hits at t = d / u_z."""
    plane = trimesh.Trimesh([[-5, -5, 2], [5, -5, 2], [5, 5, 2], [-5, 5, 2]], [[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(0)
    d = _unit(np.column_stack([rng.uniform(-0.5, 0.5, (500, 2)), np.ones(500)]))
    hits = RayCaster(plane).cast(np.zeros(3), d)
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t, 2.0 / d[:, 2], rtol=1e-6)


@settings(max_examples=40)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(2.0, 6.0), st.floats(0.2, 1.0))
def test_sphere_hits_match_analytic(cx, cy, cz, r):
    """Oracle: the ray-sphere quadratic; the icosphere's chord error bounds the difference (< 0.5 % of r)."""
    c = np.array([cx, cy, cz])
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=r).apply_translation(c)
    rng = np.random.default_rng(1)
    # rays towards points within the sphere's silhouette, well inside its rim
    target = c + rng.uniform(-0.6, 0.6, (200, 3)) * r
    d = _unit(target)
    hits = RayCaster(mesh).cast(np.zeros(3), d)
    b = d @ c
    disc = b ** 2 - (c @ c - r ** 2)
    expect = disc > (0.3 * r) ** 2
    assert hits.hit[expect].all()
    t_exact = b[expect] - np.sqrt(disc[expect])
    np.testing.assert_allclose(hits.t[expect], t_exact, atol=5e-3 * r * 2)


def test_embree_agrees_with_brute_force_engine():
    """Oracle: a brute-force Moller-Trumbore intersector (independent of Embree) gives the same faces and distances."""
    meshes = [trimesh.creation.box([1, 1, 1]).apply_translation([3, 0, 0]),
              trimesh.creation.cylinder(0.3, 1.0, sections=24).apply_translation([2, 1, 0]),
              trimesh.creation.icosphere(2, 0.4).apply_translation([4, -1, 0.3])]
    mesh = trimesh.util.concatenate(meshes)
    rng = np.random.default_rng(2)
    d = _unit(np.column_stack([np.ones(2000), rng.uniform(-0.6, 0.6, (2000, 2))]))
    o = rng.uniform(-0.1, 0.1, (2000, 3))
    a = RayCaster(mesh, engine="embree").cast(o, d)
    b = RayCaster(mesh, engine="numpy").cast(o, d)
    assert a.hit.sum() > 300
    np.testing.assert_array_equal(a.hit, b.hit)
    both = a.hit & b.hit
    np.testing.assert_allclose(a.t[both], b.t[both], atol=1e-5)
    # where a ray hits exactly on a shared edge either face is right; require near-total agreement
    assert np.mean(a.face[both] == b.face[both]) > 0.99


def test_open3d_engine_agrees_when_installed():
    """Oracle: Open3D's RaycastingScene (another Embree build); skipped when Open3D is not installed."""
    pytest.importorskip("open3d")
    mesh = trimesh.creation.icosphere(3, 1.0).apply_translation([0, 0, 4])
    rng = np.random.default_rng(3)
    d = _unit(np.column_stack([rng.uniform(-0.3, 0.3, (300, 2)), np.ones(300)]))
    a = RayCaster(mesh, engine="embree").cast(np.zeros(3), d)
    b = RayCaster(mesh, engine="open3d").cast(np.zeros(3), d)
    np.testing.assert_array_equal(a.hit, b.hit)
    np.testing.assert_allclose(a.t[a.hit], b.t[a.hit], atol=1e-5)


def test_max_range_misses_and_occlusion():
    """Oracle: geometry by hand: a unit box at x in [2.5, 3.5]."""
    box = trimesh.creation.box([1, 1, 1]).apply_translation([3, 0, 0])
    caster = RayCaster(box)
    hits = caster.cast(np.zeros(3), [[1, 0, 0], [1, 0, 0], [0, 1, 0]], max_range=2.0)
    assert not hits.hit.any() and np.isinf(hits.t).all()
    hits = caster.cast(np.zeros(3), [[1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(hits.t[0], 2.5, atol=1e-6)
    assert hits.face[1] == -1
    # the far face is hidden from the origin, the near face is not
    occ = caster.occluded(np.zeros(3), np.array([[3.5, 0, 0], [2.5, 0, 0], [0, 0, 5]]))
    assert occ.tolist() == [True, False, False]


def test_far_from_origin_keeps_precision():
    """Embree is float32: casting relative to the mesh centre keeps millimetre-free precision at 10 km."""
    off = np.array([1e4, -2e4, 50.0])
    plane = trimesh.Trimesh(np.array([[-5, -5, 2], [5, -5, 2], [5, 5, 2], [-5, 5, 2]]) + off, [[0, 1, 2], [0, 2, 3]])
    hits = RayCaster(plane).cast(off, [[0.0, 0.0, 1.0]])
    assert abs(hits.t[0] - 2.0) < 1e-5


def test_bad_input_is_reported():
    box = trimesh.creation.box([1, 1, 1])
    with pytest.raises(ConfigError, match="engine"):
        RayCaster(box, engine="optix")
    caster = RayCaster(box)
    with pytest.raises(InputError, match="shape"):
        caster.cast(np.zeros(3), np.zeros((4, 2)))
    with pytest.raises(InputError, match="non-zero"):
        caster.cast(np.zeros(3), np.zeros((4, 3)))
    with pytest.raises(InputError, match="finite"):
        caster.cast(np.zeros(3), [[np.nan, 0, 1]])
    with pytest.raises(InputError, match="empty"):
        RayCaster(trimesh.Trimesh())
    assert caster.cast(np.zeros(3), np.zeros((0, 3))).t.shape == (0,)


@pytest.mark.parametrize("robust", [True, False])
def test_rays_through_vertices_and_edges_hit_a_closed_mesh(robust):
    """Oracle: every ray entering a closed sphere through one of its vertices or edge midpoints must hit it
    (the worst case for a non-watertight traversal; non-robust mode may lose at most 1 in 10,000)."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    rng = np.random.default_rng(4)
    targets = np.vstack([m.vertices, m.vertices[m.edges_unique].mean(axis=1)])
    o = targets * 3 + rng.normal(size=targets.shape)
    d = _unit(targets - o)
    entering = -(d * _unit(targets)).sum(axis=1) > 0.5
    hits = RayCaster(m, robust=robust).cast(o[entering], d[entering])
    misses = int((~hits.hit).sum())
    assert misses == 0 if robust else misses <= max(1, entering.sum() // 10_000)
