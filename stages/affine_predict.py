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

from stages.affine import fit_affine
from stages.codec import Codec, register
from stages.errors import FormatError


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

    def encode(self, lattice: np.ndarray, labels: np.ndarray, count: int):
        """(residuals (N-1, V, 3), parameter deltas (N-1, count, 3, 4)) for frames 1.."""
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
        deltas = np.diff(params, axis=0, prepend=np.zeros_like(params[:1]))
        return residuals, deltas

    def decode(self, key: np.ndarray, residuals: np.ndarray, labels: np.ndarray, deltas: np.ndarray):
        if deltas.shape[0] != residuals.shape[0]:
            raise FormatError("affine parameters and residuals cover different frame counts")
        params = self.parameters(deltas)
        frames = np.empty((residuals.shape[0] + 1,) + key.shape, np.int64)
        frames[0] = key
        for t in range(1, frames.shape[0]):
            frames[t] = self._predict(frames[t - 1], labels, params[t - 1]) + residuals[t - 1]
        return frames

    @staticmethod
    def parameters(deltas: np.ndarray) -> np.ndarray:
        """Per-frame parameters from their coded differences, range-checked (also what the
        native decoder is given)."""
        params = np.cumsum(deltas, axis=0)
        if params.size and np.abs(params).max() > (1 << 30):
            raise FormatError("affine parameters out of range")
        return params
