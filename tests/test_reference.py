"""Chunks coded against earlier frames (``animz.reference``, format 1.5): a looping cycle longer
than a keyframe interval, which the single-stream baseline matches against its first loop and a
chunk alone cannot see.

Generated here (no licence-limited data): a walk cycle of P frames baked for many loops, exact
(as a looping crowd cycle is baked) or within a quarter of the bound of it (re-simulated).
"""
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

import pipeline
from motion import grid_mesh
from pipeline import peers
from pipeline.chunk import referenced_frames, references_others
from pipeline.container import KIND_CHUNK, ContainerFile, ContainerWriter
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.importers.usdwrite import write_animated_meshes
from pipeline.topology import chunk_entry
from stages.errors import CorruptChunkError
from test_floor import allowed


def looping(vertices: int, period: int, frames: int, tolerance_rel: float, jitter: float = 0.0, seed: int = 0):
    """(frames, counts, indices): one gait cycle of ``period`` frames, repeated; ``jitter``:
    uniform noise of that many tolerances on every loop after the first."""
    base, counts, idx = grid_mesh(vertices)
    rng = np.random.default_rng(seed)
    diag = float(np.linalg.norm(np.ptp(base, axis=0)))
    phase = rng.uniform(0, 2 * np.pi, len(base)) * 0.3 + 6 * base[:, 0]
    cycle = []
    for t in range(period):
        a = 2 * np.pi * t / period
        p = base.copy()
        p[:, 1] += 0.05 * diag * np.sin(a + phase)
        p[:, 2] += 0.03 * diag * np.cos(a + phase)
        cycle.append(p)
    out = np.stack([cycle[t % period] for t in range(frames)])
    if jitter:
        noise = rng.uniform(-1, 1, out.shape) * jitter * tolerance_rel * diag / np.sqrt(3)
        out[period:] += noise[period:]
    return out.astype(np.float32), counts, idx


def encode(tmp, track, tolerance_rel=None, **options):
    usd, out = os.path.join(tmp, "loop.usdc"), os.path.join(tmp, f"loop{len(os.listdir(tmp))}.animz")
    frames, counts, idx = track
    write_animated_meshes(usd, [{"path": "/Loop/Mesh", "face_counts": counts, "face_indices": idx,
                                 "frames": ((float(t), p) for t, p in enumerate(frames))}], fps=24)
    bound = {"lossless": True} if tolerance_rel is None else {"relative_tolerance": tolerance_rel}
    summary = encode_file(usd, out, EncodeOptions(**bound, **options))
    return out, summary.tracks[0].tolerance


def chunk_metas(path):
    with ContainerFile(path) as f:
        return [r.meta for r in f.records if r.kind == KIND_CHUNK]


def decoded(path):
    with pipeline.open(path) as r:
        return np.stack([p for _, p in r.frames()])


@pytest.mark.parametrize("tolerance_rel", [1e-2, 1e-3, 1e-4, None])
def test_a_loop_longer_than_an_interval_codes_its_repeats_against_the_first(tmp_path, tolerance_rel):
    track = looping(600, 24, 150, tolerance_rel or 1e-3)
    out, tolerance = encode(str(tmp_path), track, tolerance_rel, max_interval=32)
    metas = chunk_metas(out)
    assert not references_others(metas[0]) and sum(map(references_others, metas)) >= 3
    back = decoded(out)
    if tolerance is None:
        assert back.tobytes() == track[0].tobytes()
    else:
        assert np.linalg.norm(back.astype(np.float64) - track[0], axis=2).max() <= tolerance
    alone, _ = encode(str(tmp_path), track, tolerance_rel, max_interval=32, references=False)
    assert not any(map(references_others, chunk_metas(alone)))
    assert os.path.getsize(out) < 0.6 * os.path.getsize(alone), (os.path.getsize(out), os.path.getsize(alone))
    with pipeline.open(out) as r:  # a frame alone (first visits, then a chunk kept) is the frame in sequence
        times = r.times()
        for t in list(times[::7]) + list(times[3::11]):
            assert r.frame(t).tobytes() == back[int(t)].tobytes()


def test_a_near_loop_takes_the_earlier_points_within_the_bound(tmp_path):
    """Re-simulated loops differ from the first by a quarter of the bound: each point coded is
    the earlier loop's where that is within the bound of it, so the residuals are zeros."""
    track = looping(600, 24, 150, 1e-3, jitter=0.25, seed=3)
    out, tolerance = encode(str(tmp_path), track, 1e-3, max_interval=32)
    assert sum(map(references_others, chunk_metas(out))) >= 3
    assert np.linalg.norm(decoded(out).astype(np.float64) - track[0], axis=2).max() <= tolerance
    alone, _ = encode(str(tmp_path), track, 1e-3, max_interval=32, references=False)
    assert os.path.getsize(out) < 0.6 * os.path.getsize(alone)


def test_motion_that_does_not_repeat_is_coded_as_before(tmp_path):
    """No chunk is offered a base when its first frame repeats none: the same bytes as without."""
    base, counts, idx = grid_mesh(600)
    rng = np.random.default_rng(1)
    frames = (base + np.cumsum(rng.normal(0, 2e-3, (100,) + base.shape), axis=0)).astype(np.float32)
    out, _ = encode(str(tmp_path), (frames, counts, idx), 1e-3, max_interval=32)
    alone, _ = encode(str(tmp_path), (frames, counts, idx), 1e-3, max_interval=32, references=False)
    assert open(out, "rb").read() == open(alone, "rb").read()


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(period=st.sampled_from([5, 17, 24, 40]), loops=st.integers(2, 5), vertices=st.sampled_from([40, 600, 2500]),
       tolerance_rel=st.sampled_from([1e-2, 1e-3, 1e-4]), jitter=st.sampled_from([0.0, 0.2]))
def test_looping_motion_is_never_larger_than_the_single_stream_baseline(tmp_path_factory, period, loops, vertices,
                                                                        tolerance_rel, jitter, effort):
    """The baseline codes the whole shot as one stream, whose matches reach back to the first
    loop; animz starts a keyframe every interval for random access and codes the later loops
    against the first: at most 1% + the floor's allowance per chunk above the baseline."""
    assert_within_the_floor(tmp_path_factory, period, loops, vertices, tolerance_rel, jitter, effort)


def assert_within_the_floor(tmp_path_factory, period, loops, vertices, tolerance_rel, jitter, effort):
    track = looping(vertices, period, period * loops + 3, tolerance_rel, jitter)
    tmp = str(tmp_path_factory.mktemp("loop"))
    out, tolerance = encode(tmp, track, tolerance_rel, effort=effort)
    baseline = peers.delta_zstd(track[0].astype(np.float64), tolerance)[0]
    with ContainerFile(out) as f:
        structure = f.records[0].offset + sum(r.end - r.offset for r in f.records if r.kind != KIND_CHUNK)
        chunks = sum(r.kind == KIND_CHUNK for r in f.records)
    assert os.path.getsize(out) <= allowed(baseline, structure, chunks), (os.path.getsize(out), baseline, structure)


def test_a_loop_longer_than_an_interval_is_coded_against_several_chunks(tmp_path):
    """A 100-frame cycle in 64-frame intervals: a later chunk's frames lie in two earlier
    chunks (one of which was itself offered a repeat and kept on its own), each frame coded
    against the one it repeats."""
    track = looping(600, 100, 303, 1e-3)
    out, tolerance = encode(str(tmp_path), track, 1e-3)
    metas = chunk_metas(out)
    firsts = [m["first"] for m in metas]
    spans = [{max(i for i, f in enumerate(firsts) if f <= frame) for frame in referenced_frames(m)}
             for m in metas if references_others(m)]
    assert any(len(s) >= 2 for s in spans), spans
    assert not any(references_others(metas[i]) for s in spans for i in s)  # bases only
    from pipeline.inspect import describe
    assert describe(out)["tracks"][0]["referencing_chunks"] == len(spans) >= 2
    back = decoded(out)
    assert np.linalg.norm(back.astype(np.float64) - track[0], axis=2).max() <= tolerance
    alone, _ = encode(str(tmp_path), track, 1e-3, references=False)
    assert os.path.getsize(out) < 0.6 * os.path.getsize(alone), (os.path.getsize(out), os.path.getsize(alone))


def test_a_long_loop_keeps_its_first_cycle_as_bases(tmp_path):
    """24 loops of a 50-frame cycle in 16-frame intervals (75 chunks): after the first cycle's
    four chunks every chunk is coded against them, however many chunks the encoder has kept
    (it kept 16, the first cycle dropped first: 143,445 bytes against 74,222)."""
    track = looping(300, 50, 1200, 1e-3)
    out, tolerance = encode(str(tmp_path), track, 1e-3, max_interval=16)
    metas = chunk_metas(out)
    alone = [m["first"] for m in metas if not references_others(m)]
    assert len(metas) == 75 and alone == [0, 16, 32, 48], alone
    assert np.linalg.norm(decoded(out).astype(np.float64) - track[0], axis=2).max() <= tolerance


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(period=st.sampled_from([70, 100, 150]), loops=st.integers(2, 3), vertices=st.sampled_from([40, 600, 2500]),
       tolerance_rel=st.sampled_from([1e-2, 1e-3, 1e-4]), jitter=st.sampled_from([0.0, 0.2]))
@example(period=100, loops=3, vertices=2500, tolerance_rel=1e-2, jitter=0.0)
def test_a_loop_longer_than_an_interval_is_never_larger_than_the_baseline(tmp_path_factory, period, loops, vertices,
                                                                        tolerance_rel, jitter, effort):
    """As above, with cycles longer than the 64-frame interval: a later chunk repeats frames of
    two earlier ones (a 100-frame cycle of 2,500 vertices at 1e-2 was 1.61x the baseline when
    chunks were coded against the latest base alone)."""
    assert_within_the_floor(tmp_path_factory, period, loops, vertices, tolerance_rel, jitter, effort)


def test_the_bases_taken_cover_the_most_probe_frames():
    from pipeline.references import covering
    a, b, c = ({"first": f} for f in (0, 64, 128))
    # b repeats what a does; c the frames a misses: a, then c
    offers = [(a, (True, True, True, False, False)), (b, (True, True, True, False, False)),
              (c, (False, False, False, True, True))]
    assert covering(offers) == [a, c]
    assert covering([(b, (True, False)), (a, (True, False))]) == [b]  # nothing more to cover: one
    assert covering([]) == []


def test_the_encoder_keeps_the_latest_chunks_and_those_offered_before():
    from pipeline.references import MAX_KEPT, RECENT, kept
    chunks = [{"first": 64 * i, "offered": i in (0, 2)} for i in range(10)]
    assert [c["first"] // 64 for c in kept(chunks)] == [0, 2] + list(range(10 - RECENT, 10))
    many = [{"first": i, "offered": True} for i in range(40)]
    assert kept(many) == many[-MAX_KEPT:]
    # over the cap, those that may not be bases go first: a loop's first cycle stays
    cycles = [{"first": i, "offered": True, "certain": i < 3, "signature": np.zeros((2, 2, 3))} for i in range(40)]
    assert [c["first"] for c in kept(cycles)] == [0, 1, 2] + list(range(40 - MAX_KEPT + 3, 40))


@pytest.mark.parametrize("period, interval", [(24, 32), (50, 16)])
def test_workers_write_the_same_bytes(tmp_path, period, interval):
    """Threads code chunks out of order; an offered chunk waits for the chunks it is offered,
    some of them offered chunks being coded (a cycle of 50 frames in intervals of 16)."""
    track = looping(2500, period, 150, 1e-3)
    one, _ = encode(str(tmp_path), track, 1e-3, max_interval=interval)
    assert sum(map(references_others, chunk_metas(one))) >= 3
    usd = os.path.join(str(tmp_path), "loop.usdc")
    two = os.path.join(str(tmp_path), "two.animz")
    encode_file(usd, two, EncodeOptions(relative_tolerance=1e-3, max_interval=interval), workers=2)
    assert open(one, "rb").read() == open(two, "rb").read()


def test_a_dask_cluster_writes_the_same_bytes(tmp_path):
    """Each offered chunk's task receives the records of the chunks it is offered."""
    distributed = pytest.importorskip("distributed")
    track = looping(600, 50, 150, 1e-3)
    one, _ = encode(str(tmp_path), track, 1e-3, max_interval=16)
    metas = chunk_metas(one)
    assert sum(map(references_others, metas)) >= 3
    usd, two = os.path.join(str(tmp_path), "loop.usdc"), os.path.join(str(tmp_path), "dask.animz")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        encode_file(usd, two, EncodeOptions(relative_tolerance=1e-3, max_interval=16), scheduler=cluster.scheduler_address)
    assert open(one, "rb").read() == open(two, "rb").read()


def _rewritten(src, dst, edit):
    """``src`` with each chunk's metadata passed through ``edit`` (the records rewritten, so
    their checksums hold)."""
    with ContainerFile(src) as f, open(dst, "wb") as fh:
        w = ContainerWriter(fh, f.header)
        for r in f.records:
            if r.kind in (KIND_CHUNK,):
                meta = edit(dict(r.meta))
                w.append(r.kind, meta, f.body(r), chunk_entry(meta["track"], meta["first"], meta["times"]))
            elif r.kind != 4:  # the index is written by finish
                w.append(r.kind, r.meta, f.body(r), None)
        w.finish()
    return dst


def _reframed(meta, frames):
    streams = []
    for s in meta["streams"]:
        codecs = [dict(c, frames=frames(c["frames"])) if c.get("id") in ("reference", "animz.reference") else c
                  for c in s["codecs"]]
        streams.append({**s, "codecs": codecs})
    return {**meta, "streams": streams}


def test_a_reference_the_reader_cannot_follow_is_a_corrupt_chunk(tmp_path):
    track = looping(600, 24, 150, 1e-3)
    out, _ = encode(str(tmp_path), track, 1e-3, max_interval=32)
    metas = chunk_metas(out)
    later = [m for m in metas if references_others(m)][-1]
    own = later["first"]
    cases = {
        "ahead": lambda m: _reframed(m, lambda fs: [own] * len(fs)) if m["first"] == own else m,
        "chained": lambda m: _reframed(m, lambda fs: [own - 1] * len(fs)) if m["first"] == own else m,
    }
    for name, edit in cases.items():
        bad = _rewritten(out, str(tmp_path / f"{name}.animz"), edit)
        with pipeline.open(bad) as r:
            assert r.frame(r.times()[0]).shape == (track[0].shape[1], 3)  # the other chunks read
            with pytest.raises(CorruptChunkError, match="coded against frame"):
                r.frame(float(own + 1))
            with pytest.raises(CorruptChunkError):
                list(r.frames())
    assert all(f < own for f in referenced_frames(later))


@pytest.mark.parametrize("jitter", [0.0, 0.25])
def test_the_kernels_decode_what_the_numpy_codecs_do(tmp_path, jitter):
    """An exact repeat (every residual zero: its referenced points requantised) and a near one
    (the kernel adds each referenced point's lattice value), all frames and each frame alone."""
    from stages import native
    if not native.available():
        pytest.skip("native kernels not built")
    out, _ = encode(str(tmp_path), looping(600, 24, 150, 1e-3, jitter=jitter, seed=2), 1e-3, max_interval=32)
    fast = decoded(out)
    with pipeline.open(out) as r:
        times = r.times()[::5]
    alone = []
    for t in times:  # a new reader each: every one a frame alone (a first visit)
        with pipeline.open(out) as r:
            alone.append(r.frame(t).tobytes())
    saved, native._lib = native._lib, None
    try:
        slow = decoded(out)
    finally:
        native._lib = saved
    assert fast.tobytes() == slow.tobytes()
    assert alone == [slow[int(t)].tobytes() for t in times]


def test_no_references_from_the_command_line_and_the_run_config(tmp_path):
    """``--no-references`` (run config ``"references": false``): every chunk decodes alone."""
    import json
    from click.testing import CliRunner
    from pipeline.batch import load_config, run_batch
    from pipeline.cli import main
    encode(str(tmp_path), looping(600, 24, 150, 1e-3), 1e-3, max_interval=32)
    usd = str(tmp_path / "loop.usdc")
    for flag, referencing in (("--references", True), ("--no-references", False)):
        out = str(tmp_path / f"cli{flag}.animz")
        result = CliRunner().invoke(main, ["encode", usd, "-o", out, "-q", "--max-interval", "32", flag])
        assert result.exit_code == 0, result.output
        assert any(map(references_others, chunk_metas(out))) == referencing
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    os.link(usd, src / "loop.usdc")
    config = tmp_path / "run.json"
    config.write_text(json.dumps({"max_interval": 32, "references": False}))
    run_batch(str(src), str(dst), load_config(str(config)))
    assert not any(map(references_others, chunk_metas(str(dst / "loop.animz"))))


def test_a_damaged_base_is_named_by_the_chunks_coded_against_it(tmp_path):
    """A flipped byte in the base: it fails its checksum, and each chunk coded against it is
    reported in one line naming the base's frames; no frame of them decodes."""
    from pipeline.inspect import verify_file
    out, _ = encode(str(tmp_path), looping(600, 24, 150, 1e-3), 1e-3, max_interval=32)
    data = bytearray(open(out, "rb").read())
    with pipeline.open(out) as r:
        base = r.chunks(r.tracks[0])[0]
        later = [e for e in r.chunks(r.tracks[0]) if references_others(r._meta(e))]
    data[base.ref.body_offset + base.ref.body_length // 2] ^= 0x10
    bad = tmp_path / "bad.animz"
    bad.write_bytes(bytes(data))
    report = verify_file(str(bad))
    assert len(report["bad"]) == 1 + len(later)
    with pipeline.open(str(bad)) as r:
        with pytest.raises(CorruptChunkError, match=r"coded against frames 0\.\.\d+, whose chunk does not decode "
                                                    r"\(.*fails its checksum\)$"):
            r.frame(float(later[0].first + 1))


def test_a_reader_without_a_cache_decodes_chunks_coded_against_others(tmp_path):
    """``cache_chunks=0`` (the viewer's readers): the base's frames are decoded for each use."""
    out, _ = encode(str(tmp_path), looping(600, 24, 150, 1e-3), 1e-3, max_interval=32)
    back = decoded(out)
    from pipeline.decoder import Reader
    with Reader(out, cache_chunks=0) as r:
        assert np.stack([p for _, p in r.frames()]).tobytes() == back.tobytes()
        later = [e for e in r.chunks(r.tracks[0]) if references_others(r._meta(e))][0]
        assert r.decode(later).tobytes() == back[later.first:later.first + len(later.times)].tobytes()


def test_a_lattice_other_than_the_quantisers_is_refused(tmp_path):
    """The kernels read the step from the quantiser, numpy from ``lattice``: they must agree."""
    out, _ = encode(str(tmp_path), looping(600, 24, 150, 1e-3), 1e-3, max_interval=32)

    def doubled(meta):
        streams = []
        for s in meta["streams"]:
            codecs = [dict(c, lattice=dict(c["lattice"], step=2 * c["lattice"]["step"]))
                      if c.get("id") in ("reference", "animz.reference") else c for c in s["codecs"]]
            streams.append({**s, "codecs": codecs})
        return {**meta, "streams": streams}
    bad = _rewritten(out, str(tmp_path / "lattice.animz"), doubled)
    with pipeline.open(bad) as r:
        later = [e for e in r.chunks(r.tracks[0]) if references_others(r._meta(e))][0]
        with pytest.raises(CorruptChunkError, match="must follow the quantiser its lattice names"):
            r.frame(float(later.first + 1))


def test_requantised_points_are_those_of_the_general_path():
    """All residuals zero: float32(q * step) with q = rint(x / step) through int64 (+0.0 where
    rint gives -0.0), as the kernel that adds residuals gives."""
    from stages import native
    if not native.available():
        pytest.skip("native kernels not built")
    step = 0.01
    x = np.array([[-0.004, 0.0, 0.004], [-0.0, 1.2345, -7.005]], np.float32)
    out = native.requantize([x], step)[0]
    expected = (np.rint(x.astype(np.float64) / step).astype(np.int64) * step).astype(np.float32)
    assert out.tobytes() == expected.tobytes() and not np.signbit(out[0, 0])
