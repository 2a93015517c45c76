"""Normals that are not unit length as a direction and a length (format 1.2).

The direction is the octahedral lattice of ``stages.octahedral`` (an angle bound); the
length L gets a step s of its own (an absolute bound): k = 0 for L = 0, else
floor(L / s) + 1, decoded as (k - 1/2) s. So a zero normal decodes to exactly zero, every
other one to a non-zero vector (its direction kept), and |L' - L| <= s / 2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError
from stages.octahedral import _DTYPES, UNIT_SLACK, OctahedralQuantizer, check_bits_and_dtype, per_frame


def lengths(vectors: np.ndarray) -> np.ndarray:
    v = np.asarray(vectors, np.float64)
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def length_error(original: np.ndarray, decoded: np.ndarray) -> float:
    """Largest |L' - L| of two (V, 3) frames; a pair of unit lengths (within ``UNIT_SLACK``
    of 1, as the plain octahedral coding keeps them) counts 0, as does a pair of identical
    rows (NaN where NaN: values stored exactly)."""
    a, b = lengths(original), lengths(decoded)
    unit = (np.abs(a - 1.0) <= UNIT_SLACK) & (np.abs(b - 1.0) <= UNIT_SLACK)
    x, y = np.asarray(original), np.asarray(decoded)
    same = ((x == y) | (np.isnan(x) & np.isnan(y))).all(axis=-1)
    with np.errstate(invalid="ignore"):   # inf - inf: NaN, counted as infinite below
        error = np.where(unit | same, 0.0, np.abs(a - b))
    return float(np.nan_to_num(error, nan=math.inf).max()) if error.size else 0.0


@register
@dataclass(frozen=True)
class OctahedralLengthQuantizer(Codec):
    """(..., 3) vectors of any length <-> (..., 3) int64: the octahedral direction (2) and
    the length's lattice index (1); decoded as ``dtype``."""
    codec_id = "animz.quantize.octahedral-length"
    bits: int = 12
    length_step: float = 1e-3
    dtype: str = "float32"

    def __post_init__(self):
        check_bits_and_dtype(self.bits, self.dtype)
        step = self.length_step
        if isinstance(step, bool) or not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
            raise ValueError(f"length_step must be a positive finite number, got {step!r}")
        object.__setattr__(self, "length_step", float(step))

    @property
    def _directions(self) -> OctahedralQuantizer:
        return OctahedralQuantizer(self.bits, self.dtype)

    def encoded_shape(self, shape):
        if len(shape) != 3 or shape[2] != 3:
            raise FormatError(f"octahedral-length coding maps (N, V, 3) vectors, not {list(shape)}")
        return tuple(shape)

    def encode(self, vectors: np.ndarray, ctx=None) -> np.ndarray:
        return per_frame(self._encode, vectors, vectors.shape, np.int64)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        return per_frame(self._decode, lattice, lattice.shape, _DTYPES[self.dtype])

    def _encode(self, vectors: np.ndarray) -> np.ndarray:
        length = lengths(vectors)
        k = np.where(length > 0, np.floor(length / self.length_step) + 1.0, 0.0)
        return np.concatenate([self._directions._encode(vectors), k[..., None].astype(np.int64)], axis=-1)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        lattice = np.asarray(lattice, np.int64)
        k = lattice[..., 2]
        if k.size and k.min() < 0:
            raise ValueError("octahedral-length lattice holds a negative length")
        with np.errstate(over="ignore", invalid="ignore"):   # past the range: refused below, no warning
            length = np.where(k > 0, (k - 0.5) * self.length_step, 0.0)
            v = np.where((k > 0)[..., None], self._directions.directions(lattice[..., :2]) * length[..., None], 0.0)
            out = v.astype(_DTYPES[self.dtype])
        if not np.isfinite(out).all():
            raise ValueError(f"octahedral-length value outside the {self.dtype} range")
        return out
