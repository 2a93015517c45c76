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
from stages.entropy import ZstdResidualCodec, payload as entropy_payload
from stages.errors import FormatError, ToleranceError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, max_abs_finite, step_for_tolerance
from stages.spatial import MODES as SPATIAL_MODES, SpatialPredictor
from stages.temporal import TemporalPredictor, residual_cost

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
    top, finite = max_abs_finite(points)
    if not finite:
        raise ToleranceError("points contain NaN or infinite values; only --lossless keeps them")
    return UniformQuantizer(step=step_for_tolerance(tolerance, top))


def _measure(quantizer, lattice, points, tolerance):
    """Max and summed squared error of the float32 output, frame by frame (bounded memory)."""
    if tolerance is None:
        for t in range(points.shape[0]):
            if quantizer.decode(lattice[t]).view(np.uint32).tobytes() != \
                    np.ascontiguousarray(points[t]).view(np.uint32).tobytes():
                raise AssertionError("lossless quantiser is not bit exact")  # a bug, never input
        return 0.0, 0.0
    max_err = sum_sq = 0.0
    if native.available() and isinstance(quantizer, UniformQuantizer) and points.dtype == np.float32:
        max_err, sum_sq = native.measure(points, lattice, quantizer.step)
    else:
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
    payload: object                  # the inter stream before zstd (width byte + byte planes)
    side: dict                       # extra streams: name -> int array to entropy-code
    meta: dict                       # extra metadata (segmentation)
    size: int = 0                    # trial bytes of all streams
    side_size: int = 0               # trial bytes of the extra streams alone
    coder: object = None             # the _InterCoder that made ``payload``


class _InterCoder:
    """Inter-stream payloads of one (temporal, spatial) choice under any layout.

    Through the native kernel when it is built (one pass, no int64 temporaries; affine
    residuals are handed over as they are), otherwise through the numpy stages.
    """

    def __init__(self, lattice, forest, temporal, spatial, residuals=None):
        self.lattice, self.forest, self.temporal, self.spatial = lattice, forest, temporal, spatial
        self.residuals = residuals    # temporal residuals, when the predictor is not a lattice one
        self._coded = None

    def payload(self, layout: ResidualLayout):
        if native.available():
            if self.residuals is None:
                return native.inter_payload(self.lattice, self.forest, self.temporal.order, self.spatial.mode, layout)
            return native.inter_payload(self.residuals, self.forest, 0, self.spatial.mode, layout)
        if self._coded is None:
            residuals = self.temporal.encode(self.lattice) if self.residuals is None else self.residuals
            self._coded = self.spatial.encode(residuals, self.forest)
        return entropy_payload(layout.encode(self._coded, self.forest.order))

    def cost(self, frames: int) -> int:
        """Bit cost of the first ``frames`` inter frames (plan choice without zstd)."""
        if native.available():
            return native.inter_cost(self.lattice, self.forest, self.temporal.order, self.spatial.mode, frames)
        head = self.lattice[:frames + 1]
        return residual_cost(self.spatial.encode(self.temporal.encode(head), self.forest))


def _segment_for_affine(lattice: np.ndarray, forest: SpanningForest):
    """Paper section 2.3 on the chunk: motion from its first to its last frame, 8-4 cells."""
    from stages.segment import MotionSphereSegmenter  # scipy: imported only when encoding affine
    segmenter = MotionSphereSegmenter("8-4", 1, static_threshold=1.0, min_size=16, max_segments=16)
    labels = segmenter.segment(lattice[0], lattice[-1], forest.graph)
    return labels, segmenter


def _candidates(lattice: np.ndarray, forest: SpanningForest, predictors):
    """(temporal predictor, temporal residuals or None for lattice predictors, side streams, meta)."""
    frames = lattice.shape[0]
    if "delta" in predictors or frames <= 2:
        yield TemporalPredictor(1), None, {}, {}
    if "velocity" in predictors and frames > 2:
        yield TemporalPredictor(2), None, {}, {}
    if "affine" in predictors and frames > 2 and lattice.shape[1] >= 64 and \
            np.abs(lattice).max(initial=0) < (1 << 29):
        labels, segmenter = _segment_for_affine(lattice, forest)
        count = int(labels.max()) + 1
        affine = AffinePredictor()
        residuals, deltas = affine.encode(lattice, labels, count)
        yield affine, residuals, {"labels": labels, "params": deltas}, \
            {"segments": count, "segmenter": segmenter.get_config()}


# The rounded-mean spatial mode decodes frame by frame with neighbour gathers (~3x slower
# than the others, and random access cannot skip frames), so it must win by this much.
MEAN_MARGIN = 0.02


def _ranked(size: int, spatial_mode: str) -> float:
    return size * (1.0 + MEAN_MARGIN) if spatial_mode == "mean" else float(size)


def _best_plan(lattice: np.ndarray, forest: SpanningForest, predictors=PREDICTORS) -> Plan:
    """The plan whose streams are smallest at a fast zstd level.

    Predictors are compared under two layouts, then every layout is tried for the winner:
    the ranking at level 3 matches level 19's closely (measured on the classic sequences).
    """
    trial = ZstdResidualCodec(SEARCH_LEVEL)
    probes = (ResidualLayout("native", "fva"), ResidualLayout("native", "avf"))
    best = None
    for temporal, residuals, side, extra in _candidates(lattice, forest, predictors):
        side_bytes = sum(len(trial.encode(v)) for v in side.values())
        for mode in SPATIAL_MODES:
            coder = _InterCoder(lattice, forest, temporal, SpatialPredictor(mode), residuals)
            for layout in probes:
                data = coder.payload(layout)
                n = len(trial.compress(data)) + side_bytes
                if best is None or _ranked(n, mode) < _ranked(best.size, best.spatial.mode):
                    best = Plan(temporal, coder.spatial, layout, data, side, extra, n, side_bytes, coder)
    for vertices, axes in itertools.product(VERTEX_ORDERS, AXES):
        candidate = ResidualLayout(vertices, axes)
        if candidate not in probes:
            data = best.coder.payload(candidate)
            n = len(trial.compress(data)) + best.side_size
            if n < best.size:
                best.layout, best.payload, best.size = candidate, data, n
    return best


FAST_LAYOUTS = tuple(ResidualLayout("native", axes) for axes in AXES)
FAST_HEAD_FRAMES = 8
FAST_SPATIAL_MODES = ("none", "parent")  # linear: a frame decodes alone by summing (random access)


def _fast_plan(lattice: np.ndarray, forest: SpanningForest, predictors, entropy) -> Plan:
    """Plan for speed: predictors by the exact bit cost of the first inter frames (no affine,
    no rounded-mean spatial mode, whose decoding is frame by frame), then the layout by
    compressing those frames alone under each."""
    frames = lattice.shape[0]
    orders = [o for o, name in ((1, "delta"), (2, "velocity")) if name in predictors and (o == 1 or frames > 2)]
    if not orders:
        return _best_plan(lattice, forest, predictors)
    head = min(frames - 1, FAST_HEAD_FRAMES)
    coders = [_InterCoder(lattice, forest, TemporalPredictor(o), SpatialPredictor(m))
              for o in orders for m in FAST_SPATIAL_MODES]
    coder = min(coders, key=lambda c: c.cost(head))  # first of equals: deterministic
    probe = _InterCoder(lattice[:head + 1], forest, coder.temporal, coder.spatial)
    layout = min(FAST_LAYOUTS, key=lambda lay: len(entropy.compress(probe.payload(lay))))
    return Plan(coder.temporal, coder.spatial, layout, coder.payload(layout), {}, {}, coder=coder)


def encode_key(lattice0: np.ndarray, forest: SpanningForest, intra, layout, entropy) -> bytes:
    """The keyframe stream: intra residuals along the forest, in the chunk's layout."""
    return entropy.encode(layout.encode(intra.encode(lattice0, forest)[None], forest.order))


def decode_key(data: bytes, forest: SpanningForest, intra, layout, entropy) -> np.ndarray:
    """Lattice (V, 3) of the keyframe from its stream."""
    vertices = forest.order.size
    if native.available() and isinstance(intra, TreeDeltaIntra) and isinstance(entropy, ZstdResidualCodec):
        return native.decode_key(entropy.decode_planes(data, vertices * 3), vertices, layout.axes,
                                 layout.vertices == "forest", forest)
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
                 zstd_level: int, predictors=PREDICTORS, effort: str = "default") -> EncodedChunk:
    """``points``: (N, V, 3) float32. ``tolerance`` None means lossless. ``effort`` "fast"
    chooses the plan by bit cost instead of zstd trials."""
    quantizer = choose_quantizer(points, tolerance)
    lattice = quantizer.encode(points)
    max_err, sum_sq = _measure(quantizer, lattice, points, tolerance)
    intra, entropy = TreeDeltaIntra(), ZstdResidualCodec(zstd_level, long_distance=effort == "fast")
    if lattice.shape[0] > 1:
        plan = _fast_plan(lattice, forest, predictors, entropy) if effort == "fast" else \
            _best_plan(lattice, forest, predictors)
    else:
        plan = Plan(TemporalPredictor(1), SpatialPredictor("none"), ResidualLayout(), None, {}, {})
    streams = {"key": encode_key(lattice[0], forest, intra, plan.layout, entropy),
               "inter": entropy.compress(plan.payload) if plan.payload is not None else b""}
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


def _to_points(quantizer, lattice: np.ndarray) -> np.ndarray:
    try:
        return quantizer.decode(lattice)
    except ValueError as exc:
        raise FormatError(f"chunk decodes outside the float32 range ({exc})") from None


def _affine_side(meta, streams, entropy, frames: int):
    """Segment labels and the coded parameter differences of the first ``frames`` inter frames."""
    if {"labels", "params"} - set(streams):
        raise FormatError("affine chunk lacks its labels or parameters")
    count, segments = meta["count"], meta.get("segments")
    labels = decode_labels(streams["labels"], meta["vertices"], segments, entropy)
    deltas = entropy.decode(streams["params"], (count - 1) * segments * 12).reshape(count - 1, segments, 3, 4)
    return labels, deltas[:frames]


def _decode_inter_native(meta, opened, forest, upto, separate=False):
    """The fused compiled path (the numpy path's output); ``upto`` = -j: frame j alone;
    ``separate``: a list of frames (uniform lattices only)."""
    (quantizer, intra, temporal, spatial, layout, entropy), streams, key = opened
    count, vertices = meta["count"], meta["vertices"]
    planes = entropy.decode_planes(streams["inter"], (count - 1) * vertices * 3)
    frames = count - 1 if upto is None else (upto if upto < 0 else min(int(upto), count - 1))
    step = quantizer.step if isinstance(quantizer, UniformQuantizer) else None
    if isinstance(temporal, AffinePredictor):
        labels, deltas = _affine_side(meta, streams, entropy, abs(frames))
        out = native.decode_affine(planes, count - 1, vertices, layout.axes, layout.vertices == "forest", forest,
                                   spatial.mode, key, labels, temporal.parameters(deltas), temporal.a_bits,
                                   temporal.b_bits, frames, step, separate)
        return out if step is not None else _to_points(quantizer, out)
    out = native.decode_inter(planes, count - 1, vertices, layout.axes, layout.vertices == "forest",
                              forest, spatial.mode, temporal.order, key, frames, step, separate)
    return out if step is not None else _to_points(quantizer, out)


def _open_chunk(meta: dict, body: bytes, forest: SpanningForest):
    """Codecs, streams and keyframe lattice of a bounded chunk."""
    count, vertices = meta["count"], meta["vertices"]
    if forest.order.size != vertices:
        raise FormatError(f"chunk has {vertices} vertices but its topology has {forest.order.size}")
    codecs = tuple(codec_from_config(meta[k]) for k in ("quantizer", "intra", "temporal", "spatial", "layout", "entropy"))
    quantizer, intra, temporal, spatial, layout, entropy = codecs
    names = meta["streams"]
    streams = dict(zip(names, unpack_streams(body, len(names))))
    if {"key", "inter"} - set(streams):
        raise FormatError("chunk lacks its key or inter stream")
    if count == 1 and streams["inter"]:
        raise FormatError("single-frame chunk carries inter-frame data")
    key = decode_key(streams["key"], forest, intra, layout, entropy)
    return codecs, streams, key


def _native_ok(meta, opened) -> bool:
    quantizer, temporal = opened[0][0], opened[0][2]
    return meta["count"] > 1 and native.available() and isinstance(temporal, (TemporalPredictor, AffinePredictor)) \
        and isinstance(quantizer, (UniformQuantizer, Float32BitsQuantizer))


def decode_chunk_frame(meta: dict, body: bytes, forest: SpanningForest, index: int) -> np.ndarray:
    """Frame ``index`` of one chunk alone, (V, 3) float32: for delta/velocity chunks the
    frames before it are summed, not rebuilt (random access costs a read of the residuals)."""
    if meta.get("mode") == "interpolate" or not (0 <= index < meta["count"]):
        return decode_chunk(meta, body, forest, index)[index]
    opened = _open_chunk(meta, body, forest)
    if index == 0:  # the keyframe: its stream alone
        return _to_points(opened[0][0], opened[2])
    if _native_ok(meta, opened):
        return _decode_inter_native(meta, opened, forest, -int(index))
    return _decode_bounded(meta, forest, opened, index)[index]


def decode_chunk_frames(meta: dict, body: bytes, forest: SpanningForest) -> list:
    """The chunk's frames as separate (V, 3) float32 arrays (sequential reading: no copies)."""
    if meta.get("mode") == "interpolate":
        return list(decode_chunk(meta, body, forest))
    opened = _open_chunk(meta, body, forest)
    if _native_ok(meta, opened) and isinstance(opened[0][0], UniformQuantizer):
        return _decode_inter_native(meta, opened, forest, None, separate=True)
    return list(_decode_bounded(meta, forest, opened, None))


def decode_chunk(meta: dict, body: bytes, forest: SpanningForest, upto: int | None = None) -> np.ndarray:
    """(N, V, 3) float32 frames of one chunk; with ``upto``, only frames 0..upto (random access
    to an early frame skips the work for the later ones)."""
    if meta.get("mode") == "interpolate":
        if forest.order.size != meta["vertices"]:
            raise FormatError(f"chunk has {meta['vertices']} vertices but its topology has {forest.order.size}")
        from pipeline.interp import decode_interp_chunk
        return decode_interp_chunk(meta, body, forest, meta["times"])
    return _decode_bounded(meta, forest, _open_chunk(meta, body, forest), upto)


def _decode_bounded(meta: dict, forest: SpanningForest, opened, upto) -> np.ndarray:
    upto = None if upto is None else max(0, int(upto))
    if _native_ok(meta, opened):
        return _decode_inter_native(meta, opened, forest, upto)
    (quantizer, intra, temporal, spatial, layout, entropy), streams, key = opened
    count, vertices = meta["count"], meta["vertices"]
    if count > 1:
        flat = entropy.decode(streams["inter"], (count - 1) * vertices * 3)
        residuals = layout.decode(flat, count - 1, vertices, forest.order)
        if upto is not None:
            residuals = residuals[:min(upto, count - 1)]
        residuals = spatial.decode(residuals, forest)
    else:
        residuals = np.zeros((0, vertices, 3), np.int64)
    if isinstance(temporal, AffinePredictor):
        labels, deltas = _affine_side(meta, streams, entropy, residuals.shape[0])
        lattice = temporal.decode(key, residuals, labels, deltas)
    else:
        lattice = temporal.decode(key, residuals)
    return _to_points(quantizer, lattice)
