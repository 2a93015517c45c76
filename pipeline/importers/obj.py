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


def split_obj(data: bytes, name: str):
    """The 'v' lines and the 'f' lines of one OBJ text."""
    text = data.decode("utf-8", errors="replace")
    vlines, flines = [], []
    for line in text.splitlines():
        if line.startswith("v "):
            vlines.append(line[2:])
        elif line.startswith("f "):
            flines.append(line[2:])
    return vlines, flines


def parse_points(vlines: list, name: str) -> np.ndarray:
    try:
        coords = np.array(" ".join(vlines).split(), dtype=np.float64)
    except ValueError:
        raise InputError(f"{name}: a 'v' line is not numeric") from None
    if coords.size % 3:
        if coords.size % 4 == 0 and coords.size // 4 == len(vlines):
            coords = coords.reshape(-1, 4)[:, :3].ravel()  # homogeneous w dropped
        else:
            raise InputError(f"{name}: 'v' lines must have three coordinates")
    return coords.reshape(-1, 3).astype(np.float32)


def parse_faces(flines: list, vertex_count: int, name: str):
    """(face counts, 0-based indices); 'v/vt/vn' and negative (relative) indices handled."""
    tokens = [f.split() for f in flines]
    counts = np.fromiter((len(t) for t in tokens), np.int32, len(tokens))
    if counts.size and counts.min() < 3:   # USD would hold it as an invalid mesh
        raise InputError(f"{name}: a face with {counts.min()} vertices (a face needs 3 or more)")
    flat = " ".join(" ".join(t) for t in tokens)
    if "/" in flat:
        flat = " ".join(tok.split("/", 1)[0] for tok in flat.split())
    try:
        idx = np.array(flat.split(), dtype=np.int64)
    except ValueError:
        raise InputError(f"{name}: a face line is not numeric") from None
    idx = np.where(idx > 0, idx - 1, vertex_count + idx)
    if idx.size and (idx.min() < 0 or idx.max() >= vertex_count):
        raise InputError(f"{name}: face index out of range for {vertex_count} vertices")
    return counts, idx.astype(np.int32)


def parse_obj(data: bytes, name: str):
    """(points float32 (V,3), face_counts, face_indices) of one OBJ text."""
    vlines, flines = split_obj(data, name)
    points = parse_points(vlines, name)
    counts, indices = parse_faces(flines, len(points), name)
    return points, counts, indices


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
    vlines, first_faces = split_obj(raw[names[0]], names[0])
    first_points = parse_points(vlines, names[0])
    counts, indices = parse_faces(first_faces, len(first_points), names[0])

    def frames():
        for t, name in enumerate(names):
            v, f = split_obj(raw.pop(name), name)
            if f != first_faces:  # same text, same faces: no need to parse them again
                c, i = parse_faces(f, len(v), name)
                if not (np.array_equal(c, counts) and np.array_equal(i, indices)):
                    raise InputError(f"{name}: faces differ from {names[0]}")
            points = parse_points(v, name)
            if points.shape != first_points.shape:
                raise InputError(f"{name}: {len(points)} vertices, {names[0]} has {len(first_points)}")
            yield float(t), points

    write_animated_meshes(output, [{"path": prim, "face_counts": counts, "face_indices": indices,
                                    "frames": frames()}], fps=fps)
    return {"tracks": 1, "vertices": int(first_points.shape[0]), "faces": int(counts.size), "frames": len(names)}
