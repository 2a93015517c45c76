"""Stored spanning forests (format 1.2, topology record key ``forest``): written for large
meshes, read instead of rebuilding the forest, checked, and optional (files without one, and
readers that ignore it, decode the same frames)."""
from __future__ import annotations

import dataclasses
import os
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import pipeline
import pipeline.topology as topology_mod
from helpers import make_stage
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.topology import (_forest_from_values, forest_body, forest_for, forest_from_body, topology_from_body,
                               topology_record)
from stages import native
from stages.entropy import ZstdResidualCodec
from stages.errors import CorruptChunkError, FormatError
from stages.read import Topology

OPTIONS = EncodeOptions(relative_tolerance=1e-3, max_interval=6)


def _encode(tmp_path, name, stored: bool, monkeypatch, src=None, options=OPTIONS):
    """One small stage encoded with the forest stored (threshold lowered) or not."""
    src = src or make_stage(str(tmp_path / "walk.usdc"), frames=12, tracks=1, nx=10, ny=8)
    monkeypatch.setattr(topology_mod, "STORED_FOREST_VERTICES", 1 if stored else 10**9)
    out = str(tmp_path / name)
    encode_file(src, out, options)
    return src, out


def _topology_refs(reader):
    return [r for r in reader.records if r.kind == 2]


def test_stored_forest_decodes_the_frames_of_the_rebuilt_one(tmp_path, monkeypatch):
    src, plain = _encode(tmp_path, "plain.animz", False, monkeypatch)
    _, stored = _encode(tmp_path, "stored.animz", True, monkeypatch, src)
    with pipeline.open(plain) as a, pipeline.open(stored) as b:
        assert all("forest" not in r.meta for r in _topology_refs(a))
        assert all("forest" in r.meta for r in _topology_refs(b))
        track = a.tracks[0]
        assert [(t, p.tobytes()) for t, p in a.frames(track=track)] == \
            [(t, p.tobytes()) for t, p in b.frames(track=track)]
        for t in a.times(track)[::-1]:  # single frames, cold reader each time
            with pipeline.open(plain) as x, pipeline.open(stored) as y:
                assert x.frame(t, track).tobytes() == y.frame(t, track).tobytes()
        meta = b.chunks(track)[0].ref.meta
        kept, rebuilt = b._forest(meta), forest_for(a.topology(a.times(track)[0], track), meta["vertices"])
        assert kept.faces_loader is not None  # read from the record, not rebuilt
        assert np.array_equal(kept.order, rebuilt.order) and np.array_equal(kept.parent, rebuilt.parent)
        assert [lv.tolist() for lv in kept.levels] == [lv.tolist() for lv in rebuilt.levels]
        for x, y in zip(kept.native_neighbours, rebuilt.native_neighbours):  # mean mode: faces loaded on demand
            assert np.array_equal(np.sort(x), np.sort(y))
        assert b.topology(b.times(track)[0], track).digest == a.topology(a.times(track)[0], track).digest
    # what the forest costs: its stream and its metadata key, nothing else changes
    assert os.path.getsize(stored) > os.path.getsize(plain)


def test_small_meshes_store_no_forest(tmp_path):
    src = make_stage(str(tmp_path / "walk.usdc"), frames=4, tracks=1)
    out = str(tmp_path / "walk.animz")
    encode_file(src, out, OPTIONS)
    with pipeline.open(out) as r:
        assert all("forest" not in ref.meta for ref in _topology_refs(r))


def _topology(vertices=40, faces=30, seed=0):
    rng = np.random.default_rng(seed)
    counts = rng.integers(3, 6, size=faces).astype(np.int32)
    idx = rng.integers(0, vertices, size=int(counts.sum())).astype(np.int32)
    return Topology(face_counts=counts, face_indices=idx)


def test_a_reader_ignoring_the_forest_key_still_reads_the_faces(monkeypatch):
    """animz 0.2 reads the topology body as one zstd frame and leaves what follows it."""
    topo = _topology()
    monkeypatch.setattr(topology_mod, "STORED_FOREST_VERTICES", 1)
    meta, body, _ = topology_record(0, 0, topo, forest=forest_for(topo, 40))
    assert meta["forest"]["bytes"] < len(body)
    old_meta = {k: v for k, v in meta.items() if k != "forest"}
    for m in (meta, old_meta):
        back = topology_from_body(m, body)
        assert np.array_equal(back.face_counts, topo.face_counts) and np.array_equal(back.face_indices, topo.face_indices)


def _values(forest):
    return ZstdResidualCodec(19).decode(forest_body(forest), None, (len(forest.levels) + 2 * forest.order.size,))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), vertices=st.integers(1, 80), faces=st.integers(0, 60), flip=st.integers(0, 10**6))
def test_stored_forest_round_trips_and_corruption_is_refused_alike(seed, vertices, faces, flip):
    topo = _topology(vertices, faces, seed)
    forest = forest_for(topo, vertices)
    meta = {"vertices": vertices, "levels": len(forest.levels)}
    back = forest_from_body(meta, forest_body(forest), None)
    assert np.array_equal(back.order, forest.order) and np.array_equal(back.parent, forest.parent)
    values = _values(forest)
    bad = values.copy()
    bad[flip % bad.size] += 1 + flip % 3  # any change breaks a permutation, a level or a parent
    numpy_verdict = _forest_from_values(bad, len(forest.levels), vertices)
    if native.available():
        native_verdict = native.forest_from_stream(bad, len(forest.levels), vertices)
        assert (native_verdict is None) == (numpy_verdict is None)
        if native_verdict is not None:
            assert all(np.array_equal(x, y) for x, y in zip(native_verdict, numpy_verdict))
    if numpy_verdict is not None:  # still a valid forest (e.g. two roots swapped): kernels stay in bounds
        order, parent, ends = numpy_verdict
        assert sorted(order.tolist()) == list(range(vertices))


def test_a_corrupt_stored_forest_is_a_one_line_error(tmp_path, monkeypatch):
    """A forest stream that passes its record's checksum but is no forest (a writer's bug or
    a forged file): refused when the chunk is read, never handed to the kernels."""
    bogus = lambda forest, level=19: ZstdResidualCodec(level).encode(np.zeros(len(forest.levels) + 2 * forest.order.size, np.int64))
    monkeypatch.setattr(topology_mod, "forest_body", bogus)
    _, stored = _encode(tmp_path, "stored.animz", True, monkeypatch)
    with pipeline.open(stored) as r:
        with pytest.raises(CorruptChunkError, match="stored forest"):
            r.frame(r.times()[0])


def test_numpy_and_native_stored_forests_agree(tmp_path, monkeypatch):
    _, stored = _encode(tmp_path, "stored.animz", True, monkeypatch)
    with pipeline.open(stored) as r:
        fast = [(t, p.tobytes()) for t, p in r.frames()]
    monkeypatch.setattr(native, "_lib", None)
    with pipeline.open(stored) as r:
        assert [(t, p.tobytes()) for t, p in r.frames()] == fast


def test_verify_reports_a_stored_forest_that_is_not_the_faces_one(tmp_path, monkeypatch):
    """Well-formed but wrong (every level reversed is still a forest the kernels accept)."""
    from pipeline.inspect import verify_file
    _, good = _encode(tmp_path, "good.animz", True, monkeypatch)
    assert verify_file(good)["bad"] == []
    real = topology_mod.forest_body

    def swapped(forest, level=19):  # two roots exchanged: still well formed, not the faces' forest
        order = forest.order.copy()
        order[[0, 1]] = order[[1, 0]]
        return real(type(forest)(order=order, parent=forest.parent, levels=(order[:len(forest.levels[0])],)
                                 + forest.levels[1:]))
    monkeypatch.setattr(topology_mod, "forest_body", swapped)
    _, wrong = _encode(tmp_path, "wrong.animz", True, monkeypatch)
    assert any("not the faces' spanning forest" in b for b in verify_file(wrong)["bad"])


def test_mean_mode_chunks_read_the_faces_behind_a_stored_forest(tmp_path, monkeypatch):
    """The rounded-mean spatial mode needs the edge graph: loaded from the faces on first use."""
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
    from make_golden import forced_plan
    from pipeline import chunk as chunk_mod
    from stages.layout import ResidualLayout
    monkeypatch.setattr(chunk_mod, "_best_plan", forced_plan("delta", "mean", ResidualLayout()))
    best = dataclasses.replace(OPTIONS, effort="best")  # the forced plan stands in for its search
    src, plain = _encode(tmp_path, "plain.animz", False, monkeypatch, options=best)
    _, stored = _encode(tmp_path, "stored.animz", True, monkeypatch, src, options=best)
    with pipeline.open(plain) as a, pipeline.open(stored) as b:
        modes = {c["mode"] for e in b.chunks() for c in e.ref.meta["streams"][0]["codecs"] if "mode" in c}
        assert modes == {"mean"}
        assert [(t, p.tobytes()) for t, p in a.frames()] == [(t, p.tobytes()) for t, p in b.frames()]
    for t in (a.times()[-1], a.times()[3]):
        with pipeline.open(plain) as x, pipeline.open(stored) as y:
            assert x.frame(t).tobytes() == y.frame(t).tobytes()


def _bomb(values: int) -> bytes:
    """A few kilobytes of zstd that expand to a residual stream of ``values`` zeros."""
    import zstandard
    cobj = zstandard.ZstdCompressor(level=1).compressobj(size=1 + 8 * values)
    parts, left, zeros = [cobj.compress(b"\x08")], 8 * values, bytes(1 << 22)
    while left:
        parts.append(cobj.compress(zeros[:min(left, len(zeros))]))
        left -= min(left, len(zeros))
    return b"".join(parts + [cobj.flush()])


def test_a_forest_with_more_levels_than_vertices_is_refused_before_it_is_decompressed(monkeypatch):
    """levels is bounded by the schema alone (10^9): a small stream declaring that many values
    must not be inflated (gigabytes) before the verdict that no forest has more levels than vertices."""
    class NoDecode:
        def decode(self, *args):
            raise AssertionError("the stream was decompressed")
    monkeypatch.setattr(topology_mod, "_CODEC", NoDecode())
    with pytest.raises(FormatError, match="more levels than vertices"):
        forest_from_body({"vertices": 40, "levels": 41, "bytes": 1}, _bomb(10), None)


def _rewrite_forest(path: str, out: str, change) -> None:
    """``path`` copied to ``out`` with each topology record's (meta, body) through ``change``."""
    from pipeline.container import KIND_TOPOLOGY, ContainerFile, ContainerWriter
    with ContainerFile(path) as f:
        extra = {k: v for k, v in f.index_meta.items() if k != "records"}
        rows = [(r.kind, r.meta, f.body(r), e) for r, e in zip(f.records, f.index_meta["records"])]
        header = f.header
    with open(out, "wb") as fh:
        w = ContainerWriter(fh, header)
        for kind, meta, body, entry in rows:
            if kind == KIND_TOPOLOGY:
                meta, body = change(dict(meta, forest=dict(meta["forest"])), body)
            w.append(kind, meta, body, {k: v for k, v in entry.items() if k not in ("kind", "offset", "length")})
        w.finish(extra)


def test_verify_does_not_inflate_a_forest_no_chunk_reads(tmp_path, monkeypatch):
    """A stored forest over more vertices than any chunk of its track has is ignored when
    decoding; verify reports it without decompressing what it declares (10^9 vertices)."""
    from pipeline.inspect import verify_file
    _, good = _encode(tmp_path, "good.animz", True, monkeypatch)

    def huge(meta, body):
        faces = body[:len(body) - meta["forest"]["bytes"]]
        stream = _bomb(10)
        meta["forest"].update(vertices=10**9, levels=1, bytes=len(stream))
        return meta, faces + stream
    bad = str(tmp_path / "bad.animz")
    _rewrite_forest(good, bad, huge)
    inflated = []
    real = topology_mod.forest_from_body
    monkeypatch.setattr(topology_mod, "forest_from_body", lambda m, *a: inflated.append(m) or real(m, *a))
    problems = verify_file(bad)["bad"]
    assert any("no chunk" in p for p in problems) and inflated == []


def test_forest_sizes_written_as_integral_floats_read_as_integers(tmp_path, monkeypatch):
    """JSON Schema's integers include 3.0 (and the schema check passes it): the forest's
    sizes then index and allocate as the integers they are, like the faces' counts do."""
    from pipeline.inspect import verify_file
    _, good = _encode(tmp_path, "good.animz", True, monkeypatch)

    def floats(meta, body):
        meta["forest"] = {k: float(v) for k, v in meta["forest"].items()}
        return meta, body
    odd = str(tmp_path / "floats.animz")
    _rewrite_forest(good, odd, floats)
    with pipeline.open(good) as a, pipeline.open(odd) as b:
        assert [p.tobytes() for _, p in a.frames()] == [p.tobytes() for _, p in b.frames()]
        assert b._forest(b.chunks()[0].ref.meta).faces_loader is not None  # the stored one
    assert verify_file(odd)["bad"] == []


def test_a_topology_body_that_does_not_decode_is_named_in_the_error(tmp_path, monkeypatch):
    """`animz decode` reads the faces outside any chunk: the one-line error still names the
    file and the record (a forest longer than the body, faces cut short by its size)."""
    _, good = _encode(tmp_path, "good.animz", True, monkeypatch)
    bad = str(tmp_path / "bad.animz")
    for size in (lambda meta, body: len(body) + 1, lambda meta, body: meta["forest"]["bytes"] + 1):
        _rewrite_forest(good, bad, lambda meta, body: (dict(meta, forest=dict(meta["forest"], bytes=size(meta, body))), body))
        with pipeline.open(bad) as r:
            with pytest.raises(FormatError, match=rf"^{re.escape(bad)}: topology 0: "):
                r.topology(r.times()[0])


@pytest.mark.parametrize("effort", ["fast", "default", "best"])
def test_the_stored_forest_is_at_the_efforts_topology_level(tmp_path, monkeypatch, effort):
    """The forest stream at the effort's topology level (fast 3), as the faces: 19 cost a fast
    encode of the 100k-vertex crowd 4% of its time for bytes 3 gives within a few per cent."""
    from pipeline.choices import TOPOLOGY_LEVELS
    _, stored = _encode(tmp_path, f"{effort}.animz", True, monkeypatch,
                        options=dataclasses.replace(OPTIONS, effort=effort))
    with pipeline.open(stored) as r:
        ref = _topology_refs(r)[0]
        body, size = r._file.body(ref), ref.meta["forest"]["bytes"]
        forest = forest_for(r.topology(r.times()[0]), ref.meta["forest"]["vertices"])
    assert body[len(body) - size:] == forest_body(forest, TOPOLOGY_LEVELS[effort])
    if effort == "fast":  # the level shows in the bytes: not what 19 writes
        assert body[len(body) - size:] != forest_body(forest, 19)
