"""Files packaged with a source stage (usdz textures and the like): read for asset records,
written back into a usdz package on decode.

Flattening anchors an asset inside a package as ``/abs/shot.usdz[tex/checker.png]``; the
asset record keeps that string (``source``) and the file's path inside the package (``name``),
so a decoded package can point at its own copy again (``tex/checker.png``).
"""
from __future__ import annotations

import hashlib
import os
import re
import struct
import zipfile

from pipeline.schema import check, validate
from stages.errors import FormatError

LAYER_SUFFIXES = (".usd", ".usda", ".usdc")  # flattened into the stored layer, not carried


def _packages(stage) -> list:
    """Paths of the usdz packages the stage's layers come from, the root's first."""
    from pxr import Ar

    found = []
    for layer in [stage.GetRootLayer(), *stage.GetUsedLayers()]:
        outer = Ar.SplitPackageRelativePathOuter(layer.identifier)[0] if layer.identifier else ""
        if outer.lower().endswith(".usdz") and os.path.isfile(outer) and outer not in found:
            found.append(outer)
    return found


def packaged_files(stage) -> list:
    """(asset record metadata, bytes) of every non-layer file in the stage's packages, in a
    fixed order; files of packages other than the root's go under a folder named after them."""
    out, names = [], set()
    for k, package in enumerate(_packages(stage)):
        prefix = "" if k == 0 else os.path.splitext(os.path.basename(package))[0] + f"_{k}/"
        with zipfile.ZipFile(package) as zf:
            for inner in sorted(zf.namelist()):
                if inner.endswith("/") or inner.lower().endswith(LAYER_SUFFIXES):
                    continue
                body = zf.read(inner)
                name = prefix + inner
                if name in names:
                    continue
                names.add(name)
                meta = {"name": name, "source": f"{package}[{inner}]", "bytes": len(body),
                        "sha256": hashlib.sha256(body).hexdigest()}
                validate(meta, "asset", f"{package}: packaged file {inner!r}")
                out.append((meta, body))
    return out


def check_asset(meta: dict, body: bytes, what: str) -> None:
    check(meta, "asset", what)  # the reader's check: no jsonschema import
    if len(body) != meta["bytes"] or hashlib.sha256(body).hexdigest() != meta["sha256"]:
        raise FormatError(f"{what}: packaged file {meta['name']!r} does not match its digest")


def write_package(layer, out_path: str, assets: list, root_name: str) -> None:
    """Write ``layer`` and the ``assets`` [(meta, bytes)] as a usdz at ``out_path`` (the caller
    makes it atomic), its root layer named ``root_name`` (a .usdc), asset paths that named a
    packaged file rewritten package-relative."""
    from pxr import UsdUtils

    from pipeline.usdio import exported_bytes
    names, inside = {meta["source"]: meta["name"] for meta, _ in assets}, _inside(assets)

    def rewrite(path: str) -> str:
        moved = inside(path)
        return moved if moved != path else _nested_name(path, names) or _udim_name(path, names)
    UsdUtils.ModifyAssetPaths(layer, rewrite)
    files = [(root_name, exported_bytes(layer, root_name, out_path))]  # the root first
    write_usdz(out_path, files + [(meta["name"], body) for meta, body in assets])


def _inside(assets: list):
    """``path -> path``: an asset path naming a packaged file of ``assets`` made the file's
    place in the new package. A record's ``source`` is the package as the encoder was given it,
    relative to where it ran ("shot.usdz[tex/a.png]"), while Flatten anchored the layer's paths
    ("/abs/shot.usdz[tex/a.png]"): such a path is matched by its package's trailing parts."""
    from pxr import Ar

    by_inner: dict = {}
    for meta, _ in assets:
        package, inner = Ar.SplitPackageRelativePathOuter(meta["source"])
        tail = [p for p in os.path.normpath(package).split(os.sep) if p not in ("", ".", "..")]
        by_inner.setdefault(inner, []).append((os.path.isabs(package), package, tail, meta["name"]))

    def rewrite(path: str) -> str:
        package, inner = Ar.SplitPackageRelativePathOuter(path)
        for absolute, source, tail, name in by_inner.get(inner, []) if package else ():
            if package == source or not absolute and os.path.normpath(package).split(os.sep)[-len(tail):] == tail:
                return name
        return path
    return rewrite


def _nested_name(path: str, names: dict):
    """A file inside a package that a source package holds (``/abs/shot.usdz[inner.usdz[tex/x.png]]``)
    at that package's place in the decoded one (``inner.usdz[tex/x.png]``: the inner package is
    carried whole); None when ``path`` is no such file."""
    from pxr import Ar

    outer, inner = Ar.SplitPackageRelativePathOuter(path) if "[" in path else (path, "")
    package, file = Ar.SplitPackageRelativePathOuter(inner) if "[" in inner else (inner, "")
    carried = names.get(Ar.JoinPackageRelativePath(outer, package)) if file else None
    return Ar.JoinPackageRelativePath(carried, file) if carried else None


UDIM = "<UDIM>"


def _udim_name(path: str, names: dict) -> str:
    """A UDIM path into a source package (``/abs/shot.usdz[tex/a.<UDIM>.png]``) names no file of
    its own, its tiles do: when one of them is carried, the pattern at that tile's place in the
    decoded package, anchored to its root layer (``./``: USD anchors a UDIM path only so); else
    ``path`` as it is."""
    from pxr import Ar

    outer, inner = Ar.SplitPackageRelativePathOuter(path) if UDIM in path else (path, "")
    if UDIM not in inner:   # not a UDIM path inside a package
        return path
    head, tail = inner.split(UDIM, 1)
    tile = re.compile(re.escape(head) + r"\d{4}" + re.escape(tail))
    for source, name in sorted(names.items()):
        source_outer, source_inner = Ar.SplitPackageRelativePathOuter(source)
        if source_outer == outer and tile.fullmatch(source_inner):
            return "./" + name[:len(name) - len(source_inner)] + inner
    return path


USDZ_ALIGNMENT = 64  # usdz: every file's data starts at a multiple of 64 bytes, stored uncompressed
PADDING_FIELD = 0x1986  # the extra-field id USD's own writer pads with


def write_usdz(path: str, files: list) -> None:
    """A usdz package of ``files`` [(name, bytes)], in that order: stored, aligned, with fixed
    timestamps, so the same files give the same bytes."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for name, data in files:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            data_start = zf.fp.tell() + 30 + len(name.encode("utf-8")) + 4  # local header + pad field head
            pad = -data_start % USDZ_ALIGNMENT
            info.extra = struct.pack("<HH", PADDING_FIELD, pad) + b"\0" * pad
            zf.writestr(info, data)
