"""Primitives, the surface union, and the procedural library (sizes in metres, model frames, distinctiveness)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import ConfigError
from mks.sim import objects as lib
from mks.sim.primitives import Part, primitive_contains, primitive_mesh, union_mesh
from mks.sim.poses import pose_from_xyz_rpy


@pytest.mark.parametrize("kind, params, volume", [
    ("box", {"size": [0.3, 0.2, 0.1]}, 0.3 * 0.2 * 0.1),
    ("cylinder", {"radius": 0.1, "height": 0.4}, np.pi * 0.01 * 0.4),
    ("sphere", {"radius": 0.2}, 4 / 3 * np.pi * 0.008),
    ("cone", {"radius": 0.1, "height": 0.3}, np.pi * 0.01 * 0.3 / 3),
    ("torus", {"radius": 0.2, "tube": 0.05}, 2 * np.pi ** 2 * 0.2 * 0.0025),
    ("capsule", {"radius": 0.05, "height": 0.2}, np.pi * 0.0025 * 0.2 + 4 / 3 * np.pi * 0.05 ** 3),
])
def test_primitive_meshes_are_closed_with_the_analytic_volume(kind, params, volume):
    """Oracle: the closed-form volumes (tessellation loses under 1.5 %)."""
    m = primitive_mesh(kind, **params)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(volume, rel=0.015)


def _winding_number(mesh: trimesh.Trimesh, q: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed mesh at points q (Van Oosterom-Strackee solid angles); 1 inside."""
    tri = mesh.triangles[None, :, :, :] - q[:, None, None, :]
    a, b, c = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    num = np.einsum("pfk,pfk->pf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("pfk,pfk->pf", a, b) * lc + np.einsum("pfk,pfk->pf", b, c) * la
           + np.einsum("pfk,pfk->pf", c, a) * lb)
    return np.arctan2(num, den).sum(axis=1) / (2 * np.pi)


@settings(max_examples=20)
@given(st.sampled_from(["box", "cylinder", "sphere", "cone", "torus", "capsule"]), st.integers(0, 10_000))
def test_inside_tests_agree_with_the_mesh(kind, seed):
    """Oracle: the winding number of the closed mesh, for points more than 4 mm from the analytic surface
    (the facets and the analytic shape differ by their chord error, under 0.5 mm here)."""
    params = {"box": {"size": [0.3, 0.2, 0.1]}, "cylinder": {"radius": 0.1, "height": 0.3},
              "sphere": {"radius": 0.15}, "cone": {"radius": 0.1, "height": 0.3},
              "torus": {"radius": 0.15, "tube": 0.05}, "capsule": {"radius": 0.06, "height": 0.2}}[kind]
    m = primitive_mesh(kind, sections=24, **params)
    rng = np.random.default_rng(seed)
    q = rng.uniform(m.bounds[0] - 0.02, m.bounds[1] + 0.02, (60, 3))
    far = primitive_contains(kind, q, margin=0.004, **params) == primitive_contains(kind, q, margin=-0.004, **params)
    ours = primitive_contains(kind, q, **params)
    theirs = _winding_number(m, q) > 0.5
    np.testing.assert_array_equal(ours[far], theirs[far])


def test_union_drops_exactly_the_hidden_faces():
    """Oracle: every kept face's centroid is outside the other parts; the visible area is the analytic one."""
    a = Part("box", {"size": [0.2, 0.2, 0.2]})
    b = Part("box", {"size": [0.2, 0.2, 0.2]}, pose_from_xyz_rpy([0.1, 0.0, 0.0]))
    m = union_mesh([a, b], max_edge=0.005)
    c = m.triangles_center
    assert not (a.contains(c, margin=1e-4) | b.contains(c, margin=1e-4)).any()
    # union of two cubes overlapping by half: a 0.3 x 0.2 x 0.2 box (coplanar overlaps kept once)
    assert m.area == pytest.approx(2 * (0.3 * 0.2 + 0.3 * 0.2 + 0.2 * 0.2), rel=1e-9)
    # two stacked cubes: their touching faces are both hidden; a 0.2 x 0.2 x 0.4 box remains
    c = Part("box", {"size": [0.2, 0.2, 0.2]}, pose_from_xyz_rpy([0.0, 0.0, 0.2]))
    assert union_mesh([a, c], max_edge=0.01).area == pytest.approx(2 * 0.04 + 4 * 0.08, rel=1e-9)


@pytest.mark.parametrize("name, size_lo, size_hi", [
    ("drill", (0.25, 0.07, 0.22), (0.32, 0.12, 0.28)),
    ("valve_wheel", (0.2, 0.2, 0.5), (0.35, 0.35, 0.6)),
    ("hose_nozzle", (0.3, 0.05, 0.05), (0.5, 0.09, 0.09)),
    ("door", (0.85, 0.1, 1.95), (1.0, 0.25, 2.1)),
    ("debris_block", (0.38, 0.18, 0.18), (0.4, 0.2, 0.2)),
    ("stairs", (1.0, 0.8, 0.6), (1.3, 1.0, 0.8)),
    ("table", (1.1, 0.7, 0.7), (1.3, 0.9, 0.8)),
])
def test_library_objects_have_real_sizes_and_rest_on_z0(name, size_lo, size_hi):
    """Oracle: real-world sizes (a cordless drill is ~0.28 m long and ~0.25 m tall, a cinder block 0.39 m, ...)."""
    m = lib.library_mesh(name)
    ext = np.ptp(m.vertices, axis=0)
    assert np.all(ext >= size_lo) and np.all(ext <= size_hi), ext
    assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
    assert lib.library_class(name) in ("drill", "valve", "hose_nozzle", "door", "debris", "stairs", "table")
    colors = np.asarray(m.visual.face_colors)
    assert colors.shape == (len(m.faces), 4)


def test_drill_model_frame_and_asymmetry():
    """Oracle: the documented model frame: chuck along +x, belt clip only on +y, standing on its battery."""
    m = lib.drill()
    v = m.vertices
    assert v[:, 0].max() > 0.17 and v[:, 0].min() > -0.11  # bit tip forward
    assert v[:, 1].max() > 0.045 and v[:, 1].min() > -0.045  # clip on +y only
    top = v[v[:, 2] > 0.2]
    assert top[:, 0].mean() > 0  # the motor and chuck are up front, over the handle
    # no mirror or rotational symmetry that a pose estimator could confuse: inertia has distinct moments
    c = v - v.mean(axis=0)
    ev = np.linalg.eigvalsh(c.T @ c / len(c))
    assert np.min(np.diff(ev)) / ev.max() > 0.05


def test_library_is_cached_but_returns_copies():
    a = lib.drill()
    a.apply_translation([1, 0, 0])
    b = lib.drill()
    assert b.bounds[0, 2] == pytest.approx(0.0) and b.vertices[:, 0].min() < 0
    assert lib.library_mesh("drill", scale=2.0).bounds[1, 2] == pytest.approx(2 * b.bounds[1, 2])


def test_debris_kinds_and_stairs_volume():
    """Oracle: solid stairs of n steps have volume rise * run * width * n (n + 1) / 2."""
    kinds = {k: np.ptp(lib.library_mesh("debris_block", kind=k, seed=1).vertices, axis=0) for k in lib.DEBRIS_KINDS}
    np.testing.assert_allclose(kinds["brick"], [0.215, 0.1025, 0.065], atol=1e-9)
    assert 0.4 <= kinds["lumber"][0] <= 0.9
    s = lib.library_mesh("stairs", steps=3, rise=0.2, run=0.3, width=1.0)
    assert s.is_watertight and s.volume == pytest.approx(0.2 * 0.3 * 1.0 * 6)


def test_library_errors():
    with pytest.raises(ConfigError, match="unknown library object"):
        lib.library_mesh("anvil")
    with pytest.raises(ConfigError, match="kind"):
        lib.library_mesh("debris_block", kind="glass")
    with pytest.raises(ConfigError, match="steps"):
        lib.library_mesh("stairs", steps=0)
    with pytest.raises(ConfigError, match="scale"):
        lib.library_mesh("drill", scale=-1)
    with pytest.raises(ConfigError, match="tube"):
        primitive_mesh("torus", radius=0.1, tube=0.2)
