"""Regression tests of the file-format findings of the fuzz audit: each crafted file gets one FormatError (or
InputError) naming the file and field, before any large allocation; none gives a traceback or a MemoryError.

Oracles: the error contract of mks.errors (type, file named, field named), peak memory measured with tracemalloc
or an address-space cap in a subprocess, and the byte counts of the crafted files themselves.
"""
from __future__ import annotations

import json
import os
import warnings
import zipfile

import numpy as np
import pytest

import _hostile as H
import mks.io
from mks.errors import FormatError, InputError, MksError
from mks.frame import Frame
from mks.io import ReadLimits, read_limits


def _raises(fn, exc=FormatError, *words):
    with pytest.raises(exc) as err:
        fn()
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
    return msg


# -------------------------------------------------------------------------------------------- memory bombs
def test_pcd_ascii_count_1e9_builds_no_field_names(tmp_path):
    p = tmp_path / "count.pcd"
    p.write_bytes(H.pcd_header(fields="x", size="4", type_="F", count="1000000000") + b"1 2 3\n")
    peak = H.peak_mb(lambda: _raises(lambda: mks.io.read(p), FormatError, "count.pcd", "COUNT",
                                    "max_values_per_point"))
    assert peak < 20


def test_mks_comment_counts_1e9_refused(tmp_path):
    # CSV and PLY regroup columns by the counts of the mks comment; 10^9 used to build 10^9 column names.
    csv = tmp_path / "c.csv"
    csv.write_text('# mks {"counts":{"x":1000000000}}\nx_0,x_1\n1,2\n')
    peak = H.peak_mb(lambda: _raises(lambda: mks.io.read(csv), FormatError, "c.csv", "counts", "'x'"))
    assert peak < 20
    ply = tmp_path / "c.ply"
    ply.write_text('ply\nformat ascii 1.0\ncomment mks {"counts":{"x":1000000000}}\nelement vertex 1\n'
                   'property float x_0\nproperty float x_1\nend_header\n1 2\n')
    _raises(lambda: mks.io.read(ply), FormatError, "c.ply", "counts")


def test_npz_zip_bomb_refused_before_decompression(tmp_path):
    # 200 MB of zeros in 0.2 MB: the member's shape disagrees with the header's n, found from its .npy header.
    p = H.npz_bomb(tmp_path / "bomb.npz", 200 * 2**20)
    assert p.stat().st_size < 2**20
    peak = H.peak_mb(lambda: _raises(lambda: mks.io.read(p), FormatError, "bomb.npz", "field_0", "rows"))
    assert peak < 20
    # A consistent archive larger than the limits allow is refused from ZipInfo.file_size alone.
    with read_limits(ReadLimits(max_member_bytes=2**20)):
        _raises(lambda: mks.io.read(p), FormatError, "bomb.npz", "max_member_bytes")


def test_npz_member_declaring_shape_1e12(tmp_path):
    p = H.npz_frame(tmp_path / "big.npz", arrays={"field_0": H.npy_header_only((10**12,))})
    assert p.stat().st_size < 2048
    peak = H.peak_mb(lambda: _raises(lambda: mks.io.read(p), FormatError, "big.npz", "field_0"))
    assert peak < 20


@pytest.mark.slow
def test_npz_bomb_in_capped_subprocess(tmp_path):
    # Under a 1.6 GB address-space cap a 1 GB zeros member whose header disagrees is refused with exit 2.
    p = H.npz_bomb(tmp_path / "b.npz", 2**30)
    H.one_line_error(H.run_cli(["info", str(p)]), "b.npz")


def test_ppf_model_huge_distance_bins(tmp_path):
    # 10^6 distance bins x 12^3 angle bins = 1.7·10^9 feature keys, under the key-count check that refuses
    # 10^9 bins: the dense pair table asked for 8 GiB.
    from mks.models.ppf.model import PPFModel

    for bins in (10**6, 10**9):
        p = H.ppf_model_file(tmp_path / f"m{bins}.npz", distance_bins=bins)
        peak = H.peak_mb(lambda: _raises(lambda: PPFModel.load(p), FormatError, p.name, "distance_bins"))
        assert peak < 50
    # Found by the long fuzz run: consistent settings with many bins asked for a 2.4 GB key table.
    settings = {"sampling_step": 0.01, "angle_bins": 180}
    q = H.ppf_model_file(tmp_path / "q.npz", settings=settings, distance_bins=101)
    peak = H.peak_mb(lambda: _raises(lambda: PPFModel.load(q), FormatError, "q.npz", "feature keys"))
    assert peak < 50


# ------------------------------------------------------------------------------------ tracebacks before
def test_csv_comment_dtypes_foo_and_counts_many(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text('# mks {"dtypes":{"x":"foo"}}\nx\n1\n')
    _raises(lambda: mks.io.read(a), FormatError, "a.csv", "dtypes", "foo")
    b = tmp_path / "b.csv"
    b.write_text('# mks {"counts":{"x":"many"}}\nx_0,x_1\n1,2\n')
    _raises(lambda: mks.io.read(b), FormatError, "b.csv", "counts", "many")
    c = tmp_path / "c.csv"
    c.write_text('# mks {"dtypes":{"x":"object"}}\nx\n1\n')
    _raises(lambda: mks.io.read(c), FormatError, "c.csv", "dtypes")


def test_npz_flipped_deflate_bit(tmp_path):
    # A flip early in the deflate stream raised zlib.error (a traceback); one late in it, BadZipFile (a CRC).
    frame = Frame.from_xyz(np.random.default_rng(0).normal(size=(2000, 3)).astype(np.float32))
    p = tmp_path / "f.npz"
    mks.io.write(frame, p)
    good = p.read_bytes()
    for at in (1, 10, 50, None):
        p.write_bytes(good)
        H.flip_deflate_bit(p, "field_0.npy", at=at)
        _raises(lambda: mks.io.read(p), FormatError, "f.npz", "field_0")


def test_ply_negative_vertex_count(tmp_path):
    p = tmp_path / "neg.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex -4\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n1 2 3\n")
    _raises(lambda: mks.io.read(p), FormatError, "neg.ply", "vertex", "-4")
    b = tmp_path / "negb.ply"
    b.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex -4\nproperty float x\nend_header\n")
    _raises(lambda: mks.io.read(b), FormatError, "negb.ply", "vertex")


def test_ply_list_property_the_rows_lack(tmp_path):
    p = tmp_path / "lack.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "property list uchar int idx\nend_header\n1 2 3\n4 5 6\n7 8 9\n")
    _raises(lambda: mks.io.read(p), FormatError, "lack.ply", "vertex")


def test_ply_binary_counts_beyond_the_bytes_present(tmp_path):
    p = tmp_path / "b.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n"
                  b"end_header\n" + bytes(64))
    peak = H.peak_mb(lambda: _raises(lambda: mks.io.read(p), FormatError, "b.ply", "truncated"))
    assert peak < 20


def test_ply_face_indices_out_of_range_in_mesh_reader(tmp_path):
    p = tmp_path / "face.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    _raises(lambda: mks.io.read(p), FormatError, "face.ply", "out of range")
    _raises(lambda: mks.io.read_mesh(p), FormatError, "face.ply", "out of range")


def test_obj_short_vertex_line(tmp_path):
    p = tmp_path / "short.obj"
    p.write_text("v 0.1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    _raises(lambda: mks.io.read_mesh(p), FormatError, "short.obj", "vert")


def test_obj_all_vertices_at_one_point(tmp_path):
    p = tmp_path / "degen.obj"
    p.write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    _raises(lambda: mks.io.read_mesh(p), FormatError, "degen.obj", "degenerate")


@pytest.mark.parametrize("edit, field", [
    ({"diameter": "big"}, "diameter"),
    ({"diameter": float("nan")}, "diameter"),
    ({"distance_step": 0}, "distance_step"),
    ({"coverage": 7}, "coverage"),
    ({"settings": {"sampling_step": "x"}}, "sampling_step"),
    ({"table_reference": np.full(16734, -1, np.int32)}, "table_reference"),
    ({"points": np.full((170, 3), np.nan)}, "points"),
    ({"normals": np.zeros((170, 3))}, "normals"),
    ({"table_phi": np.zeros(3, np.float32)}, "table"),
    ({"points": np.zeros((170, 3, 1))}, "points"),
])
def test_crafted_ppf_model_fields(tmp_path, edit, field):
    from mks.models.ppf.model import PPFModel

    p = H.ppf_model_file(tmp_path / "m.npz", **edit)
    _raises(lambda: PPFModel.load(p), FormatError, "m.npz", field)


def test_crafted_skops_models(tmp_path):
    import skops.io as sio

    from mks.models.classifier import ShapeClassifier, load_model, save_model
    from mks.models.descriptors import descriptor_length

    rng = np.random.default_rng(0)
    d = descriptor_length("ppf")
    model = ShapeClassifier(descriptor="ppf").fit_from_descriptors(rng.normal(size=(12, d)), ["a", "b"] * 6)
    good = tmp_path / "good.skops"
    save_model(model, good)
    assert load_model(good).n_descriptor_features_ == d

    def crafted(name, **attrs):
        m = sio.loads(good.read_bytes(), trusted=sio.get_untrusted_types(data=good.read_bytes()))
        for k, v in attrs.items():
            setattr(m, k, v)
        p = tmp_path / name
        p.write_bytes(sio.dumps(m))
        return p

    _raises(lambda: load_model(crafted("s.skops", pipeline_="zz")), FormatError, "s.skops", "pipeline_")
    huge = crafted("h.skops", descriptor_params={"n_angle_bins": 10**6, "n_distance_bins": 10**6})
    peak = H.peak_mb(lambda: _raises(lambda: load_model(huge), FormatError, "h.skops", "descriptor_params"))
    assert peak < 50
    _raises(lambda: load_model(crafted("n.skops", n_descriptor_features_=10**12)), FormatError, "n.skops",
            "n_descriptor_features_")
    _raises(lambda: load_model(crafted("d.skops", descriptor_params={"n_angle_bins": 7})), FormatError, "d.skops",
            "n_descriptor_features_")


def test_npz_meta_pcd_rgb_pad_zz_and_dropped(tmp_path):
    pad = H.npz_frame(tmp_path / "pad.npz", head=H.mks_head(4, meta={"pcd_rgb": {"name": "rgb", "type": "F",
                                                                                 "pad": "zz"}}))
    _raises(lambda: mks.io.read(pad), FormatError, "pad.npz", "pcd_rgb")
    dropped = H.npz_frame(tmp_path / "dropped.npz", head=H.mks_head(4, meta={"dropped": [1, 2, 3]}))
    _raises(lambda: mks.io.read(dropped), FormatError, "dropped.npz", "dropped")
    names = H.npz_frame(tmp_path / "names.npz", head=H.mks_head(4, meta={"names": ["a"]}))
    _raises(lambda: mks.io.read(names), FormatError, "names.npz", "names")
    # The PCD writer refuses a bad pad set in Python, naming the entry.
    frame = Frame.from_xyz(np.zeros((2, 3), np.float32), fields={"rgb": np.zeros((2, 3), np.uint8)},
                           meta={"pcd_rgb": {"name": "rgb", "type": "F", "pad": "zz"}})
    _raises(lambda: mks.io.write(frame, tmp_path / "o.pcd"), InputError, "pcd_rgb")


def test_npz_objects_and_bad_header_types(tmp_path):
    n_str = H.npz_frame(tmp_path / "n.npz", head=H.mks_head("many"))
    _raises(lambda: mks.io.read(n_str), FormatError, "n.npz", "'n'")
    obj = tmp_path / "obj.npz"
    import io

    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    H.npz_frame(obj, arrays={"field_0": buf.getvalue()})
    _raises(lambda: mks.io.read(obj), FormatError, "obj.npz", "field_0", "objects")


def test_toml_and_json_comment_nested_200000_deep(tmp_path):
    from mks.io.toml import read_toml

    t = tmp_path / "deep.toml"
    t.write_text("a = " + "[" * 200000 + "]" * 200000 + "\n")
    _raises(lambda: read_toml(t), FormatError, "deep.toml", "nested")
    p = tmp_path / "deep.pcd"
    p.write_bytes(b'# mks {"a":' + b"[" * 200000 + b"]" * 200000 + b"}\n" + H.pcd_header() + b"1 2 3\n")
    _raises(lambda: mks.io.read(p), FormatError, "deep.pcd", "nested")


# ----------------------------------------------------------------------------------------- one line only
def test_binary_garbage_pcd_prints_no_warning_first(tmp_path):
    p = tmp_path / "junk.pcd"
    p.write_bytes(b"GARBAGE " * 80 + b"\nFOO bar\n" + bytes(range(256)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _raises(lambda: mks.io.read(p), FormatError, "junk.pcd")
    assert caught == []
    # A file that parses still shows its warnings.
    ok = tmp_path / "ok.pcd"
    ok.write_bytes(b"BOGUS 1\n" + H.pcd_header() + b"1 2 3\n")
    with pytest.warns(UserWarning, match="BOGUS"):
        assert mks.io.read(ok).n == 1


# --------------------------------------------------------------------------------------- regular files
def test_fifo_and_dev_zero_inputs_refused(tmp_path):
    fifo = tmp_path / "f.pcd"
    os.mkfifo(fifo)
    _raises(lambda: mks.io.read(fifo), InputError, "f.pcd", "FIFO")
    zero = tmp_path / "z.pcd"
    zero.symlink_to("/dev/zero")
    _raises(lambda: mks.io.read(zero), InputError, "z.pcd", "device")
    from mks.io.toml import read_toml

    _raises(lambda: read_toml(fifo), InputError, "f.pcd", "FIFO")
    _raises(lambda: mks.io.read_mesh(zero), InputError, "z.pcd")
    from mks.models.ppf.model import read_model_source

    _raises(lambda: read_model_source(fifo), MksError, "f.pcd")


def test_limits_are_settings():
    with pytest.raises(MksError, match="max_points"):
        ReadLimits(max_points=0)
    assert mks.io.current_limits() == mks.io.DEFAULT_LIMITS
    assert mks.io.DEFAULT_LIMITS.max_points == 2_000_000_000
    small = ReadLimits(max_points=2)
    with read_limits(small):
        assert mks.io.current_limits() is small
    assert mks.io.current_limits() == mks.io.DEFAULT_LIMITS


def test_read_limits_keyword(tmp_path):
    frame = Frame.from_xyz(np.zeros((5, 3), np.float32))
    for ext in (".pcd", ".ply", ".npz"):
        p = tmp_path / f"five{ext}"
        mks.io.write(frame, p)
        assert mks.io.read(p).n == 5
        _raises(lambda: mks.io.read(p, limits=ReadLimits(max_points=4)), FormatError, f"five{ext}")


def test_npz_written_by_mks_reads_unchanged(tmp_path):
    # The checked reader returns exactly what the writer stored (oracle: the frame written).
    rng = np.random.default_rng(1)
    frame = Frame.from_xyz(rng.normal(size=(50, 3)).astype(np.float32),
                           fields={"rgb": rng.integers(0, 256, (50, 3), np.uint8)},
                           meta={"faces": np.array([[0, 1, 2]]), "names": [str(i) for i in range(50)]})
    p = tmp_path / "r.npz"
    mks.io.write(frame, p)
    got = mks.io.read(p)
    for name in frame.names:
        np.testing.assert_array_equal(got[name], frame[name])
    np.testing.assert_array_equal(got.meta["faces"], frame.meta["faces"])
    assert got.meta["names"] == frame.meta["names"]
    with zipfile.ZipFile(p) as zf:
        assert json.loads(str(np.load(zf.open("__mks__.npy"))))["n"] == 50


def test_las_header_sizes_checked_before_laspy(tmp_path):
    # Found by the long fuzz run: a 4 GB offset_to_point_data (MemoryError) and 2·10⁹ VLRs (an endless loop).
    import struct

    frame = Frame.from_xyz(np.zeros((4, 3), np.float32))
    good = tmp_path / "g.las"
    mks.io.write(frame, good)
    data = bytearray(good.read_bytes())
    off = bytearray(data)
    struct.pack_into("<I", off, 96, 2**32 - 1)
    (tmp_path / "off.las").write_bytes(off)
    _raises(lambda: mks.io.read(tmp_path / "off.las"), FormatError, "off.las", "point data")
    vlr = bytearray(data)
    struct.pack_into("<I", vlr, 100, 2_231_369_728)
    (tmp_path / "vlr.las").write_bytes(vlr)
    _raises(lambda: mks.io.read(tmp_path / "vlr.las"), FormatError, "vlr.las", "variable-length records")


def test_skops_file_with_a_crafted_schema(tmp_path):
    # Found by the long fuzz run: skops' audit raised AttributeError on a schema whose state is a bare string.
    import io as _io

    import skops.io as sio

    from mks.models.classifier import ShapeClassifier, load_model
    from mks.models.descriptors import descriptor_length

    rng = np.random.default_rng(0)
    m = ShapeClassifier(descriptor="esf").fit_from_descriptors(rng.normal(size=(8, descriptor_length("esf"))),
                                                               ["a", "b"] * 4)
    src = zipfile.ZipFile(_io.BytesIO(sio.dumps(m)))
    schema = json.loads(src.read("schema.json"))
    schema["content"]["content"] = {"__class__": "str", "__module__": "builtins", "content": "zz",
                                    "__loader__": "none"}
    out = tmp_path / "c.skops"
    with zipfile.ZipFile(out, "w") as zf:
        for name in src.namelist():
            zf.writestr(name, json.dumps(schema) if name == "schema.json" else src.read(name))
    _raises(lambda: load_model(out), FormatError, "c.skops")


def test_laz_chunk_table_declaring_more_chunks_than_points_is_refused(tmp_path):
    """A fuzzed LAZ chunk count made lazrs abort the whole process on a 38 GB allocation."""
    import struct

    import laspy

    import mks.io

    path = tmp_path / "cloud.laz"
    las = laspy.create(point_format=0, file_version="1.2")
    las.x, las.y, las.z = (np.arange(6, dtype=np.float64),) * 3
    las.write(path, laz_backend=laspy.LazBackend.Lazrs)
    data = bytearray(path.read_bytes())
    offset = struct.unpack_from("<I", data, 96)[0]
    table_at = struct.unpack_from("<q", data, offset)[0]
    assert mks.io.read(path).n == 6
    struct.pack_into("<I", data, table_at + 4, 2_399_141_889)
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="chunk table declares 2399141889 chunks for 6 points"):
        mks.io.read(path)


def _laszip_record(data: bytes) -> int:
    """Byte offset of the LASzip record's body in a LAZ file written by mks (one VLR, the LASzip one)."""
    import struct

    header_size = struct.unpack_from("<H", data, 94)[0]
    assert data[header_size + 2:header_size + 16] == b"laszip encoded"
    return header_size + 54


def test_laz_chunk_size_of_4_gb_does_not_abort_the_interpreter(tmp_path):
    """One flipped byte in the LASzip record's chunk size (50,000 -> 4,278,240,080 points per chunk) made the
    parallel decompressor allocate 4 GB before reading a byte: a Rust abort that killed the interpreter (found by
    the long fuzz run). The file's six points still read; checked in a capped subprocess, as an abort would take
    the test run with it."""
    import struct

    path = tmp_path / "chunk.laz"
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(6, 3))
    mks.io.write(Frame.from_xyz(xyz.astype(np.float32)), path)
    data = bytearray(path.read_bytes())
    at = _laszip_record(data) + 12
    assert struct.unpack_from("<I", data, at)[0] == 50_000
    data[at + 3] = 0xFF
    path.write_bytes(bytes(data))
    proc = H.run_capped(["-c", "import sys, mks.io; f = mks.io.read(sys.argv[1]); print(f.n, f.xyz.tolist())",
                         str(path)])
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-500:])
    n, got = proc.stdout.split(" ", 1)
    assert int(n) == 6
    np.testing.assert_allclose(json.loads(got), xyz.astype(np.float32), atol=1e-4)


def test_laszip_record_items_checked_against_the_point_records(tmp_path):
    import struct

    path = tmp_path / "good.laz"
    mks.io.write(Frame.from_xyz(np.zeros((4, 3), np.float32)), path)
    data = bytes(path.read_bytes())
    body = _laszip_record(data)
    zero = bytearray(data)
    struct.pack_into("<I", zero, body + 12, 0)
    (tmp_path / "zero.laz").write_bytes(zero)
    _raises(lambda: mks.io.read(tmp_path / "zero.laz"), FormatError, "zero.laz", "chunks of 0 points")
    items = bytearray(data)
    struct.pack_into("<H", items, body + 32, 60_000)
    (tmp_path / "items.laz").write_bytes(items)
    _raises(lambda: mks.io.read(tmp_path / "items.laz"), FormatError, "items.laz", "60000 point items")
    size = bytearray(data)
    struct.pack_into("<H", size, body + 36, 60_000)
    (tmp_path / "size.laz").write_bytes(size)
    _raises(lambda: mks.io.read(tmp_path / "size.laz"), FormatError, "size.laz", "60000 bytes")
