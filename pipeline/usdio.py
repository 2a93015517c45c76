"""USD side of the container: the stored stage without its compressed samples, and the
decoded stage.

The stored stage is the composed stage as ``Usd.Stage.Flatten`` writes it (every prim of
every specifier, every metadata field, value blocks, asset paths anchored), instances baked
so every track keeps its path, and the compressed attributes left with their default and
their value blocks only. Composition arcs are baked, so the copy opens in any USD tool
without the original assets.
"""
from __future__ import annotations

import os
import re
import tempfile
import warnings

import numpy as np

from pipeline.atomic import atomic_output
from pipeline.decoder import time_span
from stages.errors import ConfigError, FormatError, FrameNotFoundError
from stages.read import blocked_times

TOPOLOGY_ATTRS = ("faceVertexCounts", "faceVertexIndices")
PROTOTYPE_PREFIX = "Flattened_Prototype_"  # root prims Usd.Stage.Flatten makes for instance prototypes


def shared_topology_tracks(stage, track_paths) -> list:
    """Tracks whose topology is not time-sampled: the topology records hold it, the layer not."""
    shared = []
    for p in track_paths:
        prim = stage.GetPrimAtPath(p)
        attrs = [prim.GetAttribute(n) for n in TOPOLOGY_ATTRS]
        if all(a and a.GetNumTimeSamples() == 0 for a in attrs):
            shared.append(p)
    return shared


def stripped_layer(stage, attr_paths: set, shared_topology_tracks=(), blocked: dict | None = None):
    """The composed stage flattened as ``Usd.Stage.Flatten`` does (every specifier, type and
    metadata field kept, asset paths anchored to absolute paths, composition and value clips
    baked), with instances baked too (every instance proxy a prim of its own, so tracks keep
    their paths), as an anonymous Sdf layer (``exported_bytes`` gives its usdc bytes). The
    attributes of ``attr_paths`` (whose samples are stored elsewhere) keep only their default
    and their value blocks (``blocked``: path -> blocked times, read from the stage when
    absent); the topology of ``shared_topology_tracks`` is left out (the topology records
    hold it)."""
    from pxr import Sdf

    attr_paths = sorted(attr_paths)
    if blocked is None:
        blocked = {p: blocked_times(stage.GetAttributeAtPath(p)) for p in attr_paths}
    flat = _flatten_without(stage, attr_paths)
    _bake_instances(flat, [Sdf.Path(p) for p in attr_paths])
    _add_inactive_prims(flat, stage)
    for p in attr_paths:
        _keep_default_and_blocks(flat, stage.GetAttributeAtPath(p), blocked.get(p, ()))
    for track in shared_topology_tracks:
        for name in TOPOLOGY_ATTRS:
            spec = flat.GetAttributeAtPath(Sdf.Path(track).AppendProperty(name))
            if spec is not None:
                spec.ClearDefaultValue()
    return flat


def exported_bytes(layer, file_name: str, what: str | None = None) -> bytes:
    """The bytes of ``layer`` exported as ``file_name`` (its format from the suffix) in a
    temporary folder; ``what``: what the OSError names when USD cannot write it (None: that
    temporary file, as for the static layer an encode exports, whose folder may be the full one)."""
    with tempfile.TemporaryDirectory(prefix="animz-") as tmp:
        path = os.path.join(tmp, file_name)
        usd_write(lambda: layer.Export(path), what or path)
        with open(path, "rb") as fh:
            return fh.read()


def _flatten_without(stage, attr_paths):
    """``stage.Flatten()`` of a view of the stage in which the listed attributes are blocked by
    a session layer, so their samples are never copied (memory: not the whole shot's arrays).
    Attributes under instances cannot be blocked that way; they are stripped afterwards."""
    from pxr import Sdf, Usd

    session = Sdf.Layer.CreateAnonymous("animz-mask.usda")
    view = Usd.Stage.Open(stage.GetRootLayer(), session, stage.GetPathResolverContext(), Usd.Stage.LoadAll)
    for p in attr_paths:
        attr = view.GetAttributeAtPath(p)
        if not attr or attr.GetPrim().IsInstanceProxy() or attr.GetPrim().IsInPrototype():
            continue
        prim_spec = Sdf.CreatePrimInLayer(session, attr.GetPrim().GetPath())
        spec = Sdf.AttributeSpec(prim_spec, attr.GetName(), attr.GetTypeName(), attr.GetVariability())
        spec.default = Sdf.ValueBlock()
    return view.Flatten(addSourceFileComment=False)


def _bake_instances(layer, stripped=()):
    """Replace every instance's reference to a flattened prototype by a copy of it, without
    the samples of the ``stripped`` attributes (Sdf paths: stored elsewhere), so that a crowd
    of instances never holds more than one prototype's samples at a time."""
    from pxr import Sdf

    prototypes = {str(p.path) for p in layer.rootPrims if p.name.startswith(PROTOTYPE_PREFIX)}
    if not prototypes:
        return
    stack = [p for p in layer.rootPrims if str(p.path) not in prototypes]
    while stack:
        spec = stack.pop()
        refs = [r for r in spec.referenceList.GetAddedOrExplicitItems()
                if not r.assetPath and str(r.primPath) in prototypes]
        if refs:
            # Through a scratch copy of the whole prototype at the instance's path, so that
            # targets and connections inside the prototype point inside the instance.
            scratch = Sdf.Layer.CreateAnonymous("animz-instance.usda")
            if spec.path.GetParentPath() != Sdf.Path.absoluteRootPath:
                Sdf.CreatePrimInLayer(scratch, spec.path.GetParentPath())
            Sdf.CopySpec(layer, refs[0].primPath, scratch, spec.path)
            _erase_samples(scratch, [p for p in stripped if p.HasPrefix(spec.path)])  # one prototype copy at a time
            for child in scratch.GetPrimAtPath(spec.path).nameChildren:
                Sdf.CopySpec(scratch, child.path, layer, child.path)
            spec.referenceList.ClearEdits()
            spec.ClearInfo("instanceable")
        stack.extend(spec.nameChildren)
    edit = Sdf.BatchNamespaceEdit()
    for path in sorted(prototypes):
        edit.Add(Sdf.Path(path), Sdf.Path.emptyPath)
    layer.Apply(edit)


def _add_inactive_prims(layer, stage):
    """Flatten drops inactive prims; put them back (``active = false``, no children, as USD
    composes them) at their place among their siblings."""
    from pxr import Sdf, Usd

    from pipeline.usdcopy import copy_prim

    inactive = [p for p in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate))
                if not p.IsActive() and not layer.GetPrimAtPath(p.GetPath())]
    for prim in inactive:
        copy_prim(layer, prim)
    for parent in sorted({p.GetParent().GetPath() for p in inactive}):
        _order_children(layer, parent, [c.GetName() for c in stage.GetPrimAtPath(parent).GetAllChildren()])


def _order_children(layer, parent, names):
    """Give the children of ``parent`` the order of ``names`` (a spec moved away and back goes
    last: Sdf has no insert-at for an existing child)."""
    from pxr import Sdf

    spec = layer.GetPrimAtPath(parent) or layer.pseudoRoot
    present = [c.name for c in spec.nameChildren]
    wanted = [n for n in names if n in present]
    if present == wanted:
        return
    for name in wanted:
        path = parent.AppendChild(name)
        parking = parent.AppendChild(f"__animz_parking_{name}")
        for src, dst in ((path, parking), (parking, path)):
            edit = Sdf.BatchNamespaceEdit()
            edit.Add(src, dst)
            if not layer.Apply(edit):
                raise RuntimeError(f"cannot reorder {path} in the stored layer")


def _erase_samples(layer, paths):
    for path in paths:
        for t in layer.ListTimeSamplesForPath(path):
            layer.EraseTimeSample(path, t)


def _attribute_spec(layer, path, type_name, variability):
    """The spec of attribute ``path`` (an Sdf path) in ``layer``; made, with its prim (an
    ``over`` where the layer has none), when the layer has none."""
    from pxr import Sdf

    spec = layer.GetAttributeAtPath(path)
    if spec is None:
        spec = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, path.GetPrimPath()), path.name, type_name, variability)
    return spec


def _keep_default_and_blocks(layer, attr, blocked):
    """On the flattened attribute of ``attr``: its own default (or default block) and the
    blocked samples; every other sample is stored elsewhere."""
    from pxr import Sdf

    from pipeline.usdcopy import set_default

    spec = _attribute_spec(layer, attr.GetPath(), attr.GetTypeName(), attr.GetVariability())
    spec.ClearDefaultValue()
    _erase_samples(layer, [spec.path])
    set_default(spec, attr)
    for t in blocked:
        layer.SetTimeSample(spec.path, t, Sdf.ValueBlock())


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
    """Write the decoded stage to ``out_path`` (format from its suffix; ``.usdz`` writes a
    package with the files the source used, packaged or loose: ``packaging.write_package``,
    a ``MissingAssetWarning`` for each it lacks); returns frames written. With
    ``start``/``stop`` every time-sampled attribute is cut to the frames in the slice.

    Crate outputs (.usdc, .usd) are written in place and saved every ``SAVE_EVERY`` bytes of
    samples: saved crate values live in the file, not in memory, so memory stays bounded by
    a chunk or two whatever the shot's length. Text (.usda) layers and packages are held
    whole, then exported. A ``--keep-layers`` file (format 1.2) writes its tree of layers
    (``pipeline.layertree``), and cannot be sliced."""
    from pxr import Sdf, Vt

    if getattr(reader, "keep_layers", None) is not None:
        from pipeline.layertree import write_layer_tree
        if start is not None or stop is not None:
            raise ConfigError(f"{reader.path}: a --keep-layers file holds each layer's samples in that layer's "
                              f"own time; it is decoded whole")
        return write_layer_tree(reader, out_path, progress)
    written = 0
    package = out_path.lower().endswith(".usdz")
    crate = not package and os.path.splitext(out_path)[1].lower() in (".usdc", ".usd")
    with tempfile.TemporaryDirectory(prefix="animz-") as tmp, atomic_output(out_path, make_folder=True) as tmp_out:
        static = open_static_layer(reader.static_layer_bytes(), tmp)
        out = usd_write(lambda: Sdf.Layer.CreateNew(tmp_out) if crate else
                        Sdf.Layer.CreateAnonymous("decoded" + (".usdc" if package else os.path.splitext(out_path)[1])),
                        tmp_out)
        out.TransferContent(static)
        sliced = start is not None or stop is not None
        groups = [p for p in reader.attributes if "members" in reader.attribute_info(p)]
        if sliced:
            # xform groups written whole, then cut like the stored layer's ops: the slice's
            # edges get the values USD gives there (held after a group's last sample)
            for path in groups:
                write_xform_samples(out, reader, path)
            stored = {Sdf.Path(t).AppendProperty("points") for t in reader.tracks}
            others = [a for a in reader.attributes if a not in groups]
            window = frame_window(reader, start, stop)
            slice_time_samples(out, *window, stored | {Sdf.Path(a) for a in others})
        saver = _Saver(out if crate else None)
        for track in reader.shared_topology_tracks():
            times = reader.times(track)
            if not times.size:
                continue  # an incomplete file, cut before the track's first chunk: no frame, no topology
            topology = reader.topology(times[0], track=track)
            for name, values in zip(TOPOLOGY_ATTRS, (topology.face_counts, topology.face_indices)):
                spec = _attribute_spec(out, Sdf.Path(track).AppendProperty(name), Sdf.ValueTypeNames.IntArray,
                                       Sdf.VariabilityVarying)
                spec.default = Vt.IntArray.FromNumpy(np.ascontiguousarray(values, np.int32))
        for track in reader.tracks:  # frames at their times; the layer keeps the blocked samples
            attr_path = Sdf.Path(track).AppendProperty("points")
            for time, points in reader.frames(start, stop, track=track):
                out.SetTimeSample(attr_path, time, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points)))
                saver.wrote(points.nbytes)
                written += 1
                if progress:
                    progress(1)
        for path in reader.attributes:
            if not (sliced and path in groups):
                _write_attribute_samples(out, reader, path, start, stop, saver)
        if sliced:
            _write_slice_edges(out, reader, *window, saver)
        if package:
            from pipeline.packaging import MissingAssetWarning, write_package
            missing = write_package(out, tmp_out, reader.packaged_files(),
                                    os.path.splitext(os.path.basename(out_path))[0] + ".usdc")
            for path in missing:
                warnings.warn(f"{out_path}: {path} is not in the package (no such file); its asset path is left "
                              f"as it was", MissingAssetWarning)
        else:
            usd_write(lambda: out.Save() if crate else out.Export(tmp_out), tmp_out)
        del out  # release the layer before the rename (and the registry's hold on its name)
    reload_if_open(out_path)
    return written


def reload_if_open(path: str) -> None:
    """A layer of ``path`` that this process holds open (a stage opened before) is reloaded:
    the file was replaced by a rename USD did not see, and ``Usd.Stage.Open(path)`` would give
    the old contents from the layer registry."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(path)
    if layer is not None:
        layer.Reload(force=True)


SAVE_EVERY = 32 << 20


def usd_write(write, out_path: str):
    """``write()``'s result, a USD call that writes the file ``out_path`` (``Usd.Stage.CreateNew``,
    a layer's ``Save`` or ``Export``); its failure (False, or the error USD raises, as a text layer
    does) an OSError naming ``out_path``: one line, not an internal error. The temporary of an
    ``atomic_output`` is named as such: ``atomic.naming`` puts the output's name in its place."""
    from pxr import Tf

    from pipeline.usdwarnings import usd_warnings_dropped
    try:
        with usd_warnings_dropped():  # a crate of timecodes upgraded to the version they need
            result = write()
    except Tf.ErrorException as exc:
        raise OSError(f"USD could not write {out_path}{_why(exc)}") from None
    if result is False or result is None:
        raise OSError(f"USD could not write {out_path}")
    return result


def _why(exc) -> str:
    """The OS's reason in a Tf error's text ("... writing file: No space left on device'"), if any."""
    found = re.search(r"writing file: ([^'\n]+)'", str(exc))
    return f" ({found.group(1)})" if found else ""


class _Saver:
    """Saves a crate layer after every ``SAVE_EVERY`` bytes of samples set (None: never)."""

    def __init__(self, layer):
        self.layer, self.pending = layer, 0

    def wrote(self, nbytes: int) -> None:
        self.pending += nbytes
        if self.layer is not None and self.pending >= SAVE_EVERY:
            usd_write(self.layer.Save, self.layer.realPath)
            self.pending = 0


def attribute_paths(reader) -> list:
    """The attribute paths whose samples the file holds (xform groups: their members')."""
    return [m for path in reader.attributes for m in reader.attribute_info(path).get("members", [path])]


def write_xform_samples(layer, reader, path: str, start=None, stop=None, saver=None) -> None:
    """An xform group's decoded samples onto its members' specs (the layer kept them, with
    their defaults, metadata and value blocks)."""
    from pxr import Sdf

    from stages.xforms import member_values
    info = reader.attribute_info(path)
    members = [Sdf.Path(m) for m in info["members"]]
    for time, values in reader.attribute_frames(path, start, stop):
        for member, value in zip(members, member_values(info["type"], values, len(members))):
            layer.SetTimeSample(member, time, value)
        if saver:
            saver.wrote(values.nbytes)


def _write_attribute_samples(layer, reader, path: str, start, stop, saver) -> None:
    """An attribute track's decoded samples, as its own value type (the layer kept its spec
    and its value blocks)."""
    from pxr import Sdf
    info = reader.attribute_info(path)
    if "members" in info:
        return write_xform_samples(layer, reader, path, start, stop, saver)
    attr_path = Sdf.Path(path)
    spec = _attribute_spec(layer, attr_path, Sdf.ValueTypeNames.Find(info["type"]), Sdf.VariabilityVarying)
    array_type = spec.typeName.type.pythonClass
    for time, values in reader.attribute_frames(path, start, stop):
        layer.SetTimeSample(attr_path, time, array_type.FromNumpy(np.ascontiguousarray(values)))
        saver.wrote(values.nbytes)


def _write_slice_edges(layer, reader, first: float, last: float, saver) -> None:
    """A sample at each end of the slice [first, last] that a compressed track's samples cross
    (and do not hold), with the value USD gives there (interpolated, held, or a block), as
    ``slice_time_samples`` gives the stored layer's attributes: a track sampled around the
    slice but not inside it keeps its values."""
    from pxr import Sdf, Vt

    def points(track):
        def at(t):
            try:
                p = reader.frame(t, track)
            except FrameNotFoundError:   # at or after a value block: no value, as USD
                return None, 0
            return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(p)), p.nbytes
        return at

    def values(path, array_type):
        def at(t):
            v = reader.attribute_frame(t, path)
            return (None, 0) if v is None else (array_type.FromNumpy(np.ascontiguousarray(v)), v.nbytes)
        return at

    edges = [(Sdf.Path(track).AppendProperty("points"), reader.times(track), reader.blocked_times(track),
              points(track)) for track in reader.tracks]
    for path in reader.attributes:
        info = reader.attribute_info(path)
        if "members" not in info:   # xform groups: cut with the stored layer's ops
            array_type = Sdf.ValueTypeNames.Find(info["type"]).type.pythonClass
            edges.append((Sdf.Path(path), reader.attribute_times(path), info.get("blocked", ()),
                          values(path, array_type)))
    for attr_path, times, blocked, value_at in edges:
        authored = np.concatenate([times, np.asarray(blocked, np.float64)])
        if not authored.size:
            continue
        for bound in crossed_ends(authored, first, last):
            value, nbytes = value_at(bound)
            layer.SetTimeSample(attr_path, bound, Sdf.ValueBlock() if value is None else value)
            saver.wrote(nbytes)


def frame_window(reader, start=None, stop=None) -> tuple:
    """(first, last) authored frame time of any track (points or attribute) in ``start <= t < stop``."""
    lo, hi = time_span(start, stop)
    times = np.concatenate([reader.times(track) for track in reader.tracks]
                           + [reader.attribute_times(path) for path in reader.attributes] + [np.empty(0)])
    inside = times[(lo <= times) & (times < hi)]
    if not inside.size:
        raise FrameNotFoundError(f"{reader.path}: no frame in {start if start is not None else ''}:"
                                 f"{stop if stop is not None else ''}")
    return float(min(inside)), float(max(inside))


def slice_time_samples(layer, first: float, last: float, frames_elsewhere=frozenset()) -> None:
    """Keep the time samples in [first, last] of every attribute of ``layer``, and set the
    stage's start and end time codes to them. An attribute with samples outside gets a sample
    at the bound it crosses with the value USD gives there (interpolated or held), so the
    slice shows the same values as the whole stage over [first, last]; attributes whose
    frames are added afterwards (``frames_elsewhere``, Sdf paths) get no such sample."""
    from pxr import Sdf, Usd

    edits = []
    composed = Usd.Stage.Open(layer)
    for path in _sampled_attributes(layer):
        times = layer.ListTimeSamplesForPath(path)
        outside = [t for t in times if not first <= t <= last]
        if not outside:
            continue
        attr = composed.GetAttributeAtPath(path)
        edges = {}
        if path not in frames_elsewhere:
            for bound in crossed_ends(times, first, last):
                value = attr.Get(bound)
                edges[bound] = Sdf.ValueBlock() if value is None else value
        edits.append((path, outside, edges))
    del composed
    for path, outside, edges in edits:
        for t in outside:
            layer.EraseTimeSample(path, t)
        for t, value in edges.items():
            layer.SetTimeSample(path, t, value)
    layer.startTimeCode, layer.endTimeCode = first, last


def crossed_ends(times, first: float, last: float) -> list:
    """The ends of the slice [first, last] that samples at ``times`` cross without one there:
    each needs a sample with the value USD gives at it."""
    times = np.asarray(times, np.float64)
    return [bound for bound, crosses in ((first, times.min() < first), (last, times.max() > last))
            if crosses and not np.any(times == bound)]


def _sampled_attributes(layer) -> list:
    from pxr import Sdf

    found = []

    def visit(path):
        if path.IsPropertyPath() and layer.GetAttributeAtPath(path) is not None \
                and layer.GetNumTimeSamplesForPath(path):
            found.append(path)
    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return sorted(found)


def frame_stage_context(reader, track: str, own: bool = False) -> tuple:
    """([(ancestor path, type name)], {upAxis, metersPerUnit}) of ``track`` in the stored layer
    (of a keep-layers file: the track's own layer, its units else the root's), for writing one
    frame as a stage of its own (``own``: the prim itself last in the list)."""
    from pxr import Sdf

    with tempfile.TemporaryDirectory(prefix="animz-") as tmp:
        layer = open_static_layer(reader.static_layer_bytes(track), tmp)
        ancestors = []
        for path in Sdf.Path(reader.split(track)[1]).GetPrefixes()[:None if own else -1]:
            spec = layer.GetPrimAtPath(path)
            ancestors.append((str(path), spec.typeName if spec else ""))
        units = _units(layer)
        if reader.split(track)[0] is not None:   # a keep-layers track: what its layer leaves out, the stage's
            os.mkdir(os.path.join(tmp, "root"))   # a folder of its own: the layer above holds static.usdc
            units = {**_units(open_static_layer(reader.static_layer_bytes(), os.path.join(tmp, "root"))), **units}
    return ancestors, units


def _units(layer) -> dict:
    root = layer.pseudoRoot
    return {k: root.GetInfo(k) for k in ("upAxis", "metersPerUnit") if root.HasInfo(k)}
