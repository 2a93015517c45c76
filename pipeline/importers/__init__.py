"""Importers: data that is not USD yet (OBJ sequences, glTF animations) -> USD time samples."""
from __future__ import annotations

import os

from stages.errors import InputError


def import_any(source: str, output: str, animation=None, fps: float = 30.0, prim: str = "/Animated/Mesh") -> dict:
    if not os.path.exists(source):
        raise InputError(f"{source}: no such file or folder")
    if not (fps > 0 and fps < 1e6):
        raise InputError(f"--fps must be positive, got {fps}")
    lower = source.lower()
    if lower.endswith((".glb", ".gltf")):
        from pipeline.importers.gltf import import_gltf
        return import_gltf(source, output, animation=animation, fps=fps)
    if os.path.isdir(source) or lower.endswith((".tar.xz", ".txz", ".tar", ".tar.gz", ".tgz")):
        from pipeline.importers.obj import import_obj_sequence
        return import_obj_sequence(source, output, fps=fps, prim=prim)
    raise InputError(f"{source}: not an OBJ folder, .tar.xz of OBJs, .glb or .gltf")
