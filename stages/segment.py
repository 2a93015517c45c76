"""Segmentation stages: a label per vertex, from motion direction, position or mesh topology.

- ``MotionSphereSegmenter`` (paper 2.3): the motion vector of each vertex between two frames
  falls in a direction cell of the 8-4 or 6-4 sphere subdivision; vertices that barely move
  form a static segment; empty cells vanish; tiny segments merge with their most-connected
  neighbour; optionally merged down to at most ``max_segments``.
- ``SpatialClusterSegmenter`` (paper 2.1): k-means of triangle centroids from seed triangles.
- ``TopologySegmenter`` (paper 2.2): connected components of the mesh.
Labels are 0..S-1, deterministic, and every loop is over segments, not vertices.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from stages.codec import Component
from stages.sphere import direction_cells


def compact_labels(labels: np.ndarray) -> np.ndarray:
    """Renumber labels 0..S-1 in order of first appearance (empty cells vanish)."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(first.size, np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    return rank[inverse.ravel()]


def segment_adjacency(labels: np.ndarray, graph: sp.csr_matrix) -> sp.csr_matrix:
    """(S, S) count of mesh edges between segments."""
    coo = graph.tocoo()
    a, b = labels[coo.row], labels[coo.col]
    keep = a != b
    s = int(labels.max()) + 1 if labels.size else 0
    return sp.csr_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(s, s))


def merge_segments(labels: np.ndarray, graph: sp.csr_matrix, min_size: int = 1,
                   max_segments: int | None = None, frozen: int | None = None) -> np.ndarray:
    """Merge the smallest segment into its most-connected neighbour while it is smaller than
    ``min_size`` or there are more than ``max_segments``. Segment ``frozen`` (the static one)
    is never merged away. Isolated segments merge into the largest one."""
    labels = compact_labels(labels)
    while True:
        sizes = np.bincount(labels)
        alive = np.flatnonzero(sizes)
        if alive.size <= 1:
            break
        candidates = alive if frozen is None else alive[alive != frozen]
        small = candidates[np.argsort(sizes[candidates], kind="stable")]
        too_many = max_segments is not None and alive.size > max_segments
        victim = next((s for s in small if sizes[s] < min_size), small[0] if too_many else None)
        if victim is None:
            break
        adj = segment_adjacency(labels, graph).getrow(victim).toarray().ravel()
        adj[victim] = 0
        target = int(np.argmax(adj)) if adj.max() > 0 else int(alive[np.argmax(sizes[alive])])
        if target == victim:
            break
        labels[labels == victim] = target
    return compact_labels(labels)


@dataclass(frozen=True)
class MotionSphereSegmenter(Component):
    codec_id = "animz.segment.motion-sphere"
    scheme: str = "8-4"
    level: int = 1
    static_threshold: float = 0.0   # |MV| at or below this is static (scene units)
    min_size: int = 4
    max_segments: int | None = None

    def __post_init__(self):
        if self.scheme not in ("8-4", "6-4") or not (0 <= self.level <= 8):
            raise ValueError("scheme must be 8-4 or 6-4 and level 0..8")

    def segment(self, reference: np.ndarray, target: np.ndarray, graph: sp.csr_matrix) -> np.ndarray:
        motion = np.asarray(target, np.float64) - np.asarray(reference, np.float64)
        length = np.linalg.norm(motion, axis=1)
        static = length <= self.static_threshold
        cells = direction_cells(np.where(static[:, None], [1.0, 0, 0], motion), self.scheme, self.level) + 1
        cells[static] = 0
        frozen = 0 if static.any() else None
        labels = compact_labels(cells)
        if frozen is not None:
            frozen = int(labels[np.flatnonzero(static)[0]])
        return merge_segments(labels, graph, self.min_size, self.max_segments, frozen)


@dataclass(frozen=True)
class SpatialClusterSegmenter(Component):
    """k-means of triangle centroids, seeded by farthest-point sampling from triangle 0."""
    codec_id = "animz.segment.spatial"
    clusters: int = 4
    iterations: int = 20

    def segment(self, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        p = np.asarray(points, np.float64)
        centroids = p[triangles].mean(axis=1)
        k = min(self.clusters, len(centroids))
        seeds = [0]
        dist = np.linalg.norm(centroids - centroids[0], axis=1)
        for _ in range(1, k):
            seeds.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(centroids - centroids[seeds[-1]], axis=1))
        centers = centroids[seeds]
        for _ in range(self.iterations):
            d2 = ((centroids[:, None, :] - centers[None]) ** 2).sum(-1)
            tri_label = np.argmin(d2, axis=1)
            counts = np.bincount(tri_label, minlength=k)[:, None]
            sums = np.zeros((k, 3))
            np.add.at(sums, tri_label, centroids)
            new = np.where(counts > 0, sums / np.maximum(counts, 1), centers)
            if np.allclose(new, centers):
                break
            centers = new
        d2 = ((p[:, None, :] - centers[None]) ** 2).sum(-1)
        return compact_labels(np.argmin(d2, axis=1))


@dataclass(frozen=True)
class TopologySegmenter(Component):
    codec_id = "animz.segment.topology"

    def segment(self, graph: sp.csr_matrix) -> np.ndarray:
        return compact_labels(connected_components(graph, directed=False)[1])


def refine_by_motion(x: np.ndarray, y: np.ndarray, labels: np.ndarray, graph: sp.csr_matrix,
                     iterations: int = 5, min_size: int = 4) -> np.ndarray:
    """Beyond the paper: reassign each vertex to the segment (its own or a mesh neighbour's,
    which keeps segments spatially coherent) whose affine motion predicts it best, refit, repeat."""
    from stages.affine import apply_affine, fit_affine

    labels = compact_labels(labels)
    target = np.asarray(y, np.float64)
    coo = graph.tocoo()
    for _ in range(iterations):
        params = fit_affine(x, y, labels)
        own = np.linalg.norm(apply_affine(x, labels, params) - target, axis=1)
        cand = labels[coo.col]
        pred = x[coo.row] + np.einsum("eij,ej->ei", params[cand][:, :, :3], x[coo.row]) + params[cand][:, :, 3]
        err = np.linalg.norm(pred - target[coo.row], axis=1)
        best_err = own.copy()
        np.minimum.at(best_err, coo.row, err)
        better = (err < own[coo.row]) & (err == best_err[coo.row])
        new = labels.copy()
        rows, first = np.unique(coo.row[better], return_index=True)
        new[rows] = cand[better][first]
        if np.array_equal(new, labels):
            break
        labels = merge_segments(new, graph, min_size=min_size)
    return labels


def _fit_errors(x, y, labels):
    """Per-segment sum of squared affine-fit errors and vertex counts."""
    from stages.affine import apply_affine, fit_affine
    count = int(labels.max()) + 1
    err = np.sum((apply_affine(x, labels, fit_affine(x, y, labels, count)) - y) ** 2, axis=1)
    return np.bincount(labels, weights=err, minlength=count), np.bincount(labels, minlength=count)


def split_poor_segments(x, y, labels, threshold: float, min_size: int = 8) -> np.ndarray:
    """Split every segment whose RMS fit error exceeds ``threshold`` in two, by the principal
    direction of what its affine motion misses (vertices the model errs on alike go together);
    keep a split only if it removes at least half of that segment's error."""
    from stages.affine import apply_affine, fit_affine
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    labels = compact_labels(labels)
    sse, n = _fit_errors(x, y, labels)
    next_label = int(labels.max()) + 1
    for s in np.flatnonzero((n >= 2 * min_size) & (sse > threshold ** 2 * np.maximum(n, 1))):
        members = np.flatnonzero(labels == s)
        local = np.zeros(members.size, np.int64)
        miss = y[members] - apply_affine(x[members], local, fit_affine(x[members], y[members], local, 1))
        centred = miss - miss.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        proj = centred @ axis
        trial = labels.copy()
        trial[members[proj > np.median(proj)]] = next_label
        t_sse, _ = _fit_errors(x, y, compact_labels(trial))
        if t_sse.sum() < sse.sum() - 0.5 * sse[s]:
            labels, next_label = trial, next_label + 1
    return compact_labels(labels)


def merge_agreeing_segments(x, y, labels, graph: sp.csr_matrix, tolerance: float) -> np.ndarray:
    """Merge neighbouring segments while one affine motion fits their union within
    ``tolerance`` RMS (fewer parameters for the same motion)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    labels = compact_labels(labels)
    while True:
        adj = segment_adjacency(labels, graph).tocoo()
        pairs = sorted({(min(a, b), max(a, b)) for a, b in zip(adj.row, adj.col)})
        merged = False
        for a, b in pairs:
            members = (labels == a) | (labels == b)
            sse, n = _fit_errors(x[members], y[members], np.zeros(int(members.sum()), np.int64))
            if sse[0] <= tolerance ** 2 * n[0]:
                labels = compact_labels(np.where(labels == b, a, labels))
                merged = True
                break
        if not merged:
            return labels
