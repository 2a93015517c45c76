"""One chunk: a keyframe interval of one track, coded and decoded on its own.

Encode: float32 frames --quantise--> int64 lattice --intra (frame 0) / temporal (frames 1..:
delta, velocity or per-segment affine) --spatial--> residuals --layout--> stream order
--entropy--> streams (inter, key; labels and params for affine chunks), each described in the
metadata by its codec chain. The encoder ranks the (temporal, spatial, layout) choices by
trials at a fast zstd level (sampled ones first) and keeps the smallest, over the nearest lattice
points or, within the bound, the ones its predictors guess (``pipeline/rdo.py``). Decoding is the runner's (``pipeline/chain.py``) on the
chunk's first stream, whatever the chains are, for files of format 1.0 and 1.1 alike.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import struct
from dataclasses import dataclass

import numpy as np

from pipeline.chain import ALL, SEPARATE, ChainContext, decode_stream, encode_stream, frame, through
from pipeline.choices import CHOOSING, PREDICTORS, PROBED
from pipeline.chunkmeta import config_bytes, meta_bytes
from pipeline.metrics import vertex_errors
from pipeline.plancost import sampled_size
from pipeline import rdo
from pipeline.streams import chunk_descriptors, find_codec
from stages import native
from stages.affine_predict import AffinePredictor
from stages.entropy import ZstdBitPlanesCodec, ZstdResidualCodec, payload as entropy_payload
from stages.errors import FormatError, ToleranceError
from stages.intra import RawIntra, SpanningForest, TreeDeltaIntra
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.reference import ReferenceCodec, check_lattice
from stages.quantize import (Float32BitsQuantizer, UniformQuantizer, max_abs_finite_frames,
                             step_for_tolerance)
from stages.spatial import MODES as SPATIAL_MODES, SpatialPredictor
from stages.temporal import TemporalPredictor, residual_cost
from stages.weld import MIN_FRAMES as MIN_WELD_FRAMES, MIN_VERTICES as MIN_WELD_VERTICES, WeldCodec, weld, weld_codes

_LEN = struct.Struct("<I")
SEARCH_LEVEL = 3


@dataclass
class EncodedChunk:
    meta: dict
    body: bytes
    max_error: float          # measured on the float32 output, scene units
    sum_sq_error: float


def choose_quantizer(points: np.ndarray, tolerance: float | None):
    return _quantizer_and_top(points, tolerance)[0]


def _quantizer_and_top(points, tolerance: float | None) -> tuple:
    if tolerance is None:
        return Float32BitsQuantizer(), None
    top, finite = max_abs_finite_frames(points)
    if not finite:
        raise ToleranceError("points contain NaN or infinite values; only --lossless keeps them")
    return UniformQuantizer(step=step_for_tolerance(tolerance, top)), top


INT32_REACH = float(2**31 - 2)  # |top / step| below this: every rint(point / step) fits int32


# Below this many lattice values the probed efforts also store the simple baseline's own plan
# (``encode_chunk``): a few milliseconds a chunk; no chunk of the classic meshes is that small.
FLOOR_PLAN_VALUES = 1 << 17


def _float32(points) -> bool:
    return all(frame.dtype == np.float32 for frame in ([points] if isinstance(points, np.ndarray) else points))


def _as_frames(points):
    """A list of float32 frames as ``native.Frames`` (their addresses taken once for the
    kernels that bound, quantise and measure them); anything else as it is."""
    if isinstance(points, list) and native.available() and _float32(points):
        return native.Frames(points)
    return points


def quantize_points(points, tolerance: float | None, narrow: bool = True) -> tuple:
    """(quantiser, lattice) of a chunk's float32 points (an (N, V, 3) array or a list of its
    frames). The lattice is int32 when the native kernels read it and every value fits (half
    the memory of int64; they widen each value before any arithmetic, so the streams are the
    same bytes), else int64: the exact fallback (large coordinates over a fine step,
    lossless, or numpy alone)."""
    quantizer, top = _quantizer_and_top(points, tolerance)
    if narrow and top is not None and native.available() and _float32(points) and \
            top / quantizer.step < INT32_REACH:
        if isinstance(points, np.ndarray):
            return quantizer, native.quantize(points, quantizer.step, np.int32)
        return quantizer, native.quantize_frames(points, quantizer.step)
    return quantizer, quantizer.encode(points if isinstance(points, np.ndarray) else np.stack(points))


def _wide(lattice: np.ndarray) -> np.ndarray:
    """The lattice as int64, for the numpy stages (no copy when it is int64 already)."""
    return lattice.astype(np.int64, copy=False)


def _measure(quantizer, lattice, points, tolerance):
    """Max and summed squared error of the float32 output, frame by frame (bounded memory)."""
    if tolerance is None:
        for t in range(len(points)):
            if quantizer.decode(lattice[t]).view(np.uint32).tobytes() != \
                    np.ascontiguousarray(points[t]).view(np.uint32).tobytes():
                raise AssertionError("lossless quantiser is not bit exact")  # a bug, never input
        return 0.0, 0.0
    max_err = sum_sq = 0.0
    if native.available() and isinstance(quantizer, UniformQuantizer) and _float32(points):
        if isinstance(points, np.ndarray):
            max_err, sum_sq = native.measure(points, lattice, quantizer.step)
        elif lattice.dtype == np.int32:
            max_err, sum_sq = native.measure_frames(points, lattice, quantizer.step)
        else:
            max_err, sum_sq = native.measure(np.stack(points), lattice, quantizer.step)
    else:
        for t in range(len(points)):
            err = vertex_errors(points[t], quantizer.decode(lattice[t]))
            max_err = max(max_err, float(err.max(initial=0.0)))
            sum_sq += float(np.square(err).sum())
    if max_err > tolerance:
        raise ToleranceError(f"cannot hold tolerance {tolerance:g}: error {max_err:g} after float32 rounding")
    return max_err, sum_sq




@dataclass
class Plan:
    temporal: object                 # TemporalPredictor or AffinePredictor
    spatial: SpatialPredictor
    layout: ResidualLayout
    payload: object                  # the inter stream before zstd (width byte + byte planes)
    side: dict                       # extra streams: name -> int array to entropy-code
    meta: dict                       # extra metadata (segmentation)
    size: int = 0                    # trial bytes of all streams
    side_size: int = 0               # trial bytes of the extra streams and of the predictor's configs
    coder: object = None             # the _InterCoder that made ``payload``
    entropy: object = None           # the inter stream's entropy codec, when the plan chose it
    rival: object = None             # the search's best plan under bit planes, when another one
    packed: bytes = None             # ``payload`` through ``entropy``, when the fast probe measured it (whole)
    error: tuple = None              # (max, summed squared) error of its lattice, when not the nearest points'


class _InterCoder:
    """Inter-stream payloads of one (temporal, spatial) choice under any layout.

    Through the native kernel when it is built (one pass, no int64 temporaries; affine
    residuals are handed over as they are), otherwise through the numpy stages.
    """

    def __init__(self, lattice, forest, temporal, spatial, residuals=None):
        self.lattice, self.forest, self.temporal, self.spatial = lattice, forest, temporal, spatial
        self.residuals = residuals    # temporal residuals, when the predictor is not a lattice one
        self.ctx = ChainContext(forest)
        self._coded = None
        self.widths = {}  # inter frames costed natively -> their codes' byte width

    def payload(self, layout: ResidualLayout, width: int = 2):
        """``width``: the byte width expected (the native kernel's first pass writes that many
        planes; a second runs only if the codes need more)."""
        if native.available():
            if self.residuals is None:
                return native.inter_payload(self.lattice, self.forest, self.temporal.order, self.spatial.mode, layout,
                                            width)
            return native.inter_payload(self.residuals, self.forest, 0, self.spatial.mode, layout, width)
        if self._coded is None:
            residuals = self.temporal.encode(self.lattice, self.ctx) if self.residuals is None else self.residuals
            self._coded = self.spatial.encode(residuals, self.ctx)
        return entropy_payload(layout.encode(self._coded, self.ctx))

    def cost(self, frames: int) -> int:
        """Bit cost of the first ``frames`` inter frames (plan choice without zstd)."""
        if self.residuals is not None:  # a predictor that is not a lattice one: its own residuals
            if native.available():  # the same sum of code bit lengths, without numpy temporaries
                return native.inter_cost(self.residuals[:frames], self.forest, 0, self.spatial.mode)
            return residual_cost(self.spatial.encode(self.residuals[:frames], self.ctx))
        if native.available():
            bits, self.widths[frames] = native.inter_cost_and_width(self.lattice, self.forest, self.temporal.order,
                                                                    self.spatial.mode, frames)
            return bits
        head = self.lattice[:frames + 1]
        return residual_cost(self.spatial.encode(self.temporal.encode(head, self.ctx), self.ctx))


def _segment_for_affine(lattice: np.ndarray, forest: SpanningForest):
    """Paper section 2.3 on the chunk: motion from its first to its last frame, 8-4 cells."""
    from stages.segment import MotionSphereSegmenter  # scipy: imported only when encoding affine
    segmenter = MotionSphereSegmenter("8-4", 1, static_threshold=1.0, min_size=16, max_segments=16)
    labels = segmenter.segment(lattice[0], lattice[-1], forest.graph)  # it reads them as float64 (exact)
    return labels, segmenter


AFFINE_HEAD_FRAMES = 8  # affine is fitted whole only if its first frames cost ...
AFFINE_GAIN = 0.9       # ... under this share of the best lattice predictor's (exact bit costs)


def _affine_worth(lattice, forest, labels, rivals) -> bool:
    """Whether affine prediction may win: its residuals' bit cost over the first frames against
    the best lattice predictor's there (both with the parent spatial mode)."""
    if not rivals:
        return True
    head = min(lattice.shape[0] - 1, AFFINE_HEAD_FRAMES)
    residuals = AffinePredictor().encode(_wide(lattice[:head + 1]), ChainContext(forest, arrays={"labels": labels}))
    parent = SpatialPredictor("parent")
    mine = _InterCoder(lattice, forest, None, parent, residuals).cost(head)
    best = min(_InterCoder(lattice, forest, t, parent).cost(head) for t in rivals)
    return mine < AFFINE_GAIN * best


def _candidates(lattice: np.ndarray, forest: SpanningForest, predictors, gate: bool = False):
    """(temporal predictor, temporal residuals or None for lattice predictors, side streams, meta).
    With ``gate``, affine only where its bit cost on the first frames says it may win."""
    frames = lattice.shape[0]
    rivals = []
    affine_fits = "affine" in predictors and frames > 2 and lattice.shape[1] >= 64 and \
        max(-int(lattice.min(initial=0)), int(lattice.max(initial=0))) < (1 << 29)  # no |lattice| copy
    velocity_fits = "velocity" in predictors and frames > 2
    if "delta" in predictors or not (velocity_fits or affine_fits):  # delta where no allowed one applies
        rivals.append(TemporalPredictor(1))
        yield rivals[-1], None, {}, {}
    if velocity_fits:
        rivals.append(TemporalPredictor(2))
        yield rivals[-1], None, {}, {}
    if affine_fits:
        labels, segmenter = _segment_for_affine(lattice, forest)
        if gate and not _affine_worth(lattice, forest, labels, rivals):
            return
        count = int(labels.max()) + 1
        affine, side = AffinePredictor(), ChainContext(forest, arrays={"labels": labels})
        residuals = affine.encode(_wide(lattice), side)
        yield affine, residuals, {"labels": labels, "params": side.stream("params")}, \
            {"segments": count, "segmenter": segmenter.get_config()}


# The rounded-mean spatial mode decodes frame by frame with neighbour gathers (~3x slower
# than the others, and random access cannot skip frames), so it must win by this much.
MEAN_MARGIN = 0.02


def _ranked(size: int, spatial_mode: str) -> float:
    return size * (1.0 + MEAN_MARGIN) if spatial_mode == "mean" else float(size)


@functools.lru_cache(maxsize=None)  # a few layouts, asked for by every plan of every chunk
def _layout_bytes(layout: ResidualLayout) -> int:
    """Metadata bytes of a layout choice: it is listed in the inter and the key chains."""
    return 2 * config_bytes([layout.get_config()])


SEARCH_TRIALS = 4                               # plans compressed whole, the best by sampled trial
SEARCH_LAYOUTS = (ResidualLayout("native", "fva"), ResidualLayout("native", "avf"))  # plans ranked under both:
# frame-major suits smooth meshes, trajectory-major soups and repeats (fox: 2.2x smaller)


def _best_plan(lattice: np.ndarray, forest: SpanningForest, predictors=PREDICTORS) -> Plan:
    """The plan whose streams are smallest at a fast zstd level, found with few whole trials.

    Every (temporal, spatial) choice is ranked under the ``fva`` and ``avf`` layouts by a trial
    of every few of its frames (``pipeline/plancost.py``), the best ``SEARCH_TRIALS`` are
    compressed whole, then the winner under each of the six layouts; affine is fitted only where
    its bit cost may win.

    The same sampled payloads are also ranked as bit planes, which favour other plans (level 3
    ranks byte planes as level 19 does, but not bit planes against byte planes). Bit planes'
    best is the plan's ``rival`` when it is another plan and smaller as bit planes, whole:
    ``encode_chunk`` then stores it as bit planes and the plan as byte planes, and keeps the
    smaller chunk (dance at 1e-3 4.5% smaller, samba 1.6%, cesiumman at 1e-4 2%).
    """
    trial, bits = SEARCH_CODINGS
    inter = lattice.shape[0] - 1
    plans, by_bits = [], []
    for temporal, residuals, side, extra in _candidates(lattice, forest, predictors, gate=True):
        side_bytes = sum(len(trial.encode(v)) for v in side.values())
        for mode in SPATIAL_MODES:
            coder = _InterCoder(lattice, forest, temporal, SpatialPredictor(mode), residuals)
            fixed = side_bytes + config_bytes([temporal.get_config(), coder.spatial.get_config()])
            for layout in SEARCH_LAYOUTS:
                data = coder.payload(layout)
                for ranking, codec, keep in ((plans, trial, SEARCH_TRIALS), (by_bits, bits, 1)):
                    size = sampled_size(data, inter, layout, fixed + _layout_bytes(layout), codec)
                    ranking.append(Plan(temporal, coder.spatial, layout, None, side, extra, size, fixed, coder))
                    ranking.sort(key=lambda p: _ranked(p.size, p.spatial.mode))  # stable: first of equals
                    del ranking[keep:]
                del data
    best, rival = _finalist(plans, trial), by_bits[0]
    if not _same_plan(rival, best):  # whole trials of more bit-plane plans: 1.5x the crowd's time
        rival.payload = rival.coder.payload(rival.layout)
        if len(bits.compress(rival.payload)) < len(bits.compress(best.payload)):
            best.rival = rival
        else:
            rival.payload = None
    return best


def _finalist(plans: list, trial) -> Plan:
    """The smallest of ``plans`` compressed whole by ``trial``, then under each layout, with its
    payload (only the best one is kept: bounded memory on large meshes)."""
    best = None
    for plan in plans:
        data = plan.coder.payload(plan.layout)
        plan.size = len(trial.compress(data)) + plan.side_size + _layout_bytes(plan.layout)
        if best is None or _ranked(plan.size, plan.spatial.mode) < _ranked(best.size, best.spatial.mode):
            if best is not None:
                best.payload = None
            best, best.payload = plan, data
        del data
    tried = best.layout
    for vertices, axes in itertools.product(VERTEX_ORDERS, AXES):
        layout = ResidualLayout(vertices, axes)
        if layout != tried:  # whole trials: a sample of vertices hides repeats far apart (crowds)
            data = best.coder.payload(layout)
            n = len(trial.compress(data)) + best.side_size + _layout_bytes(layout)
            if n < best.size:
                best.layout, best.payload, best.size = layout, data, n
            del data  # not alive while the next layout's payload is built
    return best


def _same_plan(a: Plan, b: Plan) -> bool:
    return a.temporal == b.temporal and a.spatial == b.spatial and a.layout == b.layout


FAST_LAYOUTS = tuple(ResidualLayout("native", axes) for axes in AXES)
FAST_HEAD_FRAMES = 8
# linear: a frame decodes alone by summing (random access); parent first, so that ties (static
# and tiny meshes) take the chain's default mode, which the metadata leaves out (14 bytes)
FAST_SPATIAL_MODES = ("parent", "none")


def _probe_window(frames: int) -> tuple:
    """(the slice of the ``FAST_HEAD_FRAMES`` + 1 frames in the middle of a chunk of ``frames``,
    its inter frames): what the probes read (a shot's first frames are often a held pose)."""
    head = min(frames - 1, FAST_HEAD_FRAMES)
    start = (frames - 1 - head) // 2
    return slice(start, start + head + 1), head


def _lattice_orders(predictors, frames: int) -> list:
    """The temporal orders of the allowed lattice predictors (delta 1, velocity 2) for a chunk
    of ``frames`` (velocity needs two frames before the one it predicts)."""
    return [o for o, name in ((1, "delta"), (2, "velocity")) if name in predictors and (o == 1 or frames > 2)]


def _fast_plan(lattice: np.ndarray, forest: SpanningForest, predictors, entropy, codings=None, only=None,
               by_trial: bool = False) -> Plan:
    """Plan for speed: predictors by the exact bit cost of ``FAST_HEAD_FRAMES`` inter frames in
    the middle of the chunk (no affine, no rounded-mean spatial mode, whose decoding is frame by
    frame), then the layout by compressing those frames alone under each with the last of
    ``codings`` (by default byte and bit planes at ``entropy``'s settings), then the smallest of
    ``codings`` under that layout. (The first frames mislead where a shot opens on a held pose:
    samba's fast file was 1.22x its middle-frames plan's at 1e-3.) ``only``: one (temporal
    order, spatial mode) instead of the ranking (the predictors lattice points were chosen for).
    ``by_trial``: the predictors ranked by compressing those frames with the last coding under
    the first layout instead (exact bit costs miss the repeats zstd finds: on the bench's
    crowd, copies of one walker, no spatial prediction costs more bits than parent prediction
    and is 16% smaller at level 9)."""
    frames = lattice.shape[0]
    orders = _lattice_orders(predictors, frames)
    if not orders:
        return _best_plan(lattice, forest, predictors)
    frames_window, head = _probe_window(frames)
    window = lattice[frames_window]
    pairs = [(o, m) for o in orders for m in FAST_SPATIAL_MODES] if only is None else [only]
    coders = [_InterCoder(window, forest, TemporalPredictor(o), SpatialPredictor(m)) for o, m in pairs]
    codings = codings or entropy_codecs(entropy)
    tried = None  # the probe's trial under the first layout: the layout search's first try
    if by_trial and len(coders) > 1:
        for c in coders:  # one trial held at a time, the best one kept
            data = c.payload(FAST_LAYOUTS[0])
            packed = codings[-1].compress(data)
            if tried is None or len(packed) < len(tried[1]):  # first of equals: deterministic
                probe, tried = c, (data, packed)
            del data, packed
        width = int(tried[0][0])  # its codes' byte width
    else:
        probe = min(coders, key=lambda c: c.cost(head))  # first of equals: deterministic
        width = probe.widths.get(head, 2)  # the probe's width, known from its cost
    del coders  # on numpy each holds its window's residuals
    whole = window.shape[0] == frames  # a chunk of at most FAST_HEAD_FRAMES inter frames: probed whole
    coder = probe if whole else _InterCoder(lattice, forest, probe.temporal, probe.spatial)
    # the layout by the last coding (bit planes: compressed 3-4x faster than byte planes at
    # level 1), then every coding under that layout alone
    best = None
    for lay in FAST_LAYOUTS:
        if tried is not None and lay == FAST_LAYOUTS[0]:
            data, packed = tried
        else:
            data = probe.payload(lay, width)
            packed = codings[-1].compress(data)
        size = len(packed) + _layout_bytes(lay)
        if best is None or size < best[0]:  # first of equals: deterministic
            best = size, lay, data, packed
        del data, packed
    _, layout, data, packed = best
    tried = None
    coded = [c.compress(data) for c in codings[:-1]] + [packed]  # the last's: known
    pick = min(range(len(coded)), key=lambda i: len(coded[i]))  # first of equals: byte planes
    width = int(data[0])  # the head's width: most often the whole chunk's too
    del best, packed
    # a whole probe's payload and its compression are the plan's: not built again. The coder
    # is not kept: it holds the lattice (the default effort moves it to the chosen points
    # while this plan waits) and, on numpy, the whole chunk's int64 residuals
    payload = data if whole else coder.payload(layout, width)
    del data
    return Plan(coder.temporal, coder.spatial, layout, payload, {}, {}, entropy=codings[pick],
                packed=coded[pick] if whole else None)


def entropy_codecs(entropy: ZstdResidualCodec) -> tuple:
    """The inter stream's entropy codings tried: byte planes (first of equals) and bit planes,
    at ``entropy``'s zstd settings."""
    return entropy, ZstdBitPlanesCodec(entropy.level, entropy.long_distance)


SEARCH_CODINGS = entropy_codecs(ZstdResidualCodec(SEARCH_LEVEL))  # what trials compress with


# From this payload size on the probed efforts' zstd also matches repeats up to 128 MiB apart
# (crowds of one character); below it they would mostly fall within level 1's 512 KiB window
# anyway, and long-distance matching costs 20-60% more time.
LONG_DISTANCE_BYTES = 4 << 20
# ... and the default effort also tries this level on them, without long-distance matching,
# keeping the smaller: the bench's crowd 0.51 -> 0.37 bpvf at the same speed at level 6 with
# it; a chunk of the crowd's at 6 is 199,954 bytes with it, 197,577 without (in half the
# time), 186,309 at 9 without (as fast as 6 with it). On the classic meshes' smaller payloads
# level 3 and 6 were never smaller than 1, and 5-10% slower.
DEEPER_LEVEL = 9
# ... unless level 1 made the payload 2^10 times smaller already: it can then save at most
# those few bytes (the crowd's exact repeat of its base, 15 MB: 478 bytes at 1, 479 at 9 in
# 22 ms); small payloads (``SMALL_PAYLOAD_LEVEL``) are tried deeper whatever their ratio
DEEPER_RATIO_BITS = 10
# Their keys are stored at this level (``key_coding``): a key of the crowd's is 34,005 bytes at
# level 3, 26,076 at 9 in 23 ms, 22,393 at 12 in 20 ms (15: 19,365 in 65 ms; 19: 16,654 in 206).
LARGE_KEY_LEVEL = 12
# Below this payload size the default effort also tries ``SMALL_PAYLOAD_LEVEL``, keeping the
# smaller: a few milliseconds a chunk (4.5 ms for 175 KiB), and repeats that level 1 misses
# (the sample's rigid parts at 1e-4: 13,417 -> 10,953 bytes; level 19: 10,905 in 17 ms)
SMALL_PAYLOAD_BYTES = 256 << 10
SMALL_PAYLOAD_LEVEL = 15


def deeper_level(size: int, effort: str, level: int):
    """The zstd level the default effort also tries on a payload of ``size`` bytes stored at
    ``level``, or None."""
    if effort != "default":
        return None
    if size < SMALL_PAYLOAD_BYTES:
        deeper = SMALL_PAYLOAD_LEVEL
    elif size >= LONG_DISTANCE_BYTES:
        deeper = DEEPER_LEVEL
    else:
        return None
    return deeper if level < deeper else None


def stored_inter(payload, entropy: ZstdResidualCodec, effort: str, chosen=None, packed=None) -> tuple:
    """(codec, bytes) of an inter stream as stored: through ``chosen`` (the coding the fast
    effort's probe picked) if given, else byte or bit planes at ``entropy``'s level, whichever
    zstd makes smaller. Both are compressed whole: no cheaper trial ranks them (zstd 19 finds
    byte repeats that level 3 and frame samples miss, up to 17% apart on the classic
    sequences), and bit planes compress 3-5x faster than byte planes at level 19. The probed
    efforts (``pipeline.choices.PROBED``) add long-distance matching from
    ``LONG_DISTANCE_BYTES`` of payload on; the default effort also tries each coding at
    ``deeper_level`` where it has one. A payload of None (no values: one frame, or no
    vertices) is an empty stream, as FORMAT.md has it.
    ``packed``: the payload through ``chosen`` already (the fast probe's, when it was whole)."""
    if payload is None:
        return entropy, b""
    if effort in PROBED and len(payload) >= LONG_DISTANCE_BYTES:
        entropy, chosen = (dataclasses.replace(c, long_distance=True) if c is not None else None
                           for c in (entropy, chosen))
        packed = None  # not through that coding
    codings = [chosen] if chosen is not None else list(entropy_codecs(entropy))
    coded = [(c, packed if packed is not None and c is chosen else c.compress(payload)) for c in codings]
    deeper = deeper_level(len(payload), effort, entropy.level if chosen is None else chosen.level)
    squeezed = deeper == DEEPER_LEVEL and min(len(b) for _, b in coded) <= len(payload) >> DEEPER_RATIO_BITS
    if deeper is not None and not squeezed:
        coded += [(d, d.compress(payload)) for d in (dataclasses.replace(c, level=deeper, long_distance=False)
                                                     for c in codings)]
    return min(coded, key=lambda cd: len(cd[1]))  # first of equals: the probe's, then the lower level


def encode_key(lattice0: np.ndarray, ctx: ChainContext, intra, layout, entropy) -> tuple:
    """(key stream descriptor codecs, bytes) of the keyframe under ``intra``."""
    codecs = [c.get_config() for c in (intra, layout, entropy)]
    return codecs, encode_stream(codecs, lattice0[None], ctx)


def key_coding(entropy: ZstdResidualCodec, effort: str, values: int, chunk_values: int) -> ZstdResidualCodec:
    """The entropy coding of the keyframe (``values`` lattice values) of a chunk of
    ``chunk_values``, at ``entropy``'s for its inter stream. The default effort holds a key to
    the small chunks' rule (``stored_level``) on its own, as its time is that of a small chunk
    (the sample's keys at 1e-4: 3,023 -> 2,616 bytes; no key of the classic meshes is that
    small), and a large chunk's key (``LONG_DISTANCE_BYTES`` values or more) to
    ``LARGE_KEY_LEVEL``, a key being one frame of it."""
    level = entropy.level
    if effort == "default":
        level = stored_level(level, values)
        level = max(level, LARGE_KEY_LEVEL) if chunk_values >= LONG_DISTANCE_BYTES else level
    return dataclasses.replace(entropy, level=level) if level != entropy.level else entropy


KEY_CODINGS = (TreeDeltaIntra(), RawIntra())  # first of equals wins: deterministic


def _smallest_key(lattice0: np.ndarray, forest: SpanningForest, layout, entropy) -> tuple:
    """(key chain, key stream): tree-delta or the raw lattice (the baseline's keyframe),
    whichever costs fewer bytes, its chain's metadata included."""
    ctx = ChainContext(forest)
    coded = [encode_key(lattice0, ctx, intra, layout, entropy) for intra in KEY_CODINGS]
    return min(coded, key=lambda c: len(c[1]) + config_bytes(c[0]))


# Bytes a chunk costs beyond its streams: record framing (28), its stream descriptors and the
# rest of its metadata (490-530 B for bounded chunks of small meshes, measured on files of this
# version) and its index entry (~85).
CHUNK_OVERHEAD = 630


def trial_bytes(points, forest: SpanningForest, tolerance: float | None, predictors=PREDICTORS) -> int:
    """What coding ``points`` as one chunk costs, for the keyframe decision: the streams of the
    fast plan (exact bit cost, then layout by trial) at the search level, the smaller key, and
    the per-chunk overhead (``points``: as ``encode_chunk``'s). The ranking of split against
    unsplit at this level follows the stored level's (they differ by the same context the
    coder loses either way) for byte planes only: bit planes lose little from zstd 19 to 3 and
    byte planes much, so trials that mix them cut where the stored file does not gain (dance
    at 1e-2: 5 chunks instead of 4, 1.2% larger)."""
    lattice = quantize_points(_as_frames(points), tolerance)[1]
    trial = ZstdResidualCodec(SEARCH_LEVEL)
    size = CHUNK_OVERHEAD
    if lattice.shape[0] > 1:
        plan = _fast_plan(lattice, forest, predictors, trial, codings=(trial,))
        size += len(plan.packed if plan.packed is not None else trial.compress(plan.payload)) + plan.side_size
        layout = plan.layout
    else:
        layout = ResidualLayout()
    return size + len(_smallest_key(_wide(lattice[0]), forest, layout, trial)[1])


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


def inter_descriptors(count: int, vertices: int, quantizer, temporal, spatial, layout, entropy, segments=None,
                      key_chain=None, inter_entropy=None, reference=None) -> list:
    """The streams of a bounded chunk: its points (inter, through ``inter_entropy`` if given,
    and ``reference`` after the quantiser if given), the keyframe (``key_chain``: its codec
    configs, tree-delta by default), and for a predictor with side data (affine) its labels
    and parameters (through ``entropy``)."""
    head = (quantizer,) if reference is None else (quantizer, reference)
    out = [{"name": "inter", "shape": [count, vertices, 3],
            "codecs": [c.get_config() for c in (*head, temporal, spatial, layout, inter_entropy or entropy)]},
           {"name": "key", "shape": [1, vertices, 3],
            "codecs": key_chain or [c.get_config() for c in (TreeDeltaIntra(), layout, entropy)]}]
    if segments is not None:
        out += [{"name": "labels", "shape": [vertices], "codecs": [entropy.get_config()]},
                {"name": "params", "shape": [count - 1, segments, 3, 4], "codecs": [entropy.get_config()]}]
    return out


def encode_chunk(points, forest: SpanningForest, tolerance: float | None,
                 zstd_level: int, predictors=PREDICTORS, effort: str = "default", narrow: bool = True,
                 reference=None, weld_small: bool | None = None) -> EncodedChunk:
    """``points``: (N, V, 3) float32, or a list of N (V, 3) frames (not copied into one
    array). ``tolerance`` None means lossless. ``effort`` (``pipeline.choices``): "best" plans
    by zstd trials over the nearest and the chosen lattice points; "default" takes the fast
    probe's plan (exact bit costs) over the points chosen for the probe's best predictors;
    "fast" the probe's plan over the nearest points. ``narrow`` False: an int64 lattice whatever
    the range (the same bytes; tests compare the two).

    Peak memory is the lattice and a few payloads while planning, then the finalists' payloads
    (one, or two with a bit-plane rival, each beside its payload over the chosen lattice where
    trials do not tell them apart) and the zstd context: the points are dropped (pass them as
    the only reference to release them) once quantised by the fast effort, lossless coding and
    points not float32 (they keep the nearest lattice points), once the lattice points are
    chosen (``pipeline/rdo.py``) otherwise, and the lattice before the final compression.

    ``reference``: (the track's frame index each frame is coded against, those frames' decoded
    float32 points: (N, V, 3) or N (V, 3) frames): the chunk codes its lattice minus theirs (``animz.reference``),
    taking a referenced point wherever it is within the bound, without welding or choosing.

    A chunk too small for the weld rule (fewer than ``weld.MIN_VERTICES`` vertices or
    ``weld.MIN_FRAMES`` frames) with copies of points (a small triangle soup, a shot of one
    or two frames) is coded welded and not, the smaller kept (``weld_small`` True or False:
    that one alone)."""
    points = _as_frames(points)
    if weld_small is None and reference is None and _small_with_copies(points):
        both = [encode_chunk(points, forest, tolerance, zstd_level, predictors, effort, narrow, weld_small=w)
                for w in (True, False)]
        return min(both, key=lambda c: len(c.body) + meta_bytes(c.meta))
    quantizer, lattice = quantize_points(points, tolerance, narrow)
    if effort != "best" and lattice.size < SMALL_CHUNK_VALUES:
        # planned by trials whatever the effort, as they are stored at zstd 19: the probe's few
        # middle frames mislead on so few (a 5-frame loop of 40 vertices at 1e-2: 600 body
        # bytes, against 336 by trials and the baseline's 565), and trials take a millisecond
        effort = "best"
    referenced = None
    if reference is None:
        max_err, sum_sq = _measure(quantizer, lattice, points, tolerance)
    else:  # the residuals to the referenced lattice are what the chain codes
        referenced = ReferenceCodec(tuple(int(f) for f in reference[0]), quantizer.get_config())
        lattice, (max_err, sum_sq) = referenced_residuals(quantizer, lattice, points, reference[1], tolerance)
    count, vertices = int(lattice.shape[0]), int(lattice.shape[1])
    # copies of one trajectory (split seams, soups): coded once
    welds = None if referenced is not None or weld_small is False else \
        weld_codes(lattice, points, **(SMALL_WELD if weld_small else {}))
    entropy = ZstdResidualCodec(stored_level(zstd_level, lattice.size))
    groups = None
    if welds is not None:
        lattice, forest, groups = weld(lattice, forest, welds)
    inner = int(lattice.shape[1])  # the vertices the streams code
    chosen = []
    probed = effort in PROBED
    # the rule bounds the float32 points it reads: float64 ones lie between them
    if effort in CHOOSING and referenced is None and tolerance is not None and count > 1 and vertices \
            and _float32(points):
        chosen = _chosen_points(points, lattice, quantizer, tolerance, forest, groups, predictors, quick=probed)
    del points
    floor = None
    if probed and referenced is None and count > 1 and vertices and lattice.size < FLOOR_PLAN_VALUES \
            and "delta" in predictors:
        # the simple baseline's own plan (delta, no spatial prediction, nearest points) beside
        # the probe's, the smaller kept: on a small chunk the repeats zstd finds decide, which
        # the probe's frames and bit costs cannot show (13-frame loops, 1e-2: of 2,500
        # vertices, parent prediction on bit planes 15,824 bytes, the baseline 15,521; of 600
        # at 1e-3 under fast, 8,738 against 8,394, none on byte planes 4,784)
        floor = _fast_plan(lattice, forest, predictors, entropy, only=(1, "none"))
        floor.coder = floor.rival = None  # its payload alone: the lattice may move under it
    nearest = None
    if probed and chosen:
        # the chosen points, coded by the predictors they were chosen for, beside the fast plan
        # over the nearest points (exact repeats that the probe's frames did not show: the
        # sample's rigid parts at 1e-2 were 1.3x larger over chosen points), the smaller kept
        nearest = _fast_plan(lattice, forest, predictors, entropy, by_trial=effort == "default")
        rdo.move(lattice, chosen[0].codes)
        plan = _fast_plan(lattice, forest, predictors, entropy, only=(chosen[0].temporal.order, chosen[0].spatial.mode))
        plan.error, chosen = chosen[0].error, []
    elif lattice.shape[0] > 1 and vertices and referenced is not None and "delta" in predictors and not lattice.any():
        plan = _fast_plan(lattice, forest, predictors, entropy, only=(1, "none"))  # an exact repeat: all zeros
    elif lattice.shape[0] > 1 and vertices:
        plan = _fast_plan(lattice, forest, predictors, entropy, by_trial=effort == "default") if probed \
            else _best_plan(lattice, forest, predictors)
    else:
        plan = Plan(TemporalPredictor(1), SpatialPredictor("none"), ResidualLayout(), None, {}, {})
    finalists = [plan] + ([plan.rival] if plan.rival is not None else [])
    # each finalist stored as the planes that ranked it (byte planes' plan alone: the smaller of
    # byte and bit planes), the smaller chunk kept: as many zstd 19 passes as one plan takes
    codings = [plan.entropy] if len(finalists) == 1 else [entropy, ZstdBitPlanesCodec(entropy.level)]
    stored = list(zip(finalists, codings)) + ([(nearest, nearest.entropy)] if nearest is not None else [])
    del plan, finalists, nearest  # a finalist the chosen points replace goes (its payload, its coder's lattice)
    if chosen:
        stored = _with_chosen_points(stored, chosen, lattice, forest, entropy)
        del chosen
    if floor is not None:
        # byte planes, as the baseline's bytes, at a level that finds its repeats (level 1 does not)
        stored.append((floor, dataclasses.replace(entropy, level=max(entropy.level, SMALL_PAYLOAD_LEVEL))))
        del floor
    keys = {p.layout: None for p, _ in stored}  # the key's chain lists the layout
    key_entropy = key_coding(entropy, effort, int(lattice[0].size), int(lattice.size))
    for layout in keys:
        keys[layout] = _smallest_key(_wide(lattice[0]), forest, layout, key_entropy)
    del lattice
    for p, _ in stored:
        p.coder = p.rival = None  # they hold the lattice (and an affine plan's residuals)
    if count == 1:  # a keyframe alone: one stream, its points through the key's chain
        key_chain, key = keys[stored[0][0].layout]
        meta = {"count": 1, "vertices": inner,
                "streams": [{"name": "key", "shape": [1, inner, 3],
                             "codecs": [c.get_config() for c in (quantizer, referenced) if c] + list(key_chain)}]}
        body = pack_streams([key])
        if welds is not None:  # one frame of a soup (tried welded: ``weld_small``)
            meta, body = welded_chunk(meta, body, welds, entropy)
        return EncodedChunk(meta=meta, body=body, max_error=max_err, sum_sq_error=sum_sq)
    coded = [(p.error, _bounded_chunk(p, keys[p.layout], c, count, inner, quantizer, forest, entropy, effort,
                                      referenced)) for p, c in stored]
    error, (meta, body) = min(coded, key=lambda e_mb: len(e_mb[1][1]) + meta_bytes(e_mb[1][0]))  # an affine one's segmenter too
    if error is not None:
        max_err, sum_sq = error
    if welds is not None:
        meta, body = welded_chunk(meta, body, welds, entropy)
    return EncodedChunk(meta=meta, body=body, max_error=max_err, sum_sq_error=sum_sq)


SMALL_WELD = {"min_vertices": 4, "min_frames": 1}  # weld_codes' limits for a chunk tried welded


def _small_with_copies(points) -> bool:
    """Whether ``points`` (frames) is a chunk too small for the weld rule (too few vertices or
    frames), with points that are copies of others all along (bit for bit)."""
    if not len(points) or (points[0].shape[0] >= MIN_WELD_VERTICES and len(points) >= MIN_WELD_FRAMES):
        return False
    bits = np.stack([np.asarray(f, np.float32).view(np.int32) for f in points])
    return weld_codes(bits, **SMALL_WELD) is not None  # (its own limits refuse the tiniest)


def referenced_residuals(quantizer, lattice, points, reference, tolerance: float | None) -> tuple:
    """(what the chain codes for a chunk coded against ``reference``, the referenced frames'
    float32 points, (N, V, 3) or N (V, 3) frames: its lattice minus theirs, each vertex of a
    frame first put on its referenced frame's lattice point wherever that decodes within
    ``tolerance`` of it (None, lossless: the exact lattice), so that an exact or near repeat is
    zeros; (max error, summed squared error) of the points that lattice decodes to). A frame
    at a time, in place: no chunk-sized temporaries. Where the two points are one, the
    nearest, it is within the bound already: only the others are measured. int32 where
    ``lattice`` is and twice the referenced points' reach fits (the difference then does too;
    the kernels widen each value: the same bytes)."""
    frames = list(reference)
    if len(frames) != lattice.shape[0] or any(np.shape(f) != lattice.shape[1:] for f in frames):
        raise ValueError(f"{len(frames)} referenced frames for a chunk of {lattice.shape}")
    narrow = lattice.dtype == np.int32 and isinstance(quantizer, UniformQuantizer) and native.available() and \
        _float32(frames) and 2 * max(max_abs_finite_frames(frames)[0], 1.0) / quantizer.step < INT32_REACH
    lattice = lattice if narrow else _wide(lattice)
    max_err = sum_sq = 0.0
    for f, frame in enumerate(frames):
        under = native.quantize(frame, quantizer.step, np.int32) if narrow else \
            np.asarray(quantizer.encode(np.asarray(frame)[None]), np.int64)[0]
        if tolerance is not None:
            ne = under != lattice[f]  # .any(-1) over 3 columns is 6x slower than or-ing them
            other = np.flatnonzero(ne[:, 0] | ne[:, 1] | ne[:, 2])
            if other.size:
                near = vertex_errors(quantizer.decode(under[other]), np.asarray(points[f])[other]) <= tolerance
                lattice[f][other[near]] = under[other[near]]
        error = _measure(quantizer, lattice[f:f + 1], [points[f]], tolerance)
        max_err, sum_sq = max(max_err, error[0]), sum_sq + error[1]
        lattice[f] -= under
    return lattice, (max_err, sum_sq)


# Chunks of fewer lattice values are stored at zstd 19 (or the level asked for, if higher)
# whatever the effort: 19 is their chain's default level, which their metadata then leaves
# out (a level 1 inter and key chain cost 26 bytes more, the floor's margin on 3-vertex
# chunks), and compressing 16 KiB at 19 takes about a millisecond.
SMALL_CHUNK_VALUES = 1 << 12


def stored_level(level: int, values: int) -> int:
    """The zstd level of a chunk of ``values`` lattice values asked to store at ``level``."""
    return max(level, 19) if values < SMALL_CHUNK_VALUES else level


@dataclass
class ChosenPoints:
    """The lattice points ``pipeline/rdo.py`` keeps for one (temporal, spatial) choice, as codes
    (one byte a vertex and frame: the points can go before planning), and their errors."""
    temporal: TemporalPredictor
    spatial: SpatialPredictor
    codes: np.ndarray
    error: tuple  # (max, summed squared) over the chunk's points


CHOSEN_CANDIDATES = 2  # predictor choices whose points are chosen over the whole chunk
QUICK_TRIAL = ZstdBitPlanesCodec(1)  # how the default effort ranks its choices: as it stores them


def _chosen_points(points, lattice, quantizer, tolerance: float, forest, groups, predictors, quick: bool = False):
    """The chosen points for the ``CHOSEN_CANDIDATES`` lattice predictor choices whose residuals
    over them cost the fewest bits on ``FAST_HEAD_FRAMES`` inter frames in the middle of the
    chunk (the fast probe's window; the mean mode ranked as ``_ranked`` has it); none when no
    lattice predictor is allowed or the best does not pay on those frames (``_chosen_pays``).
    ``groups``: each point's lattice row in a welded chunk. ``quick`` (the default effort): the
    best choice alone, among delta and velocity with parent prediction, ranked by
    ``QUICK_TRIAL``."""
    frames = lattice.shape[0]
    orders = _lattice_orders(predictors, frames)
    if not orders:
        return []
    members = None if groups is None else rdo.members_of(int(lattice.shape[1]), groups)
    window, head = _probe_window(frames)
    ranked = []  # (cost, index, order, mode, codes over the window)
    # quick: the parent mode alone (the fast probe's bit costs put "none" first on some of
    # chicken's chunks, 1.4% larger whole), the order by a trial of the stored coding (bit costs
    # put velocity first on a chunk of cow at 1e-3, 4% larger whole)
    modes = ("parent",) if quick else SPATIAL_MODES
    for order, mode in itertools.product(orders, modes):
        codes = rdo.choose_lattice(points[window], lattice[window], quantizer.step, tolerance, forest, order, mode,
                                   members)[0]
        coder = _InterCoder(rdo.apply(lattice[window], codes), forest, TemporalPredictor(order), SpatialPredictor(mode))
        size = len(QUICK_TRIAL.compress(coder.payload(SEARCH_LAYOUTS[0]))) if quick else \
            _ranked(coder.cost(head), mode)
        ranked.append((size, len(ranked), order, mode, codes))
    ranked.sort(key=lambda r: r[:2])  # first of equals: the product's order
    if not _chosen_pays(lattice[window], ranked[0][4], forest, *ranked[0][2:4]):
        return []
    first = lattice[:1] if groups is None else np.take(lattice[:1], groups, axis=1)
    first_err, first_sq = _measure(quantizer, first, points[:1], tolerance)  # frame 0 keeps the nearest points
    out = []
    for _, _, order, mode, _ in ranked[:1 if quick else CHOSEN_CANDIDATES]:
        codes, max_err, sum_sq = rdo.choose_lattice(points, lattice, quantizer.step, tolerance, forest, order, mode,
                                                    members)
        out.append(ChosenPoints(TemporalPredictor(order), SpatialPredictor(mode), codes,
                                (max(max_err, first_err), sum_sq + first_sq)))
    return out


def _chosen_pays(lattice, codes, forest, order: int, mode: str) -> bool:
    """Whether the probe's best choice over its chosen points (``codes`` of ``lattice``, the
    probe's frames) beats the nearest points there at the search level, byte or bit planes
    whichever is smaller: bit costs do not see the exact repeats zstd finds in the nearest
    points' residuals (the bench's crowd of one character: its chosen points were 1.6-3.6x
    larger), and choosing over the whole chunk costs more than planning it."""
    layout = SEARCH_LAYOUTS[0]
    sizes = []
    for lat in (lattice, rdo.apply(lattice, codes)):
        data = _InterCoder(lat, forest, TemporalPredictor(order), SpatialPredictor(mode)).payload(layout)
        sizes.append(min(len(c.compress(data)) for c in SEARCH_CODINGS))
    return sizes[1] < sizes[0]


# The plan over the chosen points replaces the finalists over the nearest points where whole
# trials at the search level put it this much smaller than each of them in both codings, is
# dropped where they put it this much larger, and is stored beside them otherwise (zstd 19
# finds byte repeats in the nearest points' residuals that level 3 misses: chicken at 1e-2 has
# chunks 2.4% apart at level 19 that level 3 puts 25% apart the other way).
CHOSEN_MARGIN = 0.03


def _with_chosen_points(stored: list, chosen: list, lattice, forest, entropy) -> list:
    """``stored`` ((plan, coding) pairs over the nearest points; coding None: the smaller of
    byte and bit planes) with the plan over the ``chosen`` points that trials make smallest,
    under the layout of one of them, instead of them or beside them as trials say
    (``CHOSEN_MARGIN``); ``entropy``: the stored zstd level's byte planes."""
    layouts = list(dict.fromkeys(p.layout for p, _ in stored))
    trials = SEARCH_CODINGS
    best = None  # (trial bytes per coding, chosen points, layout): payloads are not kept (memory)
    for c in chosen:
        with rdo.moved(lattice, c.codes):  # in place: no second lattice
            coder = _InterCoder(lattice, forest, c.temporal, c.spatial)
            for layout in layouts:
                payload = coder.payload(layout)
                sizes = [len(trial.compress(payload)) for trial in trials]
                del payload
                if best is None or min(sizes) < min(best[0]):  # first of equals: the probe's order
                    best = sizes, c, layout
            del coder
    twin_sizes, c, layout = best
    with rdo.moved(lattice, c.codes):
        twin = Plan(c.temporal, c.spatial, layout, _InterCoder(lattice, forest, c.temporal, c.spatial).payload(layout),
                    {}, {}, error=c.error)
    pairs = []  # per coding: (its index, the twin's trial bytes, the nearest finalists' best)
    for i, trial in enumerate(trials):
        rivals = [p for p, coding in stored if coding is None or type(coding) is type(trial)]
        if rivals:
            pairs.append((i, twin_sizes[i], min(len(trial.compress(p.payload)) for p in rivals)))
    verdict = chosen_verdict([m for _, m, _ in pairs], [n for _, _, n in pairs])
    if verdict != "both":
        return [(twin, None)] if verdict == "chosen" else stored
    # beside them, as the planes its own trials make smaller: one more zstd 19 pass, not two
    pick = min(pairs, key=lambda imn: imn[1])[0]  # first of equals: byte planes
    return stored + [(twin, entropy_codecs(entropy)[pick])]


def chosen_verdict(mine: list, near: list) -> str:
    """"chosen" where the trial bytes over the chosen points are ``CHOSEN_MARGIN`` below the
    nearest points' in every coding, "nearest" where that far above, else "both" (store both
    and keep the smaller): the rule of point and attribute chunks alike."""
    if all(m < n * (1 - CHOSEN_MARGIN) for m, n in zip(mine, near)):
        return "chosen"
    if all(n < m * (1 - CHOSEN_MARGIN) for m, n in zip(mine, near)):
        return "nearest"
    return "both"


def welded_chunk(meta: dict, body: bytes, welds: np.ndarray, entropy) -> tuple:
    """(metadata, body) of a chunk coded on its welded vertices, as the chunk of all of them:
    the points' chain begins with ``animz.weld``, whose ``welds`` stream goes last."""
    streams = [dict(s) for s in meta["streams"]]
    points = streams[0]
    streams[0] = {**points, "shape": [points["shape"][0], int(welds.size), *points["shape"][2:]],
                  "codecs": [WeldCodec(int(points["shape"][1])).get_config(), *points["codecs"]]}
    streams.append({"name": "welds", "shape": [int(welds.size)], "codecs": [entropy.get_config()]})
    data = unpack_streams(body, len(meta["streams"])) + [encode_stream(streams[-1]["codecs"], welds, ChainContext())]
    return {**meta, "vertices": int(welds.size), "streams": streams}, pack_streams(data)


def _bounded_chunk(plan: Plan, key: tuple, chosen, count: int, vertices: int, quantizer, forest, entropy,
                   effort: str, reference=None) -> tuple:
    """(metadata, body) of a bounded chunk under ``plan``: the inter stream is its payload (what
    the chain's encode gives, tests/test_chain.py) through ``chosen`` (None: the smaller of byte
    and bit planes, ``stored_inter``), the key the smaller of its codings; the others are the
    side data its predictor wrote, each through its own chain. The payload is released."""
    key_chain, key_bytes = key
    payload, plan.payload = plan.payload, None
    packed, plan.packed = (plan.packed if chosen is plan.entropy else None), None
    plan.entropy, inter = stored_inter(payload, entropy, effort, chosen, packed)  # no points: no payload, no bytes
    del payload
    descriptors = inter_descriptors(count, vertices, quantizer, plan.temporal, plan.spatial, plan.layout, entropy,
                                    plan.meta.get("segments"), key_chain, plan.entropy, reference)
    ctx = ChainContext(forest, arrays=plan.side)
    data = [inter, key_bytes] + [encode_stream(d["codecs"], ctx.stream(d["name"]), ctx) for d in descriptors[2:]]
    return {"count": count, "vertices": vertices, "streams": descriptors, **plan.meta}, pack_streams(data)


def referenced_frames(meta: dict) -> list:
    """The track's frame indices a chunk is coded against (``animz.reference``), in its order."""
    frames = (find_codec(meta, (ReferenceCodec.codec_id,)) or {}).get("frames")
    return [f for f in frames if isinstance(f, int) and not isinstance(f, bool)] if isinstance(frames, list) else []


def references_others(meta: dict) -> bool:
    """Whether a chunk is coded against frames of other chunks (``animz.reference``)."""
    return find_codec(meta, (ReferenceCodec.codec_id,)) is not None


def open_chunk(meta: dict, body: bytes, forest: SpanningForest, shape=None, reference=None):
    """(the first stream's descriptor, its bytes, the chain context holding the others);
    ``shape``: what the first stream must decode to (default: the (N, V, 3) points);
    ``reference``: the track's earlier frames by index (``animz.reference``)."""
    count, vertices = meta["count"], meta["vertices"]
    shape = [count, vertices, 3] if shape is None else list(shape)
    if forest.order.size != vertices:
        raise FormatError(f"chunk has {vertices} vertices but its topology has {forest.order.size}")
    descriptors, names = chunk_descriptors(meta)
    if len(set(names)) != len(names) or set(names) != {d.get("name") for d in descriptors}:
        raise FormatError("chunk stream names do not match its stream descriptors")
    if descriptors[0].get("shape") != shape:
        raise FormatError(f"chunk's first stream has shape {descriptors[0].get('shape')}, expected {shape}")
    for d in descriptors:
        if isinstance(d.get("codecs"), list):
            check_lattice(d["codecs"])
    data = dict(zip(names, unpack_streams(body, len(names))))
    ctx = ChainContext(forest, meta.get("times"), descriptors, data, reference=reference)
    return descriptors[0], data[descriptors[0]["name"]], ctx


def decode_chunk_stream(meta: dict, body: bytes, forest: SpanningForest, name: str, reference=None):
    """The decoded array of one of the chunk's side streams (e.g. ``labels``), None if it has none."""
    points, _, ctx = open_chunk(meta, body, forest, reference=reference)
    if not ctx.has(name):
        return None
    value = ctx.stream(name)
    weld = next((c for c in points["codecs"] if c.get("id") == WeldCodec.codec_id), None)
    if weld is not None and name == "labels":  # per welded vertex: each vertex gets its group's
        value = WeldCodec.from_config(weld).per_vertex(value, ctx, name)
    return value


def decode_chunk_frame(meta: dict, body: bytes, forest: SpanningForest, index: int, reference=None) -> np.ndarray:
    """Frame ``index`` of one chunk alone, (V, 3) float32 (through the fused kernel, delta and
    velocity chunks sum the residuals before it instead of rebuilding those frames)."""
    if not (0 <= index < meta["count"]):
        raise IndexError(f"frame {index} is outside the chunk's {meta['count']} frames")
    return _points(decode_stream(*open_chunk(meta, body, forest, reference=reference), frame(index)))


def decode_chunk_frames(meta: dict, body: bytes, forest: SpanningForest, reference=None) -> list:
    """The chunk's frames as separate (V, 3) float32 arrays (sequential reading: no copies)."""
    return _points(decode_stream(*open_chunk(meta, body, forest, reference=reference), SEPARATE))


def decode_chunk(meta: dict, body: bytes, forest: SpanningForest, upto: int | None = None,
                 reference=None) -> np.ndarray:
    """(N, V, 3) float32 frames of one chunk; with ``upto``, only frames 0..upto (random access
    to an early frame skips the work for the later ones)."""
    return _points(decode_stream(*open_chunk(meta, body, forest, reference=reference),
                                 ALL if upto is None else through(upto)))


def _points(value):
    """The chunk's points are float32, whatever chain made them."""
    if any(np.asarray(v).dtype != np.float32 for v in (value[:1] if isinstance(value, list) else [value])):
        raise FormatError("chunk's first stream does not decode to float32 points")
    return value
