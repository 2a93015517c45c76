"""``--keep-layers``, the source side: the layers a stage is made of (root, sublayers,
references, payloads, variant arcs, value clips and their manifests), each with its name in
the decoded tree, a read-only view of it alone for the track readers, and its stored copy.

Names are relative to the root layer's folder ("refs/char.usdc"); a layer outside that folder
goes under ``_external/<8 hex digits of its folder>/<file name>``, and every arc to it is
rewritten relative to the layer that authors it, as is every absolute path to a stored layer.
Asset paths to other files (textures, colour configs) are anchored to absolute paths, as
``Usd.Stage.Flatten`` anchors them (such files are not stored). Anonymous and session layers
are not part of the structure and are not stored.
"""
from __future__ import annotations

import hashlib
import os
import posixpath
from dataclasses import dataclass

from pipeline.usdio import TOPOLOGY_ATTRS, exported_bytes
from pipeline.usdwarnings import EVERY_WARNING, usd_warnings_dropped
from stages.errors import InputError
from stages.read import USD_SUFFIXES

EXTERNAL = "_external"
ARC_FIELDS = ("references", "payload", "inheritPaths", "specializes", "variantSetNames", "variantSelection",
              "clips", "clipSets", "instanceable", "active")


@dataclass
class SourceLayer:
    name: str     # in the decoded tree, "/"-separated, relative to the root's folder
    layer: object  # Sdf.Layer


def source_layers(src: str) -> list:
    """The root layer first, then every other layer it depends on, by name."""
    from pxr import Sdf, Tf, UsdUtils

    if src.lower().endswith(".usdz"):
        raise InputError(f"{src}: --keep-layers reads loose layers; a .usdz package is stored flattened "
                         f"(encode without --keep-layers)")
    try:
        with usd_warnings_dropped(EVERY_WARNING):  # what does not resolve is reported below, in one line
            layers, _, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(src))
    except Tf.ErrorException as exc:
        raise InputError(f"{src}: the layer structure cannot be read ({str(exc).strip().splitlines()[-1][:200]})") \
            from None
    missing = sorted(p for p in unresolved if p.lower().endswith(USD_SUFFIXES))
    if missing:
        raise InputError(f"{src}: --keep-layers: layer {missing[0]} cannot be resolved"
                         + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    root = Sdf.Layer.FindOrOpen(src) if os.path.isfile(src) else None
    if root is None:
        raise InputError(f"{src}: no such file" if not os.path.exists(src) else f"{src}: not a USD layer")
    folder = os.path.dirname(os.path.realpath(root.realPath))
    found, names = [], {}
    for layer in [root] + [l for l in layers if l.realPath and l.realPath != root.realPath]:
        real = os.path.realpath(layer.realPath)
        if real in names or layer.anonymous:
            continue
        if "[" in layer.identifier:
            raise InputError(f"{src}: --keep-layers: layer {layer.identifier} lies inside a package")
        names[real] = tree_name(real, folder)
        if not names[real].lower().endswith((".usd", ".usda", ".usdc")):
            raise InputError(f"{src}: --keep-layers stores USD layers (.usd, .usda, .usdc); {layer.identifier} "
                             f"is of another format (encode without --keep-layers)")
        found.append(SourceLayer(names[real], layer))
    return [found[0]] + sorted(found[1:], key=lambda s: s.name)


def tree_name(real: str, folder: str | None) -> str:
    """The name of the file ``real`` in a decoded tree or package whose root layer is in
    ``folder`` (None: a folder no file is in)."""
    rel = os.path.relpath(real, folder) if folder is not None else os.pardir
    if rel == os.pardir or rel.startswith(os.pardir + os.sep) or os.path.isabs(rel):
        outside = hashlib.blake2b(os.path.dirname(real).encode(), digest_size=4).hexdigest()
        return f"{EXTERNAL}/{outside}/{os.path.basename(real)}"
    return rel.replace(os.sep, "/")


def composed_types(stage) -> dict:
    """(layer identifier, spec path) -> the composed type of the prim that spec opinions on: a
    layer's ``over`` gives no type of its own, the view of it alone needs one."""
    from pxr import Usd

    types = {}
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        if prim.GetTypeName():
            for spec in prim.GetPrimStack():
                types.setdefault((spec.layer.identifier, str(spec.path)), str(prim.GetTypeName()))
    return types


def layer_view(source: SourceLayer, types: dict):
    """A stage of ``source``'s layer alone: composition arcs, variant sets, clips, activation
    and instancing cleared, every prim a typed ``def`` (its composed type when the layer has
    none), so the track readers find every time-sampled array the layer authors, in its own
    time. Arrays inside variants stay in the stored layer as authored."""
    from pxr import Sdf, Usd

    view = Sdf.Layer.CreateAnonymous("animz-view.usda")
    view.TransferContent(source.layer)
    view.subLayerPaths.clear()
    stack = list(view.rootPrims)
    while stack:
        spec = stack.pop()
        for key in ARC_FIELDS:
            spec.ClearInfo(key)
        for name in list(spec.variantSets.keys()):
            del spec.variantSets[name]
        spec.specifier = Sdf.SpecifierDef
        composed = types.get((source.layer.identifier, str(spec.path)))
        if not spec.typeName and composed:
            spec.typeName = composed
        stack.extend(spec.nameChildren)
    return Usd.Stage.Open(view, Usd.Stage.LoadAll)


def stored_layer(source: SourceLayer, by_real: dict, compressed: dict, shared: list) -> bytes:
    """``source``'s layer as usdc bytes, arcs to the stored layers as the tree needs them, other
    asset paths anchored, and the samples of ``compressed`` (spec path -> blocked times) left
    out but for their value blocks; the topology of ``shared`` meshes is left to the topology
    records."""
    from pxr import Sdf, UsdUtils

    copy = Sdf.Layer.CreateAnonymous("animz-stored.usdc")
    copy.TransferContent(source.layer)
    with usd_warnings_dropped(EVERY_WARNING):  # the copy is anonymous: USD cannot list a relative template's folder from it
        UsdUtils.ModifyAssetPaths(copy, lambda path: _asset_path(source, path, by_real))
    for path, blocked in compressed.items():
        spec_path = Sdf.Path(path)
        for t in copy.ListTimeSamplesForPath(spec_path):
            if t not in blocked:
                copy.EraseTimeSample(spec_path, t)
    for track in shared:
        for name in TOPOLOGY_ATTRS:
            copy.GetAttributeAtPath(Sdf.Path(track).AppendProperty(name)).ClearDefaultValue()
    return exported_bytes(copy, "layer.usdc", f"the stored copy of {source.name}")


def _asset_path(source: SourceLayer, path: str, by_real: dict) -> str:
    """The asset path ``source`` authors, as the decoded tree needs it (see the module doc)."""
    if not path or "[" in path or ("<" in path and "<UDIM>" not in path):
        return path  # package paths, other tokens: as authored (a UDIM pattern is anchored below)
    if "#" in path:
        name = _template_name(source, path, by_real)
        if name is None:
            return path  # a clip template that names no stored layer: as authored
    else:
        target = os.path.realpath(source.layer.ComputeAbsolutePath(path))
        name = by_real.get(target)
        if name is None:
            return path if path.lower().endswith(USD_SUFFIXES) else source.layer.ComputeAbsolutePath(path)
    moved = name.startswith(EXTERNAL + "/") or source.name.startswith(EXTERNAL + "/")
    lands = posixpath.normpath(posixpath.join(posixpath.dirname(source.name), path)) == name
    if not moved and not os.path.isabs(path) and lands:  # (``../shot/a.usda`` from shot/ would not)
        return path
    rel = os.path.relpath(name, os.path.dirname(source.name) or ".").replace(os.sep, "/")
    return rel if rel.startswith("../") else "./" + rel


def _template_name(source: SourceLayer, path: str, by_real: dict):
    """A value-clip template (``clips/c.###.usdc``) as a name in the tree: its folder is where
    the stored layers of that folder went (``_external/...`` for a folder outside the root's);
    None when no stored layer is in that folder."""
    folder, pattern = os.path.split(path)
    real = os.path.realpath(source.layer.ComputeAbsolutePath(folder or "."))
    stored = sorted(name for layer, name in by_real.items() if os.path.dirname(layer) == real)
    if not stored:
        return None
    tree_folder = stored[0].rpartition("/")[0]
    return f"{tree_folder}/{pattern}" if tree_folder else pattern


def shared_topology(source: SourceLayer, stage, track_paths) -> list:
    """Meshes of ``track_paths`` whose static topology this layer itself authors (a layer that
    only overrides points has none to leave to the records)."""
    from pxr import Sdf

    from pipeline.usdio import shared_topology_tracks
    out = []
    for track in shared_topology_tracks(stage, track_paths):
        specs = [source.layer.GetAttributeAtPath(Sdf.Path(track).AppendProperty(n)) for n in TOPOLOGY_ATTRS]
        if all(s is not None and s.HasDefaultValue() for s in specs):
            out.append(track)
    return out
