"""Ground filtering (SMRF).

Oracles: scipy.ndimage grey morphology with a disk footprint, the discrete Laplace equation, a synthetic terrain
with known ground, and the ISPRS reference ground points of the terrain samples (Sithole & Vosselman 2004).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

import mks.io
from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.ground import (GroundFilter, _disk_filter, _inpaint, classify_ground, filter_errors,
                                 membership_mask)

SAMPLES = (11, 12, 21, 22, 23)


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(1, 25), st.integers(1, 25))
def test_disk_morphology_matches_ndimage(seed, radius, h, w):
    img = np.random.default_rng(seed).normal(size=(h, w))
    r = np.arange(-radius, radius + 1)
    disk = r[:, None] ** 2 + r[None, :] ** 2 <= radius ** 2
    ero = _disk_filter(img, radius, ndimage.minimum_filter1d, np.minimum)
    dil = _disk_filter(img, radius, ndimage.maximum_filter1d, np.maximum)
    assert np.array_equal(ero, ndimage.grey_erosion(img, footprint=disk, mode="nearest"))
    assert np.array_equal(dil, ndimage.grey_dilation(img, footprint=disk, mode="nearest"))


def test_inpaint_is_harmonic():
    rng = np.random.default_rng(0)
    vals = rng.normal(size=(30, 40))
    known = rng.random((30, 40)) < 0.3
    out = _inpaint(vals, known)
    assert np.array_equal(out[known], vals[known])
    # Oracle: each unknown cell is the mean of its in-grid 4-neighbours (the discrete Laplace equation).
    pad = np.pad(out, 1, constant_values=np.nan)
    nb = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    assert np.allclose(np.nanmean(nb, axis=0)[~known], out[~known], atol=1e-9)


def _synthetic_terrain(seed=0):
    """A sloped, undulating terrain with two buildings and scattered trees; ground truth by construction."""
    rng = np.random.default_rng(seed)
    n = 30000
    xy = rng.uniform(0, 120, (n, 2))
    z = 0.1 * xy[:, 0] + 2.0 * np.sin(xy[:, 1] / 15.0) + rng.normal(0, 0.05, n)
    ground = np.ones(n, bool)
    for (x0, y0, sx, sy, hgt) in ((30, 30, 20, 14, 9.0), (80, 70, 12, 25, 6.0)):
        inside = (np.abs(xy[:, 0] - x0) < sx / 2) & (np.abs(xy[:, 1] - y0) < sy / 2)
        z[inside] += hgt
        ground &= ~inside
    trees = rng.random(n) < 0.05
    trees &= ground
    z[trees] += rng.uniform(2, 12, trees.sum())
    ground &= ~trees
    return np.column_stack([xy, z]), ground


def test_synthetic_terrain_ground():
    pts, truth = _synthetic_terrain()
    pred = GroundFilter().fit_predict(pts)
    e = filter_errors(pred, truth)
    assert e["type1"] < 0.01 and e["type2"] < 0.02 and e["total"] < 0.01
    # predict() on other points of the same area agrees with fit's classification.
    filt = GroundFilter().fit(pts)
    assert np.array_equal(filt.predict(pts[:500]), filt.ground_[:500])


def test_filter_errors_counts():
    truth = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    pred = np.array([1, 1, 0, 1, 0, 1, 1, 0, 0, 0], bool)
    e = filter_errors(pred, truth)
    assert e["type1"] == pytest.approx(1 / 4) and e["type2"] == pytest.approx(2 / 6)
    assert e["total"] == pytest.approx(3 / 10) and (e["n_ground"], e["n_object"]) == (4, 6)


def test_nan_rows_and_bad_input():
    pts, _ = _synthetic_terrain()
    pts = pts[:5000].copy()
    pts[::50] = np.nan
    fr = Frame.from_xyz(pts)
    g = classify_ground(fr)
    assert not g[::50].any() and g.sum() > 0.8 * 4900
    with pytest.raises(InputError, match="at least 3"):
        classify_ground(Frame.from_xyz(np.full((10, 3), np.nan)))
    with pytest.raises(InputError, match="NaN"):
        GroundFilter().fit(pts)
    with pytest.raises(InputError, match="cell"):
        GroundFilter(cell=0)
    with pytest.raises(InputError, match="fit"):
        GroundFilter().predict(pts[1:10])


def test_isprs_samples_total_error(shared_data):
    """Per sample and mean total error at default settings against the ISPRS reference ground points."""
    totals = {}
    for s in SAMPLES:
        full = mks.io.read(shared_data / "terrain" / f"samp{s}-utm.pcd")
        truth = membership_mask(full, mks.io.read(shared_data / "terrain" / f"samp{s}-utm-ground.pcd"))
        e = filter_errors(classify_ground(full), truth)
        totals[s] = e["total"]
    # Measured 9.1, 2.9, 2.0, 3.7, 5.7 % (docs/segmentation.md); the bounds leave room for rounding only.
    assert np.mean(list(totals.values())) < 0.05, totals
    assert totals[11] < 0.10 and max(totals[s] for s in (12, 21, 22, 23)) < 0.065, totals


def test_membership_mask_is_exact(shared_data):
    full = mks.io.read(shared_data / "terrain" / "samp21-utm.pcd")
    sub = full.select(np.arange(0, full.n, 3))
    m = membership_mask(full, sub)
    assert m[::3].all()
    xyz = np.asarray(full.xyz, np.float32)
    # Rows not selected are members only when they duplicate a selected row bit for bit.
    chosen = {r.tobytes() for r in xyz[::3]}
    others = np.flatnonzero(~np.isin(np.arange(full.n), np.arange(0, full.n, 3)))
    assert np.array_equal(m[others], [xyz[i].tobytes() in chosen for i in others])
