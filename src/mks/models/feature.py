"""Feature models with don't-care fields, matched to detected feature vectors (MKS sections II-D and IV).

A :class:`FeatureModel` is a reference vector: a value for each of its *defined* fields (the others are "don't
care") and one tolerance, its dissimilarity threshold. The dissimilarity of a detected vector is the Euclidean
distance over the model's defined fields, each divided by its scale. A vector matches a model iff its
dissimilarity is <= the tolerance.

:func:`match_models` finds the matches in either of the paper's two ways, with identical results:

- ``method="spg"``: insert the model vectors into the detected data and build the SPG on the model's defined
  fields with the model's tolerance as threshold and a large m; detected nodes adjacent to a model node match it.
  (Models sharing field set and tolerance share one SPG, as in Fig. 9.)
- ``method="tree"`` (default, faster): organize the models in k-d trees, one per set of defined fields, and query
  each detected vector for the models within tolerance.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from mks.errors import InputError, SchemaError
from mks.spatial.graph import ExcludedRowsWarning, proximity_graph
from mks.spatial.kdtree import KDIndex

__all__ = ["FeatureModel", "MatchResult", "models_from_frame", "match_models"]


@dataclasses.dataclass(frozen=True)
class FeatureModel:
    """A model reference vector.

    Attributes
    ----------
    name : str
    values : mapping of str to float
        The defined fields and their reference values; every other field is "don't care".
    tolerance : float
        Dissimilarity threshold (>= 0) on the scaled defined fields.
    """

    name: str
    values: Mapping[str, float]
    tolerance: float

    def __post_init__(self):
        if not self.values:
            raise InputError(f"model {self.name!r} defines no field (every field is don't care)")
        bad = [k for k, v in self.values.items() if not math.isfinite(float(v))]
        if bad:
            raise InputError(f"model {self.name!r}: field(s) {bad} are not finite numbers; use '*' for don't care")
        tol = float(self.tolerance)
        if not (tol >= 0 and math.isfinite(tol)):
            raise InputError(f"model {self.name!r}: tolerance must be a finite number >= 0, got {self.tolerance!r}")
        object.__setattr__(self, "values", {str(k): float(v) for k, v in self.values.items()})
        object.__setattr__(self, "tolerance", tol)

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self.values)


@dataclasses.dataclass
class MatchResult:
    """Matches of models to the rows of a data frame.

    Attributes
    ----------
    models : list of FeatureModel
    rows : list of ndarray of int64
        Per model, its matched data rows, ascending.
    dissimilarity : list of ndarray of float64
        Per model, the dissimilarity of each matched row.
    best_model : ndarray of int64, shape (N,)
        Per data row, the index of its least dissimilar matching model (ties: the first model), or -1.
    best_dissimilarity : ndarray of float64, shape (N,)
        That model's dissimilarity, or inf.
    """

    models: list[FeatureModel]
    rows: list[np.ndarray]
    dissimilarity: list[np.ndarray]
    best_model: np.ndarray
    best_dissimilarity: np.ndarray

    def to_dict(self) -> dict:
        """``{"models": [{"name", "matches": [{"row", "dissimilarity"}]}], "rows": [{"row", "model",
        "dissimilarity"}]}``; a row without a match has model and dissimilarity None."""
        return {
            "models": [
                {"name": mdl.name,
                 "matches": [{"row": int(r), "dissimilarity": float(d)} for r, d in zip(rows, dis)]}
                for mdl, rows, dis in zip(self.models, self.rows, self.dissimilarity)
            ],
            "rows": [{"row": i, "model": None if b < 0 else self.models[b].name,
                      "dissimilarity": None if b < 0 else float(d)}
                     for i, (b, d) in enumerate(zip(self.best_model.tolist(), self.best_dissimilarity.tolist()))],
        }


def models_from_frame(frame, *, tolerance_field: str = "tolerance", default_tolerance: float | None = None
                      ) -> list[FeatureModel]:
    """Models from a feature table: one per row; ``*`` cells (``frame.dont_care``) are don't care.

    Parameters
    ----------
    frame : mks.frame.Frame
        E.g. from :func:`mks.io.table.read_table`. Names come from ``frame.meta["names"]`` (else ``model<i>``).
    tolerance_field : str
        The column holding each model's tolerance.
    default_tolerance : float, optional
        Used when the frame has no tolerance column; without it that column is required.
    """
    names = frame.meta.get("names") or [f"model{i}" for i in range(frame.n)]
    if tolerance_field in frame:
        tol = np.asarray(frame[tolerance_field], dtype=np.float64)
        if tolerance_field in frame.dont_care:
            row = int(np.flatnonzero(frame.dont_care[tolerance_field])[0])
            raise InputError(f"model row {row}: the {tolerance_field!r} column cannot be '*' (don't care)")
    elif default_tolerance is not None:
        tol = np.full(frame.n, float(default_tolerance))
    else:
        raise InputError(f"the models table has no {tolerance_field!r} column; its columns are {frame.names}")
    fields = [f for f in frame.names if f != tolerance_field]
    models = []
    for r in range(frame.n):
        values = {}
        for f in fields:
            arr = frame[f]
            if arr.ndim != 1:
                raise SchemaError(f"field {f!r} has {arr.shape[1]} components; feature models use scalar fields")
            dc = frame.dont_care.get(f)
            if dc is not None and dc[r]:
                continue
            v = float(arr[r])
            if not math.isfinite(v):
                raise InputError(f"model row {r} ({names[r]}): field {f!r} is {v}; write '*' for don't care")
            values[f] = v
        models.append(FeatureModel(str(names[r]), values, float(tol[r])))
    return models


def _data_columns(data, fields: Sequence[str], model: FeatureModel) -> np.ndarray:
    cols = []
    for f in fields:
        if f not in data:
            raise InputError(f"model {model.name!r} uses field {f!r}, which the data lacks; data fields are "
                             f"{data.names}")
        dc = data.dont_care.get(f)
        if dc is not None and dc.any():
            row = int(np.flatnonzero(dc)[0])
            raise InputError(f"data row {row} holds '*' (don't care) in field {f!r}; only model rows may")
        arr = np.asarray(data[f], dtype=np.float64)
        if arr.ndim != 1:
            raise SchemaError(f"field {f!r} has {arr.shape[1]} components; feature models use scalar fields")
        cols.append(arr)
    return np.column_stack(cols)


def match_models(models: Sequence[FeatureModel], data, *, scale: Mapping[str, float] | None = None,
                 method: str = "tree", m=None, workers: int = 1) -> MatchResult:
    """Match feature models to the rows of a data frame.

    Parameters
    ----------
    models : sequence of FeatureModel
    data : mks.frame.Frame
        Detected feature vectors; they must hold every field a model defines, with no don't-care value there.
        Rows with NaN in a model's fields cannot match it (one :class:`ExcludedRowsWarning` per field set).
    scale : mapping of str to float, optional
        Divisor per field (default 1) before distances are taken.
    method : {"tree", "spg"}
        Models in k-d trees queried by the data (fast), or models inserted into the data's SPG (the paper's
        first way). Both give the same result when ``m`` is None.
    m : int, optional
        Neighbours for the SPG method; default: every row (the paper's "large number of neighbors"). A smaller
        m can miss matches, exactly as the SPG definition says.
    workers : int
        Threads for the k-d tree queries.
    """
    if method not in ("tree", "spg"):
        raise InputError(f"method must be 'tree' or 'spg', got {method!r}")
    scale = dict(scale or {})
    bad = [f for f, s in scale.items() if not (math.isfinite(float(s)) and float(s) > 0)]
    if bad:
        raise InputError(f"scale of field(s) {bad} must be finite and > 0")
    n = data.n
    rows: list[np.ndarray] = [np.zeros(0, np.int64)] * len(models)
    dis: list[np.ndarray] = [np.zeros(0)] * len(models)
    groups: dict[tuple[str, ...], list[int]] = {}
    for i, mdl in enumerate(models):
        groups.setdefault(tuple(sorted(mdl.fields)), []).append(i)
    for fields, members in groups.items():
        X = _data_columns(data, fields, models[members[0]])
        s = np.array([float(scale.get(f, 1.0)) for f in fields])
        valid = np.isfinite(X).all(axis=1)
        keep = np.flatnonzero(valid)
        if keep.size < n:
            warnings.warn(f"{n - keep.size} data row(s) with NaN or inf in field(s) {list(fields)} cannot match "
                          f"(first: row {int(np.flatnonzero(~valid)[0])})", ExcludedRowsWarning, stacklevel=2)
        Xs = X[keep] / s
        M = np.array([[models[i].values[f] for f in fields] for i in members]) / s
        tol = np.array([models[i].tolerance for i in members])
        if method == "tree":
            found = _match_tree(M, tol, Xs, workers)
        else:
            found = _match_spg(M, tol, Xs, m, workers)
        for g, (r, d) in zip(members, found):
            rows[g], dis[g] = keep[r], d
    best = np.full(n, -1, dtype=np.int64)
    best_d = np.full(n, np.inf)
    for g in range(len(models)):
        better = dis[g] < best_d[rows[g]]
        best[rows[g][better]] = g
        best_d[rows[g][better]] = dis[g][better]
    return MatchResult(list(models), rows, dis, best, best_d)


def _match_tree(M, tol, Xs, workers):
    """Models in one k-d tree; each data row asks for the models within the largest tolerance."""
    out = [(np.zeros(0, np.int64), np.zeros(0)) for _ in range(len(M))]
    if len(Xs) == 0:
        return out
    index = KDIndex(M)
    indptr, mi, d = index.radius(Xs, float(tol.max()), workers=workers)
    row = np.repeat(np.arange(len(Xs)), np.diff(indptr))
    ok = d <= tol[mi]
    row, mi, d = row[ok], mi[ok], d[ok]
    order = np.lexsort((row, mi))
    row, mi, d = row[order], mi[order], d[order]
    cuts = np.searchsorted(mi, np.arange(len(M) + 1))
    return [(row[a:b].astype(np.int64), d[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]


def _match_spg(M, tol, Xs, m, workers):
    """Models inserted into the data; one SPG per distinct tolerance, threshold = tolerance."""
    out = [(np.zeros(0, np.int64), np.zeros(0)) for _ in range(len(M))]
    for t in np.unique(tol):
        sel = np.flatnonzero(tol == t)
        stack = np.concatenate([M[sel], Xs])
        G = proximity_graph(stack, m=len(stack) if m is None else m, threshold=float(t), workers=workers)
        g = len(sel)
        for local, model in enumerate(sel):
            a, b = G.indptr[local], G.indptr[local + 1]
            nb, d = G.indices[a:b], G.data[a:b]
            data_nb = nb >= g
            out[model] = ((nb[data_nb] - g).astype(np.int64), d[data_nb])
    return out
