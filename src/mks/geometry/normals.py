"""Surface normals, surface-variation curvature and the flat / non-flat point class.

Every normal is the eigenvector of the smallest eigenvalue of a neighbourhood's covariance (PCA, as PCL and
Open3D do). Neighbourhoods are the k nearest points, the points within a radius (both through a k-d tree), or,
for organized frames, an image window summed with integral images, whose size grows with depth and shrinks at
depth discontinuities.

Curvature is the *surface variation* of Pauly et al. (2002), ``λ0 / (λ0 + λ1 + λ2)`` with ``λ0 <= λ1 <= λ2``
the covariance eigenvalues: 0 on a plane, at most 1/3 for an isotropic blob.

A point is *flat* (the CSH class of Bedkowski et al.) when its neighbours fit a plane within a tolerance: the RMS
distance of the neighbours to their least-squares plane, ``sqrt(λ0)``, is at most ``tolerance`` metres.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry import _normals_kernels as _kern
from mks.geometry import _organized_kernels as _okern
from mks.geometry._rows import column_mean, finite_rows
from mks.spatial import _gridknn
from mks.spatial.kdtree import build_tree, check_tree, record_build
from mks.validation import as_points, check_int, check_positive

try:  # optional accelerator for k-NN queries; results are the same with scipy's cKDTree
    import pykdtree.kdtree as _pykdtree
except ImportError:  # pragma: no cover - depends on the environment
    _pykdtree = None

# Order of the six distinct covariance entries used throughout: xx xy xz yy yz zz.
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_CHUNK = 1 << 16
#: Clouds of at least this many points find their k nearest neighbours on a grid of cells, the covariance summed
#: in the same scan (exact; no tree and no neighbour index array, see :mod:`mks.spatial._gridknn`), unless a
#: tree is given or the cloud is too uneven for one cell size (then a k-d tree).
GRID_MIN_POINTS = 4096


# ------------------------------------------------------------------------------------------ eigen solver
def eig_sym3(cov6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and smallest-eigenvalue eigenvectors of many symmetric 3x3 matrices, in closed form.

    Parameters
    ----------
    cov6 : ndarray, shape (M, 6)
        The entries ``xx xy xz yy yz zz`` of each matrix.

    Returns
    -------
    evals : ndarray, shape (M, 3)
        Eigenvalues in ascending order (clipped at 0 from below, as for a covariance).
    evec0 : ndarray, shape (M, 3)
        Unit eigenvector of the smallest eigenvalue; NaN where the matrix is zero or not finite.

    Notes
    -----
    Trigonometric solution of the characteristic cubic (Smith 1961) on the matrix scaled to unit maximum entry,
    then the eigenvector as the largest cross product of two rows of ``A - λ0 I``. This is several times faster
    than batched ``numpy.linalg.eigh`` and agrees with it to ~1e-9 relative; a parallel numba kernel, one matrix per
    iteration.
    """
    c = np.ascontiguousarray(cov6, dtype=np.float64).reshape(-1, 6)
    return _kern.eig_sym3(c)


# --------------------------------------------------------------------------------------- neighbourhoods
def _products(p: np.ndarray) -> np.ndarray:
    return np.stack([p[:, i] * p[:, j] for i, j in _PAIRS], axis=1)


def _moments_to_cov(count: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """Covariance entries (M, 6) from counts (M,), sums (M, 3) and sums of products (M, 6); NaN where count < 3."""
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / count[:, None]
        cov = s2 / count[:, None] - _products(mean)
    cov[count < 3] = np.nan
    return cov


def _knn_index(pts: np.ndarray):
    """A k-NN tree over ``pts``: pykdtree when installed (faster k-NN queries), else scipy's cKDTree."""
    if _pykdtree is not None:
        record_build()
        return _pykdtree.KDTree(pts)
    return build_tree(pts)


def _knn_query(tree, queries: np.ndarray, k: int, *, upper_bound: float = np.inf,
              workers: int = -1) -> np.ndarray:
    """Indices (M, k) of the k nearest points of a :func:`_knn_index` tree; ``n`` marks a missing neighbour."""
    if _pykdtree is not None and isinstance(tree, _pykdtree.KDTree):
        _, idx = tree.query(queries, k=k, distance_upper_bound=None if np.isinf(upper_bound) else upper_bound)
    else:
        _, idx = tree.query(queries, k=k, distance_upper_bound=upper_bound, workers=workers)
    idx = np.asarray(idx, dtype=np.int64)
    return idx[:, None] if idx.ndim == 1 else idx


def _knn_cov(pts: np.ndarray, k: int, radius: float | None, workers: int, tree=None,
             tree_pts: np.ndarray | None = None) -> np.ndarray:
    """Covariance of each point's k nearest neighbours (itself included), optionally limited to a radius.

    A given ``tree`` indexes ``tree_pts`` (the same rows as ``pts``, possibly not centred); queries are issued in
    its coordinates.
    """
    n = len(pts)
    out = np.empty((n, 6))
    if tree is None and radius is None and n >= GRID_MIN_POINTS:
        grid = _gridknn.build(pts, k)
        if grid is not None and grid.suitable(k):
            far = _gridknn.knn_covariances(grid, k, out)
            del grid
            if far.size:  # points far from the rest: their neighbours from a tree
                out[far] = _knn_cov_rows(pts, far, k, workers)
            return out
    if tree is None:
        tree, tree_pts = _knn_index(pts), pts
    # Query in a spatially coherent order (a k-d tree's leaf order): neighbouring queries then share tree
    # paths and cache lines, which makes the queries of scrambled clouds several times faster.
    queries = np.arange(n)
    if n > _CHUNK:
        queries = tree.indices if isinstance(tree, cKDTree) else \
            build_tree(pts, balanced_tree=False, compact_nodes=False, leafsize=32).indices
    ub = np.inf if radius is None else float(radius)
    for lo in range(0, n, _CHUNK):
        q = queries[lo:lo + _CHUNK]
        idx = _knn_query(tree, tree_pts[q], k, upper_bound=ub, workers=workers)
        out[q] = _kern.gather_cov(pts, idx, n)
    return out


def _knn_cov_rows(pts: np.ndarray, rows: np.ndarray, k: int, workers: int) -> np.ndarray:
    """Covariance of the k nearest neighbours of the points ``pts[rows]`` only, through a k-d tree."""
    tree = _knn_index(pts)
    out = np.empty((len(rows), 6))
    for lo in range(0, len(rows), _CHUNK):
        idx = _knn_query(tree, pts[rows[lo:lo + _CHUNK]], k, workers=workers)
        out[lo:lo + _CHUNK] = _kern.gather_cov(pts, idx, len(pts))
    return out


def _radius_cov(pts: np.ndarray, tree: cKDTree, radius: float) -> np.ndarray:
    """Covariance of all points within ``radius`` of each point (itself included)."""
    from mks.geometry.clustering import coincident_groups

    groups = coincident_groups(pts)
    if groups is not None:
        # Coincident points: sum each distinct location once, weighted by its multiplicity (exact; 20,000
        # identical points would otherwise list 4·10⁸ pairs).
        loc, _, inverse = groups
        mult = np.bincount(inverse, minlength=len(loc)).astype(np.float64)
        return _radius_moments(loc, build_tree(loc), radius, mult)[inverse]
    return _radius_moments(pts, tree, radius, None)


def _radius_moments(pts: np.ndarray, tree: cKDTree, radius: float, mult: np.ndarray | None) -> np.ndarray:
    pairs = tree.sparse_distance_matrix(tree, radius, output_type="ndarray")
    # The "ndarray" output lists every pair within the radius, each point with itself included.
    i, j = pairs["i"], pairs["j"]
    n = len(pts)
    w = None if mult is None else mult[j]
    cnt = np.bincount(i, weights=w, minlength=n).astype(np.float64)
    s1 = np.stack([np.bincount(i, weights=pts[j, c] if w is None else pts[j, c] * w, minlength=n)
                   for c in range(3)], axis=1)
    prod = _products(pts)
    s2 = np.stack([np.bincount(i, weights=prod[j, c] if w is None else prod[j, c] * w, minlength=n)
                   for c in range(6)], axis=1)
    return _moments_to_cov(cnt, s1, s2)


def neighbourhood_covariances(points: np.ndarray, *, k: int = 16, radius: float | None = None,
                              max_nn: int | None = None, workers: int = -1, tree=None) -> np.ndarray:
    """Covariance of each point's neighbourhood, shape (N, 6) (entries ``xx xy xz yy yz zz``, m²).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Locations in metres; rows with NaN get NaN and are nobody's neighbour.
    k : int
        Number of nearest neighbours (the point itself included) when ``radius`` is None.
    radius : float, optional
        Use all neighbours within this distance (metres) instead; with ``max_nn``, at most the ``max_nn`` nearest.
    max_nn : int, optional
        Cap on the neighbours of a radius search (like Open3D's hybrid search).
    workers : int
        Threads for the k-d tree queries (-1: all cores).
    tree : scipy.spatial.cKDTree, optional
        A prebuilt index over the finite rows of ``points``, in order (``build_tree(points)`` when all rows are
        finite); built here when None.

    Returns
    -------
    ndarray, shape (N, 6)
        NaN rows for non-finite points and for neighbourhoods of fewer than 3 points.

    Notes
    -----
    NaN policy: rows holding NaN or inf are kept in place and give NaN rows (``as_points(nan="keep")``).
    """
    pts = as_points(points, nan="keep", name="points")
    if radius is None:
        check_int(k, "k", minimum=3)
    else:
        check_positive(radius, "radius")
    if max_nn is not None:
        check_int(max_nn, "max_nn", minimum=3)
    finite = finite_rows(pts)
    out = np.full((len(pts), 6), np.nan)
    m = int(finite.sum())
    if tree is not None:
        tree = check_tree(tree, m, name="tree")
    if m == 0:
        return out
    fp = pts[finite]
    tree_pts = fp
    fp = fp - column_mean(fp)  # centre so that sums of products keep their precision
    if radius is None:
        cov = _knn_cov(fp, min(int(k), m), None, workers, tree, tree_pts)
    elif max_nn is not None:
        cov = _knn_cov(fp, min(int(max_nn), m), radius, workers, tree, tree_pts)
    else:
        cov = _radius_cov(fp, build_tree(fp) if tree is None else tree, float(radius))
    out[finite] = cov
    return out


def _orient(normals: np.ndarray, points: np.ndarray, viewpoint) -> np.ndarray:
    vp = np.asarray(viewpoint, dtype=np.float64)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise InputError(f"viewpoint must be 3 finite numbers, got {viewpoint!r}")
    return _kern.orient(normals, points, vp)


def _curvature(evals: np.ndarray) -> np.ndarray:
    tot = evals.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        curv = evals[:, 0] / tot
    curv[tot == 0] = 0.0
    return curv


def estimate_normals_array(points: np.ndarray, *, k: int = 16, radius: float | None = None,
                           max_nn: int | None = None, viewpoint=(0.0, 0.0, 0.0), workers: int = -1,
                           return_eigenvalues: bool = False, tree=None):
    """PCA normals and surface-variation curvature of an unorganized cloud.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Locations in metres. NaN rows give NaN normals and curvature.
    k : int
        Neighbours per point, the point included (used when ``radius`` is None).
    radius : float, optional
        Neighbourhood radius in metres instead of k nearest; ``max_nn`` caps it.
    max_nn : int, optional
        At most this many nearest neighbours within ``radius``.
    viewpoint : array_like, shape (3,)
        Normals are flipped to point toward this position (the sensor), same frame as ``points``.
    workers : int
        Threads for scipy's k-d tree (-1: all cores); pykdtree, when installed, uses its OpenMP threads.
    return_eigenvalues : bool
        Also return the covariance eigenvalues (N, 3), ascending, in m².
    tree : scipy.spatial.cKDTree, optional
        Prebuilt index over the finite rows of ``points`` (see :func:`neighbourhood_covariances`).

    Returns
    -------
    normals : ndarray, shape (N, 3), float64
        Unit normals; NaN where a neighbourhood has fewer than 3 points or is degenerate.
    curvature : ndarray, shape (N,), float64
        ``λ0 / (λ0 + λ1 + λ2)`` in [0, 1/3].
    evals : ndarray, shape (N, 3)
        Only with ``return_eigenvalues``.

    Notes
    -----
    NaN policy: kept in place (``as_points(nan="keep")``); NaN rows give NaN normals and curvature.
    """
    pts = as_points(points, nan="keep", name="points")
    cov = neighbourhood_covariances(pts, k=k, radius=radius, max_nn=max_nn, workers=workers, tree=tree)
    evals, normals = eig_sym3(cov)
    normals = _orient(normals, pts, viewpoint)
    curv = _curvature(evals)
    if return_eigenvalues:
        return normals, curv, evals
    return normals, curv


# -------------------------------------------------------------------------------------- organized frames
def organized_window_sizes(z: np.ndarray, *, window: int = 4, reference_depth: float = 1.0,
                           max_window: int = 12, depth_dependent: bool = True,
                           max_depth_change: float = 0.02) -> np.ndarray:
    """Half-size in pixels of each pixel's normal-estimation window, shape (H, W), int.

    ``z`` is the depth image (metres; NaN = no return). The window is ``window`` pixels at ``reference_depth``
    metres and grows in proportion to depth (range noise grows with depth), at most ``max_window``; it never reaches past a depth discontinuity (neighbouring depths
    differing by more than ``max_depth_change`` times the depth), except that it is at least 1.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    if z.ndim != 2:
        raise InputError(f"the depth image must have shape (H, W), got {z.shape}")
    # One parallel numba pass for the sizes and the edges, then an exact chessboard chamfer transform.
    return _okern.window_sizes(z, int(window), float(reference_depth), int(max_window), bool(depth_dependent),
                               float(max_depth_change))


def organized_covariances(xyz_image: np.ndarray, *, origin=(0.0, 0.0, 0.0), window: int = 4,
                          reference_depth: float = 1.0, max_window: int = 12, depth_dependent: bool = True,
                          max_depth_change: float = 0.02, min_valid: float = 0.25) -> np.ndarray:
    """Covariance of each pixel's image window through integral images, shape (H*W, 6).

    Parameters
    ----------
    xyz_image : ndarray, shape (H, W, 3)
        Organized locations in metres; NaN = no return.
    origin : array_like, shape (3,)
        Sensor position: "depth" is each point's distance from it (so no sensor orientation is needed; PCD
        viewpoint orientations are often unreliable).
    window, reference_depth, max_window, depth_dependent, max_depth_change
        See :func:`organized_window_sizes`.
    min_valid : float
        Fraction of a window's pixels that must be valid (and at least 3); otherwise NaN.
    """
    img = np.asarray(xyz_image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"organized locations must have shape (H, W, 3), got {img.shape}")
    h, w, _ = img.shape
    img = np.ascontiguousarray(img)
    # numba passes: validity, range and centre; the 10-channel integral image; the window moments, O(1) each.
    valid, rng, centre = _kern.organized_prepare(img, np.asarray(origin, dtype=np.float64).reshape(3))
    if not valid.any():
        return np.full((h * w, 6), np.nan)
    # One row block: the two-pass order of additions, so these sums equal a row-then-column cumulative sum.
    integral = _okern.integral_moments(img, valid, centre, 1)
    r = organized_window_sizes(rng, window=window,
                               reference_depth=reference_depth, max_window=max_window,
                               depth_dependent=depth_dependent, max_depth_change=max_depth_change)
    return _kern.window_covariances(integral, np.ascontiguousarray(r, dtype=np.int64), valid, float(min_valid))


def organized_normals(xyz_image: np.ndarray, *, origin=(0.0, 0.0, 0.0), viewpoint=None, window: int = 4,
                      reference_depth: float = 1.0, max_window: int = 12, depth_dependent: bool = True,
                      max_depth_change: float = 0.02, min_valid: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Normals and surface variation of each pixel's image window (integral images), in one fused pass.

    The normals of :func:`organized_covariances` followed by :func:`eig_sym3` and the orientation, without the
    (H*W, 6) and (H*W, 3) temporaries: the integral image is summed in row blocks (one per thread) and the
    smallest eigenpair found by Newton's method on the characteristic polynomial, so the two agree to about
    1e-6 (rounding). Every operation is float64; the results are rounded once to float32, whose 7 digits are
    far below the noise of any window normal.

    Parameters
    ----------
    xyz_image : ndarray, shape (H, W, 3)
        Organized locations in metres; NaN = no return.
    origin : array_like, shape (3,)
        Sensor position, for the ranges that scale the windows.
    viewpoint : array_like, shape (3,), optional
        Normals are flipped toward it; default ``origin``.
    window, reference_depth, max_window, depth_dependent, max_depth_change, min_valid
        See :func:`organized_covariances`.

    Returns
    -------
    normals : ndarray, shape (H*W, 3), float32
        Unit normals; NaN where the window is too empty or degenerate.
    curvature : ndarray, shape (H*W,), float32
        ``min(λ0 / (λ0 + λ1 + λ2), 1)``; NaN with the normal (or where the window covariance is zero).
    """
    img = np.asarray(xyz_image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"organized locations must have shape (H, W, 3), got {img.shape}")
    h, w, _ = img.shape
    img = np.ascontiguousarray(img)
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    vp = origin if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise InputError(f"viewpoint must be 3 finite numbers, got {viewpoint!r}")
    valid, rng, centre = _kern.organized_prepare(img, origin)
    if not valid.any():
        return np.full((h * w, 3), np.nan, np.float32), np.full(h * w, np.nan, np.float32)
    integral = _okern.integral(img, valid, centre)
    r = organized_window_sizes(rng, window=window, reference_depth=reference_depth, max_window=max_window,
                               depth_dependent=depth_dependent, max_depth_change=max_depth_change)
    return _okern.window_normals(integral, r, valid, float(min_valid), img.reshape(h * w, 3), vp)


# ------------------------------------------------------------------------------------------- frame API
def _frame_covariances(frame: Frame, k, radius, max_nn, organized_kw, tree=None) -> tuple[np.ndarray, np.ndarray]:
    pts = as_points(frame, nan="keep", name="frame")
    if k is None and radius is None and frame.is_organized:
        return pts, organized_covariances(pts.reshape(frame.shape + (3,)), origin=frame.sensor_origin,
                                          **organized_kw)
    if organized_kw:
        raise InputError(f"options {sorted(organized_kw)} apply only to organized frames without k or radius")
    return pts, neighbourhood_covariances(pts, k=16 if k is None else k, radius=radius, max_nn=max_nn, tree=tree)


def estimate_normals(frame: Frame, *, k: int | None = None, radius: float | None = None,
                     max_nn: int | None = None, viewpoint=None, tree=None, **organized_kw) -> Frame:
    """A frame with ``normal_x normal_y normal_z curvature`` added (float32), layout kept.

    Parameters
    ----------
    frame : Frame
        Needs ``x y z``.
    k : int, optional
        k nearest neighbours (default 16 for unorganized frames).
    radius : float, optional
        Neighbourhood radius in metres instead of k; ``max_nn`` caps it.
    max_nn : int, optional
        At most this many neighbours within ``radius``.
    viewpoint : array_like, shape (3,), optional
        Normals point toward it; default the frame's sensor origin (``frame.sensor_origin``).
    tree : scipy.spatial.cKDTree, optional
        Prebuilt index over the frame's finite points, in row order (``build_tree(frame.finite().xyz)``); built
        here when None. Image windows (organized frames without ``k`` or ``radius``) need no tree.
    **organized_kw
        For an organized frame with neither ``k`` nor ``radius``: integral-image windows over the image with
        ``window``, ``reference_depth``, ``max_window``, ``depth_dependent``, ``max_depth_change``, ``min_valid``
        (see :func:`organized_covariances`).

    Returns
    -------
    Frame
        Same rows and organized shape; NaN normal and curvature where the neighbourhood was too small.

    Notes
    -----
    NaN policy: NaN rows are kept and get NaN normals; a frame with no finite point is an
    :class:`~mks.errors.InputError`.
    """
    if not isinstance(frame, Frame):
        raise InputError(f"estimate_normals needs a Frame, got {type(frame).__name__}; "
                         "use estimate_normals_array for arrays")
    if frame.n == 0:
        raise InputError("estimate_normals: the frame is empty")
    if not frame.finite_mask().any():
        raise InputError(f"estimate_normals: all {frame.n} points are NaN or inf")
    if k is None and radius is None and frame.is_organized:
        # Image windows: one fused pass gives the float32 normals and curvature directly.
        pts = as_points(frame, nan="keep", name="frame")
        nrm, curv = organized_normals(pts.reshape(frame.shape + (3,)), origin=frame.sensor_origin,
                                      viewpoint=frame.sensor_origin if viewpoint is None else viewpoint,
                                      **organized_kw)
        return frame.with_fields({"normal_x": nrm[:, 0], "normal_y": nrm[:, 1], "normal_z": nrm[:, 2],
                                  "curvature": curv})
    pts, cov = _frame_covariances(frame, k, radius, max_nn, organized_kw, tree)
    evals, normals = eig_sym3(cov)
    normals = _orient(normals, pts, frame.sensor_origin if viewpoint is None else viewpoint)
    curv = _curvature(evals)
    nrm = normals.astype(np.float32)
    return frame.with_fields({"normal_x": nrm[:, 0], "normal_y": nrm[:, 1], "normal_z": nrm[:, 2],
                              "curvature": np.minimum(curv, 1.0).astype(np.float32)})


def _any_evals(points_or_frame, k, radius, max_nn, organized_kw) -> np.ndarray:
    if isinstance(points_or_frame, Frame):
        _, cov = _frame_covariances(points_or_frame, k, radius, max_nn, organized_kw)
    else:
        if organized_kw:
            raise InputError(f"options {sorted(organized_kw)} apply only to organized frames")
        cov = neighbourhood_covariances(points_or_frame, k=16 if k is None else k, radius=radius, max_nn=max_nn)
    return eig_sym3(cov)[0]


def plane_rms(points_or_frame, *, k: int | None = None, radius: float | None = None,
              max_nn: int | None = None, **organized_kw) -> np.ndarray:
    """RMS distance (metres) of each point's neighbours to their least-squares plane, ``sqrt(λ0)``, shape (N,).

    Neighbourhoods as in :func:`estimate_normals` (``k`` defaults to 16 for unorganized input); NaN where a
    neighbourhood is too small.
    """
    return np.sqrt(_any_evals(points_or_frame, k, radius, max_nn, organized_kw)[:, 0])


def flat_mask(points_or_frame, *, k: int | None = 30, radius: float | None = None, max_nn: int | None = None,
              tolerance: float = 0.002, max_curvature: float | None = None, **organized_kw) -> np.ndarray:
    """The flat / non-flat point class of the Complex Shape Histogram, shape (N,), bool.

    A point is flat when the RMS distance of its neighbours to their least-squares plane (``sqrt(λ0)``, see
    :func:`plane_rms`) is at most ``tolerance`` metres and, if ``max_curvature`` is given, its surface variation
    is at most that too. Points with NaN locations or too few neighbours are not flat.

    Parameters
    ----------
    points_or_frame : Frame or array_like, shape (N, 3)
    k, radius, max_nn
        Neighbourhood as in :func:`estimate_normals_array`; pass ``k=None`` with an organized frame for image
        windows (``**organized_kw``).
    tolerance : float
        Largest RMS plane distance of a flat neighbourhood, metres. The default (2 mm) sits above the range
        noise of a Kinect-class sensor at 1 m.
    max_curvature : float, optional
        Also require ``λ0 / (λ0 + λ1 + λ2) <= max_curvature`` (scale-free).
    """
    check_positive(tolerance, "tolerance", allow_zero=True)
    evals = _any_evals(points_or_frame, k, radius, max_nn, organized_kw)
    with np.errstate(invalid="ignore"):
        flat = np.sqrt(evals[:, 0]) <= tolerance
        if max_curvature is not None:
            flat &= _curvature(evals) <= max_curvature
    return flat
