"""`animz info` and `animz verify`: what a container holds, and whether every chunk is sound."""
from __future__ import annotations

import os

import pipeline
from pipeline.container import KIND_ASSET, KIND_LAYER, KIND_TOPOLOGY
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
            runs = []
            for c in chunks:
                add_vertex_run(runs, c.times[0], c.ref.meta["vertices"], len(c.times), c.times[-1])
            topology_bytes = sum(r.end - r.offset for r in records
                                 if r.kind == KIND_TOPOLOGY and r.meta.get("track") == tid)
            nbytes = sum(c.ref.end - c.ref.offset for c in chunks) + topology_bytes
            vf = sum(c.ref.meta["vertices"] * c.ref.meta["count"] for c in chunks)
            tracks.append({
                "path": name, "frames": int(times.size),
                "t0": float(times[0]) if times.size else 0.0,
                "t1": float(times[-1]) if times.size else 0.0,
                "vertices": chunks[-1].ref.meta["vertices"] if chunks else 0,
                "vertex_runs": runs,
                "vertices_min": min((r["vertices"] for r in runs), default=0),
                "vertices_max": max((r["vertices"] for r in runs), default=0),
                "chunks": len(chunks), "bytes": nbytes, "topology_bytes": topology_bytes,
                "bits_per_vertex_frame": ratio(8 * nbytes, vf),
                "quantizer": find_codec(chunks[0].ref.meta, QUANTIZERS) if chunks else None,
            })
        header = reader.header
        return {"path": path, "bytes": os.path.getsize(path), "format_version": header["format_version"],
                "writer": header["writer"], "mode": header["mode"], "pipeline": header["pipeline"],
                "layer_bytes": sum(r.end - r.offset for r in records if r.kind == KIND_LAYER),
                "assets": [{"name": r.meta.get("name"), "bytes": r.meta.get("bytes")}
                           for r in records if r.kind == KIND_ASSET],
                "complete": reader.complete, "damage": reader.damage, "tracks": tracks,
                "attributes": _describe_attributes(reader)}


def _describe_attributes(reader) -> list:
    """Attribute tracks: kind, bound, samples, values per sample, chunks and bytes."""
    rows = []
    for path in reader.attributes:
        info, chunks = reader.attribute_info(path), reader.attribute_chunks(path)
        values = sum(c.ref.meta["vertices"] * c.ref.meta["count"] for c in chunks)
        nbytes = sum(c.ref.end - c.ref.offset for c in chunks)
        rows.append({"path": path, "kind": info["kind"], "type": info["type"], "bound": info["bound"],
                     "frames": sum(len(c.times) for c in chunks), "chunks": len(chunks), "bytes": nbytes,
                     "values": chunks[-1].ref.meta["vertices"] if chunks else 0,
                     "bits_per_value_frame": 8 * nbytes / values if values else 0.0})
    return rows


def verify_file(path: str) -> dict:
    bad, ok = [], 0
    with pipeline.open(path) as reader:
        try:
            reader.static_layer_bytes()
        except FormatError as exc:
            bad.append(str(exc))
        bad += reader.stored_forest_problems()
        chunks = [(reader.decode, e) for tid in range(len(reader.tracks)) for e in reader.chunks(tid)]
        chunks += [(reader.decode_attribute, e) for a in reader.attributes for e in reader.attribute_chunks(a)]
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


def verify_against_source(path: str, source: str) -> dict:
    """Decode every frame and compare with the source stage: the error bound of each track."""
    import numpy as np

    from stages.read import UsdMeshReader
    src = UsdMeshReader(source)
    out = {"tracks": [], "violations": []}
    with pipeline.open(path) as reader:
        mode = reader.header["mode"]
        for info in src.tracks:
            if info.path not in reader.tracks:
                out["violations"].append(f"{info.path}: missing from {path}")
                continue
            worst, tolerance = 0.0, mode.get("tolerance")
            times = set(float(t) for t in reader.times(info.path))
            for frame in src.frames(info.path):
                if tolerance is None and "relative_tolerance" in mode:
                    span = np.ptp(frame.points.astype(np.float64), axis=0)
                    tolerance = mode["relative_tolerance"] * float(np.linalg.norm(span))
                if frame.time not in times:
                    out["violations"].append(f"{info.path}: frame {frame.time:g} missing")
                    continue
                dec = reader.frame(frame.time, info.path)
                if mode.get("lossless"):
                    if dec.tobytes() != frame.points.tobytes():
                        out["violations"].append(f"{info.path}: frame {frame.time:g} not bit exact")
                    continue
                worst = max(worst, float(np.linalg.norm(dec.astype(np.float64) - frame.points, axis=1).max()))
            out["tracks"].append({"path": info.path, "max_error": worst, "tolerance": tolerance})
            if tolerance is not None and worst > tolerance and not mode.get("interpolate"):
                out["violations"].append(f"{info.path}: max error {worst:g} > tolerance {tolerance:g}")
        out["attributes"] = _verify_attributes(reader, src, out["violations"])
    return out


def _verify_attributes(reader, src, violations: list) -> list:
    """Every attribute track of the source against the file, in its kind's own terms."""
    from pipeline.attrchunk import error_in_own_terms
    from stages.attributes import AttributeReader, discover

    rows = []
    source = AttributeReader(src.stage, src.path)
    for track in discover(src.stage, [t.path for t in src.tracks]):
        if track.path not in reader.attributes:
            violations.append(f"{track.path}: time-sampled in the source, missing from {reader.path}")
            continue
        info = reader.attribute_info(track.path)
        key, limit = next(iter(info["bound"].items()))
        if tuple(info.get("blocked", ())) != tuple(track.blocked):
            violations.append(f"{track.path}: value blocks at {list(track.blocked)} in the source, "
                              f"{info.get('blocked', [])} in {reader.path}")
        decoded = reader.attribute_frames(track.path)  # both in time order: one chunk in memory
        worst = 0.0
        for time, values, _ in source.frames(track):
            got_time, got = next(decoded, (None, None))
            if got_time != time:
                violations.append(f"{track.path}: sample {time:g} missing")
                break
            worst = max(worst, error_in_own_terms(info["kind"], values, got))
        limit = 0.0 if key == "lossless" else float(limit)
        rows.append({"path": track.path, "kind": info["kind"], "bound": info["bound"], "max_error": worst})
        if worst > limit:
            violations.append(f"{track.path}: max error {worst:g} > bound {key} {limit:g}")
    return rows
