"""12-parameter affine motion per segment (paper Eqs. 2-6), fitted by least squares.

The motion v = x' - x of a vertex is modelled as v = A x + b (A 3x3, b 3). Fitted on centred
coordinates, all segments at once (batched 3x3 solves). Segments with fewer than 4 vertices or
nearly coplanar ones fall back to a similarity (rotation, uniform scale, translation; Umeyama),
and segments of 1-2 vertices to a translation.
"""
from __future__ import annotations

import numpy as np

from stages.errors import FormatError


def _segment_sums(labels, values, count):
    """Per-segment sums; bincount adds in input order, exactly as np.add.at would, ~10x faster."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((count, flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.bincount(labels, weights=flat[:, j], minlength=count)
    return out.reshape((count,) + values.shape[1:])


def fit_affine(x: np.ndarray, y: np.ndarray, labels: np.ndarray, count: int | None = None,
               weights_cond: float = 1e-6) -> np.ndarray:
    """(S, 3, 4) motion parameters [A | b] with y - x ~= A x + b per segment."""
    x = np.asarray(x, np.float64)
    v = np.asarray(y, np.float64) - x
    s = int(labels.max()) + 1 if count is None else count
    n = np.bincount(labels, minlength=s).astype(np.float64)
    nz = np.maximum(n, 1)[:, None]
    mx = _segment_sums(labels, x, s) / nz
    mv = _segment_sums(labels, v, s) / nz
    xc = x - mx[labels]
    vc = v - mv[labels]
    cxx = _segment_sums(labels, xc[:, :, None] * xc[:, None, :], s)
    cvx = _segment_sums(labels, vc[:, :, None] * xc[:, None, :], s)
    eig = np.linalg.eigvalsh(cxx)
    full = (n >= 4) & (eig[:, 0] > weights_cond * np.maximum(eig[:, 2], 1e-300))
    a = np.zeros((s, 3, 3))
    if full.any():
        a[full] = np.linalg.solve(cxx[full], cvx[full].transpose(0, 2, 1)).transpose(0, 2, 1)
    sim = ~full & (n >= 3) & (eig[:, 1] > weights_cond * np.maximum(eig[:, 2], 1e-300))
    if sim.any():
        # Umeyama: y_c = s R x_c; motion matrix A = s R - I
        cyx = cvx[sim] + cxx[sim]
        u, sig, vt = np.linalg.svd(cyx)
        d = np.ones((sim.sum(), 3))
        d[:, 2] = np.sign(np.linalg.det(u @ vt))
        rot = u @ (d[:, :, None] * vt)
        var = np.trace(cxx[sim], axis1=1, axis2=2)
        scale = (sig * d).sum(1) / np.maximum(var, 1e-300)
        a[sim] = scale[:, None, None] * rot - np.eye(3)
    b = mv - np.einsum("sij,sj->si", a, mx)
    return np.concatenate([a, b[:, :, None]], axis=2)


def apply_affine(x: np.ndarray, labels: np.ndarray, params: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """x + alpha * (A x + b), per vertex with its segment's parameters."""
    x = np.asarray(x, np.float64)
    p = params[labels]
    motion = np.einsum("vij,vj->vi", p[:, :, :3], x) + p[:, :, 3]
    return x + alpha * motion


def checked_labels(labels: np.ndarray, vertices: int, segments: int) -> np.ndarray:
    """A decoded ``labels`` stream: one segment 0..S-1 per vertex, 1 <= S <= V."""
    if not (1 <= segments <= max(vertices, 1)):
        raise FormatError(f"chunk declares an invalid segment count {segments!r}")
    if labels.shape != (vertices,):
        raise FormatError(f"labels stream holds {list(labels.shape)}, expected [{vertices}]")
    if labels.size and (labels.min() < 0 or labels.max() >= segments):
        raise FormatError("chunk has segment labels out of range")
    return labels
