"""Hostile files for the hardening and fuzz tests: each builder writes a small crafted file and returns its path.

Also :func:`run_capped`, which runs Python code or the mks CLI in a subprocess under an address-space limit and
a timeout, so that a memory bomb fails the test cleanly instead of exhausting the machine.
"""
from __future__ import annotations

import io
import json
import os
import resource
import struct
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# Python with numpy, scipy and sklearn imported peaks near 0.6 GB of address space; the cap leaves about 1 GB
# for the work itself, far below any of the multi-GB allocations the crafted files used to cause.
CAP_BYTES = int(1.6 * 2**30)


def peak_mb(fn) -> float:
    """Peak Python-traced memory (MiB) while ``fn()`` runs."""
    tracemalloc.start()
    try:
        fn()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak / 2**20


def run_capped(args: list[str], *, cap: int = CAP_BYTES, timeout: float = 60.0, cwd=None) -> subprocess.CompletedProcess:
    """Run ``python ARGS`` under RLIMIT_AS = ``cap`` and a timeout; returns the completed process."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1", PYTHONPATH=str(ROOT / "src"))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          preexec_fn=limit, env=env, cwd=cwd)


def run_cli(argv: list[str], **kw) -> subprocess.CompletedProcess:
    """``mks ARGV`` in a capped subprocess."""
    return run_capped(["-m", "mks", *argv], **kw)


def one_line_error(proc: subprocess.CompletedProcess, *names: str) -> str:
    """Assert the process failed with exit 2 and exactly one stderr line naming each of ``names``."""
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-2000:])
    lines = err.splitlines()
    assert len(lines) == 1, err[-2000:]
    assert lines[0].startswith("mks: error: "), lines[0]
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# ------------------------------------------------------------------------------------------------ PCD
def pcd_header(fields="x y z", size="4 4 4", type_="F F F", count="1 1 1", width=1, height=1, points=None,
               data="ascii", extra: str = "") -> bytes:
    pts = width * height if points is None else points
    return (f"VERSION .7\n{extra}FIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\nWIDTH {width}\n"
            f"HEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {pts}\nDATA {data}\n").encode()


# ------------------------------------------------------------------------------------------------ NPZ
def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
    return buf.getvalue()


def npy_header_only(shape: tuple, dtype="<f4") -> bytes:
    """A .npy header declaring ``shape`` with no data behind it."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def mks_head(n: int, names=("x", "y", "z"), **over) -> dict:
    from mks.schema import STANDARD_FIELDS

    head = {"format": "mks-frame", "version": 1, "fields": list(names),
            "schema": [STANDARD_FIELDS[c].replace(dtype="float32").to_dict() for c in names],
            "shape": None, "frame_id": "", "stamp": 0.0, "T_frame_sensor": np.eye(4).tolist(), "meta": {},
            "meta_arrays": [], "n": n}
    head.update(over)
    return head


def write_npz_members(path: Path, members: dict[str, bytes], *, compress=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", compression=compress) as zf:
        for name, data in members.items():
            zf.writestr(name + ".npy", data)
    return path


def npz_frame(path: Path, n: int = 4, *, head: dict | None = None, arrays: dict | None = None) -> Path:
    """A valid mks NPZ of ``n`` points, with header entries and member arrays replaced as given."""
    rng = np.random.default_rng(0)
    members = {f"field_{i}": npy_bytes(rng.normal(size=n).astype(np.float32)) for i in range(3)}
    h = mks_head(n) if head is None else head
    members["__mks__"] = npy_bytes(np.array(json.dumps(h)))
    for k, v in (arrays or {}).items():
        members[k] = v if isinstance(v, bytes) else npy_bytes(v)
    return write_npz_members(path, members)


def npz_bomb(path: Path, n_bytes: int, *, n_header: int = 4) -> Path:
    """A deflated member of ``n_bytes`` zeros (about n_bytes / 1000 on disk) in an archive whose header says
    ``n_header`` rows."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        zf.writestr("__mks__.npy", npy_bytes(np.array(json.dumps(mks_head(n_header, names=("x",))))))
        with zf.open("field_0.npy", "w", force_zip64=True) as fh:
            fh.write(npy_header_only((n_bytes,), "|u1"))
            chunk = bytes(1 << 22)
            left = n_bytes
            while left:
                k = min(left, len(chunk))
                fh.write(chunk[:k])
                left -= k
    return path


def flip_deflate_bit(path: Path, member: str, *, at: int | None = 10) -> Path:
    """Flip one bit in byte ``at`` (None: the middle byte) of the compressed data of ``member``.

    Near the start of the stream the flip breaks the deflate coding itself (``zlib.error``: an invalid code);
    a flip late in the stream often decodes to wrong bytes that only the zip CRC catches (``BadZipFile``)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    # The local header: 30 bytes + name + extra, then the compressed data.
    name_len, extra_len = struct.unpack_from("<HH", data, info.header_offset + 26)
    start = info.header_offset + 30 + name_len + extra_len
    data[start + (info.compress_size // 2 if at is None else at)] ^= 0x10
    path.write_bytes(bytes(data))
    return path


# ------------------------------------------------------------------------------------------------ PPF
def ppf_model_file(path: Path, **edits) -> Path:
    """A small valid PPF model file (trained on a box), with header fields or arrays replaced by ``edits``."""
    from mks.models.ppf.model import ModelSettings, PPFModel

    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.05, 0.05, (400, 3))
    axis = np.argmax(np.abs(pts), axis=1)
    pts[np.arange(len(pts)), axis] = np.sign(pts[np.arange(len(pts)), axis]) * 0.05
    normals = np.zeros_like(pts)
    normals[np.arange(len(pts)), axis] = np.sign(pts[np.arange(len(pts)), axis])
    model = PPFModel.from_points(pts, normals, settings=ModelSettings(sampling_step=0.1, angle_bins=12))
    tmp = path.with_name(path.stem + "_valid.npz")
    model.save(tmp)
    with np.load(tmp) as z:
        arrays = {k: z[k] for k in z.files}
    tmp.unlink()
    header = json.loads(str(arrays["header"]))
    for k, v in edits.items():
        if k in header:
            header[k] = v
        else:
            arrays[k] = v
    arrays["header"] = np.array(json.dumps(header))
    np.savez(path, **arrays)
    return path
