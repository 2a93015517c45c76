"""Topology records: face counts and indices of one track, stored once per change."""
from __future__ import annotations

import numpy as np
import zstandard

from stages.errors import FormatError
from stages.intra import SpanningForest, edge_graph, spanning_forest
from stages.read import Topology


def topology_body(topology: Topology) -> bytes:
    raw = topology.face_counts.astype("<i4").tobytes() + topology.face_indices.astype("<i4").tobytes()
    return zstandard.ZstdCompressor(level=19).compress(raw)


def topology_from_body(meta: dict, body: bytes) -> Topology:
    faces, indices = int(meta["faces"]), int(meta["indices"])
    expected = 4 * (faces + indices)
    try:
        declared = zstandard.frame_content_size(body)
        if declared > expected:
            raise FormatError(f"topology declares {declared} bytes, expected {expected}")
        raw = zstandard.ZstdDecompressor().decompress(body, max_output_size=max(expected, 1))
    except zstandard.ZstdError as exc:
        raise FormatError(f"topology record does not decompress ({exc})") from None
    if len(raw) != expected:
        raise FormatError(f"topology record holds {len(raw)} bytes, expected {expected}")
    arr = np.frombuffer(raw, dtype="<i4")
    return Topology(face_counts=arr[:faces].astype(np.int32), face_indices=arr[faces:].astype(np.int32))


def forest_for(topology: Topology, vertex_count: int) -> SpanningForest:
    return spanning_forest(edge_graph(topology.face_counts, topology.face_indices, vertex_count))
