"""Hypothesis: malformed PCD and PLY headers and bodies give a Frame or an MksError, never anything else."""
from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mks.io
from mks.errors import MksError
from mks.frame import Frame

FUZZ = settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)
_DIR = Path(tempfile.mkdtemp(prefix="mks_fuzz_"))


def outcome(data: bytes, ext: str):
    """Read ``data`` as a file; return the frame or the MksError. Any other exception fails the test."""
    fd, name = tempfile.mkstemp(suffix=ext, dir=_DIR)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            frame = mks.io.read(name)
        assert isinstance(frame, Frame)
        return frame
    except MksError as exc:
        assert str(exc)
        return exc
    finally:
        os.unlink(name)


keywords = st.sampled_from(["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS",
                            "DATA", "# comment", "# mks {\"shape\":[1,2]}", "BOGUS"])
tokens = st.one_of(st.sampled_from(["x", "y", "z", "rgb", "rgba", "_", "F", "U", "I", "1", "2", "4", "8", "0", "-1",
                                    "3", "ascii", "binary", "binary_compressed", "nan", "1e9", "99999999999"]),
                   st.text(alphabet="abcXYZ0123456789.-+", min_size=1, max_size=6))
header_line = st.tuples(keywords, st.lists(tokens, max_size=8)).map(lambda kv: " ".join([kv[0], *kv[1]]))


@FUZZ
@given(lines=st.lists(header_line, max_size=12), body=st.binary(max_size=200))
def test_random_pcd_headers_and_bodies(lines, body):
    outcome(("\n".join(lines) + "\n").encode() + body, ".pcd")


@st.composite
def plausible_pcd(draw):
    """A header that is nearly right (random types, sizes, counts, points, encoding) and a random-ish body."""
    nf = draw(st.integers(1, 4))
    types = draw(st.lists(st.sampled_from("IUF"), min_size=nf, max_size=nf))
    sizes = draw(st.lists(st.sampled_from([1, 2, 4, 8]), min_size=nf, max_size=nf))
    counts = draw(st.lists(st.integers(1, 3), min_size=nf, max_size=nf))
    names = draw(st.permutations(["x", "y", "z", "rgb", "intensity", "_"]))[:nf]
    w, h = draw(st.integers(0, 6)), draw(st.integers(0, 3))
    points = draw(st.one_of(st.just(w * h), st.integers(0, 20)))
    enc = draw(st.sampled_from(["ascii", "binary", "binary_compressed"]))
    head = (f"VERSION 0.7\nFIELDS {' '.join(names)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
            f"COUNT {' '.join(map(str, counts))}\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {points}\nDATA {enc}\n")
    if enc == "ascii":
        vals = st.one_of(st.integers(-300, 300).map(str), st.floats(allow_nan=True).map(repr),
                         st.sampled_from(["nan", "x", "", "1e400"]))
        rows = draw(st.lists(st.lists(vals, max_size=8).map(" ".join), max_size=25))
        body = ("\n".join(rows) + "\n").encode()
    else:
        body = draw(st.binary(max_size=300))
        if enc == "binary_compressed" and draw(st.booleans()):
            import lzf
            import struct

            raw = draw(st.binary(min_size=1, max_size=200))
            packed = lzf.compress(raw, len(raw) + 64)
            body = struct.pack("<II", len(packed), draw(st.sampled_from([len(raw), len(raw) + 1, 0]))) + packed
    return head.encode() + body


@FUZZ
@given(data=plausible_pcd())
def test_plausible_pcd_files(data):
    outcome(data, ".pcd")


@st.composite
def mutated_valid_file(draw, ext):
    """A valid small file in a random encoding, then truncated, with bytes flipped, or with bytes inserted."""
    enc = draw(st.sampled_from(mks.io.ENCODINGS[ext[1:]][:3]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    n = draw(st.integers(0, 6))
    frame = Frame.from_xyz(rng.normal(size=(n, 3)).astype(np.float32),
                           fields={"rgb": rng.integers(0, 256, (n, 3), np.uint8),
                                   "label": rng.integers(0, 5, n).astype(np.uint16)})
    path = _DIR / f"valid_{draw(st.integers(0, 10**9))}{ext}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mks.io.write(frame, path, encoding=enc, force=True)
    data = bytearray(path.read_bytes())
    path.unlink()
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


@FUZZ
@given(data=mutated_valid_file(".pcd"))
def test_mutated_pcd_files(data):
    outcome(data, ".pcd")


@FUZZ
@given(data=mutated_valid_file(".ply"))
def test_mutated_ply_files(data):
    outcome(data, ".ply")


ply_types = st.sampled_from(["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8",
                             "float32", "float64", "int64", "bogus"])


@st.composite
def random_ply(draw):
    fmt = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "weird"]))
    lines = ["ply", f"format {fmt} 1.0"]
    for _ in range(draw(st.integers(0, 3))):
        el = draw(st.sampled_from(["vertex", "face", "edge", "vertex"]))
        lines.append(f"element {el} {draw(st.integers(-1, 6))}")
        for k in range(draw(st.integers(0, 4))):
            if draw(st.booleans()):
                lines.append(f"property {draw(ply_types)} {draw(st.sampled_from(['x', 'y', 'z', 'nx', 'red']))}{k}")
            else:
                lines.append(f"property list {draw(ply_types)} {draw(ply_types)} vertex_indices")
        if draw(st.integers(0, 5)) == 0:
            lines.append(draw(st.sampled_from(["comment mks {\"counts\":{\"x\":2}}", "obj_info a", "junk line"])))
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode()
    if fmt == "ascii":
        vals = st.one_of(st.integers(-3, 300).map(str), st.floats().map(repr), st.sampled_from(["nan", "q", ""]))
        body = ("\n".join(draw(st.lists(st.lists(vals, max_size=6).map(" ".join), max_size=10))) + "\n").encode()
    else:
        body = draw(st.binary(max_size=200))
    return head + body


@FUZZ
@given(data=random_ply())
def test_random_ply_headers_and_bodies(data):
    outcome(data, ".ply")


@FUZZ
@given(data=st.binary(max_size=300), ext=st.sampled_from([".pcd", ".ply", ".npz", ".csv", ".tsv"]))
def test_random_bytes_in_every_format(data, ext):
    outcome(data, ext)
