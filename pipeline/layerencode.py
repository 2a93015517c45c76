"""``animz encode --keep-layers``: every layer of the stage stored as a record of its own (kind
7, under its name in the tree), its time-sampled arrays compressed in the layer's own time by
the same point and attribute track coders as a flattened file (``encoder.encode_tracks``)."""
from __future__ import annotations

import os

from pipeline.container import KIND_TREE_LAYER, ContainerWriter
from pipeline.layerset import composed_types, layer_view, shared_topology, source_layers, stored_layer
from stages.errors import InputError
from stages.read import UsdMeshReader, open_stage

POSITION_BOUND = "each track's own, as a flattened file: from its first frame in its layer's time"


def encode_layers_into(fh, src: str, options, summary, progress=None, workers: int = 1, scheduler=None) -> None:
    from pipeline.encoder import (OrderedSink, TrackIds, attribute_tracks, encode_tracks, file_header,
                                  keyframe_placer, point_entries)

    sources = source_layers(src)
    composed = open_stage(src)
    summary.source_bytes = sum(os.path.getsize(s.layer.realPath) for s in sources)
    types = composed_types(composed)
    views = []
    for source in sources:
        reader = UsdMeshReader(f"{src} (layer {source.name})", stage=layer_view(source, types))
        views.append((source, reader, attribute_tracks(reader, options)))
    if not any(r.tracks or a for _, r, a in views):
        raise InputError(f"{src}: no time-sampled geometry in any of its {len(views)} layers")
    points = [e for source, r, _ in views for e in point_entries(r, {"layer": source.name})]
    attrs = [{**a.header_entry(), "layer": source.name} for source, _, attributes in views for a in attributes]
    keyframes = keyframe_placer(options)
    header = file_header(options, keyframes, points + attrs,
                         {"keep_layers": {"root": sources[0].name, "position_bound": POSITION_BOUND}})
    writer = ContainerWriter(fh, header)
    by_real = {os.path.realpath(s.layer.realPath): s.name for s in sources}
    for source, reader, attributes in views:
        compressed = {f"{t.path}.points": t.blocked for t in reader.tracks}
        compressed.update({a.path: a.blocked for a in attributes})
        shared = shared_topology(source, reader.stage, [t.path for t in reader.tracks])
        start = writer.offset
        writer.append(KIND_TREE_LAYER, {"name": source.name, "format": "usdc", "topology_from_records": shared},
                      stored_layer(source, by_real, compressed, shared), {"name": source.name})
        summary.layer_bytes += writer.offset - start
    ids = TrackIds(0, len(points))
    with OrderedSink(writer, workers, scheduler) as sink:
        for source, reader, attributes in views:
            ids.prefix = f"{source.name}:"
            encode_tracks(sink, reader, attributes, options, summary, progress, keyframes, ids)
            ids.point += len(reader.tracks)
            ids.attribute += len(attributes)
    writer.finish()
