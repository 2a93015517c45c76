"""Residual layout: the order in which residual integers reach the entropy coder.

An array -> array transform (zarr's "transpose" kind). Vertices go either in their native
order or in spanning-forest order; axes are arranged frame-major (``fva``: per frame, per axis,
all vertices), trajectory-major (``avf``: per axis, per vertex, all frames) or ``afv``.
Which one compresses best depends on the mesh's vertex order and motion, so the encoder tries.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError
from stages.intra import forest_of

_AXES = {"fva": (0, 2, 1), "avf": (2, 1, 0), "afv": (2, 0, 1)}
VERTEX_ORDERS = ("native", "forest")
AXES = tuple(_AXES)


@register
@dataclass(frozen=True)
class ResidualLayout(Codec):
    codec_id = "animz.layout.transpose"
    vertices: str = "native"
    axes: str = "fva"

    def __post_init__(self):
        if self.vertices not in VERTEX_ORDERS or self.axes not in _AXES:
            raise ValueError(f"layout must be vertices in {VERTEX_ORDERS}, axes in {AXES}")

    @property
    def permutation(self) -> tuple:
        """Where each of (frames, vertices, components) goes in the stream order."""
        return _AXES[self.axes]

    def encoded_shape(self, shape):
        if len(shape) != 3:
            raise FormatError(f"layout transposes (F, V, W) arrays, not {list(shape)}")
        return tuple(shape[i] for i in _AXES[self.axes])

    def input_frames(self, frames, shape):
        return None  # the stream order interleaves frames: all of it is read

    def encode(self, residuals: np.ndarray, ctx) -> np.ndarray:
        """(F, V, W) -> contiguous array in the stream order (W = 3 for points)."""
        r = residuals[:, forest_of(ctx, residuals.shape).order, :] if self.vertices == "forest" else residuals
        return np.ascontiguousarray(r.transpose(_AXES[self.axes]))

    def decode(self, flat: np.ndarray, ctx, shape) -> np.ndarray:
        """Stream-order array (``encoded_shape(shape)``, or flat) -> (F, V, W)."""
        perm = _AXES[self.axes]
        r = flat.reshape(self.encoded_shape(shape)).transpose(np.argsort(perm))
        if self.vertices == "forest":
            out = np.empty_like(r)
            out[:, forest_of(ctx, shape).order, :] = r
            return out
        return r
