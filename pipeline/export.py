"""Write one decoded frame as .npy, .ply, .obj or a standalone .usda mesh."""
from __future__ import annotations

import os

import numpy as np

from pipeline.atomic import atomic_output


def _atomic(path: str, write):
    from pipeline.usdio import reload_if_open

    with atomic_output(path, make_folder=True) as tmp:   # every suffix as .usda (USD makes the folder)
        write(tmp)
    if path.lower().endswith(".usda"):
        reload_if_open(path)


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
    if ext in (".obj", ".ply"):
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
        track = track or reader.tracks[0]

        def write(p):
            _write_stage(p, reader, track, lambda stage, _: _define_mesh(stage, reader, track, time, points))
    else:
        raise ValueError(f"unsupported frame format {ext}")
    _atomic(path, write)


def _define_mesh(stage, reader, track: str, time: float, points: np.ndarray):
    from pxr import UsdGeom, Vt

    topology = reader.topology(time, track=track)
    mesh = UsdGeom.Mesh.Define(stage, reader.split(track)[1])
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(topology.face_counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(topology.face_indices))
    return mesh.GetPrim()


def _write_stage(p: str, reader, prim_path: str, define) -> None:
    """A stage of its own at ``p``: ``prim_path``'s (a track name) parents typed as in the source, the prim
    ``define(stage, its source type)`` makes, the stored layer's upAxis and metersPerUnit."""
    from pxr import Usd

    from pipeline.usdio import frame_stage_context, usd_write
    ancestors, units = frame_stage_context(reader, prim_path, own=True)
    (_, own_type), ancestors = ancestors[-1], ancestors[:-1]
    stage = usd_write(lambda: Usd.Stage.CreateNew(p), p)
    for path, type_name in ancestors:  # parents typed as in the source (Xform, typeless)
        stage.DefinePrim(path, type_name)
    prim = define(stage, own_type)
    for key, value in units.items():
        stage.SetMetadata(key, value)
    stage.SetDefaultPrim(stage.GetPrimAtPath(ancestors[0][0]) if ancestors else prim)
    usd_write(stage.GetRootLayer().Save, p)


def write_attribute_frame(reader, path: str, time: float, values: np.ndarray, out: str) -> None:
    """One attribute track's values at ``time`` as .npy (its dtype) or .usda: the attribute on
    its prim at its own path (with its type and interpolation; the points and topology too when
    the prim is a mesh track; an indexed primvar's indices when they are a track)."""
    ext = os.path.splitext(out)[1].lower()
    if ext == ".npy":
        _atomic(out, lambda p: np.save(p, values))
        return
    if ext != ".usda":
        raise ValueError(f"unsupported attribute frame format {ext}")
    info = reader.attribute_info(path)
    if "members" in info:   # format 1.2: one op on each of several prims, not an array of one prim
        from stages.errors import ConfigError
        raise ConfigError(f"{path} is a group of {len(info['members'])} animated xform ops (values: one row per "
                          f"prim in {info['members'][0]}, ...); write it as .npy or --json")
    layer = reader.split(path)[0]
    prim_path = reader.join(layer, info["prim"]) if layer else info["prim"]
    indices = f"{path}:indices" if f"{path}:indices" in reader.attributes else None

    def define(stage, own_type):
        if prim_path in reader.tracks:
            prim = _define_mesh(stage, reader, prim_path, time, reader.frame(time, prim_path))
        else:
            prim = stage.DefinePrim(reader.split(prim_path)[1], own_type)
        _set_array(prim, info["attribute"], info["type"], values)
        if info["interpolation"] != "none" and (info["attribute"].startswith("primvars:")
                                                or info["attribute"] == "normals"):
            prim.GetAttribute(info["attribute"]).SetMetadata("interpolation", info["interpolation"])
        held = reader.attribute_frame(time, indices) if indices else None
        if held is not None:
            index_info = reader.attribute_info(indices)
            _set_array(prim, index_info["attribute"], index_info["type"], held)
        return prim

    _atomic(out, lambda p: _write_stage(p, reader, prim_path, define))


def _set_array(prim, name: str, type_text: str, values: np.ndarray) -> None:
    from pxr import Sdf

    type_name = Sdf.ValueTypeNames.Find(type_text)
    prim.CreateAttribute(name, type_name).Set(type_name.type.pythonClass.FromNumpy(np.ascontiguousarray(values)))


def frame_json(path: str, time: float, values: np.ndarray) -> dict:
    """A frame as JSON: the track or attribute path, the time, the values as nested lists
    (floats as Python floats: every float16/float32 value is exactly representable)."""
    return {"path": path, "time": _finite_json(float(time)), "dtype": values.dtype.name, "shape": list(values.shape),
            "values": _finite_json(values.tolist()) if values.dtype.kind == "f" and
            not np.isfinite(values).all() else values.tolist()}


_NON_FINITE = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}  # as protobuf's JSON mapping writes them


def _finite_json(value):
    """Nested lists with NaN and infinities as strings: strict JSON has no token for them."""
    if isinstance(value, list):
        return [_finite_json(v) for v in value]
    return _NON_FINITE[repr(value)] if isinstance(value, float) and not np.isfinite(value) else value
