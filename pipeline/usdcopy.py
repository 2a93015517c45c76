"""Copy one composed prim, with its own properties and metadata, into a layer: for what
``Usd.Stage.Flatten`` leaves out (inactive prims, whose children USD does not compose)."""
from __future__ import annotations

PRIM_ARCS = {"specifier", "typeName", "references", "payload", "inheritPaths", "specializes",
             "variantSetNames", "variantSelection", "clips", "clipSets", "primOrder", "propertyOrder"}
PROPERTY_OWN = {"typeName", "variability", "custom", "default", "timeSamples", "connectionPaths",
                "targetPaths"}


def _anchored(value):
    """An asset path resolved to where it points, as Flatten anchors it."""
    from pxr import Sdf

    if isinstance(value, Sdf.AssetPath):
        return Sdf.AssetPath(value.resolvedPath or value.path)
    if isinstance(value, Sdf.AssetPathArray):
        return Sdf.AssetPathArray([_anchored(v) for v in value])
    return value


def _set_metadata(spec, items: dict, skip: set):
    for key, value in sorted(items.items()):
        if key not in skip:
            spec.SetInfo(key, _anchored(value))


def set_default(spec, attr) -> None:
    """``attr``'s composed default on ``spec``: a value block when it resolves to one, else its
    value (asset paths anchored) when one is authored (a schema's fallback is not: writing it
    would author a value the source never had)."""
    from pxr import Sdf, Usd

    info = attr.GetResolveInfo(Usd.TimeCode.Default())
    if info.ValueIsBlocked():
        spec.default = Sdf.ValueBlock()
    elif info.GetSource() == Usd.ResolveInfoSourceDefault:
        spec.default = _anchored(attr.Get(Usd.TimeCode.Default()))


def copy_prim(layer, prim) -> None:
    """Author ``prim`` (composed) in ``layer`` at its path: specifier, type, metadata,
    attributes (defaults, samples, blocks, connections) and relationships."""
    from pxr import Sdf

    parent = layer.GetPrimAtPath(prim.GetPath().GetParentPath()) or layer.pseudoRoot
    spec = Sdf.PrimSpec(parent, prim.GetName(), prim.GetSpecifier(), prim.GetTypeName())
    _set_metadata(spec, prim.GetAllAuthoredMetadata(), PRIM_ARCS)
    for attr in prim.GetAuthoredAttributes():
        aspec = Sdf.AttributeSpec(spec, attr.GetName(), attr.GetTypeName(), attr.GetVariability(), attr.IsCustom())
        _set_metadata(aspec, attr.GetAllAuthoredMetadata(), PROPERTY_OWN)
        set_default(aspec, attr)
        for t in attr.GetTimeSamples():
            value = attr.Get(t)
            layer.SetTimeSample(aspec.path, t, Sdf.ValueBlock() if value is None else _anchored(value))
        if attr.GetConnections():
            aspec.connectionPathList.explicitItems = attr.GetConnections()
    for rel in prim.GetAuthoredRelationships():
        rspec = Sdf.RelationshipSpec(spec, rel.GetName(), rel.IsCustom())
        _set_metadata(rspec, rel.GetAllAuthoredMetadata(), PROPERTY_OWN)
        rspec.targetPathList.explicitItems = rel.GetTargets()
