"""Frames coded against earlier frames of their track (format 1.5).

A looping cycle longer than a keyframe interval repeats the frames of an earlier chunk, which a
chunk alone cannot see (zstd's window ends with the chunk): the shipped sample's walk cycle of
40 frames, 80 long, was 1.22x the simple baseline at 1e-2, whose one stream matches the second
cycle against the first. ``animz.reference`` codes each frame's lattice as its difference from
the lattice of one earlier frame of the track, ``frames[i]`` for frame i of the chunk: those
frames' decoded points, put on this chunk's lattice by ``lattice`` (the chunk's quantiser), so
an exact repeat is all zeros. The frames it names lie in earlier chunks that reference none
(a frame decodes with at most one other chunk); the reader hands them over as
``ctx.reference(frames)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.codec import Codec, codec_from_config, register
from stages.errors import FormatError


@register
@dataclass(frozen=True)
class ReferenceCodec(Codec):
    codec_id = "animz.reference"
    framewise = True
    frames: tuple  # per frame of the chunk, the index in its track of the frame it is coded against
    lattice: dict = field(hash=False)  # the quantiser config that puts those frames on the lattice

    def __post_init__(self):
        frames = self.frames
        if not isinstance(frames, (list, tuple)) or not frames or \
                not all(isinstance(f, int) and not isinstance(f, bool) and f >= 0 for f in frames):
            raise ValueError(f"frames must be a non-empty list of frame indices, got {frames!r:.80}")
        if not isinstance(self.lattice, dict) or not isinstance(self.lattice.get("id"), str):
            raise ValueError(f"lattice must be a quantiser config, got {self.lattice!r:.80}")
        codec_from_config(self.lattice)  # a config that builds no codec is refused here, not at decode
        object.__setattr__(self, "frames", tuple(frames))

    def get_config(self):
        return {"id": self.codec_id, "frames": list(self.frames), "lattice": dict(self.lattice)}

    def points(self, ctx, indices):
        """The decoded points of the frames frames ``indices`` of the chunk are coded against:
        (k, V, 3) float32, or a list of k (V, 3) float32 frames."""
        get = getattr(ctx, "reference", None)
        if get is None:
            raise FormatError("animz.reference: the frames this chunk is coded against are not at hand")
        try:
            wanted = [self.frames[i] for i in indices]
        except IndexError:
            raise FormatError(f"animz.reference: {len(self.frames)} references for more frames") from None
        points = get(wanted)  # an array, or a list of (V, 3) frames
        if any(not isinstance(p, np.ndarray) or p.dtype != np.float32 for p in points):
            raise FormatError("animz.reference: referenced frames are not float32 points")
        return points

    def reference_lattice(self, ctx, indices) -> np.ndarray:
        """int64 lattice of the frames frames ``indices`` of the chunk are coded against."""
        points = self.points(ctx, indices)
        points = points if isinstance(points, np.ndarray) else np.stack(points)
        return np.asarray(codec_from_config(self.lattice).encode(points), np.int64)

    def encode(self, lattice: np.ndarray, ctx=None) -> np.ndarray:
        if lattice.shape[0] != len(self.frames):
            raise ValueError(f"{lattice.shape[0]} frames for {len(self.frames)} references")
        return np.asarray(lattice, np.int64) - self.reference_lattice(ctx, range(lattice.shape[0]))

    def add(self, residuals: np.ndarray, ctx, indices) -> np.ndarray:
        """``residuals`` of frames ``indices`` of the chunk plus the lattice they are coded against."""
        reference = self.reference_lattice(ctx, indices)
        if reference.shape != residuals.shape:
            raise FormatError(f"animz.reference: referenced frames of shape {list(reference.shape)}, "
                              f"residuals {list(residuals.shape)}")
        return residuals + reference

    def decode(self, residuals: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        if shape is not None and shape[0] != len(self.frames):
            raise FormatError(f"animz.reference: {len(self.frames)} references for {shape[0]} frames")
        if shape is not None and residuals.ndim == len(shape) - 1:  # one frame alone: the last wanted
            return self.add(residuals[None], ctx, [(ctx.limit or shape[0]) - 1])[0]
        return self.add(residuals, ctx, range(residuals.shape[0]))
