"""Topology records: face counts and indices of one track, stored once per change.

Body: one residual stream (the entropy stage) holding the face counts minus 3, then each face
vertex index minus the one before it: mesh index streams are local, so the deltas are small.
Or (format 1.6, metadata key ``corners``) two: the face counts minus 3 and each corner's
symbol (``stages/corners.py``: a copy of a recent corner, or 0), then the explicit indices'
deltas; the encoder keeps whichever is smaller. Large meshes (format 1.2) append a residual
stream of the spanning forest the chunks use (metadata key ``forest``), so that opening a
file for one frame neither decodes the faces nor rebuilds the forest.
"""
from __future__ import annotations

import numpy as np

from stages import native
from stages.corners import copy_distances, corner_indices, corner_symbols
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError
from stages.intra import SpanningForest, forest_from_faces
from stages.read import Topology

_CODEC = ZstdResidualCodec(19)  # decoding reads any level


def _delta_values(topology: Topology) -> np.ndarray:
    """The integers of format 1.0's faces stream: counts minus 3, then index deltas."""
    counts = topology.face_counts.astype(np.int64) - 3
    return np.concatenate([counts, np.diff(topology.face_indices.astype(np.int64), prepend=0)])


def topology_body(topology: Topology, level: int = 19) -> bytes:
    """The faces' stream of format 1.0."""
    return ZstdResidualCodec(level).encode(_delta_values(topology))


FACES_TRIAL_LEVEL = 3  # the codings are ranked at this zstd level, the one kept stored at the effort's


def faces_part(topology: Topology, level: int = 19, windows=()) -> tuple:
    """(bytes, extra metadata) of the faces, at zstd ``level``: the 1.0 stream (no metadata),
    or the corner copies under one of ``windows`` (``corners``: the first stream's length),
    whichever ``FACES_TRIAL_LEVEL`` makes smallest (of equals, the 1.0 stream, which every
    reader decodes; then the first window). Ranked at 3, a classic mesh's codings cost 1-6 ms
    against 2-12 ms each at 15, and 3 picks the window 15 does or one within 1% of it (at
    1, samba's took 127, 4% larger than 16). Faces whose 1.0 stream takes under a bit an
    index (the crowd's tiled grid: 111 bytes for 374,880) are not tried as corner copies."""
    if not windows:
        return topology_body(topology, level), {}
    trial_level = min(level, FACES_TRIAL_LEVEL)
    trial = ZstdResidualCodec(trial_level)
    legacy = [_delta_values(topology)]
    candidates = [(legacy, None, [trial.encode(legacy[0])])]  # (streams, window, their trial bytes)
    if 8 * len(candidates[0][2][0]) > topology.face_indices.size:  # else under a bit an index
        counts = topology.face_counts.astype(np.int64) - 3
        distances = copy_distances(topology.face_indices)
        for window in windows:
            symbols, deltas = corner_symbols(topology.face_indices, window, distances)
            streams = [np.concatenate([counts, symbols]), deltas]
            candidates.append((streams, window, [trial.encode(v) for v in streams]))
    streams, window, parts = min(candidates, key=lambda c: sum(map(len, c[2])))
    if trial_level != level:
        parts = [ZstdResidualCodec(level).encode(v) for v in streams]
    return b"".join(parts), ({} if window is None else {"corners": {"bytes": len(parts[0])}})


STORED_FOREST_VERTICES = 50_000  # from here on rebuilding the forest costs a cold open > 3 ms;
# below, its bytes (0.4-5 % of the classic files) would cost more than the milliseconds saved


def _parts(meta: dict, body: bytes) -> tuple:
    """(the faces' stream, the stored forest's stream or None) of a topology record's body."""
    forest = meta.get("forest")
    if forest is None:
        return body, None
    size = int(forest["bytes"])  # JSON Schema's integers include 3.0
    if size > len(body):
        raise FormatError("topology record is shorter than its stored forest")
    return body[:len(body) - size], body[len(body) - size:]


def topology_from_body(meta: dict, body: bytes) -> Topology:
    faces, indices = int(meta["faces"]), int(meta["indices"])
    part = _parts(meta, body)[0]
    corners = meta.get("corners")
    if corners is None:
        values = _CODEC.decode(part, None, (faces + indices,))
        idx = np.cumsum(values[faces:])
    else:
        size = int(corners["bytes"])
        if size > len(part):
            raise FormatError("topology record is shorter than its corner symbols")
        values = _CODEC.decode(part[:size], None, (faces + indices,))
        symbols = values[faces:]
        explicit = int(np.count_nonzero(symbols == 0))
        idx = corner_indices(symbols, _CODEC.decode(part[size:], None, (explicit,)))
    counts = values[:faces] + 3
    # each count within 1..indices before they are summed: counts near 2^62 would wrap the
    # int64 sum to ``indices`` (and truncate to 0 or less in int32)
    if (counts.size and (counts.min() < 1 or counts.max() > indices)) or counts.sum() != indices or \
            (idx.size and (idx.min() < 0 or idx.max() >= 2**31)):
        raise FormatError("topology record decodes to invalid faces")
    return Topology(face_counts=counts.astype(np.int32), face_indices=idx.astype(np.int32))


def forest_for(topology: Topology, vertex_count: int) -> SpanningForest:
    return forest_from_faces(topology.face_counts, topology.face_indices, vertex_count)


def forest_body(forest: SpanningForest, level: int = 19) -> bytes:
    """One residual stream at zstd ``level``: the level sizes, then the order's deltas, then
    the deltas of each vertex's parent's position in the order (-1 for roots), vertex after
    vertex in order."""
    order = forest.order.astype(np.int64)
    position = np.empty(order.size, np.int64)
    position[order] = np.arange(order.size)
    parent = forest.parent[order]
    parent_position = np.where(parent >= 0, position[np.maximum(parent, 0)], -1)
    sizes = np.array([lv.size for lv in forest.levels], np.int64)
    return ZstdResidualCodec(level).encode(np.concatenate([sizes, np.diff(order, prepend=0),
                                                        np.diff(parent_position, prepend=0)]))


def forest_from_body(meta: dict, data: bytes, faces_loader) -> SpanningForest:
    """The stored forest, checked to be one the kernels can run on: the order a permutation,
    every vertex's parent on the level before its own (roots: none)."""
    vertices, levels = int(meta["vertices"]), int(meta["levels"])
    if levels > vertices:  # else a small stream could declare 8 x 10^9 bytes of levels
        raise FormatError("stored forest has more levels than vertices")
    values = _CODEC.decode(data, None, (levels + 2 * vertices,))
    built = native.forest_from_stream(values, levels, vertices) if native.available() else \
        _forest_from_values(values, levels, vertices)
    if built is None:
        raise FormatError("stored forest is not a breadth-first forest of its vertices")
    order, parent, ends = built
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    return SpanningForest(order=order, parent=parent, levels=tuple(order[a:b] for a, b in zip(starts, ends)),
                          faces_loader=faces_loader)


def _forest_from_values(values: np.ndarray, levels: int, vertices: int):
    """``native.forest_from_stream`` on numpy: (order, parent, level ends) or None."""
    sizes = values[:levels]
    order = np.cumsum(values[levels:levels + vertices])
    parent_position = np.cumsum(values[levels + vertices:])
    ends = np.cumsum(sizes)
    if (levels and (sizes.min() < 1 or ends[-1] != vertices)) or (not levels and vertices):
        return None
    if vertices and (order.min() < 0 or order.max() >= vertices or
                     np.bincount(order, minlength=vertices).max() != 1):
        return None
    starts = ends - sizes
    lowest = np.repeat(np.concatenate([[-1], starts[:-1]]), sizes)  # the level before's span;
    if np.any((parent_position < lowest) | (parent_position >= np.repeat(starts, sizes))):  # roots: -1
        return None
    parent = np.empty(vertices, np.int64)
    parent[order] = np.where(parent_position >= 0, order[np.maximum(parent_position, 0)], -1)
    return order, parent, ends


def stored_forest(meta: dict, body: bytes, vertices: int, faces_loader):
    """The forest a topology record stores for ``vertices`` values, else None (rebuild it)."""
    info = meta.get("forest")
    if info is None or info["vertices"] != vertices:
        return None
    return forest_from_body(info, _parts(meta, body)[1], faces_loader)


def topology_record(track: int, record_id: int, topology: Topology, level: int = 19,
                    forest: SpanningForest | None = None, windows=()) -> tuple:
    """(metadata, body, index entry) of the topology record ``record_id`` of ``track``, its
    faces at zstd ``level`` (``faces_part``: corner copies tried under ``windows``); with
    ``forest`` (the chunks' forest, on meshes of ``STORED_FOREST_VERTICES`` or more), that
    too, at the same level: a forest's stream is
    as small at 3 or 15 as at 19 (samba's 15,067 / 15,090 / 15,122 bytes, dance's 4,559 /
    3,974 / 3,956), and 19 took the 100k-vertex crowd's 22 ms, 4% of a fast encode."""
    meta = {"track": track, "id": record_id, "digest": topology.digest,
            "faces": int(topology.face_counts.size), "indices": int(topology.face_indices.size)}
    body, extra = faces_part(topology, level, windows)
    meta.update(extra)
    if forest is not None and forest.order.size >= STORED_FOREST_VERTICES:
        stream = forest_body(forest, level)
        meta["forest"] = {"vertices": int(forest.order.size), "levels": len(forest.levels), "bytes": len(stream)}
        body += stream
    return meta, body, {"track": track, "id": record_id}


def chunk_entry(track: int, first: int, times) -> dict:
    """The index entry of a chunk (point or attribute) of ``track``."""
    return {"track": track, "first": first, "count": len(times), "t0": times[0], "t1": times[-1]}
