"""`animz info` and `animz verify`: what a container holds, and whether every chunk is sound."""
from __future__ import annotations

import os

import pipeline
from stages.errors import CorruptChunkError, FormatError


def describe(path: str) -> dict:
    with pipeline.open(path) as reader:
        tracks = []
        for tid, name in enumerate(reader.tracks):
            chunks = reader.chunks(tid)
            times = reader.times(tid)
            vertices = chunks[-1].ref.meta["vertices"] if chunks else 0
            nbytes = sum(c.ref.end - c.ref.offset for c in chunks)
            vf = sum(c.ref.meta["vertices"] * c.ref.meta["count"] for c in chunks)
            tracks.append({
                "path": name, "frames": int(times.size),
                "t0": float(times[0]) if times.size else 0.0,
                "t1": float(times[-1]) if times.size else 0.0,
                "vertices": vertices, "chunks": len(chunks), "bytes": nbytes,
                "bits_per_vertex_frame": 8 * nbytes / vf if vf else 0.0,
                "quantizer": chunks[0].ref.meta["quantizer"] if chunks else None,
            })
        header = reader.header
        return {"path": path, "bytes": os.path.getsize(path), "format_version": header["format_version"],
                "writer": header["writer"], "mode": header["mode"], "pipeline": header["pipeline"],
                "complete": reader.complete, "damage": reader.damage, "tracks": tracks}


def verify_file(path: str) -> dict:
    bad, ok = [], 0
    with pipeline.open(path) as reader:
        try:
            reader.static_layer_bytes()
        except FormatError as exc:
            bad.append(str(exc))
        for tid in range(len(reader.tracks)):
            for entry in reader.chunks(tid):
                try:
                    reader.decode(entry)
                    ok += 1
                except (CorruptChunkError, FormatError) as exc:
                    bad.append(str(exc))
        declared = sum(t["frames"] for t in reader.header["tracks"])
        present = sum(reader.times(t).size for t in range(len(reader.tracks)))
        complete = reader.complete and declared == present
        return {"path": path, "chunks_ok": ok, "bad": bad + reader.damage, "complete": complete,
                "frames_declared": declared, "frames_present": int(present)}
