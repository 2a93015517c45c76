"""Temporal prediction of inter frames on the integer lattice, one order per chunk.

Order 1 predicts a frame by the previous decoded frame; order 2 by linear extrapolation of
the two previous ones (constant velocity; the first inter frame falls back to order 1).
Predictions use decoded lattice values only, so encoder and decoder agree exactly and errors
never drift. Decoding is one or two cumulative sums over time: no loop per frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.entropy import zigzag
from stages.errors import FormatError


def residual_cost(residual: np.ndarray) -> int:
    """Bit cost of a residual block: the bit lengths of its zigzag codes, the shape zstd
    rewards. Integer and exact, so the compiled kernels compute the very same number."""
    codes = zigzag(np.asarray(residual, dtype=np.int64).ravel()).astype(np.uint64)
    high, low = codes >> np.uint64(32), codes & np.uint64(0xFFFFFFFF)  # < 2**32: exact in float64
    bits = np.where(high > 0, 32 + np.frexp(high.astype(np.float64))[1], np.frexp(low.astype(np.float64))[1])
    return int(bits.sum())


def inter_shape(shape, components=None) -> tuple:
    """(N, V, W) frames -> (N-1, V, W) residuals: frame 0 is the ``key`` stream (W = 3 for
    points; attribute lattices have 1 to 4 components; ``components``: the one W allowed)."""
    if len(shape) != 3 or shape[0] < 1 or shape[2] < 1 or components is not None and shape[2] != components:
        raise FormatError(f"an inter-frame predictor codes (N >= 1, V, {components or 'W'}) frames, "
                          f"not {list(shape)}")
    return (shape[0] - 1,) + tuple(shape[1:])


def key_frame(ctx, shape) -> np.ndarray:
    """Frame 0 of a chunk, (V, W) lattice, from the chunk's ``key`` stream."""
    key = ctx.stream("key")
    if tuple(key.shape) != (1,) + tuple(shape[1:]):
        raise FormatError(f"key stream holds {list(key.shape)}, the inter frames need [1, {shape[1]}, {shape[2]}]")
    return key[0]


def frames_wanted(ctx, count: int) -> int:
    """How many leading frames the reader asked for (all when ``ctx.limit`` is None)."""
    limit = getattr(ctx, "limit", None)
    return count if limit is None else max(1, min(int(limit), count))


def key_alone(ctx, shape):
    """Frame 0 alone, (1, V, W), when that is all the reader wants: the key stream is it."""
    return key_frame(ctx, shape)[None] if frames_wanted(ctx, shape[0]) == 1 else None


@register
@dataclass(frozen=True)
class TemporalPredictor(Codec):
    codec_id = "animz.predict.temporal"
    needs = ("key",)
    order: int = 1

    def __post_init__(self):
        if self.order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {self.order!r}")

    def encoded_shape(self, shape):
        return inter_shape(shape)

    def input_frames(self, frames, shape):
        return max(0, frames - 1)

    def decode_head(self, ctx, shape):
        return key_alone(ctx, shape)

    def encode(self, frames: np.ndarray, ctx=None) -> np.ndarray:
        """Residuals of frames 1.. of a chunk ((N-1, V, W) int64); frame 0 goes to the ``key`` stream."""
        if ctx is not None:
            ctx.put("key", frames[:1])
        residuals = np.diff(frames, axis=0)
        if self.order == 2 and frames.shape[0] > 2:
            residuals[1:] = frames[2:] - 2 * frames[1:-1] + frames[:-2]
        return residuals

    def decode(self, residuals: np.ndarray, ctx, shape) -> np.ndarray:
        """Lattice frames 0.. (as many as ``ctx.limit`` asks) from frame 0 and the residuals."""
        key = key_frame(ctx, shape)
        residuals = residuals[:frames_wanted(ctx, shape[0]) - 1]
        steps = np.cumsum(residuals, axis=0) if self.order == 2 else residuals
        frames = np.empty((residuals.shape[0] + 1,) + key.shape, dtype=np.int64)
        frames[0] = key
        np.cumsum(steps, axis=0, out=frames[1:])
        frames[1:] += key
        return frames
