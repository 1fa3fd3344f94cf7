"""PCD reading and writing: real files, every encoding/type/count, and every bad-input case of issue 2."""
from __future__ import annotations

import struct
from pathlib import Path

import lzf
import numpy as np
import pytest

import mks.io
from mks.errors import FormatError, InputError, MksError
from mks.frame import Frame
from mks.io.pcd import parse_header, read_pcd, write_pcd

PCD_ENCODINGS = ("ascii", "binary", "binary_compressed")


def real_pcds(shared: Path) -> list[Path]:
    return sorted(shared.glob("*/*.pcd"))


def header_of(path: Path):
    return parse_header(path.read_bytes(), path)


def bits(a: np.ndarray) -> np.ndarray:
    """The raw bytes of an array, so that NaN payloads and -0.0 compare exactly."""
    return np.ascontiguousarray(a).view(np.uint8)


def assert_same_frame(a: Frame, b: Frame) -> None:
    assert a.names == b.names
    assert a.shape == b.shape
    for name in a.names:
        assert a[name].dtype == b[name].dtype, name
        assert a[name].shape == b[name].shape, name
        assert np.array_equal(bits(a[name]), bits(b[name])), name


# ---------------------------------------------------------------------------------------------- real data
def test_every_real_pcd_reads_with_its_header_point_count(shared_data):
    """Oracle: the POINTS / WIDTH / HEIGHT lines of each file's own header."""
    files = real_pcds(shared_data)
    assert len(files) >= 20
    for path in files:
        h = header_of(path)
        frame = mks.io.read(path)
        assert frame.n == h.points == h.width * h.height, path.name
        assert frame.shape == ((h.height, h.width) if h.height > 1 else None), path.name
        assert frame.meta["format"] == "pcd" and frame.meta["encoding"] == h.encoding


def test_real_pcds_match_pypcd4(shared_data):
    """Oracle: pypcd4, an independent PCD reader (packed rgba compared as the uint32 it stores)."""
    pypcd4 = pytest.importorskip("pypcd4")
    for name in ("mosd/learn0.pcd", "pcl/bun0.pcd", "pcl/table_scene_mug_stereo_textured.pcd",
                 "terrain/samp21-utm.pcd"):
        path = shared_data / name
        ref = pypcd4.PointCloud.from_path(path).pc_data
        frame = mks.io.read(path)
        for field in ref.dtype.names:
            if field == "rgba":
                rgb, alpha = frame["rgb"].astype(np.uint32), frame["alpha"].astype(np.uint32)
                packed = (alpha << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
                assert np.array_equal(packed, ref["rgba"]), name
            else:
                assert np.array_equal(bits(frame[field]), bits(ref[field])), (name, field)


def test_milk_model_points_are_the_listed_scene_points(shared_data):
    """Oracle: the data README — milk.pcd holds exactly the scene points at the listed row-major indices."""
    scene = mks.io.read(shared_data / "pcl/milk_cartoon_all_small_clorox.pcd")
    model = mks.io.read(shared_data / "pcl/milk_color.pcd")
    idx = np.loadtxt(shared_data / "pcl/milk_instance_indices_in_pcl_test_scene.txt", dtype=np.int64)
    assert scene.shape == (480, 640)
    # Row-major organized indexing: image(row, col) is row*640+col.
    r, c = np.divmod(idx, 640)
    assert np.array_equal(bits(scene.image("x")[r, c]), bits(scene["x"][idx]))

    def key(xyz, rgb):
        rows = np.concatenate([np.ascontiguousarray(xyz).view(np.uint8).reshape(-1, 12), rgb], axis=1)
        return rows[np.lexsort(rows.T[::-1])]

    assert np.array_equal(key(scene.xyz[idx], scene["rgb"][idx]), key(model.xyz, model["rgb"]))


def test_terrain_ground_points_are_in_the_full_cloud(shared_data):
    """Oracle: the data README — every point of sampNN-utm-ground.pcd is a point of sampNN-utm.pcd (exact float32)."""
    full = mks.io.read(shared_data / "terrain/samp21-utm.pcd")
    ground = mks.io.read(shared_data / "terrain/samp21-utm-ground.pcd")
    as_void = lambda f: np.ascontiguousarray(f.xyz).view("V12").ravel()  # noqa: E731
    assert np.isin(as_void(ground), as_void(full)).all()
    assert ground.n < full.n


def test_kinect_scene_has_nan_no_returns_counted_non_finite(shared_data):
    """Oracle: a real organized Kinect frame has NaN where there was no return; NaN rows are kept, not dropped."""
    frame = mks.io.read(shared_data / "mosd/learn0.pcd")
    finite = frame.finite_mask()
    assert frame.n == 307200 and 0 < finite.sum() < frame.n
    # mOSD README: label 0 = no return.
    assert np.all(frame["label"][~finite] == 0)


def _block(frame: Frame, max_rows: int) -> Frame:
    """The first ``max_rows`` rows past the first third (a plain frame, not a selection)."""
    if frame.n <= max_rows:
        return frame
    a = frame.n // 3
    return Frame({n: frame[n][a:a + max_rows] for n in frame.names}, schema=frame.schema,
                 T_frame_sensor=frame.T_frame_sensor, meta=frame.meta)


def test_every_real_pcd_round_trips_bit_exactly_through_every_writer(shared_data, tmp_path):
    """Oracle: the frame read from the original file (bytes compared, NaN payloads included).

    The binary writers (PCD binary and binary_compressed, PLY binary, NPZ) get every whole file; the text writers
    (PCD ascii, PLY ascii, CSV, TSV) get whole files up to 15,000 points and a 6,000-row block of larger ones,
    which exercises the same value formatting at a fraction of the time. The 640x480 scenes go through NPZ
    uncompressed (zlib is the only difference, and slow).
    """
    writers = [("pcd", "binary"), ("pcd", "binary_compressed"), ("ply", "binary"), ("npz", "compressed"),
               ("pcd", "ascii"), ("ply", "ascii"), ("csv", None), ("tsv", None)]
    for path in real_pcds(shared_data):
        frame = mks.io.read(path)
        for k, (fmt, enc) in enumerate(writers):
            text = enc == "ascii" or fmt in ("csv", "tsv")
            src = _block(frame, 6_000) if text and frame.n > 15_000 else frame
            if fmt == "npz" and frame.n > 100_000:
                enc = "uncompressed"
            out = tmp_path / f"{path.stem}_{k}.{fmt}"
            mks.io.write(src, out, encoding=enc)
            back = mks.io.read(out)
            assert_same_frame(src, back)
            assert np.allclose(back.T_frame_sensor, src.T_frame_sensor, atol=1e-12)
            out.unlink()


def test_writing_back_reproduces_the_original_bytes(shared_data, tmp_path):
    """Oracle: the original files. Binary data is byte-identical; binary_compressed data decompresses to the
    same bytes (PCL's LZF settings compress differently), and the header text is the same."""
    for name in ("pcl/milk_color.pcd", "mosd/learn25.pcd", "pcl/table_scene_mug_stereo_textured.pcd"):
        path = shared_data / name
        out = tmp_path / "out.pcd"
        write_pcd(mks.io.read(path), out, encoding="binary_compressed", force=True)
        a, b = path.read_bytes(), out.read_bytes()
        ha, hb = header_of(path), header_of(out)
        assert a[a.index(b"VERSION"):ha.data_offset] == b[b.index(b"VERSION"):hb.data_offset]
        ca, ua = struct.unpack_from("<II", a, ha.data_offset)
        cb, ub = struct.unpack_from("<II", b, hb.data_offset)
        assert ua == ub
        assert lzf.decompress(a[ha.data_offset + 8:ha.data_offset + 8 + ca], ua) == \
            lzf.decompress(b[hb.data_offset + 8:hb.data_offset + 8 + cb], ub)


def test_viewpoint_is_the_sensor_pose(shared_data):
    """Oracle: VIEWPOINT 0 0 0 0 1 0 0 is the quaternion w=0, x=1: a half turn about x."""
    frame = mks.io.read(shared_data / "pcl/table_scene_mug_stereo_textured.pcd")
    assert np.allclose(frame.T_frame_sensor, np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-12)


# ------------------------------------------------------------------------------- synthetic, all types
def make_pcd(fields, sizes, types, counts, rows: np.ndarray | None, *, width=None, height=1, points=None,
             encoding="binary", viewpoint="0 0 0 1 0 0 0", body: bytes | None = None) -> bytes:
    n = 0 if rows is None else len(rows)
    width = n if width is None else width
    points = width * height if points is None else points
    head = (f"VERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\n"
            f"TYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\nWIDTH {width}\nHEIGHT {height}\n"
            f"VIEWPOINT {viewpoint}\nPOINTS {points}\nDATA {encoding}\n").encode()
    if body is None:
        body = rows.tobytes() if rows is not None else b""
    return head + body


ALL_TYPES = [("I", 1), ("I", 2), ("I", 4), ("I", 8), ("U", 1), ("U", 2), ("U", 4), ("U", 8), ("F", 4), ("F", 8)]


def all_types_frame(rng, n: int = 7) -> tuple[bytes, dict]:
    """A binary PCD with one field of each type and size, plus a COUNT 3 field, and the expected arrays."""
    dts = {("I", s): np.dtype(f"<i{s}") for s in (1, 2, 4, 8)}
    dts.update({("U", s): np.dtype(f"<u{s}") for s in (1, 2, 4, 8)})
    dts.update({("F", 4): np.dtype("<f4"), ("F", 8): np.dtype("<f8")})
    names = [f"{t.lower()}{s}" for t, s in ALL_TYPES] + ["hist"]
    dt = np.dtype([(nm, dts[ts]) for nm, ts in zip(names, ALL_TYPES)] + [("hist", "<f4", (3,))])
    rows = np.zeros(n, dtype=dt)
    for nm, (t, s) in zip(names, ALL_TYPES):
        d = dts[(t, s)]
        if t == "F":
            rows[nm] = rng.normal(size=n) * 10.0 ** rng.integers(-30, 30, n)
        else:
            info = np.iinfo(d)
            rows[nm] = rng.integers(info.min, info.max, n, dtype=d, endpoint=True)
    rows["hist"] = rng.normal(size=(n, 3))
    data = make_pcd(names, [s for _, s in ALL_TYPES] + [4], [t for t, _ in ALL_TYPES] + ["F"],
                    [1] * len(ALL_TYPES) + [3], rows)
    return data, {nm: rows[nm] for nm in names}


def test_all_types_sizes_and_counts_in_every_encoding(tmp_path, rng):
    """Oracle: the structured array the binary file was made from; then every encoding must give it back."""
    data, expected = all_types_frame(rng)
    src = tmp_path / "all.pcd"
    src.write_bytes(data)
    frame = read_pcd(src)
    for name, arr in expected.items():
        assert frame[name].dtype == arr.dtype.newbyteorder("=")
        assert np.array_equal(bits(frame[name]), bits(arr)), name
    assert frame.schema["hist"].count == 3
    for enc in PCD_ENCODINGS:
        out = tmp_path / f"all_{enc}.pcd"
        write_pcd(frame, out, encoding=enc)
        assert header_of(out).encoding == enc
        assert_same_frame(frame, read_pcd(out))


def test_binary_fields_are_views_of_the_file_bytes(tmp_path):
    """Oracle: numpy's own view bookkeeping — no copy is made for binary or decompressed data."""
    rows = np.zeros(5, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    rows["x"] = np.arange(5)
    for enc in ("binary", "binary_compressed"):
        path = tmp_path / f"v_{enc}.pcd"
        write_pcd(Frame({n: rows[n] for n in "xyz"}), path, encoding=enc)
        frame = read_pcd(path)
        assert not frame["x"].flags.owndata
        # Binary rows are interleaved: x and y are strided views of one buffer.
        assert np.may_share_memory(frame["x"], frame["y"]) == (enc == "binary")
        assert np.array_equal(frame["x"], rows["x"])


def test_padding_fields_are_skipped(tmp_path):
    """Oracle: PCL's convention that a field named _ is padding; the other fields keep their values."""
    rows = np.zeros(3, dtype=[("x", "<f4"), ("_", "V4"), ("y", "<f4")])
    rows["x"], rows["y"] = [1, 2, 3], [4, 5, 6]
    path = tmp_path / "pad.pcd"
    path.write_bytes(make_pcd(["x", "_", "y"], [4, 1, 4], ["F", "U", "F"], [1, 4, 1], rows))
    frame = read_pcd(path)
    assert frame.names == ["x", "y"]
    assert frame["y"].tolist() == [4, 5, 6]


def test_packed_float_rgb_and_rgba_fields(tmp_path):
    """Oracle: PCL's packing 0xAARRGGBB, hand-computed for two colours."""
    packed = np.array([0xFF102030, 0x00A0B0C0], dtype="<u4")
    rows = np.zeros(2, dtype=[("x", "<f4"), ("rgb", "<u4")])
    rows["rgb"] = packed
    path = tmp_path / "rgb.pcd"
    path.write_bytes(make_pcd(["x", "rgb"], [4, 4], ["F", "F"], [1, 1], rows))
    frame = read_pcd(path)
    assert frame["rgb"].tolist() == [[0x10, 0x20, 0x30], [0xA0, 0xB0, 0xC0]]
    # The top byte varies, so it is kept as alpha and written back into the float rgb field.
    assert frame["alpha"].tolist() == [0xFF, 0x00]
    for enc in PCD_ENCODINGS:
        out = tmp_path / f"rgb_{enc}.pcd"
        write_pcd(frame, out, encoding=enc)
        h = header_of(out)
        assert h.fields == ["x", "rgb"] and h.types == ["F", "F"]
        assert_same_frame(frame, read_pcd(out))
    out = tmp_path / "rgb_again.pcd"
    write_pcd(frame, out, encoding="binary")
    assert out.read_bytes().endswith(rows.tobytes())


def test_ascii_float_rgb_as_integer_or_float(tmp_path):
    """Oracle: PCL writes a float rgb in ascii as the uint32 of its bits; old files write the float value."""
    as_float = np.array([0x00FF8000], dtype="<u4").view("<f4")[0]
    path = tmp_path / "a.pcd"
    body = f"1 {0xFF102030}\n2 {float(as_float)!r}\n".encode()
    path.write_bytes(make_pcd(["x", "rgb"], [4, 4], ["F", "F"], [1, 1], None, width=2, encoding="ascii",
                              body=body))
    frame = read_pcd(path)
    assert frame["rgb"].tolist() == [[0x10, 0x20, 0x30], [0xFF, 0x80, 0x00]]


def test_nan_and_inf_xyz_are_valid_and_not_finite(tmp_path):
    """Oracle: the issue — NaN or inf coordinates are allowed and counted as non-finite."""
    body = b"1 2 3\nnan nan nan\ninf 0 0\n-inf 1 1\n"
    path = tmp_path / "nan.pcd"
    path.write_bytes(make_pcd(list("xyz"), [4] * 3, ["F"] * 3, [1] * 3, None, width=4, encoding="ascii",
                              body=body))
    frame = read_pcd(path)
    assert frame.finite_mask().tolist() == [True, False, False, False]
    for enc in PCD_ENCODINGS:
        out = tmp_path / f"nan_{enc}.pcd"
        write_pcd(frame, out, encoding=enc)
        assert_same_frame(frame, read_pcd(out))


@pytest.mark.parametrize("encoding", PCD_ENCODINGS)
def test_zero_points_is_a_valid_empty_frame(tmp_path, encoding):
    """Oracle: the issue — zero points is a valid empty frame, in every encoding."""
    frame = Frame({"x": np.zeros(0, np.float32), "y": np.zeros(0, np.float32), "z": np.zeros(0, np.float32)})
    path = tmp_path / "empty.pcd"
    write_pcd(frame, path, encoding=encoding)
    back = read_pcd(path)
    assert back.n == 0 and back.names == ["x", "y", "z"]


def test_organized_frame_keeps_shape_and_pose(tmp_path, rng):
    """Oracle: the frame written; a 1-row organized frame keeps its shape through the mks comment."""
    from mks.transform import from_quaternion

    T = from_quaternion(np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9]), [1.0, -2.0, 0.5])
    pts = rng.normal(size=(4, 5, 3)).astype(np.float32)
    pts[1, 2] = np.nan
    for shape in ((4, 5), (1, 20)):
        frame = Frame.from_xyz(pts.reshape(shape + (3,)), T_frame_sensor=T, frame_id="cam", stamp=12.25)
        for enc in PCD_ENCODINGS:
            path = tmp_path / f"org_{shape[0]}_{enc}.pcd"
            write_pcd(frame, path, encoding=enc)
            back = read_pcd(path)
            assert back.shape == shape and back.frame_id == "cam" and back.stamp == 12.25
            assert np.allclose(back.T_frame_sensor, T, atol=1e-12)
            assert_same_frame(frame, back)


# ------------------------------------------------------------------------------------------ bad input
def _xyz_rows(n: int) -> np.ndarray:
    rows = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    rows["x"] = np.arange(n)
    return rows


def _write(tmp_path, data: bytes, name="bad.pcd") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


XYZ = (list("xyz"), [4] * 3, ["F"] * 3, [1] * 3)


@pytest.mark.parametrize("encoding", PCD_ENCODINGS)
def test_truncated_file(tmp_path, encoding):
    """Oracle: a valid 10-point file cut short must be refused, naming the file."""
    good = tmp_path / "good.pcd"
    write_pcd(Frame({n: _xyz_rows(10)[n] for n in "xyz"}), good, encoding=encoding)
    data = good.read_bytes()
    path = _write(tmp_path, data[:-13])
    with pytest.raises(FormatError, match="bad.pcd") as err:
        read_pcd(path)
    assert "truncated" in str(err.value) or "corrupt" in str(err.value)


@pytest.mark.parametrize("encoding", PCD_ENCODINGS)
def test_header_promises_more_points_than_data(tmp_path, encoding):
    """Oracle: POINTS 12 with data for 10 points (WIDTH 12 to keep WIDTH x HEIGHT consistent)."""
    good = tmp_path / "good.pcd"
    write_pcd(Frame({n: _xyz_rows(10)[n] for n in "xyz"}), good, encoding=encoding)
    data = good.read_bytes().replace(b"WIDTH 10\n", b"WIDTH 12\n").replace(b"POINTS 10\n", b"POINTS 12\n")
    with pytest.raises(FormatError, match="12"):
        read_pcd(_write(tmp_path, data))


def test_width_times_height_differs_from_points(tmp_path):
    path = _write(tmp_path, make_pcd(*XYZ, _xyz_rows(6), width=3, height=3, points=6))
    with pytest.raises(FormatError, match=r"WIDTH x HEIGHT = 3 x 3 = 9 does not match POINTS 6") as err:
        read_pcd(path)
    assert err.value.line == 9  # the POINTS line


def test_unknown_encoding(tmp_path):
    path = _write(tmp_path, make_pcd(*XYZ, _xyz_rows(2), encoding="binary_zstd"))
    with pytest.raises(FormatError, match="unknown DATA encoding 'binary_zstd'"):
        read_pcd(path)


@pytest.mark.parametrize("fields,sizes,types,counts,message", [
    (list("xyz"), [4, 4], ["F"] * 3, [1] * 3, "SIZE has 2 entries but FIELDS names 3"),
    (list("xyz"), [4] * 3, ["F", "F"], [1] * 3, "TYPE has 2 entries"),
    (list("xyz"), [4] * 3, ["F"] * 3, [1, 1], "COUNT has 2 entries"),
    (list("xyz"), [4, 4, 2], ["F"] * 3, [1] * 3, "TYPE F cannot have SIZE 2"),
    (list("xyz"), [4, 4, 3], ["F", "F", "I"], [1] * 3, "TYPE I cannot have SIZE 3"),
    (list("xyz"), [4] * 3, ["F", "F", "Q"], [1] * 3, "unknown TYPE 'Q'"),
    (list("xyz"), [4] * 3, ["F"] * 3, [1, 0, 1], "COUNT values must be >= 1"),
    (["x", "x", "z"], [4] * 3, ["F"] * 3, [1] * 3, "appear more than once"),
])
def test_field_size_or_type_mismatch(tmp_path, fields, sizes, types, counts, message):
    path = _write(tmp_path, make_pcd(fields, sizes, types, counts, _xyz_rows(2)))
    with pytest.raises(FormatError, match=message):
        read_pcd(path)


def test_non_numeric_ascii_names_line_and_column(tmp_path):
    body = b"1 2 3\n4 five 6\n"
    path = _write(tmp_path, make_pcd(*XYZ, None, width=2, encoding="ascii", body=body))
    with pytest.raises(FormatError, match=r"column 2 \(field y\): b?'five' is not a number") as err:
        read_pcd(path)
    assert err.value.line == 12  # 10 header lines, then the second data line


def test_ascii_wrong_value_count_and_integer_range(tmp_path):
    path = _write(tmp_path, make_pcd(*XYZ, None, width=2, encoding="ascii", body=b"1 2 3\n4 5\n"))
    with pytest.raises(FormatError, match="point 1 has 2 values, expected 3"):
        read_pcd(path)
    path = _write(tmp_path, make_pcd(["q"], [1], ["U"], [1], None, width=2, encoding="ascii", body=b"1\n256\n"))
    with pytest.raises(FormatError, match="out of range for U 1"):
        read_pcd(path)


def test_corrupt_compressed_block(tmp_path):
    good = tmp_path / "good.pcd"
    write_pcd(Frame({n: _xyz_rows(50)[n] for n in "xyz"}), good, encoding="binary_compressed")
    data = bytearray(good.read_bytes())
    off = header_of(good).data_offset
    struct.pack_into("<I", data, off + 4, 50 * 12 + 4)  # uncompressed size disagrees with POINTS
    with pytest.raises(FormatError, match="compressed block holds"):
        read_pcd(_write(tmp_path, bytes(data)))


def test_header_without_data_line_and_garbage(tmp_path):
    with pytest.raises(FormatError, match="without a DATA line"):
        read_pcd(_write(tmp_path, b"VERSION 0.7\nFIELDS x\nSIZE 4\n"))
    with pytest.raises(FormatError, match="not ASCII"):
        read_pcd(_write(tmp_path, b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe"))


def test_empty_file_missing_path_and_directory(tmp_path):
    with pytest.raises(FormatError, match="empty"):
        mks.io.read(_write(tmp_path, b""))
    with pytest.raises(InputError, match="no such file"):
        mks.io.read(tmp_path / "missing.pcd")
    folder = tmp_path / "folder.pcd"
    folder.mkdir()
    with pytest.raises(InputError, match="is a directory"):
        mks.io.read(folder)


def test_output_folder_missing_and_no_overwrite(tmp_path):
    frame = Frame({n: _xyz_rows(3)[n] for n in "xyz"})
    with pytest.raises(InputError, match="output folder .* does not exist"):
        mks.io.write(frame, tmp_path / "nope" / "out.pcd")
    out = tmp_path / "out.pcd"
    mks.io.write(frame, out)
    before = out.read_bytes()
    with pytest.raises(InputError, match="already exists"):
        mks.io.write(frame.with_fields(x=np.ones(3, np.float32)), out)
    assert out.read_bytes() == before
    mks.io.write(frame.with_fields(x=np.ones(3, np.float32)), out, force=True)
    assert read_pcd(out)["x"].tolist() == [1, 1, 1]
    assert not list(tmp_path.glob(".*part"))  # no temporary file left behind


def test_errors_are_mks_errors():
    """The CLI relies on every bad-input error being an MksError."""
    assert issubclass(FormatError, MksError) and issubclass(InputError, MksError)


def test_binary_records_are_read_into_their_own_bytes_whatever_the_header_length(tmp_path, monkeypatch):
    """A binary file's header is found in a first read of a few KiB, and its records are then read into one
    ``bytes`` object of exactly their size (what a station puts into shared memory in one copy). Oracle: the
    whole-file read, bit for bit, with the probe cut anywhere around the header's end (mid-line, just before and
    just after the DATA line's newline, past the end of the file); a header keyword warning is given once."""
    import warnings

    import mks.io.pcd as pcd

    rng = np.random.default_rng(3)
    fr = Frame({"x": rng.normal(size=40).astype(np.float32), "y": rng.normal(size=40).astype(np.float32),
                "z": rng.normal(size=40).astype(np.float32)})
    path = tmp_path / "c.pcd"
    write_pcd(fr, path, encoding="binary")
    data = path.read_bytes()
    data = data.replace(b"VERSION", b"COLOUR blue\nVERSION", 1)  # an unknown keyword: one warning
    path.write_bytes(data)
    end = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    monkeypatch.setattr(pcd, "_HEADER_PROBE", 1 << 30)  # never the probe's limit: the whole-file oracle
    with pytest.warns(UserWarning, match="COLOUR"):
        want = read_pcd(path)
    for probe in (8, end - 3, end - 1, end, end + 1, len(data) + 10):
        monkeypatch.setattr(pcd, "_HEADER_PROBE", probe)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = read_pcd(path)
        assert [str(w.message).count("COLOUR") for w in caught] == [1], probe
        assert_same_frame(got, want)
        root = got["x"].base.base
        assert (type(root) is bytes and len(root) == 40 * 12) == (probe >= end), probe
        for cut in (13, 12 * 40):
            path.with_name("short.pcd").write_bytes(data[:-cut])
            with pytest.raises(FormatError, match=r"short.pcd.*truncated: the header promises 40 points"):
                read_pcd(path.with_name("short.pcd"))
