"""Shape classification of segments: a scikit-learn estimator over the descriptors of :mod:`mks.models.descriptors`.

:class:`ShapeClassifier` turns each segment (a :class:`~mks.frame.Frame` or an ``(N, 3)`` array) into a descriptor
vector, standardizes it, and trains one support vector machine per class (one-vs-rest). Platt scaling fitted on
out-of-fold decision values (:class:`~sklearn.calibration.CalibratedClassifierCV`) turns their decision values
into class probabilities. With two classes and ``kernel="linear"`` it is the thesis's classifier; ``kernel="rbf"`` and more
classes go beyond it. It follows the scikit-learn estimator rules (parameters only stored by ``__init__``, fitted
state in attributes ending in ``_``), so ``clone``, ``Pipeline``, ``GridSearchCV`` and ``cross_val_score`` work.

Model files (:func:`save_model`, :func:`load_model`) use the skops format, not pickle: loading rebuilds only types
on an allowlist and never runs code stored in the file (see ``docs/classification.md``, "Trust model").
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.calibration import CalibratedClassifierCV
from sklearn.multiclass import OneVsRestClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted

from mks.errors import ConfigError, FormatError, InputError
from mks.frame import Frame
from mks.io import check_input_path
from mks.io._common import atomic_writer
from mks.models.descriptors import describe_many, make_settings

KERNELS = ("linear", "rbf")
PRECOMPUTED = "precomputed"

#: Version of the model-file contents; :func:`load_model` refuses files of other versions.
MODEL_FORMAT = 1


class ShapeClassifier(ClassifierMixin, BaseEstimator):
    """Classify segments by a global shape descriptor and one-vs-rest support vector machines.

    Parameters
    ----------
    descriptor : str
        ``"csh"`` (Complex Shape Histogram), ``"ppf"``, ``"esf"``, names joined by ``+``, or ``"precomputed"``
        (``X`` is then an ``(n_samples, n_features)`` array of descriptor vectors). The default, the point pair
        feature histogram with a linear SVM, is the best configuration measured (``docs/classification.md``):
        as good as CSH on the real box / cylinder segments, better on noisy, partial multi-class views.
    kernel : {"linear", "rbf"}
        SVM kernel: linear (the thesis) or Gaussian.
    C : float
        SVM penalty (larger fits the training set more closely).
    gamma : float or {"scale", "auto"}
        RBF kernel width (ignored by the linear kernel), as in :class:`sklearn.svm.SVC`.
    descriptor_params : mapping, optional
        Descriptor settings by name (see :func:`mks.models.descriptors.make_settings`), e.g.
        ``{"n_angle_bins": 8, "max_pairs": 5000}``.
    standardize : bool
        Scale every descriptor entry to zero mean and unit variance over the training set before the SVM.
    class_weight : {"balanced"} or None
        Weight classes inversely to their frequency, as in :class:`sklearn.svm.SVC`.

    Attributes
    ----------
    classes_ : ndarray, shape (n_classes,)
        Class labels, sorted.
    pipeline_ : sklearn.pipeline.Pipeline
        The fitted scaler and one-vs-rest SVMs.
    n_descriptor_features_ : int
        Length of the descriptor vector.
    """

    def __init__(self, descriptor: str = "ppf", kernel: str = "linear", C: float = 1.0, gamma="scale",
                 descriptor_params: Mapping | None = None, standardize: bool = True,
                 class_weight: str | None = "balanced"):
        self.descriptor = descriptor
        self.kernel = kernel
        self.C = C
        self.gamma = gamma
        self.descriptor_params = descriptor_params
        self.standardize = standardize
        self.class_weight = class_weight

    # ------------------------------------------------------------------------------------------ helpers
    def _check_params(self) -> None:
        if self.kernel not in KERNELS:
            raise ConfigError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        try:
            c_ok = float(self.C) > 0 and np.isfinite(float(self.C))
        except (TypeError, ValueError):
            c_ok = False
        if not c_ok:
            raise ConfigError(f"C must be a positive number, got {self.C!r}")
        if self.class_weight not in (None, "balanced"):
            raise ConfigError(f"class_weight must be 'balanced' or None, got {self.class_weight!r}")
        if self.descriptor == PRECOMPUTED:
            if self.descriptor_params:
                raise ConfigError("descriptor_params do not apply to descriptor='precomputed'")
        else:
            make_settings(self.descriptor, self.descriptor_params)

    def transform(self, X) -> np.ndarray:
        """Descriptor vectors of segments, shape (n_samples, n_features) (no fitting needed)."""
        self._check_params()
        if self.descriptor == PRECOMPUTED:
            F = np.asarray(X, dtype=np.float64)
            if F.ndim != 2 or not np.isfinite(F).all():
                raise InputError(f"with descriptor='precomputed', X must be a finite 2-D array, got shape "
                                 f"{F.shape}")
            return F
        return describe_many(_as_segments(X), self.descriptor, self.descriptor_params)

    def _features(self, X) -> np.ndarray:
        F = self.transform(X)
        if F.shape[1] != self.n_descriptor_features_:
            raise InputError(f"descriptors have {F.shape[1]} entries, the model was trained on "
                             f"{self.n_descriptor_features_}")
        return F

    # ------------------------------------------------------------------------------------- estimator API
    def fit(self, X, y) -> "ShapeClassifier":
        """Compute the descriptors of ``X`` and train the SVMs.

        Parameters
        ----------
        X : sequence of Frame or array_like (N_i, 3)
            Segments (or a descriptor array with ``descriptor="precomputed"``).
        y : array_like, shape (n_samples,)
            Class labels (strings or integers); at least two classes.
        """
        return self.fit_from_descriptors(self.transform(X), y)

    def fit_from_descriptors(self, F: np.ndarray, y) -> "ShapeClassifier":
        """Train on descriptor vectors already computed by :meth:`transform` with these parameters (lets a
        caller reuse them, e.g. for cross-validation before the final fit)."""
        self._check_params()
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or not np.isfinite(F).all():
            raise InputError(f"descriptors must be a finite 2-D array, got shape {F.shape}")
        y = np.asarray(y)
        if y.ndim != 1 or len(y) != len(F):
            raise InputError(f"y must hold one label per segment: {len(F)} segments, labels of shape {y.shape}")
        check_classification_targets(y)
        classes, counts = np.unique(y, return_counts=True)
        if len(classes) < 2:
            raise InputError(f"training needs at least two classes, got only {classes.tolist()}")
        if counts.min() < 2:
            raise InputError(f"class {str(classes[counts.argmin()])!r} has one training segment; probability "
                             "calibration needs at least 2 per class")
        svc = SVC(kernel=self.kernel, C=float(self.C), gamma=self.gamma, class_weight=self.class_weight)
        # Platt scaling fitted on out-of-fold decision values; the SVMs themselves see all training data.
        # (An integer cv means unshuffled stratified folds, and keeps the model file free of a splitter object.)
        calibrated = CalibratedClassifierCV(OneVsRestClassifier(svc), method="sigmoid",
                                            cv=int(min(5, counts.min())), ensemble=False)
        steps = [("scale", StandardScaler())] if self.standardize else []
        steps.append(("svm", calibrated))
        self.pipeline_ = Pipeline(steps).fit(F, y)
        self.classes_ = self.pipeline_.classes_
        self.n_descriptor_features_ = int(F.shape[1])
        self.mks_model_format_ = MODEL_FORMAT
        return self

    def decision_function(self, X) -> np.ndarray:
        """One-vs-rest SVM decision values, shape (n_samples,) for two classes (positive: ``classes_[1]``),
        else (n_samples, n_classes)."""
        check_is_fitted(self)
        F = self._features(X)
        if self.standardize:
            F = self.pipeline_.named_steps["scale"].transform(F)
        # With ensemble=False the one calibrated classifier wraps the SVMs fitted on all training data.
        svms = self.pipeline_.named_steps["svm"].calibrated_classifiers_[0].estimator
        return svms.decision_function(F)

    def predict(self, X) -> np.ndarray:
        """Class of each segment (the most probable one), shape (n_samples,)."""
        check_is_fitted(self)
        return self.pipeline_.predict(self._features(X))

    def predict_proba(self, X) -> np.ndarray:
        """Class probabilities (Platt scaling, normalized over the classes), shape (n_samples, n_classes),
        columns in the order of ``classes_``."""
        check_is_fitted(self)
        return self.pipeline_.predict_proba(self._features(X))

    def predict_with_proba(self, X) -> tuple[np.ndarray, np.ndarray]:
        """``(predict(X), predict_proba(X))`` with the descriptors computed once."""
        check_is_fitted(self)
        F = self._features(X)
        return self.pipeline_.predict(F), self.pipeline_.predict_proba(F)


def _as_segments(X) -> list:
    if isinstance(X, Frame):
        raise InputError("X must be a sequence of segments; wrap a single Frame in a list")
    if isinstance(X, np.ndarray) and X.dtype != object:
        if X.ndim == 2 and X.shape[1] == 3:
            raise InputError("X is one (N, 3) array; pass a list of segments (wrap a single cloud in a list)")
        if X.ndim == 3 and X.shape[2] == 3:
            return list(X)
        raise InputError(f"X must be a sequence of (N, 3) segments, got an array of shape {X.shape}")
    if not isinstance(X, Sequence) and not isinstance(X, np.ndarray):
        raise InputError(f"X must be a sequence of segments, got {type(X).__name__}")
    return list(X)


def evaluation_report(y_true, y_pred, *, classes=None) -> dict:
    """Accuracy, per-class precision / recall / F1 / support and the confusion matrix.

    Parameters
    ----------
    y_true, y_pred : array_like, shape (n,)
    classes : array_like, optional
        Classes to report (default: all in either array); classes present in the data but not here are added.

    Returns
    -------
    dict
        ``accuracy``, ``n``, ``per_class`` ({class: {precision, recall, f1, support}}; precision is None for a
        class never predicted, recall None for a class absent from ``y_true``), ``labels`` and ``confusion``
        (rows true, columns predicted, in ``labels`` order).
    """
    from sklearn.metrics import confusion_matrix

    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    if y_true.shape != y_pred.shape or y_true.ndim != 1 or len(y_true) == 0:
        raise InputError(f"need matching non-empty label arrays, got shapes {y_true.shape} and {y_pred.shape}")
    labels = sorted(set(np.asarray(classes if classes is not None else []).tolist())
                    | set(y_true.tolist()) | set(y_pred.tolist()))
    cm = confusion_matrix(y_true, y_pred, labels=labels)
    per_class = {}
    for k, c in enumerate(labels):
        tp, predicted, support = int(cm[k, k]), int(cm[:, k].sum()), int(cm[k].sum())
        precision = tp / predicted if predicted else None
        recall = tp / support if support else None
        if precision is None or recall is None:
            f1 = None
        else:
            f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        per_class[str(c)] = {"precision": precision, "recall": recall, "f1": f1, "support": support}
    return {"accuracy": float(np.trace(cm) / cm.sum()), "n": int(len(y_true)), "per_class": per_class,
            "labels": [str(c) for c in labels], "confusion": cm.tolist()}


# ---------------------------------------------------------------------------------------- model files
# Types a model file may name beyond those skops trusts by default: this class and two plain-attribute helper
# classes of scikit-learn's calibration module.
_TRUSTED = {f"{ShapeClassifier.__module__}.{ShapeClassifier.__qualname__}",
            "sklearn.calibration._CalibratedClassifier", "sklearn.calibration._SigmoidCalibration"}


def save_model(model: ShapeClassifier, path: str | os.PathLike, *, force: bool = False) -> Path:
    """Write a fitted classifier as a skops file (a zip of JSON and ``.npy`` arrays; no pickle).

    Raises
    ------
    InputError
        If ``model`` is not a fitted :class:`ShapeClassifier`, or ``path`` exists and ``force`` is false.
    """
    import skops.io as sio

    if not isinstance(model, ShapeClassifier):
        raise InputError(f"save_model needs a ShapeClassifier, got {type(model).__name__}")
    check_is_fitted(model)
    p = Path(path)
    with atomic_writer(p, force=force) as fh:
        fh.write(sio.dumps(model))
    return p


def load_model(path: str | os.PathLike) -> ShapeClassifier:
    """Read a model written by :func:`save_model`.

    Only scikit-learn and numpy types that skops trusts by default and :class:`ShapeClassifier` itself are
    rebuilt; a file naming any other type is refused before anything is built from it.

    Raises
    ------
    FormatError
        If the file is not a skops file, holds untrusted types, is of another model-format version, or is not a
        fitted ShapeClassifier.
    """
    import skops.io as sio

    p = check_input_path(path)
    data = p.read_bytes()
    try:
        untrusted = sio.get_untrusted_types(data=data)
    except Exception as exc:  # skops audits a crafted schema with whatever error it meets first
        raise FormatError(p, f"not an mks model file (skops format expected): {type(exc).__name__}: "
                          f"{str(exc)[:200]}") from None
    extra = sorted(set(untrusted) - _TRUSTED)
    if extra:
        raise FormatError(p, f"model file names types that are not trusted: {extra}; refusing to load it "
                             "(see the trust model in docs/classification.md)")
    try:
        model = sio.loads(data, trusted=sorted(_TRUSTED & set(untrusted)))
    except Exception as exc:  # skops raises many types on corrupt content; all mean one thing here
        raise FormatError(p, f"model file is corrupt: {type(exc).__name__}: {exc}") from None
    if not isinstance(model, ShapeClassifier):
        raise FormatError(p, f"holds a {type(model).__name__}, not a ShapeClassifier")
    version = getattr(model, "mks_model_format_", None)
    if version != MODEL_FORMAT:
        raise FormatError(p, f"model format version {version!r}; this mks reads version {MODEL_FORMAT}")
    try:
        check_is_fitted(model)
    except Exception:
        raise FormatError(p, "holds an untrained classifier") from None
    _check_loaded(model, p)
    return model


#: Largest descriptor a model file may ask for, and largest integer descriptor setting (sample counts, bins):
#: a crafted file must not make every later prediction allocate or loop without bound.
MAX_DESCRIPTOR_LENGTH = 1_000_000
MAX_DESCRIPTOR_SETTING = 10_000_000


def _check_loaded(model: "ShapeClassifier", p: Path) -> None:
    """Check the types, ranges and sizes of a loaded model's attributes; a FormatError names the attribute."""
    from mks.models.descriptors import descriptor_length

    def bad(attr, msg):
        return FormatError(p, f"model attribute {attr!r} {msg}")

    if not isinstance(model.descriptor, str):
        raise bad("descriptor", f"must be a string, got {type(model.descriptor).__name__}")
    params = model.descriptor_params
    if params is not None:
        if not isinstance(params, Mapping) or not all(isinstance(k, str) for k in params):
            raise bad("descriptor_params", "must be a mapping of setting names to values")
        for k, v in params.items():
            if not isinstance(v, (bool, int, float, str, np.bool_, np.integer, np.floating)):
                raise bad("descriptor_params", f"entry {k!r} must be a number, string or boolean")
            if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) \
                    and abs(int(v)) > MAX_DESCRIPTOR_SETTING:
                raise bad("descriptor_params", f"entry {k!r} = {v} is larger than {MAX_DESCRIPTOR_SETTING}")
    try:
        model._check_params()
    except (ConfigError, TypeError, ValueError) as exc:
        raise bad("descriptor_params", f"or another setting is invalid: {exc}") from None
    n = model.n_descriptor_features_
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_DESCRIPTOR_LENGTH:
        raise bad("n_descriptor_features_", f"must be an integer in [1, {MAX_DESCRIPTOR_LENGTH}], got {n!r:.40}")
    if model.descriptor != PRECOMPUTED:
        want = descriptor_length(model.descriptor, model.descriptor_params)
        if want > MAX_DESCRIPTOR_LENGTH:
            raise bad("descriptor_params", f"make descriptor {model.descriptor!r} {want} entries long, more than "
                      f"{MAX_DESCRIPTOR_LENGTH}")
        if want != n:
            raise bad("n_descriptor_features_", f"is {n}, but descriptor {model.descriptor!r} with its "
                      f"descriptor_params has {want} entries")
    pipe = model.pipeline_
    if not isinstance(pipe, Pipeline) or "svm" not in getattr(pipe, "named_steps", {}):
        raise bad("pipeline_", f"must be a scikit-learn Pipeline with an 'svm' step, got {type(pipe).__name__}")
    if getattr(pipe, "n_features_in_", n) != n:
        raise bad("pipeline_", f"expects {pipe.n_features_in_} features, the descriptor has {n}")
    classes = np.asarray(model.classes_)
    if classes.ndim != 1 or len(classes) < 2 or classes.dtype.hasobject and not all(
            isinstance(c, (str, int)) for c in classes.tolist()):
        raise bad("classes_", "must be a 1-D array of at least two class labels")


# ------------------------------------------------------------------------------------ kernel program
def classify_segments(frame: Frame, model: ShapeClassifier, *, segment_field: str = "segment",
                      min_points: int = 10) -> dict:
    """Classify every segment of a labelled frame (the function behind the logical-sensor program).

    Parameters
    ----------
    frame : Frame
        Locations plus an integer per-point field naming each point's segment (``-1`` = none).
    model : ShapeClassifier
        A fitted classifier.
    segment_field : str
        Name of the segment field.
    min_points : int
        Segments with fewer finite points are left unclassified.

    Returns
    -------
    dict
        ``segments`` (S,) int: segment ids classified, ascending; ``labels`` (S,): predicted class of each;
        ``proba`` (S, C): class probabilities; ``classes`` (C,): column order of ``proba``; ``point_class``
        (N,) int32: per point, the index into ``classes`` of its segment's class, -1 where unclassified (a
        ready ``class`` field); ``point_confidence`` (N,) float32: the probability of that class (0 where
        unclassified).
    """
    if not isinstance(frame, Frame):
        raise InputError(f"classify_segments needs a Frame, got {type(frame).__name__}")
    if segment_field not in frame:
        raise InputError(f"classify_segments: frame has no field {segment_field!r}; fields are {frame.names}")
    check_is_fitted(model)
    seg = np.asarray(frame[segment_field])
    if seg.ndim != 1 or seg.dtype.kind not in "iu":
        raise InputError(f"field {segment_field!r} must be one integer per point, got {seg.dtype} {seg.shape}")
    finite = frame.finite_mask()
    ids, counts = np.unique(seg[finite & (seg >= 0)], return_counts=True)
    ids = ids[counts >= min_points]
    classes = np.asarray(model.classes_)
    point_class = np.full(frame.n, -1, dtype=np.int32)
    confidence = np.zeros(frame.n, dtype=np.float32)
    if len(ids) == 0:
        return {"segments": ids.astype(np.int64), "labels": classes[:0], "proba": np.zeros((0, len(classes))),
                "classes": classes, "point_class": point_class, "point_confidence": confidence}
    xyz = frame.xyz
    clouds = [xyz[(seg == i) & finite] for i in ids]
    labels, proba = model.predict_with_proba(clouds)
    col = np.searchsorted(classes, labels)
    for i, c, pr in zip(ids, col, proba):
        rows = seg == i
        point_class[rows] = c
        confidence[rows] = pr[c]
    return {"segments": ids.astype(np.int64), "labels": labels, "proba": proba, "classes": classes,
            "point_class": point_class, "point_confidence": confidence}
