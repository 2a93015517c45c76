"""Write the golden files: small .animz files, one per chain kind, and their decoded frames' hashes
(points, and the samples of attribute tracks).

    python scripts/make_golden.py tests/golden/v1.0    # written by animz 0.1 (format 1.0)
    python scripts/make_golden.py tests/golden/v1.1    # written by animz 0.2 (format 1.1)
    python scripts/make_golden.py tests/golden/v1.2    # written by animz 0.3 (format 1.2)
    python scripts/make_golden.py tests/golden/v1.3    # written by animz 0.4 (format 1.3)
    python scripts/make_golden.py tests/golden/v1.4    # written by animz 0.5 (format 1.4)
    python scripts/make_golden.py tests/golden/v1.5    # written by animz 0.8 (format 1.5)
    python scripts/make_golden.py tests/golden/v1.6    # written by animz 0.9 (format 1.6)

Run once per format version, by the release that introduces it; never rerun over committed
files (tests/test_golden.py decodes them bit-exactly forever). The plan search normally picks
one chain per chunk; here each file forces one (temporal predictor x spatial mode x layout) by
replacing the search, so every decode path the format has is covered by a committed file.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import pipeline  # noqa: E402
from pipeline import chunk as chunk_mod  # noqa: E402
from pipeline import topology as topology_mod  # noqa: E402
from pipeline.encoder import EncodeOptions, encode_file  # noqa: E402
from pipeline.streams import find_codec  # noqa: E402
from stages.entropy import ZstdBitPlanesCodec  # noqa: E402
from stages.layout import ResidualLayout  # noqa: E402
from stages.spatial import SpatialPredictor  # noqa: E402


def digest(*arrays) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def frame_hashes(path: str) -> dict:
    """Per track: authored times and the blake2b of each decoded frame's float32 bytes."""
    with pipeline.open(path) as reader:
        return {track: [[float(t), digest(np.asarray(p, "<f4"))] for t, p in reader.frames(track=track)]
                for track in reader.tracks}


def attribute_hashes(path: str) -> dict:
    """Per attribute track: its dtype, and the stored times with the blake2b of each decoded
    sample's little-endian bytes (files without attribute tracks: empty)."""
    with pipeline.open(path) as reader:
        out = {}
        for attr in reader.attributes:
            rows = [[float(t), digest(np.asarray(v, np.asarray(v).dtype.newbyteorder("<")))]
                    for t, v in reader.attribute_frames(attr)]
            dtypes = {c.ref.meta["dtype"] for c in reader.attribute_chunks(attr)}
            out[attr] = {"dtype": sorted(dtypes), "samples": rows}
        return out


def attribute_chains(path: str) -> list:
    """The quantiser of every attribute chunk's values chain, by attribute kind."""
    with pipeline.open(path) as reader:
        found = set()
        for attr in reader.attributes:
            kind = reader.attribute_info(attr)["kind"]
            for e in reader.attribute_chunks(attr):
                if e.ref.meta["streams"]:
                    found.add((kind, e.ref.meta["streams"][0]["codecs"][0]["id"]))
        return [list(x) for x in sorted(found)]


def topology_hashes(path: str) -> dict:
    """Per track and authored time: the blake2b of the face counts and indices (int32)."""
    with pipeline.open(path) as reader:
        out = {}
        for track in reader.tracks:
            out[track] = []
            for t in reader.times(track):
                topo = reader.topology(t, track=track)
                out[track].append(digest(np.asarray(topo.face_counts, "<i4"), np.asarray(topo.face_indices, "<i4")))
        return out


def chain_summary(meta: dict) -> dict:
    """The temporal predictor, spatial mode and layout of a chunk's points chain (any format)."""
    out = {"temporal": find_codec(meta, ("animz.predict.temporal", "animz.predict.affine")),
           "spatial": find_codec(meta, ("animz.predict.spatial",)),
           "layout": find_codec(meta, ("animz.layout.transpose",)),
           "entropy": find_codec(meta, ("animz.entropy.zstd-planes", "animz.entropy.zstd-bitplanes"))}
    for name, ids in (("weld", ("animz.weld",)), ("reference", ("animz.reference",))):  # 1.4, 1.5: where present
        found = find_codec(meta, ids)
        if found is not None:
            out[name] = {k: v for k, v in found.items() if k != "frames"} if name == "reference" else found
    return out


def forced_plan(predictor: str, mode: str, layout: ResidualLayout, entropy=None):
    """A stand-in for the plan search that always picks one chain (when the chunk allows it);
    ``entropy``: the inter stream's coding too (None: the encoder's choice)."""
    def plan(lattice, forest, predictors=None, *rest):
        for temporal, residuals, side, extra in chunk_mod._candidates(lattice, forest, (predictor,)):
            coder = chunk_mod._InterCoder(lattice, forest, temporal, SpatialPredictor(mode), residuals)
            return chunk_mod.Plan(temporal, coder.spatial, layout, coder.payload(layout), side, extra, coder=coder,
                                  entropy=entropy)
        raise RuntimeError(f"predictor {predictor} does not apply to this chunk")
    return plan


def topology_change_stage(path: str) -> None:
    """One track whose vertex count and faces change after frame 5."""
    from pxr import Usd, UsdGeom, Vt
    from helpers import grid, wave

    stage = Usd.Stage.CreateNew(path)
    UsdGeom.Xform.Define(stage, "/Root")
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Morph")
    for f in range(10):
        base, counts, idx = grid(6, 5) if f < 5 else grid(7, 5)
        t = 1.0 + f
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts), t)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx), t)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
    stage.GetRootLayer().Save()


def lossless_stage(path: str) -> None:
    """Points with NaN payloads, infinities and signed zeros: lossless keeps their bits."""
    from pxr import Usd, UsdGeom, Vt
    from helpers import grid, wave

    stage = Usd.Stage.CreateNew(path)
    base, counts, idx = grid(5, 4)
    UsdGeom.Xform.Define(stage, "/Root")
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Odd")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    for f in range(6):
        p = wave(base, 1.0 + f)
        p[0] = [np.float32(-0.0), np.inf, -np.inf]
        p[1, 0] = np.frombuffer(np.uint32(0x7FC01234).tobytes(), np.float32)[0]
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), 1.0 + f)
    stage.GetRootLayer().Save()


def noise_stage(path: str, frames: int) -> None:
    """Random points about the origin on a grid mesh: a keyframe coded raw is smaller than
    along the forest (format 1.1: ``animz.intra.none``); with one frame, a single-stream chunk."""
    from motion import grid_mesh
    from pipeline.importers.usdwrite import write_animated_meshes

    base, counts, idx = grid_mesh(40)
    points = np.random.default_rng(7).uniform(-1, 1, (frames,) + base.shape).astype(np.float32)
    write_animated_meshes(path, [{"path": "/Root/Noise", "face_counts": counts, "face_indices": idx,
                                  "frames": ((1.0 + t, p) for t, p in enumerate(points))}], fps=24)


def attributes_stage(path: str) -> None:
    """Every kind of attribute track: faceVarying normals, velocities, colours and extent on a
    mesh; indexed uniform primvar normals, float2 and double primvars; a Points prim whose
    count changes (positions, widths, velocities, int64 ids); curves (points, widths, with a
    value block); a point instancer (half quaternions, scales, protoIndices, ids)."""
    from pxr import Sdf, Usd
    from production_attrs import write_attrs_stage

    write_attrs_stage(path, n=6, frames=6, particles=8, curves=2, instances=3)
    stage = Usd.Stage.Open(path)
    stage.GetAttributeAtPath("/Root/Hair.widths").Set(Sdf.ValueBlock(), 3.0)
    stage.GetRootLayer().Save()


def layer_tree_stage(folder: str) -> str:
    """Format 1.2's tree layers: a root layer whose mesh takes its points from two value-clip
    layers, and a reference (with a layer offset) to a layer of attribute tracks."""
    from pxr import Sdf, Usd
    from helpers import make_clip_stage

    os.makedirs(os.path.join(folder, "fx"))
    root = make_clip_stage(folder, frames=6)
    attributes_stage(os.path.join(folder, "fx", "attrs.usdc"))
    stage = Usd.Stage.Open(root)
    stage.DefinePrim("/Fx").GetReferences().AddReference("./fx/attrs.usdc", Sdf.LayerOffset(1.0, 1.0))
    stage.GetRootLayer().Save()
    return root


def odd_count_stage(path: str) -> str:
    """A 7 x 5 grid (35 vertices, 105 integers a frame, not a multiple of 8) over 5 frames."""
    from helpers import make_stage
    return make_stage(path, frames=5, tracks=1, nx=7, ny=5)


def loop_stage(path: str, jitter: float = 0.0, period: int = 10, count: int = 36) -> str:
    """A 14 x 12 grid in a wave of ``period`` frames, looped for ``count`` (chunks of 12 coded
    against the first, 1.5; a period of 20: against two); ``jitter``: every later loop moved by
    up to that many times 1e-3 of the diagonal."""
    from helpers import grid, wave
    from pipeline.importers.usdwrite import write_animated_meshes

    base, counts, idx = grid(14, 12, ngon=False)
    loop = [wave(base.astype(np.float32), 1.0 + 0.6 * f * (10 / period)) for f in range(period)]
    rng = np.random.default_rng(5)
    diag = float(np.linalg.norm(np.ptp(loop[0], axis=0)))
    frames = [loop[t % period] + (0 if t < period else rng.uniform(-1, 1, loop[0].shape) * jitter * 1e-3 * diag / 2)
              for t in range(count)]
    write_animated_meshes(path, [{"path": "/Root/Loop", "face_counts": counts, "face_indices": idx,
                                  "frames": ((float(t), np.asarray(p, np.float32)) for t, p in enumerate(frames))}],
                          fps=24)
    return path


def welded_stage(path: str, soup: bool, velocities: bool = False, count: int = 12, size=(18, 16)) -> str:
    """An 18 x 16 grid (``size``) in a wave of ``count`` frames, split at two seams (its seam
    vertices copied, as UV seams do) or as a triangle soup (every face its own corners): chunks
    coded on welded vertices (1.4); ``velocities``: a vertex ``velocities`` attribute too
    (float32 vectors: the point chains)."""
    from pxr import Usd, UsdGeom, Vt
    from helpers import grid, wave
    from pipeline.importers.usdwrite import write_animated_meshes

    base, counts, idx = grid(*size, ngon=False)
    if soup:
        base, idx = base[idx], np.arange(idx.size)
    else:
        starts = np.cumsum(counts) - counts
        for column in (base[5, 0], base[11, 0]):
            seam = np.flatnonzero(np.isclose(base[:, 0], column))
            copy_of = dict(zip(seam.tolist(), range(len(base), len(base) + seam.size)))
            for s, c in zip(starts, counts):
                if base[idx[s:s + c], 0].mean() > column:
                    idx[s:s + c] = [copy_of.get(int(v), int(v)) for v in idx[s:s + c]]
            base = np.concatenate([base, base[seam]])
    frames = [wave(base.astype(np.float32), 1.0 + f) for f in range(count)]
    write_animated_meshes(path, [{"path": "/Root/Welded", "face_counts": counts, "face_indices": idx,
                                  "frames": ((1.0 + t, p) for t, p in enumerate(frames))}], fps=24)
    if velocities:
        stage = Usd.Stage.Open(path)
        attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Welded")).CreateVelocitiesAttr()
        for t in range(11):
            attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray((frames[t + 1] - frames[t]) * 24)), 1.0 + t)
        stage.GetRootLayer().Save()
    return path


STORED_FOREST = {"stored-forest", "stored-forest-mean", "weld-stored-forest", "corners-stored-forest"}  # cases whose topology records store the forest


def folder_version(folder: str) -> tuple:
    """(1, 6) of a folder named ``v1.6``: compared as numbers (as strings, v1.10 < v1.6)."""
    return tuple(int(part) for part in os.path.basename(os.path.normpath(folder)).lstrip("v").split("."))


def cases(work: str, out_dir: str):
    """(name, source stage, options, forced plan or None) of the golden files of ``out_dir``'s version."""
    version = folder_version(out_dir)
    from helpers import make_stage
    from production_attrs import write_points_only

    walk = make_stage(os.path.join(work, "wave.usdc"), frames=12, tracks=1, nx=10, ny=8)
    two = make_stage(os.path.join(work, "two.usdc"), frames=9, tracks=2)
    morph = os.path.join(work, "morph.usdc")
    topology_change_stage(morph)
    odd = os.path.join(work, "odd.usdc")
    lossless_stage(odd)
    rel = EncodeOptions(relative_tolerance=1e-3, max_interval=8)
    yield "default", walk, rel, None
    for predictor in ("delta", "velocity", "affine"):
        for mode in ("none", "parent", "mean"):
            yield f"{predictor}-{mode}", walk, rel, forced_plan(predictor, mode, ResidualLayout())
    for vertices in ("native", "forest"):
        for axes in ("fva", "avf", "afv"):
            yield f"layout-{vertices}-{axes}", walk, rel, forced_plan("delta", "parent", ResidualLayout(vertices, axes))
    yield "lossless", odd, EncodeOptions(lossless=True), None
    yield "lossless-wave", walk, EncodeOptions(lossless=True, max_interval=8), None
    yield "tolerance", walk, EncodeOptions(tolerance=0.01), None
    yield "fast", walk, EncodeOptions(relative_tolerance=1e-3, effort="fast", max_interval=8), None
    yield "interpolate", walk, EncodeOptions(relative_tolerance=1e-3, mode="interpolate", max_interval=6), None
    yield "tracks", two, EncodeOptions(relative_tolerance=1e-4), None
    yield "topology-change", morph, EncodeOptions(relative_tolerance=1e-3), None
    attrs = os.path.join(work, "attrs.usdc")
    attributes_stage(attrs)
    yield "attributes", attrs, EncodeOptions(tolerance=1e-3), None
    yield "attributes-lossless", attrs, EncodeOptions(lossless=True), None
    particles = write_points_only(os.path.join(work, "particles.usdc"), frames=6, count=12, emitted=True)
    yield "attributes-particles", particles, EncodeOptions(tolerance=1e-3), None
    if version >= (1, 1):
        noise, single = os.path.join(work, "noise.usdc"), os.path.join(work, "single.usdc")
        noise_stage(noise, 6)
        noise_stage(single, 1)
        yield "raw-key", noise, rel, None
        yield "one-frame", single, rel, None
    if version >= (1, 2):
        from production_attrs import scale_normals, write_attrs_stage
        scaled = scale_normals(write_attrs_stage(os.path.join(work, "scaled.usdc"), n=6, frames=6, extras=False))
        yield "attributes-normal-length", scaled, EncodeOptions(tolerance=1e-3), None   # octahedral-length
        yield "keep-layers", layer_tree_stage(os.path.join(work, "tree")), \
            EncodeOptions(tolerance=1e-3, keep_layers=True), None
        # a stored forest (threshold lowered, STORED_FOREST)
        yield "stored-forest", walk, rel, None
        yield "stored-forest-mean", walk, rel, forced_plan("delta", "mean", ResidualLayout())
        # xform groups (header kind "xform"): 48 frames, so that translate, rotateXYZ, rotateY,
        # orient and transform groups pass MIN_RAW_BYTES
        from production_xforms import write_xform_stage
        ops = write_xform_stage(os.path.join(work, "xforms.usdc"), frames=48)
        yield "xform-groups", ops, EncodeOptions(tolerance=1e-3), None
        yield "xform-groups-lossless", ops, EncodeOptions(lossless=True), None
    if version >= (1, 3):
        # bit-plane inter streams (animz.entropy.zstd-bitplanes) under every temporal predictor,
        # spatial mode and layout kind, lossless too (width 4), and an odd count of integers
        bits = ZstdBitPlanesCodec(19)
        for predictor, mode in (("delta", "parent"), ("velocity", "mean"), ("affine", "none")):
            yield f"bitplanes-{predictor}-{mode}", walk, rel, forced_plan(predictor, mode, ResidualLayout(), bits)
        yield "bitplanes-forest-avf", walk, rel, forced_plan("delta", "parent", ResidualLayout("forest", "avf"), bits)
        yield "bitplanes-lossless", walk, EncodeOptions(lossless=True, max_interval=8), \
            forced_plan("delta", "parent", ResidualLayout(), bits)
        yield "bitplanes-odd", odd_count_stage(os.path.join(work, "odd-count.usdc")), rel, \
            forced_plan("delta", "parent", ResidualLayout("native", "afv"), bits)
    if version >= (1, 4):
        # welded chunks (animz.weld): seams and a soup, each effort, the side streams of affine
        # on the welded mesh, its forest order, lossless, a stored forest, vector attributes
        split = welded_stage(os.path.join(work, "split.usdc"), soup=False)
        soup = welded_stage(os.path.join(work, "soup.usdc"), soup=True)
        yield "weld-split", split, rel, None
        yield "weld-soup-fast", soup, EncodeOptions(relative_tolerance=1e-3, effort="fast", max_interval=8), None
        yield "weld-affine-mean", split, rel, forced_plan("affine", "mean", ResidualLayout())
        yield "weld-bitplanes-forest-avf", soup, rel, \
            forced_plan("delta", "parent", ResidualLayout("forest", "avf"), ZstdBitPlanesCodec(19))
        yield "weld-lossless", soup, EncodeOptions(lossless=True, max_interval=8), None
        yield "weld-stored-forest", split, rel, None
        yield "weld-velocities", welded_stage(os.path.join(work, "soup-v.usdc"), soup=True, velocities=True), \
            EncodeOptions(tolerance=1e-3, max_interval=8), None
        # faceVarying normals of smooth vertices (octahedral values, welded by trial) and a scalar
        from production_attrs import write_attrs_stage
        yield "weld-normals", write_attrs_stage(os.path.join(work, "smooth.usdc"), n=14, frames=8, extras=False), \
            EncodeOptions(tolerance=1e-3), None
    if version >= (1, 5):
        # chunks coded against earlier frames (animz.reference): an exact loop, a loop within a
        # quarter of the bound of the first, lossless, fast, and forced chains on the near loop
        # (residuals not zero) through each kernel path: delta + none, velocity + mean, parent
        # on bit planes, affine (lattice, then the reference)
        exact, near = loop_stage(os.path.join(work, "loop.usdc")), loop_stage(os.path.join(work, "near.usdc"), 0.25)
        loop = EncodeOptions(relative_tolerance=1e-3, max_interval=12)
        yield "reference-loop", exact, loop, None
        yield "reference-near", near, loop, None
        yield "reference-lossless", exact, EncodeOptions(lossless=True, max_interval=12), None
        yield "reference-fast", exact, dataclasses.replace(loop, effort="fast"), None
        yield "reference-delta-none", near, loop, forced_plan("delta", "none", ResidualLayout())
        yield "reference-velocity-mean", near, loop, forced_plan("velocity", "mean", ResidualLayout())
        yield "reference-bitplanes-parent", near, loop, \
            forced_plan("delta", "parent", ResidualLayout("forest", "avf"), ZstdBitPlanesCodec(19))
        yield "reference-affine", near, loop, forced_plan("affine", "none", ResidualLayout())
        # a cycle longer than an interval (animz 0.8.1): a chunk's frames coded against two chunks
        yield "reference-two-bases", loop_stage(os.path.join(work, "long.usdc"), period=20, count=56), loop, None
        # chunks too small for the weld rule, welded where a trial pays (animz 0.8.1): a soup of
        # one frame (a welded keyframe alone), lossy and lossless, and a soup of 80 points
        one = welded_stage(os.path.join(work, "soup-one.usdc"), soup=True, count=1)
        yield "weld-one-frame", one, rel, None
        yield "weld-one-frame-lossless", one, EncodeOptions(lossless=True), None
        yield "weld-small-soup", welded_stage(os.path.join(work, "soup-small.usdc"), soup=True, size=(6, 5)), rel, None
    if version >= (1, 6):
        # faces as corner copies (topology key "corners"): alone, before a stored forest, and
        # in both records of a topology change (quads and n-gons throughout)
        from helpers import shuffled_stage
        shuffled = shuffled_stage(os.path.join(work, "shuffled.usdc"))
        yield "corners", shuffled, rel, None
        yield "corners-stored-forest", shuffled, rel, None
        yield "corners-topology-change", shuffled_stage(os.path.join(work, "shuffled2.usdc"), change=True), rel, None


def main(out_dir: str, add: bool = False) -> None:
    """Write every case of ``out_dir``'s version; ``add``: only those it lacks, beside the
    files it has (a case added in a later release of the same format version)."""
    os.makedirs(out_dir, exist_ok=True)
    listed = os.path.join(out_dir, "expected.json")
    expected = json.load(open(listed)) if add and os.path.exists(listed) else {}
    with tempfile.TemporaryDirectory() as work:
        for name, src, options, plan in cases(work, out_dir):
            dst = os.path.join(out_dir, f"{name}.animz")
            if add and name in expected and os.path.exists(dst):
                continue
            if os.path.exists(dst):
                raise SystemExit(f"{dst} exists: golden files are never rewritten")
            saved, threshold = chunk_mod._best_plan, topology_mod.STORED_FOREST_VERTICES
            if plan is not None:  # it stands in for the search: the best effort's planner
                chunk_mod._best_plan = plan
                options = dataclasses.replace(options, effort="best")
            if name in STORED_FOREST:  # small files all the same: every mesh stores its forest
                topology_mod.STORED_FOREST_VERTICES = 1
            try:
                encode_file(src, dst, options)
            finally:
                chunk_mod._best_plan, topology_mod.STORED_FOREST_VERTICES = saved, threshold
            with pipeline.open(dst) as reader:
                chains = sorted({json.dumps(chain_summary(e.ref.meta), sort_keys=True)
                                 for t in reader.tracks for e in reader.chunks(t)})
            expected[name] = {"file": os.path.basename(dst), "frames": frame_hashes(dst),
                              "topology": topology_hashes(dst), "sha256": hashlib.sha256(open(dst, "rb").read()).hexdigest(),
                              "chains": [json.loads(c) for c in chains],
                              "attributes": attribute_hashes(dst), "attribute_chains": attribute_chains(dst)}
            print(f"{name}: {os.path.getsize(dst)} bytes")
    with open(os.path.join(out_dir, "expected.json"), "w") as fh:
        json.dump(expected, fh, indent=1, sort_keys=True)
        fh.write("\n")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--add"]
    main(args[0] if args else os.path.join("tests", "golden", "v1.0"), add="--add" in sys.argv[1:])
