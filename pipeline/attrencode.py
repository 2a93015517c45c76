"""The encoder's loop over attribute tracks: one interval of one track in memory at a time,
cut at a value-count or neighbour-structure change and at ``max_interval`` frames, coded by
the same ordered sink (worker pool, stream order) as the point tracks. Value blocks are not
read here: the stored layer keeps them (``pipeline.usdio.stripped_layer``), the header lists
their times."""
from __future__ import annotations

import numpy as np

from pipeline import chunkmeta
from pipeline.attrchunk import encode_attribute_chunk
from pipeline.container import KIND_ATTRIBUTE, KIND_TOPOLOGY
from pipeline.schema import validate
from pipeline.topology import chunk_entry, forest_for, topology_record
from stages.attributes import AttributeReader
from stages.errors import ToleranceError


def encode_attribute_tracks(sink, reader, tracks, first_id: int, options, summary, keyframes, known: dict,
                            topologies: int, prefix: str = "") -> int:
    """Append every attribute track's topology and attribute records to ``sink``; returns the
    count of topology records written so far. ``known`` maps topology digests already written
    to their record ids (shared structures); ``prefix`` goes before summary names."""
    from pipeline.encoder import AttributeSummary
    source = AttributeReader(reader.stage, reader.path)
    for k, track in enumerate(tracks):
        tid = first_id + k
        ts = AttributeSummary(path=prefix + track.path, kind=track.kind, bound=track.bound.as_dict())
        summary.attributes.append(ts)
        state = {"digest": None, "vertices": None, "forest": None, "topology": None}
        pending, buffer = [], None   # (index, time) of the interval's frames; their values

        def flush():
            nonlocal pending, buffer
            if pending:
                job = _job(tid, track, state, pending, buffer[:len(pending)], options)
                pending, buffer = [], None  # the values live on in the job only
                sink.chunk(job, ts, KIND_ATTRIBUTE)

        for index, (time, values, structure) in enumerate(source.frames(track)):
            ts.frames += 1
            changed = values.shape[0] != state["vertices"] or structure.digest != state["digest"]
            if keyframes.starts_interval(len(pending), changed):
                flush()
            if changed:
                if structure.digest not in known:
                    sink.record(KIND_TOPOLOGY, *topology_record(tid, topologies, structure, options.topology_level,
                                                                windows=options.topology_windows), ts)
                    known[structure.digest] = topologies
                    topologies += 1
                state.update(digest=structure.digest, vertices=values.shape[0], topology=known[structure.digest],
                             forest=forest_for(structure, values.shape[0]))
            if buffer is None:  # one interval's values, filled in place (no stacking copy)
                buffer = np.empty((options.max_interval,) + values.shape, values.dtype)
            buffer[len(pending)] = values
            pending.append((index, time))
            ts.vertices = values.shape[0]
            ts.vertex_frames += values.shape[0]
            ts.raw_bytes += values.nbytes
            summary.raw_attribute_bytes += values.nbytes
        flush()
    return topologies


def _job(tid, track, state, pending, values, options) -> dict:
    kind, bound = track.coding()
    return {"values": values, "times": [float(t) for _, t in pending],
            "first": pending[0][0], "track": tid, "topology": state["topology"], "digest": state["digest"],
            "forest": state["forest"], "kind": kind, "bound": bound, "path": track.path,
            "level": options.level, "effort": options.coding_effort, "length": track.length_limit()}


def code_attribute_chunk(job: dict):
    """(meta, body, index entry, max error, 0.0) of one attribute chunk: a pure function."""
    times = job["times"]
    try:
        chunk_meta, body, error = encode_attribute_chunk(job["values"], job["forest"], job["kind"], job["bound"],
                                                         job["level"], job["effort"], job.get("length"))
    except ToleranceError as exc:
        last = job["first"] + len(times) - 1
        raise ToleranceError(f"{job['path']} frames {job['first']}..{last}: {exc}") from None
    meta = {"track": job["track"], "topology": job["topology"], "topology_digest": job["digest"],
            "first": job["first"], "times": times, **chunk_meta}
    validate(meta, "attribute", "attribute chunk metadata")
    meta = chunkmeta.compact(meta)
    return meta, body, chunk_entry(job["track"], job["first"], times), error, 0.0
