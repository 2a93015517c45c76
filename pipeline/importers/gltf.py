"""glTF 2.0 / GLB animations baked to USD time samples: morph targets and linear blend skinning.

Each mesh node becomes one UsdGeom.Mesh (its primitives merged). Skinned meshes are baked in
world space (the mesh node's own transform is ignored, as the spec says); others get their
node's world matrix. Frames are sampled at ``fps`` from the animation's first to last key.
"""
from __future__ import annotations

import re

import numpy as np

from pipeline.importers.usdwrite import write_animated_meshes
from stages.errors import InputError

_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


class Gltf:
    def __init__(self, path: str):
        import pygltflib
        try:
            self.doc = pygltflib.GLTF2().load(path)
        except Exception as exc:  # pygltflib raises many kinds on bad input
            raise InputError(f"{path}: not a readable glTF file ({type(exc).__name__}: {str(exc)[:100]})") from None
        if self.doc is None:
            raise InputError(f"{path}: not a readable glTF file")
        self.path = path
        self.blob = self.doc.binary_blob()
        if self.blob is None and self.doc.buffers:
            self.blob = self.doc.get_data_from_buffer_uri(self.doc.buffers[0].uri)

    def accessor(self, index: int) -> np.ndarray:
        acc = self.doc.accessors[index]
        ncomp = _COMPONENTS[acc.type]
        dtype = np.dtype(_DTYPES[acc.componentType])
        out = np.zeros((acc.count, ncomp), dtype)
        if acc.bufferView is not None:
            view = self.doc.bufferViews[acc.bufferView]
            start = (view.byteOffset or 0) + (acc.byteOffset or 0)
            stride = view.byteStride or dtype.itemsize * ncomp
            if acc.count:
                end = start + stride * (acc.count - 1) + dtype.itemsize * ncomp
                if end > len(self.blob):
                    raise InputError(f"{self.path}: accessor {index} runs past its buffer")
                raw = np.frombuffer(self.blob, np.uint8, end - start, start)
                rows = np.lib.stride_tricks.as_strided(raw, (acc.count, dtype.itemsize * ncomp), (stride, 1))
                out = np.ascontiguousarray(rows).view(dtype).reshape(acc.count, ncomp).copy()
        if acc.sparse is not None:
            sp = acc.sparse
            iv = self.doc.bufferViews[sp.indices.bufferView]
            idx = np.frombuffer(self.blob, _DTYPES[sp.indices.componentType], sp.count,
                                (iv.byteOffset or 0) + (sp.indices.byteOffset or 0))
            vv = self.doc.bufferViews[sp.values.bufferView]
            vals = np.frombuffer(self.blob, dtype, sp.count * ncomp,
                                 (vv.byteOffset or 0) + (sp.values.byteOffset or 0)).reshape(sp.count, ncomp)
            out[idx.astype(np.int64)] = vals
        if acc.normalized and acc.componentType in _NORM:
            out = np.maximum(out.astype(np.float64) / _NORM[acc.componentType], -1.0)
        return out


def _quat_to_matrix(q):
    x, y, z, w = q / max(np.linalg.norm(q), 1e-30)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _trs(t, r, s):
    m = np.eye(4)
    m[:3, :3] = _quat_to_matrix(np.asarray(r, float)) * np.asarray(s, float)
    m[:3, 3] = t
    return m


def _slerp(a, b, u):
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - u) * th) * a + np.sin(u * th) * b) / np.sin(th)
    return q / np.linalg.norm(q)


def sample(times, values, interpolation, t, path):
    """Value of one animation sampler at time ``t`` (values: (keys[*3], n))."""
    n = len(times)
    cubic = interpolation == "CUBICSPLINE"
    vals = values.reshape(n, 3, -1)[:, 1] if cubic else values
    if t <= times[0] or n == 1:
        return vals[0]
    if t >= times[-1]:
        return vals[-1]
    i = int(np.searchsorted(times, t, side="right") - 1)
    t0, t1 = times[i], times[i + 1]
    u = (t - t0) / (t1 - t0)
    if interpolation == "STEP":
        return vals[i]
    if cubic:
        v = values.reshape(n, 3, -1)
        dt = t1 - t0
        u2, u3 = u * u, u * u * u
        p = (2 * u3 - 3 * u2 + 1) * v[i, 1] + (u3 - 2 * u2 + u) * dt * v[i, 2] + \
            (-2 * u3 + 3 * u2) * v[i + 1, 1] + (u3 - u2) * dt * v[i + 1, 0]
        return p / np.linalg.norm(p) if path == "rotation" else p
    if path == "rotation":
        return _slerp(vals[i], vals[i + 1], u)
    return (1 - u) * vals[i] + u * vals[i + 1]


def _pick_animation(g: Gltf, animation):
    anims = g.doc.animations or []
    if not anims:
        raise InputError(f"{g.path}: has no animations")
    if animation is None:
        return 0
    for i, a in enumerate(anims):
        if a.name == animation:
            return i
    if re.fullmatch(r"\d+", str(animation)) and int(animation) < len(anims):
        return int(animation)
    names = ", ".join(a.name or str(i) for i, a in enumerate(anims))
    raise InputError(f"{g.path}: no animation {animation!r} (has: {names})")


def _usd_name(text: str, fallback: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", text or "") or fallback
    return name if not name[0].isdigit() else "_" + name


def import_gltf(source: str, output: str, animation=None, fps: float = 30.0) -> dict:
    try:
        return _import_gltf(source, output, animation, fps)
    except (IndexError, KeyError, TypeError, AttributeError) as exc:  # a reference to nothing, a missing part
        raise InputError(f"{source}: not a valid glTF file ({type(exc).__name__}: {str(exc)[:100]})") from None


def _import_gltf(source: str, output: str, animation, fps: float) -> dict:
    g = Gltf(source)
    doc = g.doc
    anim = doc.animations[_pick_animation(g, animation)]
    channels = []
    t_min, t_max = np.inf, -np.inf
    for ch in anim.channels:
        s = anim.samplers[ch.sampler]
        times = g.accessor(s.input).ravel().astype(np.float64)
        values = g.accessor(s.output).astype(np.float64)
        if ch.target.node is None:
            continue
        channels.append((ch.target.node, ch.target.path, times, values, s.interpolation or "LINEAR"))
        t_min, t_max = min(t_min, times[0]), max(t_max, times[-1])
    if not channels:
        raise InputError(f"{source}: animation {anim.name!r} has no channels")
    frame_count = int(np.floor((t_max - t_min) * fps)) + 1
    parents = {c: i for i, n in enumerate(doc.nodes) for c in (n.children or [])}
    scene = doc.scenes[doc.scene or 0] if doc.scenes else None
    roots = scene.nodes if scene else [i for i in range(len(doc.nodes)) if i not in parents]
    in_scene = set()
    stack = list(roots)
    while stack:
        n = stack.pop()
        in_scene.add(n)
        stack.extend(doc.nodes[n].children or [])

    meshes = []
    for ni in sorted(in_scene):
        node = doc.nodes[ni]
        if node.mesh is None:
            continue
        prims = []
        for prim in doc.meshes[node.mesh].primitives:
            if prim.mode not in (None, 4):
                continue
            base = g.accessor(prim.attributes.POSITION).astype(np.float64)
            idx = g.accessor(prim.indices).ravel().astype(np.int64) if prim.indices is not None \
                else np.arange(base.shape[0])
            if idx.size % 3:   # a triangle list; the remainder would be dropped from the faces
                raise InputError(f"{source}: mesh {node.mesh}: {idx.size} triangle indices, not a multiple of 3")
            if idx.size and (idx.min() < 0 or idx.max() >= base.shape[0]):
                raise InputError(f"{source}: mesh {node.mesh}: a face index out of range for {base.shape[0]} vertices")
            targets = [g.accessor(t["POSITION"]).astype(np.float64) if isinstance(t, dict)
                       else g.accessor(t.POSITION).astype(np.float64) for t in (prim.targets or [])]
            joints = weights = None
            if node.skin is not None and prim.attributes.JOINTS_0 is not None:
                joints = g.accessor(prim.attributes.JOINTS_0).astype(np.int64)
                weights = g.accessor(prim.attributes.WEIGHTS_0).astype(np.float64)
                weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-30)
            prims.append((base, idx, targets, joints, weights))
        if not prims:
            continue
        meshes.append((ni, node, prims))
    if not meshes:
        raise InputError(f"{source}: no triangle meshes in the scene")

    def local(ni, t):
        n = doc.nodes[ni]
        if n.matrix and len(n.matrix) == 16 and ni not in animated_nodes:
            return np.array(n.matrix, float).reshape(4, 4).T
        trs = {"translation": n.translation or [0, 0, 0], "rotation": n.rotation or [0, 0, 0, 1],
               "scale": n.scale or [1, 1, 1]}
        for cn, path, times, values, interp in channels:
            if cn == ni and path in trs:
                trs[path] = sample(times, values, interp, t, path)
        return _trs(trs["translation"], trs["rotation"], trs["scale"])

    animated_nodes = {c[0] for c in channels if c[1] != "weights"}

    def world_matrices(t):
        cache = {}

        def world(ni):
            if ni not in cache:
                m = local(ni, t)
                cache[ni] = world(parents[ni]) @ m if ni in parents else m
            return cache[ni]
        return world

    out = []
    for ni, node, prims in meshes:
        counts = np.concatenate([np.full(p[1].size // 3, 3, np.int32) for p in prims])
        offsets = np.cumsum([0] + [p[0].shape[0] for p in prims])
        indices = np.concatenate([p[1] + o for p, o in zip(prims, offsets)]).astype(np.int32)
        skin = doc.skins[node.skin] if node.skin is not None else None
        ibm = g.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1) \
            if skin is not None and skin.inverseBindMatrices is not None else None
        default_w = np.asarray(getattr(node, "weights", None) or doc.meshes[node.mesh].weights or [], float)

        def frames(ni=ni, node=node, prims=prims, skin=skin, ibm=ibm, default_w=default_w):
            for f in range(frame_count):
                t = t_min + f / fps
                world = world_matrices(t)
                w = default_w
                for cn, path, times, values, interp in channels:
                    if cn == ni and path == "weights":
                        w = sample(times, values.reshape(len(times) * (3 if interp == "CUBICSPLINE" else 1), -1),
                                   interp, t, path)
                mats = None
                if skin is not None:  # joint matrices once per frame, shared by all primitives
                    mats = np.stack([world(j) for j in skin.joints])
                    if ibm is not None:
                        mats = mats @ ibm
                pts = []
                for base, idx, targets, joints, weights in prims:
                    p = base.copy()
                    for k, target in enumerate(targets):
                        if k < len(w) and w[k] != 0:
                            p += w[k] * target
                    if mats is not None and joints is not None:
                        blend = np.einsum("vk,vkij->vij", weights, mats[joints])
                        p = np.einsum("vij,vj->vi", blend[:, :3, :3], p) + blend[:, :3, 3]
                    else:
                        m = world(ni)
                        p = p @ m[:3, :3].T + m[:3, 3]
                    pts.append(p)
                yield float(f), np.concatenate(pts).astype(np.float32)

        name = _usd_name(node.name or doc.meshes[node.mesh].name, f"mesh{ni}")
        out.append({"path": f"/Scene/{name}_{ni}", "face_counts": counts, "face_indices": indices,
                    "frames": frames(), "vertices": int(offsets[-1])})
    write_animated_meshes(output, out, fps=fps)
    return {"tracks": len(out), "vertices": sum(m["vertices"] for m in out),
            "faces": int(sum(m["face_counts"].size for m in out)), "frames": frame_count}
