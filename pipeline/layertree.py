"""Decoding a ``--keep-layers`` file: every stored layer written back under its name beside the
root layer (``out/shot.usda``, ``out/refs/char.usdc``, ``out/clips/cache.0001.usdc``), each by
the flattened decoder (``usdio.write_decoded_stage``) through a view of the file restricted to
that layer's tracks; or all of them in one usdz package."""
from __future__ import annotations

import filecmp
import os
import posixpath
import shutil
import tempfile

from pipeline.atomic import atomic_output, made_folder, naming, remove_stale
from stages.errors import ConfigError, FormatError


class LayerView:
    """One stored layer of a keep-layers file, with the part of the ``Reader`` interface that
    ``write_decoded_stage`` reads; tracks and attributes by their paths in that layer."""

    def __init__(self, reader, name: str):
        self.reader, self.name, self.path = reader, name, f"{reader.path} (layer {name})"
        prefix = f"{name}:"
        self._points = {n[len(prefix):]: n for n in reader.tracks if n.startswith(prefix)}
        self._attrs = {n[len(prefix):]: n for n in reader.attributes if n.startswith(prefix)}
        self.tracks, self.attributes = list(self._points), list(self._attrs)
        ref = next(r for r in reader.tree_layers if r.meta.get("name") == name)
        self._shared = ref.meta.get("topology_from_records", [])
        if not isinstance(self._shared, list) or not set(self._shared) <= set(self._points):
            raise FormatError(f"{reader.path}: the stored layer {name!r} names unknown tracks")

    def static_layer_bytes(self) -> bytes:
        return self.reader.tree_layer_bytes(self.name)

    def shared_topology_tracks(self) -> list:
        return list(self._shared)

    def packaged_files(self) -> list:
        return []

    def times(self, track):
        return self.reader.times(self._points[track])

    def topology(self, t, track):
        return self.reader.topology(t, track=self._points[track])

    def frames(self, start=None, stop=None, track=None):
        return self.reader.frames(start, stop, track=self._points[track])

    def attribute_info(self, path):
        return self.reader.attribute_info(self._attrs[path])

    def attribute_times(self, path):
        return self.reader.attribute_times(self._attrs[path])

    def attribute_frames(self, path, start=None, stop=None):
        return self.reader.attribute_frames(self._attrs[path], start, stop)


def layer_names(reader) -> list:
    """The stored layers' names, the root's first."""
    root = reader.keep_layers.get("root")
    names = [r.meta["name"] for r in reader.tree_layers]  # safe names: the reader checked them (tree-layer schema)
    if root not in names or len(set(names)) != len(names):
        raise FormatError(f"{reader.path}: the stored layers do not include the root {root!r} exactly once")
    return [root] + [n for n in names if n != root]


def missing_layers(reader) -> list:
    """Layers that the stored ones name (sublayers, references, payloads, value clips) and the
    file does not hold: in a cut file, those whose records were past its end."""
    from pxr import UsdUtils

    from pipeline.packaging import LAYER_SUFFIXES
    from pipeline.usdio import open_static_layer
    names, missing = layer_names(reader), set()
    for name in names:
        with tempfile.TemporaryDirectory(prefix="animz-") as tmp:
            layer = open_static_layer(reader.tree_layer_bytes(name), tmp)
            for group in UsdUtils.ExtractExternalReferences(layer.realPath):
                for dep in group:
                    if not os.path.isabs(dep) and "#" not in dep and dep.lower().endswith(LAYER_SUFFIXES):
                        missing.add(posixpath.normpath(posixpath.join(posixpath.dirname(name), dep)))
            del layer
    return sorted(missing - set(names))


def write_layer_tree(reader, out_path: str, progress=None) -> int:
    """Write every stored layer (the root as ``out_path``, the others at their names beside it;
    ``.usdz``: one package holding them all); returns frames written. Nothing appears under
    the output names until every layer is written; the root is moved in last."""
    from pipeline.packaging import write_usdz
    from pipeline.usdio import reload_if_open, write_decoded_stage

    names = layer_names(reader)
    folder = os.path.dirname(os.path.abspath(out_path))
    package = out_path.lower().endswith(".usdz")
    root_name = names[0] if package else os.path.basename(out_path)
    if root_name in names[1:]:
        raise ConfigError(f"{out_path}: the root layer would take the place of the stored layer {root_name}; "
                          f"give the output another name")
    written = 0
    with made_folder(folder):   # as USD makes a flattened output's folder (gone again if the tree fails)
        remove_stale_trees(folder)
        with tempfile.TemporaryDirectory(dir=folder, prefix=f"{TREE_PREFIX}{os.getpid()}-") as tmp:
            files = []
            for name in names:
                rel = root_name if name == names[0] else name
                target = os.path.join(tmp, *rel.split("/"))  # write_decoded_stage makes its folder
                try:
                    written += write_decoded_stage(LayerView(reader, name), target, progress=progress)
                except OSError as exc:   # about the layer's place, not our temporary folder
                    place = out_path if package or rel == root_name else \
                        os.path.join(os.path.dirname(out_path), *rel.split("/"))
                    raise naming(exc, target, place) from exc
                files.append((rel, target))
            if package:
                with atomic_output(out_path) as tmp_out:
                    write_usdz(tmp_out, [(rel, _read(target)) for rel, target in files])
                reload_if_open(out_path)
                return written
            if root_name != names[0]:
                _refuse_arcs_to(names[0], files, out_path)
            moves = [(target, os.path.join(folder, *rel.split("/"))) for rel, target in files[1:] + files[:1]]
            for target, dest in moves[:-1]:   # the root's name is the user's choice; no other name is
                _check_free(target, dest, rel_to=folder)
            for target, dest in moves:  # the root last: once it is there, so is the tree
                os.makedirs(os.path.dirname(dest), exist_ok=True)
                os.replace(target, dest)  # the temporary folder is beside the output: same file system
                reload_if_open(dest)
    return written


TREE_PREFIX = ".animz-tree-"  # then the decoder's PID: a killed decoder's folder is found by it


def remove_stale_trees(folder: str) -> None:
    """Delete the temporary trees of keep-layers decoders that were killed (their PID is gone)."""
    def pid_of(entry):
        return entry[len(TREE_PREFIX):].split("-", 1)[0] if entry.startswith(TREE_PREFIX) else None

    remove_stale(folder, pid_of, lambda path: shutil.rmtree(path, ignore_errors=True))


def _refuse_arcs_to(root: str, files: list, out_path: str) -> None:
    """A layer of the tree (the root too) whose sublayer, reference or payload names the root
    by its stored name would find nothing once the root is written under another name."""
    from pxr import Sdf

    for i, (rel, target) in enumerate(files):   # files[0]: the root, under the output's name
        name = root if i == 0 else rel
        for dep in Sdf.Layer.OpenAsAnonymous(target).GetCompositionAssetDependencies():
            if not os.path.isabs(dep) and posixpath.normpath(posixpath.join(posixpath.dirname(name), dep)) == root:
                raise ConfigError(f"{out_path}: layer {name} refers to the root as {root}; decode it under "
                                  f"that name ({posixpath.basename(root)})")


def _check_free(target: str, dest: str, rel_to: str) -> None:
    """Refuse (before anything is moved) a decoded layer whose place holds something else: a
    folder, or a file of other bytes (the source's own layers, say); the same bytes (the same
    file decoded there before) are fine."""
    if os.path.isdir(dest) or os.path.lexists(dest) and (not os.path.isfile(dest) or
                                                     not filecmp.cmp(dest, target, shallow=False)):
        name = os.path.relpath(dest, rel_to).replace(os.sep, "/")
        raise ConfigError(f"{dest}: {'a folder' if os.path.isdir(dest) else 'another file'} is in the way of the "
                          f"decoded layer {name}; decode into an empty folder (nothing was written)")


def _read(path: str) -> bytes:
    with open(path, "rb") as fh:
        return fh.read()
