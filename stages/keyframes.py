"""Keyframe placement: where a new independently decodable interval starts.

``CostKeyframes`` (what the encoder writes): an interval starts at a topology or vertex-count
change, when it reaches ``max_interval`` frames, and at a frame the motion model predicts
badly (a *candidate*: coding it from the previous frame costs more bits than on its own) only
if the encoder's trial compression of the buffered frames says the cut saves bytes, keyframe
and per-chunk overhead included (see ``pipeline.encoder``). The older rules below are kept for
the configs of files written before it:

An interval starts at a topology or vertex-count change, when it reaches ``max_interval``
frames (bounding random-access cost and memory), and where the motion model stops predicting
well: when coding a frame from the previous one (temporal and spatial prediction) would cost
more than ``cut_ratio`` times coding it on its own (a cut, a teleport, a re-simulated shot). The decision uses only the
frames seen so far, so it is made while streaming.
"""
from __future__ import annotations

from dataclasses import dataclass

from stages.codec import Component


@dataclass(frozen=True)
class FixedIntervalKeyframes(Component):
    codec_id = "animz.keyframes.fixed"
    max_interval: int = 64

    def __post_init__(self):
        if not (isinstance(self.max_interval, int) and 1 <= self.max_interval <= 4096):
            raise ValueError(f"max-interval must be 1..4096, got {self.max_interval!r}")

    def starts_interval(self, frames_in_interval: int, topology_changed: bool,
                        inter_cost: float = 0.0, intra_cost: float = 1.0) -> bool:
        return frames_in_interval == 0 or topology_changed or frames_in_interval >= self.max_interval


@dataclass(frozen=True)
class AdaptiveKeyframes(FixedIntervalKeyframes):
    codec_id = "animz.keyframes.adaptive"
    cut_ratio: float = 1.0

    def starts_interval(self, frames_in_interval: int, topology_changed: bool,
                        inter_cost: float = 0.0, intra_cost: float = 1.0) -> bool:
        return super().starts_interval(frames_in_interval, topology_changed) or \
            inter_cost > self.cut_ratio * intra_cost


@dataclass(frozen=True)
class CostKeyframes(FixedIntervalKeyframes):
    codec_id = "animz.keyframes.cost"
    cut_ratio: float = 1.0   # a frame whose inter cost exceeds this times its intra cost is a candidate
    trials: int = 4          # at most this many candidates (the strongest) judged per decision

    def candidate_strength(self, inter_cost: float, intra_cost: float) -> float:
        """How strongly a frame asks for a cut (0: not a candidate)."""
        return inter_cost / max(intra_cost, 1.0) if inter_cost > self.cut_ratio * intra_cost else 0.0
