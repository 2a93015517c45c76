"""One chunk: a keyframe interval of one track, coded and decoded on its own.

Encode: float32 frames --quantise--> int64 lattice --intra (frame 0) / temporal (frames 1..:
delta, velocity or per-segment affine) --spatial--> residuals --layout--> stream order
--entropy--> streams (key, inter; labels and params for affine chunks).
The encoder tries the (temporal, spatial, layout) choices with a fast zstd level and keeps the
smallest; the choice is written in the chunk's metadata, so the decoder needs no guessing.
"""
from __future__ import annotations

import itertools
import struct
from dataclasses import dataclass

import numpy as np

from pipeline.metrics import vertex_errors
from stages import native
from stages.affine_predict import AffinePredictor
from stages.codec import codec_from_config
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError, ToleranceError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, step_for_tolerance
from stages.segment import MotionSphereSegmenter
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


def choose_quantizer(points: np.ndarray, tolerance: float | None):
    if tolerance is None:
        return Float32BitsQuantizer()
    if not np.isfinite(points).all():
        raise ToleranceError("points contain NaN or infinite values; only --lossless keeps them")
    return UniformQuantizer(step=step_for_tolerance(tolerance, float(np.abs(points).max(initial=0.0))))


def _measure(quantizer, lattice, points, tolerance):
    """Max and summed squared error of the float32 output, frame by frame (bounded memory)."""
    if tolerance is None:
        for t in range(points.shape[0]):
            if quantizer.decode(lattice[t]).view(np.uint32).tobytes() != \
                    np.ascontiguousarray(points[t]).view(np.uint32).tobytes():
                raise AssertionError("lossless quantiser is not bit exact")  # a bug, never input
        return 0.0, 0.0
    max_err = sum_sq = 0.0
    for t in range(points.shape[0]):
        err = vertex_errors(points[t], quantizer.decode(lattice[t]))
        max_err = max(max_err, float(err.max(initial=0.0)))
        sum_sq += float(np.square(err).sum())
    if max_err > tolerance:
        raise ToleranceError(f"cannot hold tolerance {tolerance:g}: error {max_err:g} after float32 rounding")
    return max_err, sum_sq


PREDICTORS = ("delta", "velocity", "affine")


@dataclass
class Plan:
    temporal: object                 # TemporalPredictor or AffinePredictor
    spatial: SpatialPredictor
    layout: ResidualLayout
    residuals: np.ndarray            # after the spatial stage
    side: dict                       # extra streams: name -> int array to entropy-code
    meta: dict                       # extra metadata (segmentation)
    size: int = 0                    # trial bytes of all streams
    side_size: int = 0               # trial bytes of the extra streams alone


def _segment_for_affine(lattice: np.ndarray, forest: SpanningForest):
    """Paper section 2.3 on the chunk: motion from its first to its last frame, 8-4 cells."""
    segmenter = MotionSphereSegmenter("8-4", 1, static_threshold=1.0, min_size=16, max_segments=16)
    labels = segmenter.segment(lattice[0], lattice[-1], forest.graph)
    return labels, segmenter


def _candidates(lattice: np.ndarray, forest: SpanningForest, predictors):
    frames = lattice.shape[0]
    if "delta" in predictors or frames <= 2:
        yield TemporalPredictor(1), TemporalPredictor(1).encode(lattice), {}, {}
    if "velocity" in predictors and frames > 2:
        yield TemporalPredictor(2), TemporalPredictor(2).encode(lattice), {}, {}
    if "affine" in predictors and frames > 2 and lattice.shape[1] >= 64 and \
            np.abs(lattice).max(initial=0) < (1 << 29):
        labels, segmenter = _segment_for_affine(lattice, forest)
        count = int(labels.max()) + 1
        affine = AffinePredictor()
        residuals, deltas = affine.encode(lattice, labels, count)
        yield affine, residuals, {"labels": labels, "params": deltas}, \
            {"segments": count, "segmenter": segmenter.get_config()}


def _best_plan(lattice: np.ndarray, forest: SpanningForest, predictors=PREDICTORS) -> Plan:
    """The plan whose streams are smallest at a fast zstd level.

    Predictors are compared under two layouts, then every layout is tried for the winner:
    the ranking at level 3 matches level 19's closely (measured on the classic sequences).
    """
    trial = ZstdResidualCodec(SEARCH_LEVEL)

    def size(residuals, layout):
        return len(trial.encode(layout.encode(residuals, forest.order)))
    probes = (ResidualLayout("native", "fva"), ResidualLayout("native", "avf"))
    best = None
    for temporal, residuals, side, extra in _candidates(lattice, forest, predictors):
        side_bytes = sum(len(trial.encode(v)) for v in side.values())
        for mode in SPATIAL_MODES:
            spatial = SpatialPredictor(mode)
            coded = spatial.encode(residuals, forest)
            for layout in probes:
                n = size(coded, layout) + side_bytes
                if best is None or n < best.size:
                    best = Plan(temporal, spatial, layout, coded, side, extra, n, side_bytes)
    for vertices, axes in itertools.product(VERTEX_ORDERS, AXES):
        candidate = ResidualLayout(vertices, axes)
        if candidate not in probes:
            n = size(best.residuals, candidate) + best.side_size
            if n < best.size:
                best.layout, best.size = candidate, n
    return best


def encode_key(lattice0: np.ndarray, forest: SpanningForest, intra, layout, entropy) -> bytes:
    """The keyframe stream: intra residuals along the forest, in the chunk's layout."""
    return entropy.encode(layout.encode(intra.encode(lattice0, forest)[None], forest.order))


def decode_key(data: bytes, forest: SpanningForest, intra, layout, entropy) -> np.ndarray:
    """Lattice (V, 3) of the keyframe from its stream."""
    vertices = forest.order.size
    residual = layout.decode(entropy.decode(data, vertices * 3), 1, vertices, forest.order)
    return intra.decode(residual[0], forest)


def decode_labels(data: bytes, vertices: int, segments, entropy) -> np.ndarray:
    """Segment labels of every vertex, checked against the declared segment count."""
    if not isinstance(segments, int) or not (1 <= segments <= max(vertices, 1)):
        raise FormatError(f"chunk declares an invalid segment count {segments!r}")
    labels = entropy.decode(data, vertices)
    if labels.size and (labels.min() < 0 or labels.max() >= segments):
        raise FormatError("chunk has segment labels out of range")
    return labels


def pack_streams(streams: list) -> bytes:
    return bytes([len(streams)]) + b"".join(_LEN.pack(len(s)) for s in streams) + b"".join(streams)


def unpack_streams(body: bytes, count: int) -> list:
    if len(body) < 1 + _LEN.size * count or body[0] != count:
        raise FormatError(f"chunk body does not hold the {count} streams its metadata lists")
    lengths = [_LEN.unpack_from(body, 1 + _LEN.size * i)[0] for i in range(count)]
    pos = 1 + _LEN.size * count
    if pos + sum(lengths) != len(body):
        raise FormatError("chunk stream lengths do not add up to the body")
    out = []
    for n in lengths:
        out.append(body[pos:pos + n])
        pos += n
    return out


def encode_chunk(points: np.ndarray, forest: SpanningForest, tolerance: float | None,
                 zstd_level: int, predictors=PREDICTORS) -> EncodedChunk:
    """``points``: (N, V, 3) float32. ``tolerance`` None means lossless."""
    quantizer = choose_quantizer(points, tolerance)
    lattice = quantizer.encode(points)
    max_err, sum_sq = _measure(quantizer, lattice, points, tolerance)
    intra, entropy = TreeDeltaIntra(), ZstdResidualCodec(zstd_level)
    if lattice.shape[0] > 1:
        plan = _best_plan(lattice, forest, predictors)
    else:
        plan = Plan(TemporalPredictor(1), SpatialPredictor("none"), ResidualLayout(),
                    np.zeros((0,) + lattice.shape[1:], np.int64), {}, {})
    streams = {"key": encode_key(lattice[0], forest, intra, plan.layout, entropy),
               "inter": entropy.encode(plan.layout.encode(plan.residuals, forest.order))
               if plan.residuals.shape[0] else b""}
    for name, values in plan.side.items():
        streams[name] = entropy.encode(values)
    meta = {
        "count": int(points.shape[0]),
        "vertices": int(points.shape[1]),
        "quantizer": quantizer.get_config(),
        "intra": intra.get_config(),
        "temporal": plan.temporal.get_config(),
        "spatial": plan.spatial.get_config(),
        "layout": plan.layout.get_config(),
        "entropy": entropy.get_config(),
        "streams": list(streams),
        **plan.meta,
    }
    return EncodedChunk(meta=meta, body=pack_streams(list(streams.values())),
                        max_error=max_err, sum_sq_error=sum_sq)


def _decode_inter_native(meta, inter, forest, key, upto, quantizer, temporal, spatial, layout, entropy):
    """The fused compiled path of ``decode_chunk`` for delta/velocity chunks (same output)."""
    count, vertices = meta["count"], meta["vertices"]
    planes = entropy.decode_planes(inter, (count - 1) * vertices * 3)
    frames = count - 1 if upto is None else max(0, min(int(upto), count - 1))
    step = quantizer.step if isinstance(quantizer, UniformQuantizer) else None
    out = native.decode_inter(planes, count - 1, vertices, layout.axes, layout.vertices == "forest",
                              forest, spatial.mode, temporal.order, key, frames, step)
    if step is not None:
        return out
    try:
        return quantizer.decode(out)
    except ValueError as exc:
        raise FormatError(f"chunk decodes outside the float32 range ({exc})") from None


def decode_chunk(meta: dict, body: bytes, forest: SpanningForest, upto: int | None = None) -> np.ndarray:
    """(N, V, 3) float32 frames of one chunk; with ``upto``, only frames 0..upto (random access
    to an early frame skips the work for the later ones)."""
    count, vertices = meta["count"], meta["vertices"]
    if forest.order.size != vertices:
        raise FormatError(f"chunk has {vertices} vertices but its topology has {forest.order.size}")
    if meta.get("mode") == "interpolate":
        from pipeline.interp import decode_interp_chunk
        return decode_interp_chunk(meta, body, forest, meta["times"])
    quantizer, intra, temporal, spatial, layout, entropy = (
        codec_from_config(meta[k]) for k in ("quantizer", "intra", "temporal", "spatial", "layout", "entropy"))
    names = meta["streams"]
    streams = dict(zip(names, unpack_streams(body, len(names))))
    if {"key", "inter"} - set(streams):
        raise FormatError("chunk lacks its key or inter stream")
    key = decode_key(streams["key"], forest, intra, layout, entropy)
    if count > 1 and native.available() and isinstance(temporal, TemporalPredictor) \
            and isinstance(quantizer, (UniformQuantizer, Float32BitsQuantizer)):
        return _decode_inter_native(meta, streams["inter"], forest, key, upto, quantizer, temporal,
                                    spatial, layout, entropy)
    if count > 1:
        flat = entropy.decode(streams["inter"], (count - 1) * vertices * 3)
        residuals = layout.decode(flat, count - 1, vertices, forest.order)
        if upto is not None:
            residuals = residuals[:max(0, min(int(upto), count - 1))]
        residuals = spatial.decode(residuals, forest)
    else:
        if streams["inter"]:
            raise FormatError("single-frame chunk carries inter-frame data")
        residuals = np.zeros((0, vertices, 3), np.int64)
    if isinstance(temporal, AffinePredictor):
        if {"labels", "params"} - set(streams):
            raise FormatError("affine chunk lacks its labels or parameters")
        segments = meta.get("segments")
        labels = decode_labels(streams["labels"], vertices, segments, entropy)
        deltas = entropy.decode(streams["params"], (count - 1) * segments * 12).reshape(count - 1, segments, 3, 4)
        lattice = temporal.decode(key, residuals, labels, deltas[:residuals.shape[0]])
    else:
        lattice = temporal.decode(key, residuals)
    try:
        return quantizer.decode(lattice)
    except ValueError as exc:
        raise FormatError(f"chunk decodes outside the float32 range ({exc})") from None
