"""Random-access reader of .animz files: decodes only the chunks a request needs."""
from __future__ import annotations

import bisect
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from pipeline import heap
from pipeline.chunk import (decode_chunk, decode_chunk_frame, decode_chunk_frames, decode_chunk_stream,
                            referenced_frames, references_others)
from pipeline.attrchunk import decode_attribute_chunk
from pipeline.container import (KIND_ASSET, KIND_ATTRIBUTE, KIND_CHUNK, KIND_LAYER, KIND_TOPOLOGY, KIND_TREE_LAYER,
                                ContainerFile, RecordRef)
from pipeline.chunkmeta import expand_times
from stages.reference import BoundFrames, bound_of
from pipeline.schema import check, check_fields
from pipeline.timesamples import bracket_samples, interpolate, samples
from pipeline.topology import forest_for, stored_forest, topology_from_body
from stages.errors import CorruptChunkError, FormatError, FrameNotFoundError, InputError


INDEX_FIELDS = ("track", "first", "count", "times")  # what the reader indexes chunks by at open


def time_span(start, stop) -> tuple:
    """``start``..``stop`` as floats, an open end infinite."""
    return (-np.inf if start is None else float(start), np.inf if stop is None else float(stop))


@dataclass(frozen=True)
class ChunkEntry:
    ref: RecordRef
    track: int
    first: int
    times: tuple


class Reader:
    """``tracks``, ``times(track)``, ``frame(t, track)``, ``frames(start, stop, track)``: the
    point tracks (mesh points), as in format 1.0. Attribute tracks (format 1.1) have their
    own calls: ``attributes`` (their "/Prim.attr" paths), ``attribute_info(path)`` (the header
    entry: kind, bound, type, interpolation), ``attribute_times(path)``,
    ``attribute_frame(t, path, exact=False)`` (interpolated as USD does) and ``attribute_frames(path, start, stop)``."""

    def __init__(self, path: str, cache_chunks: int = 2):
        heap.reuse_freed_memory_if_claimed()  # the frames the caller frees, reused: no page faults
        self.path = path
        self._file = ContainerFile(path)
        self._checked: set = set()  # offsets of the chunks whose metadata passed its schema
        try:
            check(self._file.header, "header", f"{path}: header")
            self._build()
        except BaseException:
            self._file.close()
            raise
        self._cache: OrderedDict = OrderedDict()
        self._touched: OrderedDict = OrderedDict()  # chunks a single frame was read from
        self._cache_size = cache_chunks
        self._forests: dict = {}
        self._base_offsets: dict = {}  # track -> offsets of the chunks others are coded against
        self._firsts: dict = {}        # track -> its chunks' first frames (where a referenced frame is)

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def header(self) -> dict:
        return self._file.header

    @property
    def complete(self) -> bool:
        """True when the file ends with a valid index (not truncated, not still being written)."""
        return self._file.complete

    @property
    def records(self) -> list:
        """Every record of the file (RecordRef: kind, offset, metadata, end), in file order."""
        return list(self._file.records)

    @property
    def damage(self) -> list:
        return list(self._file.damage)

    def _build(self):
        entries = self.header["tracks"]
        points = [e for e in entries if "kind" not in e]
        if entries[:len(points)] != points:
            raise FormatError(f"{self.path}: the header lists attribute tracks before point tracks")
        self.keep_layers = self.header.get("keep_layers")  # format 1.2: tracks named LAYER:PATH
        if self.keep_layers is not None and not all("layer" in e for e in entries):
            raise FormatError(f"{self.path}: a keep-layers header lists a track without its layer")
        self.tracks = [self._qualified(t) for t in points]
        self.attributes = [self._qualified(e) for e in entries[len(points):]]
        self._attribute_ids = {path: len(points) + i for i, path in enumerate(self.attributes)}
        attribute_chunks: dict[int, list] = {i: [] for i in self._attribute_ids.values()}
        self._layer = None
        self.tree_layers: list[RecordRef] = []
        self._assets: list[RecordRef] = []
        self._topologies: dict[int, RecordRef] = {}
        chunks: dict[int, list] = {i: [] for i in range(len(self.tracks))}
        for ref in self._file.records:
            if ref.kind == KIND_LAYER and self._layer is None:
                self._layer = ref
            elif ref.kind == KIND_ASSET:
                self._assets.append(ref)
            elif ref.kind == KIND_TREE_LAYER:
                check(ref.meta, "tree-layer", f"{self.path}: tree layer at byte {ref.offset}")
                self.tree_layers.append(ref)
            elif ref.kind == KIND_TOPOLOGY:
                check(ref.meta, "topology", f"{self.path}: topology at byte {ref.offset}")
                if ref.meta["id"] in self._topologies:
                    raise FormatError(f"{self.path}: topology id {ref.meta['id']} appears twice")
                self._topologies[ref.meta["id"]] = ref
            elif ref.kind == KIND_CHUNK:
                track, first, times = self._index_fields(ref, "chunk", "chunk")
                if track >= len(self.tracks):
                    raise FormatError(f"{self.path}: chunk at byte {ref.offset} names track {track}, "
                                      f"the header has {len(self.tracks)}")
                chunks[track].append(ChunkEntry(ref, track, first, times))
            elif ref.kind == KIND_ATTRIBUTE:
                track, first, times = self._index_fields(ref, "attribute", "attribute chunk")
                if track not in attribute_chunks:
                    raise FormatError(f"{self.path}: attribute chunk at byte {ref.offset} names no attribute track")
                attribute_chunks[track].append(ChunkEntry(ref, track, first, times))
        self._chunks = {}
        self._starts = {}
        self._samples = {}
        for track, entries in {**chunks, **attribute_chunks}.items():
            entries.sort(key=lambda e: e.first)
            kept, next_first = [], 0
            for e in entries:
                if e.first < next_first or (kept and e.times[0] <= kept[-1].times[-1]):
                    raise FormatError(f"{self.path}: track {entries[0].track} has overlapping or "
                                      f"duplicated chunks at frame {e.first}")
                if any(b <= a for a, b in zip(e.times, e.times[1:])):
                    raise FormatError(f"{self.path}: chunk at byte {e.ref.offset} has times out of order")
                kept.append(e)
                next_first = e.first + len(e.times)
            self._chunks[track] = kept
            self._starts[track] = [e.times[0] for e in kept]

    def _index_fields(self, ref: RecordRef, schema: str, what: str) -> tuple:
        """(track, first, times) of a chunk, checked; the rest of its metadata is checked when
        the chunk is read (``_meta``): a cold open reads one chunk of many."""
        meta = expand_times(ref.stored_meta)
        where = f"{self.path}: {what} at byte {ref.offset}"
        check_fields(meta, schema, INDEX_FIELDS, where)
        if len(meta["times"]) != meta["count"]:
            raise FormatError(f"{where} lists {len(meta['times'])} times for {meta['count']} frames")
        return meta["track"], meta["first"], tuple(meta["times"])

    def _meta(self, entry: ChunkEntry) -> dict:
        """The chunk's full metadata, checked against its schema at its first use (a damaged
        chunk stops only the reads that need it; `animz verify` reads them all)."""
        ref = entry.ref
        if ref.offset not in self._checked:
            schema, what = ("chunk", "chunk") if ref.kind == KIND_CHUNK else ("attribute", "attribute chunk")
            check(ref.meta, schema, f"{self.path}: {what} at byte {ref.offset}")
            self._checked.add(ref.offset)
        return ref.meta

    def _qualified(self, entry: dict) -> str:
        return self.join(entry["layer"], entry["path"]) if self.keep_layers is not None else entry["path"]

    def _track_id(self, track) -> int:
        if track is None:
            if not self.tracks and self.attributes:
                raise FrameNotFoundError(f"{self.path} has no point tracks; name one of its "
                                         f"{len(self.attributes)} attribute tracks with --attribute (animz info lists them)")
            if len(self.tracks) != 1:
                raise FrameNotFoundError(f"{self.path} has {len(self.tracks)} tracks; name one with "
                                         f"--track ({', '.join(self.tracks[:5])})")
            return 0
        if isinstance(track, int) and 0 <= track < len(self.tracks):
            return track
        try:
            return self.tracks.index(track)
        except ValueError:
            raise FrameNotFoundError(f"{self.path}: no track {track!r} "
                                     f"(tracks: {', '.join(self.tracks[:5])})") from None

    def times(self, track=None) -> np.ndarray:
        """Authored time codes of the frames this file holds for ``track``."""
        return self._times_of(self._track_id(track))

    def _times_of(self, tid: int) -> np.ndarray:
        """The stored times of track ``tid`` (point or attribute track), in order."""
        return np.array([t for e in self._chunks[tid] for t in e.times], dtype=np.float64)

    def chunks(self, track=None, checked: bool = True) -> list:
        """The track's chunks (ChunkEntry), their metadata checked (``checked=False``: as
        indexed, each checked when read, for `animz verify` to report every bad one)."""
        return self._entries(self._track_id(track), checked)

    def _entries(self, tid: int, checked: bool) -> list:
        entries = self._chunks[tid]
        for e in entries if checked else ():
            self._meta(e)
        return list(entries)

    def shared_topology_tracks(self) -> list:
        """Tracks whose static topology the stored layer leaves to the topology records."""
        if self._layer is None:
            return []
        shared = self._layer.meta.get("topology_from_records", [])
        if not isinstance(shared, list) or not all(isinstance(p, str) and p in self.tracks for p in shared):
            raise FormatError(f"{self.path}: the layer record names unknown tracks")
        return shared

    @staticmethod
    def join(layer, path: str) -> str:
        """A keep-layers file's name of the track or attribute ``path`` of ``layer``:
        ``LAYER:PATH``, what ``split`` takes apart."""
        return f"{layer}:{path}"

    def split(self, name: str) -> tuple:
        """(layer name or None, prim or attribute path) of a track or attribute name."""
        if self.keep_layers is None or ":/" not in name:
            return None, name
        layer, _, path = name.rpartition(":/")
        return layer, "/" + path

    def tree_layer_bytes(self, name: str) -> bytes:
        """The stored copy of layer ``name`` of a keep-layers file, without its compressed samples."""
        ref = next((r for r in self.tree_layers if r.meta.get("name") == name), None)
        if ref is None:
            raise FormatError(f"{self.path}: the stored layer {name!r} is missing")
        return self._file.body(ref)

    def static_layer_bytes(self, track=None) -> bytes:
        """The stored USD layer (of a keep-layers file: the layer of ``track``, else the root's)."""
        if self.keep_layers is not None:
            return self.tree_layer_bytes(self.split(track)[0] if track else self.keep_layers["root"])
        if self._layer is None:
            raise FormatError(f"{self.path}: the stored USD layer is missing")
        return self._file.body(self._layer)

    def packaged_files(self) -> list:
        """(metadata, bytes) of the files the source's usdz packages carried (textures...)."""
        from pipeline.packaging import check_asset

        out = []
        for ref in self._assets:
            body = self._file.body(ref)
            check_asset(ref.meta, body, f"{self.path}: asset record at byte {ref.offset}")
            out.append((ref.meta, body))
        return out

    def _topology_record(self, meta: dict):
        """The topology record a chunk names, checked to belong to its track and digest."""
        ref = self._topologies.get(meta["topology"])
        if ref is None:
            raise FormatError(f"{self.path}: topology {meta['topology']} is missing")
        if ref.meta["track"] != meta["track"] or meta.get("topology_digest", ref.meta["digest"]) != ref.meta["digest"]:
            raise FormatError(f"{self.path}: topology {meta['topology']} does not belong to this chunk")
        return ref

    def _load_topology(self, ref):
        body = self._file.body(ref)  # a checksum error names the record itself
        try:
            topology = topology_from_body(ref.meta, body)
        except FormatError as exc:  # `animz decode` reads faces outside any chunk: name the record
            raise FormatError(f"{self.path}: topology {ref.meta['id']}: {exc}") from None
        if topology.digest != ref.meta["digest"]:
            raise FormatError(f"{self.path}: topology {ref.meta['id']} does not match its digest")
        return topology

    def _faces(self, ref) -> tuple:
        """The faces behind a stored forest (the mean spatial mode reads the edge graph)."""
        topology = self._load_topology(ref)
        if topology.face_indices.size and topology.face_indices.max() >= ref.meta["forest"]["vertices"]:
            raise FormatError(f"{self.path}: topology {ref.meta['id']} uses more vertices than its stored forest")
        return topology.face_counts, topology.face_indices

    def _forest(self, meta: dict):
        return self._forest_of(self._topology_record(meta), meta, "vertices")

    def _forest_of(self, ref, meta: dict, what: str):
        """The spanning forest of topology record ``ref`` over the chunk's values (memoised)."""
        key = (meta["topology"], meta["vertices"])
        if key not in self._forests and "forest" in ref.meta:  # stored (format 1.2): no faces decoded
            self._forests[key] = stored_forest(ref.meta, self._file.body(ref), meta["vertices"],
                                               lambda: self._faces(ref))
        if self._forests.get(key) is None:
            topology = self._load_topology(ref)
            if topology.face_indices.size and topology.face_indices.max() >= meta["vertices"]:
                raise FormatError(f"{self.path}: topology {meta['topology']} uses more {what} than the chunk has")
            self._forests[key] = forest_for(topology, meta["vertices"])
        return self._forests[key]

    def _readable_metas(self) -> list:
        """The full metadata of every chunk that passes its schema (verify reports the others
        when it reads them)."""
        out = []
        for entry in (e for entries in self._chunks.values() for e in entries):
            try:
                out.append(self._meta(entry))
            except FormatError:
                continue
        return out

    def stored_forest_problems(self) -> list:
        """Topology records whose stored forest (format 1.2) is not the one their faces give
        (what `animz verify` reports; decoding trusts a well-formed stored forest)."""
        problems = []
        read = {(meta["topology"], meta["vertices"]) for meta in self._readable_metas() if "topology" in meta}
        for ref in self._topologies.values():
            if "forest" not in ref.meta:
                continue
            where = f"{self.path}: topology {ref.meta['id']}"
            vertices = int(ref.meta["forest"]["vertices"])  # 3.0 is a JSON Schema integer
            if (ref.meta["id"], vertices) not in read:  # decoding ignores it; its size is only declared
                problems.append(f"{where}: the stored forest's {vertices} vertices are no chunk's vertex count")
                continue
            try:
                kept = stored_forest(ref.meta, self._file.body(ref), vertices, None)
                rebuilt = forest_for(self._load_topology(ref), vertices)
            except (FormatError, CorruptChunkError, InputError) as exc:
                problems.append(f"{where}: {exc}")
                continue
            if not (np.array_equal(kept.order, rebuilt.order) and np.array_equal(kept.parent, rebuilt.parent)
                    and [lv.size for lv in kept.levels] == [lv.size for lv in rebuilt.levels]):
                problems.append(f"{where}: the stored forest is not the faces' spanning forest")
        return problems

    def decode(self, entry: ChunkEntry, cache: bool = True, upto: int | None = None) -> np.ndarray:
        """Frames of one chunk, (N, V, 3) float32 (with ``upto``, at least frames 0..upto); kept
        in a small cache for random access."""
        key = entry.ref.offset
        if key in self._cache and (upto is None and len(self._cache[key]) == len(entry.times)
                                   or upto is not None and len(self._cache[key]) > upto):
            self._cache.move_to_end(key)
            return self._cache[key]
        body = self._file.body(entry.ref)
        meta = self._meta(entry)
        try:
            frames = decode_chunk(meta, body, self._forest(meta), upto, reference=self._referenced(entry))
        except FormatError as exc:
            raise self._corrupt(entry, exc) from None
        frames.setflags(write=False)
        if cache:
            self._keep(key, frames)
        return frames

    def _keep(self, key, value) -> None:
        """Cache a decoded chunk, the least recently used ones beyond the cache's size dropped."""
        self._cache[key] = value
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)

    def _locate(self, tid: int, time: float):
        starts = self._starts[tid]
        i = bisect.bisect_right(starts, time) - 1
        if i >= 0:
            entry = self._chunks[tid][i]
            j = bisect.bisect_left(entry.times, time)
            if j < len(entry.times) and entry.times[j] == time:
                return entry, j
        return None

    def blocked_times(self, track=None) -> tuple:
        """Times at which the source's points were a value block (no frame, no value)."""
        return tuple(self.header["tracks"][self._track_id(track)].get("blocked", ()))

    def frame(self, t: float, track=None, exact: bool = False) -> np.ndarray:
        """Points (V, 3) float32 of ``track`` at time code ``t``. Between authored times the
        points are what ``UsdAttribute.Get(t)`` gives: interpolated linearly, held before the
        first and after the last frame, where the vertex count changes and before a value
        block; at or after a block until the next frame there is no value (an error).
        ``exact``: only authored times, anything else is an error."""
        tid = self._track_id(track)
        t = self._time(t, self.tracks[tid])
        hit = self._locate(tid, t)
        if hit is None:
            if exact or not self._chunks[tid]:
                times = self._times_of(tid)   # for the message only: between samples reads _samples_of
                span = f"{times[0]:g}..{times[-1]:g}" if times.size else "none"
                raise FrameNotFoundError(f"{self.path}: track {self.tracks[tid]} has no frame at time "
                                         f"{t:g} (authored times {span})")
            return self._interpolated(tid, t)
        entry, j = hit
        key = entry.ref.offset
        cached = self._cache.get(key)
        if cached is not None and len(cached) > j:
            self._cache.move_to_end(key)
            return cached[j].copy()
        if key not in self._touched:  # first visit: that frame alone, the cheapest random access
            self._touch(key)
            return self._decode_one(entry, j)
        return self.decode(entry, upto=j)[j].copy()  # a second visit: playback, keep the chunk

    def _touch(self, key) -> None:
        """Remember a chunk visited once (the last 64): a second visit decodes and keeps it."""
        self._touched[key] = None
        while len(self._touched) > 64:
            self._touched.popitem(last=False)

    def _time(self, t, name: str) -> float:
        """``t`` as a float; NaN has no value (as ``UsdAttribute.Get``), not the last sample."""
        t = float(t)
        if math.isnan(t):
            raise FrameNotFoundError(f"{self.path}: {name} has no value at time nan (give a number)")
        return t

    def _interpolated(self, tid: int, t: float) -> np.ndarray:
        lower, upper, alpha = bracket_samples(t, *self._samples_of(tid))
        if lower is None:
            raise FrameNotFoundError(f"{self.path}: track {self.tracks[tid]} is blocked at time {t:g} "
                                     f"(a value block at or before it)")
        a = self.frame(lower, tid)
        return a if upper is None else interpolate(a, self.frame(upper, tid), alpha)

    def _samples_of(self, tid: int) -> tuple:
        """Track ``tid``'s stored times and value blocks as ``bracket_samples`` reads them,
        merged and sorted once per track (not on every time between samples)."""
        if tid not in self._samples:
            self._samples[tid] = samples(self._times_of(tid), self.header["tracks"][tid].get("blocked", ()))
        return self._samples[tid]

    def _corrupt(self, entry: ChunkEntry, exc: Exception) -> CorruptChunkError:
        return CorruptChunkError(f"{self.path}: track {self.header['tracks'][entry.track]['path']} frames "
                                 f"{entry.first}..{entry.first + len(entry.times) - 1}: {exc}",
                                 track=entry.track, frames=(entry.first, len(entry.times)))

    def _decode_with(self, decode, entry: ChunkEntry, *args):
        """``decode(meta, body, forest, *args)`` of a point chunk, a format error its corruption."""
        meta = self._meta(entry)
        try:
            return decode(meta, self._file.body(entry.ref), self._forest(meta), *args,
                          reference=self._referenced(entry))
        except FormatError as exc:
            raise self._corrupt(entry, exc) from None

    def _referenced(self, entry: ChunkEntry):
        """What a chunk of ``entry``'s track coded against earlier frames reads them through
        (``animz.reference``): frame indices -> their (k, V, 3) float32 points, from earlier
        chunks of the track that reference none (one frame: that frame alone; more: their chunk
        decoded and kept, with the bound of its points)."""
        def frames(indices):
            located = [self._base_frame(entry, int(f)) for f in indices]
            try:
                if len(located) == 1:
                    return self._decode_one(*located[0])[None]
                kept = [self._kept_frames(b) for b, _ in located]
            except CorruptChunkError as exc:  # one line naming both chunks, not the base's error nested
                base = located[0][0]
                raise FormatError(f"it is coded against frames {base.first}..{base.first + len(base.times) - 1}, "
                                  f"whose chunk does not decode ({str(exc).rsplit(': ', 1)[-1]})") from None
            bounds = [k.top_finite for k in {id(k): k for k in kept}.values()]  # each measured once
            return BoundFrames([k[j] for k, (_, j) in zip(kept, located)],
                               (max(t for t, _ in bounds), all(f for _, f in bounds)))
        return frames

    def _kept_frames(self, entry: ChunkEntry) -> list:
        """A chunk's frames as separate read-only (V, 3) arrays, kept in the cache (frame-sized
        blocks: the allocator reuses them, where one (N, V, 3) array would be new pages)."""
        key = ("frames", entry.ref.offset)
        frames = self._cache.get(key)
        if frames is None:
            frames = self._decode_frames(entry)
            for f in frames:
                f.setflags(write=False)
            frames = BoundFrames(frames, bound_of(frames))  # measured once for every chunk reading them
            self._keep(key, frames)  # (a reader without a cache decodes them again next time)
        elif key in self._cache:
            self._cache.move_to_end(key)
        return frames

    def _bases(self, tid: int) -> set:
        """Offsets of the chunks of track ``tid`` that later chunks are coded against."""
        if tid not in self._base_offsets:
            found = set()
            for entry in self._chunks[tid]:
                try:
                    found.update(self._base_frame(entry, f)[0].ref.offset for f in set(referenced_frames(self._meta(entry))))
                except FormatError:
                    pass  # that chunk's decoding says so
            self._base_offsets[tid] = found
        return self._base_offsets[tid]

    def _base_frame(self, entry: ChunkEntry, f: int) -> tuple:
        """(the chunk holding frame ``f`` of ``entry``'s track, f's index in it), checked to lie
        before ``entry`` in a chunk that references no other."""
        entries = self._chunks[entry.track]
        firsts = self._firsts.get(entry.track)
        if firsts is None:
            firsts = self._firsts[entry.track] = [e.first for e in entries]
        i = bisect.bisect_right(firsts, f) - 1
        if i < 0 or f >= entries[i].first + len(entries[i].times) or f >= entry.first:
            raise FormatError(f"it is coded against frame {f}, which no earlier chunk of its track holds")
        base = entries[i]
        meta = self._meta(base)
        if references_others(meta):
            raise FormatError(f"it is coded against frame {f}, whose chunk is coded against others")
        vertices = self._meta(entry).get("vertices")
        if meta.get("vertices") != vertices:
            raise FormatError(f"it is coded against frame {f}, whose chunk has {meta.get('vertices')} vertices, "
                              f"not its {vertices}")
        return base, f - base.first

    def _decode_frames(self, entry: ChunkEntry) -> list:
        return self._decode_with(decode_chunk_frames, entry)

    def _decode_one(self, entry: ChunkEntry, j: int) -> np.ndarray:
        return self._decode_with(decode_chunk_frame, entry, j)

    def segment_labels(self, entry: ChunkEntry):
        """Segment label per vertex of a chunk that stores them (affine and interpolation
        chunks: the encoder's segmentation of that interval), else None."""
        return self._decode_with(decode_chunk_stream, entry, "labels")

    def topology(self, t: float, track=None):
        """Topology (face counts and indices) of ``track`` at time ``t`` (between authored
        times, the earlier one's, as USD holds integer arrays)."""
        tid = self._track_id(track)
        times = self.times(tid)
        if not times.size:
            raise FrameNotFoundError(f"{self.path}: track {self.tracks[tid]} has no frames")
        held = float(times[max(int(np.searchsorted(times, float(t), side="right")) - 1, 0)])
        hit = self._locate(tid, held)
        return self._load_topology(self._topology_record(self._meta(hit[0])))

    def _chunks_between(self, tid: int, lo: float, hi: float) -> Iterator[ChunkEntry]:
        """The chunks of track ``tid`` holding a time ``lo <= t < hi``, in order."""
        return (e for e in self._chunks[tid] if not (e.times[-1] < lo or e.times[0] >= hi))

    def frames(self, start=None, stop=None, track=None) -> Iterator[tuple]:
        """(time, points) for authored times ``start <= t < stop`` of ``track``, in order."""
        tid = self._track_id(track)
        lo, hi = time_span(start, stop)
        for entry in self._chunks_between(tid, lo, hi):
            cached = self._cache.get(entry.ref.offset)
            if cached is None and entry.ref.offset in self._bases(tid):  # later chunks read it too: kept
                cached = self._kept_frames(entry)
            if cached is not None and len(cached) == len(entry.times):
                decoded = [f.copy() for f in cached]
            else:  # sequential reading holds one chunk at a time, each frame its own array
                decoded = self._decode_frames(entry)
            for j, time in enumerate(entry.times):
                if lo <= time < hi:
                    yield time, decoded[j]
                decoded[j] = None  # handed over: the caller owns it now

    # ---- attribute tracks (format 1.1) ----------------------------------------------------

    def _attribute_id(self, path: str) -> int:
        if path not in self._attribute_ids:
            raise FrameNotFoundError(f"{self.path}: no attribute track {path!r} "
                                     f"(attribute tracks: {', '.join(self.attributes[:5]) or 'none'})")
        return self._attribute_ids[path]

    def attribute_path(self, name: str, prim: str | None = None) -> str:
        """The attribute track ``name`` names: a "/Prim.attr" path, or an attribute name (with
        or without ``primvars:``) on ``prim``, or unique in the file."""
        def prim_of(entry):   # as the tracks are named (LAYER:/Prim in a keep-layers file)
            return self._qualified({**entry, "path": entry["prim"]})

        if name in self._attribute_ids and prim in (None, prim_of(self.header["tracks"][self._attribute_ids[name]])):
            return name
        short = name[len("primvars:"):] if name.startswith("primvars:") else name
        entries = self.header["tracks"][len(self.tracks):]   # in the order of self.attributes
        found = [path for path, e in zip(self.attributes, entries)
                 if prim in (None, prim_of(e)) and e["attribute"] in (short, "primvars:" + short)]
        if len(found) != 1:
            where = f" on {prim}" if prim else ""
            raise FrameNotFoundError(
                f"{self.path}: {len(found) or 'no'} attribute tracks named {name!r}{where} "
                f"({', '.join(found[:5] or self.attributes[:5]) or 'none'}; give /Prim.attr)")
        return found[0]

    def attribute_info(self, path: str) -> dict:
        """The header entry of an attribute track: kind, bound, type, interpolation, neighbours."""
        return dict(self.header["tracks"][self._attribute_id(path)])

    def attribute_times(self, path: str) -> np.ndarray:
        return self._times_of(self._attribute_id(path))

    def attribute_chunks(self, path: str, checked: bool = True) -> list:
        return self._entries(self._attribute_id(path), checked)

    def decode_attribute(self, entry: ChunkEntry, index: int | None = None):
        """Values of one attribute chunk, (N, V[, C]) in the attribute's dtype (read-only);
        with ``index``, that sample alone, (V[, C]), an array of the caller's."""
        meta = self._meta(entry)
        try:
            body = self._file.body(entry.ref)
            forest = self._attribute_forest(meta) if meta["vertices"] else None
            values = decode_attribute_chunk(meta, body, forest, index)
        except FormatError as exc:
            raise self._corrupt(entry, exc) from None
        if index is None:
            values.setflags(write=False)
        return values

    def _attribute_forest(self, meta: dict):
        ref = self._topologies.get(meta["topology"])
        if ref is None or ref.meta["digest"] != meta["topology_digest"]:
            raise FormatError(f"{self.path}: topology {meta['topology']} is missing or does not match")
        return self._forest_of(ref, meta, "values")

    def attribute_frame(self, t: float, path: str, exact: bool = False):
        """Values of attribute ``path`` at time code ``t``, in the attribute's dtype, as
        ``UsdAttribute.Get(t)`` gives them (``pipeline.timesamples``): between samples lerped
        (vectors, colours, normals not renormalised) or slerped (quaternions), held for
        integer arrays, across a length change and before a value block, clamped before the
        first and after the last sample; None at a value block and after one until the next
        sample (the stored layer holds blocks; no chunk stores them). ``exact``: only stored
        times, anything else is an error."""
        tid = self._attribute_id(path)
        t = self._time(t, path)
        blocked = self.header["tracks"][tid].get("blocked", ())
        if t in blocked:
            return None
        hit = self._locate(tid, t)
        if hit is None:
            if exact or not (self._chunks[tid] or blocked):
                times = self._times_of(tid)   # for the message only
                span = f"{times[0]:g}..{times[-1]:g}" if times.size else "none"
                raise FrameNotFoundError(f"{self.path}: attribute {path} has no sample at time {t:g} "
                                         f"(stored times {span})")
            lower, upper, alpha = bracket_samples(t, *self._samples_of(tid))
            if lower is None:
                return None
            below, above = self._locate(tid, lower), upper is not None and self._locate(tid, upper)
            if below and above and below[0] is above[0]:   # both samples from one decode of their chunk
                self._touch(("attribute", below[0].ref.offset))
            a = self.attribute_frame(lower, path)
            if upper is None:
                return a
            return interpolate(a, self.attribute_frame(upper, path), alpha, self.header["tracks"][tid]["type"])
        entry, j = hit
        key = ("attribute", entry.ref.offset)   # playback: the chunk stays decoded, as for points
        if key not in self._cache:
            if key not in self._touched:   # first visit: that sample alone (its chunk's later ones not decoded)
                self._touch(key)
                return np.array(self.decode_attribute(entry, j))
            self._keep(key, self.decode_attribute(entry))
        self._cache.move_to_end(key)
        values = self._cache[key]
        return values[j].copy()

    def attribute_frames(self, path: str, start=None, stop=None) -> Iterator[tuple]:
        """(time, values) for the stored times ``start <= t < stop``, one chunk in memory (value
        blocks are the stored layer's)."""
        tid = self._attribute_id(path)
        lo, hi = time_span(start, stop)
        for entry in self._chunks_between(tid, lo, hi):
            values = self.decode_attribute(entry)
            for j, time in enumerate(entry.times):
                if lo <= time < hi:
                    yield time, values[j]
