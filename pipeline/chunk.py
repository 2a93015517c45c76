"""One chunk: a keyframe interval of one track, coded and decoded on its own.

Data flow (encode): float32 frames --quantise--> int64 lattice --intra (frame 0) and
temporal (frames 1..)--> residuals in spanning-forest vertex order --entropy--> bytes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import codec_from_config
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError, ToleranceError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, step_for_tolerance
from stages.temporal import TemporalPredictor


@dataclass
class EncodedChunk:
    meta: dict
    body: bytes
    max_error: float          # measured on the float32 output, scene units
    sum_sq_error: float


def point_errors(decoded: np.ndarray, original: np.ndarray) -> np.ndarray:
    d = decoded.astype(np.float64) - original.astype(np.float64)
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def choose_quantizer(points: np.ndarray, tolerance: float | None):
    if tolerance is None:
        return Float32BitsQuantizer()
    if not np.isfinite(points).all():
        raise ToleranceError("points contain NaN or infinite values; only --lossless keeps them")
    return UniformQuantizer(step=step_for_tolerance(tolerance, float(np.abs(points).max(initial=0.0))))


def encode_chunk(points: np.ndarray, forest: SpanningForest, tolerance: float | None,
                 zstd_level: int, max_order: int = 2) -> EncodedChunk:
    """``points``: (N, V, 3) float32. ``tolerance`` None means lossless."""
    quantizer = choose_quantizer(points, tolerance)
    lattice = quantizer.encode(points)
    decoded = quantizer.decode(lattice)
    if tolerance is None:
        if decoded.view(np.uint32).tobytes() != np.ascontiguousarray(points).view(np.uint32).tobytes():
            raise AssertionError("lossless quantiser is not bit exact")  # a bug, never input
        max_err = sum_sq = 0.0
    else:
        err = point_errors(decoded, points)
        max_err, sum_sq = float(err.max(initial=0.0)), float(np.square(err).sum())
        if max_err > tolerance:
            raise ToleranceError(f"cannot hold tolerance {tolerance:g}: error {max_err:g} "
                                 "after float32 rounding")
    intra, temporal, entropy = TreeDeltaIntra(), TemporalPredictor(max_order), ZstdResidualCodec(zstd_level)
    residuals = np.empty_like(lattice)
    residuals[0] = intra.encode(lattice[0], forest)
    residuals[1:], orders = temporal.encode(lattice)
    stream = residuals[:, forest.order, :].transpose(0, 2, 1)  # (frame, axis, vertex)
    meta = {
        "count": int(points.shape[0]),
        "vertices": int(points.shape[1]),
        "quantizer": quantizer.get_config(),
        "intra": intra.get_config(),
        "temporal": {**temporal.get_config(), "orders": orders},
        "entropy": entropy.get_config(),
    }
    return EncodedChunk(meta=meta, body=entropy.encode(stream), max_error=max_err, sum_sq_error=sum_sq)


def decode_chunk(meta: dict, body: bytes, forest: SpanningForest) -> np.ndarray:
    """(N, V, 3) float32 frames of one chunk."""
    count, vertices = meta["count"], meta["vertices"]
    if forest.order.size != vertices:
        raise FormatError(f"chunk has {vertices} vertices but its topology has {forest.order.size}")
    quantizer = codec_from_config(meta["quantizer"])
    intra = codec_from_config(meta["intra"])
    temporal_cfg = dict(meta["temporal"])
    orders = temporal_cfg.pop("orders")
    temporal = codec_from_config(temporal_cfg)
    entropy = codec_from_config(meta["entropy"])
    if len(orders) != count - 1:
        raise FormatError(f"chunk lists {len(orders)} predictor orders for {count} frames")
    flat = entropy.decode(body, count * vertices * 3)
    stream = flat.reshape(count, 3, vertices).transpose(0, 2, 1)
    residuals = np.empty_like(stream)
    residuals[:, forest.order, :] = stream
    key = intra.decode(residuals[0], forest)
    lattice = temporal.decode(key, residuals[1:], orders)
    try:
        return quantizer.decode(lattice)
    except ValueError as exc:
        raise FormatError(f"chunk decodes outside the float32 range ({exc})") from None
