"""Quantisers: float32 points <-> integer lattice coordinates (int64).

``UniformQuantizer`` rounds onto a cubic lattice of a given step; ``step_for_tolerance``
picks the largest step whose *float32 output* stays within a Euclidean tolerance.
``Float32BitsQuantizer`` maps each float32 bit pattern to an ordered integer, so lossless
coding reuses the same integer predictors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages import native  # compiled kernels: same values, faster; numpy when not built
from stages.codec import Codec, register
from stages.errors import ToleranceError

_EPS64 = np.finfo(np.float64).eps


def step_for_tolerance(tolerance: float, max_abs: float) -> float:
    """Largest lattice step whose decoded float32 points are within ``tolerance`` (Euclidean).

    Per axis the error is at most step/2 (rounding) + float64 rounding of ``k*step``
    + half a float32 ulp at the largest magnitude; the Euclidean error is sqrt(3) times that.
    """
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ToleranceError(f"tolerance must be a positive finite number, got {tolerance!r}")
    if not math.isfinite(max_abs):
        raise ToleranceError("coordinates are not finite; use --lossless to keep them exactly")
    reach = float(max_abs) + 2.0 * tolerance
    ulp32 = float(np.spacing(np.float32(reach)))
    per_axis = tolerance / math.sqrt(3.0) - 0.5 * ulp32 - 8.0 * _EPS64 * reach
    step = 2.0 * per_axis * (1.0 - 1e-9)
    if step <= 0 or reach / step > 2.0**40:
        raise ToleranceError(
            f"tolerance {tolerance:g} is below float32 resolution for coordinates of magnitude "
            f"{max_abs:g} (float32 spacing {ulp32:g}); use a larger tolerance or --lossless")
    return step


def max_abs_finite(points: np.ndarray) -> tuple:
    """(largest |coordinate|, whether every coordinate is finite); 0.0 when not finite."""
    if native.available() and points.dtype == np.float32:
        top, finite = native.max_abs(points)
        return (top if finite else 0.0), finite
    finite = bool(np.isfinite(points).all())
    return (float(np.abs(points).max(initial=0.0)) if finite else 0.0), finite


def max_abs_finite_frames(points) -> tuple:
    """``max_abs_finite`` of one (N, V, 3) array, or of a list of (V, 3) frames (no stacked
    copy of them)."""
    if isinstance(points, np.ndarray):
        return max_abs_finite(points)
    if native.available() and all(f.dtype == np.float32 for f in points):
        top, finite = native.max_abs_frames(points)
        return (top if finite else 0.0), finite
    return max_abs_finite(np.stack(points))


@register
@dataclass(frozen=True)
class UniformQuantizer(Codec):
    codec_id = "animz.quantize.uniform"
    step: float

    def __post_init__(self):
        if not (isinstance(self.step, (int, float)) and math.isfinite(self.step) and self.step > 0):
            raise ValueError(f"step must be positive and finite, got {self.step!r}")

    def encode(self, points: np.ndarray, ctx=None) -> np.ndarray:
        if native.available() and points.dtype == np.float32:
            return native.quantize(points, self.step)
        return np.rint(points.astype(np.float64) / self.step).astype(np.int64)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        return np.multiply(lattice, self.step, dtype=np.float64).astype(np.float32)


@register
@dataclass(frozen=True)
class Float32BitsQuantizer(Codec):
    """Bijective float32 -> int64 map, monotonic in value (so deltas of nearby floats are small).

    Non-negative floats map to their bit pattern; negative ones to -(magnitude bits) - 1, which
    keeps -0.0 distinct from +0.0 and every NaN payload intact.
    """
    codec_id = "animz.quantize.float32-bits"

    def encode(self, points: np.ndarray, ctx=None) -> np.ndarray:
        bits = np.ascontiguousarray(points, dtype=np.float32).view(np.uint32).astype(np.int64)
        magnitude = bits & 0x7FFFFFFF
        return np.where(bits >> 31 == 1, -magnitude - 1, magnitude)

    def decode(self, lattice: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        negative = lattice < 0
        magnitude = np.where(negative, -lattice - 1, lattice)
        if magnitude.size and (magnitude.min() < 0 or magnitude.max() > 0x7FFFFFFF):
            raise ValueError("lattice value outside the float32 range")
        bits = (magnitude | (negative.astype(np.int64) << 31)).astype(np.uint32)
        return bits.view(np.float32)
