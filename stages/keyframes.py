"""Keyframe placement: where a new independently decodable interval starts.

This first policy starts an interval at a topology change, a vertex-count change, or when the
interval reaches ``max_interval`` frames (which bounds random-access cost and memory).
"""
from __future__ import annotations

from dataclasses import dataclass

from stages.codec import Codec, register


@register
@dataclass(frozen=True)
class FixedIntervalKeyframes(Codec):
    codec_id = "animz.keyframes.fixed"
    max_interval: int = 32

    def __post_init__(self):
        if not (isinstance(self.max_interval, int) and 1 <= self.max_interval <= 4096):
            raise ValueError(f"max_interval must be 1..4096, got {self.max_interval!r}")

    def starts_interval(self, frames_in_interval: int, topology_changed: bool) -> bool:
        return frames_in_interval == 0 or topology_changed or frames_in_interval >= self.max_interval
