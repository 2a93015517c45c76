"""The lattice points a chunk stores: within the bound, the ones its predictors guess.

Rounding every frame to its nearest lattice point leaves rounding noise that no predictor can
guess (about one bit a coordinate at 1e-3 of the diagonal). The bound allows any lattice point
whose float32 decoding is within the tolerance of the point: on the cube lattice whose cell
the bound's ball circumscribes, 2.7 of them on average. So the encoder may keep, vertex by
vertex in the order the decoder rebuilds them, the one nearest (L1) to what the chunk's
temporal and spatial predictors predict from the points kept before it: a vertex that moves
as its parent does then codes zeros. Only the encoder changes; a chunk stores the lattice it
chose and decodes as before.

``choose_lattice`` is the rule; ``stages/native.c`` ``animz_choose_lattice`` computes the same
integers (tests/test_rdo.py compares them).
"""
from __future__ import annotations

import numpy as np

from stages import native

# The squared-error limit is the tolerance's square shrunk by this factor, so that the max
# error the encoder measures (a correctly rounded square root) never exceeds the tolerance.
LIMIT_SHRINK = 1.0 - 1e-12

_BITS = ((np.arange(8)[:, None] >> np.arange(3)) & 1).astype(bool)  # corner c, axis a: bit a of c


def members_of(rows: int, groups: np.ndarray | None = None) -> tuple:
    """(member_ptr, members): the point rows of each lattice row; ``groups`` (per point, its
    lattice row, as ``stages.weld.weld_groups`` gives) for a welded chunk, else one each."""
    if groups is None:
        return np.arange(rows + 1, dtype=np.int64), np.arange(rows, dtype=np.int64)
    members = np.argsort(groups, kind="stable").astype(np.int64)
    member_ptr = np.zeros(rows + 1, np.int64)
    np.cumsum(np.bincount(groups, minlength=rows), out=member_ptr[1:])
    return member_ptr, members


def choose_lattice(frames, lattice: np.ndarray, step: float, tolerance: float, forest, temporal_order: int,
                   spatial: str, members: tuple | None = None, use_native: bool | None = None) -> np.ndarray:
    """A copy of ``lattice`` ((N, U, 3), the nearest points of ``frames``: N point arrays of
    (P, 3) float32, or one array) whose frames 1.. are chosen by the rule above for the
    predictors (``temporal_order`` 1 or 2, ``spatial`` none, parent or mean) over ``forest``
    (of the U rows). Per row, the candidates are the 8 corners of each axis' nearest value n
    and its neighbour on the side of the row's first point (n + 1 when point / step >= n);
    those within the bound for every point of the row are allowed, the nearest always; ties
    go to the smaller worst error, then the lower corner. ``members``: ``members_of``'s pair
    (default: row u is point u). Frame 0 is kept."""
    out = np.array(lattice, copy=True, order="C")
    if out.shape[0] < 2 or out.shape[1] == 0:
        return out
    member_ptr, member_rows = members if members is not None else members_of(out.shape[1])
    limit = tolerance * tolerance * LIMIT_SHRINK
    if native.available() if use_native is None else use_native:
        native.choose_lattice(frames, out, step, limit, member_ptr, member_rows, forest, temporal_order, spatial)
        return out
    wide = out.astype(np.int64)
    _choose(frames, wide, step, limit, member_ptr, member_rows, forest, temporal_order, spatial)
    return wide.astype(out.dtype)


def _choose(frames, lat, step, limit, member_ptr, members, forest, temporal_order, spatial):
    """The reference, in place on the int64 ``lat``: vectorised over a forest level at a time
    (a vertex reads only shallower levels, so this is the native kernel's forest order)."""
    rows = lat.shape[1]
    owner = np.repeat(np.arange(rows), np.diff(member_ptr))  # the row of each entry of ``members``
    starts = member_ptr[:-1]
    firsts = members[starts]
    res = np.zeros((rows, 3), np.int64)
    if spatial == "mean":
        nb = forest.earlier_neighbours
        nb_count = np.maximum(np.diff(nb.indptr), 1)[:, None]
    for t in range(1, lat.shape[0]):
        x = np.asarray(frames[t], dtype=np.float32).astype(np.float64)
        n = lat[t].copy()
        o = np.where(x[firsts] / step >= n, n + 1, n - 1)
        sq = [np.square(_decoded(m, step)[owner] - x[members]) for m in (n, o)]
        e2 = np.where(_BITS[:, 0], sq[1][:, None, 0], sq[0][:, None, 0]) + \
            np.where(_BITS[:, 1], sq[1][:, None, 1], sq[0][:, None, 1])
        e2 = e2 + np.where(_BITS[:, 2], sq[1][:, None, 2], sq[0][:, None, 2])
        worst = np.maximum.reduceat(e2, starts, axis=0)  # (U, 8): over each row's points
        valid = (worst <= limit) | (np.arange(8) == 0)
        cand = np.where(_BITS[None], o[:, None, :], n[:, None, :])  # (U, 8, 3)
        tp = 2 * lat[t - 1] - lat[t - 2] if temporal_order == 2 and t >= 2 else lat[t - 1].copy()
        for depth, level in enumerate(forest.levels):
            pred = tp[level].copy()
            if spatial == "parent" and depth:
                pred += res[forest.parent[level]]
            elif spatial == "mean" and depth:
                c = nb_count[level]
                pred += np.floor_divide(nb[level] @ res + c // 2, c)
            l1 = np.abs(cand[level] - pred[:, None, :]).sum(-1)
            l1 = np.where(valid[level], l1, np.iinfo(np.int64).max)
            tie = l1 == l1.min(axis=1)[:, None]
            best = np.where(tie, worst[level], np.inf).argmin(axis=1)  # first of equals: the lower corner
            q = cand[level][np.arange(level.size), best]
            lat[t, level] = q
            res[level] = q - tp[level]


def _decoded(lattice: np.ndarray, step: float) -> np.ndarray:
    """What the quantiser decodes, as float64: one double multiply, rounded to float32."""
    return np.multiply(lattice, step, dtype=np.float64).astype(np.float32).astype(np.float64)
