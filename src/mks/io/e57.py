"""E57 scans (ASTM E2807) through pye57: read only.

Every scan of the file is read, with its points moved into the file's common frame by the scan's pose, and the
scans are stacked in file order. Fields: ``x y z`` (float64), ``intensity`` and ``rgb`` when the scans have
them, and ``scan`` (the scan's index) when there are several. A single scan's pose becomes ``T_frame_sensor``.
"""
from __future__ import annotations

import os

import numpy as np

from mks.errors import FormatError
from mks.frame import Frame
from mks.io._common import check_input_path


def read_e57(path: str | os.PathLike) -> Frame:
    """Read every scan of an ``.e57`` file into one unorganized frame.

    Raises
    ------
    FormatError
        For a file that is not E57 or is damaged.
    """
    p = check_input_path(path)
    import pye57

    try:
        e57 = pye57.E57(str(p))
    except Exception as exc:  # libE57's exceptions carry a code and a multi-line context
        raise FormatError(p, f"not a readable E57 file: {_one_line(exc)}") from None
    try:
        parts, poses, names = [], [], []
        for i in range(e57.scan_count):
            header = e57.get_header(i)
            fields = set(header.point_fields)
            data = e57.read_scan(i, intensity="intensity" in fields,
                                 colors={"colorRed", "colorGreen", "colorBlue"} <= fields,
                                 ignore_missing_fields=True)
            parts.append(data)
            T = np.eye(4)
            T[:3, :3] = header.rotation_matrix
            T[:3, 3] = header.translation
            poses.append(T)
            names.append(str(header["name"].value()) if _has(header, "name") else "")
    except Exception as exc:
        raise FormatError(p, f"damaged E57 file: {_one_line(exc)}") from None
    finally:
        e57.close()
    if not parts:
        return Frame.from_numpy(np.zeros((0, 3)), meta={"format": "e57", "encoding": "binary", "scans": 0})
    xyz = np.concatenate([np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]]) for d in parts])
    fields: dict[str, np.ndarray] = {}
    if all("intensity" in d for d in parts):
        fields["intensity"] = np.concatenate([d["intensity"] for d in parts]).astype(np.float32)
    if all("colorRed" in d for d in parts):
        fields["rgb"] = np.concatenate([np.column_stack([d["colorRed"], d["colorGreen"], d["colorBlue"]])
                                        for d in parts]).astype(np.uint8)
    if len(parts) > 1:
        fields["scan"] = np.concatenate([np.full(len(d["cartesianX"]), i, np.int32) for i, d in enumerate(parts)])
    meta = {"format": "e57", "encoding": "binary", "scans": len(parts), "scan_names": names}
    return Frame.from_numpy(xyz, **fields, T_frame_sensor=poses[0] if len(parts) == 1 else None, meta=meta)


def _has(header, key: str) -> bool:
    try:
        header[key]
        return True
    except Exception:
        return False


def _one_line(exc: BaseException) -> str:
    # libE57 appends "**** Got an e57 exception" and a debug context to the reason: keep the reason.
    text = " ".join(str(exc).split("****")[0].split()) or type(exc).__name__
    return text[:200]
