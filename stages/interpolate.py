"""The paper's interpolation as a codec: N frames <-> their keyframe, rebuilt by affine motion.

array -> array, (N, V, 3) float points -> (1, V, 3): frame t decodes to x0 + a (A x0 + b) in
float64, a = (t - t0) / (target_time - t0), x0 the decoded keyframe, one (A | b) per segment
of the ``labels`` stream, from the ``params`` stream ((S, 3, 4)), times from the chunk. Lossy
with no bound. The chunk coder fits labels and params (from the quantised keyframe and the
next keyframe, which this codec does not see) and hands them over in the context.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.affine import apply_affine, checked_labels
from stages.codec import Codec, register
from stages.errors import FormatError


def interpolate_frames(key: np.ndarray, labels: np.ndarray, params: np.ndarray, times, target_time) -> np.ndarray:
    t0 = times[0]
    span = (target_time - t0) or 1.0
    params = params.astype(np.float64)   # once, not per frame
    return np.stack([apply_affine(key, labels, params, (t - t0) / span) for t in times]).astype(np.float32)


@register
@dataclass(frozen=True)
class InterpolateCodec(Codec):
    codec_id = "animz.predict.interpolate"
    needs = ("labels", "params")
    target_time: float = 0.0

    def __post_init__(self):
        if isinstance(self.target_time, bool) or not isinstance(self.target_time, (int, float)) \
                or not math.isfinite(self.target_time):
            raise ValueError(f"target_time must be a finite number, got {self.target_time!r}")

    def encoded_shape(self, shape):
        if len(shape) != 3 or shape[0] < 1 or shape[2] != 3:
            raise FormatError(f"interpolation codes (N >= 1, V, 3) frames, not {list(shape)}")
        return (1,) + tuple(shape[1:])

    def encode(self, points: np.ndarray, ctx) -> np.ndarray:
        ctx.stream("labels"), ctx.stream("params")  # fitted by the chunk coder: refuse to go on without
        return points[:1]

    def decode(self, key: np.ndarray, ctx, shape) -> np.ndarray:
        times = list(getattr(ctx, "times", None) or ())
        if len(times) != shape[0]:
            raise FormatError(f"interpolation needs the chunk's {shape[0]} times, has {len(times)}")
        params = ctx.stream("params")
        if params.ndim != 3 or params.shape[1:] != (3, 4):
            raise FormatError(f"interpolation parameters of shape {list(params.shape)}, expected [S, 3, 4]")
        labels = checked_labels(ctx.stream("labels"), shape[1], params.shape[0])
        return interpolate_frames(key[0].astype(np.float64), labels, params, times, self.target_time)
