"""Differences between two USD stages, as their composed contents: the composed prims
(every specifier, inactive prims with their metadata and properties, instance proxies), then
each stage flattened (``Usd.Stage.Flatten``) and every spec compared: prims (all specifiers, abstract classes
and overs included, child order), attributes (type, variability, every metadata field,
default, every time sample, value blocks), relationships (targets and metadata), and the
layer's metadata. Attributes named in ``tolerances`` (by name or by ``/Prim.attr`` path) may
differ within a bound per element: a number is a Euclidean distance (point arrays), a
``Bound`` a distance in an attribute kind's own terms (normals by angle, orientations by
rotation angle, colours per component); asset paths that differ in text are the same if they
resolve to files with the same bytes (a texture anchored in the source package and in the
decoded one; a UDIM path's tiles alike).
"""
from __future__ import annotations

import numpy as np
from pxr import Ar, Sdf, Usd

VALUE_KEYS = ("default",)


class Bound:
    """A per-element bound in an attribute kind's own terms: ``angle`` (degrees between unit
    vectors), ``rotation`` (degrees of the rotation between quaternions, q and -q alike),
    ``component`` (largest per-component difference) or ``euclidean``."""

    def __init__(self, measure: str, limit: float):
        if measure not in ("angle", "rotation", "component", "euclidean"):
            raise ValueError(f"unknown measure {measure!r}")
        self.measure, self.limit = measure, float(limit)

    def error(self, x: np.ndarray, y: np.ndarray) -> float:
        """Largest error over the rows of ``x`` and ``y`` (float64, (n, C))."""
        if self.measure in ("angle", "rotation"):
            x = x / np.linalg.norm(x, axis=1, keepdims=True)
            y = y / np.linalg.norm(y, axis=1, keepdims=True)
            dot = np.clip(np.abs(np.einsum("ij,ij->i", x, y)) if self.measure == "rotation"
                          else np.einsum("ij,ij->i", x, y), -1.0, 1.0)
            gap = np.minimum(np.linalg.norm(x - y, axis=1), np.linalg.norm(x + y, axis=1)) \
                if self.measure == "rotation" else np.linalg.norm(x - y, axis=1)
            angle = 2.0 * np.arcsin(np.minimum(gap / 2.0, 1.0))  # exact near 0, unlike acos(dot)
            angle = np.where(dot < 0.9, np.arccos(dot), angle)
            return float(np.degrees(angle * (2.0 if self.measure == "rotation" else 1.0)).max())
        if self.measure == "component":
            return float(np.abs(x - y).max())
        return float(np.linalg.norm(x - y, axis=1).max())

    def holds(self, x: np.ndarray, y: np.ndarray) -> bool:
        same = (x == y) | (np.isnan(x) & np.isnan(y))   # identical rows (non-finite values too) count 0
        differ = ~same.all(axis=1)
        if not differ.any():
            return True
        error = self.error(x[differ], y[differ])
        return bool(np.isfinite(error) and error <= self.limit)


def _flat(stage):
    return stage.Flatten(addSourceFileComment=False)


def _specs(layer) -> dict:
    found = {}

    def visit(path):
        if path.IsPrimPath() or path.IsPrimPropertyPath() or path.IsPrimVariantSelectionPath() \
                or path == Sdf.Path.absoluteRootPath:
            found[path] = layer.GetObjectAtPath(path)
    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return found


def _asset_bytes(path: str):
    resolver = Ar.GetResolver()
    resolved = resolver.Resolve(path)
    if not resolved:
        return None
    asset = resolver.OpenAsset(resolved)
    return bytes(memoryview(asset.GetBuffer())) if asset else None


def _tile_bytes(path: str) -> dict:
    """A UDIM path's tiles (1001-1100) that resolve, with their bytes (a UDIM path names no file)."""
    tiles = {tile: _asset_bytes(path.replace("<UDIM>", str(tile))) for tile in range(1001, 1101)}
    return {tile: data for tile, data in tiles.items() if data is not None}


def _same_asset(a: str, b: str) -> bool:
    if a == b:
        return True
    if "<UDIM>" in a and "<UDIM>" in b:
        tiles = _tile_bytes(a)
        return bool(tiles) and tiles == _tile_bytes(b)
    return _asset_bytes(a) is not None and _asset_bytes(a) == _asset_bytes(b)


def _same(a, b, tolerance=None) -> bool:
    if isinstance(a, Sdf.ValueBlock) or isinstance(b, Sdf.ValueBlock):
        return isinstance(a, Sdf.ValueBlock) and isinstance(b, Sdf.ValueBlock)
    if isinstance(a, Sdf.AssetPath) and isinstance(b, Sdf.AssetPath):
        return _same_asset(a.path, b.path)
    if isinstance(a, Sdf.AssetPathArray) and isinstance(b, Sdf.AssetPathArray):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if tolerance is not None:
        if type(a) is not type(b):
            return False
        x, y = _numbers(a), _numbers(b)
        if x.shape != y.shape:
            return False
        bound = tolerance if isinstance(tolerance, Bound) else Bound("euclidean", tolerance)
        return x.size == 0 or bound.holds(x.reshape(len(x), -1), y.reshape(len(y), -1))
    if type(a) is not type(b):
        return False
    try:
        if bool(a == b):
            return True
    except (TypeError, ValueError):
        pass
    if hasattr(type(a), "FromNumpy"):   # NaN is not equal to itself; the same bits are the same value
        x, y = np.asarray(a), np.asarray(b)
        return x.shape == y.shape and x.tobytes() == y.tobytes()
    try:
        return np.array_equal(np.asarray(a), np.asarray(b))
    except (TypeError, ValueError):
        return False


def _numbers(value) -> np.ndarray:
    """An array value as (n, ...) float64; a single value (a transform op's float, vector,
    quaternion or matrix) as one row."""
    if hasattr(type(value), "FromNumpy"):
        return np.asarray(value, np.float64)
    if hasattr(value, "imaginary"):   # Gf quaternions: (i, j, k, real), as Vt arrays hold them
        return np.array([[*value.imaginary, value.real]], np.float64)
    return np.asarray(value, np.float64).reshape(1, -1)


def _info(spec) -> dict:
    info = {key: spec.GetInfo(key) for key in spec.ListInfoKeys() if key not in ("timeSamples", "subLayerOffsets")}
    if "subLayerOffsets" in spec.ListInfoKeys():  # no Python converter for the field itself
        info["subLayerOffsets"] = [(o.offset, o.scale) for o in spec.layer.subLayerOffsets]
    return info


def _diff_spec(path, sa, sb, la, lb, tolerances, out):
    if type(sa) is not type(sb):
        out.append(f"{path}: spec kind {type(sa).__name__} vs {type(sb).__name__}")
        return
    tolerance = tolerances.get(str(path), tolerances.get(path.name)) if path.IsPropertyPath() else None
    ia, ib = _info(sa), _info(sb)
    for key in sorted(set(ia) | set(ib)):
        if key not in ia or key not in ib:
            out.append(f"{path}: metadata {key} only in {'first' if key in ia else 'second'}")
        elif not _same(ia[key], ib[key], tolerance if key == "default" else None):
            out.append(f"{path}: metadata {key}: {str(ia[key])[:80]} vs {str(ib[key])[:80]}")
    if isinstance(sa, Sdf.PrimSpec) or path == Sdf.Path.absoluteRootPath:
        names_a, names_b = [c.name for c in sa.nameChildren], [c.name for c in sb.nameChildren]
        if names_a != names_b:
            out.append(f"{path}: children {names_a} vs {names_b}")
    if isinstance(sa, Sdf.AttributeSpec):
        ta, tb = la.ListTimeSamplesForPath(path), lb.ListTimeSamplesForPath(path)
        if list(ta) != list(tb):
            out.append(f"{path}: time samples at {list(ta)[:8]} vs {list(tb)[:8]}")
        for t in sorted(set(ta) & set(tb)):
            if not _same(la.QueryTimeSample(path, t), lb.QueryTimeSample(path, t), tolerance):
                out.append(f"{path}: time sample {t:g} differs")
    if isinstance(sa, Sdf.RelationshipSpec):
        ta, tb = list(sa.targetPathList.GetAddedOrExplicitItems()), list(sb.targetPathList.GetAddedOrExplicitItems())
        if ta != tb:
            out.append(f"{path}: targets {ta} vs {tb}")


def _composed_prims(stage) -> list:
    """(path, specifier, type, active) of every composed prim, inactive ones and instance
    proxies included (Flatten leaves inactive prims out, and writes instances as prototypes)."""
    predicate = Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)
    return [(str(p.GetPath()), str(p.GetSpecifier()), str(p.GetTypeName()), p.IsActive(),
             _inactive_contents(p) if not p.IsActive() else None) for p in stage.Traverse(predicate)]


def _inactive_contents(prim) -> tuple:
    """Metadata and properties of an inactive prim (Flatten writes none of them)."""
    meta = tuple(sorted((k, str(v)) for k, v in prim.GetAllAuthoredMetadata().items()))
    attrs = tuple((a.GetName(), str(a.GetTypeName()), str(a.Get()), tuple(a.GetTimeSamples()))
                  for a in prim.GetAuthoredAttributes())
    rels = tuple((r.GetName(), tuple(map(str, r.GetTargets()))) for r in prim.GetAuthoredRelationships())
    return meta, attrs, rels


def _open(stage_or_path):
    return Usd.Stage.Open(stage_or_path) if isinstance(stage_or_path, str) else stage_or_path


def diff_stages(a, b, tolerances: dict | None = None) -> list:
    """Every difference between the composed stages ``a`` and ``b`` (paths or Usd.Stages), as
    lines; empty when they are the same but for the attributes of ``tolerances`` (name or
    path -> max Euclidean error per element, or a ``Bound``) within their bounds."""
    tolerances = tolerances or {}
    sa, sb = _open(a), _open(b)
    pa, pb = _composed_prims(sa), _composed_prims(sb)
    out = [f"composed prim {x} vs {y}" for x, y in zip(pa, pb) if x != y][:20]
    if len(pa) != len(pb):
        out.append(f"{len(pa)} composed prims vs {len(pb)}")
    return out + _diff_layers(_flat(sa), _flat(sb), tolerances)


def _diff_layers(la, lb, tolerances) -> list:
    out = []
    specs_a, specs_b = _specs(la), _specs(lb)
    for path in sorted(set(specs_a) | set(specs_b)):
        if path not in specs_a or path not in specs_b:
            out.append(f"{path}: only in {'first' if path in specs_a else 'second'}")
            continue
        _diff_spec(path, specs_a[path], specs_b[path], la, lb, tolerances, out)
    return out


LAYER_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def _anchored_copy(layer):
    """``layer`` with every asset path that names a file other than a layer anchored to the
    layer's folder (arcs to layers stay as written: they name layers of the same tree)."""
    from pxr import UsdUtils

    copy = Sdf.Layer.CreateAnonymous("anchored.usda")
    copy.TransferContent(layer)
    UsdUtils.ModifyAssetPaths(copy, lambda p: p if not p or "#" in p or p.lower().endswith(LAYER_SUFFIXES)
                              else layer.ComputeAbsolutePath(p))
    return copy


def diff_layers(a, b, tolerances: dict | None = None) -> list:
    """Every difference between two layers (paths or Sdf.Layers), spec by spec as ``diff_stages``
    compares flattened stages, variant contents included; asset paths of files that are not
    layers are compared by what they name, each anchored to its own layer."""
    la, lb = (_anchored_copy(Sdf.Layer.FindOrOpen(x) if isinstance(x, str) else x) for x in (a, b))
    return _diff_layers(la, lb, tolerances or {})
