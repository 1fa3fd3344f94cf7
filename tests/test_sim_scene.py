"""Scene files: parsing, precise errors, seeded placement without overlap, the bundled examples."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from mks.errors import ConfigError, FormatError, InputError
from mks.sim.scene import STANDARD_CLASSES, list_examples, load_scene, parse_scene


def _write(tmp_path, text: str, name: str = "scene.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


BASE = """
[scene]
name = "t"

[[object]]
name = "floor"
class = "ground"
primitive = "plane"
size = [4.0, 4.0]

[[object]]
name = "table"
primitive = "box"
size = [1.0, 0.6, 0.7]
pose = { translation = [0.0, 0.0, 0.35] }
"""


def test_primitives_poses_and_classes(tmp_path):
    """Oracle: the poses and classes written in the file."""
    p = _write(tmp_path, BASE + """
[[object]]
name = "can"
class = "cylinder"
primitive = "cylinder"
radius = 0.03
height = 0.12
color = [200, 10, 10]
pose = { translation = [0.1, 0.2, 0.76], rpy_deg = [0, 0, 90] }

[[object]]
name = "donut"
class = "pastry"
primitive = "torus"
radius = 0.05
tube = 0.02
pose = { matrix = [[1, 0, 0, 0.3], [0, 1, 0, 0], [0, 0, 1, 0.72], [0, 0, 0, 1]] }

[[object]]
name = "cone"
primitive = "cone"
radius = 0.05
height = 0.1
pose = { translation = [-0.3, 0, 0.7], quaternion_xyzw = [0, 0, 0.7071068, 0.7071068] }
""")
    s = load_scene(p)
    assert s.names == ["floor", "table", "can", "donut", "cone"]
    assert [o.cls for o in s.objects] == ["ground", "box", "cylinder", "pastry", "cone"]
    can = s.object("can")
    np.testing.assert_allclose(can.T_world_object[:3, 3], [0.1, 0.2, 0.76])
    np.testing.assert_allclose(can.T_world_object[:3, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(s.object("cone").T_world_object[:3, 0], [0, 1, 0], atol=1e-6)
    assert s.object("donut").T_world_object[0, 3] == 0.3
    # standard classes keep their ids; a new class gets the next free id
    assert s.classes["ground"] == STANDARD_CLASSES.index("ground")
    assert s.classes["cylinder"] == STANDARD_CLASSES.index("cylinder")
    assert s.classes["pastry"] == len(STANDARD_CLASSES)
    rgb = s.face_rgb[s.face_object == 2]
    assert (rgb == [200, 10, 10]).all()


def test_mesh_objects_are_loaded_relative_to_the_file(tmp_path):
    """Oracle: a mesh file written here, scaled by the file's scale."""
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box([10.0, 20.0, 30.0]).export(tmp_path / "meshes" / "b.stl")
    p = _write(tmp_path, BASE + """
[[object]]
name = "part"
mesh = "meshes/b.stl"
scale = 0.01
place = { on = "table" }
""")
    s = load_scene(p)
    part = s.object("part")
    assert part.cls == "mesh"
    np.testing.assert_allclose(np.ptp(part.mesh.vertices, axis=0), [0.1, 0.2, 0.3], atol=1e-9)
    assert part.world_bounds()[0, 2] == pytest.approx(0.7, abs=1e-3)


def _hull_xy(obj):
    v = obj.world_mesh().vertices[:, :2]
    return v[ConvexHull(v).vertices]


def _polygons_overlap(a, b) -> bool:
    """Independent test (matplotlib's point-in-polygon on dense boundary samples) of convex polygon overlap."""
    from matplotlib.path import Path

    def boundary(poly, n=40):
        nxt = np.roll(poly, -1, axis=0)
        t = np.linspace(0, 1, n, endpoint=False)[:, None, None]
        return (poly + t * (nxt - poly)).reshape(-1, 2)
    return bool(Path(a).contains_points(boundary(b)).any() or Path(b).contains_points(boundary(a)).any())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_placement_rests_on_support_without_overlap(seed):
    """Oracle: each placed object's lowest point is on the table top, inside its edges, and no two footprints
    overlap (checked by point location, not the placer's separating-axis test)."""
    s = load_scene("tabletop", seed=seed)
    table = s.object("table")
    top = table.world_bounds()[1, 2]
    tb = table.world_bounds()
    placed = [o for o in s.objects if o.name not in ("floor", "table")]
    for o in placed:
        b = o.world_bounds()
        assert b[0, 2] == pytest.approx(top, abs=1.5e-3), o.name
        assert np.all(b[0, :2] >= tb[0, :2]) and np.all(b[1, :2] <= tb[1, :2]), o.name
    hulls = [_hull_xy(o) for o in placed]
    for i in range(len(placed)):
        for j in range(i + 1, len(placed)):
            assert not _polygons_overlap(hulls[i], hulls[j]), (placed[i].name, placed[j].name)


def test_placement_is_seeded():
    """Oracle: the same seed gives the same poses, another seed other poses."""
    a, b, c = load_scene("tabletop", seed=4), load_scene("tabletop", seed=4), load_scene("tabletop", seed=5)
    for x, y in zip(a.objects, b.objects):
        np.testing.assert_array_equal(x.T_world_object, y.T_world_object)
    assert not np.allclose(a.object("drill").T_world_object, c.object("drill").T_world_object)


def test_placement_on_stairs_rests_on_a_step():
    """Oracle: the step heights of the stairs (rise 0.18 m): a block on the stairs rests on one of them."""
    s = load_scene("rubble", seed=3)
    z = s.object("step_block").world_bounds()[0, 2]
    steps = 0.18 * np.arange(1, 6)
    assert np.min(np.abs(steps - z)) < 2e-3


def test_bundled_examples_load():
    """Oracle: the issue's list: at least a tabletop, a DRC scene with drill, valve and hose, and rubble with stairs."""
    names = list_examples()
    assert {"tabletop", "drc", "rubble"} <= set(names)
    drc = load_scene("drc")
    classes = {o.cls for o in drc.objects}
    assert {"drill", "valve", "hose_nozzle", "door", "wall", "table", "ground"} <= classes
    assert "stairs" in {o.cls for o in load_scene("rubble").objects}
    assert drc.view["touch"] == "drill"


@pytest.mark.parametrize("snippet, where", [
    ('[[object]]\nname = "x"\nprimitive = "box"\nsize = [1, 1]\n', "key 'size'"),
    ('[[object]]\nname = "x"\nprimitive = "blob"\n', "key 'primitive'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = -1\n', "key 'radius'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 1\ncolour = [1, 2, 3]\n', "key 'colour'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 1\ncolor = [1, 2, 300]\n', "key 'color'"),
    ('[[object]]\nname = "x"\nlibrary = "spanner"\n', "key 'library'"),
    ('[[object]]\nname = "x"\nlibrary = "stairs"\nparams = { treads = 3 }\n', "key 'params'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 0.1\nplace = { on = "nowhere" }\n', "key 'on'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 0.1\npose = { translation = [0, 0] }\n', "key 'translation'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 0.1\npose = { xyz = [0, 0, 1] }\n',
     "unknown key 'xyz' (did you mean"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 0.1\npose = { matrix = [[2, 0, 0, 0], [0, 1, 0, 0], '
     '[0, 0, 1, 0], [0, 0, 0, 1]] }\n', "key 'matrix'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nradius = 0.1\ncount = 2\n', "key 'count'"),
    ('[[object]]\nname = "table"\nprimitive = "sphere"\nradius = 0.1\n', "key 'name'"),
    ('[[object]]\nname = "x"\nprimitive = "sphere"\nmesh = "a.ply"\nradius = 0.1\n', "exactly one of"),
    ('[[object]]\nname = "x"\nmesh = "missing.ply"\n', "key 'mesh'"),
    ('[[object]]\nname = "x"\nprimitive = "box"\nsize = [0.9, 0.9, 0.9]\ncount = 3\nplace = { on = "table" }\n',
     "could not place"),
    ('[view]\neye = [0, 0, 1]\n', "[view]: key 'target'"),
    ('[extras]\na = 1\n', "key 'extras'"),
    ('[classes]\nfoo = 1\nbar = 1\n', "[classes]: classes 'foo' and 'bar' have the same id"),
])
def test_errors_name_the_file_table_and_key(tmp_path, snippet, where):
    """Each mistake gives a ConfigError naming the file, the [[object]] table (with its name) and the key."""
    p = _write(tmp_path, BASE + snippet)
    with pytest.raises(ConfigError) as err:
        load_scene(p)
    msg = str(err.value)
    assert str(p) in msg and where in msg
    if snippet.startswith("[[object]]"):
        assert "[[object]] #3" in msg


def test_malformed_toml_names_the_line(tmp_path):
    p = _write(tmp_path, BASE + "\n[[object]\nname = 1\n")
    with pytest.raises(FormatError) as err:
        load_scene(p)
    assert err.value.line is not None and str(p) in str(err.value)


def test_missing_scene_and_unknown_example():
    with pytest.raises(InputError, match="no such scene file"):
        load_scene("/nonexistent/scene.toml")
    with pytest.raises(InputError, match="tabletop"):
        load_scene("no_such_example")


@settings(max_examples=40)
@given(st.one_of(st.text(max_size=5), st.integers(), st.lists(st.floats(allow_nan=True), max_size=5),
                 st.booleans(), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2)))
def test_any_bad_pose_value_is_a_config_error(value):
    """Property: a pose translation that is not 3 finite numbers always gives a ConfigError naming the key."""
    if (isinstance(value, list) and len(value) == 3 and all(np.isfinite(v) for v in value)):
        return
    doc = {"object": [{"name": "a", "primitive": "sphere", "radius": 0.1, "pose": {"translation": value}}]}
    with pytest.raises(ConfigError, match="translation"):
        parse_scene(doc)


@settings(max_examples=30)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(-180, 180), st.floats(-89, 89),
       st.floats(-180, 180))
def test_pose_round_trip(x, y, z, roll, pitch, yaw):
    """Property: a pose written as translation + rpy_deg is the matrix scipy builds from the same fixed-axis
    angles."""
    from scipy.spatial.transform import Rotation

    doc = {"object": [{"name": "a", "primitive": "sphere", "radius": 0.1,
                       "pose": {"translation": [x, y, z], "rpy_deg": [roll, pitch, yaw]}}]}
    T = parse_scene(doc).objects[0].T_world_object
    np.testing.assert_allclose(T[:3, 3], [x, y, z])
    R = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()  # intrinsic z-y-x = fixed x-y-z
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
