"""Compiled passes over a payload's point records: a copy that also tells whether every word may be finite.

A float32 is finite unless its exponent bits are all set (``w & 0x7F800000 == 0x7F800000``), and a float64 unless
the same bits of its high word are. The largest ``w & 0x7F800000`` over a block of 32-bit words is below the mask
exactly when no word has those bits all set: then every float in the block is finite. When some word has them
(a NaN or inf, or an integer whose bits happen to look like one) the caller checks the coordinates themselves.

Numba is imported here, on the first payload encoded, so that importing :mod:`mks.net` stays cheap.
"""
from __future__ import annotations

import numba
import numpy as np

#: The exponent bits of a float32 (and of the high word of a float64).
EXPONENT = np.uint32(0x7F800000)


@numba.njit(cache=True, nogil=True)
def copy_words(dst: np.ndarray, src: np.ndarray) -> np.uint32:
    """Copy ``src`` into ``dst`` (both 1-D uint32, same size) and return the largest ``word & EXPONENT``."""
    m = np.uint32(0x7F800000)
    top = np.uint32(0)
    for i in range(src.shape[0]):
        v = src[i]
        dst[i] = v
        top = max(top, v & m)
    return top


@numba.njit(cache=True, nogil=True)
def top_exponent(words: np.ndarray) -> np.uint32:
    """The largest ``word & EXPONENT`` of a 1-D uint32 array (0 for an empty one)."""
    m = np.uint32(0x7F800000)
    top = np.uint32(0)
    for i in range(words.shape[0]):
        top = max(top, words[i] & m)
    return top
