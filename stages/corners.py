"""Face vertex indices as corner copies (topology records, format 1.6).

A mesh's faces come in runs that share vertices: a corner's index is most often one a recent
corner had. Each corner is coded as a symbol, the distance back (1..``window``) to the last
corner with the same index, or 0 for an index given explicitly; the explicit indices follow as
deltas, each from the explicit one before it. Both ways are whole-array numpy passes: the
encoder finds each corner's last equal one by a stable sort, the decoder follows the copies
back to their explicit corner by pointer doubling (log2 of the longest chain passes, each
over the copies not yet there).
On the classic meshes the faces' stream shrinks by 5-36% against one of index deltas (a mesh
numbered at random by far more).
"""
from __future__ import annotations

import numpy as np

from stages.errors import FormatError

WINDOWS = (8, 16, 32, 127)  # distances the encoder may try (127: a symbol's zigzag code fits a byte)


def copy_distances(indices: np.ndarray) -> np.ndarray:
    """Each corner's distance back to the last corner with the same index (0: none)."""
    idx = np.asarray(indices)
    by_value = np.argsort(idx, kind="stable")  # equal indices in corner order
    v = idx[by_value]
    same = v[1:] == v[:-1]
    distance = np.zeros(idx.size, np.int64)
    later = by_value[1:][same]
    distance[later] = later - by_value[:-1][same]
    return distance


def corner_symbols(indices: np.ndarray, window: int, distances: np.ndarray | None = None) -> tuple:
    """(symbols, explicit deltas) of face vertex ``indices``: symbol ``d`` in 1..``window``
    copies the corner ``d`` back, which is the last one with the same index; 0 reads the
    next explicit index, the one before it (0 for the first) plus its delta. ``distances``:
    ``copy_distances(indices)``, when known."""
    idx = np.asarray(indices, np.int64)
    distance = copy_distances(idx) if distances is None else distances
    symbols = np.where(distance <= window, distance, 0)
    explicit = idx[symbols == 0]
    return symbols, np.diff(explicit, prepend=0)


def corner_indices(symbols: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """``corner_symbols``' inverse, int64; a symbol reaching before the first corner, or a
    count of deltas that is not the count of explicit corners, is a FormatError."""
    sym = np.asarray(symbols, np.int64)
    n = sym.size
    pos = np.arange(n, dtype=np.int64)
    if n and (sym.min() < 0 or (sym > pos).any()):
        raise FormatError("a corner copies a corner before the first")
    explicit = sym == 0
    if int(np.count_nonzero(explicit)) != np.asarray(deltas).size:
        raise FormatError("corner symbols and explicit indices disagree in number")
    values = np.cumsum(np.asarray(deltas, np.int64))
    source = pos - sym  # explicit corners are their own source; copies point strictly back
    todo = np.flatnonzero(~explicit[source])  # copies of copies: jump twice as far each pass
    while todo.size:
        source[todo] = source[source[todo]]
        todo = todo[~explicit[source[todo]]]
    return values[np.cumsum(explicit)[source] - 1] if n else values
