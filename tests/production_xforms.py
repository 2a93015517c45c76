"""Stages with animated transforms (issue 11): every xform op kind on prims over static and
animated meshes, and a crowd of walkers, each its own mesh under an animated Xform."""
from __future__ import annotations

import importlib.util
import os

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from helpers import grid, wave

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _mesh(stage, path, frames, animated=True):
    pts, counts, idx = grid(4, 3)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts.tolist()))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(idx.tolist()))
    if animated:
        for t in range(frames):
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(pts, t).astype(np.float32)), t)
    else:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    return mesh


def write_xform_stage(path: str, frames: int = 8) -> str:
    """/Root/A_k: translate (double3) + rotateXYZ + scale and a static pivot; A_3's translate
    sampled every other frame (a group of its own), A_2's scale blocked at frame 3; /Root/B_k:
    translate (float3), rotateY, orient (quatf; B_1 quatd); /Root/C: a transform matrix4d."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    UsdGeom.Xform.Define(stage, "/Root")
    for k in range(4):
        x = UsdGeom.Xform.Define(stage, f"/Root/A_{k}")
        tr = x.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        pivot = x.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat, "pivot")
        pivot.Set(Gf.Vec3f(0.1, 0.2, 0.3))
        rot, sc = x.AddRotateXYZOp(), x.AddScaleOp()
        tr.GetAttr().SetDocumentation(f"agent {k}")   # op metadata: kept as authored
        for t in range(frames):
            if k != 3 or t % 2 == 0:
                tr.Set(Gf.Vec3d(k + 0.1 * t, 0.05 * t * t, -0.3 * k), t)
            rot.Set(Gf.Vec3f(10 * np.sin(0.3 * t + k), 20.0 * t, -5.0 * k), t)
            sc.Set(Sdf.ValueBlock() if (k == 2 and t == 3) else Gf.Vec3f(1 + 0.01 * t, 1.0, 1 - 0.02 * t), t)
        _mesh(stage, f"/Root/A_{k}/M", frames, animated=k % 2 == 0)
    for k in range(2):
        x = UsdGeom.Xform.Define(stage, f"/Root/B_{k}")
        tr, ry = x.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat), x.AddRotateYOp()
        orient = x.AddOrientOp(UsdGeom.XformOp.PrecisionFloat if k == 0 else UsdGeom.XformOp.PrecisionDouble)
        quat = Gf.Quatf if k == 0 else Gf.Quatd
        for t in range(frames):
            tr.Set(Gf.Vec3f(0.2 * t, k, 0), t)
            ry.Set(3.0 * t + 40 * k, t)
            r = Gf.Rotation(Gf.Vec3d(0, 1, 1).GetNormalized(), 7.0 * t + k).GetQuat()
            orient.Set(quat(r.GetReal(), *r.GetImaginary()), t)
        _mesh(stage, f"/Root/B_{k}/M", frames)
    c = UsdGeom.Xform.Define(stage, "/Root/C")
    op = c.AddTransformOp()
    for t in range(frames):
        op.Set(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), 5.0 * t)) * Gf.Matrix4d().SetTranslate(Gf.Vec3d(t, 0, 0)), t)
    _mesh(stage, "/Root/C/M", frames)
    stage.GetRootLayer().Save()
    return path


def _sample_module():
    spec = importlib.util.spec_from_file_location("make_sample", os.path.join(ROOT, "scripts", "make_sample.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_crowd(path: str, copies: int = 100, frames: int = 100) -> str:
    """A crowd of ``copies`` walkers (928-vertex meshes), each under its own Xform walking on a
    heading with animated translate (double3) and rotateY, ``frames`` frames."""
    sample = _sample_module()
    parts = sample.build_walker()
    _, quads = sample.pose_walker(parts, 0)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    stage.SetTimeCodesPerSecond(24)
    UsdGeom.Xform.Define(stage, "/Crowd")
    counts = Vt.IntArray([4] * len(quads))
    indices = Vt.IntArray(np.asarray(quads).ravel().tolist())
    for k in range(copies):
        x = UsdGeom.Xform.Define(stage, f"/Crowd/Agent_{k:03d}")
        tr, ry = x.AddTranslateOp(), x.AddRotateYOp()
        mesh = UsdGeom.Mesh.Define(stage, f"/Crowd/Agent_{k:03d}/Body")
        mesh.GetFaceVertexCountsAttr().Set(counts)
        mesh.GetFaceVertexIndicesAttr().Set(indices)
        heading = 0.37 * k
        for t in range(frames):
            tr.Set(Gf.Vec3d(1.5 * (k % 10) + 0.02 * t * np.sin(heading), 0, 1.5 * (k // 10) + 0.02 * t * np.cos(heading)), t)
            ry.Set(float(np.degrees(heading) + 5 * np.sin(0.1 * t + k)), t)
            points = np.asarray(sample.pose_walker(parts, t + 3.7 * k)[0], np.float32)
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points), t)
    stage.GetRootLayer().Save()
    return path
