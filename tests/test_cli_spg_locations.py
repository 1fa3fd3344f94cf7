"""``mks spg --locations``: the compact graph over distinct locations. Oracle: the SPG from its definition
(brute force), expanded from the compact form; and the row count on 100,000 coincident points."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.sparse as sp

from _spatial_oracle import brute_spg
from mks.cli import main


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _expand(neighbors, node):
    """Row adjacency that the compact form stands for: same location, or adjacent locations."""
    node = np.asarray(node)
    ok = node >= 0
    A = (node[:, None] == node[None, :]) & ok[:, None] & ok[None, :]
    for i in np.flatnonzero(ok):
        for j in np.flatnonzero(ok):
            if node[j] in neighbors[node[i]]:
                A[i, j] = True
    np.fill_diagonal(A, False)
    return A


def _duplicated_cloud(tmp_path):
    rng = np.random.default_rng(18)
    base = rng.random((25, 3))
    copies = rng.integers(1, 6, size=len(base))
    X = np.repeat(base, copies, axis=0)
    X = X[rng.permutation(len(X))]
    X[3] = np.nan  # one non-finite row: isolated, node -1
    path = tmp_path / "dup.npy"
    np.save(path, X)
    return X, path


@pytest.mark.parametrize("m,T", [(1, math.inf), (3, math.inf), (4, 0.3), ("inf", 0.25), (8, 0.0)])
def test_locations_json_expands_to_the_definition(capsys, tmp_path, m, T):
    X, path = _duplicated_cloud(tmp_path)
    code, out, err = _run(capsys, "spg", path, "-m", m, "-t", T, "--locations", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc) == {"fields", "node", "multiplicity", "neighbors"}
    node, mult = np.array(doc["node"]), np.array(doc["multiplicity"])
    assert len(node) == len(X) and node[3] == -1
    assert mult.sum() == len(X) - 1 and len(mult) == len(doc["neighbors"])
    assert np.array_equal(np.bincount(node[node >= 0], minlength=len(mult)), mult)
    A, _ = brute_spg(X, math.inf if m == "inf" else m, T)
    assert np.array_equal(_expand([set(nb) for nb in doc["neighbors"]], node), A)
    # And the plain row graph from the same command agrees with it.
    code, out, _ = _run(capsys, "spg", path, "-m", m, "-t", T, "--json")
    rows = json.loads(out)["neighbors"]
    assert [sorted(np.flatnonzero(A[i]).tolist()) for i in range(len(X))] == rows


def test_locations_out_npz_loads_as_csr_plus_arrays(capsys, tmp_path):
    X, path = _duplicated_cloud(tmp_path)
    out = tmp_path / "loc.npz"
    code, text, err = _run(capsys, "spg", path, "-m", 3, "--locations", "--out", out)
    assert code == 0, err
    assert f"{len(X)} rows at" in text and "locations" in text
    H = sp.load_npz(out)
    with np.load(out) as z:
        node, mult = z["node"], z["multiplicity"]
    assert H.shape == (len(mult), len(mult)) and len(node) == len(X)
    A, _ = brute_spg(X, 3)
    nb = [set(H.indices[H.indptr[i]:H.indptr[i + 1]].tolist()) for i in range(H.shape[0])]
    assert np.array_equal(_expand(nb, node), A)
    code, _, err = _run(capsys, "spg", path, "-m", 3, "--locations", "--out", out)
    assert code == 2 and "exists" in err


def test_100k_identical_points_locations_finish_and_plain_names_the_flag(capsys, tmp_path):
    path = tmp_path / "same.npy"
    np.save(path, np.zeros((100_000, 3)))
    code, _, err = _run(capsys, "spg", path, "-m", 8)
    assert code == 2 and "--locations" in err and "4,999,950,000 edges" in err
    code, out, err = _run(capsys, "spg", path, "-m", 8, "--locations")
    assert code == 0, err
    assert "100000 rows at 1 distinct locations, 0 location edges, 1 connected components" in out
    code, out, _ = _run(capsys, "spg", path, "-m", 8, "--locations", "--json")
    doc = json.loads(out)
    assert doc["multiplicity"] == [100_000] and doc["neighbors"] == [[]] and set(doc["node"]) == {0}
