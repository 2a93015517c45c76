"""Write one decoded frame as .npy, .ply, .obj or a standalone .usda mesh."""
from __future__ import annotations

import os

import numpy as np

from pipeline.atomic import atomic_output


def _atomic(path: str, write):
    with atomic_output(path) as tmp:
        write(tmp)


def _faces_text(topology, prefix: str, base: int) -> str:
    counts = topology.face_counts
    idx = topology.face_indices + base
    parts = np.split(idx, np.cumsum(counts)[:-1]) if counts.size else []
    return "".join(f"{prefix}{' '.join(map(str, f))}\n" for f in parts)


def write_frame(reader, track, time, points: np.ndarray, path: str) -> None:
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        _atomic(path, lambda p: np.save(p, points))
        return
    topology = reader.topology(time, track=track)
    if ext == ".obj":
        def write(p):
            with open(p, "w") as fh:
                fh.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in points.tolist()))
                fh.write(_faces_text(topology, "f ", 1))
    elif ext == ".ply":
        def write(p):
            with open(p, "w") as fh:
                fh.write(f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n"
                         "property float x\nproperty float y\nproperty float z\n"
                         f"element face {topology.face_counts.size}\n"
                         "property list uchar int vertex_indices\nend_header\n")
                fh.write("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.tolist()))
                counts = topology.face_counts
                parts = np.split(topology.face_indices, np.cumsum(counts)[:-1]) if counts.size else []
                fh.write("".join(f"{len(f)} {' '.join(map(str, f))}\n" for f in parts))
    elif ext == ".usda":
        def write(p):
            from pxr import Usd, UsdGeom, Vt

            from pipeline.usdio import frame_stage_context
            name = track or reader.tracks[0]
            ancestors, units = frame_stage_context(reader, name)
            stage = Usd.Stage.CreateNew(p)
            for path, type_name in ancestors:  # parents typed as in the source (Xform, typeless)
                stage.DefinePrim(path, type_name)
            mesh = UsdGeom.Mesh.Define(stage, reader.split(name)[1])
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points)))
            mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(topology.face_counts))
            mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(topology.face_indices))
            for key, value in units.items():
                stage.SetMetadata(key, value)
            stage.SetDefaultPrim(stage.GetPrimAtPath(ancestors[0][0]) if ancestors else mesh.GetPrim())
            stage.GetRootLayer().Save()
    else:
        raise ValueError(f"unsupported frame format {ext}")
    _atomic(path, write)
