"""Feature models: both matching methods against a brute-force dissimilarity oracle and each other."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, seed, strategies as st

from mks.errors import InputError
from mks.frame import Frame
from mks.models.feature import FeatureModel, match_models, models_from_frame
from mks.spatial.graph import ExcludedRowsWarning

FIELDS = ["a", "b", "c"]


def _brute(models, data, scale):
    """For each model, rows with sqrt(sum over defined fields ((x - v) / s)^2) <= tolerance.

    Integer-valued data and models keep the comparison away from rounding (mks divides before subtracting)."""
    out = []
    for mdl in models:
        diff = np.column_stack([(np.asarray(data[f]) - v) / scale.get(f, 1.0) for f, v in mdl.values.items()])
        d = np.sqrt((diff * diff).sum(axis=1))
        rows = np.flatnonzero(d <= mdl.tolerance)
        out.append((rows, d[rows]))
    return out


@st.composite
def cases(draw):
    n = draw(st.integers(0, 25))
    val = st.integers(0, 4).map(float)
    data = {f: np.array(draw(st.lists(val, min_size=n, max_size=n)), dtype=float) for f in FIELDS}
    models = []
    for i in range(draw(st.integers(1, 5))):
        defined = draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=3, unique=True))
        values = {f: draw(val) for f in defined}
        models.append(FeatureModel(f"m{i}", values, draw(st.sampled_from([0.0, 0.5, 1.0, 1.5]))))
    scale = draw(st.sampled_from([{}, {"a": 2.0}, {"b": 0.5, "c": 3.0}]))
    return models, Frame(data), scale


@seed(21)
@given(case=cases())
def test_tree_and_spg_methods_equal_brute_force(case):
    models, data, scale = case
    expected = _brute(models, data, scale)
    results = [match_models(models, data, scale=scale, method=m) for m in ("tree", "spg")]
    for res in results:
        for (rows, d), got_rows, got_d in zip(expected, res.rows, res.dissimilarity):
            assert got_rows.tolist() == rows.tolist()
            assert np.allclose(got_d, d, rtol=1e-12, atol=1e-12)
    for a, b in zip(results[0].dissimilarity, results[1].dissimilarity):
        assert np.array_equal(a, b)  # the two methods agree bit for bit
    assert np.array_equal(results[0].best_model, results[1].best_model)
    # Best model: least dissimilar, ties to the first model.
    for r in range(data.n):
        cands = [(got_d[list(rows).index(r)], g) for g, (rows, got_d) in
                 enumerate(zip(results[0].rows, results[0].dissimilarity)) if r in rows]
        assert results[0].best_model[r] == (min(cands)[1] if cands else -1)


def test_models_from_table_frame():
    f = Frame({"x": [np.nan, 1.0], "r": [2.0, 3.0], "tolerance": [0.1, 0.0]}, dont_care={"x": [True, False]},
              meta={"names": ["circle", "exact"]})
    models = models_from_frame(f)
    assert [m.name for m in models] == ["circle", "exact"]
    assert models[0].values == {"r": 2.0} and models[1].values == {"x": 1.0, "r": 3.0}
    assert models[1].tolerance == 0.0
    with pytest.raises(InputError, match="tolerance"):
        models_from_frame(f.without_fields("tolerance"))
    bad = Frame({"x": [np.nan], "tolerance": [1.0]})
    with pytest.raises(InputError, match="write '\\*'"):
        models_from_frame(bad)


def test_model_and_data_errors():
    with pytest.raises(InputError, match="tolerance"):
        FeatureModel("m", {"a": 1.0}, -1.0)
    with pytest.raises(InputError, match="defines no field"):
        FeatureModel("m", {}, 1.0)
    models = [FeatureModel("m", {"a": 1.0, "z": 0.0}, 1.0)]
    with pytest.raises(InputError, match="lacks"):
        match_models(models, Frame({"a": [1.0]}))
    dc = Frame({"a": [1.0, np.nan], "z": [0.0, 0.0]}, dont_care={"a": [False, True]})
    with pytest.raises(InputError, match="only model rows"):
        match_models(models, dc)
    with pytest.raises(InputError, match="method"):
        match_models(models, Frame({"a": [1.0], "z": [0.0]}), method="hough")


def test_nan_data_rows_cannot_match():
    models = [FeatureModel("m", {"a": 1.0}, 1.0)]
    data = Frame({"a": [1.0, np.nan, 1.5]})
    for method in ("tree", "spg"):
        with pytest.warns(ExcludedRowsWarning, match="1 data row"):
            res = match_models(models, data, method=method)
        assert res.rows[0].tolist() == [0, 2]


def test_small_m_in_spg_method_can_miss():
    """The SPG method with m smaller than the number of matches misses some, as the definition says."""
    models = [FeatureModel("m", {"a": 0.0}, 10.0)]
    data = Frame({"a": np.arange(1.0, 6.0)})
    assert match_models(models, data, method="spg").rows[0].tolist() == [0, 1, 2, 3, 4]
    assert match_models(models, data, method="spg", m=2).rows[0].tolist() == [0, 1]


def test_to_dict_shape():
    res = match_models([FeatureModel("m", {"a": 0.0}, 0.5)], Frame({"a": [0.0, 3.0]}))
    d = res.to_dict()
    assert d["models"] == [{"name": "m", "matches": [{"row": 0, "dissimilarity": 0.0}]}]
    assert d["rows"] == [{"row": 0, "model": "m", "dissimilarity": 0.0},
                         {"row": 1, "model": None, "dissimilarity": None}]
    assert math.isinf(res.best_dissimilarity[1])
