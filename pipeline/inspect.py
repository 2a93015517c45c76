"""`animz info` and `animz verify`: what a container holds, and whether every chunk is sound."""
from __future__ import annotations

import os

import pipeline
from pipeline.chunk import references_others
from pipeline.container import KIND_ASSET, KIND_LAYER, KIND_TOPOLOGY, KIND_TREE_LAYER
from pipeline.streams import QUANTIZERS, find_codec
from pipeline.summary import add_vertex_run, ratio
from stages.errors import CorruptChunkError, FormatError


def describe(path: str) -> dict:
    """Tracks (frames, vertex counts over time, bytes of their chunk and topology records,
    bits per vertex per frame), the stored layer and packaged files, coding parameters."""
    with pipeline.open(path) as reader:
        tracks = []
        records = reader.records
        for tid, name in enumerate(reader.tracks):
            chunks = reader.chunks(tid)
            times = reader.times(tid)
            runs = _runs(chunks)
            topology_bytes = sum(r.end - r.offset for r in records
                                 if r.kind == KIND_TOPOLOGY and r.meta.get("track") == tid)
            nbytes = sum(c.ref.end - c.ref.offset for c in chunks) + topology_bytes
            vf = sum(c.ref.meta["vertices"] * c.ref.meta["count"] for c in chunks)
            tracks.append({
                "path": name, "frames": int(times.size),
                "t0": float(times[0]) if times.size else None,    # no frame (a cut file): no time, not 0
                "t1": float(times[-1]) if times.size else None,
                "vertices": chunks[-1].ref.meta["vertices"] if chunks else 0,
                "vertex_runs": runs,
                "vertices_min": min((r["vertices"] for r in runs), default=0),
                "vertices_max": max((r["vertices"] for r in runs), default=0),
                "chunks": len(chunks), "bytes": nbytes, "topology_bytes": topology_bytes,
                # chunks coded against earlier frames (1.5): a frame of one reads a frame of another
                "referencing_chunks": sum(references_others(c.ref.meta) for c in chunks),
                "bits_per_vertex_frame": ratio(8 * nbytes, vf),
                "quantizer": find_codec(chunks[0].ref.meta, QUANTIZERS) if chunks else None,
            })
        header = reader.header
        return {"path": path, "bytes": os.path.getsize(path), "format_version": header["format_version"],
                "writer": header["writer"], "mode": header["mode"], "pipeline": header["pipeline"],
                "layer_bytes": sum(r.end - r.offset for r in records if r.kind in (KIND_LAYER, KIND_TREE_LAYER)),
                **({"layers": [r.meta.get("name") for r in records if r.kind == KIND_TREE_LAYER]}
                   if reader.keep_layers is not None else {}),
                "assets": [{"name": r.meta.get("name"), "bytes": r.meta.get("bytes")}
                           for r in records if r.kind == KIND_ASSET],
                "complete": reader.complete, "damage": reader.damage, "tracks": tracks,
                "attributes": _describe_attributes(reader)}


def _runs(chunks) -> list:
    """Vertices (or an attribute's values) per frame over time, as runs of one count."""
    runs = []
    for c in chunks:
        add_vertex_run(runs, c.times[0], c.ref.meta["vertices"], len(c.times), c.times[-1])
    return runs


def _describe_attributes(reader) -> list:
    """Attribute tracks: kind, bound, samples, values per sample, chunks and bytes."""
    rows = []
    for path in reader.attributes:
        info, chunks = reader.attribute_info(path), reader.attribute_chunks(path)
        values = sum(c.ref.meta["vertices"] * c.ref.meta["count"] for c in chunks)
        nbytes = sum(c.ref.end - c.ref.offset for c in chunks)
        runs = _runs(chunks)   # values per sample over time ("vertices": the count)
        rows.append({"path": path, "kind": info["kind"], "type": info["type"], "bound": info["bound"],
                     "frames": sum(len(c.times) for c in chunks), "chunks": len(chunks), "bytes": nbytes,
                     "values": chunks[-1].ref.meta["vertices"] if chunks else 0,   # the last sample's
                     "value_runs": runs,
                     "bits_per_value_frame": 8 * nbytes / values if values else 0.0,
                     **({"length_bound": info["length_bound"]} if "length_bound" in info else {})})
    return rows


def verify_file(path: str) -> dict:
    bad, ok = [], 0
    with pipeline.open(path) as reader:
        for name in ([r.meta.get("name") for r in reader.tree_layers] if reader.keep_layers is not None else [None]):
            try:
                reader.static_layer_bytes() if name is None else reader.tree_layer_bytes(name)
            except FormatError as exc:
                bad.append(str(exc))
        bad += reader.stored_forest_problems()
        chunks = [(reader.decode, e) for tid in range(len(reader.tracks)) for e in reader.chunks(tid, checked=False)]
        chunks += [(reader.decode_attribute, e) for a in reader.attributes
                   for e in reader.attribute_chunks(a, checked=False)]
        for decode, entry in chunks:
            try:
                decode(entry)
                ok += 1
            except (CorruptChunkError, FormatError) as exc:
                bad.append(str(exc))
        declared = sum(t["frames"] if "frames" in t else t["samples"] for t in reader.header["tracks"])
        present = sum(reader.times(t).size for t in range(len(reader.tracks))) + \
            sum(reader.attribute_times(p).size for p in reader.attributes)
        complete = reader.complete and declared == present
        return {"path": path, "chunks_ok": ok, "bad": bad + reader.damage, "complete": complete,
                "frames_declared": declared, "frames_present": int(present)}


def _source_readers(reader, source: str) -> list:
    """(name prefix, UsdMeshReader) of what the file was made from: the composed stage, or for a
    keep-layers file each layer alone, its tracks named LAYER:PATH."""
    from stages.read import UsdMeshReader
    if reader.keep_layers is None:
        return [("", UsdMeshReader(source))]
    from pipeline.layerencode import layer_reader
    from pipeline.layerset import composed_types, source_layers
    from stages.read import open_stage
    types = composed_types(open_stage(source))
    return [(f"{s.name}:", layer_reader(source, s, types)) for s in source_layers(source)]


def verify_against_source(path: str, source: str) -> dict:
    """Decode every frame and compare with the source stage: the error bound of each track."""
    from stages.xforms import animated_ops
    out = {"tracks": [], "violations": [], "attributes": []}
    with pipeline.open(path) as reader:
        for prefix, src in _source_readers(reader, source):
            _verify_points(reader, src, prefix, out)
            out["attributes"] += _verify_attributes(reader, src, out["violations"], prefix)
            if not prefix:
                out["attributes"] += _verify_xforms(reader, src, out["violations"])
            else:   # --keep-layers files keep transforms in their layers, as authored
                _verify_stored_ops(reader, reader.tree_layer_bytes(prefix[:-1]), animated_ops(src.stage),
                                   out["violations"])
        checked = {t["path"] for t in out["tracks"]} | {a["path"] for a in out["attributes"]}
        for name in reader.tracks + reader.attributes:   # what the source cannot vouch for is not fine
            if name not in checked:
                out["violations"].append(f"{name}: in {path}, not in the source (not checked)")
    return out


def _stored_value(layer, attr, time):
    """A stored sample as the stage reads it (a value block: None)."""
    from pxr import Sdf
    value = layer.QueryTimeSample(attr.GetPath(), time)
    return None if isinstance(value, Sdf.ValueBlock) else value


def _verify_stored_ops(reader, layer_bytes: bytes, ops: list, violations: list) -> None:
    """Each animated xform op attribute of ``ops`` has its source samples in the stored layer."""
    import tempfile

    from pipeline.usdio import open_static_layer
    if not ops:
        return
    with tempfile.TemporaryDirectory(prefix="animz-") as tmp:
        layer = open_static_layer(layer_bytes, tmp)
        for attr in ops:
            times = list(attr.GetTimeSamples())
            if list(layer.ListTimeSamplesForPath(attr.GetPath())) != times or \
                    any(_stored_value(layer, attr, t) != attr.Get(t) for t in times):
                violations.append(f"{attr.GetPath()}: an animated xform op in the source, neither in an xform "
                                  f"group of {reader.path} nor in its stored layer as authored")
        del layer


def _verify_xforms(reader, src, violations: list) -> list:
    """Every animated xform op of the source against its group in the file, in the group's
    measure (translations Euclidean, orientations by angle, the rest per component)."""
    from pipeline.attrchunk import error_in_own_terms
    from stages.read import sample_times
    from stages.xforms import animated_ops, ops_frame

    groups = [info for info in map(reader.attribute_info, reader.attributes) if "members" in info]
    held = {m for g in groups for m in g["members"]}
    # small groups: their samples stay in the stored layer, exact
    _verify_stored_ops(reader, reader.static_layer_bytes(),
                       [a for a in animated_ops(src.stage) if str(a.GetPath()) not in held], violations)
    rows = []
    for info in groups:
        name, (key, limit) = info["path"], _limit(info["bound"])
        missing = [m for m in info["members"] if not src.stage.GetAttributeAtPath(m)]
        if missing:
            violations.append(f"{missing[0]}: in {reader.path}, not in the source")
            continue
        times = [float(t) for t in reader.attribute_times(name)]
        for m in info["members"]:
            if list(sample_times(src.stage.GetAttributeAtPath(m))[0]) != times:
                violations.append(f"{m}: sample times differ from the source's")
        worst = 0.0
        for time, got in reader.attribute_frames(name):
            values = ops_frame(src.stage, info["type"], info["members"], time)
            worst = max(worst, error_in_own_terms(info["measure"], values, got))
        rows.append({"path": name, "kind": "xform", "bound": info["bound"], "max_error": worst})
        if worst > limit:
            violations.append(f"{name} ({info['op']}, {len(info['members'])} prims): max error {worst:g} > bound "
                              f"{key} {limit:g}")
    return rows


def _limit(bound: dict) -> tuple:
    """(key, largest error allowed) of a stored bound ({"lossless": true}: 0)."""
    key, limit = next(iter(bound.items()))
    return key, 0.0 if key == "lossless" else float(limit)


def _length_error(original, decoded) -> float:
    from stages.normal_length import length_error
    if original.shape != decoded.shape:
        return float("inf")
    return length_error(original, decoded)


def _verify_points(reader, src, prefix: str, out: dict) -> None:
    import numpy as np

    from pipeline.encoder import EncodeOptions, spans

    path, mode = reader.path, reader.header["mode"]
    for info in src.tracks:
        name = prefix + info.path
        if name not in reader.tracks:
            out["violations"].append(f"{name}: missing from {path}")
            continue
        worst, tolerance = 0.0, mode.get("tolerance")
        times = set(float(t) for t in reader.times(name))
        extra = set(times)
        for frame in src.frames(info.path):
            extra.discard(frame.time)
            if tolerance is None and "relative_tolerance" in mode and spans(frame.points):  # as the encoder
                tolerance = EncodeOptions(relative_tolerance=mode["relative_tolerance"]).tolerance_for(frame.points)
            if frame.time not in times:
                out["violations"].append(f"{name}: frame {frame.time:g} missing")
                continue
            dec = reader.frame(frame.time, name)
            if mode.get("lossless"):
                if dec.tobytes() != frame.points.tobytes():
                    out["violations"].append(f"{name}: frame {frame.time:g} not bit exact")
                continue
            if dec.shape != frame.points.shape:
                out["violations"].append(f"{name}: frame {frame.time:g} has {len(dec)} points, the source "
                                         f"{len(frame.points)}")
            elif dec.size:   # a frame of no points (a fluid before it appears) has no error
                worst = max(worst, float(np.linalg.norm(dec.astype(np.float64) - frame.points, axis=1).max()))
        if extra:
            out["violations"].append(f"{name}: frame {min(extra):g} in {path}, not in the source "
                                     f"({len(extra)} such frames)")
        if tolerance is None and "relative_tolerance" in mode:  # no frame with extent: kept exactly
            out["tracks"].append({"path": name, "max_error": worst, "tolerance": None, "exact": True})
            if worst > 0:
                out["violations"].append(f"{name}: max error {worst:g}, not kept exactly (no frame has extent)")
            continue
        if mode.get("interpolate"):   # the paper's scheme has no bound: its tolerance only quantises the keys
            out["tracks"].append({"path": name, "max_error": worst, "tolerance": None, "unbounded": True})
            continue
        out["tracks"].append({"path": name, "max_error": worst, "tolerance": tolerance})
        if tolerance is not None and worst > tolerance:
            out["violations"].append(f"{name}: max error {worst:g} > tolerance {tolerance:g}")


def _verify_attributes(reader, src, violations: list, prefix: str = "") -> list:
    """Every attribute track of the source against the file, in its kind's own terms."""
    from pipeline.attrchunk import error_in_own_terms
    from stages.attributes import AttributeReader, discover

    rows = []
    source = AttributeReader(src.stage, src.path)
    for track in discover(src.stage, [t.path for t in src.tracks]):
        name = prefix + track.path
        if name not in reader.attributes:
            violations.append(f"{name}: time-sampled in the source, missing from {reader.path}")
            continue
        info = reader.attribute_info(name)
        key, limit = _limit(info["bound"])
        if tuple(info.get("blocked", ())) != tuple(track.blocked):
            violations.append(f"{name}: value blocks at {list(track.blocked)} in the source, "
                              f"{info.get('blocked', [])} in {reader.path}")
        decoded = reader.attribute_frames(name)  # both in time order: one chunk in memory
        worst = worst_length = 0.0
        lengths = "length_bound" in info   # format 1.2: normals' lengths have a bound of their own
        for time, values, _ in source.frames(track):
            got_time, got = next(decoded, (None, None))
            if got_time != time:
                violations.append(f"{name}: sample {time:g} missing")
                break
            worst = max(worst, error_in_own_terms(info["kind"], values, got))
            if lengths:
                worst_length = max(worst_length, _length_error(values, got))
        else:
            extra = next(decoded, None)
            if extra is not None:
                violations.append(f"{name}: sample {extra[0]:g} in {reader.path}, not in the source")
        row = {"path": name, "kind": info["kind"], "bound": info["bound"], "max_error": worst}
        rows.append(row)
        if worst > limit:
            violations.append(f"{name}: max error {worst:g} > bound {key} {limit:g}")
        if lengths:
            _, length_limit = _limit(info["length_bound"])
            row.update(length_bound=info["length_bound"], max_length_error=worst_length)
            if worst_length > length_limit:
                violations.append(f"{name}: max length error {worst_length:g} > length bound {length_limit:g}")
    return rows
