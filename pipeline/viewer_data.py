"""What the `animz view` page asks for, computed from one .animz file (and its source stage):
frames by time code through a cache of decoded chunks, topology, segments, errors, transforms.

A seek into a cold chunk decodes that frame alone and then, in the background, the whole
chunk; decoded chunks stay in an LRU cache bounded in bytes, so the other frames of a chunk
cost a copy, and during playback the next chunk is decoded ahead. Answers are (body, content
type, headers); vertex data is little-endian binary (float32 points, uint32 triangles, int32
labels), never JSON numbers.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import tempfile
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from pipeline.decoder import Reader
from pipeline.streams import QUANTIZERS, find_codec
from stages.errors import InputError, ToleranceError

BINARY = "application/octet-stream"



class HTTPError(Exception):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def predictor_name(meta: dict) -> str:
    """The chunk's inter-frame predictor as the viewer's strip names it (from its chain)."""
    ids = {"animz.predict.interpolate": "interpolate", "animz.predict.affine": "affine",
           "animz.predict.temporal": None}
    temporal = find_codec(meta, tuple(ids))
    if temporal is None:
        return "key"
    return ids[temporal["id"]] or ("velocity" if temporal.get("order") == 2 else "delta")


def track_tolerance(mode: dict, points):
    """The track's bound as the encoder derived it from its frames' ``points`` (an iterable, read
    up to the first with extent): 0 for lossless or kept exactly, None when unknown."""
    from pipeline.encoder import EncodeOptions
    if mode.get("lossless"):
        return 0.0
    try:
        options = EncodeOptions(**{k: mode[k] for k in ("tolerance", "relative_tolerance") if k in mode})
        tolerance = options.tolerance_of(points)
    except ToleranceError:
        return None
    return 0.0 if tolerance is None else tolerance


class ChunkCache:
    """Decoded chunks, least recently used dropped past a byte budget (the newest always kept).
    A chunk several requests ask for at once is decoded once; ``decoded`` lists (track, first)
    of every chunk decoded, in order."""

    def __init__(self, reader: Reader, read_lock: threading.Lock, budget_bytes: int):
        self.reader, self.read_lock, self.budget = reader, read_lock, budget_bytes
        self.decoded: list = []
        self._chunks: OrderedDict = OrderedDict()
        self._pending: dict = {}
        self._lock = threading.Lock()

    def busy(self) -> bool:
        with self._lock:
            return bool(self._pending)

    def has(self, entry) -> bool:
        with self._lock:
            return entry.ref.offset in self._chunks or entry.ref.offset in self._pending

    def get(self, entry) -> tuple:
        """(frames (N, V, 3) float32, milliseconds this call spent decoding or waiting)."""
        key, start = entry.ref.offset, time.perf_counter()
        with self._lock:
            if key in self._chunks:
                self._chunks.move_to_end(key)
                return self._chunks[key], 0.0
            future = self._pending.get(key)
            owner = future is None
            if owner:
                future = self._pending[key] = Future()
        if not owner:
            return future.result(), (time.perf_counter() - start) * 1e3
        try:
            with self.read_lock:
                frames = self.reader.decode(entry, cache=False)
        except BaseException as exc:
            with self._lock:
                del self._pending[key]
            future.set_exception(exc)
            raise
        with self._lock:
            del self._pending[key]
            self._chunks[key] = frames
            self.decoded.append((entry.track, entry.first))
            while len(self._chunks) > 1 and sum(f.nbytes for f in self._chunks.values()) > self.budget:
                self._chunks.popitem(last=False)
        future.set_result(frames)
        return frames, (time.perf_counter() - start) * 1e3


class ArchiveView:
    """What the page asks for, computed from one .animz file (and its source stage, if given)."""

    def __init__(self, path: str, source: str | None = None, cache_mb: int = 512):
        from stages.read import UsdMeshReader

        if not os.path.isfile(path):
            raise InputError(f"{path}: no such file")
        self.path = path
        self.reader = Reader(path, cache_chunks=0)
        self.lock = threading.Lock()  # the reader and the USD stages are not thread-safe
        # whole chunks are decoded with a reader of their own: a background decode does not hold
        # up the next seek's single frame
        self.cache = ChunkCache(Reader(path, cache_chunks=0), threading.Lock(), cache_mb << 20)
        self.frames_served = self.bytes_served = 0
        self.decoded_alone: list = []  # (track, first) of each single frame decoded from a cold chunk
        self._latest: dict = {}        # track -> offset of the chunk of the last frame asked for
        self._jobs: list = []          # read-ahead futures
        self._ahead = ThreadPoolExecutor(1, thread_name_prefix="animz-read-ahead")
        self._tmp = tempfile.TemporaryDirectory(prefix="animz-view-")
        try:
            self.stage = self._open_stage()
            self.source = UsdMeshReader(source) if source else None
            self._source_times = {t.path: {time: i for i, time in enumerate(t.times)}
                                  for t in (self.source.tracks if self.source else [])}
            self._where = [{t: (e, j) for e in self.reader.chunks(tid) for j, t in enumerate(e.times)}
                           for tid in range(len(self.reader.tracks))]
            self._triangles: dict = {}
            self.info = self._describe()
        except BaseException:
            self.close()
            raise

    def _open_stage(self):
        """The stored stage, for transforms, static meshes, frame rate and up axis; a keep-layers
        file's layers are decoded into the temporary folder first, so that they compose."""
        from pxr import Usd

        from pipeline.usdio import open_static_layer, write_xform_samples
        if self.reader.keep_layers is None:
            stage = Usd.Stage.Open(open_static_layer(self.reader.static_layer_bytes(), self._tmp.name))
            for path in self.reader.attributes:   # animated transforms are xform groups (format 1.2)
                if "members" in self.reader.attribute_info(path):
                    write_xform_samples(stage.GetRootLayer(), self.reader, path)
            return stage
        from pipeline.layertree import write_layer_tree
        root = os.path.join(self._tmp.name, "tree", os.path.basename(self.reader.keep_layers["root"]))
        os.makedirs(os.path.dirname(root))
        write_layer_tree(self.reader, root)
        return Usd.Stage.Open(root)

    def close(self):
        self._ahead.shutdown(wait=True)
        self.reader.close()
        self.cache.reader.close()
        self._tmp.cleanup()

    # -- request arguments ------------------------------------------------------------------
    def _track(self, query: dict) -> int:
        name = _one(query, "track")
        if name not in self.reader.tracks:
            raise HTTPError(404, f"no track {name!r} (tracks: {', '.join(self.reader.tracks[:5])})")
        return self.reader.tracks.index(name)

    def _frame_at(self, query: dict) -> tuple:
        tid, t = self._track(query), _time(query)
        hit = self._where[tid].get(t)
        if hit is None:
            times = self.reader.times(tid)
            raise HTTPError(404, f"track {self.reader.tracks[tid]} has no frame at time {t:g} "
                                 f"(authored times {times[0]:g}..{times[-1]:g})")
        return tid, t, hit[0], hit[1]

    # -- what the page shows -----------------------------------------------------------------
    def matrix(self, track: str, t: float) -> list:
        """Local-to-world transform at ``t``, 16 numbers row-major (USD's row-vector convention,
        which is three.js's column-major element order)."""
        from pxr import Usd, UsdGeom
        with self.lock:
            prim = self.stage.GetPrimAtPath(self.reader.split(track)[1])  # keep-layers: in the root layer
            if not prim or not prim.IsA(UsdGeom.Xformable):
                return [float(v) for v in np.eye(4).ravel()]
            m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(t))
        return [float(m[i][j]) for i in range(4) for j in range(4)]

    def _describe(self) -> dict:
        from pxr import UsdGeom

        mode = self.reader.header["mode"]
        tracks, lo, hi = [], np.full(3, np.inf), np.full(3, -np.inf)
        for tid, name in enumerate(self.reader.tracks):
            times = self.reader.times(tid)
            chunks = self.reader.chunks(tid)
            if not chunks:
                continue
            first = self.reader.decode(chunks[0], cache=False, upto=0)[0]  # the keyframe alone
            if self.source and name in self._source_times:
                points = (f.points for f in self.source.frames(name))
            else:  # the first keyframe, then (it has no extent: rarely) every frame
                points = itertools.chain([first], (p for c in chunks for p in self.reader.decode(c, cache=False)))
            unbounded = bool(mode.get("interpolate"))  # the paper's scheme: its tolerance quantises keys only
            tolerance = None if unbounded else track_tolerance(mode, points)
            m = np.array(self.matrix(name, times[0])).reshape(4, 4)
            world = first.astype(np.float64) @ m[:3, :3] + m[3, :3]  # USD: row vectors
            if world.size:
                lo, hi = np.minimum(lo, world.min(0)), np.maximum(hi, world.max(0))
            tracks.append({"path": name, "index": tid, "times": times.tolist(),
                           "vertices": chunks[-1].ref.meta["vertices"], "tolerance": tolerance, "unbounded": unbounded,
                           "error_available": name in self._source_times,
                           "chunks": [self._chunk_info(e) for e in chunks]})
        statics = self._static_meshes()
        t0 = min((t["times"][0] for t in tracks), default=0.0)
        for mesh in statics:
            m = np.array(self.matrix(mesh["path"], t0)).reshape(4, 4)
            world = np.asarray(UsdGeom.Mesh(self.stage.GetPrimAtPath(mesh["path"])).GetPointsAttr().Get(),
                               np.float64) @ m[:3, :3] + m[3, :3]
            lo, hi = np.minimum(lo, world.min(0)), np.maximum(hi, world.max(0))
        if not np.isfinite(lo).all():
            lo, hi = np.zeros(3), np.ones(3)
        return {"file": os.path.basename(self.path), "bytes": os.path.getsize(self.path), "mode": mode,
                "static_meshes": statics,
                "fps": float(self.stage.GetTimeCodesPerSecond()), "up_axis": str(UsdGeom.GetStageUpAxis(self.stage)),
                "bounds": {"min": lo.tolist(), "max": hi.tolist()}, "source": self.source is not None,
                "tracks": tracks}

    def _static_meshes(self) -> list:
        """The stage's other meshes (points not animated: stored in the USD layer itself)."""
        from pxr import Usd, UsdGeom
        meshes = []
        for prim in self.stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            path = str(prim.GetPath())
            if prim.IsA(UsdGeom.Mesh) and path not in self.reader.tracks:
                points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
                if points:
                    varies = any(UsdGeom.Xformable(p).TransformMightBeTimeVarying()
                                 for p in _ancestors(prim) if p.IsA(UsdGeom.Xformable))
                    meshes.append({"path": path, "vertices": len(points), "animated_transform": varies})
        return meshes

    def static_mesh(self, query: dict) -> tuple:
        """Points (float32) or fan triangles (uint32) of a mesh that is not a track."""
        from pxr import UsdGeom

        from pipeline.render import triangulate
        path, part = _one(query, "path"), _one(query, "part")
        if path not in {m["path"] for m in self.info["static_meshes"]}:
            raise HTTPError(404, f"no static mesh {path!r}")
        with self.lock:
            mesh = UsdGeom.Mesh(self.stage.GetPrimAtPath(path))
            if part == "points":
                data = np.asarray(mesh.GetPointsAttr().Get(), "<f4").reshape(-1, 3)
            elif part == "triangles":
                counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
                indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
                data = triangulate(counts, indices).astype("<u4")
            else:
                raise HTTPError(400, f"part={part!r}: expected points or triangles")
        return _binary(data)

    def transform(self, query: dict) -> tuple:
        """Local-to-world matrix of any prim at ``t`` (JSON: 16 numbers, three.js element order)."""
        from pxr import Sdf
        path, t = _one(query, "path"), _time(query)
        with self.lock:
            if not (Sdf.Path.IsValidPathString(path) and Sdf.Path(path).IsAbsolutePath()
                    and self.stage.GetPrimAtPath(path)):
                raise HTTPError(404, f"no prim {path!r}")
        return json_answer({"path": path, "t": t, "matrix": self.matrix(path, t)})

    @staticmethod
    def _chunk_info(entry) -> dict:
        meta = entry.ref.meta
        nbytes = entry.ref.end - entry.ref.offset
        return {"first": entry.first, "count": len(entry.times), "t0": entry.times[0], "t1": entry.times[-1],
                "bytes": nbytes, "bytes_per_frame": nbytes / len(entry.times), "predictor": predictor_name(meta),
                "spatial": (find_codec(meta, ("animz.predict.spatial",)) or {}).get("mode"),
                "segments": meta.get("segments"),
                "step": (find_codec(meta, QUANTIZERS) or {}).get("step"), "topology": meta["topology"], "vertices": meta["vertices"]}

    def frame(self, query: dict, play: bool = False) -> tuple:
        tid, t, entry, j = self._frame_at(query)
        self._latest[tid] = entry.ref.offset
        if play or self.cache.has(entry):
            frames, ms = self.cache.get(entry)
            points = frames[j]
            if play and j >= len(entry.times) // 2:
                self._read_ahead(tid, self._next_chunk(tid, entry))
        else:  # a seek to a cold chunk: that frame alone now (the cheapest random access), the rest after
            start = time.perf_counter()
            with self.lock:
                points = self.reader.frame(t, tid)
            ms = (time.perf_counter() - start) * 1e3
            self.decoded_alone.append((tid, entry.first))
            self._read_ahead(tid, entry)
        self.frames_served += 1
        self.bytes_served += points.size * 4
        return _binary(points.astype("<f4", copy=False), {
            "X-Animz-Time": repr(t), "X-Animz-Decode-Ms": f"{ms:.2f}", "X-Animz-Chunk": str(entry.first),
            "X-Animz-Vertices": str(len(points)),
            "X-Animz-Matrix": ",".join(map(repr, self.matrix(self.reader.tracks[tid], t)))})

    def _next_chunk(self, tid: int, entry):
        chunks = self.reader.chunks(tid)
        i = next(k for k, e in enumerate(chunks) if e.ref.offset == entry.ref.offset)
        return chunks[i + 1] if i + 1 < len(chunks) else None

    def _read_ahead(self, tid: int, entry):
        """Decode ``entry`` in the background, unless it is cached or the user has moved on to
        another chunk of that track by the time the worker gets to it."""
        def job():
            if self._latest.get(tid) in (entry.ref.offset, prior):
                self.cache.get(entry)
        prior = self._latest.get(tid)
        if entry is not None and not self.cache.has(entry):
            self._jobs = [f for f in self._jobs if not f.done()] + [self._ahead.submit(job)]

    def topology(self, query: dict) -> tuple:
        from pipeline.render import triangulate
        tid, t, entry, _ = self._frame_at(query)
        key = entry.ref.meta["topology"]
        if key not in self._triangles:
            with self.lock:
                topology = self.reader.topology(t, tid)
            self._triangles[key] = triangulate(topology.face_counts, topology.face_indices).astype("<u4")
        return _binary(self._triangles[key], {"X-Animz-Topology": str(key)})

    def segments(self, query: dict) -> tuple:
        tid, t, entry, _ = self._frame_at(query)
        with self.lock:
            labels = self.reader.segment_labels(entry)
        if labels is None:
            return json_answer({"segments": None, "message": f"this chunk (frames {entry.first}.."
                          f"{entry.first + len(entry.times) - 1}, {predictor_name(entry.ref.meta)} predictor) "
                          "stores no segments"})
        return _binary(labels.astype("<i4"), {"X-Animz-Segments": str(int(labels.max(initial=-1)) + 1)})

    def error(self, query: dict) -> tuple:
        tid, t, entry, j = self._frame_at(query)
        track = self.reader.tracks[tid]
        if self.source is None:
            raise HTTPError(404, "no source stage: start animz view with --source ORIGINAL.usd")
        index = self._source_times.get(track, {}).get(t)
        if index is None:
            raise HTTPError(404, f"the source stage has no {track} at time {t:g}")
        frames, _ = self.cache.get(entry)
        with self.lock:
            original = next(self.source.frames(track, index, index + 1)).points
        if original.shape != frames[j].shape:
            raise HTTPError(409, f"the source has {len(original)} points at {t:g}, the archive {frames.shape[1]}")
        errors = np.linalg.norm(frames[j].astype(np.float64) - original, axis=1).astype("<f4")
        return _binary(errors, {"X-Animz-Max-Error": repr(float(errors.max(initial=0)))})

    def stats(self, query: dict) -> tuple:
        name = self.reader.tracks
        return json_answer({"decoded_chunks": [[name[t], first] for t, first in self.cache.decoded],
                      "decoded_frames_alone": [[name[t], first] for t, first in self.decoded_alone],
                      "busy": self.cache.busy() or not all(f.done() for f in self._jobs),
                      "frames_served": self.frames_served, "bytes_served": self.bytes_served})


def _ancestors(prim):
    while prim and not prim.IsPseudoRoot():
        yield prim
        prim = prim.GetParent()


def _one(query: dict, name: str) -> str:
    values = query.get(name)
    if not values or len(values) != 1:
        raise HTTPError(400, f"give exactly one {name}= parameter")
    return values[0]


def _time(query: dict) -> float:
    text = _one(query, "t")
    try:
        t = float(text)
    except ValueError:
        raise HTTPError(400, f"t={text!r} is not a number") from None
    if not math.isfinite(t):
        raise HTTPError(400, f"t={text!r} is not a finite number")
    return t


def _binary(array: np.ndarray, headers: dict | None = None) -> tuple:
    """An array's bytes as a response body, without a copy when it is contiguous."""
    array = np.ascontiguousarray(array)
    body = memoryview(array).cast("B") if array.size else b""
    return body, BINARY, headers or {}


def json_answer(obj) -> tuple:
    return json.dumps(obj).encode(), "application/json", {}
