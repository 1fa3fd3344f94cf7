"""Path containment of specs and scenes (mks.paths): files named by a document stay under its folder or a folder
allowed with ``--allow-path``; absolute paths, ``..`` and symlinks that escape are refused naming the key.

Oracle: the folder layout each test builds (which files lie inside, which outside), and the acquired frame equal
to the file it names when the path is allowed.
"""
from __future__ import annotations

import numpy as np
import pytest

import mks.io
from mks.cli import main
from mks.errors import ConfigError
from mks.frame import Frame
from mks.paths import allowed_paths, glob_inside, is_inside, resolve_inside


@pytest.fixture
def tree(tmp_path):
    doc = tmp_path / "doc"
    (doc / "sub").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    frame = Frame.from_xyz(np.arange(9, dtype=np.float32).reshape(3, 3))
    for p in (doc / "a.pcd", doc / "sub" / "b.pcd", outside / "secret.pcd"):
        mks.io.write(frame, p)
    (doc / "link.pcd").symlink_to(outside / "secret.pcd")
    (doc / "inner.pcd").symlink_to(doc / "a.pcd")
    return doc, outside


def test_resolve_inside_rules(tree):
    doc, outside = tree
    assert resolve_inside("a.pcd", base=doc, key="path") == doc / "a.pcd"
    assert resolve_inside("sub/../a.pcd", base=doc, key="path") == doc / "sub/../a.pcd"
    assert resolve_inside(str(doc / "a.pcd"), base=doc, key="path") == doc / "a.pcd"
    assert resolve_inside("inner.pcd", base=doc, key="path") == doc / "inner.pcd"
    for value, why in (("../outside/secret.pcd", "'..'"), (str(outside / "secret.pcd"), "absolute"),
                       ("link.pcd", "symbolic link"), ("/etc/passwd", "absolute")):
        with pytest.raises(ConfigError, match=why) as err:
            resolve_inside(value, base=doc, key="params.path", where="spec.toml")
        assert "params.path" in str(err.value) and "spec.toml" in str(err.value) and "--allow-path" in str(err.value)
    assert resolve_inside("link.pcd", base=doc, key="path", allow=[outside]) == doc / "link.pcd"
    with allowed_paths([outside]):
        assert resolve_inside(str(outside / "secret.pcd"), base=doc, key="path")
    with pytest.raises(ConfigError):
        resolve_inside(str(outside / "secret.pcd"), base=doc, key="path")
    with pytest.raises(ConfigError, match="not an existing folder"):
        with allowed_paths([doc / "nope"]):
            pass
    assert is_inside(doc / "sub" / "b.pcd", doc) and not is_inside(doc / "link.pcd", doc)


def test_glob_inside(tree):
    doc, outside = tree
    assert glob_inside("sub/*.pcd", base=doc, key="pattern") == [doc / "sub" / "b.pcd"]
    with pytest.raises(ConfigError, match="pattern"):
        glob_inside("../outside/*.pcd", base=doc, key="pattern")
    with pytest.raises(ConfigError, match="link.pcd"):  # a match that is a symlink leading out
        glob_inside("*.pcd", base=doc, key="pattern")


def _spec(doc, path_value: str):
    spec = doc / "s.toml"
    spec.write_text(f'[spec]\nname = "t"\n[physical.laser]\ndriver = "file"\nparams = {{ path = "{path_value}" }}\n'
                    'output = ["x", "y", "z"]\n')
    return spec


def test_spec_file_driver_refuses_escaping_paths_and_allow_path_admits_them(tree, capsys):
    doc, outside = tree
    out = doc / "o.npz"
    for value in ("../outside/secret.pcd", str(outside / "secret.pcd"), "link.pcd"):
        assert main(["acquire", str(_spec(doc, value)), "laser", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "path" in err[0] and "--allow-path" in err[0], err
        assert not out.exists()
    assert main(["acquire", str(_spec(doc, "../outside/secret.pcd")), "laser", "--out", str(out),
                 "--allow-path", str(outside)]) == 0
    np.testing.assert_array_equal(mks.io.read(out).xyz, mks.io.read(outside / "secret.pcd").xyz)
    assert main(["acquire", str(_spec(doc, "sub/b.pcd")), "laser", "--out", str(doc / "o2.npz")]) == 0


def test_spec_sequence_glob_and_ppf_model_file(tree, capsys):
    doc, outside = tree
    spec = doc / "q.toml"
    spec.write_text('[spec]\nname = "t"\n[physical.laser]\ndriver = "sequence"\n'
                    'params = { pattern = "../outside/*.pcd" }\noutput = ["x", "y", "z"]\n')
    assert main(["acquire", str(spec), "laser", "--out", str(doc / "o.npz")]) == 2
    assert "pattern" in capsys.readouterr().err
    from mks.sensors.spec import load_spec

    m = doc / "m.toml"
    m.write_text('[spec]\nname = "t"\n[physical.laser]\ndriver = "file"\nparams = { path = "a.pcd" }\n'
                 'output = ["x", "y", "z"]\n[models.drill]\nsensor = "laser"\nkind = "ppf"\n'
                 f'file = "{outside / "secret.pcd"}"\n[tasks.find]\nmodels = ["drill"]\n')
    with pytest.raises(ConfigError, match="file"):
        load_spec(m)
    with allowed_paths([outside]):
        assert load_spec(m)


def test_scene_mesh_outside_refused(tmp_path):
    from mks.sim.scene import load_scene

    (tmp_path / "s").mkdir()
    (tmp_path / "box.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = tmp_path / "s" / "scene.toml"
    scene.write_text("[[object]]\nname = \"b\"\nmesh = \"../box.obj\"\n")
    with pytest.raises(ConfigError, match="mesh") as err:
        load_scene(scene)
    assert "scene.toml" in str(err.value) or "objects" in str(err.value)
    with allowed_paths([tmp_path]):
        assert len(load_scene(scene).objects) == 1
    assert len(load_scene(scene, allow_paths=[tmp_path]).objects) == 1


def test_bundled_examples_keep_working():
    # Every bundled spec builds its kernel (drivers, models and scenes resolved inside the package).
    from mks.sensors.kernel import Kernel
    from mks.sensors.spec import example_path, examples

    for name in examples():
        with Kernel.load(example_path(name)) as kernel:
            assert kernel.sensors
