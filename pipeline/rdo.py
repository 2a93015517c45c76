"""The lattice points a chunk stores: within the bound, the ones its predictors guess.

Rounding every frame to its nearest lattice point leaves rounding noise that no predictor can
guess (about one bit a coordinate at 1e-3 of the diagonal). The bound allows any lattice point
whose float32 decoding is within the tolerance of the point: on the cube lattice whose cell
the bound's ball circumscribes, 2.7 of them on average. So the encoder may keep, vertex by
vertex in the order the decoder rebuilds them, the one nearest (L1) to what the chunk's
temporal and spatial predictors predict from the points kept before it: a vertex that moves
as its parent does then codes zeros. Only the encoder changes; a chunk stores the lattice it
chose and decodes as before.

``choose_lattice`` is the rule for points (a Euclidean bound on the cube lattice), as one code
a vertex and frame (so that the points need not outlive it: bounded memory); ``apply`` and
``moved`` make the lattice. ``choose_among`` is the same rule for any lattice whose candidates'
errors the caller computes (octahedral normals, ``pipeline/attrchunk.py``). ``stages/native.c``
computes the same choices (``animz_choose_lattice``, ``animz_choose_frame``; tests/test_rdo.py
compares them).
"""
from __future__ import annotations

import contextlib

import numpy as np

from stages import native
from stages.spatial import rounded_mean
from stages.quantize import UniformQuantizer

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


# code -> the (3,) offset of the chosen point from the nearest: code = sum over a of 3^a (offset + 1)
OFFSETS = np.array([[c % 3 - 1, c // 3 % 3 - 1, c // 9 - 1] for c in range(27)], np.int8)
NEAREST = 13


def choose_lattice(frames, lattice: np.ndarray, step: float, tolerance: float, forest, temporal_order: int,
                   spatial: str, members: tuple | None = None, use_native: bool | None = None) -> tuple:
    """(codes, max error, summed squared error): which lattice point the rule above keeps for
    each row of each frame of ``lattice`` ((N, U, 3), the nearest points of ``frames``: N point
    arrays of (P, 3) float32, or one array), as (N, U) uint8 codes of ``OFFSETS`` (frame 0:
    ``NEAREST``), for the predictors (``temporal_order`` 1 or 2, ``spatial`` none, parent or
    mean) over ``forest`` (of the U rows); the errors are of frames 1.. (``apply`` makes the
    lattice). Per row, the candidates are the 8 corners of each axis' nearest value n and its
    neighbour on the side of the row's first point (n + 1 when the point is at or above n's
    decoding); those within the bound for every point of the row are allowed, the nearest
    always; ties go to the smaller worst error, then the lower corner. ``members``: ``members_of``'s pair
    (default: row u is point u)."""
    count, rows = lattice.shape[:2]
    member_ptr, member_rows = members if members is not None else members_of(rows)
    limit = tolerance * tolerance * LIMIT_SHRINK
    if count < 2 or rows == 0:
        return np.full((count, rows), NEAREST, np.uint8), 0.0, 0.0
    _check_fit(frames, lattice, member_ptr, member_rows, forest)
    if native.available() if use_native is None else use_native:
        codes, max_sq, sum_sq = native.choose_lattice(frames, lattice, step, limit, member_ptr, member_rows, forest,
                                                      temporal_order, spatial)
    else:
        codes, max_sq, sum_sq = _choose(frames, lattice, step, limit, member_ptr, member_rows, forest,
                                        temporal_order, spatial)
    return codes, float(np.sqrt(max_sq)), sum_sq


def apply(lattice: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """The chosen lattice: ``lattice`` (the nearest points) moved by each row's code, in its dtype."""
    out = np.array(lattice, copy=True, order="C")
    _move(out, codes, 1)
    return out


def move(lattice: np.ndarray, codes: np.ndarray) -> None:
    """``lattice`` (the nearest points) becomes the chosen one, in place."""
    _move(lattice, codes, 1)


@contextlib.contextmanager
def moved(lattice: np.ndarray, codes: np.ndarray):
    """``lattice`` (the nearest points) holds the chosen points inside the block, and the
    nearest ones again after it (integers: exactly): one lattice in memory, not two."""
    _move(lattice, codes, 1)
    try:
        yield lattice
    finally:
        _move(lattice, codes, -1)


def _check_fit(frames, lattice: np.ndarray, member_ptr: np.ndarray, members: np.ndarray, forest) -> None:
    """Refuse frames, lattice, members and forest that do not fit each other: the kernel would
    read past its arrays."""
    count, rows = lattice.shape[:2]
    shapes = {np.shape(f) for f in frames}
    shape = shapes.pop() if len(shapes) == 1 else ()
    if len(frames) != count or len(shape) != 2 or shape[1] != 3 or lattice.shape[2:] != (3,):
        raise ValueError(f"choose_lattice needs {count} frames of (points, 3), one for each frame of the lattice")
    if not native.members_fit(member_ptr, members, rows, shape[0]):
        raise ValueError("choose_lattice needs one or more points, within the frames, for every lattice row")
    if forest.order.size != rows:
        raise ValueError(f"choose_lattice needs a forest of the lattice's {rows} rows, not {forest.order.size}")


def _move(lattice: np.ndarray, codes: np.ndarray, sign: int) -> None:
    if codes.shape != lattice.shape[:2] or (codes.size and not 0 <= codes.min() <= codes.max() < len(OFFSETS)):
        raise ValueError("moving a lattice takes a code of OFFSETS for each row of it")  # before any row moves
    if native.available() and lattice.flags.c_contiguous and lattice.dtype in (np.int32, np.int64):
        native.move_lattice(lattice, codes, sign)
        return
    for t in range(lattice.shape[0]):  # a frame's int8 offsets at a time: no lattice-sized temporary
        if sign > 0:
            lattice[t] += OFFSETS[codes[t]]
        else:
            lattice[t] -= OFFSETS[codes[t]]


def _choose(frames, lattice, step, limit, member_ptr, members, forest, temporal_order, spatial):
    """The reference: vectorised over a forest level at a time (a vertex reads only shallower
    levels, so this is the native kernel's forest order)."""
    lat = lattice.astype(np.int64)  # becomes the chosen lattice, frame by frame
    rows = lat.shape[1]
    owner = np.repeat(np.arange(rows), np.diff(member_ptr))  # the row of each entry of ``members``
    starts = member_ptr[:-1]
    firsts = members[starts]
    res = np.zeros((rows, 3), np.int64)
    codes = np.full(lat.shape[:2], NEAREST, np.uint8)
    max_sq = sum_sq = 0.0
    decoded = UniformQuantizer(step=step).decode  # what the decoder gives, float32
    nb, nb_count = _earlier(forest, spatial)
    for t in range(1, lat.shape[0]):
        x = np.asarray(frames[t], dtype=np.float32).astype(np.float64)
        n = lat[t].copy()
        o = np.where(x[firsts] >= decoded(n), n + 1, n - 1)
        sq = [np.square(decoded(m)[owner].astype(np.float64) - x[members]) for m in (n, o)]
        e2 = np.where(_BITS[:, 0], sq[1][:, None, 0], sq[0][:, None, 0]) + \
            np.where(_BITS[:, 1], sq[1][:, None, 1], sq[0][:, None, 1])
        e2 = e2 + np.where(_BITS[:, 2], sq[1][:, None, 2], sq[0][:, None, 2])  # (members, 8)
        worst = np.maximum.reduceat(e2, starts, axis=0)  # (U, 8): over each row's points
        total = np.add.reduceat(e2, starts, axis=0)
        valid = (worst <= limit) | (np.arange(8) == 0)
        cand = np.where(_BITS[None], o[:, None, :], n[:, None, :])  # (U, 8, 3)
        tp = _temporal(lat, t, temporal_order)
        best = np.zeros(rows, np.int64)
        for depth, level in enumerate(forest.levels):
            pred = _prediction(tp, res, level, depth, forest, spatial, nb, nb_count)
            best[level] = _nearest_allowed(cand[level], pred, valid[level], worst[level])
            q = cand[level][np.arange(level.size), best[level]]
            lat[t, level] = q
            res[level] = q - tp[level]
        codes[t] = ((lat[t] - n + 1) * [1, 3, 9]).sum(axis=1)
        pick = np.arange(rows), best
        max_sq = max(max_sq, float(worst[pick].max(initial=0.0)))
        sum_sq += float(total[pick].sum())
    return codes, max_sq, sum_sq


def offsets_around(width: int) -> np.ndarray:
    """(3^W, W) offsets in {-1, 0, 1}^W, the nearest point (all zeros) first, then by how many
    axes they move (the tie order of ``choose_among``)."""
    grid = np.array(np.meshgrid(*[[0, -1, 1]] * width, indexing="ij")).reshape(width, -1).T
    return grid[np.argsort(np.count_nonzero(grid, axis=1), kind="stable")].astype(np.int64)


def octahedral_errors(values: np.ndarray, member_ptr: np.ndarray, members: np.ndarray, nearest: np.ndarray,
                      offsets: np.ndarray, quantizer, chord_sq: float, use_native: bool | None = None) -> np.ndarray:
    """``choose_among``'s errors for one frame of unit vectors on ``quantizer``'s octahedral
    lattice: (U, K), row r's candidates ``nearest[r] + offsets`` as ``quantizer.decode`` gives
    them, each the largest squared chord between a normalised value of the row
    (``values[members[member_ptr[r]:member_ptr[r + 1]]]``) and the normalised candidate, over
    ``chord_sq`` (the bound's); off the square or not finite, inf. Squared chords order
    candidates as their angles do and are exactly rounded sums and products, so the C kernel
    gives these floats bit for bit (no arctan)."""
    fast = native.available() if use_native is None else use_native
    if fast and values.dtype == np.float32 and quantizer.dtype == "float32":
        return native.octahedral_errors(values, member_ptr, members, nearest, offsets, quantizer.scale, chord_sq)
    rows, k = nearest.shape[0], offsets.shape[0]
    cand = nearest[:, None, :].astype(np.int64) + offsets[None]
    outside = (np.abs(cand) > quantizer.scale).any(axis=-1)
    inside = np.clip(cand, -quantizer.scale, quantizer.scale).reshape(1, -1, 2)
    decoded = _unit(quantizer.decode(inside)[0]).reshape(rows, k, 3)  # one frame of U x K: one call
    row_of = np.repeat(np.arange(rows), np.diff(member_ptr))
    first = values[members[member_ptr[:-1]]][row_of]
    own = (values[members] != first).any(axis=1)  # a value equal to its row's first: measured once
    own[member_ptr[:-1]] = True
    picked, at = members[own], row_of[own]
    diff = _unit(values[picked])[:, None, :] - decoded[at]
    chord = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1] + diff[..., 2] * diff[..., 2]) / chord_sq
    worst = np.zeros((rows, k))
    np.maximum.at(worst, at, chord)
    return np.where(np.isfinite(worst) & ~outside, worst, np.inf)


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of 3 normalised in float64, by components in the kernel's order."""
    x, y, z = (v[..., a].astype(np.float64) for a in range(3))
    n = np.sqrt(x * x + y * y + z * z)
    return np.stack([x / n, y / n, z / n], axis=-1)


def choose_among(lattice: np.ndarray, forest, temporal_order: int, spatial: str, offsets: np.ndarray,
                 errors, use_native: bool | None = None) -> np.ndarray:
    """``choose_lattice``'s rule for any lattice (N, U, W) whose bound is not Euclidean in the
    lattice (octahedral normals): the candidates are the nearest point plus each of
    ``offsets`` (``offsets_around``), ``errors(t, candidates)`` gives each candidate's error
    over the bound ((U, K) floats; <= 1 is allowed, the nearest always), ties go to the smaller
    error, then the earlier offset. Frame by frame (``errors`` sees one frame's (U, K, W)
    candidates at a time: bounded memory); returns the chosen lattice, int64."""
    lat = np.array(lattice, dtype=np.int64, copy=True)
    res = np.zeros(lat.shape[1:], np.int64)
    fast = native.available() if use_native is None else use_native
    nb, nb_count = _earlier(forest, spatial) if not fast else (None, None)
    for t in range(1, lat.shape[0]):
        cand = lat[t][:, None, :] + offsets[None]  # (U, K, W)
        err = np.asarray(errors(t, cand), dtype=np.float64)
        if fast:
            order = temporal_order if t >= 2 else 1
            lat[t] = native.choose_frame(err, offsets, lat[t], lat[t - 1], lat[t - 2 if t >= 2 else t - 1], order,
                                         forest, spatial)
            continue
        err = np.where((err <= 1.0) | (np.arange(offsets.shape[0]) == 0), err, np.inf)
        tp = _temporal(lat, t, temporal_order)
        for depth, level in enumerate(forest.levels):
            pred = _prediction(tp, res, level, depth, forest, spatial, nb, nb_count)
            best = _nearest_allowed(cand[level], pred, np.isfinite(err[level]), err[level])
            lat[t, level] = cand[level][np.arange(level.size), best]
            res[level] = lat[t, level] - tp[level]
    return lat


def _earlier(forest, spatial: str) -> tuple:
    """(the earlier-neighbour matrix, its row counts) the mean mode reads; (None, None) else."""
    if spatial != "mean":
        return None, None
    nb = forest.earlier_neighbours
    return nb, np.diff(nb.indptr)


def _temporal(lat, t: int, temporal_order: int) -> np.ndarray:
    """Frame t's temporal prediction from the frames chosen before it (order 1 at t = 1)."""
    return 2 * lat[t - 1] - lat[t - 2] if temporal_order == 2 and t >= 2 else lat[t - 1].copy()


def _prediction(tp, res, level, depth: int, forest, spatial: str, nb, nb_count) -> np.ndarray:
    """A forest level's prediction: its temporal one plus its spatial one from the temporal
    residuals ``res`` of the shallower levels chosen before it."""
    pred = tp[level].copy()
    if spatial == "parent" and depth:
        pred += res[forest.parent[level]]
    elif spatial == "mean" and depth:
        pred += rounded_mean(nb[level] @ res, nb_count[level])
    return pred


def _nearest_allowed(candidates, pred, allowed, errors) -> np.ndarray:
    """Per row of a level, the index of the ``allowed`` candidate ((n, K, W)) nearest in L1 to
    its prediction; ties go to the smaller error, then the lower index (argmin's first)."""
    l1 = np.abs(candidates - pred[:, None, :]).sum(-1)
    l1 = np.where(allowed, l1, np.iinfo(np.int64).max)
    tie = l1 == l1.min(axis=1)[:, None]
    return np.where(tie, errors, np.inf).argmin(axis=1)
