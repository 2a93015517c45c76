"""Small USD stages built in tests: quads and n-gons, several tracks, animated transforms,
primvars, value clips, usdz packages."""
from __future__ import annotations

import os
import zipfile

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt


def grid(nx: int, ny: int, ngon: bool = True):
    """A grid of quads, plus one pentagon and one triangle so faces are mixed."""
    x, y = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 1, ny))
    pts = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    counts, idx = [], []
    for i in range(ny - 1):
        for j in range(nx - 1):
            a = i * nx + j
            counts.append(4)
            idx += [a, a + 1, a + nx + 1, a + nx]
    if ngon:
        extra = np.array([[1.2, 0.0, 0.0], [1.4, 0.2, 0.0], [1.3, 0.4, 0.0], [1.1, 0.4, 0.0], [1.0, 0.2, 0.0],
                          [1.2, 0.6, 0.0]])
        base = len(pts)
        pts = np.concatenate([pts, extra])
        counts += [5, 3]
        idx += [base, base + 1, base + 2, base + 3, base + 4, base + 3, base + 2, base + 5]
    return pts.astype(np.float32), np.array(counts, np.int32), np.array(idx, np.int32)


def wave(points: np.ndarray, t: float, scale: float = 1.0) -> np.ndarray:
    p = points.astype(np.float64).copy()
    p[:, 2] = 0.1 * scale * np.sin(4 * p[:, 0] + 0.3 * t) * np.cos(3 * p[:, 1] - 0.2 * t)
    p[:, 0] += 0.05 * scale * np.sin(0.1 * t)
    return (p * scale).astype(np.float32)


def make_stage(path: str, frames: int = 12, tracks: int = 2, nx: int = 9, ny: int = 7,
               start: float = 1.0, scale: float = 1.0):
    """A stage with ``tracks`` animated meshes under an animated Xform, UVs, and a static mesh."""
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + frames - 1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    op = root.AddTranslateOp()
    base, counts, idx = grid(nx, ny)
    for k in range(tracks):
        mesh = UsdGeom.Mesh.Define(stage, f"/Root/Mesh{k}")
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(base[:, :2])))
        mesh.GetDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.1 * k, 0.5, 0.9)]))
        for f in range(frames):
            t = start + f
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base + k, t + 3 * k, scale)), t)
    for f in range(frames):
        op.Set(Gf.Vec3d(0.1 * f, 0, 0), start + f)
    static = UsdGeom.Mesh.Define(stage, "/Root/Static")
    static.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(base))
    static.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    static.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    stage.GetRootLayer().Save()
    return path


def make_clip_stage(folder: str, frames: int = 10) -> str:
    """A mesh whose points come from two value-clip layers."""
    base, counts, idx = grid(6, 5, ngon=False)
    clip_paths = []
    half = frames // 2
    for c, (lo, hi) in enumerate(((0, half), (half, frames))):
        clip = os.path.join(folder, f"clip{c}.usda")
        cs = Usd.Stage.CreateNew(clip)
        m = UsdGeom.Mesh.Define(cs, "/Model/Mesh")
        for f in range(lo, hi):
            m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, f)), f)
        cs.GetRootLayer().Save()
        clip_paths.append(f"./clip{c}.usda")
    path = os.path.join(folder, "clips.usda")
    stage = Usd.Stage.CreateNew(path)
    model = UsdGeom.Xform.Define(stage, "/Model")
    mesh = UsdGeom.Mesh.Define(stage, "/Model/Mesh")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    mesh.CreatePointsAttr()
    clips = Usd.ClipsAPI(model.GetPrim())
    clips.SetClipAssetPaths(Sdf.AssetPathArray(clip_paths))
    clips.SetClipPrimPath("/Model")
    clips.SetClipActive([(0.0, 0), (float(half), 1)])
    clips.SetClipTimes([(float(f), float(f)) for f in range(frames)])
    clips.SetClipManifestAssetPath(Sdf.AssetPath("./clip0.usda"))
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    stage.GetRootLayer().Save()
    return path


def make_usdz(usdc_path: str, usdz_path: str) -> str:
    from pxr import UsdUtils
    if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(usdc_path), usdz_path):
        raise RuntimeError("usdz packaging failed")
    assert zipfile.is_zipfile(usdz_path)
    return usdz_path


def fluid_stage(path: str) -> str:
    """A fluid's surface as simulators write it: no points and no faces for the first frames,
    then a mesh (time-sampled topology), its normals empty while it is."""
    stage = Usd.Stage.CreateNew(path)
    base, counts, idx = grid(4, 3, ngon=False)
    mesh = UsdGeom.Mesh.Define(stage, "/Fluid")
    for t in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0):
        empty = t <= 3.0
        mesh.GetPointsAttr().Set(Vt.Vec3fArray() if empty else Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray() if empty else Vt.IntArray.FromNumpy(counts), t)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray() if empty else Vt.IntArray.FromNumpy(idx), t)
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray() if empty else Vt.Vec3fArray.FromNumpy(
            np.tile(np.float32([0, 0, 1]), (len(base), 1))), t)
    stage.GetRootLayer().Save()
    return path


def shuffled_stage(path: str, nx: int = 12, ny: int = 10, frames: int = 10, change: bool = False) -> str:
    """A grid mesh (quads and n-gons) in a wave, its vertices numbered at random, so that its
    faces are smaller as corner copies (format 1.6); ``change``: a grid a column wider,
    numbered otherwise, from frame 5 on (a second topology record)."""
    stage = Usd.Stage.CreateNew(path)
    mesh = UsdGeom.Mesh.Define(stage, "/Shuffled")
    for f in range(frames):
        base, counts, idx = grid(nx + 1, ny) if change and f >= 5 else grid(nx, ny)
        perm = np.random.default_rng(base.shape[0]).permutation(base.shape[0])
        points = np.empty_like(base)
        points[perm] = wave(base, 1.0 + f)
        t = 1.0 + f
        if f in (0, 5):
            mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts), t)
            mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(perm[idx].astype(np.int32)), t)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, np.float32)), t)
    stage.GetRootLayer().Save()
    return path
