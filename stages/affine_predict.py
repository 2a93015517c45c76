"""Closed-loop affine prediction of inter frames, one 12-parameter motion per segment per frame.

Frame t is predicted from the *decoded* frame t-1 on the integer lattice:
    P_t = K_{t-1} + round(A (K_{t-1} - c) + b)
with c the segment's integer centroid in K_{t-1}, and A, b fixed-point integers
(A in units of 2^-a_bits, b in units of 2^-b_bits). Everything the decoder computes is integer
arithmetic, so encoder and decoder agree bit for bit on any machine. Parameters are sent as
differences from the previous frame's (motion changes slowly), residuals K_t - P_t as usual.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.affine import checked_labels, fit_affine
from stages.codec import Codec, register
from stages.errors import FormatError
from stages.temporal import frames_wanted, inter_shape, key_alone, key_frame


def integer_centroids(lattice: np.ndarray, labels: np.ndarray, count: int) -> np.ndarray:
    if lattice.size and float(np.abs(lattice).max()) * lattice.shape[0] < 2.0 ** 52:
        # float64 sums of these integers are exact, and bincount is ~10x faster than add.at
        sums = np.stack([np.bincount(labels, weights=lattice[:, a].astype(np.float64), minlength=count)
                         for a in range(3)], axis=1).astype(np.int64)
    else:
        sums = np.zeros((count, 3), np.int64)
        np.add.at(sums, labels, lattice)
    n = np.maximum(np.bincount(labels, minlength=count), 1)[:, None]
    return np.floor_divide(sums, n)


@register
@dataclass(frozen=True)
class AffinePredictor(Codec):
    codec_id = "animz.predict.affine"
    needs = ("key", "labels", "params")
    a_bits: int = 16
    b_bits: int = 4

    def __post_init__(self):
        if not (0 <= self.b_bits <= self.a_bits <= 24):
            raise ValueError("need 0 <= b_bits <= a_bits <= 24")

    def _predict(self, ref: np.ndarray, labels: np.ndarray, params: np.ndarray) -> np.ndarray:
        count = params.shape[0]
        centred = ref - integer_centroids(ref, labels, count)[labels]
        p = params[labels]
        motion = np.einsum("vij,vj->vi", p[:, :, :3], centred) + (p[:, :, 3] << (self.a_bits - self.b_bits))
        half = np.int64(1) << (self.a_bits - 1) if self.a_bits else 0
        return ref + ((motion + half) >> self.a_bits)

    def encoded_shape(self, shape):
        return inter_shape(shape, 3)

    def input_frames(self, frames, shape):
        return max(0, frames - 1)

    def decode_head(self, ctx, shape):
        return key_alone(ctx, shape)

    def encode(self, lattice: np.ndarray, ctx) -> np.ndarray:
        """Residuals (N-1, V, 3) of frames 1.. given the ``labels`` stream; writes the ``key``
        stream (frame 0) and the ``params`` stream (parameter deltas, (N-1, S, 3, 4))."""
        labels = ctx.stream("labels")
        count = int(labels.max()) + 1
        frames = lattice.shape[0]
        residuals = np.empty((frames - 1,) + lattice.shape[1:], np.int64)
        params = np.zeros((frames - 1, count, 3, 4), np.int64)
        for t in range(1, frames):
            ref = lattice[t - 1]
            c = integer_centroids(ref, labels, count)[labels]
            fit = fit_affine(ref - c, lattice[t] - c, labels, count)
            q = np.empty_like(params[0])
            q[:, :, :3] = np.rint(fit[:, :, :3] * 2.0 ** self.a_bits)
            q[:, :, 3] = np.rint(fit[:, :, 3] * 2.0 ** self.b_bits)
            q = np.clip(q, -(1 << 30), 1 << 30)
            params[t - 1] = q
            residuals[t - 1] = lattice[t] - self._predict(ref, labels, q)
        ctx.put("key", lattice[:1])
        ctx.put("params", np.diff(params, axis=0, prepend=np.zeros_like(params[:1])))
        return residuals

    def decode(self, residuals: np.ndarray, ctx, shape) -> np.ndarray:
        key = key_frame(ctx, shape)
        wanted = frames_wanted(ctx, shape[0]) - 1
        labels, params = self.side(ctx, shape, wanted)
        residuals = residuals[:wanted]
        frames = np.empty((residuals.shape[0] + 1,) + key.shape, np.int64)
        frames[0] = key
        for t in range(1, frames.shape[0]):
            frames[t] = self._predict(frames[t - 1], labels, params[t - 1]) + residuals[t - 1]
        return frames

    @staticmethod
    def side(ctx, shape, wanted: int) -> tuple:
        """(labels, per-frame parameters of the first ``wanted`` inter frames) from the chain
        context's ``labels`` and ``params`` streams, checked against ``shape``; also what the
        fused kernel (pipeline/fused.py) is given."""
        deltas = ctx.stream("params")
        if deltas.ndim != 4 or deltas.shape[0] != shape[0] - 1 or deltas.shape[2:] != (3, 4):
            raise FormatError(f"affine parameters of shape {list(deltas.shape)} do not fit "
                              f"{shape[0] - 1} inter frames")
        labels = checked_labels(ctx.stream("labels"), shape[1], deltas.shape[1])
        params = np.cumsum(deltas[:wanted], axis=0)
        if params.size and np.abs(params).max() > (1 << 30):
            raise FormatError("affine parameters out of range")
        return labels, params
