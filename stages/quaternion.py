"""Unit quaternions <-> 4 integers ("smallest three", meshoptimizer's ``meshopt_encodeFilterQuat``),
with an angular error bound on the rotation.

q and -q are the same rotation, so the sign is chosen to make the largest component positive;
that component is dropped (it is sqrt(1 - the others' squares)) and the other three, each
within [-1/sqrt(2), 1/sqrt(2)], are rounded to ``bits``-bit integers. The fourth integer is
the index of the dropped component. Arrays are in USD's memory order (i, j, k, real).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError
from stages.octahedral import _DTYPES, check_bits_and_dtype, fewest_bits, per_frame

_RANGE = 1.0 / math.sqrt(2.0)


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in radians of the rotations taking the (normalised) quaternions ``a`` to ``b``."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    dot = np.abs(np.einsum("ij,ij->i", a, b))
    diff = np.minimum(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))
    # 4 asin(|a -+ b| / 2) is exact where acos(|dot|) loses half the digits (small angles)
    return np.where(dot < 0.9, 2.0 * np.arccos(np.minimum(dot, 1.0)), 4.0 * np.arcsin(np.minimum(diff / 2.0, 1.0)))


def bits_for_rotation(angle_rad: float) -> int:
    """Fewest bits per component within ``angle_rad``: three components each off by half a
    step (step = (1/sqrt 2) / (2^(b-1)-1)) move the unit quaternion by at most sqrt(3)/2 steps
    before the dropped one is rebuilt, which at most doubles it; the rotation angle is twice
    the quaternion's angle: budget 4 steps."""
    return fewest_bits(4.0 * _RANGE, angle_rad)


@register
@dataclass(frozen=True)
class QuaternionQuantizer(Codec):
    """(..., 4) unit quaternions <-> (..., 4) int64: three rounded components, then the index."""
    codec_id = "animz.quantize.quaternion"
    bits: int = 12
    dtype: str = "float32"

    def __post_init__(self):
        check_bits_and_dtype(self.bits, self.dtype)

    @property
    def scale(self) -> float:
        return ((1 << (self.bits - 1)) - 1) / _RANGE

    def encoded_shape(self, shape):
        if len(shape) != 3 or shape[2] != 4:
            raise FormatError(f"quaternion coding maps (N, V, 4) quaternions, not {list(shape)}")
        return tuple(shape)

    def encode(self, quats: np.ndarray, ctx=None) -> np.ndarray:
        return per_frame(self._encode, quats, quats.shape, np.int64)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        return per_frame(self._decode, lattice, lattice.shape, _DTYPES[self.dtype])

    def _encode(self, quats: np.ndarray) -> np.ndarray:
        q = np.asarray(quats, np.float64)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        largest = np.argmax(np.abs(q), axis=-1)
        sign = np.where(np.take_along_axis(q, largest[..., None], -1) < 0, -1.0, 1.0)
        keep = _others(largest)
        rest = np.take_along_axis(q * sign, keep, -1)
        lattice = np.rint(np.clip(rest, -_RANGE, _RANGE) * self.scale).astype(np.int64)
        return np.concatenate([lattice, largest[..., None].astype(np.int64)], axis=-1)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        lattice = np.asarray(lattice, np.int64)
        largest = lattice[..., 3]
        if largest.size and (largest.min() < 0 or largest.max() > 3):
            raise ValueError("quaternion lattice names a component outside 0..3")
        rest = lattice[..., :3] / self.scale
        if rest.size and np.abs(rest).max() > _RANGE * (1 + 1e-12):
            raise ValueError("quaternion lattice value outside its range")
        w = np.sqrt(np.maximum(0.0, 1.0 - np.square(rest).sum(axis=-1)))
        q = np.empty(lattice.shape[:-1] + (4,), np.float64)
        np.put_along_axis(q, _others(largest), rest, -1)
        np.put_along_axis(q, largest[..., None], w[..., None], -1)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        return q.astype(_DTYPES[self.dtype])


def _others(largest: np.ndarray) -> np.ndarray:
    """Indices of the three components kept, in increasing order, for each dropped index."""
    table = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.int64)
    return table[largest]
