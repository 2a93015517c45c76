"""A production-like cache with every kind of animated attribute (issue 11's headline case):
a deforming grid mesh with faceVarying normals, velocities, vertex displayColor and extent,
particles whose count changes, hair curves, a point instancer, indexed normals, a float2 and
a double custom primvar. ``write_attrs_stage(path)`` at small sizes for tests; 141 x 141 x 100
frames in scripts/measure_attrs.py."""
from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt


def _grid(n: int):
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    base = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    idx = np.stack([a, a + 1, a + n + 1, a + n], 1).ravel()
    return base, np.full(a.size, 4, np.int32), idx.astype(np.int32)


def _surface(base: np.ndarray, t: float):
    """Points, unit normals and velocity (per time code) of a travelling wave at time ``t``."""
    x, y = base[:, 0], base[:, 1]
    k, w, amp = 3.0, 0.15, 0.12
    phase = k * x + 0.5 * y - w * t
    z = amp * np.sin(phase) * np.cos(2.0 * y + 0.05 * t)
    dzdx = amp * k * np.cos(phase) * np.cos(2.0 * y + 0.05 * t)
    dzdy = amp * (0.5 * np.cos(phase) * np.cos(2.0 * y + 0.05 * t) - 2.0 * np.sin(phase) * np.sin(2.0 * y + 0.05 * t))
    dzdt = amp * (-w * np.cos(phase) * np.cos(2.0 * y + 0.05 * t) - 0.05 * np.sin(phase) * np.sin(2.0 * y + 0.05 * t))
    points = np.stack([x, y, z], 1)
    normals = np.stack([-dzdx, -dzdy, np.ones_like(z)], 1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    velocity = np.stack([np.zeros_like(z), np.zeros_like(z), dzdt], 1)
    return points, normals, velocity


def _exported(points: np.ndarray, counts, idx, previous, fps: float):
    """What a DCC exporter writes: vertex normals from the float32 faces (area weighted),
    velocities from the float32 points by finite difference."""
    p = points.astype(np.float32).astype(np.float64)
    quads = idx.reshape(-1, 4)
    face = np.cross(p[quads[:, 2]] - p[quads[:, 0]], p[quads[:, 3]] - p[quads[:, 1]])
    normals = np.zeros_like(p)
    for k in range(4):
        np.add.at(normals, quads[:, k], face)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    velocity = (p - previous.astype(np.float32).astype(np.float64)) * fps if previous is not None else np.zeros_like(p)
    return normals, velocity / 24.0


def _f32(a):
    return np.ascontiguousarray(a, np.float32)


def write_attrs_stage(path: str, n: int = 17, frames: int = 12, particles: int = 40, curves: int = 6,
                      instances: int = 10, extras: bool = True, exported: bool = False, jitter: bool = False) -> str:
    """The stage; ``extras`` False writes the deforming mesh alone (the headline measurement);
    ``exported``: normals and velocities computed from the float32 points as an exporter does
    (float noise included), instead of the surface's exact ones; ``jitter``: simulation-like
    noise on every frame (points 5e-4, normals ~0.6 degree, velocities 1e-3 per time code)."""
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    base, counts, idx = _grid(n)
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Cloth")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    colour = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                                     UsdGeom.Tokens.vertex)
    previous, rng = None, np.random.default_rng(11)
    for f in range(frames):
        t = 1.0 + f
        points, normals, velocity = _surface(base, t)
        if jitter:
            points = points + rng.normal(scale=5e-4, size=points.shape)
            normals = normals + rng.normal(scale=0.01, size=normals.shape)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            velocity = velocity + rng.normal(scale=1e-3, size=velocity.shape)
        if exported:
            normals, velocity = _exported(points, counts, idx, previous, 24.0)
            previous = points
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(points)), t)
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(normals[idx])), t)
        mesh.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(velocity * 24.0)), t)
        rgb = np.stack([0.5 + 2.0 * points[:, 2], 0.5 + 0.4 * np.sin(0.1 * t + points[:, 0]),
                        np.full(points.shape[0], 0.8)], 1)
        colour.Set(Vt.Vec3fArray.FromNumpy(_f32(np.clip(rgb, 0, 1))), t)
        mesh.GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(_f32([points.min(0), points.max(0)])), t)
    if extras:
        _extras(stage, base, counts, idx, frames, particles, curves, instances)
    stage.GetRootLayer().Save()
    return path


def _extras(stage, base, counts, idx, frames, particles, curves, instances):
    rng = np.random.default_rng(7)
    # a second mesh: indexed primvars:normals (uniform values, animated), float2 and double primvars
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Panel")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(base + [0, 0, 1])))
    api = UsdGeom.PrimvarsAPI(mesh)
    pn = api.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
    pn.SetIndices(Vt.IntArray.FromNumpy(np.arange(idx.size, dtype=np.int32) % 8))
    st = api.CreatePrimvar("wobble", Sdf.ValueTypeNames.Float2Array, UsdGeom.Tokens.vertex)
    heat = api.CreatePrimvar("heat", Sdf.ValueTypeNames.DoubleArray, UsdGeom.Tokens.vertex)
    # particles whose count grows, hair curves, a point instancer
    pts = UsdGeom.Points.Define(stage, "/Root/Spray")
    hair = UsdGeom.BasisCurves.Define(stage, "/Root/Hair")
    hair.GetTypeAttr().Set(UsdGeom.Tokens.linear)
    per_curve = 8
    hair.GetCurveVertexCountsAttr().Set(Vt.IntArray([per_curve] * curves))
    roots = rng.uniform(-1, 1, (curves, 3)) * [1, 1, 0]
    inst = UsdGeom.PointInstancer.Define(stage, "/Root/Rocks")
    UsdGeom.Xform.Define(stage, "/Root/Rocks/Proto0")
    UsdGeom.Xform.Define(stage, "/Root/Rocks/Proto1")
    inst.GetPrototypesRel().SetTargets([Sdf.Path("/Root/Rocks/Proto0"), Sdf.Path("/Root/Rocks/Proto1")])
    home = rng.uniform(-1, 1, (instances, 3))
    axis = rng.normal(size=(instances, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    start = rng.normal(size=(particles, 3))
    for f in range(frames):
        t = 1.0 + f
        dirs = rng.normal(size=(8, 3))
        pn.Set(Vt.Vec3fArray.FromNumpy(_f32(dirs / np.linalg.norm(dirs, axis=1, keepdims=True))), t)
        st.Set(Vt.Vec2fArray.FromNumpy(_f32(base[:, :2] * (1 + 0.01 * f))), t)
        heat.Set(Vt.DoubleArray.FromNumpy(np.sin(base[:, 0] * 3 + 0.2 * t)), t)
        live = particles // 2 if f < frames // 2 else particles   # a count change: a new interval
        p = start[:live] + 0.05 * t * np.array([0.2, 0.1, 1.0])
        pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(p)), t)
        pts.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.tile([0.2, 0.1, 1.0], (live, 1)) * 0.05 * 24)), t)
        pts.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(_f32(0.02 + 0.001 * np.arange(live) / live + 0.0005 * f)), t)
        pts.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(np.arange(live, dtype=np.int64) * 3), t)
        s = np.linspace(0, 1, per_curve)
        hp = roots[:, None, :] + np.stack([0.05 * np.sin(0.3 * t + 4 * s)[None].repeat(curves, 0),
                                           0.02 * s[None].repeat(curves, 0), 0.3 * s[None].repeat(curves, 0)], -1)
        hair.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(hp.reshape(-1, 3))), t)
        hair.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(_f32(np.tile(0.01 * (1 - 0.5 * s), curves))), t)
        inst.GetPositionsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(home + 0.02 * t)), t)
        angle = 0.1 * t
        quat = np.concatenate([axis * np.sin(angle / 2), np.full((instances, 1), np.cos(angle / 2))], 1)
        inst.GetOrientationsAttr().Set(Vt.QuathArray.FromNumpy(quat.astype(np.float16)), t)
        inst.GetScalesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.ones((instances, 3)) * (1 + 0.01 * t))), t)
        inst.GetProtoIndicesAttr().Set(Vt.IntArray.FromNumpy((np.arange(instances) % 2).astype(np.int32)), t)
        inst.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(np.arange(instances, dtype=np.int64)), t)


def scale_normals(path: str, prim: str = "/Root/Cloth", zeros: int = 3) -> str:
    """Make a written stage's mesh normals non-unit: each scaled by a smooth factor of its
    point (0.5..1.5, moving over time), the first ``zeros`` of every sample zero length."""
    stage = Usd.Stage.Open(path)
    normals = stage.GetAttributeAtPath(f"{prim}.normals")
    points = stage.GetAttributeAtPath(f"{prim}.points")
    idx = np.asarray(stage.GetAttributeAtPath(f"{prim}.faceVertexIndices").Get())
    for t in normals.GetTimeSamples():
        n = np.asarray(normals.Get(t), np.float64)
        p = np.asarray(points.Get(t), np.float64)
        p = p[idx] if len(n) == len(idx) else p   # faceVarying: each corner's point
        n = n * (1.0 + 0.5 * np.sin(2 * p[:, 0] + 0.1 * t) * np.cos(p[:, 1]))[:, None]
        n[:zeros] = 0.0
        normals.Set(Vt.Vec3fArray.FromNumpy(_f32(n)), t)
    stage.GetRootLayer().Save()
    return path


def write_points_only(path: str, frames: int = 8, count: int = 30, emitted: bool = False) -> str:
    """A stage with particles only (no mesh); ``emitted``: none at the first frame, then a
    growing number (a count change every frame)."""
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(24)
    pts = UsdGeom.Points.Define(stage, "/Particles")
    rng = np.random.default_rng(3)
    start = rng.normal(size=(count, 3))
    for f in range(frames):
        live = count * f // max(frames - 1, 1) if emitted else count
        pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(start[:live] + 0.1 * f)), float(f))
    stage.GetRootLayer().Save()
    return path
