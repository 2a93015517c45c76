"""Welded vertices: a chunk whose vertices move in groups of identical lattice trajectories
codes each group once (format 1.4).

Meshes split at UV seams and hard edges (most glTF and game assets), and triangle soups, carry
several copies of one point: cesiumman 3,273 vertices for 2,338 trajectories, fox-run 1,728
for 290. A copy's lattice trajectory equals its group's, so coding one vertex per group and
copying it back loses nothing, and the welded mesh (faces through the same map) joins what the
split cut apart, where spatial prediction then reaches across the seams.

``welds`` stream: per vertex v, ``new(v) - group(v)``, where groups are numbered in order of
their first vertex and ``new(v)`` is the number of groups whose first vertex comes before v: 0
for the first vertex of a group, else how many groups back its group began (small where copies
are near each other in the vertex order).
"""
from __future__ import annotations

import collections
import threading
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from stages import native
from stages.codec import Codec, register
from stages.errors import FormatError
from stages.intra import forest_from_faces

# Welding pays once it drops this share of the vertices, at least MIN_WELDED of them, of a
# chunk of MIN_VERTICES or more over MIN_FRAMES frames or more: the map and its metadata cost
# about 2 bytes a copy and 80 bytes, and zstd already codes a copy as a match of a few bytes
# (BrainStem, 4.7% copies: 3.8% smaller; 40-60 particles waiting at an emitter: 8% larger
# welded; a 304-vertex grid with 16 copies on one seam: 0.4% larger).
MIN_SHARE, MIN_WELDED, MIN_VERTICES, MIN_FRAMES = 1 / 64, 32, 256, 4


def weld_codes(lattice: np.ndarray, values=None, min_vertices: int = MIN_VERTICES, min_frames: int = MIN_FRAMES):
    """The ``welds`` codes of an (N, V, W) or (N, V) lattice, or None when welding would not pay:
    vertices whose trajectories are equal in every frame and component share a group, among
    those whose ``values`` (the frames quantised, if given) are bit for bit equal in the
    first, middle and last frames (else: whose lattice rows are). ``min_vertices``,
    ``min_frames``: below them, None (a weld's metadata and side stream can cost more than it
    saves: smaller meshes and shorter chunks are welded only where a trial shows it pays)."""
    lattice = lattice[..., None] if lattice.ndim == 2 else lattice  # scalars: (N, V)
    vertices = lattice.shape[1]
    if lattice.shape[0] < min_frames or vertices < min_vertices:
        return None
    least = max(MIN_WELDED, vertices * MIN_SHARE)
    # cheap first: equal in the first, middle and last frames. The values tell copies best: at
    # coarse bounds many vertices share a lattice point in a few frames (chicken at 1e-3: 373
    # of 3,030 in those three, none all along; at 1e-2, 2,506)
    source = lattice if values is None else values
    here = np.arange(vertices)
    if int((_groups(_rows_of(source, (0,))) != here).sum()) < least:  # the first frame alone: cheaper
        return None
    probe = _groups(_rows_of(source, (0, lattice.shape[0] // 2, lattice.shape[0] - 1)))
    copies = np.flatnonzero(probe != here)
    if copies.size < least:
        return None
    candidates = np.union1d(copies, probe[copies])  # every vertex of a group of two or more
    lead = here.copy()
    lead[candidates] = candidates[_candidate_groups(lattice, candidates)]
    if vertices - int((lead == here).sum()) < least:
        return None
    return codes_of(lead)


def _rows_of(frames, picks) -> np.ndarray:
    """(V, k x W) rows of the frames ``picks`` side by side (compared as bytes: floats by bits)."""
    rows = [np.asarray(frames[i]) for i in picks]
    rows = [r.reshape(r.shape[0], -1) for r in rows]
    return rows[0] if len(rows) == 1 else np.concatenate(rows, axis=1)


def codes_of(lead: np.ndarray) -> np.ndarray:
    """The ``welds`` codes of the groups given by each vertex's group's first vertex."""
    is_new = lead == np.arange(lead.size)
    number = np.cumsum(is_new) - 1           # group number of each group's first vertex
    before = number + 1 - is_new             # groups begun before v
    return (before - number[lead]).astype(np.int64)


def trajectory_groups(lattice: np.ndarray) -> np.ndarray:
    """Per vertex of an (N, V, W) lattice, the first vertex of equal trajectory."""
    return _groups(np.swapaxes(lattice, 0, 1).reshape(lattice.shape[1], -1))


def _candidate_groups(lattice: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """``trajectory_groups`` of the ``candidates`` vertices alone (indices into them): read in
    place by the C kernel, else gathered."""
    if native.available() and candidates.size and lattice.shape[2]:
        return native.first_equal_columns(lattice, candidates)
    return trajectory_groups(lattice[:, candidates])


def _groups(rows: np.ndarray) -> np.ndarray:
    """Per row, the index of the first row equal to it (exact comparison of the values): by a
    hash table in C (0.3 ms for 100k rows of 3), else by sorting."""
    rows = np.ascontiguousarray(rows)
    if native.available() and rows.shape[0]:
        return native.first_equal_rows(rows)
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first[inverse.ravel()]


def weld_groups(codes: np.ndarray, vertices: int, welded: int) -> np.ndarray:
    """Each vertex's group (0 .. ``welded`` - 1) from ``welds`` codes, checked."""
    codes = np.asarray(codes)
    if codes.shape != (vertices,) or vertices < 1:
        raise FormatError(f"welds stream of shape {list(codes.shape)} does not fit {vertices} vertices")
    if codes.dtype.kind not in "iu":  # a float chain would truncate into some other valid map
        raise FormatError(f"welds stream holds {codes.dtype.name} values, not integers")
    codes = codes.astype(np.int64, copy=False)
    is_new = codes == 0
    before = np.cumsum(is_new) - is_new
    groups = before - codes
    if codes.min() < 0 or groups.min() < 0 or int(is_new.sum()) != welded:
        raise FormatError(f"welds stream does not map {vertices} vertices onto {welded}")
    return groups


# The last welded forests built (a file's chunks mostly share one map), read and evicted by
# threads at once (encode workers, a Dask worker's, a server's): under the lock.
_FORESTS, _FORESTS_LOCK = collections.OrderedDict(), threading.Lock()
CACHED_FORESTS = 8


def weld(lattice: np.ndarray, forest, codes: np.ndarray) -> tuple:
    """(the lattice of the groups' first vertices, the welded mesh's forest, each vertex's
    group): what the codecs after ``animz.weld`` code, from the ``welds`` ``codes`` of
    ``weld_codes``."""
    firsts = np.flatnonzero(codes == 0)
    groups = weld_groups(codes, lattice.shape[1], firsts.size)
    return np.ascontiguousarray(lattice[:, firsts]), welded_forest(forest, groups, firsts.size), groups


def welded_forest(forest, groups: np.ndarray, welded: int):
    """The spanning forest of the welded mesh: the faces with each vertex replaced by its group
    (edges within a group dropped), as the encoder built it."""
    if groups.size != forest.order.size:  # a welds stream's own shape is not the mesh's
        raise FormatError(f"welds stream maps {groups.size} vertices, the mesh has {forest.order.size}")
    key = (id(forest), groups.tobytes())
    with _FORESTS_LOCK:
        hit = _FORESTS.get(key)
        if hit is not None and hit[0] is forest:
            _FORESTS.move_to_end(key)
            return hit[1]
    counts, indices = _faces(forest)
    out = forest_from_faces(counts, groups[indices], welded)  # built unlocked: threads may build one twice
    with _FORESTS_LOCK:
        _FORESTS[key] = (forest, out)
        while len(_FORESTS) > CACHED_FORESTS:
            _FORESTS.popitem(last=False)
    return out


def _faces(forest) -> tuple:
    if forest.faces is not None or forest.faces_loader is not None:
        return forest.face_arrays
    coo = forest.graph.tocoo()  # a forest built from an edge graph: its edges as two-vertex faces
    return np.full(coo.row.size, 2, np.int64), np.stack([coo.row, coo.col], axis=1).ravel().astype(np.int64)


@register
@dataclass(frozen=True)
class WeldCodec(Codec):
    """(N, V, W) -> (N, U, W): one vertex per group of the ``welds`` stream, its first. The
    codecs after it in the chain (and the chunk's other streams they read) see the welded mesh:
    ``inner_context``."""
    codec_id: ClassVar[str] = "animz.weld"
    needs: ClassVar[tuple] = ("welds",)
    framewise: ClassVar[bool] = True  # decodes any selection of frames alone
    vertices: int = 1                 # U, the welded vertex count

    def __post_init__(self):
        if not (isinstance(self.vertices, int) and not isinstance(self.vertices, bool) and self.vertices >= 1):
            raise ValueError(f"vertices must be a positive integer, got {self.vertices!r}")

    def encoded_shape(self, shape: tuple) -> tuple:
        if len(shape) < 2 or shape[1] < self.vertices:
            raise FormatError(f"cannot weld data of shape {list(shape)} onto {self.vertices} vertices")
        return (shape[0], self.vertices, *shape[2:])

    def groups(self, ctx) -> np.ndarray:
        """Each vertex's group, from the chunk's ``welds`` stream (checked)."""
        codes = ctx.stream("welds")
        return weld_groups(codes, int(np.asarray(codes).shape[0]), self.vertices)

    def encode(self, values: np.ndarray, ctx) -> np.ndarray:
        firsts = np.flatnonzero(np.asarray(ctx.stream("welds")) == 0)
        self.groups(ctx)  # checked
        return np.ascontiguousarray(values[:, firsts])

    def decode(self, value, ctx, shape=None):
        """``value``: frames (N, U[, W]) as ``shape`` (N, V[, W]) has them, one frame (U[, W]),
        or a list of frames."""
        groups = self.groups(ctx)
        if shape is not None and len(shape) >= 2 and shape[1] != groups.size:
            raise FormatError(f"welds stream maps {groups.size} vertices, the stream has {shape[1]}")
        if isinstance(value, list):  # one gather of them all: 4x quicker than frame by frame
            return list(np.take(np.stack(value), groups, axis=1)) if value else []
        value = np.asarray(value)
        frames = shape is None or value.ndim == len(shape)  # else one frame of them
        return np.take(value, groups, axis=1 if frames else 0)

    def per_vertex(self, values, ctx, name: str) -> np.ndarray:
        """Side stream ``name`` of one value per welded vertex (segment labels), one per vertex."""
        values = np.asarray(values)
        if values.shape != (self.vertices,):
            raise FormatError(f"{name} stream of shape {list(values.shape)} does not fit "
                              f"{self.vertices} welded vertices")
        return values[self.groups(ctx)]

    def inner_context(self, ctx):
        """``ctx`` with the welded mesh's forest: what the codecs after this one code on."""
        if ctx.forest is None:
            raise FormatError("welded vertices need the mesh's spanning forest")
        return ctx.with_forest(welded_forest(ctx.forest, self.groups(ctx), self.vertices))
