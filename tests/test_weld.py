"""Welded chunks (format 1.4): vertices with one lattice trajectory are coded once.

A mesh split at a seam (its seam vertices copied, as glTF and game assets have them at UV
seams and hard edges) and a triangle soup: the chunks are welded, decode within the bound, each
copy decodes to exactly its original's point (the seam stays closed), random access and the
numpy path give the same frames, and the files are smaller than the same chunks unwelded.
"""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

import stages.weld
from helpers import grid
from pipeline.container import KIND_CHUNK, ContainerFile
from pipeline.decoder import Reader
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.importers.usdwrite import write_animated_meshes
from stages import native
from stages.weld import weld_codes, weld_groups

FRAMES = 24


def _wave(points: np.ndarray, frames: int = FRAMES) -> np.ndarray:
    t = np.arange(frames)[:, None]
    out = np.repeat(points[None], frames, axis=0).astype(np.float64)
    out[..., 2] += 0.3 * np.sin(0.4 * t + 3 * points[None, :, 0]) * np.cos(2 * points[None, :, 1])
    out[..., 0] += 0.02 * t
    return out.astype(np.float32)


def _split(points, counts, idx, column: float):
    """The mesh cut along x = ``column``: faces right of it use copies of the seam vertices."""
    seam = np.flatnonzero(np.isclose(points[:, 0], column))
    copy_of = {int(v): len(points) + k for k, v in enumerate(seam)}
    starts = np.cumsum(counts) - counts
    idx = idx.copy()
    for f, (s, c) in enumerate(zip(starts, counts)):
        corners = idx[s:s + c]
        if points[corners, 0].mean() > column:
            idx[s:s + c] = [copy_of.get(int(v), int(v)) for v in corners]
    return np.concatenate([points, points[seam]]), idx


def _soup(points, counts, idx):
    """Every face with its own corners."""
    return points[idx], np.arange(idx.size)


def _stage(path, frames, counts, idx):
    write_animated_meshes(str(path), [{"path": "/Mesh", "face_counts": counts, "face_indices": idx,
                                       "frames": list(enumerate(frames))}], fps=24)


def _meshes():
    points, counts, idx = grid(16, 16, ngon=False)
    points = points.astype(np.float64) / 15.0
    split_points, split_idx = points, idx
    for column in (3, 7, 11):  # three seams: 48 copies of 304 vertices
        split_points, split_idx = _split(split_points, counts, split_idx, points[column, 0])
    soup_points, soup_idx = _soup(points, counts, idx)
    return {"split": (split_points, counts, split_idx), "soup": (soup_points, counts, soup_idx)}


def _chunk_metas(path):
    with ContainerFile(str(path)) as f:
        return [r.meta for r in f.records if r.kind == KIND_CHUNK]


def _frames(path):
    reader = Reader(str(path))
    return np.stack([np.asarray(p) for _, p in reader.frames()]), reader


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@pytest.mark.parametrize("kind", ["split", "soup"])
def test_welded_chunks_decode_within_the_bound_and_keep_copies_together(tmp_path, kind, effort):
    points, counts, idx = _meshes()[kind]
    frames = _wave(points)
    src = tmp_path / "in.usdc"
    _stage(src, frames, counts, idx)
    out = tmp_path / "out.animz"
    tol = 1e-3
    encode_file(str(src), str(out), EncodeOptions(tolerance=tol, effort=effort))
    metas = _chunk_metas(out)
    assert metas and all(m["streams"][0]["codecs"][0]["id"] == "animz.weld" for m in metas)
    assert [s["name"] for s in metas[0]["streams"]][-1] == "welds"
    decoded, reader = _frames(out)
    assert decoded.shape == frames.shape
    assert np.linalg.norm(decoded.astype(np.float64) - frames, axis=2).max() <= tol
    # copies of one point decode to the same bytes: a seam stays closed
    groups = {}
    for v, key in enumerate(map(bytes, np.ascontiguousarray(frames.transpose(1, 0, 2)).reshape(len(points), -1))):
        groups.setdefault(key, []).append(v)
    copies = [g for g in groups.values() if len(g) > 1]
    assert copies
    for g in copies:
        assert (decoded[:, g] == decoded[:, g[:1]]).all()
    for t in (0, 1, 7, FRAMES - 1):  # random access: the same frame alone
        assert np.array_equal(np.asarray(Reader(str(out)).frame(float(t))), decoded[t])


@pytest.mark.skipif(not native.available(), reason="native kernels not built: the numpy path is the only one")
def test_welded_chunks_numpy_path_gives_the_same_frames(tmp_path):
    points, counts, idx = _meshes()["split"]
    src, out = tmp_path / "in.usdc", tmp_path / "out.animz"
    _stage(src, _wave(points), counts, idx)
    encode_file(str(src), str(out), EncodeOptions(tolerance=1e-3))
    fused, _ = _frames(out)
    saved, native._lib = native._lib, None
    try:
        numpy_frames, reader = _frames(out)
        single = np.asarray(reader.frame(5.0))
    finally:
        native._lib = saved
    assert np.array_equal(fused, numpy_frames) and np.array_equal(single, fused[5])


@pytest.mark.parametrize("kind", ["split", "soup"])
def test_welding_makes_the_file_smaller_and_is_deterministic(tmp_path, monkeypatch, kind):
    points, counts, idx = _meshes()[kind]
    src = tmp_path / "in.usdc"
    _stage(src, _wave(points), counts, idx)
    sizes = {}
    for name in ("a", "b"):
        encode_file(str(src), str(tmp_path / f"{name}.animz"), EncodeOptions(tolerance=1e-3))
    digest = {n: hashlib.sha256((tmp_path / f"{n}.animz").read_bytes()).hexdigest() for n in "ab"}
    assert digest["a"] == digest["b"]
    sizes["welded"] = (tmp_path / "a.animz").stat().st_size
    monkeypatch.setattr("pipeline.chunk.weld_codes", lambda lattice, values=None: None)
    encode_file(str(src), str(tmp_path / "plain.animz"), EncodeOptions(tolerance=1e-3))
    sizes["plain"] = (tmp_path / "plain.animz").stat().st_size
    assert all(m["streams"][0]["codecs"][0]["id"] != "animz.weld" for m in _chunk_metas(tmp_path / "plain.animz"))
    assert sizes["welded"] < {"split": 0.97, "soup": 0.6}[kind] * sizes["plain"], sizes


def test_copies_that_part_are_not_welded():
    rng = np.random.default_rng(3)
    lattice = rng.integers(-50, 50, (6, 400, 3)).astype(np.int32)
    lattice[:, 120:160] = lattice[:, 0:40]     # 40 copies for the whole chunk
    lattice[:, 160:200] = lattice[:, 40:80]
    lattice[4:, 160:200] += 1                  # ... and 40 that part at frame 4
    codes = weld_codes(lattice)
    groups = weld_groups(codes, 400, int((codes == 0).sum()))
    assert int((codes == 0).sum()) == 360
    assert np.array_equal(groups[120:160], groups[0:40]) and len(set(groups[160:200]) & set(groups[40:80])) == 0
    firsts = np.flatnonzero(codes == 0)
    assert np.array_equal(lattice[:, firsts][:, groups], lattice)


def test_few_copies_are_not_worth_a_map():
    rng = np.random.default_rng(4)
    lattice = rng.integers(-50, 50, (6, 1000, 3)).astype(np.int32)
    lattice[:, 990:] = lattice[:, :10]  # 1% of the vertices: the map would cost more than they save
    assert weld_codes(lattice) is None
    lattice[:, 950:] = lattice[:, :50]
    assert weld_codes(lattice) is not None
    assert weld_codes(lattice[:3]) is None  # nor a chunk of fewer than 4 frames


def test_a_bad_welds_stream_is_refused(tmp_path):
    from stages.errors import FormatError
    with pytest.raises(FormatError):
        weld_groups(np.array([0, 0, 3]), 3, 2)   # further back than there are groups
    with pytest.raises(FormatError):
        weld_groups(np.array([0, 0, 1]), 3, 3)   # not as many groups as the codec says
    with pytest.raises(FormatError):
        weld_groups(np.array([0, -1, 0]), 3, 2)
    assert stages.weld.weld_groups(np.array([0, 0, 1, 2]), 4, 2).tolist() == [0, 1, 1, 0]


@pytest.mark.skipif(not native.available(), reason="native kernels not built: the numpy path is the only one")
def test_native_and_numpy_groups_agree():
    rng = np.random.default_rng(5)
    for dtype, shape in ((np.int32, (3000, 3)), (np.int64, (500, 60)), (np.int32, (1, 3)), (np.int32, (0, 3))):
        rows = rng.integers(-3, 3, shape).astype(dtype)  # many equal rows among few values
        fast = stages.weld._groups(rows)
        saved, native._lib = native._lib, None
        try:
            slow = stages.weld._groups(rows)
        finally:
            native._lib = saved
        assert np.array_equal(fast, slow)
        assert all((rows[fast[i]] == rows[i]).all() and fast[i] <= i for i in range(len(rows)))


def test_segment_labels_of_a_welded_affine_chunk_are_per_vertex():
    """The viewer colours vertices by segment: a welded chunk's labels (per welded vertex) come
    back one per vertex, copies with their group's (golden v1.4 weld-affine-mean)."""
    import os
    path = os.path.join(os.path.dirname(__file__), "golden", "v1.4", "weld-affine-mean.animz")
    reader = Reader(path)
    entries = reader.chunks()
    assert entries
    for entry in entries:
        labels = reader.segment_labels(entry)
        vertices = entry.ref.meta["vertices"]
        assert labels is not None and labels.shape == (vertices,)
        frames = np.stack([np.asarray(p) for _, p in reader.frames()])
        lead = stages.weld.trajectory_groups(frames.view(np.int32))
        assert np.array_equal(labels, labels[lead]) and (lead != np.arange(vertices)).any()


def test_face_varying_normals_of_smooth_vertices_are_welded(tmp_path):
    """faceVarying normals hold each smooth vertex's normal once per corner: welded as an
    octahedral attribute chunk, within the angle bound, corners of a vertex decode alike."""
    from production_attrs import write_attrs_stage
    from pxr import Usd
    from stages.octahedral import angle_between
    src = write_attrs_stage(str(tmp_path / "s.usdc"), n=14, frames=8, extras=False)
    out = tmp_path / "s.animz"
    encode_file(src, str(out), EncodeOptions(tolerance=1e-3))
    reader = Reader(str(out))
    path = "/Root/Cloth.normals"
    chunks = reader.attribute_chunks(path)
    assert chunks and chunks[0].ref.meta["streams"][0]["codecs"][0]["id"] == "animz.weld"
    stage = Usd.Stage.Open(src)
    attr = stage.GetAttributeAtPath(path)
    idx = np.asarray(stage.GetAttributeAtPath("/Root/Cloth.faceVertexIndices").Get())
    for t, values in reader.attribute_frames(path):
        source = np.asarray(attr.Get(t), np.float64)
        assert np.degrees(angle_between(np.asarray(values, np.float64), source)).max() <= 0.5
        for v in (int(idx[5]), int(idx[40])):  # every corner of a vertex: one normal
            corners = np.flatnonzero(idx == v)
            assert len(corners) > 1 and (np.asarray(values)[corners] == np.asarray(values)[corners[0]]).all()


@pytest.mark.skipif(not native.available(), reason="native kernels not built: the numpy path is the only one")
def test_native_and_numpy_candidate_groups_agree():
    rng = np.random.default_rng(6)
    for dtype in (np.int32, np.int64):
        lattice = rng.integers(-2, 2, (7, 300, 3)).astype(dtype)
        lattice[:, 200:260] = lattice[:, 10:70]                # copies in every frame
        lattice[:, 260:] = lattice[:, 70:110]
        lattice[5, 280:] += 1                                  # ... and some that part in one frame
        candidates = np.arange(0, 300, 2)
        fast = stages.weld._candidate_groups(lattice, candidates)
        slow = stages.weld.trajectory_groups(lattice[:, candidates])
        assert np.array_equal(fast, slow) and (fast != np.arange(candidates.size)).any()


def test_copies_are_found_by_their_values_not_a_shared_lattice_point():
    """At a coarse bound near vertices share a lattice point in the probe's frames: given the
    values, only vertices equal bit for bit are candidates (cheaper); copies still weld."""
    rng = np.random.default_rng(8)
    values = rng.normal(size=(6, 400, 3)).astype(np.float32)
    values[:, 300:] = values[:, :100]                      # 100 exact copies
    lattice = np.round(values / 10).astype(np.int32)      # coarse: nearly all share a point
    by_values = weld_codes(lattice, list(values))         # the copies and their originals alone
    assert by_values is not None and int((by_values != 0).sum()) == 199
    with_lattice = weld_codes(lattice)                    # every vertex on one coarse point
    assert with_lattice is not None and int((with_lattice != 0).sum()) > 300
    fine = np.round(values * 1e4).astype(np.int32)
    assert int((weld_codes(fine, list(values)) != 0).sum()) == 100


def _rewritten(src, out, change):
    """``src`` copied to ``out`` with its first chunk's (metadata, {stream name: bytes})
    through ``change`` (a clean file: index and checksums right)."""
    import copy
    from pipeline.chunk import pack_streams, unpack_streams
    from pipeline.container import ContainerWriter
    with ContainerFile(str(src)) as f:
        extra = {k: v for k, v in f.index_meta.items() if k != "records"}
        rows = [(r.kind, r.meta, f.body(r), e) for r, e in zip(f.records, f.index_meta["records"])]
        header = f.header
    with open(out, "wb") as fh:
        writer, done = ContainerWriter(fh, header), False
        for kind, meta, body, entry in rows:
            if kind == KIND_CHUNK and not done:
                names = [s["name"] for s in meta["streams"]]
                meta, streams = change(copy.deepcopy(meta), dict(zip(names, unpack_streams(body, len(names)))))
                body, done = pack_streams([streams[s["name"]] for s in meta["streams"]]), True
            writer.append(kind, meta, body, {k: v for k, v in entry.items() if k not in ("kind", "offset", "length")})
        writer.finish(extra)


def _with_welds(codes_of_welds, codecs=None):
    """A change for ``_rewritten``: the welds stream replaced by ``codes_of_welds(codes)``
    (through ``codecs``, default its own chain)."""
    from pipeline.chain import ChainContext, encode_stream
    from stages.entropy import ZstdResidualCodec

    def change(meta, streams):
        d = next(s for s in meta["streams"] if s["name"] == "welds")
        codes = codes_of_welds(ZstdResidualCodec(19).decode(streams["welds"], None, tuple(d["shape"])).copy())
        d["shape"], d["codecs"] = list(codes.shape), codecs or d["codecs"]
        streams["welds"] = encode_stream(d["codecs"], codes, ChainContext())
        return meta, streams
    return change


GOLDEN_SPLIT = __import__("os").path.join(__import__("os").path.dirname(__file__), "golden", "v1.4", "weld-split.animz")


def _refused_by_the_cli(path, tmp_path):
    import subprocess
    import sys
    cli = [sys.executable, "-m", "pipeline.cli"]
    for args in (["frame", str(path), "2", "-o", str(tmp_path / "f.npy")], ["decode", str(path), "-o", str(tmp_path / "o.usdc")]):
        done = subprocess.run(cli + args, capture_output=True, text=True)
        assert done.returncode == 1 and done.stderr.startswith("animz: error: ") and done.stderr.count("\n") == 1, \
            done.stderr
        assert "internal error" not in done.stderr
    return done.stderr


@pytest.mark.parametrize("cut", [1, 7])
def test_a_welds_stream_shorter_than_the_mesh_is_refused(tmp_path, cut):
    """A welds stream (and its shape) of fewer entries than the chunk's vertices: one line,
    not an IndexError while the welded forest is built."""
    bad = tmp_path / "short.animz"
    _rewritten(GOLDEN_SPLIT, bad, _with_welds(lambda codes: codes[:-cut]))
    from stages.errors import FormatError
    with pytest.raises(FormatError, match="welds"):
        _frames(bad)
    _refused_by_the_cli(bad, tmp_path)


def test_a_welds_stream_of_floats_is_refused(tmp_path):
    """The welds stream holds integers: one stored as float32 (1.25 would truncate to a group
    one back) is refused, not read as the integers it rounds to."""
    def fractional(codes):
        out = codes.astype("<f4")
        out[codes > 0] += 0.25
        return out
    bad = tmp_path / "floats.animz"
    _rewritten(GOLDEN_SPLIT, bad, _with_welds(fractional, [{"id": "animz.bytes.raw", "dtype": "<f4"}]))
    from stages.errors import FormatError
    with pytest.raises(FormatError, match="welds"):
        _frames(bad)
    _refused_by_the_cli(bad, tmp_path)


@pytest.mark.parametrize("shape", [[5], [144, 2]])
def test_labels_of_a_welded_chunk_not_one_per_welded_vertex_are_refused(tmp_path, shape):
    """The viewer's segment colours of a welded affine chunk whose labels stream is not (U):
    the chunk is reported damaged (FormatError), not an IndexError expanding the labels."""
    import os
    from pipeline.chain import ChainContext, encode_stream
    from stages.entropy import ZstdResidualCodec
    from stages.errors import FormatError

    def change(meta, streams):
        d = next(s for s in meta["streams"] if s["name"] == "labels")
        labels = ZstdResidualCodec(19).decode(streams["labels"], None, tuple(d["shape"]))
        labels = labels[:int(np.prod(shape))].reshape(shape)
        d["shape"], streams["labels"] = list(shape), encode_stream(d["codecs"], labels, ChainContext())
        return meta, streams
    bad = tmp_path / "labels.animz"
    _rewritten(os.path.join(os.path.dirname(__file__), "golden", "v1.4", "weld-affine-mean.animz"), bad, change)
    reader = Reader(str(bad))
    with pytest.raises(FormatError, match="labels"):
        reader.segment_labels(reader.chunks()[0])


def test_welded_forests_are_shared_safely_between_threads():
    """The welded-forest cache is one per process: threads (a Dask worker's, a server's
    readers) that build and evict forests at once must not fail on each other's eviction
    (a KeyError between a hit and its move to the end, before the lock)."""
    import sys
    import threading
    from stages.intra import forest_from_faces
    saved = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often: the race shows within a second
    vertices = 30
    forests = [forest_from_faces(np.full(vertices // 3, 3), np.arange(vertices), vertices) for _ in range(12)]
    groups, failures = np.arange(vertices) // 2, []

    def work(k):
        try:
            for i in range(8000):
                out = stages.weld.welded_forest(forests[(7 * i + k) % len(forests)], groups, vertices // 2)
                assert out.order.size == vertices // 2
        except Exception as exc:  # noqa: BLE001  (any failure of a thread is the test's)
            failures.append(repr(exc)[:80])
    try:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(saved)
    assert failures == []
