"""USD side of the container: the stage without its animated points, and the decoded stage.

The stored stage is a flattened copy of the composed stage (same prim paths, attributes,
metadata, relationships and time samples) in which the animated ``points`` carry no samples.
Composition arcs are baked, so the copy opens in any USD tool without the original assets.
"""
from __future__ import annotations

import os
import tempfile

import numpy as np

from pipeline.atomic import atomic_output
from stages.errors import FormatError

_STAGE_KEYS = ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode", "upAxis",
               "metersPerUnit", "kilogramsPerUnit", "defaultPrim", "documentation",
               "customLayerData")
_PRIM_SKIP = {"specifier", "typeName", "references", "payload", "inheritPaths", "specializes",
              "variantSets", "variantSetNames", "variantSelection", "clips", "clipSets",
              "instanceable", "primOrder", "propertyOrder"}
_ATTR_SKIP = {"typeName", "variability", "custom", "default", "timeSamples", "connectionPaths"}


def _copy_metadata(src_items, spec, skip):
    for key, value in src_items.items():
        if key in skip:
            continue
        try:
            spec.SetInfo(key, value)
        except Exception:  # metadata USD refuses on a flattened spec is dropped, not fatal
            pass


TOPOLOGY_ATTRS = ("faceVertexCounts", "faceVertexIndices")


def strip_animated_points(stage, track_paths, attribute_paths=frozenset()) -> tuple:
    """The composed stage as usdc bytes, with the time samples of the tracks' points and of the
    attribute tracks (``"/Prim.attr"`` paths) removed, and the tracks whose static topology was
    left out too (the topology records hold it)."""
    from pxr import Sdf, Usd

    out = Sdf.Layer.CreateAnonymous("animz-static.usdc")
    for key in _STAGE_KEYS:
        if stage.HasAuthoredMetadata(key):
            out.pseudoRoot.SetInfo(key, stage.GetMetadata(key))
    points = {Sdf.Path(p).AppendProperty("points") for p in track_paths}
    animated = points | {Sdf.Path(p) for p in attribute_paths}
    shared = []  # tracks whose static topology lives in the topology records only
    for p in track_paths:
        prim = stage.GetPrimAtPath(p)
        attrs = [prim.GetAttribute(n) for n in TOPOLOGY_ATTRS]
        if all(a and a.GetNumTimeSamples() == 0 for a in attrs):
            shared.append(p)
    dropped = {Sdf.Path(p).AppendProperty(n) for p in shared for n in TOPOLOGY_ATTRS}
    predicate = Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)
    for prim in stage.Traverse(predicate):
        spec = Sdf.CreatePrimInLayer(out, prim.GetPath())
        spec.specifier = prim.GetSpecifier()
        spec.typeName = prim.GetTypeName()
        _copy_metadata(prim.GetAllAuthoredMetadata(), spec, _PRIM_SKIP)
        for attr in prim.GetAuthoredAttributes():
            _copy_attribute(out, spec, attr, attr.GetPath() in animated, attr.GetPath() in dropped)
        for rel in prim.GetAuthoredRelationships():
            rspec = Sdf.RelationshipSpec(spec, rel.GetName(), rel.IsCustom())
            rspec.targetPathList.explicitItems = rel.GetTargets()
    for path in points:
        if not out.GetAttributeAtPath(path):
            Sdf.AttributeSpec(out.GetPrimAtPath(path.GetPrimPath()), "points",
                              Sdf.ValueTypeNames.Point3fArray)
    with tempfile.TemporaryDirectory(prefix="animz-") as tmp:
        path = os.path.join(tmp, "static.usdc")
        out.Export(path)
        with open(path, "rb") as fh:
            return fh.read(), shared


def _copy_attribute(layer, prim_spec, attr, drop_samples: bool, drop_value: bool = False):
    from pxr import Sdf, Usd

    aspec = Sdf.AttributeSpec(prim_spec, attr.GetName(), attr.GetTypeName(),
                              attr.GetVariability(), attr.IsCustom())
    _copy_metadata(attr.GetAllAuthoredMetadata(), aspec, _ATTR_SKIP)
    default = attr.Get(Usd.TimeCode.Default())
    if default is not None and attr.HasAuthoredValue() and not drop_value:
        aspec.default = default
    if not drop_samples:
        for t in attr.GetTimeSamples():
            layer.SetTimeSample(aspec.path, t, attr.Get(t))
    connections = attr.GetConnections()
    if connections:
        aspec.connectionPathList.explicitItems = connections


def open_static_layer(data: bytes, workdir: str):
    """Open stored usdc bytes as an Sdf layer (USD reads crate files from disk)."""
    from pxr import Sdf, Tf

    path = os.path.join(workdir, "static.usdc")
    with open(path, "wb") as fh:
        fh.write(data)
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException:
        layer = None
    if layer is None:
        raise FormatError("the stored USD layer cannot be opened")
    return layer


def write_decoded_stage(reader, out_path: str, start=None, stop=None, progress=None) -> int:
    """Write the decoded stage to ``out_path`` (format from its suffix); returns frames written.

    Crate outputs (.usdc, .usd) are written in place and saved every ``SAVE_EVERY`` bytes of
    samples: saved crate values live in the file, not in memory, so memory stays bounded by
    a chunk or two whatever the shot's length. Text (.usda) layers are held whole, then exported."""
    from pxr import Sdf, Tf, Vt

    written = 0
    crate = os.path.splitext(out_path)[1].lower() in (".usdc", ".usd")
    with tempfile.TemporaryDirectory(prefix="animz-") as tmp, atomic_output(out_path) as tmp_out:
        static = open_static_layer(reader.static_layer_bytes(), tmp)
        try:
            out = Sdf.Layer.CreateNew(tmp_out) if crate else \
                Sdf.Layer.CreateAnonymous("decoded" + os.path.splitext(out_path)[1])
        except Tf.ErrorException:
            out = None
        if out is None:
            raise OSError(f"USD could not write {out_path}")
        out.TransferContent(static)
        saver = _Saver(out if crate else None)
        for track in reader.shared_topology_tracks():
            topology = reader.topology(reader.times(track)[0], track=track)
            for name, values in zip(TOPOLOGY_ATTRS, (topology.face_counts, topology.face_indices)):
                spec = out.GetAttributeAtPath(Sdf.Path(track).AppendProperty(name))
                if spec is None:
                    spec = Sdf.AttributeSpec(out.GetPrimAtPath(track), name, Sdf.ValueTypeNames.IntArray)
                spec.default = Vt.IntArray.FromNumpy(np.ascontiguousarray(values, np.int32))
        for track in reader.tracks:
            attr_path = Sdf.Path(track).AppendProperty("points")
            for time, points in reader.frames(start, stop, track=track):
                out.SetTimeSample(attr_path, time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points)))
                saver.wrote(points.nbytes)
                written += 1
                if progress:
                    progress(1)
        for path in reader.attributes:
            _write_attribute_samples(out, reader, path, start, stop, saver)
        if not (out.Save() if crate else out.Export(tmp_out)):
            raise OSError(f"USD could not write {out_path}")
        del out  # release the layer before the rename (and the registry's hold on its name)
    return written


SAVE_EVERY = 32 << 20


class _Saver:
    """Saves a crate layer after every ``SAVE_EVERY`` bytes of samples set (None: never)."""

    def __init__(self, layer):
        self.layer, self.pending = layer, 0

    def wrote(self, nbytes: int) -> None:
        self.pending += nbytes
        if self.layer is not None and self.pending >= SAVE_EVERY:
            if not self.layer.Save():
                raise OSError(f"USD could not write {self.layer.realPath}")
            self.pending = 0


def _write_attribute_samples(layer, reader, path: str, start, stop, saver) -> None:
    """An attribute track's decoded samples, as its own value type (the layer kept its spec)."""
    from pxr import Sdf
    info = reader.attribute_info(path)
    attr_path = Sdf.Path(path)
    spec = layer.GetAttributeAtPath(attr_path)
    if spec is None:
        prim = layer.GetPrimAtPath(attr_path.GetPrimPath()) or Sdf.CreatePrimInLayer(layer, attr_path.GetPrimPath())
        spec = Sdf.AttributeSpec(prim, attr_path.name, Sdf.ValueTypeNames.Find(info["type"]))
    array_type = spec.typeName.type.pythonClass
    for time, values in reader.attribute_frames(path, start, stop):
        value = Sdf.ValueBlock() if values is None else array_type.FromNumpy(np.ascontiguousarray(values))
        layer.SetTimeSample(attr_path, time, value)
        saver.wrote(0 if values is None else values.nbytes)
