"""OBJ sequences (a folder or a tar archive of per-frame OBJs) -> one mesh with time samples.

Frames are ordered by natural sort of their names and get time codes 0, 1, 2, ...
Every frame must have the same faces and vertex count as the first.
"""
from __future__ import annotations

import os
import re
import tarfile

import numpy as np

from pipeline.importers.usdwrite import write_animated_meshes
from stages.errors import InputError


def natural_key(name: str):
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def parse_obj(data: bytes, name: str):
    """(points float32 (V,3), face_counts, face_indices) of one OBJ text."""
    text = data.decode("utf-8", errors="replace")
    vlines, flines = [], []
    for line in text.splitlines():
        if line.startswith("v "):
            vlines.append(line[2:])
        elif line.startswith("f "):
            flines.append(line[2:])
    try:
        coords = np.array(" ".join(vlines).split(), dtype=np.float64)
    except ValueError:
        raise InputError(f"{name}: a 'v' line is not numeric") from None
    if coords.size % 3:
        if coords.size % 4 == 0 and coords.size // 4 == len(vlines):
            coords = coords.reshape(-1, 4)[:, :3].ravel()  # homogeneous w dropped
        else:
            raise InputError(f"{name}: 'v' lines must have three coordinates")
    points = coords.reshape(-1, 3).astype(np.float32)
    counts, indices = [], []
    for f in flines:
        tok = [t.split("/", 1)[0] for t in f.split()]
        try:
            idx = [int(t) for t in tok]
        except ValueError:
            raise InputError(f"{name}: face line {f[:40]!r} is not numeric") from None
        counts.append(len(idx))
        indices.extend(i - 1 if i > 0 else len(points) + i for i in idx)
    counts = np.asarray(counts, np.int32)
    indices = np.asarray(indices, np.int64)
    if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
        raise InputError(f"{name}: face index out of range for {len(points)} vertices")
    return points, counts, indices.astype(np.int32)


def read_obj_frames(source: str):
    """{name: bytes} of every .obj in a folder or tar archive, read in one pass."""
    found = {}
    if os.path.isdir(source):
        for name in os.listdir(source):
            if name.lower().endswith(".obj"):
                with open(os.path.join(source, name), "rb") as fh:
                    found[name] = fh.read()
    else:
        try:
            with tarfile.open(source, mode="r|*") as tar:
                for member in tar:
                    if member.isfile() and member.name.lower().endswith(".obj"):
                        found[member.name] = tar.extractfile(member).read()
        except (tarfile.TarError, EOFError, OSError) as exc:
            raise InputError(f"{source}: not a readable tar archive ({exc})") from None
    if not found:
        raise InputError(f"{source}: no .obj files found")
    return found


def import_obj_sequence(source: str, output: str, fps: float = 30.0, prim: str = "/Animated/Mesh") -> dict:
    raw = read_obj_frames(source)
    names = sorted(raw, key=natural_key)
    first_points, counts, indices = parse_obj(raw[names[0]], names[0])

    def frames():
        for t, name in enumerate(names):
            points, c, i = (first_points, counts, indices) if t == 0 else parse_obj(raw.pop(name), name)
            if points.shape != first_points.shape or not (np.array_equal(c, counts) and np.array_equal(i, indices)):
                raise InputError(f"{name}: vertex count or faces differ from {names[0]}")
            yield float(t), points

    write_animated_meshes(output, [{"path": prim, "face_counts": counts, "face_indices": indices,
                                    "frames": frames()}], fps=fps)
    return {"tracks": 1, "vertices": int(first_points.shape[0]), "faces": int(counts.size), "frames": len(names)}
