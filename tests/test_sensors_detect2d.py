"""The 2-D scene camera and the paper's "circle" and "corners holes" detectors.

Oracle: the ground truth of each rendered shape (its corner count, holes, radius and centre), drawn at random
by hypothesis (seeded).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import ConfigError
from mks.geometry.detect2d import RegionSettings, find_regions
from mks.sensors.registry import make_driver
from mks.sim.scene2d import Shape2D, render

S = RegionSettings(radius_unit=1.0)


@settings(max_examples=40)
@given(corners=st.sampled_from([0, 3, 4, 5, 6, 8]), size=st.floats(30, 60), rot=st.floats(0, 360),
       dx=st.floats(-1, 1), dy=st.floats(-1, 1), hole=st.booleans())
def test_one_shape_corners_holes_radius(corners, size, rot, dx, dy, hole):
    """A disc has 0 corners and its radius; a k-gon has k corners; a hole is counted (and, when circular and the
    outline is not, gives the circle radius)."""
    kind = "disc" if corners == 0 else "polygon"
    holes = ((0.0, 0.0, 8.0),) if hole else ()
    shape = Shape2D(kind, 80 + dx, 80 + dy, size, corners=corners, rotation_deg=rot, holes=holes)
    img = render([shape], width=160, height=160, pixel_size=1.0, noise=0.02, rng=np.random.default_rng(0))
    (g,) = find_regions(img, S)
    assert g.corners == corners
    assert g.holes == int(hole)
    assert abs(g.col + 0.5 - shape.x) < 0.6 and abs(g.row + 0.5 - shape.y) < 0.6
    if corners == 0:
        assert g.circle_radius == pytest.approx(size, abs=0.3)
    elif hole:
        assert g.circle_radius == pytest.approx(8.0, abs=0.3)
    else:
        assert g.circle_radius == 0.0


def test_order_is_the_papers_and_small_noise_is_ignored():
    """Rows by centroid row then column; specks below min_area and pin-holes below min_hole_area vanish."""
    shapes = [Shape2D("disc", 120, 40, 12), Shape2D("disc", 40, 41, 12), Shape2D("disc", 80, 120, 12),
              Shape2D("disc", 10, 150, 1.5), Shape2D("polygon", 150, 120, 15, corners=4, holes=((0, 0, 1.0),))]
    img = render(shapes, width=170, height=170, pixel_size=1.0)
    regs = find_regions(img, S)
    assert [(round(g.col + 0.5), round(g.row + 0.5)) for g in regs] == [(40, 41), (120, 40), (80, 120), (150, 120)]
    assert regs[-1].holes == 0


def test_scene2d_driver_errors(tmp_path):
    with pytest.raises(ConfigError, match="exactly one of 'scene'"):
        make_driver("scene2d", {}, where="w")
    with pytest.raises(ConfigError, match=r"objects\[0\]: shape '1': kind must be one of"):
        make_driver("scene2d", {"objects": [{"kind": "star", "x": 1, "y": 1, "size": 2}]}, where="w")
    with pytest.raises(ConfigError, match=r"objects\[0\]: unknown key\(s\) \['colour'\]"):
        make_driver("scene2d", {"objects": [{"kind": "disc", "x": 1, "y": 1, "size": 2, "colour": 1}]}, where="w")
    with pytest.raises(ConfigError, match="w: parameter 'pixel_size'"):
        make_driver("scene2d", {"objects": [], "pixel_size": "big"}, where="w")
    (tmp_path / "bad.toml").write_text("[[objects]]\nkind = 'disc'\nx = 1\ny = 1\nsize = -3\n")
    with pytest.raises(ConfigError, match="size must be > 0"):
        make_driver("scene2d", {"scene": "bad.toml"}, base_dir=tmp_path, where="w")


def test_polygon_contains_matches_half_plane_definition(rng):
    """Oracle: a point is inside a regular k-gon iff its polar radius is within the polygon's radius at that
    angle, r(θ) = apothem / cos(θ - nearest edge-normal angle)."""
    s = Shape2D("polygon", 0.0, 0.0, 10.0, corners=5, rotation_deg=12.0)
    X, Y = rng.uniform(-11, 11, (2, 4000))
    inside = s.contains(X, Y)
    theta = np.arctan2(Y, X) - math.radians(12.0)
    step = 2 * math.pi / 5
    rel = theta % step - step / 2  # angle from the nearest edge normal (normals at step/2 + i step)
    limit = 10.0 * math.cos(math.pi / 5) / np.cos(rel)
    np.testing.assert_array_equal(inside, np.hypot(X, Y) <= limit)
