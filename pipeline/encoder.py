"""Streaming encoder: USD stage -> .animz, one keyframe interval in memory at a time."""
from __future__ import annotations

import itertools
import math
import os
import time as _time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from pipeline import __version__
from pipeline.atomic import atomic_output, remove_stale, running as _running  # _running: tests use it
from pipeline import chunkmeta
from pipeline.choices import CORNER_WINDOWS, EFFORTS, MODES, PREDICTORS, TOPOLOGY_LEVELS
from pipeline.chain import ChainContext
from pipeline.chunk import encode_chunk, trial_bytes
from pipeline import heap, references
from pipeline.heap import THRESHOLD as FRAME_BLOCK
from pipeline.container import FORMAT_VERSION, KIND_ASSET, KIND_CHUNK, KIND_LAYER, KIND_TOPOLOGY, ContainerWriter
from pipeline.schema import check  # jsonschema's verdicts (tests/test_schema.py) at a sixth of its cost
from pipeline.summary import add_vertex_run, ratio, stage_source_bytes
from pipeline.topology import chunk_entry, forest_for, topology_record
from pipeline.packaging import carried_files
from pipeline.usdio import exported_bytes, shared_topology_tracks, stripped_layer
from stages.entropy import ZstdResidualCodec
from stages.errors import ConfigError, InputError, ToleranceError
from stages import native
from stages.intra import TreeDeltaIntra
from stages.keyframes import CostKeyframes, FixedIntervalKeyframes
from stages.quantize import Float32BitsQuantizer, max_abs_finite, step_for_tolerance
from stages.spatial import SpatialPredictor
from stages.read import UsdMeshReader
from stages.temporal import residual_cost




@dataclass(frozen=True)
class EncodeOptions:
    tolerance: float | None = None           # absolute, scene units
    relative_tolerance: float | None = None  # times the first frame's bounding-box diagonal
    lossless: bool = False
    max_interval: int = 64
    zstd_level: int | None = None   # None: the effort's level (choices.EFFORTS)
    predictors: tuple = PREDICTORS  # the inter-frame predictors the per-chunk search may pick
    mode: str = "bounded"           # or "interpolate": the paper's scheme, no error bound
    effort: str = "default"         # choices.EFFORTS: "default", "best" (trial search, zstd 19), "fast"
    bounds: tuple = ()              # attribute bounds, "NAME=VALUE" (or a dict NAME -> VALUE); last wins
    keep_layers: bool = False       # store every layer as its own record, not one flattened layer
    references: bool = True         # chunks may be coded against an earlier chunk's frames (animz.reference)

    def __post_init__(self):
        given = sum(x is not None and x is not False for x in
                    (self.tolerance, self.relative_tolerance, self.lossless or None))
        if given > 1:
            raise ToleranceError("give only one of --tolerance, --relative-tolerance, --lossless")
        for name in ("tolerance", "relative_tolerance"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ToleranceError(f"{name.replace('_', '-')} must be a positive finite number, got {value!r}")
        if self.effort not in EFFORTS:
            raise ConfigError(f"effort must be one of {', '.join(EFFORTS)}, got {self.effort!r}")
        try:
            CostKeyframes(self.max_interval)
            ZstdResidualCodec(self.level)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.mode == "interpolate" and self.lossless:
            raise ConfigError("--mode interpolate has no error bound; it cannot be --lossless")
        if isinstance(self.bounds, dict):
            object.__setattr__(self, "bounds", tuple(f"{k}={v}" for k, v in self.bounds.items()))
        object.__setattr__(self, "bounds", tuple(self.bounds))
        self.attribute_bounds  # noqa: B018 - parse now: a bad bound fails before any work
        unknown = set(self.predictors) - set(PREDICTORS)
        if unknown or not self.predictors:
            raise ConfigError(f"predictors must be among {', '.join(PREDICTORS)}, got {sorted(unknown)}")

    @property
    def coding_effort(self) -> str:
        """The effort the chunks are coded with: lossless coding takes the best effort's search
        for "default" (no lattice points to choose, and the fast probe's plan at zstd 1 was
        1.2-1.7x its files on the classic meshes, horse larger than zstd 19 on the raw floats)."""
        return "best" if self.lossless and self.effort == "default" else self.effort

    @property
    def level(self) -> int:
        """The zstd level of the stored streams."""
        return self.zstd_level if self.zstd_level is not None else EFFORTS[self.coding_effort]

    @property
    def topology_level(self) -> int:
        """The zstd level of the topology records (the effort's; not --zstd-level)."""
        return TOPOLOGY_LEVELS[self.coding_effort]

    @property
    def topology_windows(self) -> tuple:
        """The corner-copy windows the topology records try (the effort's)."""
        return CORNER_WINDOWS[self.coding_effort]

    @property
    def attribute_bounds(self) -> list:
        from stages.attributes import parse_bound
        return [parse_bound(text) for text in self.bounds]

    @property
    def bound(self):
        if self.lossless:
            return {"lossless": True}
        if self.tolerance is not None:
            return {"tolerance": self.tolerance}
        return {"relative_tolerance": self.relative_tolerance if self.relative_tolerance is not None else 1e-3}

    def tolerance_for(self, first_points: np.ndarray) -> float | None:
        if self.lossless:
            return None
        if self.tolerance is not None:
            return float(self.tolerance)
        rel = self.bound["relative_tolerance"]
        if not np.isfinite(first_points).all():
            raise ToleranceError("points contain NaN or infinite values; only --lossless keeps them")
        span = np.ptp(first_points.astype(np.float64), axis=0) if first_points.size else np.zeros(3)
        diag = float(np.linalg.norm(span))
        if diag == 0:
            raise ToleranceError("relative tolerance needs a first frame with a non-zero bounding box; "
                                 "use --tolerance")
        return rel * diag

    def tolerance_of(self, points) -> float | None:
        """``tolerance_for`` the first of ``points`` (a track's frames' points, read up to it) that
        spans a non-zero bounding box (fluids and particle caches start empty or at one emitter
        point); None (kept exactly, as an attribute track with no extent is) if none does."""
        if self.lossless or self.tolerance is not None:
            return self.tolerance_for(np.zeros((0, 3), np.float32))
        for first in points:
            if spans(first) or not np.isfinite(first).all():  # non-finite: refused
                return self.tolerance_for(first)
        return None


def spans(points: np.ndarray) -> bool:
    """Whether finite ``points`` span a non-zero bounding box (what a relative tolerance is of)."""
    points = np.asarray(points, np.float64)
    return bool(points.size) and bool(np.isfinite(points).all()) and bool(np.ptp(points, axis=0).any())


@dataclass
class TrackSummary:
    path: str
    frames: int = 0
    vertices: int = 0
    chunks: int = 0
    tolerance: float | None = None
    max_error: float = 0.0
    sum_sq_error: float = 0.0
    vertex_frames: int = 0
    bytes: int = 0                                   # its chunk and topology records
    vertex_runs: list = field(default_factory=list)  # [{t0, t1, vertices, frames}]


@dataclass
class EncodeSummary:
    source: str
    output: str
    source_bytes: int
    output_bytes: int = 0
    raw_points_bytes: int = 0
    seconds: float = 0.0
    tracks: list = field(default_factory=list)
    layer_bytes: int = 0   # the stored USD layer record
    asset_bytes: int = 0   # files the stage uses that are no layers (textures) carried
    attributes: list = field(default_factory=list)
    raw_attribute_bytes: int = 0

    @property
    def vertex_frames(self) -> int:
        return sum(t.vertex_frames for t in self.tracks)

    def as_dict(self) -> dict:
        vf = self.vertex_frames
        return {
            "source": self.source, "output": self.output,
            "source_bytes": self.source_bytes, "output_bytes": self.output_bytes,
            "raw_points_bytes": self.raw_points_bytes,
            "layer_bytes": self.layer_bytes, "asset_bytes": self.asset_bytes,
            "ratio_vs_raw_points": ratio(self.raw_points_bytes, self.output_bytes),
            "ratio_vs_source": ratio(self.source_bytes, self.output_bytes),
            "bits_per_vertex_frame": ratio(8 * self.output_bytes, vf),
            "vertex_frames": vf, "seconds": self.seconds,
            "vertex_frames_per_second": ratio(vf, self.seconds),
            "tracks": [{
                "path": t.path, "frames": t.frames, "vertices": t.vertices, "chunks": t.chunks,
                "vertex_runs": t.vertex_runs,
                "vertices_min": min((r["vertices"] for r in t.vertex_runs), default=0),
                "vertices_max": max((r["vertices"] for r in t.vertex_runs), default=0),
                "bytes": t.bytes, "bits_per_vertex_frame": ratio(8 * t.bytes, t.vertex_frames),
                "tolerance": t.tolerance, "max_error": t.max_error,
                "rms_error": math.sqrt(t.sum_sq_error / t.vertex_frames) if t.vertex_frames else 0.0,
                "max_error_over_tolerance": (t.max_error / t.tolerance) if t.tolerance else 0.0,
            } for t in self.tracks],
            "raw_attribute_bytes": self.raw_attribute_bytes,
            "attributes": [{"path": a.path, "kind": a.kind, "bound": a.bound, "frames": a.frames,
                            "values": a.vertices, "chunks": a.chunks, "bytes": a.bytes, "raw_bytes": a.raw_bytes,
                            "max_error": a.max_error} for a in self.attributes],
        }


def remove_stale_temporaries(dst: str) -> None:
    """Delete ``dst.tmp-PID`` files left by encoders that were killed (their PID is gone)."""
    folder, name = os.path.split(os.path.abspath(dst))
    prefix = name + ".tmp-"

    def unlink(path):
        try:
            os.unlink(path)
        except OSError:
            pass

    remove_stale(folder, lambda entry: entry[len(prefix):] if entry.startswith(prefix) else None, unlink)


@dataclass
class AttributeSummary(TrackSummary):
    kind: str = ""
    bound: dict = field(default_factory=dict)
    raw_bytes: int = 0    # of its values as read


def has_animated_geometry(src: str, keep_layers: bool = False) -> bool:
    """Whether the stage has a point track, an attribute track or (unless ``keep_layers``,
    whose files keep transforms in their layers) a group of animated xform ops large enough
    to be coded: what encode accepts."""
    from stages.attributes import discover
    from stages.read import has_point_track, open_stage
    from stages.xforms import discover_xforms
    stage = open_stage(src)   # not a whole UsdMeshReader, which reads every points sample of every mesh
    return has_point_track(stage) or bool(discover(stage, [])) or (
        not keep_layers and bool(discover_xforms(stage, [], lambda prim: None, lossless=True)))


def total_frames(reader: UsdMeshReader) -> int:
    return sum(len(t.times) for t in reader.tracks)


def encode_file(src: str, dst: str, options: EncodeOptions, progress=None, workers: int = 1,
                scheduler: str | None = None, reader: UsdMeshReader | None = None) -> EncodeSummary:
    """Encode ``src`` to ``dst`` atomically: the output name only ever holds a complete file.
    ``reader``: ``src`` already open (its construction reads every points sample to find the
    value blocks; not for ``keep_layers``, which reads each layer)."""
    started = _time.perf_counter()
    if options.keep_layers:
        from pipeline.layerencode import encode_layers_into
        summary = EncodeSummary(source=src, output=dst, source_bytes=0)

        def write(fh):
            encode_layers_into(fh, src, options, summary, progress, workers, scheduler)
    else:
        reader = reader or UsdMeshReader(src)
        attributes = attribute_tracks(reader, options)
        if not reader.tracks and not attributes:
            raise InputError(_nothing_to_compress(src, reader.stage))
        summary = EncodeSummary(source=src, output=dst, source_bytes=stage_source_bytes(reader.stage, src))

        def write(fh):
            _encode_into(fh, reader, options, summary, progress, workers, scheduler, attributes)
    remove_stale_temporaries(dst)
    with atomic_output(dst, keep_suffix=False) as tmp:  # dst.tmp-PID: see remove_stale_temporaries
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
    summary.output_bytes = os.path.getsize(dst)
    summary.seconds = _time.perf_counter() - started
    return summary


def _nothing_to_compress(src: str, stage) -> str:
    """Why a stage has no track: no animation on geometry at all, or transforms too small to code."""
    from stages.xforms import MIN_RAW_BYTES, animated_ops
    ops = animated_ops(stage)
    if ops:
        return (f"{src}: nothing to compress: its only animation is {len(ops)} transform op(s) with fewer than "
                f"{MIN_RAW_BYTES} bytes of samples per group, which stay as authored (no mesh points or "
                f"numeric arrays on geometry prims are time-sampled)")
    return f"{src}: no time-sampled geometry (mesh points or numeric arrays on geometry prims)"


def attribute_tracks(reader: UsdMeshReader, options: EncodeOptions, xforms: bool = True) -> list:
    """The stage's attribute tracks, each with its bound resolved (overrides, else defaults),
    then (``xforms``) its groups of animated xform ops (``stages.xforms``)."""
    from stages.attributes import discover, resolve_bounds
    from stages.xforms import discover_xforms
    tracks = discover(reader.stage, [t.path for t in reader.tracks])
    cache = {}  # prim -> its position bound (a prim's attributes share it)

    def tolerance(prim):
        return cache[prim] if prim in cache else cache.setdefault(prim, _position_tolerance(reader.stage, options, prim))
    resolve_bounds(reader.stage, tracks, options.attribute_bounds, tolerance, options.lossless)
    if not xforms:
        return tracks
    return tracks + discover_xforms(reader.stage, options.attribute_bounds, tolerance, options.lossless)


def _position_tolerance(stage, options: EncodeOptions, prim_path: str):
    """The Euclidean position bound of a prim (None: lossless): the points rule applied to its
    first positions with a non-zero bounding box (particles often start empty or at a single
    emitter point; the frames are read one at a time until one has extent)."""
    if options.lossless or options.tolerance is not None:
        return options.tolerance_for(np.zeros((0, 3), np.float32))
    prim = stage.GetPrimAtPath(prim_path)
    attr = prim.GetAttribute("points") or prim.GetAttribute("positions")
    if not attr:
        return None
    times = attr.GetTimeSamples()
    for value in (attr.Get(t) for t in times) if times else [attr.Get()]:
        first = np.asarray(value if value is not None else [], np.float64).reshape(-1, 3)
        if spans(first):
            return options.tolerance_for(first)
    return None  # never any extent: nothing to be relative to, kept exactly


def keyframe_placer(options: EncodeOptions):
    return FixedIntervalKeyframes(options.max_interval) if options.mode == "interpolate" \
        else CostKeyframes(options.max_interval)


def file_header(options: EncodeOptions, keyframes, tracks: list, extra: dict | None = None) -> dict:
    """The container header: the coding mode, the pipeline's configs and the ``tracks`` entries
    (point tracks first, then attribute tracks), validated."""
    header = {
        "format": "animz", "format_version": list(FORMAT_VERSION), "writer": f"animz {__version__}",
        "mode": {**options.bound, **({"interpolate": True} if options.mode == "interpolate" else {})},
        "pipeline": [keyframes.get_config(), {"id": "animz.plan.search", "predictors": list(options.predictors),
                                                "effort": options.coding_effort, "zstd_level": options.level}],
        "tracks": tracks, **(extra or {}),
    }
    check(header, "header", "container header")
    return header


def point_entries(reader: UsdMeshReader, extra: dict | None = None) -> list:
    return [{"path": t.path, "frames": len(t.times), **({"blocked": list(t.blocked)} if t.blocked else {}),
             **(extra or {})} for t in reader.tracks]


def compressed_specs(reader: UsdMeshReader, attributes) -> dict:
    """Attribute path -> blocked times of every spec the tracks compress (points, attributes,
    each member of an xform group): what the stored layer leaves out but for value blocks."""
    out = {f"{t.path}.points": t.blocked for t in reader.tracks}
    out.update({p: a.blocked for a in attributes for p in getattr(a, "members", None) or [a.path]})
    return out


def _encode_into(fh, reader: UsdMeshReader, options: EncodeOptions, summary: EncodeSummary, progress, workers=1,
                 scheduler=None, attributes=()):
    keyframes = keyframe_placer(options)
    header = file_header(options, keyframes, point_entries(reader) + [a.header_entry() for a in attributes])
    writer = ContainerWriter(fh, header)
    shared = shared_topology_tracks(reader.stage, [t.path for t in reader.tracks])
    stored = compressed_specs(reader, attributes)
    layer = stripped_layer(reader.stage, set(stored), shared, blocked=stored)
    static = exported_bytes(layer, "static.usdc")
    start = writer.offset
    writer.append(KIND_LAYER, {"format": "usdc", "topology_from_records": shared}, static)
    summary.layer_bytes = writer.offset - start
    for meta, body in carried_files(reader.stage, layer):  # its asset paths, read after the export
        start = writer.offset
        writer.append(KIND_ASSET, meta, body, {"name": meta["name"]})
        summary.asset_bytes += writer.offset - start
    with OrderedSink(writer, workers, scheduler) as sink:
        encode_tracks(sink, reader, attributes, options, summary, progress, keyframes, TrackIds(0, len(reader.tracks)))
    writer.finish()


@dataclass
class TrackIds:
    """Where one stage's tracks go in the file: the header index of its first point track and of
    its first attribute track, the topology records written so far, their digests."""
    point: int
    attribute: int
    topologies: int = 0
    known: dict = field(default_factory=dict)  # topology digest -> record id (attribute tracks share them)
    prefix: str = ""                           # before the summary's track names


def encode_tracks(sink, reader: UsdMeshReader, attributes, options: EncodeOptions, summary: EncodeSummary,
                  progress, keyframes, ids: TrackIds) -> None:
    """Append the point tracks and attribute tracks of ``reader``'s stage to ``sink``."""
    heap.encoding_if_claimed()  # freed memory goes back to the system, whatever a reader kept
    for k, info in enumerate(reader.tracks):
        track_id = ids.point + k
        ts = TrackSummary(path=ids.prefix + info.path)
        summary.tracks.append(ts)
        state = {"digest": None, "topology": None, "forest": None, "vertices": None, "bases": [],
                 "decoded": references.decoded_bases()}
        pending = []  # (frame index, time, points, cut-candidate strength): at most max_interval
        costed = isinstance(keyframes, CostKeyframes)
        previous_top = None  # max_abs_finite of the frame before (computed once a frame)

        def flush(count, target):
            job = _chunk_job(track_id, state, pending[:count], ts, options, target)
            bases, new = state["bases"], None
            offer = references.offered(bases, job["first"], job["points"], ts.tolerance) if bases else []
            if offer:  # one dict per chunk for all the chunks offered it: decoded once while they come
                job["bases"] = [(bases[b]["shared"], repeats) for b, repeats in offer]
                job["decoded"] = state["decoded"]
                for b, _ in offer:
                    bases[b]["offered"] = True
            if options.mode == "bounded" and options.references:  # a base of the next, if coded on its own
                new = {"signature": references.signature(job["points"]), "shared": {"first": job["first"]},
                       "certain": not offer}
            del pending[:count]  # the job holds the frames now: not twice in memory while it is coded
            result = sink.chunk(job, ts)
            if new is not None:
                new["shared"]["result"] = result
                bases.append(new)
                bases[:] = references.kept(bases)

        def settle(target=None, everything=False):
            """Code the buffered frames up to the cut that saves the most bytes, if one
            does (then, unless ``everything``, keep the rest buffered); else all of them."""
            rest = None  # trial bytes of the frames after the last cut (the next round's whole)
            while pending:
                cut, rest = _saving_cut(pending, keyframes, state["forest"], ts.tolerance, options, rest)
                if cut is None:
                    flush(len(pending), target)
                    return
                flush(cut, (pending[cut][1], pending[cut][2]))
                if not everything:
                    return

        ts.tolerance, frames = _tolerance_and_frames(options, reader.frames(info.path))
        for frame_index, frame in enumerate(frames):
            if frame_index == 0 and frame.points.nbytes >= FRAME_BLOCK:
                heap.map_large_blocks_if_claimed()  # memory bounded by what is held, not by what was freed
            digest = frame.topology.digest
            vertices = frame.points.shape[0]
            changed = digest != state["digest"] or vertices != state["vertices"]
            strength = 0.0
            top = max_abs_finite(frame.points) if costed and ts.tolerance is not None else None
            if changed:
                settle(everything=True)
                state["bases"], state["decoded"] = [], references.decoded_bases()  # chunks reference within one run
            elif costed:
                strength = keyframes.candidate_strength(
                    *state["cut"](frame.points, pending[-1][2], None if top is None else (top, previous_top)))
            previous_top = top
            if len(pending) >= keyframes.max_interval:
                settle((frame.time, frame.points))
            if changed:
                forest = forest_for(frame.topology, vertices)
                if digest != state["digest"]:
                    sink.record(KIND_TOPOLOGY, *topology_record(track_id, ids.topologies, frame.topology,
                                                               options.topology_level, forest,
                                                               options.topology_windows), ts)
                    state["topology"] = ids.topologies
                    ids.known[digest] = ids.topologies
                    ids.topologies += 1
                state.update(digest=digest, vertices=vertices, forest=forest, cut=CutCosts(forest, ts.tolerance))
            pending.append((frame_index, frame.time, frame.points, strength))
            ts.frames += 1
            ts.vertices = vertices
            add_vertex_run(ts.vertex_runs, frame.time, vertices)
            ts.vertex_frames += vertices
            summary.raw_points_bytes += frame.points.nbytes
            if progress:
                progress(1)
        settle(everything=True)
    if attributes:
        from pipeline.attrencode import encode_attribute_tracks
        ids.topologies = encode_attribute_tracks(sink, reader, attributes, ids.attribute, options, summary,
                                                 keyframes, ids.known, ids.topologies, ids.prefix)


def _tolerance_and_frames(options: EncodeOptions, frames) -> tuple:
    """(a point track's tolerance, all its frames): the frames ``options.tolerance_of`` reads to
    find it are held meanwhile (those before the first with extent: empty or degenerate, small)."""
    frames, held = iter(frames), []

    def points():
        for frame in frames:
            held.append(frame)
            yield frame.points
    return options.tolerance_of(points()), itertools.chain(held, frames)


class OrderedSink:
    """Writes records in stream order while chunks are coded by a pool of worker threads.

    Chunk coding is a pure function of its frames and options, so the file is byte-identical
    whatever the number of workers; at most ``workers`` chunks are in flight (bounded memory).
    """

    def __init__(self, writer: ContainerWriter, workers: int, scheduler: str | None = None):
        self.writer = writer
        self.queue = deque()
        self.client = None
        if scheduler:  # a Dask cluster codes the chunks; same futures interface
            try:
                from dask.distributed import Client
            except ImportError:
                raise ConfigError("--scheduler needs dask.distributed (pip install distributed)") from None
            self.client = Client(scheduler)
            workers = max(workers, sum(self.client.nthreads().values()))
            self.pool = self.client
        else:
            # threads, not processes: the C kernels and zstd release the GIL, and a chunk's frames
            # need not be pickled to another process, which cost the fast effort more than coding
            # them (the crowd: 2 worker processes 0.67x one, 2 threads 1.33x; default effort the same)
            self.pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None
        self.limit = max(workers, 1)

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        try:
            if kind is None:
                self._drain(0)
        finally:
            if self.client is not None:
                self.client.close()
            elif self.pool:
                self.pool.shutdown(wait=True, cancel_futures=True)
        return False

    def record(self, kind, meta, body, entry, ts=None):
        self.queue.append(("record", (kind, meta, body, entry), (ts, kind)))
        self._drain(self.limit)

    def chunk(self, job, ts, kind=KIND_CHUNK):
        if self.client is not None:
            result = self.client.submit(code_chunk, job, pure=False)
        else:
            result = self.pool.submit(code_chunk, job) if self.pool else code_chunk(job)
        self.queue.append(("chunk", result, (ts, kind)))
        self._drain(self.limit)
        return result  # (a future of) the chunk's record: an offered chunk's base

    def _drain(self, keep: int):
        while self.queue:
            what, item, (ts, kind) = self.queue[0]
            if what == "chunk" and self.pool is not None and len(self.queue) <= keep and not item.done():
                return
            self.queue.popleft()
            start = self.writer.offset
            if what == "record":
                self.writer.append(*item)
                if ts is not None:
                    ts.bytes += self.writer.offset - start
                continue
            meta, body, entry, max_error, sum_sq = item.result() if self.pool else item
            self.writer.append(kind, meta, body, entry)
            ts.bytes += self.writer.offset - start
            ts.chunks += 1
            ts.max_error = max(ts.max_error, max_error)
            ts.sum_sq_error += sum_sq


CUT_SAMPLE_VERTICES = 16384  # the keyframe decision looks at about this many vertices a frame


class CutCosts:
    """Bits of coding a frame from the previous one, and on its own (exact integers), over
    every stride-th vertex and all roots (a cut or a teleport shows on any sample), for one
    forest and tolerance: what the keyframe decision asks of every frame."""

    def __init__(self, forest, tolerance):
        self.forest, self.tolerance = forest, tolerance
        self.kernel = native.CutCosts(forest) if native.available() and tolerance is not None else None

    def __call__(self, points, previous, tops=None) -> tuple:
        """``tops``: the frames' ``max_abs_finite`` if known (each frame's is computed once)."""
        stride = max(1, points.shape[0] // CUT_SAMPLE_VERTICES)
        if self.tolerance is None:
            q = Float32BitsQuantizer()
            now, before = q.encode(points), q.encode(previous)
        else:
            (top_now, finite_now), (top_before, finite_before) = tops or (max_abs_finite(points),
                                                                          max_abs_finite(previous))
            if not (finite_now and finite_before):
                return 0.0, 1.0  # the chunk coder reports non-finite points with its frame range
            inverse = 1.0 / step_for_tolerance(self.tolerance, max(top_now, top_before))
            if self.kernel is not None and points.dtype == previous.dtype == np.float32:
                return self.kernel(points, previous, inverse, stride)
            now = np.rint(points.astype(np.float64) * inverse).astype(np.int64)
            before = np.rint(previous.astype(np.float64) * inverse).astype(np.int64)
        forest = self.forest
        sample = np.arange(0, points.shape[0], stride)
        ctx = ChainContext(forest)
        inter = SpatialPredictor("parent").encode((now - before)[None], ctx)[0]
        intra = TreeDeltaIntra().encode(now[None], ctx)[0]
        return (residual_cost(inter[sample]),
                residual_cost(intra[sample[forest.parent[sample] >= 0]]) + residual_cost(intra[forest.native_roots]))


def _saving_cut(pending, keyframes, forest, tolerance, options: EncodeOptions, whole: int | None = None) -> tuple:
    """(index of the candidate cut in the buffered frames that saves the most bytes by trial
    compression, or None; the trial bytes of the frames from that cut on). The strongest
    ``keyframes.trials`` candidates are tried; ``whole``: the buffered frames' trial bytes
    when known (the frames after the cut before: not compressed again)."""
    candidates = sorted(((s, i) for i, (_, _, _, s) in enumerate(pending) if s > 0 and i > 0), reverse=True)
    if not candidates:
        return None, None
    points = [p for _, _, p, _ in pending]  # the frames, not a stacked copy of them
    try:
        if whole is None:
            whole = trial_bytes(points, forest, tolerance, options.predictors)
        best, saving, rest = None, 0, None
        for _, i in sorted(candidates[:keyframes.trials], key=lambda c: c[1]):  # earliest of equals
            after = trial_bytes(points[i:], forest, tolerance, options.predictors)
            split = trial_bytes(points[:i], forest, tolerance, options.predictors) + after
            if whole - split > saving:
                best, saving, rest = i, whole - split, after
    except ToleranceError:
        return None, None  # the chunk coder reports it, naming the frames
    return best, rest


def _chunk_job(track_id, state, pending, ts: TrackSummary, options: EncodeOptions, target=None) -> dict:
    # the frames as a list, not stacked: the chunk coder quantises them one by one (no copy)
    return {"points": [p for _, _, p, _ in pending], "times": [float(t) for _, t, _, _ in pending],
            "first": pending[0][0], "track": track_id, "topology": state["topology"], "digest": state["digest"],
            "forest": state["forest"],
            "tolerance": ts.tolerance, "options": options, "target": target, "path": ts.path}


def code_chunk(job: dict):
    """(meta, body, index entry, max error, sum of squared errors) of one chunk: a pure function
    of the job (which it consumes: a bounded chunk's points are released once quantised)."""
    if "kind" in job:
        from pipeline.attrencode import code_attribute_chunk
        return code_attribute_chunk(job)
    options, points, times = job["options"], job["points"], job["times"]
    try:
        # no vertices: nothing to move; no tolerance (no frame with extent): kept exactly
        if options.mode == "interpolate" and job["forest"].order.size and job["tolerance"] is not None:
            from pipeline.interp import encode_interp_chunk
            points = np.stack(points)
            target_time, target_points = job["target"] if job["target"] is not None else (times[-1], points[-1])
            chunk = encode_interp_chunk(points, times, np.asarray(target_points, np.float64), target_time,
                                        job["forest"], job["tolerance"], options.level)
        elif "bases" in job:
            chunk = _offered_chunk(job, options)
        else:
            del points  # handed over as their only reference: released once quantised
            chunk = encode_chunk(job.pop("points"), job["forest"], job["tolerance"], options.level,
                                 options.predictors, options.coding_effort)
    except ToleranceError as exc:
        last = job["first"] + len(times) - 1
        raise ToleranceError(f"{job['path']} frames {job['first']}..{last}: {exc}") from None
    meta = {"track": job["track"], "topology": job["topology"], "topology_digest": job["digest"],
            "first": job["first"], "times": times, **chunk.meta}
    check(meta, "chunk", "chunk metadata")
    meta = chunkmeta.compact(meta)
    entry = chunk_entry(job["track"], job["first"], times)
    return meta, chunk.body, entry, chunk.max_error, chunk.sum_sq_error


def _offered_chunk(job: dict, options: EncodeOptions):
    """An offered chunk (``pipeline/references.py``): coded against its bases' frames, and on its
    own unless that is already under ``ACCEPT_BITS`` a lattice value; the smaller kept."""
    points, forest, tolerance = job.pop("points"), job["forest"], job["tolerance"]
    bases = sorted(references.covering(job["bases"], references.is_base), key=lambda base: base["first"])
    frames = [references.base_frames(base, forest, job["decoded"]) for base in bases]
    chosen = references.choose(frames, [base["first"] for base in bases], job["first"], points, tolerance) \
        if bases else None
    referenced = None
    if chosen is not None:
        reference = ([bases[b]["first"] + k for b, k in chosen], [frames[b][k] for b, k in chosen])  # views
        referenced = encode_chunk(points, forest, tolerance, options.level, options.predictors,
                                  options.coding_effort, reference=reference)
        del reference
        values = len(points) * points[0].size
        if 8 * (len(referenced.body) + chunkmeta.meta_bytes(referenced.meta)) <= references.ACCEPT_BITS * values:
            return referenced
    alone = encode_chunk(points, forest, tolerance, options.level, options.predictors, options.coding_effort)
    if referenced is None:
        return alone
    return min((alone, referenced), key=lambda c: len(c.body) + chunkmeta.meta_bytes(c.meta))

