"""Encode -> decode round trips: error bound, lossless, random access, USD round trip."""
import numpy as np
import pytest
from pxr import Usd, UsdGeom

import pipeline
from conftest import SAMPLE
from helpers import make_clip_stage, make_stage, make_usdz
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.streams import find_codec
from stages.read import UsdMeshReader

ENTROPY_IDS = ("animz.entropy.zstd-planes", "animz.entropy.zstd-bitplanes")

PREDICTOR_IDS = ("animz.predict.temporal", "animz.predict.affine")


def max_errors(src, container):
    reader = pipeline.open(container)
    out = {}
    for info in UsdMeshReader(src).tracks:
        worst = 0.0
        for frame in UsdMeshReader(src).frames(info.path):
            dec = reader.frame(frame.time, track=info.path)
            assert dec.dtype == np.float32 and dec.shape == frame.points.shape
            worst = max(worst, float(np.linalg.norm(dec.astype(np.float64) - frame.points, axis=1).max()))
        out[info.path] = worst
    return out


@pytest.mark.parametrize("rel", [1e-2, 1e-3, 1e-4, 1e-5])
def test_sample_bound_holds(tmp_path, rel):
    dst = str(tmp_path / "w.animz")
    summary = encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=rel))
    errs = max_errors(SAMPLE, dst)
    for t in summary.tracks:
        assert 0 < errs[t.path] <= t.tolerance
        assert errs[t.path] == pytest.approx(t.max_error)


def test_absolute_tolerance_and_small_intervals(stage_path, tmp_path):
    dst = str(tmp_path / "a.animz")
    encode_file(stage_path, dst, EncodeOptions(tolerance=0.003, max_interval=7))
    assert max(max_errors(stage_path, dst).values()) <= 0.003
    r = pipeline.open(dst)
    assert [len(c.times) for c in r.chunks(0)] == [7] * 5 + [5]


def test_lossless_is_bit_exact(tmp_path):
    dst = str(tmp_path / "l.animz")
    encode_file(SAMPLE, dst, EncodeOptions(lossless=True))
    reader = pipeline.open(dst)
    for info in UsdMeshReader(SAMPLE).tracks:
        for frame in UsdMeshReader(SAMPLE).frames(info.path):
            assert reader.frame(frame.time, info.path).tobytes() == frame.points.tobytes()


def test_random_access_equals_sequential_decode(tmp_path):
    dst = str(tmp_path / "w.animz")
    encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    seq = {t: p for t, p in pipeline.open(dst).frames(track="/World/Flag")}
    times = sorted(seq)
    picks = {times[0], times[len(times) // 2], times[-1], times[15], times[16], times[31], times[32]}
    for t in picks:
        fresh = pipeline.open(dst)  # cold: a new reader decodes just that chunk
        assert np.array_equal(fresh.frame(t, track="/World/Flag"), seq[t])
    ranged = list(pipeline.open(dst).frames(times[10], times[40], track="/World/Flag"))
    assert [t for t, _ in ranged] == times[10:40]


def test_usd_round_trip_keeps_everything_but_compresses_points(stage_path, tmp_path):
    from pipeline.usdio import write_decoded_stage
    dst = str(tmp_path / "s.animz")
    encode_file(stage_path, dst, EncodeOptions(tolerance=1e-3))
    out = str(tmp_path / "decoded.usda")
    write_decoded_stage(pipeline.open(dst), out)
    a, b = Usd.Stage.Open(stage_path), Usd.Stage.Open(out)
    assert [str(p.GetPath()) for p in a.Traverse()] == [str(p.GetPath()) for p in b.Traverse()]
    for key in ("timeCodesPerSecond", "startTimeCode", "endTimeCode", "upAxis", "defaultPrim"):
        assert a.GetMetadata(key) == b.GetMetadata(key)
    for pa in a.Traverse():
        pb = b.GetPrimAtPath(pa.GetPath())
        assert pa.GetTypeName() == pb.GetTypeName()
        for attr in pa.GetAuthoredAttributes():
            other = pb.GetAttribute(attr.GetName())
            assert other, f"{attr.GetPath()} missing"
            assert attr.GetTimeSamples() == other.GetTimeSamples()
            assert attr.GetMetadata("interpolation") == other.GetMetadata("interpolation")
            if attr.GetName() == "points" and attr.GetNumTimeSamples():
                for t in attr.GetTimeSamples():
                    d = np.asarray(attr.Get(t), np.float64) - np.asarray(other.Get(t), np.float64)
                    assert np.linalg.norm(d, axis=1).max() <= 1e-3
            elif attr.GetName().startswith("xformOp:") and attr.GetNumTimeSamples():   # an xform group (1.2)
                for t in attr.GetTimeSamples():   # translations: a quarter of the tolerance
                    d = np.asarray(attr.Get(t), np.float64) - np.asarray(other.Get(t), np.float64)
                    assert 0 < np.linalg.norm(d) <= 1e-3 / 4 or attr.Get(t) == other.Get(t), attr.GetPath()
            else:
                for t in attr.GetTimeSamples() or [Usd.TimeCode.Default()]:
                    assert attr.Get(t) == other.Get(t), attr.GetPath()
    xf = UsdGeom.Xformable(b.GetPrimAtPath("/Root"))
    assert xf.GetOrderedXformOps()[0].GetNumTimeSamples() == 40


@pytest.mark.parametrize("fmt", ["usda", "usdc", "usd", "usdz"])
def test_every_usd_flavour_reads(tmp_path, fmt):
    src = make_stage(str(tmp_path / ("m.usdc" if fmt == "usdz" else f"m.{fmt}")), frames=6, tracks=1)
    if fmt == "usdz":
        src = make_usdz(src, str(tmp_path / "m.usdz"))
    dst = str(tmp_path / "m.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    assert pipeline.open(dst).tracks == ["/Root/Mesh0"]
    assert max(max_errors(src, dst).values()) <= 1e-3


def test_value_clips_are_read_through(tmp_path):
    src = make_clip_stage(str(tmp_path), frames=10)
    reader = UsdMeshReader(src)
    assert [t.path for t in reader.tracks] == ["/Model/Mesh"]
    assert reader.tracks[0].times == tuple(float(f) for f in range(10))
    dst = str(tmp_path / "c.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-4))
    assert max(max_errors(src, dst).values()) <= 1e-4


def test_encoder_output_is_deterministic(stage_path, tmp_path):
    a, b = str(tmp_path / "a.animz"), str(tmp_path / "b.animz")
    encode_file(stage_path, a, EncodeOptions(relative_tolerance=1e-3))
    encode_file(stage_path, b, EncodeOptions(relative_tolerance=1e-3))
    assert open(a, "rb").read() == open(b, "rb").read()


def test_memory_is_bounded_by_the_interval_not_the_length(tmp_path):
    import tracemalloc
    peaks = {}
    for frames in (40, 400):
        src = make_stage(str(tmp_path / f"long{frames}.usdc"), frames=frames, tracks=1, nx=60, ny=50)
        tracemalloc.start()
        encode_file(src, str(tmp_path / f"long{frames}.animz"), EncodeOptions(tolerance=1e-3, max_interval=20))
        peaks[frames] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peaks[400] < 1.5 * peaks[40], peaks


def test_adaptive_keyframe_at_a_cut(tmp_path):
    """A jump (a shot cut) in the middle starts a new interval there, and the bound holds (600
    vertices: on a 120-vertex grid a keyframe costs more than the cut loses, and none is made)."""
    from pxr import Usd, UsdGeom, Vt
    from helpers import grid, wave
    path = str(tmp_path / "cut.usdc")
    stage = Usd.Stage.CreateNew(path)
    base, counts, idx = grid(30, 20)
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    rng = np.random.default_rng(0)
    other = (rng.permutation(base) * 3).astype(np.float32)
    for t in range(20):
        pts = wave(base, t) if t < 13 else wave(other, t)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts), t)
    stage.GetRootLayer().Save()
    dst = str(tmp_path / "cut.animz")
    encode_file(path, dst, EncodeOptions(tolerance=1e-3))
    starts = [c.first for c in pipeline.open(dst).chunks()]
    assert starts == [0, 13]
    assert max(max_errors(path, dst).values()) <= 1e-3


@pytest.mark.parametrize("predictors", [("affine",), ("delta",), ("velocity",), ("delta", "velocity", "affine")])
def test_every_predictor_round_trips_within_the_bound(tmp_path, predictors):
    dst = str(tmp_path / "p.animz")
    summary = encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3, predictors=predictors))
    used = {find_codec(c.ref.meta, PREDICTOR_IDS)["id"] for tr in pipeline.open(dst).tracks
            for c in pipeline.open(dst).chunks(tr)}
    if predictors == ("affine",):
        assert used == {"animz.predict.affine"}
    errs = max_errors(SAMPLE, dst)
    assert all(errs[t.path] <= t.tolerance for t in summary.tracks)


def test_interpolate_mode_rebuilds_in_betweens_from_keyframes_and_affine_motion(tmp_path):
    from pipeline.interp import paper_segmenter
    from pipeline.paper import interpolate
    from stages.affine import fit_affine
    from stages.intra import edge_graph
    dst = str(tmp_path / "p.animz")
    summary = encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-4, mode="interpolate", max_interval=10))
    reader = pipeline.open(dst)
    assert reader.header["mode"]["interpolate"] is True
    src = {f.time: f for f in UsdMeshReader(SAMPLE).frames("/World/Flag", 0, 11)}
    times = sorted(src)
    first = src[times[0]]
    key = reader.frame(times[0], "/World/Flag").astype(np.float64)
    assert np.linalg.norm(key - first.points, axis=1).max() <= summary.tracks[1].tolerance  # keyframe bounded
    graph = edge_graph(first.topology.face_counts, first.topology.face_indices, len(key))
    labels = paper_segmenter(summary.tracks[1].tolerance).segment(key, src[times[10]].points, graph)
    params = fit_affine(key, src[times[10]].points, labels).astype(np.float32)
    expected = interpolate(key, labels, params.astype(np.float64), 10)
    for t in range(1, 10):
        assert np.allclose(reader.frame(times[t], "/World/Flag"), expected[t - 1], atol=1e-5)
    # no bound in this mode: the summary reports the error the frames really have
    measured = max(float(np.linalg.norm(reader.frame(f.time, "/World/Flag").astype(np.float64) - f.points, axis=1).max())
                   for f in UsdMeshReader(SAMPLE).frames("/World/Flag"))
    assert summary.tracks[1].max_error == pytest.approx(measured, rel=1e-6)


def test_parallel_chunk_coding_is_byte_identical(tmp_path):
    src = make_stage(str(tmp_path / "long.usdc"), frames=90, tracks=2, nx=20, ny=15)
    outs = []
    for workers in (1, 2, 3):
        dst = str(tmp_path / f"w{workers}.animz")
        encode_file(src, dst, EncodeOptions(relative_tolerance=1e-3, max_interval=16), workers=workers)
        outs.append(open(dst, "rb").read())
    assert outs[0] == outs[1] == outs[2]
    assert len(pipeline.open(str(tmp_path / "w2.animz")).chunks(0)) == 6


def test_partial_decode_for_early_frames_matches_the_full_decode(tmp_path):
    dst = str(tmp_path / "w.animz")
    encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3))
    full = {t: p for t, p in pipeline.open(dst).frames(track="/World/Flag")}
    reader = pipeline.open(dst)
    for t in sorted(full)[:5] + sorted(full)[30:33] + sorted(full)[-2:]:  # growing, cache reused or extended
        assert np.array_equal(reader.frame(t, "/World/Flag"), full[t])


@pytest.mark.parametrize("bound", [{"relative_tolerance": 1e-3}, {"tolerance": 1e-4}, {"lossless": True}])
def test_fast_effort_holds_the_bound_and_says_so(tmp_path, bound):
    dst = str(tmp_path / "f.animz")
    summary = encode_file(SAMPLE, dst, EncodeOptions(effort="fast", **bound))
    reader = pipeline.open(dst)
    plan = next(p for p in reader.header["pipeline"] if p["id"] == "animz.plan.search")
    assert plan["effort"] == "fast" and plan["zstd_level"] == 1
    chunks = [c for tr in reader.tracks for c in reader.chunks(tr)]
    codings = [find_codec(c.ref.meta, ENTROPY_IDS) for c in chunks]
    # the sample's payloads are far below LONG_DISTANCE_BYTES: level 1 alone
    assert all(c in ({"id": i, "level": 1, "long_distance": False} for i in ENTROPY_IDS) for c in codings), codings
    assert all(find_codec(c.ref.meta, PREDICTOR_IDS)["id"] == "animz.predict.temporal" for c in chunks)  # no affine
    if bound.get("lossless"):
        for info in UsdMeshReader(SAMPLE).tracks:
            for frame in UsdMeshReader(SAMPLE).frames(info.path):
                assert reader.frame(frame.time, info.path).tobytes() == frame.points.tobytes()
    else:
        errs = max_errors(SAMPLE, dst)
        assert all(0 < errs[t.path] <= t.tolerance for t in summary.tracks)


def test_output_is_the_same_with_and_without_native_kernels(tmp_path, monkeypatch):
    """The compiled kernels are an accelerator only: same bytes, both efforts."""
    from stages import native
    if not native.available():
        pytest.skip("native kernels not built")
    for effort in ("default", "fast"):
        a, b = str(tmp_path / f"a-{effort}.animz"), str(tmp_path / f"b-{effort}.animz")
        opts = EncodeOptions(relative_tolerance=1e-3, effort=effort, max_interval=24)
        encode_file(SAMPLE, a, opts)
        with monkeypatch.context() as m:
            m.setattr(native, "_lib", None)
            encode_file(SAMPLE, b, opts)
        assert open(a, "rb").read() == open(b, "rb").read(), effort


def test_out_of_range_chunk_frame_is_refused_before_decoding(tmp_path, monkeypatch):
    from pipeline import chunk as chunk_mod
    dst = str(tmp_path / "w.animz")
    encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3, max_interval=8))
    with pipeline.open(dst) as reader:
        entry = reader.chunks(reader.tracks[0])[0]
        meta, body, forest = entry.ref.meta, reader._file.body(entry.ref), reader._forest(entry.ref.meta)
    monkeypatch.setattr(chunk_mod, "open_chunk", lambda *a: pytest.fail("decoded an out-of-range frame"))
    for index in (-1, meta["count"]):
        with pytest.raises(IndexError):
            chunk_mod.decode_chunk_frame(meta, body, forest, index)


def test_inter_cost_counts_a_predictors_own_residuals():
    """A non-lattice predictor (affine) is costed on its residuals, not on the lattice's deltas."""
    from pipeline.chunk import _InterCoder
    from stages.intra import forest_from_faces
    from stages.spatial import SpatialPredictor
    from stages.temporal import TemporalPredictor
    tris = np.array([[i, i + 1, i + 2] for i in range(8)], np.int32)
    forest = forest_from_faces(np.full(8, 3, np.int32), tris.ravel(), 10)
    lattice = np.cumsum(np.full((4, 10, 3), 50, np.int64), axis=0)
    zero = np.zeros((3, 10, 3), np.int64)
    own = _InterCoder(lattice, forest, TemporalPredictor(1), SpatialPredictor("none"), zero)
    plain = _InterCoder(lattice, forest, TemporalPredictor(1), SpatialPredictor("none"))
    assert own.cost(3) < plain.cost(3)


@pytest.mark.parametrize("ext", ["usdc", "usda", "usdz"])
def test_a_stage_opened_before_a_decode_over_it_is_reloaded(tmp_path, ext):
    """A pipeline that opened a decoded stage, decoded again over it and reopened it got the
    old samples (the layer registry still held the replaced file); decode and frame -o .usda
    now reload a layer of their output this process holds."""
    from pipeline.export import write_frame
    from pipeline.usdio import write_decoded_stage
    src, dst = make_stage(str(tmp_path / "s.usdc"), frames=12), str(tmp_path / "s.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    out = str(tmp_path / f"d.{ext}")
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out, 1, 4)
        before = Usd.Stage.Open(out)
        write_decoded_stage(reader, out, 6, 9)
        after = Usd.Stage.Open(out)
        assert after.GetAttributeAtPath("/Root/Mesh0.points").GetTimeSamples() == [6.0, 7.0, 8.0]
        assert before.GetStartTimeCode() == 6.0
        one = str(tmp_path / "f.usda")
        write_frame(reader, "/Root/Mesh0", 2, reader.frame(2, "/Root/Mesh0"), one)
        held = Usd.Stage.Open(one)
        write_frame(reader, "/Root/Mesh0", 9, reader.frame(9, "/Root/Mesh0"), one)
        again = Usd.Stage.Open(one)
        points = np.asarray(again.GetAttributeAtPath("/Root/Mesh0.points").Get(), np.float32)
        assert np.array_equal(points, reader.frame(9, "/Root/Mesh0")) and held


def test_lossless_default_effort_is_the_best_search(tmp_path):
    """No lattice points to choose: lossless coding at the default effort is the best effort's
    (the fast probe's plan at zstd 1 was up to 1.7x its files), the same bytes."""
    src = make_stage(str(tmp_path / "walk.usdc"), frames=10, tracks=1, nx=12, ny=9)
    out = {}
    for effort in ("default", "best", "fast"):
        out[effort] = str(tmp_path / f"{effort}.animz")
        encode_file(src, out[effort], EncodeOptions(lossless=True, effort=effort))
    data = {e: open(p, "rb").read() for e, p in out.items()}
    assert data["default"] == data["best"] != data["fast"]
