"""Feature detectors on 2-D images: the MKS paper's "circle detector" and "corners holes detector".

Both find the parts of a thresholded image by connected-component labelling (``scipy.ndimage.label``) and
describe each by region properties:

- its centroid (scene coordinates, through the camera's ``pixel_size`` and ``origin``);
- its holes: the background components enclosed by the part (``binary_fill_holes`` minus the part);
- its corners: peaks of the outline's polar signature r(θ) (distance from the centroid to the boundary, per
  angle), whose prominence exceeds a fraction of the mean radius. A disc has a flat signature (0 corners); a
  regular k-gon has k peaks, of relative height 1 - cos(π/k);
- its circle radius: the radius of its outline if that has no corner, else of its largest hole without a
  corner, else 0 (radius from area, sqrt(A / π)).

Rows come in the paper's object order: by centroid row, then column. The ``object`` field numbers them from 1.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage, signal

from mks.errors import InputError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.sensors.programs import program

OBJECT = FieldSchema("object", "int32", valid_min=-1)
X_PX = FieldSchema("x", "float32", unit="px")
Y_PX = FieldSchema("y", "float32", unit="px")
RADIUS = FieldSchema("radius", "float32", valid_min=0.0)
CORNERS = FieldSchema("corners", "int32", valid_min=0)
HOLES = FieldSchema("holes", "int32", valid_min=0)
CIRCLE_VECTOR = Schema([OBJECT, X_PX, Y_PX, RADIUS])
CORNERS_HOLES_VECTOR = Schema([OBJECT, X_PX, Y_PX, CORNERS, HOLES])


@dataclasses.dataclass(frozen=True)
class RegionSettings:
    """How parts are found and described.

    Parameters
    ----------
    field : str
        Image field to threshold.
    threshold : float
        Pixels brighter than this are part of an object.
    min_area : int
        Components smaller than this (pixels) are noise.
    min_hole_area : int
        Enclosed background components smaller than this (pixels) are not holes.
    corner_prominence : float
        A signature peak is a corner when its prominence exceeds this fraction of the mean radius ...
    corner_min_pixels : float
        ... and this many pixels (a digital circle's outline wavers by about half a pixel).
    bins : int
        Angular bins of the polar signature.
    smoothing : float
        Gaussian smoothing of the signature, in bins.
    radius_unit : float
        Scene units per unit of the reported radius (the paper reports radii on a coarser scale than positions).
    """

    field: str = "intensity"
    threshold: float = 0.5
    min_area: int = 30
    min_hole_area: int = 12
    corner_prominence: float = 0.035
    corner_min_pixels: float = 1.2
    bins: int = 180
    smoothing: float = 1.5
    radius_unit: float = 8.0

    def __post_init__(self):
        if self.min_area < 1 or self.min_hole_area < 1:
            raise ValueError("min_area and min_hole_area must be >= 1")
        if self.bins < 16:
            raise ValueError(f"bins must be >= 16, got {self.bins}")
        if not self.corner_prominence > 0 or not self.radius_unit > 0 or self.smoothing < 0:
            raise ValueError("corner_prominence and radius_unit must be > 0, smoothing >= 0")


@dataclasses.dataclass(frozen=True)
class Region:
    """One part of the image: centroid (row, col) in pixels, area, corners, holes and circle radius (pixels)."""

    row: float
    col: float
    area: int
    corners: int
    holes: int
    circle_radius: float


def count_corners(mask: np.ndarray, settings: RegionSettings) -> tuple[int, float]:
    """Corners of a filled, hole-free blob (bool image) and its area radius sqrt(A / π), pixels."""
    area = int(mask.sum())
    rows, cols = np.nonzero(mask)
    cr, cc = rows.mean(), cols.mean()
    edge = mask & ~ndimage.binary_erosion(mask, border_value=0)
    er, ec = np.nonzero(edge)
    # Pixel centres of the boundary lie half a pixel inside the true outline; the offset is the same at every
    # angle, so it does not create peaks.
    theta = np.arctan2(er - cr, ec - cc)
    r = np.hypot(er - cr, ec - cc)
    nb = settings.bins
    idx = ((theta + np.pi) / (2 * np.pi) * nb).astype(np.int64) % nb
    sig = np.full(nb, -np.inf)
    np.maximum.at(sig, idx, r)
    have = np.isfinite(sig)
    if have.sum() < 3:
        return 0, float(np.sqrt(area / np.pi))
    if not have.all():  # small blobs leave bins empty: interpolate around the circle
        pos = np.flatnonzero(have)
        sig = np.interp(np.arange(nb), pos, sig[pos], period=nb)
    if settings.smoothing > 0:
        sig = ndimage.gaussian_filter1d(sig, settings.smoothing, mode="wrap")
    tiled = np.concatenate([sig, sig, sig])
    peaks, _ = signal.find_peaks(tiled, prominence=max(settings.corner_prominence * sig.mean(),
                                                           settings.corner_min_pixels))
    corners = int(np.count_nonzero((peaks >= nb) & (peaks < 2 * nb)))
    return corners, float(np.sqrt(area / np.pi))


def find_regions(image: np.ndarray, settings: RegionSettings = RegionSettings()) -> list[Region]:
    """The parts of an image, in the paper's order (centroid row, then column)."""
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"expected an image of shape (height, width), got {img.shape}")
    fg = np.nan_to_num(img, nan=0.0) > settings.threshold
    labels, n = ndimage.label(fg)
    out = []
    for lab, sl in enumerate(ndimage.find_objects(labels), 1):
        if sl is None:
            continue
        part = np.pad(labels[sl] == lab, 1)
        area = int(part.sum())
        if area < settings.min_area:
            continue
        filled = ndimage.binary_fill_holes(part)
        hole_labels, nh = ndimage.label(filled & ~part)
        hole_radii = []
        for h in range(1, nh + 1):
            hmask = hole_labels == h
            if hmask.sum() < settings.min_hole_area:
                continue
            hc, hr = count_corners(hmask, settings)
            hole_radii.append(hr if hc == 0 else 0.0)
        corners, outer_r = count_corners(filled, settings)
        rows, cols = np.nonzero(filled)
        circle = outer_r if corners == 0 else max((r for r in hole_radii if r > 0), default=0.0)
        out.append(Region(row=rows.mean() - 1 + sl[0].start, col=cols.mean() - 1 + sl[1].start, area=area,
                          corners=corners, holes=len(hole_radii), circle_radius=circle))
    out.sort(key=lambda g: (round(g.row), g.col))
    return out


def _scene_coords(frame: Frame, regions: list[Region]) -> tuple[np.ndarray, np.ndarray, float]:
    ps = float(frame.meta.get("pixel_size", 1.0))
    ox, oy = frame.meta.get("origin", (0.0, 0.0))
    x = np.array([ox + (g.col + 0.5) * ps for g in regions], dtype=np.float32)
    y = np.array([oy + (g.row + 0.5) * ps for g in regions], dtype=np.float32)
    return x, y, ps


def _regions_of(frame: Frame, settings: RegionSettings) -> list[Region]:
    if not frame.is_organized:
        raise InputError("the detector needs an organized camera image")
    return find_regions(frame.image(settings.field), settings)


def _vector(img: Frame, vector: Schema, columns: dict, ctx) -> Frame:
    """A detector's output frame: one row per part, ``object`` numbered from 1, then ``columns``."""
    n = len(next(iter(columns.values()))) if columns else 0
    fields = {"object": np.arange(1, n + 1, dtype=np.int32)}
    fields.update({k: np.asarray(v, dtype=vector[k].np_dtype) for k, v in columns.items()})
    return Frame(fields, schema=list(vector.values()), frame_id=img.frame_id, stamp=img.stamp,
                 meta={"sensor": ctx.sensor})


@program("detect_circles", settings=RegionSettings, requires=lambda s: {"input": (s.field,)},
         output=lambda schemas, s: CIRCLE_VECTOR)
def detect_circles(inputs, settings: RegionSettings, ctx) -> Frame:
    """The paper's "circle detector": (object, x, y, radius) per part; radius 0 when it shows no circle."""
    img = inputs["input"]
    regions = _regions_of(img, settings)
    x, y, ps = _scene_coords(img, regions)
    radius = [g.circle_radius * ps / settings.radius_unit for g in regions]
    return _vector(img, CIRCLE_VECTOR, {"x": x, "y": y, "radius": radius}, ctx)


@program("detect_corners_holes", settings=RegionSettings, requires=lambda s: {"input": (s.field,)},
         output=lambda schemas, s: CORNERS_HOLES_VECTOR)
def detect_corners_holes(inputs, settings: RegionSettings, ctx) -> Frame:
    """The paper's "corners holes detector": (object, x, y, corners, holes) per part."""
    img = inputs["input"]
    regions = _regions_of(img, settings)
    x, y, _ = _scene_coords(img, regions)
    return _vector(img, CORNERS_HOLES_VECTOR, {"x": x, "y": y, "corners": [g.corners for g in regions],
                                              "holes": [g.holes for g in regions]}, ctx)
