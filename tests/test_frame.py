"""The frame: selection with index maps, organized-keeping operations, concatenation, transforms, conversions."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mks.errors import InputError, SchemaError
from mks.frame import Frame, concatenate
from mks.schema import FieldSchema
from mks.transform import from_quaternion


def organized(rng, h=4, w=5) -> Frame:
    pts = rng.normal(size=(h, w, 3)).astype(np.float32)
    pts[0, 1] = np.nan
    nrm = rng.normal(size=(h * w, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    return Frame.from_xyz(pts, normals=nrm, fields={"label": np.arange(h * w, dtype=np.uint32)}, frame_id="cam")


def test_construction_and_access(rng):
    f = organized(rng)
    assert f.n == 20 and f.shape == (4, 5) and f.is_organized and f.has_normals
    assert f.xyz.shape == (20, 3) and f.image("z").shape == (4, 5) and f.image("label")[1, 2] == 7
    assert f.finite_mask().sum() == 19
    with pytest.raises(SchemaError, match="does not match 20 points"):
        Frame({"x": np.zeros(20)}, shape=(3, 5))
    with pytest.raises(SchemaError, match="has 3 rows, but other fields have 2"):
        Frame({"a": np.zeros(2), "b": np.zeros(3)})
    with pytest.raises(KeyError, match="no field 'q'"):
        f["q"]


def test_from_xyz_is_a_view(rng):
    """Oracle: numpy's memory bookkeeping — x y z and xyz share the caller's array."""
    pts = rng.normal(size=(10, 3)).astype(np.float32)
    f = Frame.from_xyz(pts)
    assert np.shares_memory(f["x"], pts) and np.shares_memory(f.xyz, pts)
    assert not f["x"].flags.writeable


def test_select_composes_the_index_map(rng):
    """Oracle: indexing the source arrays with the composed index by hand."""
    f = organized(rng)
    a = f.select(np.array([19, 3, 7, 7, 0]))
    b = a.select(np.array([True, False, True, False, True]))
    assert a.shape is None and b.n == 3
    assert b.source_index.tolist() == [19, 7, 0]
    assert np.array_equal(b["label"], f["label"][b.source_index])
    assert np.array_equal(b.xyz, f.xyz[b.source_index], equal_nan=True)
    assert np.array_equal(f.select(slice(2, 6)).source_index, np.arange(2, 6))
    with pytest.raises(InputError, match="out of range"):
        f.select([20])
    with pytest.raises(InputError, match="boolean mask has shape"):
        f.select(np.ones(3, bool))


def test_finite_drops_nan_rows_and_keeps_the_map(rng):
    f = organized(rng)
    g = f.finite()
    assert g.n == 19 and 1 not in g.source_index and np.isfinite(g.xyz).all()


def test_masked_keeps_the_organized_layout(rng):
    """Oracle: the same image with NaN written by hand where the mask is False."""
    f = organized(rng)
    keep = np.arange(20) % 3 != 0
    g = f.masked(keep)
    assert g.shape == f.shape and g.n == f.n
    expect = f.xyz.copy()
    expect[~keep] = np.nan
    assert np.array_equal(g.xyz, expect, equal_nan=True)
    assert np.isnan(g.normals[~keep]).all() and np.array_equal(g["label"], f["label"])


def test_organized_shape_kept_by_field_and_meta_operations(rng):
    f = organized(rng)
    for g in (f.with_fields(intensity=np.ones(20, np.float32)), f.without_fields("label"),
              f.with_meta(frame_id="world"), f.transformed(np.eye(4)),
              f.coerced([FieldSchema("x", "float32", unit="m", resolution=0.5)])):
        assert g.shape == (4, 5)


def test_transform_points_and_normals_against_matrix_math(rng):
    """Oracle: explicit homogeneous matrix products T @ [p; 1] and R @ n, in float64."""
    f = organized(rng)
    q = rng.normal(size=4)
    T = from_quaternion(q / np.linalg.norm(q), rng.normal(size=3))
    g = f.transformed(T, frame_id="world")
    ph = np.c_[f.xyz.astype(np.float64), np.ones(f.n)] @ T.T
    assert np.allclose(g.xyz, ph[:, :3], atol=1e-5, equal_nan=True)
    assert np.allclose(g.normals, f.normals.astype(np.float64) @ T[:3, :3].T, atol=1e-6)
    assert np.isnan(g.xyz[1]).all()  # no-return rows stay NaN
    assert np.allclose(g.T_frame_sensor, T @ f.T_frame_sensor)
    assert g.frame_id == "world" and g["x"].dtype == np.float32
    # Distances and angles between normals are invariant.
    fin = f.finite_mask()
    d0 = np.linalg.norm(f.xyz[fin][0] - f.xyz[fin][1:], axis=1)
    d1 = np.linalg.norm(g.xyz[fin][0] - g.xyz[fin][1:], axis=1)
    assert np.allclose(d0, d1, atol=1e-5)
    with pytest.raises(InputError, match="proper rotation"):
        f.transformed(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_structured_round_trip_shares_memory(rng):
    """Oracle: numpy's memory bookkeeping — from_structured fields are views of the structured array."""
    arr = np.zeros(6, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("hist", "f4", (4,)), ("label", "u4")])
    arr["x"] = np.arange(6)
    arr["hist"] = rng.random((6, 4))
    f = Frame.from_structured(arr)
    assert np.shares_memory(f["x"], arr) and np.shares_memory(f["hist"], arr)
    assert f.schema["hist"].count == 4
    back = f.to_structured()
    assert back.dtype == arr.dtype and np.array_equal(back, arr)
    org = Frame.from_structured(arr.reshape(2, 3))
    assert org.shape == (2, 3)


def test_concatenate(rng):
    """Oracle: numpy concatenation of each field; source_index is the row within each input."""
    a, b = organized(rng), organized(rng, h=2)
    c = concatenate([a, b])
    assert c.n == 30 and c.shape == (6, 5)
    assert np.array_equal(c["label"], np.r_[a["label"], b["label"]])
    assert c.source_index.tolist() == list(range(20)) + list(range(10))
    d = concatenate([a, a.select(np.arange(3))])
    assert d.shape is None and d.n == 23
    with pytest.raises(SchemaError, match="fields"):
        concatenate([a, a.without_fields("label")])
    with pytest.raises(SchemaError, match="transform them into one frame"):
        concatenate([a, a.with_meta(frame_id="other")])


def test_concatenate_coerces_to_the_coarser_schema():
    """Oracle: the paper's coercion by hand — the 1 cm sensor's values rounded to 5 cm and clipped to [0, 5]."""
    fine = Frame({"range": np.array([0.012, 4.99], np.float32)},
                 schema=[FieldSchema("range", "float32", unit="m", valid_min=0, valid_max=10, resolution=0.01)])
    coarse = Frame({"range": np.array([1.05, 2.5], np.float32)},
                   schema=[FieldSchema("range", "float32", unit="m", valid_min=0, valid_max=5, resolution=0.05)])
    with pytest.raises(SchemaError, match="coerce=True"):
        concatenate([fine, coarse])
    c = concatenate([fine, coarse], coerce=True)
    assert c.schema["range"].resolution == 0.05 and c.schema["range"].valid_max == 5
    assert np.allclose(c["range"], [0.0, 5.0, 1.05, 2.5], atol=1e-6)


def test_dont_care_masks_follow_selection_and_concatenation():
    f = Frame({"a": np.array([1.0, np.nan, 3.0])}, dont_care={"a": [False, True, False]})
    assert f.select([1, 2]).dont_care["a"].tolist() == [True, False]
    c = concatenate([f, Frame({"a": np.array([5.0])})])
    assert c.dont_care["a"].tolist() == [False, True, False, False]


@given(idx=st.lists(st.integers(0, 19), max_size=30), idx2=st.lists(st.integers(0, 29), max_size=10))
def test_selection_chains_map_back_to_the_source(idx, idx2):
    """Property: for any chain of selections, row r holds the source row source_index[r]."""
    f = Frame({"v": np.arange(20) * 10, "x": np.arange(20.0), "y": np.zeros(20), "z": np.zeros(20)})
    a = f.select(np.array(idx, dtype=np.int64))
    sel = np.array([i for i in idx2 if i < a.n], dtype=np.int64)
    b = a.select(sel)
    assert np.array_equal(b["v"], f["v"][b.source_index])
    assert np.array_equal(b.xyz, f.xyz[b.source_index])



def _allclose_rigid(T, atol=1e-5):
    """The rigid-transform test written with np.allclose: the oracle for check_transform's scalar arithmetic.
    None where a tolerance is met within rounding (either answer is right there)."""
    T = np.asarray(T, dtype=np.float64)
    if not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    margins = np.concatenate([np.abs(T[3] - (0, 0, 0, 1)) - (1e-9 + 1e-5 * np.array([0, 0, 0, 1])),
                              (np.abs(R @ R.T - np.eye(3)) - (atol + 1e-5 * np.eye(3))).ravel()])
    if np.abs(margins).min() < 1e-12:
        return None
    return bool((margins <= 0).all() and np.linalg.det(R) >= 0)


@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: sum(x * x for x in v) > 1e-3),
       t=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       cell=st.integers(0, 15), scale=st.sampled_from([0.0, 1e-12, 1e-9, 3e-6, 1e-5, 2e-5, 1e-3, 1.0, np.nan]),
       flip=st.booleans())
def test_check_transform_agrees_with_allclose_definition(q, t, cell, scale, flip):
    from hypothesis import assume

    from mks.transform import check_transform

    T = from_quaternion(np.array(q) / np.linalg.norm(q))
    if flip:
        T[:3, 0] *= -1
    T[:3, 3] = t
    T.flat[cell] += scale
    ok = _allclose_rigid(T)
    assume(ok is not None)
    if ok:
        assert np.array_equal(check_transform(T), T)
    else:
        with pytest.raises(InputError):
            check_transform(T)


def test_with_meta_shares_the_checked_fields_and_equals_a_full_construction(rng):
    f = Frame.from_xyz(rng.normal(size=(50, 3)), fields={"intensity": rng.uniform(0, 1, 50).astype(np.float32)},
                       shape=(5, 10), frame_id="a", meta={"k": 1}, dont_care={"intensity": np.arange(50) % 3 == 0})
    T = from_quaternion(np.array([0.9, 0.1, 0.3, 0.2]) / np.linalg.norm([0.9, 0.1, 0.3, 0.2]))
    T[:3, 3] = (1, 2, 3)
    g = f.with_meta(frame_id="b", stamp=2.5, T_frame_sensor=T, meta={"sensor": "s"})
    full = Frame(dict(f.fields), schema=f.schema, shape=f.shape, frame_id="b", stamp=2.5, T_frame_sensor=T,
                 dont_care=dict(f.dont_care), meta={"sensor": "s"})
    assert (g.frame_id, g.stamp, g.shape, g.meta, g.schema) == (full.frame_id, full.stamp, full.shape, full.meta,
                                                                 full.schema)
    assert np.array_equal(g.T_frame_sensor, full.T_frame_sensor)
    assert all(np.array_equal(g[n], full[n]) for n in g.schema)
    assert np.array_equal(g.dont_care["intensity"], full.dont_care["intensity"])
    assert g["x"] is f["x"] and f.frame_id == "a" and f.meta == {"k": 1}  # shared fields; the source unchanged
    g.meta["x"] = 1
    assert "x" not in f.meta
    with pytest.raises(InputError):
        f.with_meta(T_frame_sensor=np.full((4, 4), np.nan))
