"""Intra (keyframe) prediction along the mesh: each vertex is predicted by its parent in a
breadth-first spanning forest of the mesh's edge graph.

The forest depends only on the topology, so encoder and decoder rebuild it identically; its
breadth-first order is also the vertex order of every residual stream, which keeps mesh
neighbours adjacent in the bytes zstd sees.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from stages import native
from stages.codec import Codec, register
from stages.errors import FormatError, InputError


@dataclass(frozen=True, eq=False)
class SpanningForest:
    order: np.ndarray    # (V,) vertices in breadth-first order, component after component
    parent: np.ndarray   # (V,) parent vertex, -1 for roots
    levels: tuple        # per depth, the vertices at that depth (roots first)
    edge_matrix: object = None  # the scipy edge graph it spans, when built that way
    faces: tuple = None         # (face_counts, face_indices), to build ``graph`` when asked
    csr: tuple = None           # (indptr, indices) int64 of the edge graph, from the native builder
    faces_loader: object = None  # () -> (face_counts, face_indices), for a forest read from a file

    @functools.cached_property
    def face_arrays(self) -> tuple:
        """(face_counts, face_indices) int64, checked; loaded on first use for a stored forest."""
        if self.faces is not None:
            return self.faces
        return _checked_faces(*self.faces_loader(), self.order.size)

    @functools.cached_property
    def graph(self):
        """The edge graph (scipy CSR); built on first use (decoding never needs scipy)."""
        if self.edge_matrix is not None:
            return self.edge_matrix
        return edge_graph(*self.face_arrays, self.order.size)

    @functools.cached_property
    def depth(self) -> np.ndarray:
        depth = np.empty(self.order.size, np.int64)
        for d, lv in enumerate(self.levels):
            depth[lv] = d
        return depth

    @functools.cached_property
    def earlier_neighbours(self):
        """Adjacency restricted to neighbours in strictly shallower levels (decoded before)."""
        import scipy.sparse as sp
        n = self.order.size
        coo = self.graph.tocoo()
        keep = self.depth[coo.col] < self.depth[coo.row]
        return sp.csr_matrix((np.ones(int(keep.sum()), np.int64), (coo.row[keep], coo.col[keep])),
                             shape=(n, n))

    @functools.cached_property
    def native_order_parent(self) -> tuple:
        """``order`` and ``parent`` as contiguous int64, for the native kernels."""
        return (np.ascontiguousarray(self.order, dtype=np.int64),
                np.ascontiguousarray(self.parent, dtype=np.int64))

    @functools.cached_property
    def native_roots(self) -> np.ndarray:
        """The roots (first level) as contiguous int64, for the native kernels."""
        return np.ascontiguousarray(self.levels[0] if self.levels else np.zeros(0), dtype=np.int64)

    @functools.cached_property
    def native_neighbours(self) -> tuple:
        """``earlier_neighbours`` as contiguous int64 (indptr, indices), for the native kernels."""
        csr = self.csr
        if csr is None and self.edge_matrix is None and native.available():  # a stored forest: no scipy
            csr = native.edge_csr(*self.face_arrays, self.order.size)
        if csr is None:
            a = self.earlier_neighbours
            return (np.ascontiguousarray(a.indptr, dtype=np.int64),
                    np.ascontiguousarray(a.indices, dtype=np.int64))
        return native.earlier_neighbours(*csr, self.depth)

    @functools.cached_property
    def earlier_by_level(self) -> tuple:
        """Per level below the roots: (vertices, their rows of ``earlier_neighbours``, row counts)."""
        a = self.earlier_neighbours
        count = np.diff(a.indptr)
        return tuple((lv, a[lv], count[lv]) for lv in self.levels[1:])


def forest_of(ctx, shape) -> "SpanningForest":
    """The chain context's forest, checked to span the ``shape[1]`` vertices of (F, V, 3) data."""
    forest = getattr(ctx, "forest", None)
    if forest is None:
        raise FormatError("this codec needs the mesh's spanning forest")
    if len(shape) != 3 or forest.order.size != shape[1]:
        raise FormatError(f"data of shape {list(shape)} does not fit a forest of {forest.order.size} vertices")
    return forest


def _checked_faces(face_counts, face_indices, vertex_count):
    counts = np.asarray(face_counts, dtype=np.int64)
    idx = np.asarray(face_indices, dtype=np.int64)
    if counts.size and (counts.min() < 1 or counts.sum() != idx.size):
        raise InputError("face vertex counts do not match the face vertex indices")
    if idx.size and (idx.min() < 0 or idx.max() >= vertex_count):
        raise InputError(f"face vertex index out of range for {vertex_count} points")
    return counts, idx


def forest_from_faces(face_counts: np.ndarray, face_indices: np.ndarray, vertex_count: int) -> SpanningForest:
    """``spanning_forest(edge_graph(...))``, by the native builder when it is there (no scipy:
    opening a file for one frame stays quick); the same forest either way."""
    counts, idx = _checked_faces(face_counts, face_indices, vertex_count)
    if not native.available():
        return spanning_forest(edge_graph(counts, idx, vertex_count))
    indptr, indices, order, parent, ends = native.spanning_forest(counts, idx, vertex_count)
    levels = tuple(order[a:b] for a, b in zip(np.concatenate([[0], ends[:-1]]), ends))
    return SpanningForest(order=order, parent=parent, levels=levels, faces=(counts, idx), csr=(indptr, indices))


def edge_graph(face_counts: np.ndarray, face_indices: np.ndarray, vertex_count: int):
    """Symmetric adjacency of the polygon edges (n-gons close back to their first vertex)."""
    import scipy.sparse as sp
    counts, idx = _checked_faces(face_counts, face_indices, vertex_count)
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    pos = np.arange(idx.size) - starts
    nxt = np.where(pos + 1 == np.repeat(counts, counts), starts, np.arange(idx.size) + 1)
    a, b = idx, idx[nxt] if idx.size else idx
    keep = a != b
    rows = np.concatenate([a[keep], b[keep]])
    cols = np.concatenate([b[keep], a[keep]])
    g = sp.csr_matrix((np.ones(rows.size, np.int8), (rows, cols)), shape=(vertex_count, vertex_count))
    g.sum_duplicates()
    return g


def spanning_forest(graph) -> SpanningForest:
    """Level-synchronous BFS from the lowest vertex of every component, vectorised per level."""
    from scipy.sparse.csgraph import connected_components
    n = graph.shape[0]
    _, labels = connected_components(graph, directed=False)
    _, roots = np.unique(labels, return_index=True)
    parent = np.full(n, -1, np.int64)
    visited = np.zeros(n, bool)
    visited[roots] = True
    frontier = np.sort(roots)
    levels = [frontier]
    indptr, indices = graph.indptr, graph.indices
    while frontier.size:
        deg = indptr[frontier + 1] - indptr[frontier]
        src = np.repeat(frontier, deg)
        offs = np.repeat(indptr[frontier] - np.cumsum(deg) + deg, deg) + np.arange(deg.sum())
        dst = indices[offs].astype(np.int64)
        fresh = ~visited[dst]
        src, dst = src[fresh], dst[fresh]
        dst, first = np.unique(dst, return_index=True)  # lowest-source parent wins: deterministic
        parent[dst] = src[first]
        visited[dst] = True
        frontier = dst
        if dst.size:
            levels.append(dst)
    order = np.concatenate(levels) if levels else np.zeros(0, np.int64)
    return SpanningForest(order=order, parent=parent, levels=tuple(levels), edge_matrix=graph)


@register
@dataclass(frozen=True)
class TreeDeltaIntra(Codec):
    """Residual of a vertex = its lattice coordinate minus its parent's; roots minus the previous root."""
    codec_id = "animz.intra.tree-delta"

    def encode(self, lattice: np.ndarray, ctx) -> np.ndarray:
        """(F, V, 3) lattice (F = 1 for a keyframe) -> residuals of the same shape."""
        forest = forest_of(ctx, lattice.shape)
        x = lattice.swapaxes(0, 1)  # vertices first: the forest indexes them
        pred = np.zeros_like(x)
        child = forest.parent >= 0
        pred[child] = x[forest.parent[child]]
        roots = forest.native_roots
        pred[roots[1:]] = x[roots[:-1]]
        return np.ascontiguousarray((x - pred).swapaxes(0, 1))

    def decode(self, residual: np.ndarray, ctx, shape=None) -> np.ndarray:
        forest = forest_of(ctx, residual.shape)
        r = residual.swapaxes(0, 1)
        out = np.empty_like(r)
        roots = forest.native_roots
        out[roots] = np.cumsum(r[roots], axis=0)
        for level in forest.levels[1:]:
            out[level] = out[forest.parent[level]] + r[level]
        return np.ascontiguousarray(out.swapaxes(0, 1))


@register
@dataclass(frozen=True)
class RawIntra(Codec):
    """No intra prediction: the residual is the lattice coordinate itself (the simple
    baseline's keyframe; smaller than tree-delta on meshes whose neighbours are far apart)."""
    codec_id = "animz.intra.none"

    def encode(self, lattice: np.ndarray, ctx) -> np.ndarray:
        return lattice

    def decode(self, residual: np.ndarray, ctx, shape=None) -> np.ndarray:
        return residual
