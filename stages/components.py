"""Quantisers of generic numeric arrays (colours, widths, primvars, integer ids), any number of
components per element, each decoded back to the attribute's own dtype.

``ComponentQuantizer`` rounds every component onto a lattice of its own step (an absolute
per-component bound); ``FloatBitsQuantizer`` maps float16/float64 bit patterns to ordered
integers (lossless, as ``Float32BitsQuantizer`` does for float32); ``IntegerQuantizer`` keeps
integers (and booleans) as they are.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError, ToleranceError
from stages.octahedral import per_frame

FLOAT_DTYPES = ("float16", "float32", "float64")
INT_DTYPES = ("bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64")
_EPS64 = np.finfo(np.float64).eps


def step_for_absolute(bound: float, max_abs: float, dtype: str) -> float:
    """Largest step whose decoded ``dtype`` values are within ``bound`` of the originals per
    component: rounding (step/2), float64 rounding of k*step and half an output ulp."""
    if not (math.isfinite(bound) and bound > 0):
        raise ToleranceError(f"bound must be a positive finite number, got {bound!r}")
    reach = float(max_abs) + 2.0 * bound
    if not reach < float(np.finfo(dtype).max):   # decoded values could round past the type's range
        raise ToleranceError(f"bound {bound:g} at magnitude {max_abs:g} reaches past the {dtype} range")
    ulp = float(np.spacing(np.array(reach, dtype=dtype)).astype(np.float64))
    step = 2.0 * (bound - 0.5 * ulp - 8.0 * _EPS64 * reach) * (1.0 - 1e-9)
    if step <= 0 or reach / step > 2.0**40:
        raise ToleranceError(f"bound {bound:g} is below {dtype} resolution at magnitude {max_abs:g}")
    return step


def lattice_shape(shape) -> tuple:
    """(N, V) scalar values -> (N, V, 1) lattice; (N, V, C) values keep their shape."""
    if len(shape) == 2:
        return tuple(shape) + (1,)
    if len(shape) == 3 and shape[2] >= 1:
        return tuple(shape)
    raise FormatError(f"attribute values are (N, V) or (N, V, C) arrays, not {list(shape)}")


class ValueQuantizer(Codec):
    """An array->array codec from attribute values ((N, V) or (N, V, C)) to an (N, V, W)
    lattice, decoded back to the values' shape (``shape``'s trailing axes; the leading one
    is as many frames as the lattice holds)."""

    def encoded_shape(self, shape):
        return lattice_shape(shape)

    def encode(self, values: np.ndarray, ctx=None) -> np.ndarray:
        values = np.asarray(values)
        return self._encode(values).reshape(lattice_shape(values.shape) if values.ndim >= 2 else values.shape)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        lattice = np.asarray(lattice)
        out = per_frame(self._decode, lattice, lattice.shape, np.dtype(self.dtype))
        if shape is not None and len(shape) == 2:
            out = out.reshape(out.shape[:2])
        return out


@register
@dataclass(frozen=True)
class ComponentQuantizer(ValueQuantizer):
    codec_id = "animz.quantize.components"
    steps: tuple = (1.0,)
    dtype: str = "float32"

    def __post_init__(self):
        object.__setattr__(self, "steps", tuple(float(s) if isinstance(s, (int, float)) else s for s in self.steps))
        if not self.steps or not all(isinstance(s, (int, float)) and math.isfinite(s) and s > 0 for s in self.steps):
            raise ValueError(f"steps must be positive finite numbers, got {self.steps!r}")
        if self.dtype not in FLOAT_DTYPES:
            raise ValueError(f"dtype must be one of {FLOAT_DTYPES}, got {self.dtype!r}")

    def get_config(self):
        return {"id": self.codec_id, "steps": list(self.steps), "dtype": self.dtype}

    def encoded_shape(self, shape):
        lattice = lattice_shape(shape)
        if lattice[2] != len(self.steps):
            raise FormatError(f"values of shape {list(shape)} do not have the quantiser's {len(self.steps)} components")
        return lattice

    def _encode(self, values: np.ndarray) -> np.ndarray:
        return np.rint(np.asarray(values, np.float64) / np.asarray(self.steps)).astype(np.int64)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        if lattice.shape[-1] != len(self.steps):
            raise ValueError(f"lattice has {lattice.shape[-1]} components, the quantiser {len(self.steps)}")
        out = np.multiply(lattice, np.asarray(self.steps), dtype=np.float64)
        with np.errstate(over="ignore"):
            result = out.astype(self.dtype)
        if not np.isfinite(result).all():
            raise ValueError(f"lattice value outside the {self.dtype} range")
        return result


_BITS = {"float16": (np.uint16, 15), "float32": (np.uint32, 31), "float64": (np.uint64, 63)}


@register
@dataclass(frozen=True)
class FloatBitsQuantizer(ValueQuantizer):
    """Bijective float -> int64 map, monotonic in value: non-negative floats map to their bit
    pattern, negative ones to -(magnitude bits) - 1 (signed zeros and NaN payloads kept)."""
    codec_id = "animz.quantize.float-bits"
    dtype: str = "float16"

    def __post_init__(self):
        if self.dtype not in FLOAT_DTYPES:
            raise ValueError(f"dtype must be one of {FLOAT_DTYPES}, got {self.dtype!r}")

    def _encode(self, values: np.ndarray) -> np.ndarray:
        unsigned, top = _BITS[self.dtype]
        bits = np.ascontiguousarray(values, dtype=self.dtype).view(unsigned)
        magnitude = (bits & unsigned((1 << top) - 1)).astype(np.int64)
        return np.where((bits >> unsigned(top)) == 1, -magnitude - 1, magnitude)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        unsigned, top = _BITS[self.dtype]
        negative = lattice < 0
        magnitude = np.where(negative, -(lattice + 1), lattice)
        if magnitude.size and (magnitude.min() < 0 or magnitude.max() > (1 << top) - 1):
            raise ValueError(f"lattice value outside the {self.dtype} range")
        bits = magnitude.astype(np.uint64) | (negative.astype(np.uint64) << np.uint64(top))
        return bits.astype(unsigned).view(self.dtype)


@register
@dataclass(frozen=True)
class IntegerQuantizer(ValueQuantizer):
    """Integers as they are (uint64 through its bit pattern); lossless."""
    codec_id = "animz.quantize.integer"
    dtype: str = "int32"

    def __post_init__(self):
        if self.dtype not in INT_DTYPES:
            raise ValueError(f"dtype must be one of {INT_DTYPES}, got {self.dtype!r}")

    def _encode(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, dtype=self.dtype)
        return v.view(np.int64) if self.dtype == "uint64" else v.astype(np.int64)

    def _decode(self, lattice: np.ndarray) -> np.ndarray:
        lattice = np.asarray(lattice, np.int64)
        if self.dtype == "uint64":
            return lattice.view(np.uint64)
        info = np.iinfo(np.uint8 if self.dtype == "bool" else self.dtype)
        top = 1 if self.dtype == "bool" else info.max
        if lattice.size and (lattice.min() < info.min or lattice.max() > top):
            raise ValueError(f"lattice value outside the {self.dtype} range")
        return lattice.astype(self.dtype)
