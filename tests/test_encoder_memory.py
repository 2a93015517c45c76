"""The encoder's memory and speed paths give the bytes of the plain ones: the int32 lattice
(native kernels) against int64, its exact fallback, points and lattices released early, the
fast effort's topology level, the allocator setting."""
import gc
import math
import shutil
import sys
import weakref

import numpy as np
import pytest

from helpers import grid, wave
from pipeline import chunk as chunk_module
from pipeline.chunk import INT32_REACH, _InterCoder, decode_chunk, encode_chunk, quantize_points
from pipeline.heap import map_large_blocks
from pipeline.topology import topology_body, topology_from_body
from stages import native
from stages.intra import forest_from_faces
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.read import Topology
from stages.spatial import MODES, SpatialPredictor
from stages.temporal import TemporalPredictor, residual_cost

needs_native = pytest.mark.skipif(not native.available() and shutil.which("cc") is None,
                                  reason="no C compiler here, so no native kernels")


def animated(frames=9, nx=12, ny=9, scale=1.0):
    base, counts, idx = grid(nx, ny)
    points = np.stack([wave(base, t, scale) for t in range(frames)])
    return points, forest_from_faces(counts, idx, base.shape[0])


@needs_native
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_int32_kernels_give_the_int64_kernels_bytes(seed):
    rng = np.random.default_rng(seed)
    _, forest = animated()
    n = forest.order.size
    wide = np.cumsum(rng.integers(-40000, 40001, size=(7, n, 3)), axis=0)
    wide[3, 5] = [2**31 - 1, -2**31, 0]  # the ends of the int32 range: widened before arithmetic
    narrow = wide.astype(np.int32)
    for order in (1, 2):
        for mode in MODES:
            assert native.inter_cost(narrow, forest, order, mode, 4) == native.inter_cost(wide, forest, order, mode, 4)
            for vertices in VERTEX_ORDERS:
                for axes in AXES:
                    layout = ResidualLayout(vertices, axes)
                    assert bytes(native.inter_payload(narrow, forest, order, mode, layout)) == \
                        bytes(native.inter_payload(wide, forest, order, mode, layout))
    points = rng.normal(size=(n, 3)).astype(np.float32)
    assert np.array_equal(native.quantize(points, 1e-3, np.int32), native.quantize(points, 1e-3))
    lattice = native.quantize(points, 1e-3)
    assert native.measure(points, lattice.astype(np.int32), 1e-3) == native.measure(points, lattice, 1e-3)


@needs_native
@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@pytest.mark.parametrize("predictors", [("delta", "velocity", "affine"), ("affine",), ("velocity",)])
def test_int32_lattice_chunk_is_byte_identical_to_int64(effort, predictors):
    points, forest = animated()
    tolerance = 1e-3
    assert quantize_points(points, tolerance)[1].dtype == np.int32
    assert quantize_points(points, tolerance, narrow=False)[1].dtype == np.int64
    narrow = encode_chunk(points.copy(), forest, tolerance, 19, predictors, effort)
    wide = encode_chunk(points.copy(), forest, tolerance, 19, predictors, effort, narrow=False)
    assert narrow.body == wide.body and narrow.meta == wide.meta
    assert (narrow.max_error, narrow.sum_sq_error) == (wide.max_error, wide.sum_sq_error)


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@pytest.mark.parametrize("tolerance", [1e-3, None])
def test_a_chunk_given_as_frames_is_the_chunk_given_stacked(effort, tolerance):
    """The encoder hands a chunk's frames over as a list (no stacked copy): the same chunk,
    error figures included, with or without the native kernels, lossless too."""
    points, forest = animated()
    frames = encode_chunk([p.copy() for p in points], forest, tolerance, 3, effort=effort)
    stacked = encode_chunk(points.copy(), forest, tolerance, 3, effort=effort)
    assert frames.body == stacked.body and frames.meta == stacked.meta
    assert (frames.max_error, frames.sum_sq_error) == (stacked.max_error, stacked.sum_sq_error)


def _tolerance_for_step(top: float, per_axis: float) -> float:
    """The tolerance whose lattice step (stages.quantize.step_for_tolerance) is ~2 * per_axis."""
    ulp = float(np.spacing(np.float32(top)))
    return math.sqrt(3.0) * (per_axis + 0.5 * ulp + 8.0 * np.finfo(np.float64).eps * top)


@needs_native
def test_a_range_past_int32_takes_the_exact_int64_fallback():
    points, forest = animated(frames=4)
    points = (points + 0.5).astype(np.float32)  # coordinates around 1: float32 spacing ~1.2e-7
    top = float(np.abs(points).max())
    tolerance = _tolerance_for_step(top, 2e-10)  # a step of ~4e-10: |lattice| up to ~4e9 > 2**31
    quantizer, lattice = quantize_points(points, tolerance)
    assert top / quantizer.step >= INT32_REACH and lattice.dtype == np.int64
    assert np.abs(lattice).max() > 2**31  # would have wrapped in int32
    coded = encode_chunk(points.copy(), forest, tolerance, 3, effort="fast")
    assert coded.body == encode_chunk(points.copy(), forest, tolerance, 3, effort="fast", narrow=False).body
    assert coded.body == encode_chunk(list(points), forest, tolerance, 3, effort="fast").body  # as frames
    decoded = decode_chunk(coded.meta, coded.body, forest)
    assert np.linalg.norm(decoded.astype(np.float64) - points, axis=-1).max() <= tolerance
    # and just inside the range, int32 and the same values
    inside = _tolerance_for_step(top, top / (2 * INT32_REACH) * 1.01)
    quantizer, lattice = quantize_points(points, inside)
    assert lattice.dtype == np.int32
    assert np.array_equal(lattice, quantizer.encode(points))


@needs_native
def test_affine_cost_by_the_kernel_equals_the_numpy_cost():
    rng = np.random.default_rng(4)
    _, forest = animated()
    residuals = rng.integers(-3000, 3001, size=(6, forest.order.size, 3))
    for mode in MODES:
        coder = _InterCoder(None, forest, None, SpatialPredictor(mode), residuals)
        expected = residual_cost(coder.spatial.encode(residuals[:4], coder.ctx))
        assert coder.cost(4) == expected


@needs_native
@pytest.mark.parametrize("effort", ["best", "default", "fast"])
def test_the_chunk_coder_releases_the_points_before_planning(monkeypatch, effort):
    """Once quantised, and for the best and default efforts once their lattice points are
    chosen (pipeline/rdo.py keeps a byte a vertex and frame instead): before planning and storing."""
    points, forest = animated()
    refs, seen = [], []
    planner, storer = chunk_module._best_plan if effort == "best" else chunk_module._fast_plan, \
        chunk_module.stored_inter

    def spy(function, name):
        def call(*args, **kwargs):
            gc.collect()
            seen.append((name, refs[0]() is None))
            return function(*args, **kwargs)
        return call

    monkeypatch.setattr(chunk_module, planner.__name__, spy(planner, "plan"))
    monkeypatch.setattr(chunk_module, "stored_inter", spy(storer, "store"))
    job = {"points": points.copy()}
    refs.append(weakref.ref(job["points"]))
    coded = encode_chunk(job.pop("points"), forest, 1e-3, 3, effort=effort)  # its only reference, as code_chunk does
    assert coded.body and len(seen) >= 2 and all(released for _, released in seen)


def test_fast_topology_level_decodes_to_the_same_faces():
    _, counts, idx = grid(40, 30)
    topology = Topology(face_counts=counts, face_indices=idx)
    meta = {"faces": counts.size, "indices": idx.size}
    for level in (3, 9, 19):
        back = topology_from_body(meta, topology_body(topology, level))
        assert np.array_equal(back.face_counts, counts) and np.array_equal(back.face_indices, idx)
    assert topology_body(topology, 9) != topology_body(topology, 19)  # the level is used


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_large_blocks_are_mapped_on_glibc():
    import platform
    if platform.libc_ver()[0] != "glibc":
        pytest.skip("not glibc")
    assert map_large_blocks() is True


def test_only_the_animz_command_sets_the_allocator(tmp_path, monkeypatch):
    """mallopt is process-wide and cannot be undone: a program calling encode_file (a DCC's
    Python, a service) keeps its allocator; the animz command, which owns its process, sets it."""
    from click.testing import CliRunner
    from helpers import make_stage
    from pipeline import encoder as encoder_module, heap
    from pipeline.cli import main
    from pipeline.encoder import EncodeOptions, encode_file
    calls = []
    monkeypatch.setattr(encoder_module, "FRAME_BLOCK", 1)  # every track's frames count as large
    monkeypatch.setattr(heap, "map_large_blocks", lambda *a: calls.append(a) or True)
    monkeypatch.setattr(heap, "_CLAIMED", False, raising=False)
    src = make_stage(str(tmp_path / "s.usdc"), frames=3, tracks=1)
    encode_file(src, str(tmp_path / "api.animz"), EncodeOptions(relative_tolerance=1e-3))
    assert calls == []
    result = CliRunner().invoke(main, ["encode", src, "-o", str(tmp_path / "cli.animz"), "--relative-tolerance", "1e-3"])
    assert result.exit_code == 0, result.output
    assert calls != []


def test_a_reader_in_animzs_own_process_reuses_the_frames_its_caller_freed(tmp_path):
    """Claimed (the animz command), a second decode of a file whose frames are 145 KB (a new
    mapping each, or the heap's trimmed top, under glibc's defaults) faults in almost no new
    pages; unclaimed, the allocator is left as it was and most frames are new pages again."""
    import subprocess
    from helpers import make_stage
    from pipeline import heap
    from pipeline.encoder import EncodeOptions, encode_file
    if heap._mallopt() is None:
        pytest.skip("not glibc: no such thresholds")
    src = make_stage(str(tmp_path / "s.usdc"), frames=30, tracks=1, nx=110, ny=110)
    out = str(tmp_path / "s.animz")
    encode_file(src, out, EncodeOptions(relative_tolerance=1e-3))
    code = ("import resource, sys, pipeline\n"
            "from pipeline import heap\n"
            "if sys.argv[2] == 'claimed': heap.claim_process()\n"
            "def run():\n"
            "    with pipeline.open(sys.argv[1]) as r:\n"
            "        for _ in r.frames(): pass\n"
            "run(); before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt; run()\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, int(heap._REUSING))")
    faults = {}
    for process in ("claimed", "not claimed"):
        printed = subprocess.run([sys.executable, "-c", code, out, process], capture_output=True, text=True,
                                 check=True).stdout.split()
        faults[process] = [int(v) for v in printed]
    pages = 30 * 110 * 110 * 12 // 4096  # the frames' pages
    assert faults["not claimed"][1] == 0 and faults["claimed"][1] == 1
    assert faults["not claimed"][0] > pages / 2
    assert faults["claimed"][0] < pages / 10


def test_a_reader_sets_the_allocator_once_and_an_encode_gives_freed_memory_back(tmp_path, monkeypatch):
    """In a process animz owns, the first reader raises the mmap threshold, then the trim
    threshold (only if the first held); later readers set nothing; an encode lowers the trim
    threshold to glibc's dynamic largest (a batch that opened its outputs, the bench's encodes
    between decodes), and the next reader raises it again. mallopt recorded, not called."""
    import pipeline
    from helpers import make_stage
    from pipeline import heap
    from pipeline.encoder import EncodeOptions, encode_file
    calls, answer = [], [1]
    monkeypatch.setattr(heap, "_mallopt", lambda: lambda param, value: calls.append((param, value)) or answer[0])
    monkeypatch.setattr(heap, "_CLAIMED", True)
    monkeypatch.setattr(heap, "_REUSING", False)
    src, out = make_stage(str(tmp_path / "s.usdc"), frames=3, tracks=1), str(tmp_path / "s.animz")
    encode_file(src, out, EncodeOptions(relative_tolerance=1e-3))
    assert calls == []  # nothing to give back
    for _ in range(2):
        pipeline.open(out).close()
    assert calls == [(heap._M_MMAP_THRESHOLD, heap.REUSE_MMAP_THRESHOLD), (heap._M_TRIM_THRESHOLD, heap.REUSE_TRIM_THRESHOLD)]
    encode_file(src, out, EncodeOptions(relative_tolerance=1e-3))
    assert calls[2:] == [(heap._M_TRIM_THRESHOLD, heap.ENCODE_TRIM_THRESHOLD)] and not heap._REUSING
    pipeline.open(out).close()
    assert calls[3:] == calls[:2]
    calls.clear()
    monkeypatch.setattr(heap, "_REUSING", False)
    answer[0] = 0  # the mmap threshold refused: the trim threshold is left alone
    assert heap.reuse_freed_memory() is False and calls == [(heap._M_MMAP_THRESHOLD, heap.REUSE_MMAP_THRESHOLD)]


def test_bit_planes_on_numpy_hold_one_copy_of_the_payload(monkeypatch):
    """Without the kernels too, compressing bit planes holds the planes' buffer and zstd's
    output (its bound, about the payload) and no more; decoding the same (unpacked bits are
    8x their bytes: block by block)."""
    import tracemalloc
    from stages.entropy import ZstdBitPlanesCodec, payload
    monkeypatch.setattr(native, "_lib", None)
    residuals = np.random.default_rng(3).integers(-3, 4, 4_000_000)
    data, codec = payload(residuals), ZstdBitPlanesCodec(1)
    tracemalloc.start()
    try:
        stream = codec.compress(data)
        compress_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        planes = codec.decode_planes(stream, residuals.size)
        decode_peak = tracemalloc.get_traced_memory()[1] - planes.nbytes
    finally:
        tracemalloc.stop()
    assert compress_peak <= 2.5 * len(data)
    assert decode_peak <= 2.5 * len(data)
    assert planes.tobytes() == data[1:]


@pytest.mark.parametrize("predictors", [("delta", "velocity"), ("affine",)])
def test_fast_effort_adds_long_distance_matching_to_long_inter_streams_only(monkeypatch, predictors):
    """Whichever plan the fast effort takes (its probe's, or the plan search's when only affine
    is allowed), a long inter stream gets long-distance matching; the key never does."""
    from pipeline.attrchunk import encode_attribute_chunk
    points, forest = animated(frames=6, nx=24, ny=18)  # above SMALL_CHUNK_VALUES: the fast plan
    heat = np.random.default_rng(1).random((6, forest.order.size))
    for threshold, expected in ((0, True), (1 << 40, False)):
        monkeypatch.setattr(chunk_module, "LONG_DISTANCE_BYTES", threshold)
        coded = encode_chunk(points.copy(), forest, 1e-3, 1, predictors, "fast")
        inter, key = coded.meta["streams"][:2]
        assert inter["codecs"][-1]["long_distance"] is expected and key["codecs"][-1]["long_distance"] is False
        assert np.abs(decode_chunk(coded.meta, coded.body, forest) - points).max() <= 1e-3
        meta, _, _ = encode_attribute_chunk(heat, forest, "generic", {"absolute": 1e-3}, 1, "fast")
        inter, key = meta["streams"][:2]
        assert inter["codecs"][-1]["long_distance"] is expected and key["codecs"][-1]["long_distance"] is False


@needs_native
def test_the_lattice_is_released_before_the_final_compression_when_the_chosen_points_replace_the_plan(monkeypatch):
    """Where the plan over the chosen points replaces the finalists, the finalists (their
    payloads, and their coders holding the lattice) go too, before the zstd 19 pass."""
    base, counts, idx = grid(30, 24)
    rng = np.random.default_rng(0)
    points = np.stack([wave(base, 0.7 * t) for t in range(20)]) + 0.002 * rng.standard_normal((20,) + base.shape)
    points, forest = points.astype(np.float32), forest_from_faces(counts, idx, base.shape[0])
    refs, seen, replaced = [], [], []
    quantize, with_chosen, storer = chunk_module.quantize_points, chunk_module._with_chosen_points, \
        chunk_module.stored_inter

    def quantized(*args):
        quantizer, lattice = quantize(*args)
        refs.append(weakref.ref(lattice))
        return quantizer, lattice

    def chosen(stored, *args):
        out = with_chosen(stored, *args)
        replaced.append(len(out) == 1 and out[0][0].error is not None)
        return out

    def store(*args, **kwargs):
        gc.collect()
        seen.append(refs[0]() is None)
        return storer(*args, **kwargs)

    monkeypatch.setattr(chunk_module, "quantize_points", quantized)
    monkeypatch.setattr(chunk_module, "_with_chosen_points", chosen)
    monkeypatch.setattr(chunk_module, "stored_inter", store)
    coded = encode_chunk(points, forest, 0.004, 19, effort="best")
    assert replaced == [True] and coded.body and seen == [True]


def test_the_default_effort_plans_its_chosen_points_without_the_nearest_plans_coder(monkeypatch):
    """The nearest points' plan is kept beside the chosen points' as its payload alone: its
    coder sees the lattice moved under it, and on numpy holds the whole chunk's residuals
    (int64: twice an int32 lattice), which would live through the second plan."""
    monkeypatch.setattr(native, "_lib", None)
    base, counts, idx = grid(30, 24)
    rng = np.random.default_rng(0)
    points = np.stack([wave(base, 0.7 * t) for t in range(20)]) + 0.002 * rng.standard_normal((20,) + base.shape)
    points, forest = points.astype(np.float32), forest_from_faces(counts, idx, base.shape[0])
    planner, live, calls = chunk_module._fast_plan, [], []

    def plan(*args, **kwargs):
        if kwargs.get("only") is not None:  # the chosen points' plan: what else holds residuals
            calls.append(kwargs["only"])
            gc.collect()
            live.extend(o for o in gc.get_objects() if isinstance(o, _InterCoder) and o._coded is not None)
        return planner(*args, **kwargs)

    monkeypatch.setattr(chunk_module, "_fast_plan", plan)
    coded = encode_chunk(points, forest, 0.004, 1)
    # the simple baseline's plan first (a chunk under FLOOR_PLAN_VALUES), then the chosen points'
    assert coded.body and coded.max_error <= 0.004 and calls == [(1, "none"), (1, "parent")]
    assert not [c for c in live if c._coded.shape[0] == len(points) - 1], [c._coded.shape for c in live]
