"""Generate samples/walker.usdc: a procedurally skinned walking figure and a waving flag.

Written by the project (licence-clean). Two animated meshes made of quads (two tracks), a static
ground, an animated parent transform, UVs and display colours, so the sample exercises what
the reader must carry through. Deterministic: the same script writes the same file.
"""
from __future__ import annotations

import sys

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

FRAMES = 80
FPS = 24.0


def tube(radius0, radius1, length, rings, sides):
    """Quad tube along -y from the origin: points (rings*sides, 3), faces, and v in [0,1]."""
    v = np.linspace(0.0, 1.0, rings)
    a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    r = radius0 + (radius1 - radius0) * v
    pts = np.stack([np.outer(r, np.cos(a)), np.repeat(-v * length, sides).reshape(rings, sides),
                    np.outer(r, np.sin(a))], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(sides), indexing="ij")
    j1 = (j + 1) % sides
    quads = np.stack([i * sides + j, i * sides + j1, (i + 1) * sides + j1, (i + 1) * sides + j], -1)
    return pts, quads.reshape(-1, 4), np.repeat(v, sides)


def rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    m[..., 0, 0] = 1
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 1], m[..., 2, 2] = c, -s, s, c
    return m


def build_walker():
    """Limbs as two-bone tubes; vertices blend the upper and lower bone near the knee/elbow."""
    limbs = [  # (hip position, upper length, lower length, radius, phase, swing)
        ((-0.18, 1.0, 0.0), 0.45, 0.45, 0.09, 0.0, 0.6),
        ((0.18, 1.0, 0.0), 0.45, 0.45, 0.09, np.pi, 0.6),
        ((-0.38, 1.65, 0.0), 0.32, 0.30, 0.06, np.pi, 0.5),
        ((0.38, 1.65, 0.0), 0.32, 0.30, 0.06, 0.0, 0.5),
    ]
    parts = []
    for hip, l0, l1, rad, phase, swing in limbs:
        pts, quads, v = tube(rad, rad * 0.7, l0 + l1, 14, 12)
        parts.append(("limb", np.asarray(hip), l0, pts, quads, v, phase, swing))
    torso, tq, tv = tube(0.25, 0.2, 0.75, 10, 16)
    parts.append(("torso", np.array([0.0, 1.75, 0.0]), 0.0, torso, tq, tv, 0.0, 0.0))
    head, hq, hv = tube(0.05, 0.16, 0.3, 8, 12)
    parts.append(("head", np.array([0.0, 2.1, 0.0]), 0.0, head, hq, hv, 0.0, 0.0))
    return parts


def pose_walker(parts, t):
    phase = 2 * np.pi * t / 40.0
    out, faces, uvs, offset = [], [], [], 0
    for kind, root, l0, pts, quads, v, ph, swing in parts:
        if kind == "limb":
            upper = swing * np.sin(phase + ph)
            lower = upper + 0.5 * swing * (1 + np.sin(phase + ph - 1.2))
            along = -pts[:, 1]
            w = np.clip((along - l0) / 0.12 + 0.5, 0.0, 1.0)[:, None]  # smooth knee blend
            r_up, r_lo = rot_x(np.array(upper)), rot_x(np.array(lower))
            knee = np.array([0.0, -l0, 0.0])
            p_up = pts @ r_up.T
            p_lo = (pts - knee) @ r_lo.T + knee @ r_up.T
            p = (1 - w) * p_up + w * p_lo
        elif kind == "torso":
            bend = 0.08 * np.sin(2 * phase)
            p = pts @ rot_x(np.array(bend) * (-pts[:, 1:2].mean() + 1)).T
            p = p + np.array([0.0, 0.0, 0.0])
        else:
            nod = 0.15 * np.sin(phase * 2 + 0.5)
            p = pts @ rot_x(np.array(nod)).T
            p = p * np.array([1.0, -1.0, 1.0])
        bob = np.array([0.0, 0.03 * np.cos(2 * phase), 0.0])
        out.append(p + root + bob)
        faces.append(quads + offset)
        uvs.append(v)
        offset += len(pts)
    return np.concatenate(out).astype(np.float32), np.concatenate(faces)


def flag_points(t, nx=21, ny=11):
    x, y = np.meshgrid(np.linspace(0, 1.2, nx), np.linspace(0, 0.7, ny))
    z = 0.08 * x * np.sin(4.0 * x - 0.35 * t) + 0.02 * np.sin(3 * y + 0.2 * t)
    pts = np.stack([x, y + 2.0, z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    quads = np.stack([i * nx + j, i * nx + j + 1, (i + 1) * nx + j + 1, (i + 1) * nx + j], -1)
    return pts.astype(np.float32), quads.reshape(-1, 4)


def main(path):
    layer = Sdf.Layer.CreateNew(path, args={"format": "usdc"})
    stage = Usd.Stage.Open(layer)
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(FRAMES)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    walker_root = UsdGeom.Xform.Define(stage, "/World/Character")
    move = walker_root.AddTranslateOp()
    walker = UsdGeom.Mesh.Define(stage, "/World/Character/Body")
    parts = build_walker()
    pts, quads = pose_walker(parts, 0)
    walker.GetFaceVertexCountsAttr().Set(Vt.IntArray([4] * len(quads)))
    walker.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(quads.ravel().astype(np.int32)))
    walker.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)
    walker.GetDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.8, 0.45, 0.2)]))
    flag = UsdGeom.Mesh.Define(stage, "/World/Flag")
    fpts, fquads = flag_points(0)
    flag.GetFaceVertexCountsAttr().Set(Vt.IntArray([4] * len(fquads)))
    flag.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(fquads.ravel().astype(np.int32)))
    st = UsdGeom.PrimvarsAPI(flag).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    uv = fpts[:, :2] - fpts[:, :2].min(axis=0)
    st.Set(Vt.Vec2fArray.FromNumpy((uv / uv.max(axis=0)).astype(np.float32)))
    ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
    ground.GetPointsAttr().Set(Vt.Vec3fArray([(-3, 0, -3), (3, 0, -3), (3, 0, 3), (-3, 0, 3)]))
    ground.GetFaceVertexCountsAttr().Set(Vt.IntArray([4]))
    ground.GetFaceVertexIndicesAttr().Set(Vt.IntArray([0, 3, 2, 1]))
    for frame in range(1, FRAMES + 1):
        t = frame - 1
        pts, _ = pose_walker(parts, t)
        walker.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts), frame)
        move.Set(Gf.Vec3d(0.0, 0.0, 0.02 * t), frame)
        fpts, _ = flag_points(t)
        flag.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(fpts), frame)
    layer.Save()
    print(f"{path}: walker {len(pts)} v, flag {len(fpts)} v, {FRAMES} frames")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "samples/walker.usdc")
