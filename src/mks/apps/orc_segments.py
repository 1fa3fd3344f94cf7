"""The ORC demo's segmentation errors against the simulator's per-point labels: objects cut into several segments
(over-segmentation) and segments holding several objects (under-segmentation), per object class."""
from __future__ import annotations

import numpy as np

__all__ = ["segmentation_errors"]


def segmentation_errors(segment: np.ndarray, truth: np.ndarray, names, classes, *, min_fraction: float = 0.1,
                        min_points: int = 30, ignore=("ground", "table", "wall", "door")) -> list[dict]:
    """One entry per true object seen in a segment, with the segments it falls into and what they hold.

    A segment *holds* an object when at least ``min_points`` of its points, and at least ``min_fraction`` of the
    object's segmented points (for over-segmentation) or of the segment's points (for under-segmentation), are
    the object's.

    Parameters
    ----------
    segment : ndarray, shape (N,), int
        Segment of each point, -1 for none.
    truth : ndarray, shape (N,), int
        The simulator's object index of each point, -1 for none.
    names, classes : sequence of str
        Name and class of each scene object, by index.
    min_fraction : float
    min_points : int
    ignore : collection of str
        Classes that are surfaces, not objects (their leftovers in segments are not counted as objects).

    Returns
    -------
    list of dict
        ``object``, ``class``, ``segments`` (how many segments hold it: more than one is over-segmentation) and
        ``merged`` (how many of those segments hold another object too: under-segmentation).
    """
    seg = np.asarray(segment)
    obj = np.asarray(truth)
    counted = np.array([c not in ignore for c in classes], dtype=bool)
    holders = {}
    for sid in np.unique(seg[seg >= 0]):
        g = obj[seg == sid]
        g = g[g >= 0]
        ids, cnt = np.unique(g, return_counts=True)
        holders[int(sid)] = {int(i) for i, c in zip(ids, cnt)
                             if counted[i] and c >= min_points and c >= min_fraction * (seg == sid).sum()}
    out = []
    for o in np.unique(obj[(obj >= 0) & (seg >= 0)]):
        if not counted[o]:
            continue
        rows = (obj == o) & (seg >= 0)
        ids, cnt = np.unique(seg[rows], return_counts=True)
        held = [int(i) for i, c in zip(ids, cnt) if c >= min_points and c >= min_fraction * rows.sum()]
        out.append({"object": names[o], "class": classes[o], "segments": len(held),
                    "merged": sum(len(holders[i] - {int(o)}) > 0 for i in held)})
    return out
