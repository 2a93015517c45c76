"""Importers: data that is not USD yet (OBJ sequences, glTF animations) -> USD time samples."""
from __future__ import annotations

import os

from stages.errors import InputError


def import_any(source: str, output: str, animation=None, fps: float = 30.0, prim: str = "/Animated/Mesh") -> dict:
    if not os.path.exists(source):
        raise InputError(f"{source}: no such file or folder")
    if not (fps > 0 and fps < 1e6):
        raise InputError(f"--fps must be positive and below 1e6, got {fps:g}")
    _check_prim_path(prim)
    lower = source.lower()
    if lower.endswith((".glb", ".gltf")):
        from pipeline.importers.gltf import import_gltf
        return import_gltf(source, output, animation=animation, fps=fps)
    if os.path.isdir(source) or lower.endswith((".tar.xz", ".txz", ".tar", ".tar.gz", ".tgz")):
        from pipeline.importers.obj import import_obj_sequence
        return import_obj_sequence(source, output, fps=fps, prim=prim)
    raise InputError(f"{source}: not an OBJ folder, .tar.xz of OBJs, .glb or .gltf")


def _check_prim_path(prim: str) -> None:
    """``--prim`` names a prim below the root (USD raised a multi-line error on anything else)."""
    from pxr import Sdf

    path = Sdf.Path(prim) if Sdf.Path.IsValidPathString(prim) else None
    if path is None or not (path.IsAbsolutePath() and path.IsPrimPath()) or path.ContainsPrimVariantSelection():
        raise InputError(f"--prim {prim!r}: not an absolute prim path such as /Animated/Mesh")
