"""Voxel keys and their numbering through an open-addressing hash table (numba), for the voxel filter.

A voxel ``floor((p - origin) / size)`` is packed into one int64 key, 21 bits per axis offset by 2**20; points
whose voxel lies outside that range get key -1. The hash table uses Fibonacci hashing (the top bits of
``key * 2**64 / phi``) and linear probing; its size is a power of two at least twice the number of keys.
"""
from __future__ import annotations

import numba
import numpy as np

OFFSET = 2 ** 20
_GOLDEN = -7046029254386353131  # 2**64 / phi as a wrapping int64


@numba.njit(cache=True)
def voxel_key(p, origin, size):  # pragma: no cover - compiled
    """Packed int64 key of each point's voxel, shape (N,); -1 outside the packable range or for NaN."""
    key = np.empty(len(p), dtype=np.int64)
    for i in range(len(p)):
        k = 0
        for c in range(3):
            cell = np.floor((p[i, c] - origin[c]) / size)
            if not (-OFFSET <= cell < OFFSET):  # also false for NaN
                k = -1
                break
            k = (k << 21) | (np.int64(cell) + OFFSET)
        key[i] = k
    return key


@numba.njit(cache=True)
def _slot(k, shift, mask):  # pragma: no cover - compiled
    return ((k * _GOLDEN) >> shift) & mask


@numba.njit(cache=True)
def group_keys(key):  # pragma: no cover - compiled
    """Number distinct keys in order of first appearance: ``(inverse (N,), number of groups)``, O(N)."""
    n = len(key)
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    shift = 64 - bits
    slots_key = np.empty(mask + 1, dtype=np.int64)
    slots_id = np.full(mask + 1, -1, dtype=np.int64)
    inv = np.empty(n, dtype=np.int64)
    nxt = 0
    for i in range(n):
        k = key[i]
        if i > 0 and k == key[i - 1]:  # scans are spatially coherent: runs of one voxel skip the table
            inv[i] = inv[i - 1]
            continue
        h = _slot(k, shift, mask)
        while True:
            if slots_id[h] < 0:
                slots_key[h] = k
                slots_id[h] = nxt
                inv[i] = nxt
                nxt += 1
                break
            if slots_key[h] == k:
                inv[i] = slots_id[h]
                break
            h = (h + 1) & mask
    return inv, nxt
