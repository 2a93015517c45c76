"""Distortion metrics: KG error, E_dist (paper Eq. 7), max and RMS vertex error, bpvf."""
from __future__ import annotations

import numpy as np


def e_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Eq. (7): mean of the two directed mean squared nearest-vertex distances."""
    from scipy.spatial import cKDTree  # only here: the decoder imports this module too
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return 0.5 * (float(np.mean(da ** 2)) + float(np.mean(db ** 2)))


def kg_error(original: np.ndarray, decoded: np.ndarray) -> float:
    """Karni & Gotsman: 100 * ||A - A~|| / ||A - E(A)||, E(A) the per-frame centroid; (F, V, 3)."""
    a = np.asarray(original, np.float64)
    d = np.asarray(decoded, np.float64)
    centred = a - a.mean(axis=1, keepdims=True)
    return 100.0 * float(np.linalg.norm(a - d) / np.linalg.norm(centred))


def vertex_errors(original: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    diff = np.asarray(decoded, np.float64) - np.asarray(original, np.float64)
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


def max_rms(original, decoded):
    e = vertex_errors(original, decoded)
    return float(e.max(initial=0.0)), float(np.sqrt(np.mean(e ** 2))) if e.size else 0.0
