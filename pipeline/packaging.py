"""Files packaged with a source stage (usdz textures and the like): read for asset records,
written back into a usdz package on decode.

Flattening anchors an asset inside a package as ``/abs/shot.usdz[tex/checker.png]``; the
asset record keeps that string (``source``) and the file's path inside the package (``name``),
so a decoded package can point at its own copy again (``tex/checker.png``).
"""
from __future__ import annotations

import hashlib
import os
import zipfile

from pipeline.schema import validate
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
    validate(meta, "asset", what)
    if len(body) != meta["bytes"] or hashlib.sha256(body).hexdigest() != meta["sha256"]:
        raise FormatError(f"{what}: packaged file {meta['name']!r} does not match its digest")


def write_package(layer, out_path: str, assets: list, root_name: str) -> None:
    """Write ``layer`` and the ``assets`` [(meta, bytes)] as a usdz at ``out_path`` (the caller
    makes it atomic), its root layer named ``root_name`` (a .usdc), asset paths that named a
    packaged file rewritten package-relative."""
    import tempfile

    from pxr import Sdf, UsdUtils

    names = {meta["source"]: meta["name"] for meta, _ in assets}
    UsdUtils.ModifyAssetPaths(layer, lambda path: names.get(path, path))
    with tempfile.TemporaryDirectory(prefix="animz-usdz-") as tmp:
        root = os.path.join(tmp, root_name)
        if not layer.Export(root):
            raise OSError(f"USD could not write {out_path}")
        writer = Sdf.ZipFileWriter.CreateNew(out_path)
        writer.AddFile(root, root_name)  # a usdz's first file is its root layer
        for meta, body in assets:
            path = os.path.join(tmp, "files", meta["name"])
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as fh:
                fh.write(body)
            writer.AddFile(path, meta["name"])
        writer.Save()
