"""``animz encode --keep-layers``: every layer of the stage stored as a record of its own (kind
7, under its name in the tree), its time-sampled arrays compressed in the layer's own time by
the same point and attribute track coders as a flattened file (``encoder.encode_tracks``)."""
from __future__ import annotations

import os

from pipeline.container import KIND_TREE_LAYER, ContainerWriter
from pipeline.layerset import composed_types, layer_view, shared_topology, source_layers, stored_layer
from pipeline.schema import validate
from stages.errors import InputError
from stages.read import UsdMeshReader, open_stage

POSITION_BOUND = "each track's own, as a flattened file: from its first frame in its layer's time"


def layer_reader(src: str, source, types) -> UsdMeshReader:
    """The tracks of layer ``source`` of ``src`` alone (``types``: the composed stage's prim types)."""
    return UsdMeshReader(f"{src} (layer {source.name})", stage=layer_view(source, types))


def encode_layers_into(fh, src: str, options, summary, progress=None, workers: int = 1, scheduler=None) -> None:
    """Header, one tree layer record per layer, then each layer's tracks. A layer's view is
    built twice (to list its tracks, then to code them), so one layer's copy is in memory at a
    time rather than all of them."""
    from pipeline.encoder import (OrderedSink, TrackIds, attribute_tracks, compressed_specs, encode_tracks,
                                  file_header, keyframe_placer, point_entries)

    sources = source_layers(src)
    summary.source_bytes = sum(os.path.getsize(s.layer.realPath) for s in sources)
    types = composed_types(open_stage(src))
    plans = []  # (source, point entries, attribute tracks, compressed spec paths, shared topology tracks)
    for source in sources:
        reader = layer_reader(src, source, types)
        attributes = attribute_tracks(reader, options, xforms=False)  # a layer's transforms stay in it
        plans.append((source, point_entries(reader, {"layer": source.name}), attributes,
                      compressed_specs(reader, attributes),
                      shared_topology(source, reader.stage, [t.path for t in reader.tracks])))
        del reader
    if not any(points or attributes for _, points, attributes, _, _ in plans):
        raise InputError(f"{src}: no time-sampled geometry in any of its {len(plans)} layers")
    points = [e for _, entries, _, _, _ in plans for e in entries]
    attrs = [{**a.header_entry(), "layer": source.name} for source, _, attributes, _, _ in plans for a in attributes]
    keyframes = keyframe_placer(options)
    header = file_header(options, keyframes, points + attrs,
                         {"keep_layers": {"root": sources[0].name, "position_bound": POSITION_BOUND}})
    writer = ContainerWriter(fh, header)
    by_real = {os.path.realpath(s.layer.realPath): s.name for s in sources}
    for source, _, _, compressed, shared in plans:
        start = writer.offset
        meta = {"name": source.name, "format": "usdc", "topology_from_records": shared}
        validate(meta, "tree-layer", f"{src}: layer {source.name}")
        writer.append(KIND_TREE_LAYER, meta, stored_layer(source, by_real, compressed, shared), {"name": source.name})
        summary.layer_bytes += writer.offset - start
    ids = TrackIds(0, len(points))
    with OrderedSink(writer, workers, scheduler) as sink:
        for source, entries, attributes, _, _ in plans:
            if not entries and not attributes:
                continue
            reader = layer_reader(src, source, types)
            if [t.path for t in reader.tracks] != [e["path"] for e in entries]:
                raise InputError(f"{src}: layer {source.name} changed while it was encoded")
            ids.prefix = f"{source.name}:"
            encode_tracks(sink, reader, attributes, options, summary, progress, keyframes, ids)
            ids.point += len(entries)
            ids.attribute += len(attributes)
    writer.finish()
