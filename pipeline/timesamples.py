"""What ``UsdAttribute.Get(t)`` gives between authored samples, with USD's own arithmetic.

USD's stage interpolation is linear unless a program calls ``Usd.Stage.SetInterpolationType``,
a runtime setting that no layer records, so a stored stage is always read linearly: float
arrays and vectors (normals included, not renormalised) are lerped, quaternion arrays
slerped, integer and bool arrays held; a sample pair of different lengths is held; before
the first and after the last sample the nearest is held; a value block on the lower side
means no value, on the upper side the lower sample is held.
"""
from __future__ import annotations

import bisect

import numpy as np


def bracket(t: float, times, blocked=()) -> tuple:
    """(lower, upper, alpha): the samples USD reads at ``t`` among the authored ``times`` and
    the value blocks at ``blocked``. ``upper`` None: ``lower`` is held; ``lower`` None: no
    value (a block). ``times`` must not be empty."""
    return bracket_samples(t, *samples(times, blocked))


def samples(times, blocked=()) -> tuple:
    """(samples, blocks): the authored ``times`` and the value blocks at ``blocked`` as one
    sorted list, and the blocks as a set: what ``bracket_samples`` reads (a reader builds
    them once per track)."""
    return sorted({*map(float, times), *map(float, blocked)}), frozenset(map(float, blocked))


def bracket_samples(t: float, samples: list, blocks) -> tuple:
    """``bracket`` over the sorted ``samples`` and the set ``blocks`` (from ``samples``)."""
    i = bisect.bisect_right(samples, t)
    if i and samples[i - 1] == t or i == 0 or i == len(samples):
        held = samples[max(i - 1, 0)]
        return (None if held in blocks else held), None, 0.0
    lower, upper = samples[i - 1], samples[i]
    if lower in blocks:
        return None, None, 0.0
    if upper in blocks:
        return lower, None, 0.0
    return lower, upper, (t - lower) / (upper - lower)


def interpolate(a: np.ndarray, b: np.ndarray, alpha: float, type_name: str = "") -> np.ndarray:
    """The value between samples ``a`` and ``b`` at ``alpha`` for a USD array type
    (``type_name`` such as "quatf[]" picks slerp; integer and bool dtypes are held)."""
    if a.shape != b.shape or a.dtype != b.dtype or a.dtype.kind in "iub":
        return a.copy()
    if type_name.startswith("quat"):
        return slerp(a, b, alpha)
    return lerp(a, b, alpha)


def lerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """GfLerp ``(1 - alpha) a + alpha b`` as USD evaluates it: a scalar array in double,
    rounded once (half through float, as GfHalf converts); a vector array per product in
    the element type (GfVec *= double), summed in it."""
    dtype = a.dtype
    wa, wb = (1.0 - alpha) * a.astype(np.float64), alpha * b.astype(np.float64)
    if a.ndim == 1:
        total = wa + wb
        return (total.astype(np.float32) if dtype == np.float16 else total).astype(dtype)
    return (wa.astype(dtype) + wb.astype(dtype)).astype(dtype)


def slerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """GfSlerp of (V, 4) quaternion arrays (USD's memory order, i, j, k, real): the shorter
    arc, linear where the cosine is within 1e-5 of 1, computed in double and rounded once
    (USD rounds some of its steps to the element type: the two agree to an ulp or so)."""
    x, y = a.astype(np.float64), b.astype(np.float64)
    cos = np.einsum("ij,ij->i", x, y)
    sign = np.where(cos < 0.0, -1.0, 1.0)
    cos = np.minimum(np.abs(cos), 1.0)
    theta = np.arccos(cos)
    standard = 1.0 - cos > 1e-5
    sin = np.where(standard, np.sin(theta), 1.0)
    s0 = np.where(standard, np.sin((1.0 - alpha) * theta) / sin, 1.0 - alpha)
    s1 = np.where(standard, np.sin(alpha * theta) / sin, alpha) * sign
    return (s0[:, None] * x + s1[:, None] * y).astype(a.dtype)
