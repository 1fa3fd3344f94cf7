"""Fuzzing every file format mks reads: CSV/TSV, NPZ, OBJ/STL/OFF meshes, PPF model files, skops classifier
files, TOML specs and scenes (PCD and PLY: tests/test_io_fuzz.py, with the same contract).

Contract (see tests/_fuzz.py): a result or one-line MksError, never another exception, within a 2 GB address-
space cap. Strategies start from valid files and mutate them, or assemble headers from the format's own
vocabulary, so that most cases pass the first checks and reach the deeper ones.
"""
from __future__ import annotations

import io
import json
import zipfile

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
import _hostile as H
import mks.io
from mks.frame import Frame

# ---------------------------------------------------------------------------------------------- helpers
texts = st.text(alphabet="xyz_0123456789.,-+e*#\t nai\"{}[]:", max_size=12)
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10, 10**12), st.floats(),
                                     st.text(max_size=6)),
                           lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=5), c,
                                                                                          max_size=4)),
                           max_leaves=10)
comment_keys = st.sampled_from(["frame_id", "stamp", "schema", "shape", "T_frame_sensor", "dtypes", "counts",
                                "bogus"])


@st.composite
def mks_comment(draw):
    info = draw(st.dictionaries(comment_keys, json_values, max_size=4))
    if draw(st.booleans()):
        info["counts"] = draw(st.dictionaries(st.sampled_from(["x", "v", "f"]),
                                              st.one_of(st.integers(-2, 10**9), st.just("many")), max_size=2))
    if draw(st.booleans()):
        info["dtypes"] = draw(st.dictionaries(st.sampled_from(["x", "v", "f", "v_0"]),
                                              st.sampled_from(["float32", "uint8", "int64", "foo", "object", 3]),
                                              max_size=2))
    return "# mks " + json.dumps(info)


def _mutate(draw, data: bytes) -> bytes:
    data = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["cut", "flip", "insert"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "cut":
            data = data[:at]
        elif op == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        else:
            data[at:at] = draw(st.binary(min_size=1, max_size=8))
    return bytes(data)


def _read(data: bytes, ext: str):
    p = F.write_case(data, ext)
    try:
        out = F.contract(mks.io.read, p)
        assert isinstance(out, (Frame, Exception)) or F.stopped()
        return out
    finally:
        p.unlink()


# --------------------------------------------------------------------------------------------- CSV / TSV
@st.composite
def csv_files(draw):
    sep = draw(st.sampled_from([",", "\t"]))
    cols = draw(st.lists(st.sampled_from(["x", "y", "z", "v_0", "v_1", "name", "f", "x"]), min_size=1, max_size=5))
    lines = [draw(mks_comment())] if draw(st.booleans()) else []
    lines.append(sep.join(cols))
    cell = st.one_of(st.integers(-300, 2**65).map(str), st.floats().map(repr), texts, st.just("*"))
    for _ in range(draw(st.integers(0, 6))):
        lines.append(sep.join(draw(st.lists(cell, min_size=len(cols) - 1, max_size=len(cols) + 1))))
    return ("\n".join(lines) + "\n").encode(), ".tsv" if sep == "\t" else ".csv"


@given(case=csv_files())
@F.budget(60)
def test_fuzz_csv(case):
    _read(*case)


# ------------------------------------------------------------------------------------------------- NPZ
@st.composite
def npz_files(draw):
    n = draw(st.integers(0, 5))
    head = H.mks_head(n)
    for key in draw(st.lists(st.sampled_from(list(head)), max_size=3)):
        head[key] = draw(json_values)
    if draw(st.booleans()):
        head["meta"] = draw(st.dictionaries(st.sampled_from(["pcd_rgb", "dropped", "names", "faces", "x"]),
                                            json_values, max_size=2))
    members = {"__mks__": H.npy_bytes(np.array(json.dumps(head)))}
    for i in range(draw(st.integers(0, 4))):
        shape = tuple(draw(st.lists(st.integers(0, 10**13), max_size=3)))
        if draw(st.booleans()):
            members[f"field_{i}"] = H.npy_header_only(shape, draw(st.sampled_from(["<f4", "|u1", "<i8", "|O"])))
        else:
            members[f"field_{i}"] = H.npy_bytes(np.zeros((n, draw(st.integers(1, 3))), np.float32).squeeze())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))) as zf:
        for k, v in members.items():
            zf.writestr(k + ".npy", v)
    data = buf.getvalue()
    return _mutate(draw, data) if draw(st.booleans()) else data


@given(data=npz_files())
@F.budget(60)
def test_fuzz_npz(data):
    _read(data, ".npz")


# ------------------------------------------------------------------------------------------------ meshes
@st.composite
def obj_files(draw):
    lines = []
    num = st.one_of(st.floats(allow_nan=True).map(repr), st.integers(-5, 9).map(str), st.just("1e30"))
    for _ in range(draw(st.integers(0, 8))):
        kind = draw(st.sampled_from(["v", "v", "f", "vn", "vt", "o", "#", "usemtl"]))
        if kind == "f":
            toks = draw(st.lists(st.integers(-9, 12).map(str), max_size=5))
        else:
            toks = draw(st.lists(num, max_size=4))
        lines.append(" ".join([kind, *toks]))
    return ("\n".join(lines) + "\n").encode()


@st.composite
def stl_files(draw):
    if draw(st.booleans()):
        n = draw(st.integers(0, 4))
        body = draw(st.binary(min_size=0, max_size=60 * n + 20))
        count = draw(st.one_of(st.just(n), st.integers(0, 2**32 - 1)))
        return bytes(80) + count.to_bytes(4, "little") + body
    facets = []
    for _ in range(draw(st.integers(0, 3))):
        vs = " ".join(f"vertex {draw(st.floats())!r} 0 {draw(st.integers(-2, 2))}" for _ in range(draw(st.integers(1, 4))))
        facets.append(f"facet normal 0 0 1\nouter loop\n{vs}\nendloop\nendfacet")
    return ("solid s\n" + "\n".join(facets) + "\nendsolid s\n").encode()


def _mesh(data: bytes, ext: str):
    p = F.write_case(data, ext)
    try:
        out = F.contract(mks.io.read_mesh, p)
        if not isinstance(out, Exception):  # a mesh that reads is usable: it samples
            F.contract(mks.io.sample_mesh, out, 20)
    finally:
        p.unlink()


@given(data=obj_files())
@F.budget(60)
def test_fuzz_obj(data):
    _mesh(data, ".obj")


@given(data=stl_files())
@F.budget(40)
def test_fuzz_stl(data):
    _mesh(data, ".stl")


# ---------------------------------------------------------------------------------------------- PPF models
_PPF = {}


def _valid_ppf() -> bytes:
    if "data" not in _PPF:
        p = H.ppf_model_file(F.DIR / "valid_ppf.npz")
        _PPF["data"] = p.read_bytes()
        with np.load(p) as z:
            _PPF["arrays"] = {k: z[k] for k in z.files}
    return _PPF["data"]


@st.composite
def ppf_files(draw):
    _valid_ppf()
    arrays = dict(_PPF["arrays"])
    header = json.loads(str(arrays["header"]))
    for key in draw(st.lists(st.sampled_from(list(header)), max_size=2)):
        header[key] = draw(st.one_of(json_values, st.integers(-10, 10**10), st.floats()))
    for key in draw(st.lists(st.sampled_from([k for k in arrays if k != "header"]), max_size=2)):
        a = arrays[key]
        arrays[key] = draw(st.sampled_from([a[: len(a) // 2], a * np.nan if a.dtype.kind == "f" else -a,
                                            a.reshape(-1), np.zeros((0,) + a.shape[1:], a.dtype)]))
    arrays["header"] = np.array(json.dumps(header))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    return _mutate(draw, data) if draw(st.integers(0, 3)) == 0 else data


@given(data=ppf_files())
@F.budget(30)
def test_fuzz_ppf_model_files(data):
    from mks.models.ppf.model import PPFModel

    p = F.write_case(data, ".npz")
    try:
        F.contract(PPFModel.load, p)
    finally:
        p.unlink()


# -------------------------------------------------------------------------------------------- skops files
_SK = {}


def _valid_skops() -> bytes:
    if "data" not in _SK:
        from mks.models.classifier import ShapeClassifier, save_model
        from mks.models.descriptors import descriptor_length

        rng = np.random.default_rng(0)
        m = ShapeClassifier(descriptor="esf").fit_from_descriptors(rng.normal(size=(8, descriptor_length("esf"))),
                                                                   ["a", "b"] * 4)
        p = F.DIR / "valid.skops"
        save_model(m, p, force=True)
        _SK["data"] = p.read_bytes()
    return _SK["data"]


@st.composite
def skops_files(draw):
    data = _valid_skops()
    if draw(st.booleans()):
        return _mutate(draw, data)
    # Edit the JSON schema inside the archive: the attributes skops rebuilds.
    src = zipfile.ZipFile(io.BytesIO(data))
    schema = json.loads(src.read("schema.json"))
    state = schema.get("content", {})
    keys = [k for k in state if isinstance(state.get(k), dict)]
    for key in draw(st.lists(st.sampled_from(keys or ["x"]), max_size=2)):
        if key in state:
            state[key] = draw(st.sampled_from([{"__class__": "str", "__module__": "builtins", "content": "zz",
                                                "__loader__": "none"},
                                               {"__class__": "int", "__module__": "builtins", "content": 10**18,
                                                "__loader__": "none"},
                                               json.loads('{"__class__": "dict", "__module__": "builtins", '
                                                          '"__loader__": "DictNode", "content": {}}')]))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for name in src.namelist():
            zf.writestr(name, json.dumps(schema) if name == "schema.json" else src.read(name))
    return out.getvalue()


@given(data=skops_files())
@F.budget(25)
def test_fuzz_skops_model_files(data):
    from mks.models.classifier import load_model

    p = F.write_case(data, ".skops")
    try:
        F.contract(load_model, p)
    finally:
        p.unlink()


# ------------------------------------------------------------------------------------ TOML specs and scenes
toml_scalar = st.one_of(st.integers(-5, 10**10).map(str), st.floats(allow_nan=False).map(repr),
                        st.sampled_from(['"file"', '"sequence"', '"sim"', '"a.pcd"', '"../x.pcd"', '"/etc/passwd"',
                                         '"*.pcd"', '"to_base"', '"select"', 'true', '[1, 2, 3]', '"box"',
                                         '"table"', '{ path = "a.pcd" }', '["x", "y", "z"]', '"tabletop"']))
spec_tables = st.sampled_from(["spec", "physical.laser", "physical.cam", "logical.cloud", "representation",
                               "models.m", "tasks.t", "object", "scene", "view"])
spec_keys = st.sampled_from(["name", "driver", "params", "output", "inputs", "program", "rate", "pose", "key",
                             "m", "threshold", "sensor", "kind", "file", "models", "count", "primitive", "size",
                             "mesh", "library", "place", "width", "height", "scene", "iterations"])


@st.composite
def toml_docs(draw):
    lines = []
    for _ in range(draw(st.integers(0, 6))):
        t = draw(spec_tables)
        lines.append(f"[[{t}]]" if t == "object" else f"[{t}]")
        for _ in range(draw(st.integers(0, 5))):
            lines.append(f"{draw(spec_keys)} = {draw(toml_scalar)}")
    text = "\n".join(lines) + "\n"
    return _mutate(draw, text.encode()) if draw(st.integers(0, 4)) == 0 else text.encode()


@given(data=toml_docs())
@F.budget(60)
def test_fuzz_toml_specs(data):
    from mks.sensors.kernel import Kernel

    p = F.write_case(data, ".toml")
    (F.DIR / "a.pcd").exists() or mks.io.write(Frame.from_xyz(np.zeros((3, 3), np.float32)), F.DIR / "a.pcd")
    try:
        k = F.contract(Kernel.load, p)
        if k is not None and not isinstance(k, Exception):
            k.close()
    finally:
        p.unlink()


@given(data=toml_docs())
@F.budget(40)
def test_fuzz_toml_scenes(data):
    from mks.sim.scene import load_scene

    p = F.write_case(data, ".toml")
    try:
        F.contract(load_scene, p)
    finally:
        p.unlink()


# ------------------------------------------------------------------------------- XYZ / PTS / LAS / LAZ / E57
_VALID: dict = {}


def _valid_file(ext: str) -> bytes:
    if ext not in _VALID:
        rng = np.random.default_rng(1)
        frame = Frame.from_xyz(rng.normal(size=(6, 3)).astype(np.float32),
                               fields={"intensity": rng.uniform(0, 1, 6).astype(np.float32)})
        p = F.DIR / f"valid{ext}"
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mks.io.write(frame, p, force=True)
        _VALID[ext] = p.read_bytes()
    return _VALID[ext]


@given(ext=st.sampled_from([".xyz", ".pts", ".las", ".laz"]), data=st.data())
@F.budget(60)
def test_fuzz_xyz_pts_las(ext, data):
    _read(_mutate(data.draw, _valid_file(ext)), ext)


@given(data=st.binary(max_size=2000), head=st.booleans())
@F.budget(40)
def test_fuzz_e57(data, head):
    # An E57 starts with the 48-byte file header ("ASTM-E57", version, length, XML offset and size, page size).
    import struct

    if head:
        data = b"ASTM-E57" + struct.pack("<IIQQQQ", 1, 0, 48 + len(data), 48, len(data), 1024) + data
    _read(data, ".e57")
