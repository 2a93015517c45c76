"""Spatial prediction of motion: a vertex's temporal residual is predicted from the residuals
of mesh neighbours decoded before it (shallower levels of the spanning forest).

Neighbouring vertices move alike, so what the temporal predictor missed at a vertex is mostly
what it missed at its neighbours. ``parent`` subtracts the parent's residual; ``mean`` the
rounded mean of all shallower neighbours' residuals (integer arithmetic, so exact both ways).
Decoding runs level by level, vectorised over vertices and frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.intra import forest_of

MODES = ("none", "parent", "mean")


def rounded_mean(total: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The mean mode's prediction: each row of neighbour sums ``total`` over its ``count``
    (0 counts as 1), rounded half up in integers (exact, as the C kernels compute it)."""
    c = np.maximum(count, 1)[:, None]
    return np.floor_divide(total + c // 2, c)


@register
@dataclass(frozen=True)
class SpatialPredictor(Codec):
    codec_id = "animz.predict.spatial"
    mode: str = "parent"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")

    def encode(self, residuals: np.ndarray, ctx) -> np.ndarray:
        """(F, V, 3) temporal residuals -> (F, V, 3) spatial residuals (frame by frame: bounded memory)."""
        if self.mode == "none" or residuals.shape[0] == 0:
            return residuals
        forest = forest_of(ctx, residuals.shape)
        out = np.empty_like(residuals)
        if self.mode == "parent":
            child = np.flatnonzero(forest.parent >= 0)
            parents = forest.parent[child]
            for f in range(residuals.shape[0]):
                out[f] = residuals[f]
                out[f, child] -= residuals[f, parents]
        else:
            a = forest.earlier_neighbours
            count = np.diff(a.indptr)
            for f in range(residuals.shape[0]):
                out[f] = residuals[f] - rounded_mean(a @ residuals[f], count)
        return out

    def decode(self, spatial: np.ndarray, ctx, shape=None) -> np.ndarray:
        """Frame by frame, so only the ``ctx.limit`` leading frames a reader wants."""
        if getattr(ctx, "limit", None) is not None:
            spatial = spatial[:ctx.limit]
        if self.mode == "none" or spatial.shape[0] == 0:
            return spatial
        forest = forest_of(ctx, spatial.shape)
        frames, vertices, components = spatial.shape
        s = spatial.transpose(1, 0, 2).reshape(vertices, -1)
        # the reshape copies unless frames == 1; ``mean`` reads s while writing x
        x = s.copy() if self.mode == "mean" or np.shares_memory(s, spatial) else s
        if self.mode == "parent":
            for level in forest.levels[1:]:
                x[level] += x[forest.parent[level]]
        else:
            for level, rows, count in forest.earlier_by_level:
                x[level] = s[level] + rounded_mean(rows @ x, count)
        return x.reshape(vertices, frames, components).transpose(1, 0, 2)
