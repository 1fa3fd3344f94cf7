"""Ground filtering of airborne or terrestrial laser points: the simple morphological filter (SMRF).

SMRF (Pingel, Clarke & McBride 2013) is a progressive morphological filter (Zhang et al. 2003) with a
slope-adaptive final test:

1. grid the points into a minimum-elevation surface of ``cell`` metres, fill empty cells by interpolation, and
   drop isolated low outliers (cells far below their neighbourhood's median);
2. open the surface with disks of growing radius up to ``max_window`` metres; a cell whose elevation drops by
   more than ``slope * radius`` at some step is an object cell (buildings and trees disappear at the window that
   spans them, terrain of slope below ``slope`` never drops that much);
3. interpolate a provisional bare-earth model (DEM) from the remaining cells;
4. a point is ground when it lies within ``threshold + scalar * local DEM slope`` metres of the DEM, so that
   steep terrain tolerates the larger errors of the interpolation there.

The errors follow the ISPRS filter comparison (Sithole & Vosselman 2004): type I = ground points rejected,
type II = object points accepted as ground, total = all misclassified, each as a fraction.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy import sparse
from scipy.sparse.linalg import spsolve

from mks.errors import InputError
from mks.frame import Frame
from mks.validation import as_points, check_positive


@dataclasses.dataclass
class GroundFilter:
    """The simple morphological filter; fit on a cloud, then classify its points or others in the same area.

    Parameters
    ----------
    cell : float
        Grid cell in metres; about the point spacing (ISPRS samples: 1-1.5 m).
    slope : float
        Largest terrain slope (rise over run) of the opening step.
    max_window : float
        Radius in metres of the largest opening disk: about the half-width of the largest building.
    threshold : float
        Metres a ground point may lie from the DEM on flat terrain.
    scalar : float
        Metres of extra tolerance per unit of DEM slope.
    low_outlier : float
        Metres below the median of the 5x5-cell neighbourhood at which a cell minimum is an outlier (multipath
        and other false low returns) and is ignored; ``inf`` disables the test.
    max_cells : int
        Most cells the grid may have; a larger grid (a tiny ``cell`` over a wide area) raises
        :class:`~mks.errors.InputError` before memory is taken. Far outliers (points separated from the bulk
        of the cloud by an empty gap wider than ``max(10 * max_window, 100 * cell)`` and holding under 1 % of
        the points) are left out of the grid with a warning and are not ground, so one stray point kilometres
        away does not size the grid.

    Attributes
    ----------
    dem_ : ndarray, shape (rows, cols)
        Provisional bare-earth elevation after :meth:`fit`, in the coordinates of the fitted points.
    origin_ : ndarray, shape (2,)
        x, y of the grid corner.
    ground_ : ndarray, shape (N,), bool
        Classification of the fitted points.
    """

    cell: float = 1.0
    slope: float = 0.15
    max_window: float = 18.0
    threshold: float = 0.5
    scalar: float = 1.25
    low_outlier: float = 5.0
    max_cells: int = 20_000_000

    def __post_init__(self):
        for name in ("cell", "max_window", "threshold"):
            check_positive(getattr(self, name), f"ground filter: {name}")
        for name in ("slope", "scalar"):
            check_positive(getattr(self, name), f"ground filter: {name}", allow_zero=True)
        check_positive(self.low_outlier, "ground filter: low_outlier", allow_inf=True)
        check_positive(self.max_cells, "ground filter: max_cells")

    def fit(self, points: np.ndarray) -> "GroundFilter":
        """Build the bare-earth model from ``points`` (N, 3) metres and classify them (``ground_``).

        NaN policy: a row holding NaN or inf raises :class:`~mks.errors.InputError` (``as_points(nan="raise")``);
        :func:`classify_ground` drops them for a frame.
        """
        pts = _check_points(points)
        used = self._grid_points(pts)
        grid_pts = pts[used]
        self.origin_ = grid_pts[:, :2].min(axis=0)
        rc = np.floor((grid_pts[:, :2] - self.origin_) / self.cell).astype(np.int64)
        shape = tuple(rc.max(axis=0) + 1)
        zmin = np.full(shape, np.inf)
        np.minimum.at(zmin, (rc[:, 0], rc[:, 1]), grid_pts[:, 2])
        filled = np.isfinite(zmin)
        _check_occupancy(filled, self.cell)
        if self._far_message:
            import warnings

            warnings.warn(self._far_message, stacklevel=2)
        if np.isfinite(self.low_outlier):
            surf = _inpaint(zmin, filled)
            med = ndimage.median_filter(surf, size=5, mode="nearest")
            filled &= surf >= med - self.low_outlier
        surface = _inpaint(zmin, filled)
        objects = self._progressive_opening(surface)
        self.dem_ = _inpaint(surface, filled & ~objects)
        self.ground_ = self.predict(pts)
        self.ground_[~used] = False
        return self

    def _grid_points(self, pts: np.ndarray) -> np.ndarray:
        """Mask of the points that size the grid: all but far outliers; raise if the grid is still too large."""
        n = len(pts)
        used = np.ones(n, dtype=bool)
        gap = max(10.0 * self.max_window, 100.0 * self.cell)
        for axis in (0, 1):
            order = np.argsort(pts[:, axis], kind="stable")
            v = pts[order, axis]
            cuts = np.flatnonzero(np.diff(v) > gap) + 1
            if len(cuts) == 0:
                continue
            bounds = np.r_[0, cuts, n]
            sizes = np.diff(bounds)
            small = sizes <= max(0.01 * n, 1)
            small[np.argmax(sizes)] = False
            for k in np.flatnonzero(small):
                used[order[bounds[k]:bounds[k + 1]]] = False
        if not used.any():
            used[:] = True
        n_far = int(n - used.sum())
        self._far_message = (f"ground filter: {n_far} point(s) lie more than {gap:g} m from the bulk of the cloud; "
                             "left out of the grid and not ground") if n_far else ""
        radii = int(np.ceil(self.max_window / self.cell))
        if radii > _MAX_OPENING_STEPS:
            raise InputError(f"ground filter: max_window / cell = {self.max_window:g} / {self.cell:g} makes {radii} "
                             f"opening steps, more than {_MAX_OPENING_STEPS}; use a larger cell")
        span = pts[used, :2].max(axis=0) - pts[used, :2].min(axis=0)
        with np.errstate(over="ignore", invalid="ignore"):
            cells = np.floor(span / self.cell) + 1
            total = float(np.prod(cells))
        if np.isfinite(total) and total * radii * radii > _MAX_OPENING_WORK:
            raise InputError(f"ground filter: a grid of {total:.3g} cells opened in {radii} steps of {self.cell:g} m "
                             f"(max_window {self.max_window:g} m) is too much work; use a larger cell")
        if not np.isfinite(total) or total > self.max_cells:
            raise InputError(f"ground filter: the cloud spans {span[0]:.4g} x {span[1]:.4g} m, a grid of "
                             f"{total:.3g} cells of {self.cell:g} m, more than max_cells {self.max_cells}; "
                             "use a larger cell")
        return used

    def fit_predict(self, points: np.ndarray) -> np.ndarray:
        """:meth:`fit` and return ``ground_``."""
        return self.fit(points).ground_

    def predict(self, points: np.ndarray) -> np.ndarray:
        """Ground mask (N,) of points in the fitted area: within the slope-scaled threshold of the DEM (NaN
        policy: raise, as :meth:`fit`)."""
        if not hasattr(self, "dem_"):
            raise InputError("ground filter: call fit() before predict()")
        pts = _check_points(points)
        # Cell centres sit at (i + 0.5) * cell, so a point's fractional cell coordinate is shifted by 0.5.
        coords = ((pts[:, :2] - self.origin_) / self.cell - 0.5).T
        dem = ndimage.map_coordinates(self.dem_, coords, order=1, mode="nearest")
        # A grid of one row or column has no slope across it (np.gradient needs two samples).
        gr = np.gradient(self.dem_, self.cell, axis=0) if self.dem_.shape[0] > 1 else np.zeros_like(self.dem_)
        gc = np.gradient(self.dem_, self.cell, axis=1) if self.dem_.shape[1] > 1 else np.zeros_like(self.dem_)
        grad = np.hypot(gr, gc)
        slope = ndimage.map_coordinates(grad, coords, order=1, mode="nearest")
        return np.abs(pts[:, 2] - dem) <= self.threshold + self.scalar * slope

    def _progressive_opening(self, surface: np.ndarray) -> np.ndarray:
        objects = np.zeros(surface.shape, dtype=bool)
        current = surface
        for radius in range(1, int(np.ceil(self.max_window / self.cell)) + 1):
            opened = _disk_filter(_disk_filter(current, radius, ndimage.minimum_filter1d, np.minimum),
                                  radius, ndimage.maximum_filter1d, np.maximum)
            objects |= current - opened > self.slope * radius * self.cell
            current = opened
            if current.min() == current.max():
                # The opening of a constant surface is itself: no later step can mark a cell (an exact early
                # stop, once the disk spans the grid; it bounds the cost of small grids with large windows).
                break
        return objects


def _disk_filter(img: np.ndarray, radius: int, filter1d, combine) -> np.ndarray:
    """Grey erosion or dilation by the disk ``dx² + dy² <= radius²`` (edges replicated).

    The disk is a stack of horizontal segments, one per row offset: a 1-D running min / max per segment
    length (van Herk / Gil-Werman, O(1) per pixel) and a shifted combine, O(radius) per pixel instead of the
    O(radius²) of a 2-D footprint.
    """
    h = img.shape[0]
    out = None
    rows = np.arange(h)
    by_width = {}
    for dy in range(-radius, radius + 1):
        half = int(np.floor(np.sqrt(radius * radius - dy * dy)))
        if half not in by_width:
            by_width[half] = filter1d(img, 2 * half + 1, axis=1, mode="nearest")
        shifted = by_width[half][np.clip(rows + dy, 0, h - 1)]
        out = shifted if out is None else combine(out, shifted, out=out)
    return out


def _inpaint(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the cells not ``known`` with the harmonic (membrane) interpolation of the known ones.

    Each unknown cell equals the mean of its 4-neighbours inside the grid: a sparse linear system over the
    unknown cells, as the spring / Laplacian in-painting that SMRF uses. Unlike a Delaunay interpolation it is
    fast on grid points (which are degenerate for qhull) and extrapolates smoothly to the borders.
    """
    if known.all():
        return values.copy()
    if not known.any():
        raise InputError("ground filter: no usable grid cell (all points rejected as outliers)")
    h, w = values.shape
    unknown = ~known
    index = np.full((h, w), -1, dtype=np.int64)
    index[unknown] = np.arange(int(unknown.sum()))
    m = int(unknown.sum())
    ur, uc = np.nonzero(unknown)
    rows, cols, vals = [], [], []
    rhs = np.zeros(m)
    degree = np.zeros(m)
    ids = index[ur, uc]
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nr, nc = ur + dr, uc + dc
        inside = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
        degree += inside
        nr, nc, me = nr[inside], nc[inside], ids[inside]
        nb = index[nr, nc]
        free = nb >= 0
        rows.append(me[free])
        cols.append(nb[free])
        vals.append(-np.ones(int(free.sum())))
        np.add.at(rhs, me[~free], values[nr[~free], nc[~free]])
    rows.append(ids)
    cols.append(ids)
    vals.append(degree)
    A = sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m))
    out = values.copy()
    out[ur, uc] = spsolve(A, rhs)
    return out


# The in-painting solves one sparse system over the empty cells; beyond this many, a grid that is nearly all
# empty (a cell far below the point spacing) would take gigabytes in the sparse factorization.
_MAX_EMPTY_CELLS = 100_000
# The progressive opening does about cells x steps² element operations (steps = max_window / cell).
_MAX_OPENING_STEPS = 1000
_MAX_OPENING_WORK = 1e10
_MIN_FILLED_FRACTION = 0.05


def _check_occupancy(filled: np.ndarray, cell: float) -> None:
    empty = int(filled.size - np.count_nonzero(filled))
    if empty > _MAX_EMPTY_CELLS and filled.mean() < _MIN_FILLED_FRACTION:
        raise InputError(f"ground filter: only {100 * filled.mean():.2g} % of the {filled.shape[0]} x "
                         f"{filled.shape[1]} grid cells of {cell:g} m hold a point: the cell is much smaller than "
                         "the point spacing; use a larger cell (about the point spacing)")


def _check_points(points) -> np.ndarray:
    return as_points(points, nan="raise", min_points=3, name="ground filter: points")


def classify_ground(frame: Frame, *, settings: GroundFilter | None = None) -> np.ndarray:
    """Ground mask (N,) of a frame's points; non-finite points are not ground (NaN policy: drop, and report
    them as not ground).

    Coordinates are shifted by their mean in float64 before filtering, so that UTM coordinates stored as float32
    keep their precision.
    """
    filt = dataclasses.replace(settings) if settings is not None else GroundFilter()
    try:
        pts, rows = as_points(frame, nan="drop", min_points=3, name="ground filter: frame", return_index=True)
    except InputError as exc:
        raise InputError(f"{exc} (the frame has {frame.n} rows)") from None
    # The median, not the mean: one far outlier must not shift the bulk of the cloud away from float precision.
    pts = pts - np.median(pts, axis=0)
    out = np.zeros(frame.n, dtype=bool)
    out[rows] = filt.fit_predict(pts)
    return out


def filter_errors(predicted: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Type I, type II and total error of a ground classification (Sithole & Vosselman 2004).

    Parameters
    ----------
    predicted, truth : ndarray, shape (N,), bool
        True = ground.

    Returns
    -------
    dict
        ``type1`` (ground rejected / ground), ``type2`` (object accepted / objects), ``total`` (misclassified /
        all), each a fraction in [0, 1] (NaN when its denominator is 0), and the counts ``n_ground``,
        ``n_object``.
    """
    p = np.asarray(predicted, dtype=bool)
    t = np.asarray(truth, dtype=bool)
    if p.shape != t.shape or p.ndim != 1:
        raise InputError(f"predicted and truth must be equal-length 1-D masks, got {p.shape} and {t.shape}")
    ng, no = int(t.sum()), int((~t).sum())
    e1 = int((t & ~p).sum())
    e2 = int((~t & p).sum())
    return {
        "type1": e1 / ng if ng else float("nan"),
        "type2": e2 / no if no else float("nan"),
        "total": (e1 + e2) / t.size if t.size else float("nan"),
        "n_ground": ng,
        "n_object": no,
    }


def membership_mask(frame: Frame, subset: Frame) -> np.ndarray:
    """Rows of ``frame`` whose stored ``x y z`` occur exactly (bit for bit, as float32) in ``subset``, (N,) bool.

    The ISPRS reference of a sample is the file of its ground points, so the ground truth of each point of the
    full cloud is its membership in that file.
    """
    def rows(fr: Frame) -> np.ndarray:
        xyz = np.ascontiguousarray(np.column_stack([np.asarray(fr[c], dtype=np.float32) for c in "xyz"]))
        return xyz.view(np.dtype((np.void, 12))).reshape(-1)

    return np.isin(rows(frame), rows(subset))
