"""One attribute chunk: a keyframe interval of one attribute track, coded and decoded on its own.

Euclidean 3-vectors stored as float32 (curve and particle points, instancer positions,
velocities) are coded exactly like mesh points (``pipeline.chunk``), along the track's
neighbour forest. Every other kind has one chain, as point chunks have (``pipeline/chain.py``):
values --quantise by kind (octahedral unit vectors, smallest-three quaternions, per-component
uniform steps, float bits, integers)--> int64 lattice (N, V, W) --temporal (previous frame or
constant velocity; frame 0 is the ``key`` stream: tree-delta along the forest)--> --spatial
(parent)--> --layout--> zstd planes; the (temporal, spatial, layout) choice is made by trial
compression, as for points. Unit normals (octahedral) are also coded over the lattice points,
within the angle bound, that the predictors guess (``pipeline/rdo.py``), where that is smaller.
Decoding is the runner's, whatever the chains are.
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.chain import ALL, ChainContext, decode_stream, encode_stream, frame
from pipeline import rdo
from pipeline.choices import CHOOSING
from pipeline.chunk import (SEARCH_CODINGS, SEARCH_LEVEL, chosen_verdict, encode_chunk, key_coding, open_chunk,
                            pack_streams, stored_inter, stored_level, welded_chunk)
from stages.components import ComponentQuantizer, FloatBitsQuantizer, IntegerQuantizer, step_for_absolute
from stages.entropy import ZstdResidualCodec, payload as entropy_payload
from stages.errors import FormatError, ToleranceError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import ResidualLayout
from stages.normal_length import OctahedralLengthQuantizer, length_error
from stages.octahedral import MAX_BITS, OctahedralQuantizer, angle_between, bits_for_angle, is_unit
from stages.quantize import max_abs_finite
from stages.quaternion import QuaternionQuantizer, bits_for_rotation, rotation_angle
from stages.spatial import SpatialPredictor
from stages.temporal import TemporalPredictor
from stages.weld import weld, weld_codes

POINT_LIKE = ("position", "vector")
_VECTOR_QUANTIZERS = (OctahedralQuantizer, QuaternionQuantizer)
SEARCH_FRAMES = 16
SMALL_LATTICE = 1 << 27  # residuals of order-2 temporal + parent spatial prediction stay within int32
SEARCH_LAYOUTS = (ResidualLayout("native", "fva"), ResidualLayout("native", "avf"))


def measure_frames(kind: str, quantizer, values: np.ndarray, lattice: np.ndarray | None = None) -> float:
    """Largest error of a chunk's round trip through ``quantizer`` in the kind's own terms
    (``error_in_own_terms``), one frame at a time (bounded memory); the codes go into
    ``lattice`` (``lattice_for``) when one is given."""
    worst = 0.0
    for original, decoded in _round_trip(quantizer, values, lattice):
        worst = max(worst, error_in_own_terms(kind, original, decoded))
    return worst


def _round_trip(quantizer, values: np.ndarray, lattice: np.ndarray | None):
    """(original, decoded) frames of ``values`` through ``quantizer``, the codes of frame f
    written to ``lattice[f]`` (when given) as ``quantize_frames`` writes them."""
    for f in range(values.shape[0]):
        frame = values[f:f + 1]
        codes = quantizer.encode(frame)
        if lattice is not None:
            lattice[f] = codes[0]
        yield frame[0], quantizer.decode(codes, None, frame.shape)[0]


def lattice_for(quantizer, values: np.ndarray, top: float | None = None) -> np.ndarray:
    """An empty (N, V, W) lattice for ``quantizer``'s codes of ``values``: int32 when every
    value and residual fits (half the memory of int64), else int64 (``top``: the values'
    largest finite magnitude, when the caller has it)."""
    width = quantizer.encoded_shape(values.shape)[2]
    scaled = isinstance(quantizer, (ComponentQuantizer, OctahedralLengthQuantizer))
    if scaled and top is None:
        top = _max_abs_finite(values)[0]
    small = isinstance(quantizer, _VECTOR_QUANTIZERS) or isinstance(quantizer, ComponentQuantizer) and \
        top / min(quantizer.steps) < SMALL_LATTICE - 1 or \
        isinstance(quantizer, OctahedralLengthQuantizer) and \
        2.0 * top / quantizer.length_step < SMALL_LATTICE - 1 or \
        isinstance(quantizer, IntegerQuantizer) and values.dtype.itemsize <= 2
    return np.empty(values.shape[:2] + (width,), np.int32 if small else np.int64)


def quantize_frames(quantizer, values: np.ndarray) -> np.ndarray:
    """(N, V, W) lattice (``lattice_for``), frame by frame (the kind transforms' float64
    temporaries stay one frame big)."""
    lattice = lattice_for(quantizer, values)
    for f in range(values.shape[0]):
        lattice[f] = quantizer.encode(values[f:f + 1])[0]
    return lattice


def _max_abs_finite(values: np.ndarray) -> tuple:
    """(largest magnitude, all finite), frame by frame (no chunk-sized temporaries)."""
    top, finite = 0.0, True
    for f in range(values.shape[0]):
        t, ok = max_abs_finite(values[f])
        top, finite = max(top, t), finite and ok
    return top, finite


def _lossless(dtype: str):
    if dtype.startswith(("int", "uint")) or dtype == "bool":
        return IntegerQuantizer(dtype)
    return FloatBitsQuantizer(dtype)


def _by_bits(cls, bits: int, dtype: str, values, kind, limit_deg):
    """(quantiser, measured error, its lattice) with the fewest bits from ``bits`` up whose
    measured error is within the bound, or (None, None, None). One lattice serves every
    trial (its dtype and width do not depend on the bits)."""
    lattice = None
    for b in range(bits, MAX_BITS + 1):
        q = cls(bits=b, dtype=dtype)
        if lattice is None:
            lattice = lattice_for(q, values)
        error = measure_frames(kind, q, values, lattice)
        if error <= limit_deg:
            return q, error, lattice
    return None, None, None


def _with_length(values: np.ndarray, angle: float, length: float, top: float):
    """(octahedral-length quantiser, measured angle, its lattice) with the fewest direction
    bits whose measured errors are within ``angle`` degrees and ``length``, or (None, None,
    None). The length step leaves half an output ulp per component; where the vector's
    rounding takes more, a step half as large is tried."""
    try:
        step = step_for_absolute(length, math.sqrt(3.0) * top, values.dtype.name)
    except ToleranceError:
        return None, None, None
    for s in (step, step / 2):
        lattice = None
        for bits in range(bits_for_angle(math.radians(angle)), MAX_BITS + 1):
            q = OctahedralLengthQuantizer(bits, s, values.dtype.name)
            if lattice is None:
                lattice = lattice_for(q, values, top)   # its dtype depends on the step, not the bits
            angle_off, length_off = measure_with_length(q, values, lattice)
            if length_off > length:
                break   # more direction bits do not shorten the length's error
            if angle_off <= angle:
                return q, angle_off, lattice
    return None, None, None


def measure_with_length(quantizer, values: np.ndarray, lattice: np.ndarray | None = None) -> tuple:
    """(largest angle in degrees, largest length error) of a round trip, frame by frame (the
    codes into ``lattice`` when given)."""
    worst_angle = worst_length = 0.0
    for original, decoded in _round_trip(quantizer, values, lattice):
        worst_angle = max(worst_angle, error_in_own_terms("unit_vector", original, decoded))
        worst_length = max(worst_length, length_error(original, decoded))
    return worst_angle, worst_length


def choose_quantizer(kind: str, bound: dict, values: np.ndarray, length: float | None = None):
    """(quantiser, measured error) for one chunk's values under the track's bound. Values a
    kind's coding cannot hold within the bound (non-finite or sub-resolution values, normals
    that are not unit length when ``length``, their length bound, is None) are kept exactly
    instead: the bound always holds. With ``length``, such normals are a direction within the
    angle and a length within ``length``."""
    quantizer, error, _ = _choose(kind, bound, values, length)
    return quantizer, error


def _choose(kind: str, bound: dict, values: np.ndarray, length: float | None):
    """``choose_quantizer``'s choice and the lattice its measurement wrote (None where
    nothing was measured: ``quantize_frames`` makes it)."""
    dtype = values.dtype.name
    lossless = _lossless(dtype)
    if bound.get("lossless") or isinstance(lossless, IntegerQuantizer):
        return lossless, 0.0, None
    top, finite = _max_abs_finite(values)
    if not finite:
        return lossless, 0.0, None
    if kind in ("unit_vector", "rotation") and values.ndim == 3 and values.shape[-1] == (3 if kind == "unit_vector" else 4):
        angle = float(bound["angle_deg"])
        rows = values.reshape(-1, values.shape[-1])
        q = None
        if is_unit(rows):
            if kind == "unit_vector":
                q, error, lattice = _by_bits(OctahedralQuantizer, bits_for_angle(math.radians(angle)), dtype, values, kind, angle)
            else:
                q, error, lattice = _by_bits(QuaternionQuantizer, bits_for_rotation(math.radians(angle)), dtype, values, kind, angle)
        elif kind == "unit_vector" and length is not None:
            q, error, lattice = _with_length(values, angle, length, top)
        return (q, error, lattice) if q is not None else (lossless, 0.0, None)
    limit = float(bound.get("tolerance", bound.get("absolute", 0.0)))
    per_component = limit / math.sqrt(max(values.shape[-1], 1)) if kind in POINT_LIKE and values.ndim == 3 else limit
    try:
        step = step_for_absolute(per_component, top, dtype)
    except ToleranceError:
        return lossless, 0.0, None
    components = values.shape[-1] if values.ndim == 3 else 1
    q = ComponentQuantizer(steps=(step,) * components, dtype=dtype)
    lattice = lattice_for(q, values, top)
    error = measure_frames(kind, q, values, lattice)
    if error > limit:
        return lossless, 0.0, None
    return q, error, lattice


def _best_plan(lattice: np.ndarray, forest: SpanningForest) -> tuple:
    """(temporal, spatial, layout) whose inter stream is smallest at a fast zstd level, over
    the chunk's first ``SEARCH_FRAMES`` inter frames (time and memory stay a fraction of the
    chunk's; attribute motion is as steady as the points' within an interval)."""
    return _ranked_plan(lattice, forest)[1:]


def _ranked_plan(lattice: np.ndarray, forest: SpanningForest) -> tuple:
    """(trial bytes, temporal, spatial, layout) of ``_best_plan``."""
    trial = ZstdResidualCodec(SEARCH_LEVEL)
    ctx = ChainContext(forest)
    best = None
    lattice = lattice[:SEARCH_FRAMES + 1]
    for order in ((1, 2) if lattice.shape[0] > 2 else (1,)):
        temporal = TemporalPredictor(order)
        residuals = temporal.encode(lattice)
        for mode in ("none", "parent"):
            spatial = SpatialPredictor(mode)
            coded = spatial.encode(residuals, ctx)
            for layout in SEARCH_LAYOUTS:
                size = len(trial.encode(layout.encode(coded, ctx)))
                if best is None or size < best[0]:
                    best = (size, temporal, spatial, layout)
            del coded
        del residuals
    return best


WELD_META_BYTES = 100  # the weld codec and the welds stream's descriptor in the chunk's metadata


def _welded_plan(lattice: np.ndarray, values: np.ndarray, forest: SpanningForest, unwelded: int):
    """(welds, welded forest, welded lattice, each vertex's group, plan) when the chunk's copies (faceVarying values
    of smooth vertices, equal in every corner; particles waiting at an emitter) coded once
    and the map of them cost fewer trial bytes than ``unwelded``; else None. zstd already
    codes a copy as a match, so the gain is the map's cost away from nothing (measured on
    small tracks: up to 19% larger welded by the point rule alone)."""
    welds = weld_codes(lattice, values)
    if welds is None:
        return None
    lattice, inner, groups = weld(lattice, forest, welds)
    size, *plan = _ranked_plan(lattice, inner)
    cost = size + len(ZstdResidualCodec(SEARCH_LEVEL).encode(welds)) + WELD_META_BYTES
    return (welds, inner, lattice, groups, plan) if cost < unwelded else None


def _planes(lattice, ctx, temporal, spatial, layout):
    """The inter stream's payload of ``lattice`` through (temporal, spatial, layout), the key
    put in ``ctx``; None for one frame (no inter values, no bytes)."""
    coded = lattice
    for codec in (temporal, spatial, layout):
        coded = codec.encode(coded, ctx)
    return entropy_payload(coded) if coded.size else None


def _chosen_directions(values, lattice, quantizer, angle_deg: float, forest, temporal, spatial, groups):
    """The octahedral lattice points within ``angle_deg`` of every value of their row that
    the chunk's predictors guess (``pipeline.rdo.choose_among``): the octahedral grid the bound
    allows is up to 2x finer than it needs (bits are whole), so a direction has neighbours
    within the bound. ``groups``: each value's lattice row in a welded chunk."""
    offsets = rdo.offsets_around(lattice.shape[2])
    member_ptr, members = rdo.members_of(lattice.shape[1], groups)
    chord = 2.0 * math.sin(math.radians(angle_deg * (1.0 - 1e-9)) / 2.0)  # the bound's, a little inside

    def errors(t, candidates):  # candidates[:, 0]: the nearest points
        return rdo.octahedral_errors(values[t], member_ptr, members, candidates[:, 0], offsets, quantizer, chord * chord)

    return rdo.choose_among(lattice, forest, temporal.order, spatial.mode, offsets, errors)


def _directions_error(kind: str, quantizer, values, lattice, groups) -> float:
    """The largest error of ``lattice`` against ``values`` in the kind's terms, as measured."""
    rows = lattice if groups is None else np.take(lattice, groups, axis=1)
    return max(error_in_own_terms(kind, values[t], quantizer.decode(rows[t:t + 1])[0]) for t in range(len(values)))


def _by_trials(plans: list, theirs: tuple) -> list:
    """``plans`` (one (payload, plan, error) over the nearest points) with ``theirs`` over the
    chosen ones instead, beside, or not, as level-3 trials of both codings say
    (``pipeline.chunk.chosen_verdict``): one zstd 19 pass where they agree, both otherwise."""
    near, mine = ([len(c.compress(p[0])) for c in SEARCH_CODINGS] for p in (plans[0], theirs))
    verdict = chosen_verdict(mine, near)
    return [theirs] if verdict == "chosen" else plans if verdict == "nearest" else plans + [theirs]


def attribute_descriptors(shape, quantizer, temporal, spatial, layout, entropy, inter_entropy=None) -> list:
    """An attribute chunk's streams: its values (inter: the whole chain from values to bytes,
    through ``inter_entropy`` if given) and the lattice of its first frame (key), as point
    chunks have them."""
    width = quantizer.encoded_shape(tuple(shape))[2]
    return [{"name": "inter", "shape": [int(n) for n in shape],
             "codecs": [c.get_config() for c in (quantizer, temporal, spatial, layout, inter_entropy or entropy)]},
            {"name": "key", "shape": [1, int(shape[1]), int(width)],
             "codecs": [c.get_config() for c in (TreeDeltaIntra(), layout, entropy)]}]


def encode_attribute_chunk(values: np.ndarray, forest: SpanningForest, kind: str, bound: dict,
                           zstd_level: int, effort: str = "default", length: float | None = None) -> tuple:
    """(meta, body, max error in the kind's terms) of ``values``: (N, V, C) or (N, V) arrays
    (``length``: the length bound of normals that are not unit length; None: kept exactly)."""
    count, vertices = values.shape[0], values.shape[1]
    components = values.shape[2] if values.ndim == 3 else 0
    base = {"count": int(count), "vertices": int(vertices), "components": int(components),
            "dtype": values.dtype.name}
    if vertices == 0:
        return {**base, "streams": []}, pack_streams([]), 0.0
    if kind in POINT_LIKE and values.dtype == np.float32 and components == 3 and np.isfinite(values).all():
        tolerance = None if bound.get("lossless") else float(bound["tolerance"])
        chunk = encode_chunk(values, forest, tolerance, zstd_level, ("delta", "velocity"), effort)
        return {**chunk.meta, **base}, chunk.body, chunk.max_error
    quantizer, error, lattice = _choose(kind, bound, values, length)
    if lattice is None:
        lattice = quantize_frames(quantizer, values)   # the measurement wrote none (values kept exactly)
    entropy = ZstdResidualCodec(stored_level(zstd_level, lattice.size))
    shape, welds, groups = tuple(values.shape), None, None
    if count > 1:
        size, temporal, spatial, layout = _ranked_plan(lattice, forest)
        welded = _welded_plan(lattice, values, forest, size)
        if welded is not None:
            welds, forest, lattice, groups, (temporal, spatial, layout) = welded
            shape = (count, int(lattice.shape[1]), *shape[2:])
    else:
        temporal, spatial, layout = TemporalPredictor(1), SpatialPredictor("none"), ResidualLayout()
    ctx = ChainContext(forest)
    # the quantiser ran frame by frame above (bounded memory); the rest of the chain from here,
    # then byte or bit planes, whichever is smaller (``pipeline.chunk.stored_inter``)
    plans = [(_planes(lattice, ctx, temporal, spatial, layout), (temporal, spatial, layout), error)]
    if effort in CHOOSING and count > 1 and type(quantizer) is OctahedralQuantizer:
        # chosen for spatial prediction (what they pay under; delta alone they did not:
        # 1.05x), then planned again over them
        chosen = _chosen_directions(values, lattice, quantizer, float(bound["angle_deg"]), forest, temporal,
                                    SpatialPredictor("parent"), groups)
        mine_error = _directions_error(kind, quantizer, values, chosen, groups)
        if mine_error <= float(bound["angle_deg"]):
            plan = _ranked_plan(chosen, forest)[1:]
            # the key stream is the same: frame 0 keeps its nearest points
            plans = _by_trials(plans, (_planes(chosen, ctx, *plan), plan, mine_error))
        del chosen
    key_entropy = key_coding(entropy, effort, int(lattice[0].size), int(lattice.size))  # as point chunks' keys
    del lattice
    coded = [(stored_inter(p, entropy, effort), plan, err) for p, plan, err in plans]
    del plans
    (inter_entropy, inter), (temporal, spatial, layout), error = min(coded, key=lambda c: len(c[0][1]))
    descriptors = attribute_descriptors(shape, quantizer, temporal, spatial, layout, key_entropy, inter_entropy)
    key = encode_stream(descriptors[1]["codecs"], ctx.stream("key"), ctx)
    meta, body = {**base, "streams": descriptors}, pack_streams([inter, key])
    return (meta, body, error) if welds is None else (*welded_chunk(meta, body, welds, entropy), error)


def decode_attribute_chunk(meta: dict, body: bytes, forest: SpanningForest, index: int | None = None) -> np.ndarray:
    """(N, V, C) or (N, V) values of one attribute chunk, in the attribute's dtype; with
    ``index``, that sample alone, (V, C) or (V,) (the chain skips the later samples' work)."""
    count, vertices, components = meta["count"], meta["vertices"], meta["components"]
    shape = [count, vertices] + ([components] if components else [])
    if index is not None and not (0 <= index < count):
        raise IndexError(f"sample {index} is outside the chunk's {count} samples")
    if vertices == 0:
        if meta["streams"]:
            raise FormatError("an attribute chunk without values lists streams")
        return np.zeros(shape if index is None else shape[1:], meta["dtype"])
    values = decode_stream(*open_chunk(meta, body, forest, shape), ALL if index is None else frame(index))
    if values.dtype.name != meta["dtype"]:
        raise FormatError(f"attribute chunk decodes to {values.dtype.name}, its metadata says {meta['dtype']}")
    return values


def error_in_own_terms(kind: str, original, decoded) -> float:
    """Largest error of decoded values against the source's in the kind's terms (as ``measure``);
    elements that are bit-identical count 0 (non-finite values kept exactly); inf on a mismatch
    of shape or of a value block."""
    if original is None or decoded is None:
        return 0.0 if original is None and decoded is None else math.inf
    a, b = np.asarray(original), np.asarray(decoded)   # one frame: (V,) or (V, C)
    if a.shape != b.shape or a.dtype != b.dtype:
        return math.inf
    if a.size == 0:
        return 0.0
    rows_a, rows_b = a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1)
    bits = f"u{a.dtype.itemsize}" if a.dtype.kind == "f" else None
    same = (rows_a.view(bits) == rows_b.view(bits)) if bits else (rows_a == rows_b)
    differ = ~same.all(axis=1)
    if not differ.any():
        return 0.0
    if kind == "integer" or a.dtype.kind != "f":
        return math.inf
    x, y = rows_a[differ], rows_b[differ]
    if kind == "unit_vector" and x.shape[1] == 3:
        if (x.any(axis=1) != y.any(axis=1)).any():
            return math.inf   # a zero vector against a non-zero one: no direction to compare
        return math.degrees(float(angle_between(x, y).max()))
    if kind == "rotation" and x.shape[1] == 4:
        return math.degrees(float(rotation_angle(x, y).max()))
    diff = x.astype(np.float64) - y.astype(np.float64)
    error = np.linalg.norm(diff, axis=1) if kind in POINT_LIKE else np.abs(diff).max(axis=1)
    return float(np.nan_to_num(error, nan=math.inf).max())
