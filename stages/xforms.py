"""Read stage for animated transforms: time-sampled ``xformOp:*`` attributes (translate,
rotate*, scale, orient, transform) grouped into attribute tracks whose "vertices" are prims.

A scalar op per prim coded as a track of its own would pay a chunk's metadata per prim and
interval (more than its raw samples), so the ops that share an attribute name, a value type,
sample times, value-block times and bound form one *group*: an (N, P, W) track of the P member
prims in path order, W the op's component count (0 for scalars, 3, 4 or 16). Its header entry
has kind ``xform``, the members' attribute paths and ``measure``, the attribute kind whose
coding and error measure the values take (position for translations, rotation for orient
quaternions, generic per component otherwise). Groups whose raw samples are below
``MIN_RAW_BYTES`` stay in the stored layer as authored.

Bounds are in each op's own terms (``bound_for``): translations in scene units, rotation
angles in degrees, scales and matrices per component, orientations as an angle. Defaults keep
every op's share of a descendant point's error within a quarter of that point's position
tolerance, at the largest distance of a descendant point from the prim's origin (its reach).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.attributes import DEFAULT_ANGLE_DEG, AttributeTrack, Bound
from stages.errors import ConfigError
from stages.read import sample_times

SHARE = 0.25   # each op's share of a descendant's position tolerance
KIND = "xform"
MIN_RAW_BYTES = 2048   # smaller groups stay in the stored layer: a chunk's metadata is ~600 bytes


@dataclass
class XformGroup(AttributeTrack):
    members: tuple = ()      # the members' attribute paths, in path order
    op: str = ""             # "translate", "rotateY", "orient", ...
    measure: str = "generic"

    def header_entry(self) -> dict:
        return {**super().header_entry(), "op": self.op, "measure": self.measure, "members": list(self.members)}

    def coding(self) -> tuple:
        """(attribute kind, bound) the chunk coder takes: degrees are absolute per component."""
        if self.bound.key == "angle_deg" and self.measure == "generic":
            return self.measure, {"absolute": self.bound.value}
        return self.measure, self.bound.as_dict()


def array_class(type_name: str):
    """The Vt array type of an op's value type (``double3`` -> Vt.Vec3dArray): one frame of a
    group is one such array, whose numpy view is the frame's values."""
    from pxr import Sdf
    return Sdf.ValueTypeNames.Find(type_name).arrayType.type.pythonClass


def _layout(type_name: str) -> tuple:
    """(numpy dtype name, components) of an op's value type; components 0 for scalars."""
    empty = np.asarray(array_class(type_name)())
    return empty.dtype.name, int(np.prod(empty.shape[1:])) if empty.ndim > 1 else 0


def _measure(op: str) -> str:
    if op == "orient":
        return "rotation"
    return "position" if op.startswith("translate") else "generic"


def op_type(attr) -> str:
    """``translate``, ``rotateY``, ``orient``, ... of an xform op attribute."""
    from pxr import UsdGeom
    return str(UsdGeom.XformOp.GetOpTypeToken(UsdGeom.XformOp(attr).GetOpType()))


FLOAT_DTYPES = ("float16", "float32", "float64")


def animated_ops(stage) -> list:
    """Every time-sampled xform op attribute of the stage's prims (not in instances) whose value
    is one half, float or double scalar, vector, quaternion or matrix (an attribute named like
    an op with another type, an array or a string, is not coded: it stays as authored)."""
    from pxr import Usd, UsdGeom
    found = []
    for prim in stage.Traverse(Usd.PrimDefaultPredicate):
        if not prim.IsA(UsdGeom.Xformable) or prim.IsInPrototype():
            continue
        for attr in prim.GetAuthoredAttributes():
            if attr.GetName().startswith("xformOp:") and UsdGeom.XformOp(attr).IsDefined() \
                    and attr.GetNumTimeSamples() > 0 and _op_value_type(attr):
                found.append(attr)
    return found


def _op_value_type(attr) -> bool:
    """Whether the attribute's values are floats (one value probed: an empty string array
    reads as float64)."""
    type_name = attr.GetTypeName()
    if type_name.isArray:
        return False
    probe = np.asarray(type_name.arrayType.type.pythonClass([type_name.defaultValue]))
    return probe.dtype.name in FLOAT_DTYPES


def discover_xforms(stage, overrides, position_tolerance, lossless: bool) -> list:
    """The groups of the stage's animated xform ops, each with its bound resolved, in the
    order of their first members' paths. ``position_tolerance(prim_path)`` is a geometry
    prim's position bound (None: lossless)."""
    groups: dict = {}
    for attr in sorted(animated_ops(stage), key=lambda a: str(a.GetPath())):
        times, blocked = sample_times(attr)
        chosen = _override(overrides, str(attr.GetPath()), attr.GetName(), op_type(attr))
        groups.setdefault((attr.GetName(), str(attr.GetTypeName()), times, blocked, chosen), []).append(attr)
    found: dict = {}   # prim path -> descendant_bound: a prim's ops in several groups read its geometry once

    def descendants(prim) -> tuple:
        key = str(prim.GetPath())
        if key not in found:
            found[key] = descendant_bound(stage, prim, position_tolerance)
        return found[key]

    out = []
    for (name, type_name, times, blocked, chosen), attrs in groups.items():
        op = op_type(attrs[0])
        dtype, components = _layout(type_name)
        if len(attrs) * len(times) * np.dtype(dtype).itemsize * max(components, 1) < MIN_RAW_BYTES:
            continue
        group = XformGroup(path=str(attrs[0].GetPath()), prim=str(attrs[0].GetPrim().GetPath()), attribute=name,
                           type_name=type_name, dtype=dtype, components=components, kind=KIND,
                           interpolation="none", neighbours="none", times=times, blocked=blocked,
                           members=tuple(str(a.GetPath()) for a in attrs), op=op, measure=_measure(op))
        group.bound = _checked(group, chosen) if chosen else \
            _default(group, attrs, descendants, lossless)
        if group.bound.key == "relative":
            group.bound = Bound("absolute", group.bound.value * _largest(stage, group))
        out.append(group)
    return sorted(out, key=lambda g: g.path)


def _override(overrides, path: str, name: str, op: str):
    """The last ``--bound`` naming this op: its path, attribute name, name without
    ``xformOp:``, op type or ``xform``."""
    short = name[len("xformOp:"):]
    chosen = None
    for given, bound in overrides:
        if given in (path, name, short, op, KIND):
            chosen = bound
    return chosen


def _checked(group: XformGroup, bound: Bound) -> Bound:
    if bound.key == "lossless":
        return bound
    angle = group.op.startswith("rotate") or group.op == "orient"
    if angle != (bound.key == "angle_deg"):
        need = "an angle such as 0.01deg" if angle else "a number in the op's units (no deg)"
        raise ConfigError(f"--bound for {group.attribute} ({group.op}): needs {need}, or lossless")
    if group.measure == "position":
        if bound.key == "relative":
            raise ConfigError(f"--bound for {group.attribute}: give a translation in scene units, not rel")
        return Bound("tolerance", bound.value)
    if angle and bound.value >= 180.0:
        raise ConfigError(f"--bound for {group.attribute}: an angle bound must be below 180deg")
    return bound


def _default(group: XformGroup, attrs, descendants, lossless: bool) -> Bound:
    """The tightest of the members' defaults; lossless without descendant geometry.
    ``descendants(prim)`` is ``descendant_bound`` of the prim."""
    if lossless or group.op == "transform":
        return Bound("lossless")   # matrices: no per-component bound has a world-space meaning
    worst = math.inf
    for attr in attrs:
        tolerance, reach = descendants(attr.GetPrim())
        if tolerance is None:
            return Bound("lossless")
        share = SHARE * tolerance
        if group.measure == "position":
            worst = min(worst, share)
        elif reach > 0:
            worst = min(worst, share / reach)   # radians (rotations), or a scale factor
    if group.measure == "position":
        return Bound("tolerance", worst)
    if group.op.startswith("rotate") or group.op == "orient":
        # Euler angles: the rotation's error is at most the sum of its components'
        parts = max(group.components, 1) if group.op.startswith("rotate") else 1
        angle = DEFAULT_ANGLE_DEG if not math.isfinite(worst) else min(math.degrees(worst) / parts, DEFAULT_ANGLE_DEG)
        return Bound("angle_deg", angle)
    return Bound("absolute", worst / max(group.components, 1) if math.isfinite(worst) else 1e-6)


def descendant_bound(stage, prim, position_tolerance) -> tuple:
    """(smallest position tolerance, largest distance from ``prim``'s origin) of the points of
    the geometry at and under ``prim`` (first sample, in ``prim``'s space before its own ops);
    (None, 0) when there is none or one is lossless."""
    from pxr import Usd, UsdGeom
    tolerance, reach = math.inf, 0.0
    cache = UsdGeom.XformCache(Usd.TimeCode.EarliestTime())
    for p in Usd.PrimRange(prim):
        attr = p.GetAttribute("points") if p.IsA(UsdGeom.PointBased) else \
            p.GetAttribute("positions") if p.IsA(UsdGeom.PointInstancer) else None
        if not attr:
            continue
        times = attr.GetTimeSamples()
        value = attr.Get(times[0]) if times else attr.Get()
        points = np.asarray(value if value is not None else [], np.float64).reshape(-1, 3)
        if not points.size:
            continue
        own = position_tolerance(str(p.GetPath()))
        if own is None:
            return None, 0.0
        tolerance = min(tolerance, own)
        if p != prim:
            m = np.asarray(cache.ComputeRelativeTransform(p, prim)[0], np.float64)
            points = points @ m[:3, :3] + m[3, :3]
        reach = max(reach, float(np.linalg.norm(points, axis=1).max()))
    return (None, 0.0) if not math.isfinite(tolerance) else (tolerance, reach)


def _largest(stage, group: XformGroup) -> float:
    """The largest magnitude of the group's first sample (what ``rel`` bounds are times)."""
    top = float(np.abs(np.asarray(group_frame(stage, group, group.times[0]), np.float64)).max(initial=0.0))
    return top if top > 0 else 1.0


def group_frame(stage, group: XformGroup, time: float) -> np.ndarray:
    """(P,) or (P, W) values of the group's members at ``time``."""
    return ops_frame(stage, group.type_name, group.members, time)


def ops_frame(stage, type_name: str, members, time: float) -> np.ndarray:
    """(P,) or (P, W) values of the ops ``members`` (attribute paths) of ``type_name`` at
    ``time``; matrices flattened to W = 16."""
    from pxr import Sdf
    values = np.asarray(array_class(type_name)([stage.GetAttributeAtPath(Sdf.Path(p)).Get(time) for p in members]))
    return np.ascontiguousarray(values.reshape(len(members), -1) if values.ndim > 2 else values)


def member_values(type_name: str, values: np.ndarray, members: int) -> list:
    """The members' USD values (Gf types, floats) of one decoded frame of a group."""
    cls = array_class(type_name)
    shape = np.asarray(cls()).shape[1:]
    arr = cls.FromNumpy(np.ascontiguousarray(values).reshape((members,) + shape))
    return [arr[i] for i in range(members)]
