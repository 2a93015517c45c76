"""Files a source stage uses that are no layers (textures, colour configs), in usdz packages
or loose beside it: read for asset records, written back into a usdz package on decode.

Flattening anchors an asset inside a package as ``/abs/shot.usdz[tex/checker.png]`` and a
loose one as ``/abs/tex/checker.png``; the asset record keeps that string (``source``) and
the file's path inside the decoded package (``name``: its path inside its package, or a loose
file's relative to the root layer's folder), so a decoded package can point at its own copy
again (``tex/checker.png``).
"""
from __future__ import annotations

import glob
import hashlib
import os
import re
import struct
import zipfile

from pipeline.atomic import read_error
from pipeline.schema import check, validate
from stages.errors import FormatError

LAYER_SUFFIXES = (".usd", ".usda", ".usdc")  # flattened into the stored layer, not carried


class MissingAssetWarning(UserWarning):
    """A decoded package lacks a file its stage names: it was not there when encoded, nor is now."""


def _packages(stage) -> list:
    """Paths of the usdz packages the stage's layers come from, the root's first."""
    from pxr import Ar

    found, seen = [], set()
    for layer in [stage.GetRootLayer(), *stage.GetUsedLayers()]:
        outer = Ar.SplitPackageRelativePathOuter(layer.identifier)[0] if layer.identifier else ""
        # one package once: the root's as it was given (a relative "shot.usdz"), its other layers'
        # anchored ("/abs/shot.usdz[inner.usdz[...]]")
        if outer.lower().endswith(".usdz") and os.path.isfile(outer) and os.path.abspath(outer) not in seen:
            found.append(outer)
            seen.add(os.path.abspath(outer))
    return found


def packaged_files(stage) -> list:
    """(asset record metadata, bytes) of every non-layer file in the stage's packages, in a
    fixed order; files of packages other than the root's go under a folder named after them."""
    out, names = [], set()
    for k, package in enumerate(_packages(stage)):
        prefix = "" if k == 0 else os.path.splitext(os.path.basename(package))[0] + f"_{k}/"
        try:
            files = _package_files(package)
        except OSError as exc:   # about the package (an encode's output must not take the blame)
            raise read_error(exc, package) from exc
        for inner, body in files:
            name = prefix + inner
            if name in names:
                continue
            names.add(name)
            out.append(_record(name, f"{package}[{inner}]", body, f"{package}: packaged file {inner!r}"))
    return out


def carried_files(stage, static) -> list:
    """(asset record metadata, bytes) of the files ``stage`` uses that are no layers: those of its
    packages (``packaged_files``), then the loose files the asset paths of its stored layer
    ``static`` (the Sdf layer, once exported) name (a decode to .usdz reports those that are
    missing)."""
    from pxr import Ar

    packaged = packaged_files(stage)
    paths = loose_asset_paths(static)
    root = Ar.SplitPackageRelativePathOuter(stage.GetRootLayer().realPath)[0]
    folder = os.path.dirname(os.path.realpath(root)) if root else None
    return packaged + loose_files(paths, folder, {meta["name"] for meta, _ in packaged})[0]


def _record(name: str, source: str, body: bytes, what: str, verify=validate) -> tuple:
    meta = {"name": name, "source": source, "bytes": len(body), "sha256": hashlib.sha256(body).hexdigest()}
    verify(meta, "asset", what)
    return meta, body


def loose_asset_paths(layer) -> list:
    """The asset paths ``layer`` authors that name files outside any package (anchored, as
    Flatten anchors them: absolute), USD layers left out (flattened into it); sorted, each once."""
    from pxr import UsdUtils

    from pipeline.usdwarnings import usd_warnings_dropped
    found = set()

    def visit(path: str) -> str:
        if path and "[" not in path and os.path.isabs(path) and not path.lower().endswith(LAYER_SUFFIXES):
            found.add(path)
        return path
    with usd_warnings_dropped():
        UsdUtils.ModifyAssetPaths(layer, visit)
    return sorted(found)


def loose_files(paths, folder, taken=()) -> tuple:
    """(asset records [(meta, bytes)] of the files ``paths`` name (a UDIM pattern: its tiles),
    the paths that name no file). Names are relative to ``folder``, the root layer's (None, or
    a name already ``taken``: under ``_external/``, as ``--keep-layers`` names layers)."""
    from pipeline.layerset import tree_name

    records, missing, names = [], [], set(taken)
    for path in paths:
        files = _udim_tiles(path) if UDIM in path else [path] if os.path.isfile(path) else []
        if not files:
            missing.append(path)
        for source in files:
            real = os.path.join(os.path.realpath(os.path.dirname(source)), os.path.basename(source))
            name = _package_name(tree_name(real, folder))
            name = _package_name(tree_name(real, None)) if name in names else name
            if name in names:
                continue   # the file of another spelling of the same path, carried already
            try:
                with open(source, "rb") as fh:
                    body = fh.read()
            except OSError as exc:
                raise read_error(exc, source) from exc
            names.add(name)
            records.append(_record(name, source, body, f"{source}: a file the stage uses", check))  # a decoder's too
    return records, missing


def _package_name(name: str) -> str:
    """``name`` with the characters a path inside a package cannot hold (``[ ] \\``) as ``_``."""
    return re.sub(r"[\[\]\\]", "_", name)


def _udim_tiles(pattern: str) -> list:
    """The tiles of a UDIM pattern outside any package whose file names hold ``<UDIM>``, sorted."""
    head, tail = pattern.split(UDIM, 1)
    if os.sep in tail:
        return []   # a pattern in a folder's name: tiles in several folders, not carried
    return sorted(p for p in glob.glob(glob.escape(head) + "[0-9]" * 4 + glob.escape(tail)) if os.path.isfile(p))


def _package_files(package: str) -> list:
    """(path inside, bytes) of every file of ``package`` that is no layer, in name order."""
    with zipfile.ZipFile(package) as zf:
        return [(inner, zf.read(inner)) for inner in sorted(zf.namelist())
                if not (inner.endswith("/") or inner.lower().endswith(LAYER_SUFFIXES))]


def check_asset(meta: dict, body: bytes, what: str) -> None:
    check(meta, "asset", what)  # the reader's check: no jsonschema import
    if len(body) != meta["bytes"] or hashlib.sha256(body).hexdigest() != meta["sha256"]:
        raise FormatError(f"{what}: packaged file {meta['name']!r} does not match its digest")


def write_package(layer, out_path: str, assets: list, root_name: str) -> list:
    """Write ``layer`` and the ``assets`` [(meta, bytes)] as a usdz at ``out_path`` (the caller
    makes it atomic), its root layer named ``root_name`` (a .usdc), asset paths that named a
    carried file rewritten package-relative. A loose file that no record carries (a file
    encoded before animz carried loose files) is packed from where the path names it; returns
    the paths that name no file there, left as they are."""
    from pxr import UsdUtils

    from pipeline.usdio import exported_bytes
    from pipeline.usdwarnings import usd_warnings_dropped

    def rewrite(path: str) -> str:
        return _inside(path, records) or _nested_name(path, records) or _udim_name(path, records)
    records = _records(assets)
    found, missing = loose_files([p for p in loose_asset_paths(layer) if rewrite(p) == p], None,
                                 {meta["name"] for meta, _ in assets})
    assets = assets + found
    records = _records(assets)
    with usd_warnings_dropped():  # USD resolves a UDIM pattern's first tile in a package: ambiguous, and moot
        UsdUtils.ModifyAssetPaths(layer, rewrite)
    files = [(root_name, exported_bytes(layer, root_name, out_path))]  # the root first
    write_usdz(out_path, files + [(meta["name"], body) for meta, body in assets])
    return missing


def _records(assets: list) -> list:
    """(package, file inside it, its name in the decoded package) of each asset record."""
    return [(*_split(meta["source"]), meta["name"]) for meta, _ in assets]


def _same_package(recorded: str, package: str) -> bool:
    """Whether ``package``, as Flatten anchored it ("/abs/shot.usdz"), is the package an asset
    record names: a record keeps the package as the encoder was given it, relative to where it
    ran ("shot.usdz", "./pkg/../shot.usdz"), matched by its trailing path parts."""
    if not package or package == recorded or os.path.isabs(recorded):
        return bool(package) and package == recorded   # an absolute record: that package alone
    tail = [p for p in os.path.normpath(recorded).split(os.sep) if p not in ("", ".", "..")]
    return os.path.normpath(package).split(os.sep)[-len(tail):] == tail


def _split(path: str) -> tuple:
    from pxr import Ar

    return Ar.SplitPackageRelativePathOuter(path) if "[" in path else (path, "")


def _inside(path: str, records: list):
    """A path naming a packaged file at the file's place in the decoded package; None when
    ``path`` names no recorded file."""
    package, inner = _split(path)
    return next((name for source, file, name in records if file == inner and _same_package(source, package)), None)


def _nested_name(path: str, records: list):
    """A file inside a package that a source package holds (``/abs/shot.usdz[inner.usdz[tex/x.png]]``)
    at that package's place in the decoded one (``inner.usdz[tex/x.png]``: the inner package is
    carried whole); None when ``path`` is no such file."""
    from pxr import Ar

    outer, inner = _split(path)
    package, file = _split(inner)
    carried = _inside(Ar.JoinPackageRelativePath(outer, package), records) if file else None
    return Ar.JoinPackageRelativePath(carried, file) if carried else None


UDIM = "<UDIM>"


def _udim_name(path: str, records: list) -> str:
    """A UDIM path (``/abs/shot.usdz[tex/a.<UDIM>.png]``, or a loose ``/abs/tex/a.<UDIM>.png``)
    names no file of its own, its tiles do: when one of them is carried, the pattern at that
    tile's place in the decoded package, anchored to its root layer (``./``: USD anchors a UDIM
    path only so); else ``path`` as it is."""
    if UDIM not in path:
        return path
    outer, inner = _split(path)
    pattern = inner or os.path.basename(path)   # a loose pattern: the tile's file name
    if UDIM not in pattern:
        return path   # in a package's or a folder's name: not carried
    head, tail = pattern.split(UDIM, 1)
    tile = re.compile(re.escape(head) + r"\d{4}" + re.escape(tail))
    for source, file, name in records:
        if inner and _same_package(source, outer) and tile.fullmatch(file):
            return "./" + name[:len(name) - len(file)] + inner
        if not inner and not file and os.path.dirname(source) == os.path.dirname(path) \
                and tile.fullmatch(os.path.basename(source)):
            return "./" + name[:len(name) - len(os.path.basename(source))] + pattern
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
