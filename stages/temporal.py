"""Temporal prediction of inter frames on the integer lattice, chosen per frame.

Order 1 predicts a frame by the previous decoded frame, order 2 by linear extrapolation of
the two previous ones (constant velocity). The predictions use decoded lattice values only,
so encoder and decoder agree exactly and errors never drift.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import Codec, register
from stages.errors import FormatError


def residual_cost(residual: np.ndarray) -> float:
    """Rough bit cost of a residual block: log2 of the magnitudes, the shape zstd rewards."""
    return float(np.log2(1.0 + 2.0 * np.abs(residual)).sum())


def predict(frames: np.ndarray, t: int, order: int) -> np.ndarray:
    if order == 1:
        return frames[t - 1]
    if order == 2:
        return 2 * frames[t - 1] - frames[t - 2]
    raise FormatError(f"temporal predictor order {order} is not 1 or 2")


@register
@dataclass(frozen=True)
class TemporalPredictor(Codec):
    codec_id = "animz.predict.temporal"
    max_order: int = 2

    def __post_init__(self):
        if self.max_order not in (1, 2):
            raise ValueError("max_order must be 1 or 2")

    def encode(self, frames: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """Residuals (frames 1.. of the chunk) and the order chosen for each."""
        residuals = np.empty_like(frames[1:])
        orders = []
        for t in range(1, frames.shape[0]):
            best = None
            for order in range(1, min(self.max_order, t) + 1):
                r = frames[t] - predict(frames, t, order)
                cost = residual_cost(r)
                if best is None or cost < best[0]:
                    best = (cost, order, r)
            residuals[t - 1] = best[2]
            orders.append(best[1])
        return residuals, orders

    def decode(self, key: np.ndarray, residuals: np.ndarray, orders: list[int]) -> np.ndarray:
        frames = np.empty((residuals.shape[0] + 1,) + key.shape, dtype=np.int64)
        frames[0] = key
        for t, order in enumerate(orders, start=1):
            if order > t:
                raise FormatError(f"temporal order {order} at frame {t} reaches before the keyframe")
            frames[t] = predict(frames, t, order) + residuals[t - 1]
        return frames
