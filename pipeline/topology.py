"""Topology records: face counts and indices of one track, stored once per change.

Body: one residual stream (the entropy stage) holding the face counts minus 3, then each face
vertex index minus the one before it: mesh index streams are local, so the deltas are small.
"""
from __future__ import annotations

import numpy as np

from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError
from stages.intra import SpanningForest, forest_from_faces
from stages.read import Topology

_CODEC = ZstdResidualCodec(19)  # decoding reads any level


def topology_body(topology: Topology, level: int = 19) -> bytes:
    counts = topology.face_counts.astype(np.int64) - 3
    deltas = np.diff(topology.face_indices.astype(np.int64), prepend=0)
    return ZstdResidualCodec(level).encode(np.concatenate([counts, deltas]))


def topology_from_body(meta: dict, body: bytes) -> Topology:
    faces, indices = int(meta["faces"]), int(meta["indices"])
    values = _CODEC.decode(body, None, (faces + indices,))
    counts = values[:faces] + 3
    idx = np.cumsum(values[faces:])
    if (counts.size and counts.min() < 1) or counts.sum() != indices or \
            (idx.size and (idx.min() < 0 or idx.max() >= 2**31)):
        raise FormatError("topology record decodes to invalid faces")
    return Topology(face_counts=counts.astype(np.int32), face_indices=idx.astype(np.int32))


def forest_for(topology: Topology, vertex_count: int) -> SpanningForest:
    return forest_from_faces(topology.face_counts, topology.face_indices, vertex_count)


def topology_record(track: int, record_id: int, topology: Topology, level: int = 19) -> tuple:
    """(metadata, body, index entry) of the topology record ``record_id`` of ``track``, its
    body at zstd ``level``."""
    meta = {"track": track, "id": record_id, "digest": topology.digest,
            "faces": int(topology.face_counts.size), "indices": int(topology.face_indices.size)}
    return meta, topology_body(topology, level), {"track": track, "id": record_id}


def chunk_entry(track: int, first: int, times) -> dict:
    """The index entry of a chunk (point or attribute) of ``track``."""
    return {"track": track, "first": first, "count": len(times), "t0": times[0], "t1": times[-1]}
