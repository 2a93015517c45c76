"""Read stage for attribute tracks: every time-sampled numeric array on geometry (normals,
velocities, widths, colours, primvars, ids, the points of curves and particles, instancer
positions and orientations) except mesh points, which are the point tracks of ``stages.read``.

Each track has a *kind* (how its values are coded and what its bound means), a bound in its
own terms, and a neighbour structure: a face list whose polygon sides are the edges the
spanning forest follows (mesh faces for per-vertex values, faces lifted onto face corners for
faceVarying ones, 2-gons along each curve, none for particles). Frames are read one at a time.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from stages.errors import ConfigError, InputError
from stages.neighbours import neighbour_structure
from stages.normal_length import lengths
from stages.read import sample_times

# Kinds (what a bound means): position and vector, Euclidean per element (vector: per second);
# unit_vector and rotation, an angle in degrees; generic, absolute per component; integer, lossless.
POINT_VECTOR_NAMES = {"velocities": 1, "accelerations": 2}   # power of timeCodesPerSecond in the default
DEFAULT_ANGLE_DEG = 0.5
DEFAULT_COLOUR = 1.0 / 1024
DEFAULT_GENERIC_RELATIVE = 1e-4
LENGTH_SUFFIX = ".length"   # --bound normals.length=...: the length bound of non-unit normals
COLOUR_NAMES = {"primvars:displayColor", "primvars:displayOpacity"}
SKIP = {"faceVertexCounts", "faceVertexIndices"}  # mesh topology: the point tracks' topology records


@dataclass(frozen=True)
class Bound:
    """One track's bound: ``angle_deg``, ``tolerance`` (Euclidean), ``absolute`` (per component),
    ``relative`` (times the first frame's range, resolved to ``absolute``) or ``lossless``."""
    key: str
    value: float | None = None

    def as_dict(self) -> dict:
        return {"lossless": True} if self.key == "lossless" else {self.key: self.value}


_BOUND_TEXT = re.compile(r"^\s*([^=]+?)\s*=\s*(\S+)\s*$")
_NUMBER = re.compile(r"^([0-9.eE+-]+)(deg|rel)?$")


def parse_bound(text: str) -> tuple:
    """``"normals=0.25deg"`` -> ("normals", Bound); ``lossless``, ``0.01``, ``1e-4rel``, ``0.5deg``."""
    m = _BOUND_TEXT.match(text or "")
    if not m:
        raise ConfigError(f"--bound {text!r}: expected NAME=VALUE (e.g. normals=0.5deg, velocities=0.01, "
                          f"displayColor=lossless)")
    name, value = m.groups()
    if value.lower() == "lossless":
        return name, Bound("lossless")
    n = _NUMBER.match(value)
    try:
        number = float(n.group(1)) if n else math.nan
    except ValueError:
        number = math.nan
    if not (math.isfinite(number) and number > 0):
        raise ConfigError(f"--bound {text!r}: the value must be a positive number (optionally with deg or rel), "
                          f"or lossless")
    unit = n.group(2)
    return name, Bound("angle_deg" if unit == "deg" else "relative" if unit == "rel" else "absolute", number)


@dataclass
class AttributeTrack:
    path: str            # "/Root/M.normals"
    prim: str
    attribute: str
    type_name: str       # "normal3f[]"
    dtype: str
    components: int      # per element; 0 for scalar arrays (shape (V,))
    kind: str
    interpolation: str
    neighbours: str      # "mesh", "corners", "curves", "chain", "none"
    times: tuple         # the sampled times, value blocks excluded
    bound: Bound = None
    blocked: tuple = ()  # the times whose sample is a value block (kept in the stored layer)
    length_bound: Bound = None   # unit_vector tracks: the bound on lengths of normals not unit length

    def header_entry(self) -> dict:
        return {"path": self.path, "prim": self.prim, "attribute": self.attribute, "kind": self.kind,
                "type": self.type_name, "interpolation": self.interpolation, "neighbours": self.neighbours,
                "bound": self.bound.as_dict(), "samples": len(self.times),
                **({"blocked": list(self.blocked)} if self.blocked else {}),
                **({"length_bound": self.length_bound.as_dict()} if self.length_bound else {})}

    def coding(self) -> tuple:
        """(kind, bound) the chunk coder takes."""
        return self.kind, self.bound.as_dict()

    def length_limit(self) -> float | None:
        """The absolute length bound of normals that are not unit length (None: kept exactly)."""
        return self.length_bound.value if self.length_bound and self.length_bound.key == "absolute" else None


def _numeric_dtype(type_name) -> tuple:
    """(numpy dtype name, components) of a numeric array type, or None."""
    if not type_name.isArray:
        return None
    cls = type_name.type.pythonClass
    if cls is None or not hasattr(cls, "FromNumpy"):
        return None
    try:
        empty = np.asarray(cls())
    except Exception:
        return None
    if empty.dtype.kind not in "fiub" or empty.ndim > 2:
        return None
    return empty.dtype.name, (empty.shape[1] if empty.ndim == 2 else 0)


def _kind(prim, name: str, type_name, dtype: str, components: int) -> str:
    from pxr import UsdGeom
    if dtype == "bool" or dtype.startswith(("int", "uint")):
        return "integer"
    if str(type_name.scalarType).startswith("quat"):
        return "rotation"
    if name == "points" and prim.IsA(UsdGeom.PointBased) or name == "positions" and prim.IsA(UsdGeom.PointInstancer):
        return "position" if components == 3 else "generic"
    if components == 3 and (name in ("normals", "primvars:normals") or str(type_name.role) == "Normal"):
        return "unit_vector"
    if components == 3 and (name in POINT_VECTOR_NAMES or name == "angularVelocities"):
        return "vector"
    return "generic"


def _interpolation(prim, attr) -> str:
    from pxr import UsdGeom
    primvar = UsdGeom.Primvar(attr)
    if primvar and UsdGeom.Primvar.IsPrimvar(attr):
        return str(primvar.GetInterpolation())
    if attr.GetName() == "normals" and prim.IsA(UsdGeom.PointBased):
        return str(UsdGeom.PointBased(prim).GetNormalsInterpolation())
    return "vertex" if attr.GetName() in ("points", "positions", "velocities", "accelerations",
                                          "orientations", "scales", "angularVelocities", "ids",
                                          "protoIndices", "widths", "invisibleIds") else "none"


def _neighbours(prim, attr, interpolation: str) -> str:
    from pxr import UsdGeom
    indexed = UsdGeom.Primvar.IsPrimvar(attr) and UsdGeom.Primvar(attr).IsIndexed()
    if indexed or attr.GetName() in ("extent", "invisibleIds"):
        return "chain"
    if prim.IsA(UsdGeom.Mesh):
        return {"vertex": "mesh", "varying": "mesh", "faceVarying": "corners"}.get(interpolation, "chain")
    if prim.IsA(UsdGeom.Curves):
        return "curves" if interpolation in ("vertex", "none") else "chain"
    if prim.IsA(UsdGeom.Points) or prim.IsA(UsdGeom.PointInstancer):
        return "none"
    return "chain"


def discover(stage, point_tracks) -> list:
    """Every time-sampled numeric array attribute on a boundable prim, except the point tracks' points."""
    from pxr import Usd, UsdGeom
    mesh_points = {f"{p}.points" for p in point_tracks}
    found = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not prim.IsA(UsdGeom.Boundable):
            continue
        for attr in prim.GetAuthoredAttributes():
            name = attr.GetName()
            path = str(attr.GetPath())
            if path in mesh_points or name in SKIP or attr.GetNumTimeSamples() == 0:
                continue
            numeric = _numeric_dtype(attr.GetTypeName())
            if numeric is None:
                continue
            dtype, components = numeric
            kind = _kind(prim, name, attr.GetTypeName(), dtype, components)
            interpolation = _interpolation(prim, attr)
            times, blocked = sample_times(attr)
            found.append(AttributeTrack(
                path=path, prim=str(prim.GetPath()), attribute=name, type_name=str(attr.GetTypeName()),
                dtype=dtype, components=components, kind=kind, interpolation=interpolation,
                neighbours=_neighbours(prim, attr, interpolation),
                times=times, blocked=blocked))
    return found


def _matches(track: AttributeTrack, name: str) -> bool:
    short = track.attribute[len("primvars:"):] if track.attribute.startswith("primvars:") else track.attribute
    return name in (track.path, track.attribute, short, track.kind)


def resolve_bounds(stage, tracks, overrides, position_tolerance, lossless: bool) -> None:
    """Set every track's bound: an override naming it (path, attribute name with or without
    ``primvars:``, or kind; the last given wins), else the default of its kind.

    ``position_tolerance(prim_path)`` gives the Euclidean position bound of a prim in scene
    units (None when lossless)."""
    tcps = float(stage.GetTimeCodesPerSecond() or 24.0)
    for track in tracks:
        chosen = length = None
        for name, bound in overrides:
            if _matches(track, name):
                chosen = bound
            elif track.kind == "unit_vector" and name.endswith(LENGTH_SUFFIX) and \
                    _matches(track, name[:-len(LENGTH_SUFFIX)]):
                length = bound
        bound = chosen or _default_bound(stage, track, position_tolerance, tcps, lossless)
        bound = _checked(track, bound)
        if bound.key == "relative":
            bound = Bound("absolute", bound.value * _first_range(stage, track))
        track.bound = bound
        if track.kind == "unit_vector" and bound.key != "lossless":
            track.length_bound = _length_bound(stage, track, length or Bound("relative", DEFAULT_GENERIC_RELATIVE))


def _length_bound(stage, track: AttributeTrack, bound: Bound) -> Bound:
    """Absolute (or lossless) length bound: ``rel`` is times the first frame's longest normal."""
    if bound.key == "angle_deg":
        raise ConfigError(f"--bound for {track.path}{LENGTH_SUFFIX}: a length, not an angle (e.g. 1e-4 or 1e-4rel), "
                          f"or lossless")
    if bound.key != "relative":
        return bound
    v = _first_values(stage, track)
    longest = lengths(np.asarray(v if v is not None else [], np.float64).reshape(-1, 3))
    longest = longest[np.isfinite(longest)]
    scale = float(longest.max()) if longest.size and longest.max() > 0 else 1.0
    return Bound("absolute", bound.value * scale)


def _checked(track: AttributeTrack, bound: Bound) -> Bound:
    if bound.key == "lossless":
        return bound
    if track.kind == "integer":
        raise ConfigError(f"--bound for {track.path}: integer arrays are always lossless")
    angle = track.kind in ("unit_vector", "rotation")
    if angle != (bound.key == "angle_deg"):
        need = "an angle such as 0.5deg" if angle else "a number in the attribute's units (no deg)"
        raise ConfigError(f"--bound for {track.path} ({track.kind}): needs {need}, or lossless")
    if bound.key == "relative" and track.kind in ("position", "vector"):
        raise ConfigError(f"--bound for {track.path} ({track.kind}): give an absolute tolerance, not rel")
    if bound.key == "absolute" and track.kind in ("position", "vector"):
        return Bound("tolerance", bound.value)
    if angle and bound.value >= 180.0:
        raise ConfigError(f"--bound for {track.path}: an angle bound must be below 180deg")
    return bound


def _first_values(stage, track: AttributeTrack):
    """The track's first sample's values; None when it has none (blocked at every sample)."""
    from pxr import Sdf
    if not track.times:
        return None
    attr = stage.GetAttributeAtPath(Sdf.Path(track.path))
    value = attr.Get(track.times[0]) if attr else None
    return None if value is None else np.asarray(value)


def _first_range(stage, track: AttributeTrack) -> float:
    v = _first_values(stage, track)
    v = np.asarray(v if v is not None else [], np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 1.0
    span = float(v.max() - v.min())
    return span if span > 0 else max(float(np.abs(v).max()), 1.0)


def _default_bound(stage, track, position_tolerance, tcps, lossless) -> Bound:
    if lossless or track.kind == "integer":
        return Bound("lossless")
    if track.kind in ("unit_vector", "rotation"):
        return Bound("angle_deg", DEFAULT_ANGLE_DEG)
    position = position_tolerance(track.prim)
    if track.kind == "position":
        return _tolerance(position)
    if track.kind == "vector" and track.attribute == "angularVelocities":
        return Bound("tolerance", DEFAULT_ANGLE_DEG * tcps)  # degrees per second
    if track.kind == "vector":
        return _tolerance(None if position is None else position * tcps ** POINT_VECTOR_NAMES[track.attribute])
    if track.attribute in COLOUR_NAMES or track.type_name.startswith("color"):
        return Bound("absolute", DEFAULT_COLOUR)
    if track.attribute in ("widths", "extent") and position is not None:
        return Bound("absolute", position)
    return Bound("relative", DEFAULT_GENERIC_RELATIVE)


def _tolerance(value) -> Bound:
    return Bound("lossless") if value is None else Bound("tolerance", float(value))


class AttributeReader:
    """Frames (time, values, neighbour topology) of attribute tracks, one frame at a time."""

    def __init__(self, stage, path: str):
        self.stage = stage
        self.path = path

    def frames(self, track: AttributeTrack) -> Iterator[tuple]:
        from pxr import Sdf, UsdGeom
        if getattr(track, "members", None):   # an xform group (stages.xforms): prims, no neighbours
            yield from self._group_frames(track)
            return
        attr = self.stage.GetAttributeAtPath(Sdf.Path(track.path))
        prim = attr.GetPrim()
        sources = self._structure_attrs(prim, track.neighbours)
        animated = any(a.GetNumTimeSamples() > 0 for a in sources)
        points_attr = UsdGeom.PointBased(prim).GetPointsAttr() if prim.IsA(UsdGeom.PointBased) else None
        structure, key = None, None
        for time in track.times:
            value = attr.Get(time)
            if value is None:
                raise InputError(f"{track.path} has no value at {time:g}")  # blocks are not in ``times``
            values = np.asarray(value)
            if track.components == 0:
                values = values.reshape(-1)
            else:
                values = values.reshape(-1, track.components)
            vertices = values.shape[0]
            if structure is None or animated or key != vertices:
                points = len(points_attr.Get(time) or []) if points_attr else 0
                structure = neighbour_structure(track.neighbours, sources, time, vertices, points)
                key = vertices
            yield time, np.ascontiguousarray(values), structure

    def _group_frames(self, track) -> Iterator[tuple]:
        from stages.xforms import group_frame
        structure = neighbour_structure("none", [], None, len(track.members), 0)
        for time in track.times:
            yield time, group_frame(self.stage, track, time), structure

    @staticmethod
    def _structure_attrs(prim, neighbours):
        from pxr import UsdGeom
        if neighbours in ("mesh", "corners"):
            mesh = UsdGeom.Mesh(prim)
            return [mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()]
        if neighbours == "curves":
            return [UsdGeom.Curves(prim).GetCurveVertexCountsAttr()]
        return []
