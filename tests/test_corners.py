"""Face indices as corner copies (format 1.6 topology records): exact round trips on any
faces, the smaller of the two codings kept, corrupt symbols refused in one line."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.topology import faces_part, topology_body, topology_from_body, topology_record
from stages.corners import WINDOWS, corner_indices, corner_symbols
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError
from stages.read import Topology


def strip_faces(rows: int, cols: int, seed: int = 0) -> Topology:
    """Triangles of a grid in row order, each sharing an edge with the one before, its
    vertices numbered at random (as a mesh's numbering need not follow its faces)."""
    idx = np.random.default_rng(seed).permutation(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tris = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], 2).reshape(-1)
    return Topology(face_counts=np.full(tris.size // 3, 3, np.int32), face_indices=tris.astype(np.int32))


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), corners=st.integers(0, 400), vertices=st.integers(1, 2**31 - 1),
       window=st.sampled_from(WINDOWS + (1, 300)), local=st.booleans())
def test_corner_copies_round_trip(seed, corners, vertices, window, local):
    rng = np.random.default_rng(seed)
    if local:  # indices near each other, many repeats: most corners copies
        idx = np.clip(np.cumsum(rng.integers(-3, 4, corners)) + vertices // 2, 0, vertices - 1)
    else:
        idx = rng.integers(0, vertices, corners)
    symbols, deltas = corner_symbols(idx, window)
    assert symbols.min(initial=0) >= 0 and symbols.max(initial=0) <= window
    back = corner_indices(symbols, deltas)
    assert back.dtype == np.int64 and np.array_equal(back, idx)
    copies = symbols > 0  # a copy names the last corner with its index
    at = np.flatnonzero(copies)
    assert np.array_equal(idx[at - symbols[copies]], idx[at])


def test_a_long_chain_of_copies_resolves():
    """One vertex at every corner (chains as long as the faces): pointer doubling's worst."""
    idx = np.zeros(100_003, np.int64)
    symbols, deltas = corner_symbols(idx, 16)
    assert deltas.tolist() == [0] and np.array_equal(corner_indices(symbols, deltas), idx)


@pytest.mark.parametrize("symbols, deltas, match", [
    ([0, 2, 1], [5], "before the first"),
    ([1], [], "before the first"),
    ([0, -1], [5], "before the first"),
    ([0, 1, 0], [5], "disagree"),
    ([0, 1], [5, 6], "disagree"),
])
def test_corrupt_symbols_are_a_format_error(symbols, deltas, match):
    with pytest.raises(FormatError, match=match):
        corner_indices(np.array(symbols), np.array(deltas))


def test_a_strip_is_smaller_as_corner_copies_and_decodes_the_same():
    topology = strip_faces(40, 50)
    legacy = topology_body(topology, 19)
    body, extra = faces_part(topology, 19, WINDOWS)
    assert "corners" in extra and len(body) < 0.8 * len(legacy)
    meta = {"faces": topology.face_counts.size, "indices": topology.face_indices.size, **extra}
    back = topology_from_body(meta, body)
    assert np.array_equal(back.face_indices, topology.face_indices)
    assert np.array_equal(back.face_counts, topology.face_counts)
    assert back.digest == topology.digest


def test_without_windows_or_gain_the_record_stays_format_1_0():
    """A single triangle: the 1.0 stream is smaller, the record has no ``corners`` (readers
    before 1.6 decode it); no windows: the 1.0 stream."""
    one = Topology(face_counts=np.array([3], np.int32), face_indices=np.array([0, 1, 2], np.int32))
    assert faces_part(one, 19, WINDOWS) == (topology_body(one, 19), {})
    strip = strip_faces(10, 10)
    assert faces_part(strip, 19, ()) == (topology_body(strip, 19), {})
    meta, body, _ = topology_record(0, 0, one, 19, windows=WINDOWS)
    assert "corners" not in meta


def test_polygons_and_a_forest_after_the_faces(monkeypatch):
    """Quads and n-gons (counts other than 3), and the stored forest's stream after the two
    corner streams: each part found by its length."""
    import pipeline.topology as topology_mod
    from pipeline.topology import forest_for, stored_forest
    rng = np.random.default_rng(5)
    grid = rng.permutation(30 * 30).reshape(30, 30)
    quads = np.stack([grid[:-1, :-1], grid[:-1, 1:], grid[1:, 1:], grid[1:, :-1]], -1).reshape(-1, 4)
    counts = np.full(len(quads), 4, np.int32)
    counts[::7] = 3  # some faces lose a corner, one gains three
    faces = [q[:c] for q, c in zip(quads, counts)]
    faces[5] = np.concatenate([faces[5], rng.integers(0, 900, 3)])
    counts[5] = faces[5].size
    topology = Topology(face_counts=counts, face_indices=np.concatenate(faces).astype(np.int32))
    monkeypatch.setattr(topology_mod, "STORED_FOREST_VERTICES", 1)
    forest = forest_for(topology, 900)
    meta, body, _ = topology_record(0, 0, topology, 19, forest, WINDOWS)
    assert "corners" in meta and "forest" in meta
    back = topology_from_body(meta, body)
    assert back.digest == topology.digest
    kept = stored_forest(meta, body, 900, None)
    assert np.array_equal(kept.order, forest.order) and np.array_equal(kept.parent, forest.parent)


def test_a_corners_length_past_the_body_is_refused():
    topology = strip_faces(10, 10)
    meta, body, _ = topology_record(0, 0, topology, 19, windows=WINDOWS)
    bad = dict(meta, corners={"bytes": len(body) + 1})
    with pytest.raises(FormatError, match="shorter than its corner symbols"):
        topology_from_body(bad, body)
    short = dict(meta, corners={"bytes": meta["corners"]["bytes"] - 1})  # the streams cut wrong
    with pytest.raises(FormatError):
        topology_from_body(short, body)


def test_the_efforts_write_corner_copies(tmp_path):
    """Every effort writes corner copies where they pay, and every file decodes to its
    source's faces (the digest) and to the points of the same file written without them."""
    import pipeline
    import pipeline.topology as topology_mod
    from pipeline.encoder import EncodeOptions, encode_file
    from helpers import shuffled_stage
    src = shuffled_stage(str(tmp_path / "shuffled.usdc"), nx=30, ny=20, frames=4)
    for effort in ("fast", "default", "best"):
        out = str(tmp_path / f"{effort}.animz")
        encode_file(src, out, EncodeOptions(relative_tolerance=1e-3, effort=effort))
        with pipeline.open(out) as r:
            ref = [x for x in r.records if x.kind == 2][0]
            assert "corners" in ref.meta
            assert r.topology(r.times()[0]).digest == ref.meta["digest"]
            frames = [p.tobytes() for _, p in r.frames()]
        saved = topology_mod.faces_part
        topology_mod.faces_part = lambda topology, level=19, windows=(): saved(topology, level, ())
        try:
            encode_file(src, out, EncodeOptions(relative_tolerance=1e-3, effort=effort))
        finally:
            topology_mod.faces_part = saved
        with pipeline.open(out) as r:
            assert "corners" not in [x for x in r.records if x.kind == 2][0].meta
            assert [p.tobytes() for _, p in r.frames()] == frames


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_a_damaged_corners_record_is_refused_or_decodes_valid_faces(data):
    """Bytes of a corners record flipped, cut or its lengths changed (what a forged file or
    a writer's bug could hold): a FormatError, or faces the record's checks accept, never
    another exception (the digest then tells the reader it is not the record's topology)."""
    topology = strip_faces(12, 9, seed=data.draw(st.integers(0, 3)))
    meta, body, _ = topology_record(0, 0, topology, 3, windows=(16,))
    assert "corners" in meta
    raw = bytearray(body)
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    raw = raw[:data.draw(st.integers(1, len(raw)))]
    meta = dict(meta, corners={"bytes": data.draw(st.integers(1, len(body) + 2))},
                indices=data.draw(st.sampled_from([meta["indices"], meta["indices"] + 1, 0])))
    try:
        back = topology_from_body(meta, bytes(raw))
    except FormatError:
        return
    assert back.face_counts.min(initial=1) >= 1 and back.face_counts.sum() == meta["indices"]
    assert back.face_indices.min(initial=0) >= 0


def test_counts_that_wrap_their_sum_are_refused():
    """Face counts near 2^62 each >= 1 whose int64 sum wraps to the record's index count (and
    which int32 would truncate to 0 or less): refused, on both codings."""
    codec = ZstdResidualCodec(3)
    counts = np.array([2**62 + 2**31, 2**62 - 2**31, 2**62, 2**62, 3], np.int64)  # sum wraps to 3
    assert int(np.sum(counts)) == 3
    plain = {"faces": 5, "indices": 3}
    with pytest.raises(FormatError, match="invalid faces"):
        topology_from_body(plain, codec.encode(np.concatenate([counts - 3, [0, 1, 1]])))
    head = codec.encode(np.concatenate([counts - 3, [0, 0, 0]]))
    with pytest.raises(FormatError, match="invalid faces"):
        topology_from_body(dict(plain, corners={"bytes": len(head)}), head + codec.encode(np.array([0, 1, 1])))
