"""Parts of a 2-D image and their corners, holes and circles: the algorithm of the MKS paper's detectors.

Both find the parts of a thresholded image by connected-component labelling (``scipy.ndimage.label``) and
describe each by region properties:

- its centroid (scene coordinates, through the camera's ``pixel_size`` and ``origin``);
- its holes: the background components enclosed by the part (``binary_fill_holes`` minus the part);
- its corners: peaks of the outline's polar signature r(θ) (distance from the centroid to the boundary, per
  angle), whose prominence exceeds a fraction of the mean radius. A disc has a flat signature (0 corners); a
  regular k-gon has k peaks, of relative height 1 - cos(π/k);
- its circle radius: the radius of its outline if that has no corner, else of its largest hole without a
  corner, else 0 (radius from area, sqrt(A / π)).

Regions come in the paper's object order: by centroid row, then column. The kernel's programs
``detect_circles`` and ``detect_corners_holes`` (:mod:`mks.sensors.programs.detect2d`) deliver them as frames.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import InputError
from mks.frame import Frame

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
    from scipy import ndimage, signal  # here, not at import: specs name this module's settings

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
    from scipy import ndimage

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


def scene_coords(frame: Frame, regions: list[Region]) -> tuple[np.ndarray, np.ndarray, float]:
    """Centroids of ``regions`` in scene units, through the image's ``meta`` ``pixel_size`` and ``origin``:
    ``x, y`` (float32 arrays) and the pixel size."""
    ps = float(frame.meta.get("pixel_size", 1.0))
    ox, oy = frame.meta.get("origin", (0.0, 0.0))
    x = np.array([ox + (g.col + 0.5) * ps for g in regions], dtype=np.float32)
    y = np.array([oy + (g.row + 0.5) * ps for g in regions], dtype=np.float32)
    return x, y, ps


def regions_of(frame: Frame, settings: RegionSettings) -> list[Region]:
    """:func:`find_regions` on the field ``settings.field`` of an organized image frame.

    Raises
    ------
    InputError
        If the frame is not organized.
    """
    if not frame.is_organized:
        raise InputError("the detector needs an organized camera image")
    return find_regions(frame.image(settings.field), settings)
