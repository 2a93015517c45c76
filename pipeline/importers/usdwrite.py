"""Write meshes with time-sampled points to a new USD stage, atomically."""
from __future__ import annotations

import numpy as np

from pipeline.atomic import atomic_output


def write_animated_meshes(output: str, meshes: list, fps: float, up_axis: str = "Y") -> None:
    """``meshes``: dicts with path, face_counts, face_indices and frames (iterable of (time, points))."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    from pipeline.usdio import usd_write

    with atomic_output(output) as tmp:
        stage = usd_write(lambda: Usd.Stage.CreateNew(tmp), tmp)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        first = last = None
        for m in meshes:
            path = Sdf.Path(m["path"])
            for ancestor in reversed(path.GetParentPath().GetPrefixes()):
                if not stage.GetPrimAtPath(ancestor):
                    UsdGeom.Xform.Define(stage, ancestor)
            mesh = UsdGeom.Mesh.Define(stage, path)
            mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.asarray(m["face_counts"], np.int32)))
            mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(np.asarray(m["face_indices"], np.int32)))
            mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            attr = mesh.GetPointsAttr()
            for time, points in m["frames"]:
                attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32)), time)
                first = time if first is None else min(first, time)
                last = time if last is None else max(last, time)
        if first is not None:
            stage.SetStartTimeCode(first)
            stage.SetEndTimeCode(last)
        root = stage.GetPrimAtPath(Sdf.Path(meshes[0]["path"]).GetPrefixes()[0])
        stage.SetDefaultPrim(root)
        usd_write(stage.GetRootLayer().Save, tmp)
        del stage  # release the layer before the rename
