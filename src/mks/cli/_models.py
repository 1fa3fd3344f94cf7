"""One file suffix per kind of model file, checked before a command trains anything."""
from __future__ import annotations

from pathlib import Path

from mks.errors import ConfigError

SUFFIXES = {"ppf": (".ppf.npz", "a point pair feature model (mks train)"),
            "classifier": (".skops", "a shape classifier (mks classify train)")}


def model_output(path: str, kind: str, *, force: bool = False) -> Path:
    """Check a model output path: its suffix is the one of ``kind``, and it may be written (see --force).

    Raises
    ------
    ConfigError
        Naming the right suffix, for a path that ends otherwise (``m.pcd`` would look like a point cloud).
    """
    from mks.cli._common import check_output_path

    suffix, what = SUFFIXES[kind]
    name = Path(path).name
    if not name.lower().endswith(suffix) or len(name) == len(suffix):
        stem = name.split(".")[0] or "model"
        raise ConfigError(f"{path}: {what} is saved as a {suffix} file, e.g. {Path(path).with_name(stem + suffix)}")
    return check_output_path(path, force=force)


def scale_hint(model_size: float, scene_size: float) -> str | None:
    """A hint naming ``--model-scale`` when a model's and a scene's sizes suggest different units, else None.

    A model is normally smaller than the scene it is found in (a tenth of it, give or take). A model five or more
    times larger than the scene is likely in millimetres or centimetres against a scene in metres: the hint names
    the scale that brings it nearest a tenth of the scene first. One 10,000 times smaller is likely in metres
    against a scene in millimetres.
    """
    import math

    if not (model_size > 0 and scene_size > 0 and math.isfinite(model_size) and math.isfinite(scene_size)):
        return None
    ratio = model_size / scene_size
    if ratio >= 5:  # about 100x or 1000x too large: cm or mm against metres; the likelier one first
        options = [(0.001, "millimetres"), (0.01, "centimetres")]
        options.sort(key=lambda o: abs(math.log10(ratio * o[0] / 0.1)))
        (scale, unit), (other, other_unit) = options
        return (f"the model ({model_size:.4g} across) is {ratio:.3g} times the size of the scene "
                f"({scene_size:.4g} across): if the model is in {unit} and the scene in metres, pass "
                f"--model-scale {scale:g} ({other_unit}: {other:g})")
    if ratio <= 1e-4:
        return (f"the model ({model_size:.4g} across) is {ratio:.3g} times the size of the scene "
                f"({scene_size:.4g} across): if the model is in metres and the scene in millimetres, pass "
                f"--model-scale 1000")
    return None


def extent(points) -> float:
    """The diagonal of the finite points' bounding box (0 for none)."""
    import numpy as np

    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)] if pts.size else pts.reshape(0, 3)
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if len(pts) else 0.0
