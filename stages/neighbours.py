"""Neighbour structures of attribute tracks, as face lists whose polygon sides are the edges
the spanning forest follows (``stages.intra.forest_from_faces`` builds the forest, so every
spatial predictor works unchanged): 2-gons along a chain or each curve, the mesh's faces, the
mesh lifted onto face corners, or no edges at all. Stored in topology records (FORMAT.md)."""
from __future__ import annotations

import numpy as np

from stages.read import Topology


def _no_edges() -> Topology:
    """No faces: every element a root of its own (the forest has no edges)."""
    return Topology(np.zeros(0, np.int32), np.zeros(0, np.int32))


def chain(vertices: int) -> Topology:
    """2-gons (i-1, i): each element's forest parent is the one before it."""
    if vertices < 2:
        return _no_edges()
    pairs = np.stack([np.arange(vertices - 1), np.arange(1, vertices)], 1).ravel()
    return Topology(np.full(vertices - 1, 2, np.int32), pairs.astype(np.int32))


def curves(counts: np.ndarray, vertices: int) -> Topology:
    counts = np.asarray(counts, np.int64)
    if counts.sum() != vertices or (counts.size and counts.min() < 1):
        return chain(vertices)
    ends = np.cumsum(counts)
    first_of_curve = np.zeros(vertices, bool)
    first_of_curve[ends[:-1]] = True
    i = np.flatnonzero(~first_of_curve[1:]) + 1  # vertices continuing a curve
    pairs = np.stack([i - 1, i], 1).ravel()
    return Topology(np.full(i.size, 2, np.int32), pairs.astype(np.int32))


def corners(counts: np.ndarray, indices: np.ndarray, points: int, vertices: int) -> Topology:
    """Faces lifted onto face corners: each vertex's first corner stands for it in the mesh
    faces; its other corners hang off it by 2-gons (smooth normals repeat there exactly)."""
    indices = np.asarray(indices, np.int64)
    if indices.size != vertices or (indices.size and (indices.max() >= points or indices.min() < 0)):
        return chain(vertices)
    first = np.full(points, -1, np.int64)
    corner = np.arange(indices.size)
    order = np.argsort(indices, kind="stable")
    sorted_idx = indices[order]
    starts = np.r_[True, sorted_idx[1:] != sorted_idx[:-1]] if sorted_idx.size else np.zeros(0, bool)
    first[sorted_idx[starts]] = order[starts]
    lifted = first[indices]
    others = corner[lifted != corner]
    pairs = np.stack([lifted[others], others], 1).ravel()
    face_counts = np.concatenate([np.asarray(counts, np.int64), np.full(others.size, 2)])
    return Topology(face_counts.astype(np.int32), np.concatenate([lifted, pairs]).astype(np.int32))


def neighbour_structure(neighbours: str, sources, time, vertices: int, points: int) -> Topology:
    """The structure named ``neighbours`` at ``time`` for ``vertices`` values; ``sources`` are
    the prim's structure attributes (mesh counts and indices, or curve counts), ``points`` its
    point count. Falls back to a chain when the values do not match the structure."""
    if neighbours == "none":
        return _no_edges()
    if neighbours == "curves":
        return curves(np.asarray(sources[0].Get(time) or [], np.int64), vertices)
    if neighbours in ("mesh", "corners"):
        counts = np.asarray(sources[0].Get(time) or [], np.int64)
        indices = np.asarray(sources[1].Get(time) or [], np.int64)
        ok = counts.size and counts.min() >= 1 and counts.sum() == indices.size
        if neighbours == "mesh" and ok and points == vertices and (not indices.size or (indices.max() < vertices and indices.min() >= 0)):
            return Topology(counts.astype(np.int32), indices.astype(np.int32))
        if neighbours == "corners" and ok:
            return corners(counts, indices, points, vertices)
    return chain(vertices)
