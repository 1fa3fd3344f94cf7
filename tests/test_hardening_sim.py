"""Regression tests of the simulation findings of the fuzz audit: scene object counts and camera image sizes are
checked against ReadLimits before any memory is taken.

Oracle: the error contract (ConfigError naming the key and the limit) and tracemalloc's peak.
"""
from __future__ import annotations


import pytest

import _hostile as H
from mks.errors import ConfigError
from mks.io import ReadLimits, read_limits


def test_scene_object_count_1e9(tmp_path):
    from mks.sim.scene import load_scene

    p = tmp_path / "s.toml"
    p.write_text('[[object]]\nname = "b"\nprimitive = "box"\nsize = [0.1, 0.1, 0.1]\ncount = 1000000000\n'
                 'place = { region = [0, 0, 1, 1] }\n')

    def load():
        with pytest.raises(ConfigError, match="count") as err:
            load_scene(p)
        assert "max_scene_objects" in str(err.value) and "s.toml" in str(err.value)

    assert H.peak_mb(load) < 20


def test_scene2d_camera_60000_squared():
    from mks.sim.scene2d import render

    def go():
        with pytest.raises(ConfigError, match="max_image_pixels"):
            render([], width=60000, height=60000, pixel_size=0.01)

    assert H.peak_mb(go) < 20
    assert render([], width=4, height=3, pixel_size=0.1).shape == (3, 4)


def test_pinhole_camera_size_limit():
    from mks.sim.pinhole import PinholeIntrinsics

    with pytest.raises(ConfigError, match="max_image_pixels"):
        PinholeIntrinsics(60000, 60000, 500.0, 500.0)
    with read_limits(ReadLimits(max_image_pixels=100)):
        with pytest.raises(ConfigError):
            PinholeIntrinsics(20, 10, 50.0, 50.0)
    assert PinholeIntrinsics(20, 10, 50.0, 50.0).width == 20
