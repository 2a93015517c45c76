"""Read stage: stream the time-sampled points of every animated UsdGeom.Mesh, frame by frame.

One track per mesh prim whose ``points`` attribute has time samples. Points are read in the
prim's own space (transforms stay as authored). Only one frame is held at a time.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from stages.errors import InputError

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")

# Crate files are memory-mapped by default, and every page a long stage touches then counts
# in the resident set; pread keeps memory bounded by what is held (one frame), not the file.
os.environ.setdefault("USDC_USE_PREAD", "1")


@dataclass(frozen=True)
class Topology:
    face_counts: np.ndarray   # int32 (F,)
    face_indices: np.ndarray  # int32 (sum of counts,)

    @functools.cached_property  # topology objects are shared by the frames of a track: hash once
    def digest(self) -> str:
        h = hashlib.blake2b(digest_size=16)
        h.update(np.ascontiguousarray(self.face_counts, "<i4"))  # the array's bytes, no copy when int32
        h.update(b"|")
        h.update(np.ascontiguousarray(self.face_indices, "<i4"))
        return h.hexdigest()

    @functools.cached_property  # checked against every frame's point count: once a topology
    def vertices_used(self) -> int:
        """One more than the largest face vertex index (0 without faces)."""
        return int(self.face_indices.max()) + 1 if self.face_indices.size else 0


@dataclass(frozen=True)
class TrackInfo:
    path: str
    times: tuple          # authored times with a value (the frames)
    blocked: tuple = ()   # authored times whose sample is a value block (no frame)


@dataclass(frozen=True)
class Frame:
    time: float
    points: np.ndarray  # float32 (V, 3)
    topology: Topology


def usd_error_message(exc: Exception) -> str:
    """The root cause of a USD Tf error, without the C++ function and file names."""
    text = str(exc)
    found = re.findall(r"Error in '[^']*' at line \d+ in file [^:]+ : '(.*?)'\s*(?=\n|$)", text, re.S)
    message = (found[0] if found else text).strip().replace("\n", " ")
    return message[:240] or "unreadable"


def open_stage(path: str):
    """Open a USD stage read-only, turning USD's exceptions into one-line InputErrors."""
    from pxr import Tf, Usd

    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file")
    if not path.lower().endswith(USD_SUFFIXES):
        raise InputError(f"{path}: not a USD file (expected {', '.join(USD_SUFFIXES)})")
    if os.path.getsize(path) == 0:
        raise InputError(f"{path}: empty file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(f"{path}: not a readable USD stage ({usd_error_message(exc)})") from None
    if stage is None:
        raise InputError(f"{path}: not a readable USD stage")
    return stage


def sample_times(attr) -> tuple:
    """(times, blocked) of ``attr``'s time samples: those with a value (the frames) and those
    that are value blocks (``attr.Set(Sdf.ValueBlock(), t)``). Reads each sample once (USD has
    no cheaper query for blocks through composition)."""
    times, blocked = [], []
    for t in attr.GetTimeSamples():
        (blocked if attr.Get(t) is None else times).append(float(t))
    return tuple(times), tuple(blocked)


def blocked_times(attr) -> tuple:
    """The time samples of ``attr`` that are value blocks."""
    return sample_times(attr)[1]


def _meshes(stage):
    """(prim path, UsdGeom.Mesh) of each mesh of ``stage``, instance proxies too."""
    from pxr import Usd, UsdGeom

    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdGeom.Mesh):
            yield str(prim.GetPath()), UsdGeom.Mesh(prim)


def has_point_track(stage) -> bool:
    """Whether ``UsdMeshReader`` would find a point track on ``stage`` (a mesh with a points
    sample that is not a value block), reading samples only until the first such one."""
    for _, mesh in _meshes(stage):
        attr = mesh.GetPointsAttr()
        if any(attr.Get(t) is not None for t in attr.GetTimeSamples()):
            return True
    return False


class UsdMeshReader:
    """Tracks and frames of one USD stage."""

    def __init__(self, path: str, stage=None):
        """``stage``: an open stage to read instead of opening ``path`` (which then only names
        it in messages)."""
        self.path = path
        self.stage = open_stage(path) if stage is None else stage
        self._meshes = {}
        tracks = []
        for key, mesh in _meshes(self.stage):
            times, blocked = sample_times(mesh.GetPointsAttr())
            if times:
                self._meshes[key] = mesh
                tracks.append(TrackInfo(path=key, times=times, blocked=blocked))
        self.tracks = tracks

    def frames(self, track: str, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Frames of ``track`` from sample ``start`` to ``stop`` (exclusive), in time order."""
        mesh = self._meshes[track]
        info = next(t for t in self.tracks if t.path == track)
        points_attr = mesh.GetPointsAttr()
        counts_attr = mesh.GetFaceVertexCountsAttr()
        indices_attr = mesh.GetFaceVertexIndicesAttr()
        animated_topology = counts_attr.GetNumTimeSamples() > 0 or indices_attr.GetNumTimeSamples() > 0
        topology = None
        for time in info.times[start:stop]:
            if topology is None or animated_topology:
                topology = self._topology(track, counts_attr, indices_attr, time)
            value = points_attr.Get(time)
            points = np.asarray(value if value is not None else [], dtype=np.float32).reshape(-1, 3)
            if topology.vertices_used > points.shape[0]:
                raise InputError(f"{self.path}: {track} at time {time:g}: faces use vertex "
                                 f"{topology.vertices_used - 1} but there are only "
                                 f"{points.shape[0]} points")
            yield Frame(time=time, points=np.ascontiguousarray(points), topology=topology)

    def _topology(self, track, counts_attr, indices_attr, time) -> Topology:
        counts = np.asarray(counts_attr.Get(time) or [], dtype=np.int64)
        indices = np.asarray(indices_attr.Get(time) or [], dtype=np.int64)
        if counts.size and counts.min() < 1:
            raise InputError(f"{self.path}: {track}: a face has fewer than one vertex")
        if counts.sum() != indices.size:
            raise InputError(f"{self.path}: {track} at time {time:g}: faceVertexCounts sum to "
                             f"{int(counts.sum())} but there are {indices.size} faceVertexIndices")
        if indices.size and indices.min() < 0:
            raise InputError(f"{self.path}: {track} at time {time:g}: negative face vertex index")
        return Topology(face_counts=counts.astype(np.int32), face_indices=indices.astype(np.int32))
