"""The global model description: a hash table from quantized point pair features to model pairs.

The table is a CSR layout over the sorted keys that occur (no Python containers). ``keys`` lists the used keys in
increasing order; the pairs of ``keys[s]`` are entries ``offsets[s] <= i < offsets[s + 1]``, each stored as the
index of the pair's reference point and the planar angle ``phi_m`` of its second point
(:func:`mks.models.ppf.feature.planar_angles`). A dense ``slots`` array (key -> position in ``keys``, -1 if unused)
makes a scene lookup one index, and keeps the per-key arrays small enough to stay in cache while voting.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError, InputError
from mks.models.ppf.feature import local_frames
from mks.models.ppf.kernels import model_pair_keys


@dataclasses.dataclass(frozen=True)
class PairTable:
    """Model pairs grouped by quantized feature.

    Attributes
    ----------
    keys : ndarray of int64, shape (K,)
        The keys that occur, increasing.
    offsets : ndarray of int64, shape (K + 1,)
        CSR row pointer: the pairs of ``keys[s]`` are ``offsets[s]:offsets[s + 1]``.
    reference : ndarray of int32, shape (n_entries,)
        Model reference point of each pair.
    phi : ndarray of float32, shape (n_entries,)
        Planar angle of the pair's second point in the reference's local frame, radians in (-pi, pi].
    distance_step : float
        Width of a distance bin, metres.
    distance_bins, angle_bins : int
        Quantization of the feature; keys lie in ``[0, distance_bins * angle_bins**3)``.
    """

    keys: np.ndarray
    offsets: np.ndarray
    reference: np.ndarray
    phi: np.ndarray
    distance_step: float
    distance_bins: int
    angle_bins: int
    slots: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        n_keys = _n_keys(self.distance_bins, self.angle_bins)
        keys = np.asarray(self.keys, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=np.int64)
        if offsets.shape != (len(keys) + 1,) or (len(offsets) and offsets[0] != 0) or np.any(np.diff(offsets) <= 0):
            raise InputError("model table offsets must start at 0 and increase, one more than the keys")
        if len(keys) and (keys[0] < 0 or keys[-1] >= n_keys or np.any(np.diff(keys) <= 0)):
            raise InputError("model table keys must increase within the key range")
        if offsets[-1] != len(self.reference) or len(self.reference) != len(self.phi):
            raise InputError("model table offsets do not match the number of stored pairs")
        slots = np.full(n_keys, -1, dtype=np.int32)
        slots[keys] = np.arange(len(keys), dtype=np.int32)
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "reference", np.asarray(self.reference, dtype=np.int32))
        object.__setattr__(self, "phi", np.asarray(self.phi, dtype=np.float32))
        object.__setattr__(self, "slots", slots)

    @property
    def n_keys(self) -> int:
        """Number of possible keys."""
        return len(self.slots)

    @property
    def n_entries(self) -> int:
        return len(self.reference)

    def lookup(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference indices and planar angles of the model pairs stored under one key."""
        s = self.slots[key] if 0 <= key < self.n_keys else -1
        if s < 0:
            return self.reference[:0], self.phi[:0]
        lo, hi = self.offsets[s], self.offsets[s + 1]
        return self.reference[lo:hi], self.phi[lo:hi]

    def with_distance_step(self, distance_step: float) -> "PairTable":
        """The same table for a model in other units."""
        return PairTable(self.keys, self.offsets, self.reference, self.phi, float(distance_step),
                         self.distance_bins, self.angle_bins)


def _n_keys(distance_bins: int, angle_bins: int) -> int:
    n = int(distance_bins) * int(angle_bins) ** 3
    if n > 1 << 31:
        raise ConfigError(f"angle_bins={angle_bins} with {distance_bins} distance bins makes {n} feature keys; "
                          "use fewer bins")
    return n


def build_pair_table(points: np.ndarray, normals: np.ndarray, *, distance_step: float, distance_bins: int,
                     angle_bins: int, min_normal_angle: float = 0.0, max_bin_pairs: int | None = None) -> PairTable:
    """Hash every ordered pair of model points by its quantized feature.

    Parameters
    ----------
    points, normals : ndarray, shape (M, 3)
        Subsampled model points (metres) and unit normals.
    distance_step : float
        Distance bin width, metres.
    distance_bins, angle_bins : int
        Number of distance bins (longer pairs are dropped) and of angle bins over ``[0, pi]``.
    min_normal_angle : float
        Pairs whose normals are closer than this (radians) are not stored: pairs on one plane are frequent and
        say little, and the scene drops the same pairs before voting.
    max_bin_pairs : int, optional
        Keep at most this many pairs per key, evenly spread over the bin (and so over reference points). On
        exactly planar CAD faces one key can hold thousands of pairs; each scene pair that hits it would spread
        that many nearly uninformative votes, and voting time would follow.
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if len(p) < 2:
        raise InputError(f"a model needs at least 2 subsampled points, got {len(p)}")
    _n_keys(distance_bins, angle_bins)
    key, ref, phi = model_pair_keys(p, n, local_frames(n), float(distance_step), int(distance_bins),
                                    int(angle_bins), float(min_normal_angle))
    if len(key) == 0:
        raise InputError("the model has no point pair with distinct normals: it is flat or too small")
    order = np.argsort(key, kind="stable")
    key, ref, phi = key[order], ref[order], phi[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[first, len(key)])
    if max_bin_pairs is not None and counts.max() > max_bin_pairs:
        keep = np.ones(len(key), dtype=bool)
        for s in np.flatnonzero(counts > max_bin_pairs):
            c = counts[s]
            keep[first[s]:first[s] + c] = False
            keep[first[s] + (np.arange(max_bin_pairs) * c) // max_bin_pairs] = True
        key, ref, phi = key[keep], ref[keep], phi[keep]
        first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    offsets = np.r_[first, len(key)].astype(np.int64)
    return PairTable(key[first], offsets, ref, phi, float(distance_step), int(distance_bins), int(angle_bins))
