"""Unit and property tests of the stages: quantisers, entropy, intra forest, temporal, layout."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from helpers import grid
from pipeline.chain import ChainContext
from stages.codec import codec_from_config
from stages.entropy import ZstdResidualCodec, unzigzag, zigzag
from stages.errors import FormatError, ToleranceError
from stages.intra import TreeDeltaIntra, edge_graph, spanning_forest
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, step_for_tolerance
from stages.spatial import SpatialPredictor
from stages.temporal import TemporalPredictor


@settings(max_examples=300, deadline=None)
@given(magnitude=st.floats(1e-6, 1e7), rel=st.floats(1e-7, 1e-1), seed=st.integers(0, 2**32 - 1))
def test_uniform_quantizer_holds_tolerance_on_float32_output(magnitude, rel, seed):
    rng = np.random.default_rng(seed)
    pts = (rng.uniform(-1, 1, (257, 3)) * magnitude).astype(np.float32)
    tol = rel * magnitude
    try:
        q = UniformQuantizer(step_for_tolerance(tol, float(np.abs(pts).max())))
    except ToleranceError:
        assert tol / math.sqrt(3) <= float(np.spacing(np.float32(magnitude)))  # refused only near ulp
        return
    out = q.decode(q.encode(pts))
    assert out.dtype == np.float32
    err = np.linalg.norm(out.astype(np.float64) - pts.astype(np.float64), axis=1)
    assert err.max() <= tol


def test_step_refuses_tolerance_below_float32_resolution():
    with pytest.raises(ToleranceError, match="float32 resolution"):
        step_for_tolerance(1e-4, 1e7)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ToleranceError):
            step_for_tolerance(bad, 1.0)


def test_float32_bits_is_a_bijection_including_nan_and_signed_zero():
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-45, -1e-45, 3.4e38, -3.4e38], np.float32)
    bits = np.concatenate([special.view(np.uint32), np.array([0x7FC00001, 0xFFC12345], np.uint32)])
    pts = np.concatenate([bits, np.random.default_rng(1).integers(0, 2**32, 7, dtype=np.uint32)])
    pts = pts[: (pts.size // 3) * 3].view(np.float32).reshape(-1, 3)
    q = Float32BitsQuantizer()
    back = q.decode(q.encode(pts))
    assert back.view(np.uint32).tobytes() == pts.view(np.uint32).tobytes()
    lat = q.encode(np.array([[1.0, 1.0000001, -1.0]], np.float32))
    assert lat[0, 1] - lat[0, 0] == 1 and lat[0, 2] < 0


@given(hnp.arrays(np.int64, st.integers(0, 400), elements=st.integers(-2**62, 2**62)))
def test_zigzag_round_trip(values):
    assert np.array_equal(unzigzag(zigzag(values)), values)


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.int64, st.integers(0, 600), elements=st.integers(-2**40, 2**40)), st.integers(1, 19))
def test_entropy_round_trip_any_widths(values, level):
    codec = ZstdResidualCodec(level)
    assert np.array_equal(codec.decode(codec.encode(values), None, values.shape), values)


def test_entropy_rejects_wrong_count_and_garbage():
    codec = ZstdResidualCodec(3)
    data = codec.encode(np.arange(30))
    with pytest.raises(FormatError):
        codec.decode(data, None, (31,))
    with pytest.raises(FormatError):
        codec.decode(b"not zstd at all", None, (10,))


def test_spanning_forest_covers_every_vertex_with_mesh_neighbours_as_parents():
    pts, counts, idx = grid(7, 5)
    n = len(pts) + 3  # three unreferenced vertices: components of their own
    g = edge_graph(counts, idx, n)
    f = spanning_forest(g)
    assert sorted(f.order.tolist()) == list(range(n))
    child = np.flatnonzero(f.parent >= 0)
    assert all(g[c, f.parent[c]] for c in child)
    assert len(f.levels[0]) == 2 + 3  # one root per component: grid, n-gon pair, 3 lone vertices
    depth = {int(v): d for d, lv in enumerate(f.levels) for v in lv}
    assert all(depth[int(c)] == depth[int(f.parent[c])] + 1 for c in child)


def test_edge_graph_rejects_bad_indices():
    from stages.errors import InputError
    with pytest.raises(InputError):
        edge_graph(np.array([3]), np.array([0, 1, 5]), 4)
    with pytest.raises(InputError):
        edge_graph(np.array([4]), np.array([0, 1, 2]), 4)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_intra_and_temporal_round_trip(seed):
    rng = np.random.default_rng(seed)
    pts, counts, idx = grid(6, 4)
    forest = spanning_forest(edge_graph(counts, idx, len(pts)))
    lattice = rng.integers(-10**6, 10**6, (5, len(pts), 3))
    intra, ctx = TreeDeltaIntra(), ChainContext(forest)
    assert np.array_equal(intra.decode(intra.encode(lattice[:1], ctx), ctx), lattice[:1])
    for order in (1, 2):
        tp = TemporalPredictor(order)
        residuals = tp.encode(lattice, ctx)  # writes the key stream (frame 0) into ctx
        assert np.array_equal(tp.decode(residuals, ctx, lattice.shape), lattice)
    for mode in ("none", "parent", "mean"):
        sp_ = SpatialPredictor(mode)
        assert np.array_equal(sp_.decode(sp_.encode(lattice, ctx), ctx, lattice.shape), lattice)
    for v in VERTEX_ORDERS:
        for a in AXES:
            lay = ResidualLayout(v, a)
            flat = lay.encode(lattice, ctx).ravel()
            assert np.array_equal(lay.decode(flat, ctx, lattice.shape), lattice)


def test_spatial_prediction_removes_a_shared_motion():
    pts, counts, idx = grid(6, 4, ngon=False)
    forest = spanning_forest(edge_graph(counts, idx, len(pts)))
    motion = np.broadcast_to(np.array([7, -3, 2]), (3, len(pts), 3)).astype(np.int64)
    for mode in ("parent", "mean"):
        out = SpatialPredictor(mode).encode(motion, ChainContext(forest))
        roots = forest.parent < 0
        assert np.all(out[:, ~roots] == 0) and np.all(out[:, roots] == motion[:, roots])


def test_order2_predicts_constant_velocity_exactly():
    t = np.arange(6)[:, None, None]
    lattice = (5 + 3 * t) * np.ones((1, 4, 3), np.int64)
    res = TemporalPredictor(2).encode(lattice)
    assert np.all(res[1:] == 0) and np.all(res[0] == 3)


def test_configs_round_trip_through_the_registry():
    for codec in (UniformQuantizer(0.25), Float32BitsQuantizer(), ZstdResidualCodec(7), TreeDeltaIntra(),
                  TemporalPredictor(2), SpatialPredictor("mean"), ResidualLayout("forest", "avf")):
        assert codec_from_config(codec.get_config()) == codec
    with pytest.raises(FormatError):
        codec_from_config({"id": "animz.nope"})
    with pytest.raises(FormatError):
        codec_from_config({"id": "animz.entropy.zstd-planes", "level": 99})
    with pytest.raises(FormatError):
        codec_from_config({"id": "animz.quantize.uniform", "step": 1.0, "extra": 2})


@pytest.mark.parametrize("size,buffer", [(3 << 19, "mmap"), (5 << 20, "ndarray")])
@pytest.mark.parametrize("damage", ["none", "truncated", "trailing", "two frames", "flipped"])
def test_large_outputs_into_cheaper_pages_give_the_same_bytes_and_verdicts(damage, size, buffer, monkeypatch):
    """A large residual stream goes into pages that cost fewer faults (a process's first of
    1.5 MB into pages mapped at once, one of 4 MiB or more into a numpy array, which asks for
    huge pages): the same bytes as ``decompress`` for a well-formed frame, and for a damaged
    one the verdict ``decompress`` gives (the buffer path steps aside)."""
    import zstandard
    from stages import entropy
    rng = np.random.default_rng(5)
    raw = bytes([1]) + rng.integers(0, 4, size=size, dtype=np.uint8).tobytes()
    frame = zstandard.ZstdCompressor(level=3).compress(raw)
    data = {"none": frame, "truncated": frame[:-7], "trailing": frame + b"xyz", "two frames": frame + frame,
            "flipped": frame[:200] + bytes([frame[200] ^ 0x5A]) + frame[201:]}[damage]

    def outcome(large_pages):
        monkeypatch.setattr(entropy, "_populate", [True])
        try:
            out = entropy.zstd_decompress(data, 1 << 24, "residual stream", large_pages)
        except FormatError as exc:
            return "error", str(exc)
        return type(getattr(out, "obj", out)).__name__, bytes(out)

    kind, value = outcome(True)
    assert (kind == "error") == (outcome(False)[0] == "error") and value == outcome(False)[1]
    if damage == "none":
        assert kind == buffer and value == raw  # the buffer path did run
        assert outcome(False)[0] == "bytes"
    if damage in ("truncated", "trailing", "two frames"):  # not one frame ending at its size: steps aside
        assert entropy._into(np.empty(len(raw), np.uint8), data) is None


@pytest.mark.parametrize("content,count,says", [
    (b"", 5, "no valid width byte"),
    (bytes([3, 5]) + bytes(24), 5, "no valid width byte"),
    (bytes([1]), 5, "no count byte, expected 5 for 5 integers"),
    (bytes([1, 4]) + bytes(8), 5, "a count of 4 mod 8, expected 5"),
    (bytes([2, 8]) + bytes(16), 8, "a count of 8 mod 8, expected 0"),
    (bytes([1, 5]) + bytes(7), 5, "holds 7 bytes of bit planes, expected 8 for 5 integers"),
    (bytes([2, 1]) + bytes(16), 9, "holds 16 bytes of bit planes, expected 32 for 9 integers"),
    (bytes([1, 5]) + bytes(7) + b"\x20", 5, "bits set past its last integer"),
    (bytes([1, 0]) + bytes(8), 0, "at most 2 allowed"),
])
def test_malformed_bit_plane_streams_are_format_errors_on_both_paths(content, count, says):
    """Each fault of a zstd-bitplanes stream named in one line, the same with and without the
    native kernels."""
    import zstandard
    from stages import native
    from stages.entropy import ZstdBitPlanesCodec
    data = zstandard.ZstdCompressor(level=3).compress(content)
    messages = []
    for kernels in (True, False):
        saved = native._lib
        native._lib = saved if kernels else None
        try:
            with pytest.raises(FormatError) as caught:
                ZstdBitPlanesCodec(3).decode(data, None, (count,))
        finally:
            native._lib = saved
        messages.append(str(caught.value))
    assert says in messages[0] and messages[0] == messages[1] and "\n" not in messages[0]


@pytest.mark.parametrize("size", [1 << 21, (1 << 21) + 1, 15_005_762])
def test_huge_page_arrays_start_on_a_huge_page_and_hold_their_size(size):
    """Large residual planes and key lattices start on a 2 MiB boundary, so every page they
    touch can be a huge page; they are plain writable contiguous arrays of the size asked."""
    from stages.entropy import HUGE_PAGE, huge_page_empty
    a = huge_page_empty(size)
    assert a.shape == (size,) and a.dtype == np.uint8 and a.flags.c_contiguous and a.flags.writeable
    assert a.ctypes.data % HUGE_PAGE == 0
    a[-1] = 7
    assert a.base is not None and a.base.nbytes >= size + (a.ctypes.data - a.base.ctypes.data)


@pytest.mark.parametrize("shape,dtype", [((10, 3), np.int64), ((102_080, 3), np.float32), ((2, 102_080), np.int64),
                                         ((0,), np.int64)])
def test_few_faults_arrays_are_plain_arrays_on_huge_pages_when_large(shape, dtype):
    """The cold reader's arrays of a megabyte or more (forest, key, planes, a frame alone) go on
    huge pages; smaller ones are np.empty's; either is the shape and dtype asked, writable."""
    from stages.entropy import FEW_FAULTS_BYTES, HUGE_PAGE, few_faults_empty
    a = few_faults_empty(shape, dtype)
    assert a.shape == shape and a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable
    assert (a.ctypes.data % HUGE_PAGE == 0) == (a.nbytes >= FEW_FAULTS_BYTES)
    a[...] = 3
    assert (a == 3).all()
