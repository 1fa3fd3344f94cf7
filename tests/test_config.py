"""The configuration layer: settings from tables, one pose dialect, unknown keys refused everywhere, fresh caches.

Oracles: the tables written here (their keys, types and values), scipy's rotations for the pose dialect, and the
PPF settings a changed parameter must produce.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import typing

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import mks.io
from mks.config import build_settings, derived_settings, field_default, parse_pose
from mks.errors import ConfigError
from mks.frame import Frame
from mks.sensors.kernel import Kernel
from mks.sensors.spec import load_spec
from mks.sensors.task import ppf_detector
from mks.sim.scene import load_scene


# ------------------------------------------------------------------------------------------ build_settings
@dataclasses.dataclass(frozen=True)
class _Inner:
    size: float = 1.0


@dataclasses.dataclass(frozen=True)
class _Demo:
    radius: float = 0.05
    k: int = 16
    name: str = "a"
    flag: bool = False
    mode: typing.Literal["fast", "exact"] = "fast"
    pair: tuple[float, float] = (0.0, 1.0)
    many: tuple[int, ...] = ()
    maybe: int | None = None
    inner: _Inner = _Inner()


def test_build_settings_checks_and_converts_types():
    s = build_settings(_Demo, {"radius": 1, "pair": [2, 3], "many": [1, 2], "maybe": 4, "inner": {"size": 2}},
                       where="f.toml [t]")
    assert s == _Demo(radius=1.0, pair=(2.0, 3.0), many=(1, 2), maybe=4, inner=_Inner(2.0))
    assert isinstance(s.radius, float) and isinstance(s.pair, tuple)
    assert build_settings(_Demo, {}, where="w") == _Demo()


@pytest.mark.parametrize("table, fragments", [
    ({"radus": 1.0}, ["f.toml [t]", "unknown parameter 'radus'", "did you mean 'radius'"]),
    ({"k": 1.5}, ["f.toml [t]", "parameter 'k'", "an integer", "1.5"]),
    ({"k": True}, ["parameter 'k'", "an integer"]),
    ({"flag": 1}, ["parameter 'flag'", "true or false"]),
    ({"name": 3}, ["parameter 'name'", "a string"]),
    ({"mode": "slow"}, ["parameter 'mode'", "one of ['fast', 'exact']", "'slow'"]),
    ({"pair": [1.0]}, ["parameter 'pair'", "expected 2 values"]),
    ({"many": [1, "x"]}, ["parameter 'many'[1]", "an integer"]),
    ({"inner": {"sise": 2}}, ["parameter 'inner'", "unknown key 'sise'", "did you mean 'size'"]),
])
def test_build_settings_errors_name_where_and_key(table, fragments):
    with pytest.raises(ConfigError) as err:
        build_settings(_Demo, table, where="f.toml [t]")
    for frag in fragments:
        assert frag in str(err.value), (frag, str(err.value))


def test_derived_settings_repeat_no_default():
    """A derived class takes its fields' types and defaults from the source class (the only place they are
    written)."""
    from mks.geometry.clustering import EuclideanClustering
    from mks.sensors.programs.wrappers import cluster_settings

    S = cluster_settings()
    assert S is cluster_settings()  # one class, so settings compare equal across specs
    for name in ("tolerance", "min_size", "max_size"):
        assert field_default(S, name) == field_default(EuclideanClustering, name)
    assert build_settings(S, {"tolerance": 1}, where="w").tolerance == 1.0
    with pytest.raises(ConfigError, match="unknown parameter 'dbscan'"):
        build_settings(S, {"dbscan": True}, where="w")
    from mks.geometry.planes import PlaneSettings
    from mks.geometry.tabletop import TabletopSettings
    from mks.sensors.programs.wrappers import tabletop_object_settings

    T = tabletop_object_settings()
    assert field_default(T, "min_plane_inliers") == PlaneSettings().min_inliers  # renamed field
    assert field_default(T, "max_planes") == PlaneSettings().max_planes
    assert field_default(T, "cluster_tolerance") == TabletopSettings().cluster_tolerance
    assert field_default(T, "keep_organized") is True  # the program's own setting
    D = derived_settings("D", _Demo, ("k", "mode"))
    assert dataclasses.asdict(D()) == {"k": 16, "mode": "fast"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        D().k = 3


# ---------------------------------------------------------------------------------------------- poses
@settings(max_examples=40)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.floats(-180, 180), st.floats(-89, 89),
       st.floats(-180, 180))
def test_pose_rpy_matches_scipy(t, roll, pitch, yaw):
    from scipy.spatial.transform import Rotation

    T = parse_pose({"translation": t, "rpy_deg": [roll, pitch, yaw]}, where="w")
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("xyz", [roll, pitch, yaw], degrees=True).as_matrix(),
                               atol=1e-12)
    np.testing.assert_array_equal(T[:3, 3], t)


@settings(max_examples=40)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 1e-3))
@example(q=[0.0, 1.0, 0.0, 1.0])  # pitch +90 degrees: yaw and roll blend (gimbal lock)
@example(q=[0.0, -1.0, 0.0, 1.0])
def test_pose_quaternion_matches_scipy(q):
    from scipy.spatial.transform import Rotation

    T = parse_pose({"quaternion_xyzw": q}, where="w")
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    from mks.transform import quaternion_from_rotation, rotation_from_quaternion, rpy_deg_from_rotation

    q2 = quaternion_from_rotation(T)
    np.testing.assert_allclose(rotation_from_quaternion(q2), T[:3, :3], atol=1e-12)
    rpy = rpy_deg_from_rotation(T)
    np.testing.assert_allclose(Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(), T[:3, :3], atol=1e-9)


def test_pose_look_at_points_the_optical_axis_at_the_target():
    T = parse_pose({"eye": [1.0, 2.0, 3.0], "target": [1.0, 2.0, 0.0]}, where="w")
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # z (optical axis) towards the target
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("table, fragment", [
    ({"xyz": [0, 0, 1]}, "unknown key 'xyz' (did you mean 'translation'?)"),
    ({"quat_xyzw": [0, 0, 0, 1]}, "unknown key 'quat_xyzw' (did you mean 'quaternion_xyzw'?)"),
    ({"rpy_deg": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}, "not both"),
    ({"eye": [0, 0, 1]}, "key 'target'"),
    ({"eye": [0, 0, 1], "target": [0, 0, 0], "translation": [0, 0, 0]}, "key 'translation'"),
    ({"eye": [0, 0, 1], "target": [0, 0, 1]}, "distinct"),
    ({"quaternion_xyzw": [0, 0, 0, 0]}, "key 'quaternion_xyzw'"),
    ({"translation": [0, float("nan"), 0]}, "key 'translation': expected 3 finite numbers"),
    ({"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]}, "not a proper rotation"),
])
def test_pose_errors(table, fragment):
    with pytest.raises(ConfigError) as err:
        parse_pose(table, where="f.toml [physical.cam] pose")
    assert "f.toml [physical.cam] pose" in str(err.value) and fragment in str(err.value)


# ------------------------------------------------------------------ unknown keys, one test per kind of table
@pytest.fixture
def cloud(tmp_path):
    mks.io.write(Frame.from_xyz(np.random.default_rng(0).random((50, 3)).astype(np.float32)),
                 tmp_path / "a.npz", force=True)
    return tmp_path


def _spec(tmp_path, text: str):
    p = tmp_path / "robot.toml"
    p.write_text(textwrap.dedent(text))
    return p


def _refused(path, *fragments, load=Kernel.load):
    with pytest.raises(ConfigError) as err:
        load(path)
    msg = str(err.value)
    assert str(path) in msg, msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_unknown_key_in_a_spec(cloud):
    p = _spec(cloud, """
        [physical.laser]
        driver = "file"
        params = { path = "a.npz" }
        frame_idd = "laser_link"
    """)
    _refused(p, "[physical.laser]", "unknown key 'frame_idd'", "did you mean 'frame_id'", load=load_spec)


def test_unknown_key_in_a_scene(tmp_path):
    p = tmp_path / "scene.toml"
    p.write_text('[[object]]\nname = "ball"\nprimitive = "sphere"\nradius = 0.1\ncolour = [1, 2, 3]\n')
    _refused(p, "[[object]] #1 ('ball')", "unknown key 'colour'", "did you mean 'color'", load=load_scene)


def test_unknown_key_in_a_programs_params(cloud):
    p = _spec(cloud, """
        [physical.laser]
        driver = "file"
        params = { path = "a.npz" }

        [logical.normals]
        inputs = ["laser"]
        program = "normals"
        params = { radious = 0.05 }
    """)
    _refused(p, "[logical.normals] params", "unknown parameter 'radious'", "did you mean 'radius'",
             load=load_spec)


def test_unknown_key_in_a_drivers_params(cloud):
    p = _spec(cloud, """
        [physical.cam]
        driver = "sim"
        params = { sensor = "rgbd", scene = "tabletop", sead = 3 }
    """)
    _refused(p, "[physical.cam] params", "unknown parameter 'sead'", "did you mean 'seed'", load=load_spec)


def _box_model(tmp_path):
    import trimesh

    trimesh.creation.box([0.1, 0.06, 0.04]).export(tmp_path / "box.ply")


PPF_SPEC = """
    [physical.laser]
    driver = "file"
    params = { path = "a.npz" }

    [models.box]
    kind = "ppf"
    sensor = "laser"
    file = "box.ply"
    params = { PARAMS }
"""


def test_unknown_key_in_a_models_params(cloud):
    """The issue's case: ``min_scroe`` was accepted and ignored; it is refused with the file, table and key."""
    _box_model(cloud)
    p = _spec(cloud, PPF_SPEC.replace("PARAMS", "min_scroe = 0.3"))
    _refused(p, "[models.box] params", "unknown parameter 'min_scroe'", "did you mean 'min_score'",
             load=load_spec)
    p = _spec(cloud, PPF_SPEC.replace("PARAMS", "sampling_step = 'fine'"))
    _refused(p, "[models.box] params", "parameter 'sampling_step'", "a number", load=load_spec)


def test_ppf_params_reach_both_settings_classes(cloud):
    _box_model(cloud)
    spec = load_spec(_spec(cloud, PPF_SPEC.replace("PARAMS", "min_score = 0.3, sampling_step = 0.08")))
    m = spec.models["box"]
    assert m.match_settings.min_score == 0.3 and m.model_settings.sampling_step == 0.08


def test_a_changed_ppf_parameter_is_not_answered_from_the_cache(cloud):
    """The cache key covers every setting: a changed sampling step fits a new model; the same one does not."""
    _box_model(cloud)
    a = load_spec(_spec(cloud, PPF_SPEC.replace("PARAMS", "sampling_step = 0.1")))
    b = load_spec(_spec(cloud, PPF_SPEC.replace("PARAMS", "sampling_step = 0.08")))
    c = load_spec(_spec(cloud, PPF_SPEC.replace("PARAMS", "sampling_step = 0.08, min_score = 0.9")))
    with Kernel.load(a) as k:
        det_a = ppf_detector(a.models["box"], k.cache)
        assert ppf_detector(a.models["box"], k.cache) is det_a and k.cache.builds["ppf_model"] == 1
        det_b = ppf_detector(b.models["box"], k.cache)
        assert det_b is not det_a and k.cache.builds["ppf_model"] == 2
        assert det_a.model_.settings.sampling_step == 0.1 and det_b.model_.settings.sampling_step == 0.08
        det_c = ppf_detector(c.models["box"], k.cache)  # a match setting changes the detector too
        assert det_c is not det_b and det_c.match_settings.min_score == 0.9
        # a rewritten model file is a new model
        st_ = os.stat(cloud / "box.ply")
        os.utime(cloud / "box.ply", ns=(st_.st_atime_ns, st_.st_mtime_ns + 10**9))
        assert ppf_detector(a.models["box"], k.cache) is not det_a
    assert len(k.cache) == 0  # closing the kernel drops its caches


def test_importing_and_parsing_a_spec_loads_no_simulator(cloud):
    """A spec of file drivers imports neither mks.sim nor trimesh (pose maths live in mks.transform)."""
    p = _spec(cloud, """
        [physical.laser]
        driver = "file"
        params = { path = "a.npz" }
        pose = { translation = [0, 0, 1], rpy_deg = [0, 10, 0] }

        [logical.cloud]
        inputs = ["laser"]
        program = "to_base"
    """)
    code = ("import sys, json\nfrom mks.sensors.spec import load_spec\n"
            f"load_spec({str(p)!r})\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'trimesh' "
            "or m == 'mks.sim' or m.startswith('mks.sim.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
