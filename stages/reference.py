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

import functools
from dataclasses import dataclass, field

import numpy as np

from stages.codec import Codec, codec_from_config, register
from stages.errors import FormatError
from stages.quantize import max_abs_finite_frames

REACH = 2.0 ** 40  # lattice steps a referenced point may lie from 0 (step_for_tolerance's reach)


class BoundFrames(list):
    """Frames with ``top_finite``: (largest |coordinate|, all finite) of them, or of frames they
    were taken from (a bound for these)."""

    def __init__(self, frames, top_finite):
        super().__init__(frames)
        self.top_finite = top_finite


def bound_of(frames) -> tuple:
    """``max_abs_finite`` over ``frames`` (an array or a list of frames)."""
    return max_abs_finite_frames(frames) if len(frames) else (0.0, True)


LATTICES = ("animz.quantize.uniform", "animz.quantize.float32-bits")  # the point quantisers


def check_lattice(codecs) -> None:
    """Refuse a chain whose ``animz.reference`` does not follow a quantiser of the same config
    (its ``lattice``): the kernels read the step from the quantiser, numpy from ``lattice``."""
    for i, codec in enumerate(codecs):
        if isinstance(codec, dict) and codec.get("id") in (ReferenceCodec.codec_id, "reference"):
            before = codecs[i - 1] if i else None
            lattice = codec.get("lattice")
            if not isinstance(before, dict) or not isinstance(lattice, dict) or \
                    dict(codec_from_config(before).get_config()) != dict(codec_from_config(lattice).get_config()):
                raise FormatError("animz.reference must follow the quantiser its lattice names")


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
        if self.lattice.get("id") not in LATTICES:
            raise ValueError(f"lattice must be a point quantiser ({', '.join(LATTICES)}), got {self.lattice.get('id')!r}")
        self.quantizer  # a config that builds no codec is refused here, not at decode
        object.__setattr__(self, "frames", tuple(frames))

    @functools.cached_property
    def quantizer(self):
        """The codec ``lattice`` names (built once)."""
        return codec_from_config(self.lattice)

    def check_count(self, frames: int) -> None:
        if frames != len(self.frames):
            raise FormatError(f"animz.reference: {len(self.frames)} references for {frames} frames")

    def get_config(self):
        return {"id": self.codec_id, "frames": list(self.frames), "lattice": dict(self.lattice)}

    def points(self, ctx, indices, shape=None):
        """The decoded points of the frames frames ``indices`` of the chunk are coded against:
        (k, V, 3) float32, or a list of k (V, 3) float32 frames; each checked to be (V, 3) when
        ``shape`` (the chunk's) is given and, on a uniform lattice, finite and within the
        lattice's reach (2^40 steps), as the kernels need them."""
        get = getattr(ctx, "reference", None)
        if get is None:
            raise FormatError("animz.reference: the frames this chunk is coded against are not at hand")
        try:
            wanted = [self.frames[i] for i in indices]
        except IndexError:
            raise FormatError(f"animz.reference: {len(self.frames)} references for more frames") from None
        points = get(wanted)  # an array, or a list of (V, 3) frames
        for p in points:
            if not isinstance(p, np.ndarray) or p.dtype != np.float32:
                raise FormatError("animz.reference: referenced frames are not float32 points")
            if shape is not None and p.shape != tuple(shape[1:]):
                raise FormatError(f"animz.reference: a referenced frame of shape {list(p.shape)}, "
                                  f"not {list(shape[1:])}")
        if self.lattice.get("id") == "animz.quantize.uniform":
            # a reader's kept frames carry their bound (measured once); others are measured here
            top, finite = getattr(points, "top_finite", None) or bound_of(points)
            if not finite or top / float(self.lattice.get("step", 1.0)) >= REACH:
                raise FormatError("animz.reference: a referenced frame is not finite or beyond the lattice")
        return points

    def reference_lattice(self, ctx, indices, shape=None) -> np.ndarray:
        """int64 lattice of the frames frames ``indices`` of the chunk are coded against."""
        points = self.points(ctx, indices, shape)
        points = points if isinstance(points, np.ndarray) else np.stack(points)
        return np.asarray(self.quantizer.encode(points), np.int64)

    def encode(self, lattice: np.ndarray, ctx=None) -> np.ndarray:
        if lattice.shape[0] != len(self.frames):
            raise ValueError(f"{lattice.shape[0]} frames for {len(self.frames)} references")
        return np.asarray(lattice, np.int64) - self.reference_lattice(ctx, range(lattice.shape[0]), lattice.shape)

    def add(self, residuals: np.ndarray, ctx, indices) -> np.ndarray:
        """``residuals`` of frames ``indices`` of the chunk plus the lattice they are coded against."""
        return residuals + self.reference_lattice(ctx, indices, (None, *residuals.shape[1:]))

    def decode(self, residuals: np.ndarray, ctx=None, shape=None) -> np.ndarray:
        if shape is not None:
            self.check_count(shape[0])
        if shape is not None and residuals.ndim == len(shape) - 1:  # one frame alone: the last wanted
            return self.add(residuals[None], ctx, [(ctx.limit or shape[0]) - 1])[0]
        return self.add(residuals, ctx, range(residuals.shape[0]))
