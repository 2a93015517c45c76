"""One chunk: a keyframe interval of one track, coded and decoded on its own.

Encode: float32 frames --quantise--> int64 lattice --intra (frame 0) / temporal (frames 1..)
--spatial--> residuals --layout--> stream order --entropy--> two zstd frames (keyframe, inter).
The encoder tries the (temporal, spatial, layout) choices with a fast zstd level and keeps the
smallest; the choice is written in the chunk's metadata, so the decoder needs no guessing.
"""
from __future__ import annotations

import itertools
import struct
from dataclasses import dataclass

import numpy as np

from stages.codec import codec_from_config
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError, ToleranceError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, step_for_tolerance
from stages.spatial import MODES as SPATIAL_MODES, SpatialPredictor
from stages.temporal import TemporalPredictor

_LEN = struct.Struct("<I")
SEARCH_LEVEL = 3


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


def _measure(quantizer, lattice, points, tolerance):
    decoded = quantizer.decode(lattice)
    if tolerance is None:
        if decoded.view(np.uint32).tobytes() != np.ascontiguousarray(points).view(np.uint32).tobytes():
            raise AssertionError("lossless quantiser is not bit exact")  # a bug, never input
        return 0.0, 0.0
    err = point_errors(decoded, points)
    max_err = float(err.max(initial=0.0))
    if max_err > tolerance:
        raise ToleranceError(f"cannot hold tolerance {tolerance:g}: error {max_err:g} after float32 rounding")
    return max_err, float(np.square(err).sum())


def _best_plan(lattice: np.ndarray, forest: SpanningForest):
    """(temporal, spatial, layout, residuals) whose stream is smallest at a fast zstd level.

    Predictors are compared under two layouts, then every layout is tried for the winner:
    the ranking at level 3 matches level 19's closely (measured on the classic sequences).
    """
    trial = ZstdResidualCodec(SEARCH_LEVEL)

    def size(residuals, layout):
        return len(trial.encode(layout.encode(residuals, forest.order)))
    orders = (1, 2) if lattice.shape[0] > 2 else (1,)
    probes = (ResidualLayout("native", "fva"), ResidualLayout("native", "avf"))
    best = None
    for k in orders:
        temporal = TemporalPredictor(k)
        residuals = temporal.encode(lattice)
        for mode in SPATIAL_MODES:
            spatial = SpatialPredictor(mode)
            coded = spatial.encode(residuals, forest)
            for layout in probes:
                n = size(coded, layout)
                if best is None or n < best[0]:
                    best = (n, temporal, spatial, layout, coded)
    n, temporal, spatial, layout, coded = best
    for vertices, axes in itertools.product(VERTEX_ORDERS, AXES):
        candidate = ResidualLayout(vertices, axes)
        if candidate not in probes:
            m = size(coded, candidate)
            if m < n:
                n, layout = m, candidate
    return temporal, spatial, layout, coded


def encode_chunk(points: np.ndarray, forest: SpanningForest, tolerance: float | None,
                 zstd_level: int) -> EncodedChunk:
    """``points``: (N, V, 3) float32. ``tolerance`` None means lossless."""
    quantizer = choose_quantizer(points, tolerance)
    lattice = quantizer.encode(points)
    max_err, sum_sq = _measure(quantizer, lattice, points, tolerance)
    intra, entropy = TreeDeltaIntra(), ZstdResidualCodec(zstd_level)
    key_residual = intra.encode(lattice[0], forest)[None]
    if lattice.shape[0] > 1:
        temporal, spatial, layout, residuals = _best_plan(lattice, forest)
        inter = entropy.encode(layout.encode(residuals, forest.order))
    else:
        temporal, spatial, layout, inter = TemporalPredictor(1), SpatialPredictor("none"), ResidualLayout(), b""
    key = entropy.encode(layout.encode(key_residual, forest.order))
    meta = {
        "count": int(points.shape[0]),
        "vertices": int(points.shape[1]),
        "quantizer": quantizer.get_config(),
        "intra": intra.get_config(),
        "temporal": temporal.get_config(),
        "spatial": spatial.get_config(),
        "layout": layout.get_config(),
        "entropy": entropy.get_config(),
    }
    return EncodedChunk(meta=meta, body=_LEN.pack(len(key)) + key + inter,
                        max_error=max_err, sum_sq_error=sum_sq)


def decode_chunk(meta: dict, body: bytes, forest: SpanningForest) -> np.ndarray:
    """(N, V, 3) float32 frames of one chunk."""
    count, vertices = meta["count"], meta["vertices"]
    if forest.order.size != vertices:
        raise FormatError(f"chunk has {vertices} vertices but its topology has {forest.order.size}")
    quantizer, intra, temporal, spatial, layout, entropy = (
        codec_from_config(meta[k]) for k in ("quantizer", "intra", "temporal", "spatial", "layout", "entropy"))
    if len(body) < _LEN.size:
        raise FormatError("chunk body is too short")
    key_len = _LEN.unpack_from(body)[0]
    if _LEN.size + key_len > len(body):
        raise FormatError("chunk keyframe stream runs past the body")
    key_bytes = body[_LEN.size:_LEN.size + key_len]
    inter_bytes = body[_LEN.size + key_len:]
    key_res = layout.decode(entropy.decode(key_bytes, vertices * 3), 1, vertices, forest.order)
    key = intra.decode(key_res[0], forest)
    if count > 1:
        flat = entropy.decode(inter_bytes, (count - 1) * vertices * 3)
        residuals = spatial.decode(layout.decode(flat, count - 1, vertices, forest.order), forest)
    else:
        if inter_bytes:
            raise FormatError("single-frame chunk carries inter-frame data")
        residuals = np.zeros((0, vertices, 3), np.int64)
    lattice = temporal.decode(key, residuals)
    try:
        return quantizer.decode(lattice)
    except ValueError as exc:
        raise FormatError(f"chunk decodes outside the float32 range ({exc})") from None
