"""The MKS paper's SPG examples (Tables I-VI, Fig. 9) and structure from the graph (components, faces, mixed
resolution). Oracles: the published tables, the paper's text, and synthetic ground truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mks.frame import Frame
from mks.models.feature import FeatureModel, match_models, models_from_frame
from mks.spatial.graph import connected_components, frame_proximity_graph, key_matrix, neighbor_lists, \
    proximity_graph

NAN = math.nan


def _table(columns: dict, dont_care_rows: dict) -> Frame:
    """A feature table as mks.io.table.read_table would give it: '*' cells are NaN and marked don't care."""
    n = len(next(iter(columns.values())))
    dc = {f: np.isin(np.arange(n), rows) for f, rows in dont_care_rows.items()}
    return Frame({k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}, dont_care=dc,
                 meta={"format": "csv"})


# Table I ("circle detector"): (x, y, radius); row 0 is the model (*, *, 2). As printed, Table I gives object 10
# radius 0 and object 11 radius 0.5, which contradicts Table II (10 is adjacent to 8 and 9; 11 has no neighbour):
# text-recognition damage. With radius 0.5 for object 10 and 4 for object 11, Table II is reproduced exactly.
TABLE_I = _table({
    "x": [NAN, 256, 371, 269, 397, 320, 128, 230, 358, 333, 256, 384],
    "y": [NAN, 86, 137, 171, 223, 224, 240, 257, 309, 343, 429, 429],
    "radius": [2, 0, 0, 0, 1, 2, 3, 5, 0.5, 0.5, 0.5, 4],
}, {"x": [0], "y": [0]})
TABLE_II = [[5], [2, 3], [1, 3], [1, 2], [], [0], [], [], [9, 10], [8, 10], [8, 9], []]

# Table III ("corners holes detector"): (x, y, corners, holes); row 0 is the nut model (*, *, 4, 1).
TABLE_III = _table({
    "x": [NAN, 256, 371, 269, 397, 320, 128, 230, 358, 333, 256, 384],
    "y": [NAN, 86, 137, 171, 223, 224, 240, 257, 309, 343, 429, 429],
    "corners": [4, 6, 4, 8, 0, 0, 0, 0, 4, 6, 8, 6],
    "holes": [1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 1],
}, {"x": [0], "y": [0]})

# Table V ("surface curvature"): (x, y, z, curvature); rows 0 and 1 are the planar (-1) and curved (+1) models,
# 2-6 sphere points (+1), 7-11 cube points (-1). The scan lost point 9's curvature; the text says cube points
# are -1. The stray last line ("3.5 0.0 4.0") is no row of the table (Table VI has 12 nodes). The field is named
# curvature_code: mks's standard "curvature" field is a surface variation in [0, 1].
TABLE_V = _table({
    "x": [NAN, NAN, 0.0, -1.76, 2.31, -2.31, 2.31, -3.0, -3.0, 3.0, 0.0, 3.0],
    "y": [NAN, NAN, 0.0, 0.0, 1.68, -1.68, 1.68, -6.0, -6.0, -6.0, -6.0, -6.0],
    "z": [NAN, NAN, 3.00, 2.43, 0.93, 0.93, -0.93, -3.0, 3.0, 0.0, 0.0, 3.0],
    "curvature_code": [-1, 1, 1, 1, 1, 1, 1, -1, -1, -1, -1, -1],
}, {"x": [0, 1], "y": [0, 1], "z": [0, 1]})
TABLE_VI = [[7, 8, 9, 10, 11], [2, 3, 4, 5, 6], [1, 3, 4, 5, 6], [1, 2, 4, 5, 6], [1, 2, 3, 5, 6],
            [1, 2, 3, 4, 6], [1, 2, 3, 4, 5], [0, 8, 9, 10, 11], [0, 7, 9, 10, 11], [0, 7, 8, 10, 11],
            [0, 7, 8, 9, 11], [0, 7, 8, 9, 10]]


def _lists(G):
    return [nb.tolist() for nb in neighbor_lists(G)]


def test_table_ii_circle_model():
    """Table II exactly, from Table I with m = 12 and T = 0.1 (paper's settings); key = radius by default."""
    _, _, fields = key_matrix(TABLE_I)
    assert fields == ["radius"]  # the model (*, *, 2) makes the radius the key
    G = frame_proximity_graph(TABLE_I, m=12, threshold=0.1)
    assert _lists(G) == TABLE_II


def test_table_iii_nut_model():
    """Table IV is lost in the scan; the text: model 0 and object 8 are adjacent, no other object is adjacent to
    the model. Key = (corners, holes), m = 12; every threshold below 1 (the next distance) gives that."""
    for T in (0.0, 0.1, 0.5, 0.99):
        nb = neighbor_lists(frame_proximity_graph(TABLE_III, m=12, threshold=T))
        assert nb[0].tolist() == [8]
        assert all((0 in nb[j]) == (j == 8) for j in range(1, 12))


def test_table_vi_surface_curvature():
    """Table VI exactly from Table V: key = the curvature code (the only field without don't care), m = 12,
    T = 0.1."""
    assert key_matrix(TABLE_V)[2] == ["curvature_code"]
    assert _lists(frame_proximity_graph(TABLE_V, m=12, threshold=0.1)) == TABLE_VI
    # With T = inf the 12-NN graph of 12 nodes is complete; m = 5 with ties gives Table VI with no threshold.
    assert _lists(frame_proximity_graph(TABLE_V, m=5)) == TABLE_VI


@pytest.mark.parametrize("method", ["tree", "spg"])
def test_tables_as_model_matching(method):
    """The same tables through match_models: the model rows become models, the other rows data."""
    for table, model_rows, expected in ((TABLE_I, [0], [[4]]), (TABLE_III, [0], [[7]]),
                                        (TABLE_V, [0, 1], [[5, 6, 7, 8, 9], [0, 1, 2, 3, 4]])):
        models = models_from_frame(table.select(np.array(model_rows)), default_tolerance=0.1)
        data = table.select(np.arange(len(model_rows), table.n))
        res = match_models(models, data, method=method)
        assert [r.tolist() for r in res.rows] == expected  # data row numbers (object - number of models)
        assert all(np.all(d == 0) for d in res.dissimilarity)


def test_fig9_models_neighbours_are_instances():
    """Fig. 9: SPG over object descriptions plus model vectors; m1 matches x1, x2, x3; m2 and x4 match nothing.
    Descriptions are (vertices, holes, volume), as the paper's (8, 1, 700); volume scaled by 100."""
    vecs = np.array([
        [8, 1, 700],    # m1
        [6, 0, 300],    # m2
        [8, 1, 705],    # x1
        [8, 1, 690],    # x2
        [8, 1, 712],    # x3
        [4, 2, 150],    # x4
    ], dtype=float)
    G = proximity_graph(vecs, m=12, threshold=0.25, scale=[1, 1, 100])
    nb = neighbor_lists(G)
    assert nb[0].tolist() == [2, 3, 4]
    assert nb[1].tolist() == []
    assert nb[5].tolist() == []
    models = [FeatureModel("m1", {"v": 8, "h": 1, "vol": 700}, 0.25), FeatureModel("m2", {"v": 6, "h": 0, "vol": 300}, 0.25)]
    data = Frame({"v": vecs[2:, 0], "h": vecs[2:, 1], "vol": vecs[2:, 2]})
    for method in ("tree", "spg"):
        res = match_models(models, data, scale={"vol": 100}, method=method)
        assert [r.tolist() for r in res.rows] == [[0, 1, 2], []]
        assert res.best_model.tolist() == [0, 0, 0, -1]


# --------------------------------------------------------------------------------- structure from the graph
def _cube_surface(side=2.0, k=15, centre=(0.0, 0.0, 0.0)):
    """Grid samples on the six faces of a cube (the synthetic cube of Figs. 2-3)."""
    t = np.linspace(-side / 2, side / 2, k)
    u, v = (a.ravel() for a in np.meshgrid(t, t))
    pts = []
    for ax in range(3):
        for s in (-side / 2, side / 2):
            p = np.zeros((len(u), 3))
            p[:, ax] = s
            o = [a for a in range(3) if a != ax]
            p[:, o[0]], p[:, o[1]] = u, v
            pts.append(p)
    return np.unique(np.round(np.concatenate(pts), 12), axis=0) + np.asarray(centre)


def _sphere_surface(r, n, centre, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return centre + r * d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("T", [math.inf, 0.5])
def test_components_separate_sphere_from_cube(T):
    """Scene 2: a sphere atop a cube, apart by a gap, splits into two SPG components (ground truth by
    construction). With T = inf too: no point of either has the other object among its 12 nearest."""
    cube = _cube_surface()
    sphere = _sphere_surface(0.8, 800, np.array([0.0, 0.0, 2.2]))
    X = np.concatenate([cube, sphere])
    n, labels = connected_components(proximity_graph(X, m=12, threshold=T))
    assert n == 2
    assert len(set(labels[:len(cube)])) == 1 and len(set(labels[len(cube):])) == 1
    assert labels[0] != labels[-1]


def test_cube_has_six_faces():
    """Figs. 2-3: region growing over the SPG of the cube's surface points finds its 6 faces (axis normals)."""
    from mks.spatial.faces import planar_faces

    P = _cube_surface()
    faces, labels = planar_faces(P)
    assert len(faces) == 6
    normals = np.abs(np.array([f.normal for f in faces]))
    assert sorted(np.argmax(normals, axis=1).tolist()) == [0, 0, 1, 1, 2, 2]
    assert np.allclose(normals.max(axis=1), 1.0, atol=1e-9)
    for number, f in enumerate(faces):
        assert f.rms < 1e-9
        assert abs(abs(f.offset) - 1.0) < 1e-9  # planes x, y, z = +-1
        assert 1.0 < f.area <= 4.0 + 1e-9  # inside the 2 x 2 face (edge points have blended normals)
        assert np.all(labels[f.indices] == number)


def test_milk_carton_visible_faces_perpendicular(shared_data):
    """The milk carton (real Kinect points, PCL test data): its two visible side faces are found as planes
    perpendicular within 3 degrees, each a large share of the points, with millimetre residuals."""
    from mks.io import read
    from mks.spatial.faces import planar_faces

    X = read(shared_data / "pcl" / "milk.pcd").xyz.astype(np.float64)
    faces, labels = planar_faces(X)
    a, b = faces[0], faces[1]
    assert a.n_points > 0.1 * len(X) and b.n_points > 0.1 * len(X)
    angle = math.degrees(math.acos(min(1.0, abs(float(a.normal @ b.normal)))))
    assert abs(angle - 90.0) < 3.0
    assert a.rms < 0.003 and b.rms < 0.003
    assert a.area > 0.005 and b.area > 0.005  # side faces of a carton, more than 50 cm^2 each


def test_mixed_resolution_threshold_from_coarsest():
    """Section II-A: a fine (1 cm) and a coarse (4 cm) sensor on one plane. With T from the coarsest sampling the
    merged SPG is one component and coarse points link to fine ones; with T from the finest it falls apart."""
    from mks.spatial.mixed import mixed_proximity_graph, mixed_threshold, sampling_distance

    g = np.arange(0, 1.0, 0.01)
    fine = np.column_stack([a.ravel() for a in np.meshgrid(g, g)] + [np.zeros(g.size ** 2)])
    c = np.arange(0.005, 2.0, 0.04)
    coarse = np.column_stack([a.ravel() for a in np.meshgrid(c, c)] + [np.zeros(c.size ** 2)])
    assert sampling_distance(fine) == pytest.approx(0.01)
    assert sampling_distance(coarse) == pytest.approx(0.04)
    assert mixed_threshold([fine, coarse]) == pytest.approx(0.08)
    G, source, T = mixed_proximity_graph([fine, coarse], m=12)
    assert connected_components(G)[0] == 1
    rows = np.flatnonzero(source == 1)
    cross = [np.any(source[nb] == 0) for nb in (G.indices[G.indptr[r]:G.indptr[r + 1]] for r in rows)]
    assert any(cross)
    G_fine, _, _ = mixed_proximity_graph([fine, coarse], m=12, threshold=2 * 0.01)
    assert connected_components(G_fine)[0] > 1
    # "The nearest m neighbours will not change just because the neighbourhood is enlarged": T far above the
    # coarsest spacing gives the plain m-NN graph.
    G_big, _, _ = mixed_proximity_graph([fine, coarse], m=12, threshold=10.0)
    assert (G_big != proximity_graph(np.concatenate([fine, coarse]), m=12)).nnz == 0
