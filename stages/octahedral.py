"""Unit vectors <-> a 2D integer lattice by the octahedral map (Draco's octahedral transform,
meshoptimizer's ``meshopt_encodeFilterOct``), with an angular error bound.

A unit vector n is projected onto the octahedron |x|+|y|+|z| = 1; the lower half (z < 0) is
folded over the upper one, so the whole sphere fills the square [-1, 1]^2, which is rounded
to ``bits``-bit signed integers per axis. ``bits_for_angle`` picks the fewest bits whose
worst-case angular error is within a bound; encoders still measure every chunk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError

MAX_BITS = 24
ANGLE_PER_STEP = 2.2
_DTYPES = {"float16": np.float16, "float32": np.float32, "float64": np.float64}
UNIT_SLACK = 1e-3  # |length - 1| beyond this: not a unit vector (the caller codes it generically)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in radians between the rows of ``a`` and ``b`` (stable near 0 and pi)."""
    a = np.asarray(a, np.float64).reshape(-1, a.shape[-1])
    b = np.asarray(b, np.float64).reshape(-1, b.shape[-1])
    (a0, a1, a2), (b0, b1, b2) = a.T, b.T  # np.cross's products, without its copies (2x faster)
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), np.einsum("ij,ij->i", a, b))


def is_unit(values: np.ndarray, block: int = 1 << 16) -> bool:
    """Every row finite with length within ``UNIT_SLACK`` of 1 (in blocks: float64 temporaries
    of a block only)."""
    rows = np.asarray(values).reshape(-1, values.shape[-1])
    for start in range(0, rows.shape[0], block):
        v = rows[start:start + block].astype(np.float64)
        length = np.sqrt(np.einsum("ij,ij->i", v, v))
        if not (np.abs(length - 1.0) <= UNIT_SLACK).all():  # NaN fails too
            return False
    return True


def per_frame(fn, values: np.ndarray, shape: tuple, dtype) -> np.ndarray:
    """``fn`` over the leading axis one frame at a time (its float64 temporaries stay one
    frame big), into a new array of ``shape``."""
    out = np.empty(shape, dtype)
    if values.ndim < 3:
        out[...] = fn(values)
    else:
        for f in range(values.shape[0]):
            out[f] = fn(values[f])
    return out


def _sign(x: np.ndarray) -> np.ndarray:
    return np.where(x < 0, -1.0, 1.0)  # sign(0) = +1: the fold is well defined on the axes


def bits_for_angle(angle_rad: float) -> int:
    """Fewest bits per axis whose octahedral rounding stays within ``angle_rad``.

    Rounding moves a point of the square by at most half a step per axis; the worst angle
    measured is 2.10 steps (step = 1/(2^(b-1)-1), approaching 3/sqrt(2) = 2.12 at the folds'
    corners), so 2.2 steps is the budget; the encoder measures every chunk on top.
    """
    return fewest_bits(ANGLE_PER_STEP, angle_rad)


def fewest_bits(error_per_step: float, angle_rad: float) -> int:
    """The fewest bits b whose error (``error_per_step`` / (2^(b-1) - 1) radians) is within
    ``angle_rad`` (MAX_BITS if none is)."""
    if not (math.isfinite(angle_rad) and angle_rad > 0):
        raise ValueError(f"angle bound must be positive, got {angle_rad!r}")
    for bits in range(2, MAX_BITS + 1):
        if error_per_step / ((1 << (bits - 1)) - 1) <= angle_rad:
            return bits
    return MAX_BITS


def check_bits_and_dtype(bits, dtype) -> None:
    """The config rule shared by the angle quantisers."""
    if not (isinstance(bits, int) and 2 <= bits <= MAX_BITS):
        raise ValueError(f"bits must be 2..{MAX_BITS}, got {bits!r}")
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")


@register
@dataclass(frozen=True)
class OctahedralQuantizer(Codec):
    """(..., 3) unit vectors <-> (..., 2) int64 lattice; decoded as ``dtype``, renormalised."""
    codec_id = "animz.quantize.octahedral"
    bits: int = 12
    dtype: str = "float32"

    def __post_init__(self):
        check_bits_and_dtype(self.bits, self.dtype)

    @property
    def scale(self) -> int:
        return (1 << (self.bits - 1)) - 1

    def encoded_shape(self, shape):
        if len(shape) != 3 or shape[2] != 3:
            raise FormatError(f"octahedral coding maps (N, V, 3) unit vectors, not {list(shape)}")
        return tuple(shape[:2]) + (2,)

    def encode(self, vectors: np.ndarray, ctx=None) -> np.ndarray:
        return per_frame(self._encode, vectors, vectors.shape[:-1] + (2,), np.int64)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        return per_frame(self._decode, lattice, lattice.shape[:-1] + (3,), _DTYPES[self.dtype])

    def _encode(self, vectors: np.ndarray) -> np.ndarray:
        v = np.asarray(vectors, np.float64)
        norm1 = np.abs(v).sum(axis=-1, keepdims=True)
        p = v[..., :2] / np.where(norm1 > 0, norm1, 1.0)
        folded = (1.0 - np.abs(p[..., ::-1])) * _sign(p)
        p = np.where(v[..., 2:3] < 0, folded, p)
        return np.rint(np.clip(p, -1.0, 1.0) * self.scale).astype(np.int64)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        return self.directions(lattice).astype(_DTYPES[self.dtype])

    def directions(self, lattice: np.ndarray) -> np.ndarray:
        """Unit float64 vectors of a (..., 2) lattice."""
        p = np.asarray(lattice, np.float64) / self.scale
        if p.size and np.abs(p).max() > 1.0:
            raise ValueError("octahedral lattice value outside the square")
        z = 1.0 - np.abs(p[..., 0]) - np.abs(p[..., 1])
        folded = (1.0 - np.abs(p[..., ::-1])) * _sign(p)
        xy = np.where((z < 0)[..., None], folded, p)
        v = np.concatenate([xy, z[..., None]], axis=-1)
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        return v
