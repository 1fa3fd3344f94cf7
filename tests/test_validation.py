"""The validation layer: points, normals and settings checks, and the NaN policy each algorithm states.

Oracles: numpy's own finiteness test and row selection (the kept rows are exactly the finite ones, in order),
the norms of the returned normals, and each algorithm's documented policy on a cloud with NaN rows.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.validation import (SettingError, as_normals, as_points, check_choice, check_fraction, check_int,
                            check_positive)

_values = st.one_of(st.floats(-1e6, 1e6), st.just(np.nan), st.just(np.inf), st.just(-np.inf))
_clouds = hnp.arrays(np.float64, st.tuples(st.integers(0, 40), st.just(3)), elements=_values)


@given(_clouds, st.sampled_from([np.float64, np.float32]))
def test_drop_keeps_exactly_the_finite_rows_in_order(X, dtype):
    pts, rows = as_points(X, nan="drop", dtype=dtype, return_index=True)
    ok = np.isfinite(X).all(axis=1)
    np.testing.assert_array_equal(rows, np.flatnonzero(ok))
    np.testing.assert_array_equal(pts, X[ok].astype(dtype))
    assert pts.dtype == dtype and pts.flags.c_contiguous and pts.shape == (int(ok.sum()), 3)


@given(_clouds)
def test_raise_and_keep(X):
    ok = np.isfinite(X).all(axis=1)
    if ok.all():
        np.testing.assert_array_equal(as_points(X, nan="raise"), X)
    else:
        with pytest.raises(InputError, match=f"points: {int((~ok).sum())} of {len(X)} row"):
            as_points(X, nan="raise")
    kept = as_points(X, nan="keep")
    np.testing.assert_array_equal(kept, X)  # NaN rows compare equal in assert_array_equal
    _, rows = as_points(X, nan="keep", return_index=True)
    np.testing.assert_array_equal(rows, np.arange(len(X)))


@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 30), st.just(3)), elements=st.floats(-10, 10)))
def test_frame_input_is_its_xyz(X):
    frame = Frame.from_xyz(X)
    np.testing.assert_array_equal(as_points(frame), np.asarray(frame.xyz, dtype=np.float64))


@given(st.integers(0, 5), st.integers(1, 6))
def test_shapes_and_names_in_messages(n, d):
    X = np.zeros((n, d))
    if d == 3:
        assert as_points(X).shape == (n, 3)
    else:
        with pytest.raises(InputError, match=r"cloud must have shape \(N, 3\)"):
            as_points(X, name="cloud")
    assert as_points(X, dim=None).shape == (n, d)


def test_bad_kinds_and_min_points():
    with pytest.raises(InputError, match="numeric"):
        as_points(np.array([["a", "b", "c"]]))
    with pytest.raises(InputError, match="scene: needs at least 3 finite points, got 2"):
        as_points([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1]], nan="drop", min_points=3, name="scene")
    with pytest.raises(InputError, match="no x y z"):
        as_points(Frame({"intensity": np.zeros(3, np.float32)}))
    with pytest.raises(SettingError, match="nan must be one of"):
        as_points(np.zeros((2, 3)), nan="ignore")
    with pytest.raises(ConfigError, match="floating"):
        as_points(np.zeros((2, 3)), dtype=np.int32)


@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 30), st.just(3)), elements=st.floats(-100, 100)))
def test_normals_are_unit_or_nan(N):
    out = as_normals(N, nan="keep")
    good = (N != 0).any(axis=1)  # a zero vector has no direction; tiny ones (1e-170) still do
    np.testing.assert_allclose(np.linalg.norm(out[good], axis=1), 1.0, rtol=1e-12)
    # Directions are kept.
    np.testing.assert_allclose(np.einsum("ij,ij->i", out[good], N[good] / np.abs(N[good]).max(axis=1)[:, None])
                               ** 2, (np.linalg.norm(N[good] / np.abs(N[good]).max(axis=1)[:, None], axis=1)) ** 2,
                               rtol=1e-9)
    assert np.isnan(out[~good]).all()
    if not good.all():
        with pytest.raises(InputError, match="zero vectors"):
            as_normals(N)


def test_normals_checks():
    unit = np.tile([0.0, 0.0, 1.0], (4, 1))
    np.testing.assert_array_equal(as_normals(unit, normalize=False), unit)
    with pytest.raises(InputError, match="unit vectors"):
        as_normals(2 * unit, normalize=False)
    with pytest.raises(InputError, match="must have 5 rows"):
        as_normals(unit, n=5)
    with pytest.raises(InputError, match="no normal_x"):
        as_normals(Frame.from_xyz(np.zeros((2, 3))))
    frame = Frame.from_xyz(np.zeros((4, 3)), normals=unit * 0.5)
    np.testing.assert_allclose(as_normals(frame), unit)


def test_setting_checks_are_config_errors():
    assert check_positive(2, "radius") == 2.0
    assert check_positive(0, "tolerance", allow_zero=True) == 0.0
    assert check_positive(np.inf, "limit", allow_inf=True) == np.inf
    assert check_int(3.0, "k", minimum=3) == 3
    assert check_fraction(1.0, "trim", low_open=True) == 1.0
    assert check_choice("a", ("a", "b"), "mode") == "a"
    for call, match in ((lambda: check_positive(-1, "radius"), "radius must be a positive finite number"),
                        (lambda: check_positive(np.nan, "radius"), "radius"),
                        (lambda: check_positive("1", "radius"), "radius must be a number"),
                        (lambda: check_positive(np.inf, "radius"), "finite"),
                        (lambda: check_int(2.5, "k"), "k must be an integer"),
                        (lambda: check_int(True, "k"), "k must be an integer"),
                        (lambda: check_int(2, "k", minimum=3), "k must be an integer >= 3"),
                        (lambda: check_fraction(0.0, "trim", low_open=True), r"trim must be in \(0, 1\]"),
                        (lambda: check_choice("c", ("a", "b"), "mode"), "mode must be one of")):
        with pytest.raises(ConfigError, match=match) as info:
            call()
        # Algorithms that reported bad settings as input errors keep being caught as such.
        assert isinstance(info.value, InputError)


def test_each_algorithm_keeps_its_stated_nan_policy(rng):
    """Oracle: each docstring's policy on a cloud with two NaN rows (the same results as on the finite rows)."""
    from mks.geometry.clustering import euclidean_clusters
    from mks.geometry.ground import GroundFilter, classify_ground
    from mks.geometry.icp import icp
    from mks.geometry.normals import estimate_normals_array
    from mks.models.descriptors import as_points as descriptor_points

    X = rng.uniform(-1, 1, (200, 3))
    X[:, 2] *= 0.01
    bad = X.copy()
    bad[[5, 50]] = np.nan
    finite = np.isfinite(bad).all(axis=1)
    # keep: NaN rows give NaN normals, the others are those of the finite rows alone.
    n_bad, _ = estimate_normals_array(bad, k=8)
    n_fin, _ = estimate_normals_array(bad[finite], k=8)
    assert np.isnan(n_bad[~finite]).all()
    np.testing.assert_allclose(n_bad[finite], n_fin)
    # raise: clustering and the ground filter's fit.
    with pytest.raises(InputError, match="NaN"):
        euclidean_clusters(bad, tolerance=0.1)
    with pytest.raises(InputError, match="NaN"):
        GroundFilter(cell=0.2).fit(bad)
    # drop: classify_ground reports them as not ground; descriptors and ICP ignore them.
    ground = classify_ground(Frame.from_xyz(bad), settings=GroundFilter(cell=0.2))
    assert not ground[~finite].any() and ground[finite].mean() > 0.9
    assert len(descriptor_points(bad)[0]) == finite.sum()
    res = icp(bad, X, method="point_to_point", max_iterations=3)
    assert not np.isin([5, 50], res.inliers).any() and np.allclose(res.T_target_source, np.eye(4), atol=1e-9)
