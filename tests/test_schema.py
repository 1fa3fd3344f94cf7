"""Field schemas: construction checks, valid ranges (error or clip), dtype casts and precision coercion."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mks.errors import SchemaError
from mks.frame import Frame
from mks.schema import STANDARD_FIELDS, FieldSchema, Schema, coarser, coerce_values, infer_field_schema


def test_field_schema_validation():
    with pytest.raises(SchemaError, match="unknown dtype"):
        FieldSchema("a", "float33")
    with pytest.raises(SchemaError, match="not numeric"):
        FieldSchema("a", "U4")
    with pytest.raises(SchemaError, match="count must be a positive integer"):
        FieldSchema("a", count=0)
    with pytest.raises(SchemaError, match="invalid range"):
        FieldSchema("a", valid_min=2, valid_max=1)
    with pytest.raises(SchemaError, match="resolution"):
        FieldSchema("a", resolution=-1)
    with pytest.raises(SchemaError, match="appears twice"):
        Schema([FieldSchema("a"), FieldSchema("a")])


def test_range_error_or_clip():
    """Oracle: the valid range [-1, 1] of a normal component, applied by hand."""
    vals = np.array([0.5, 1.5, -2.0, np.nan], np.float32)
    with pytest.raises(SchemaError, match=r"2 value\(s\) outside the valid range \[-1, 1\].*first at row 1"):
        Frame({"normal_x": vals})
    f = Frame({"normal_x": vals}, on_range="clip")
    assert np.array_equal(f["normal_x"], [0.5, 1.0, -1.0, np.nan], equal_nan=True)
    # A few ulps of rounding in a normalised vector are not an error.
    ok = Frame({"normal_x": np.array([np.nextafter(np.float32(1), np.float32(2))])})
    assert ok.n == 1
    with pytest.raises(SchemaError, match="on_range must be one of"):
        STANDARD_FIELDS["alpha"].check(np.array([1]), on_range="wrap")


def test_dtype_casts_are_checked():
    """Oracle: values that a cast would change (wrap, truncate, overflow) are refused instead."""
    lab = FieldSchema("label", "uint32")
    assert lab.check(np.array([1.0, 2.0])).dtype == np.uint32
    with pytest.raises(SchemaError, match="non-integer"):
        lab.check(np.array([1.5]))
    with pytest.raises(SchemaError, match="NaN or inf"):
        lab.check(np.array([np.nan]))
    with pytest.raises(SchemaError, match="do not fit uint32"):
        lab.check(np.array([-1]))
    with pytest.raises(SchemaError, match="do not fit uint8"):
        FieldSchema("q", "uint8").check(np.array([300.0]))
    with pytest.raises(SchemaError, match="overflow float32"):
        FieldSchema("q", "float32").check(np.array([1e300]))
    with pytest.raises(SchemaError, match=r"shape \(3, 2\), expected \(N, 3\)"):
        STANDARD_FIELDS["rgb"].check(np.zeros((3, 2), np.uint8))


def test_standard_and_inferred_schemas():
    assert infer_field_schema("x", np.zeros(3, np.float64)).dtype == "float64"  # keeps float64 locations
    assert infer_field_schema("x", np.zeros(3, np.float32)).unit == "m"
    s = infer_field_schema("fpfh", np.zeros((4, 33), np.float32))
    assert s.count == 33 and s.dtype == "float32"
    assert infer_field_schema("mask", np.zeros(3, bool)).dtype == "uint8"


def test_schema_serialises():
    s = Schema([FieldSchema("range", "float32", unit="m", valid_min=0, valid_max=30, resolution=0.01),
                STANDARD_FIELDS["rgb"]])
    assert Schema.from_list(s.to_list()) == s
    with pytest.raises(SchemaError, match="bad schema entry"):
        Schema.from_list([{"name": "a", "colour": 1}])


def test_coarser_is_the_papers_coercion():
    """Oracle: the MKS paper's rule — the coarser resolution and the narrower (intersected) range win."""
    a = FieldSchema("range", "float64", unit="m", valid_min=0, valid_max=10, resolution=0.001)
    b = FieldSchema("range", "float32", unit="m", valid_min=0.5, valid_max=20, resolution=0.01)
    c = coarser(a, b)
    assert (c.resolution, c.valid_min, c.valid_max, c.dtype) == (0.01, 0.5, 10.0, "float32")
    assert coarser(b, a) == c
    with pytest.raises(SchemaError, match="unit"):
        coarser(a, b.replace(unit="mm"))
    with pytest.raises(SchemaError, match="components"):
        coarser(a, b.replace(count=2))
    with pytest.raises(SchemaError, match="do not overlap"):
        coarser(a, b.replace(valid_min=11, valid_max=12))


def test_coerce_values_rounds_clips_and_casts():
    """Oracle: hand-computed values on the coarse schema (5 cm steps, [0, 5] m, uint8 for the int case)."""
    s = FieldSchema("range", "float32", unit="m", valid_min=0, valid_max=5, resolution=0.05)
    out = coerce_values(np.array([0.012, 0.037, 7.0, -1.0, np.nan]), s)
    assert out.dtype == np.float32
    assert np.allclose(out, [0.0, 0.05, 5.0, 0.0, np.nan], equal_nan=True)
    q = coerce_values(np.array([1.4, 2.6, 300.0]), FieldSchema("q", "uint8", valid_min=0, valid_max=255))
    assert q.tolist() == [1, 3, 255] and q.dtype == np.uint8
    with pytest.raises(SchemaError, match="NaN cannot be coerced"):
        coerce_values(np.array([np.nan]), FieldSchema("q", "uint8"))


def test_frame_coerced():
    f = Frame({"range": np.array([0.012, 3.333], np.float64)})
    g = f.coerced([FieldSchema("range", "float32", valid_min=0, valid_max=3, resolution=0.1)])
    assert g.schema["range"].resolution == 0.1 and g["range"].dtype == np.float32
    assert np.allclose(g["range"], [0.0, 3.0])


@given(v=st.lists(st.floats(-100, 100), min_size=1, max_size=20),
       res=st.sampled_from([0.01, 0.05, 0.25, 1.0]), hi=st.floats(1, 50))
def test_coercion_properties(v, res, hi):
    """Property: coerced values lie inside the range and on the resolution grid, within one step of the clipped
    value (half a step, unless rounding had to step back inside a bound that is off the grid), and the coerced
    frame passes its own schema check (found by hypothesis: rounding used to step past an off-grid bound)."""
    s = FieldSchema("f", "float64", valid_min=-hi, valid_max=hi, resolution=res)
    x = np.array(v)
    out = coerce_values(x, s)
    assert np.all(out >= -hi - 1e-9) and np.all(out <= hi + 1e-9)
    clipped = np.clip(x, -hi, hi)
    assert np.all(np.abs(out - clipped) <= res + 1e-9)
    inner = np.abs(clipped) <= math.floor(hi / res) * res
    assert np.all(np.abs(out - clipped)[inner] <= res / 2 + 1e-9)
    assert Frame({"f": x}).coerced([s])["f"].shape == x.shape
    k = out / res
    assert np.allclose(k, np.round(k), atol=1e-6)
    assert math.isclose(coerce_values(out, s)[0], out[0], abs_tol=1e-9)  # idempotent
