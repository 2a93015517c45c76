"""The compiled kernels (stages/native.c) must give exactly what the numpy stages give."""
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.chain import ChainContext, encode_stream
from pipeline.chunk import decode_chunk, inter_descriptors, pack_streams
from stages import native
from stages.entropy import ZstdBitPlanesCodec, ZstdResidualCodec
from stages.intra import edge_graph, spanning_forest
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer, max_abs_finite
from stages.spatial import MODES, SpatialPredictor
from stages.temporal import TemporalPredictor

# Where a C compiler exists, make install builds the kernels: a missing build is a failure.
pytestmark = pytest.mark.skipif(not native.available() and shutil.which("cc") is None,
                                reason="no C compiler here, so no native kernels")


def test_native_kernels_are_built():
    assert native.available(), "stages/_native.so missing or stale: run make install (scripts/build_native.sh)"


def grid_forest(rows, cols, extra_components=0):
    """Quads on a rows x cols grid, plus isolated vertices (several roots)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1)
    n = rows * cols + extra_components
    return spanning_forest(edge_graph(np.full(quads.size // 4, 4), quads, n)), n


def coded_chunk(lattice, forest, quantizer, order, mode, layout, inter_entropy=None):
    """A chunk of format 1.1 from a lattice, through the runner's numpy encode."""
    descriptors = inter_descriptors(lattice.shape[0], lattice.shape[1], quantizer, TemporalPredictor(order),
                                    SpatialPredictor(mode), layout, ZstdResidualCodec(3), inter_entropy=inter_entropy)
    ctx = ChainContext(forest)
    streams = [encode_stream(descriptors[0]["codecs"][1:], lattice, ctx)]  # from the lattice: no quantizer
    streams.append(encode_stream(descriptors[1]["codecs"], ctx.stream("key"), ctx))
    meta = {"count": lattice.shape[0], "vertices": lattice.shape[1], "streams": descriptors}
    return meta, pack_streams(streams)


def both_paths(meta, body, forest, upto=None):
    fast = decode_chunk(meta, body, forest, upto)
    saved, native._lib = native._lib, None
    try:
        slow = decode_chunk(meta, body, forest, upto)
    finally:
        native._lib = saved
    return fast, slow


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(2, 9), order=st.sampled_from([1, 2]),
       mode=st.sampled_from(MODES), vertices=st.sampled_from(VERTEX_ORDERS), axes=st.sampled_from(AXES),
       magnitude=st.sampled_from([3, 200, 70000, 2**33]), upto=st.one_of(st.none(), st.integers(0, 10)),
       bits=st.booleans())
def test_native_decode_matches_numpy(seed, frames, order, mode, vertices, axes, magnitude, upto, bits):
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(5, 7, extra_components=3)
    walk = np.cumsum(rng.integers(-magnitude, magnitude + 1, size=(frames, n, 3)), axis=0)
    lattice = walk + rng.integers(-2**20, 2**20, size=(1, n, 3))
    meta, body = coded_chunk(lattice, forest, UniformQuantizer(step=0.00137), order, mode,
                             ResidualLayout(vertices, axes), ZstdBitPlanesCodec(3) if bits else None)
    fast, slow = both_paths(meta, body, forest, upto)
    assert fast.dtype == slow.dtype == np.float32 and fast.shape == slow.shape
    assert fast.view(np.uint32).tobytes() == slow.view(np.uint32).tobytes()
    assert fast.shape[0] == (frames if upto is None else min(upto, frames - 1) + 1)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("order", [1, 2])
def test_native_decode_of_a_large_mesh_in_smaller_groups_matches_numpy(mode, order):
    """30,002 vertices: a group of 16 frames' residuals would pass the kernel's budget
    (GROUP_BUDGET, 4 MiB), so it decodes 5 frames a group, the last group shorter."""
    rng = np.random.default_rng(7)
    forest, n = grid_forest(150, 200, extra_components=2)
    lattice = np.cumsum(rng.integers(-40, 41, size=(20, n, 3)), axis=0) + rng.integers(-2**20, 2**20, size=(1, n, 3))
    meta, body = coded_chunk(lattice, forest, UniformQuantizer(step=0.00137), order, mode,
                             ResidualLayout("forest", "afv"))
    for upto in (13, None):
        fast, slow = both_paths(meta, body, forest, upto)
        assert fast.view(np.uint32).tobytes() == slow.view(np.uint32).tobytes()
    from pipeline.chunk import decode_chunk_frame, decode_chunk_frames
    assert np.stack(decode_chunk_frames(meta, body, forest)).tobytes() == slow.tobytes()
    assert decode_chunk_frame(meta, body, forest, 17).tobytes() == slow[17].tobytes()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), mode=st.sampled_from(MODES), axes=st.sampled_from(AXES))
def test_native_lossless_decode_is_bit_exact(seed, mode, axes):
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(4, 6)
    points = rng.normal(size=(5, n, 3)).astype(np.float32)
    points[1, 0] = [np.nan, -0.0, np.inf]
    q = Float32BitsQuantizer()
    meta, body = coded_chunk(q.encode(points), forest, q, 2, mode, ResidualLayout("forest", axes))
    fast, slow = both_paths(meta, body, forest)
    assert fast.view(np.uint32).tobytes() == slow.view(np.uint32).tobytes() == points.view(np.uint32).tobytes()


def test_native_path_is_taken(monkeypatch):
    """Guards the test above against comparing numpy with itself."""
    calls = []
    real = native.decode_inter
    monkeypatch.setattr(native, "decode_inter", lambda *a, **k: calls.append(1) or real(*a, **k))
    forest, n = grid_forest(3, 3)
    lattice = np.arange(4 * n * 3).reshape(4, n, 3)
    meta, body = coded_chunk(lattice, forest, UniformQuantizer(step=0.5), 1, "parent", ResidualLayout())
    out = decode_chunk(meta, body, forest)
    assert calls and np.array_equal(out, (lattice * 0.5).astype(np.float32))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), stride=st.integers(1, 5), jump=st.booleans(), cols=st.sampled_from((5, 100)))
def test_native_cut_costs_match_numpy(seed, stride, jump, cols):
    from pipeline import encoder
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(6, cols, extra_components=2)  # 602 vertices: several of the kernel's blocks
    before = rng.normal(size=(n, 3)).astype(np.float32)
    now = (before + (rng.normal(size=(n, 3)) * (5 if jump else 0.01))).astype(np.float32)
    saved_sample = encoder.CUT_SAMPLE_VERTICES
    encoder.CUT_SAMPLE_VERTICES = max(1, n // stride)
    try:
        fast = encoder.CutCosts(forest, 1e-3)(now, before)
        tops = (max_abs_finite(now), max_abs_finite(before))  # what the encoder carries frame to frame
        assert encoder.CutCosts(forest, 1e-3)(now, before, tops) == fast
        saved, native._lib = native._lib, None
        try:
            slow = encoder.CutCosts(forest, 1e-3)(now, before)
        finally:
            native._lib = saved
    finally:
        encoder.CUT_SAMPLE_VERTICES = saved_sample
    assert fast == slow and fast[0] > 0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(2, 20), order=st.sampled_from([1, 2]),
       mode=st.sampled_from(MODES), vertices=st.sampled_from(VERTEX_ORDERS), axes=st.sampled_from(AXES),
       magnitude=st.sampled_from([1, 100, 40000, 2**30]), rows=st.sampled_from([7, 37]),
       narrow=st.booleans())
def test_native_inter_payload_matches_numpy(seed, frames, order, mode, vertices, axes, magnitude, rows, narrow):
    """37 rows: 741 vertices, a block of the frame-major kernel's 512 and a partial one;
    ``narrow``: an int32 lattice, as the encoder hands most chunks over."""
    from pipeline.chunk import _InterCoder
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(rows, 20 if rows > 7 else 6, extra_components=1)
    lattice = np.cumsum(rng.integers(-magnitude, magnitude + 1, size=(frames, n, 3)), axis=0)
    if narrow:
        lattice = (lattice % (1 << 28) - (1 << 27)).astype(np.int32)  # int32: differences fit in int64
    coder = _InterCoder(lattice, forest, TemporalPredictor(order), SpatialPredictor(mode))
    layout = ResidualLayout(vertices, axes)
    fast = bytes(coder.payload(layout))
    head = min(frames - 1, 3)
    fast_cost = coder.cost(head)
    saved, native._lib = native._lib, None
    try:
        slow = bytes(_InterCoder(lattice, forest, TemporalPredictor(order), SpatialPredictor(mode)).payload(layout))
        slow_cost = coder.cost(head)
    finally:
        native._lib = saved
    assert fast == slow
    assert fast_cost == slow_cost
    # the width the cost pass reports is the payload's of those frames, whatever width it is told
    head_payload = _InterCoder(lattice[:head + 1], forest, TemporalPredictor(order), SpatialPredictor(mode))
    assert coder.widths[head] == head_payload.payload(layout, 1)[0] == head_payload.payload(layout, 8)[0]
    assert bytes(coder.payload(layout, 1)) == bytes(coder.payload(layout, 8)) == fast


def test_native_quantize_and_measure_match_numpy():
    rng = np.random.default_rng(7)
    points = (rng.normal(size=(5000, 3)) * 100).astype(np.float32)
    q = UniformQuantizer(step=0.0123)
    lattice = q.encode(points)
    assert np.array_equal(lattice, np.rint(points.astype(np.float64) / q.step).astype(np.int64))
    mx, total = native.measure(points, lattice, q.step)
    err = np.linalg.norm(q.decode(lattice).astype(np.float64) - points, axis=1)
    assert mx == err.max() and total == pytest.approx(np.square(err).sum(), rel=1e-12)
    top, finite = native.max_abs(points)
    assert top == np.abs(points).max() and finite
    points[17, 1] = np.nan
    assert not native.max_abs(points)[1]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(2, 12), order=st.sampled_from([1, 2]),
       mode=st.sampled_from(MODES), axes=st.sampled_from(AXES), lossless=st.booleans(), data=st.data())
def test_single_frame_decode_equals_the_full_decode(seed, frames, order, mode, axes, lossless, data):
    """Random access sums the residuals before the frame instead of rebuilding every frame."""
    from pipeline.chunk import decode_chunk_frame
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(6, 4, extra_components=2)
    points = np.cumsum(rng.normal(size=(frames, n, 3)), axis=0).astype(np.float32)
    q = Float32BitsQuantizer() if lossless else UniformQuantizer(step=0.01)
    meta, body = coded_chunk(q.encode(points), forest, q, order, mode, ResidualLayout("forest", axes))
    full = decode_chunk(meta, body, forest)
    j = data.draw(st.integers(0, frames - 1))
    one = decode_chunk_frame(meta, body, forest, j)
    assert one.shape == (n, 3) and one.view(np.uint32).tobytes() == full[j].view(np.uint32).tobytes()


@pytest.mark.parametrize("axes", ["fva", "afv"])
def test_single_frame_of_long_one_byte_chunks_sums_without_overflow(axes):
    """The single-frame sum of one-byte codes runs in 16 bits, 255 frames at a time: residuals
    of the largest magnitudes (-128, 127) over 600 frames give the numpy decode's frames."""
    from pipeline.chunk import decode_chunk_frame
    rng = np.random.default_rng(3)
    forest, n = grid_forest(4, 3, extra_components=1)
    deltas = np.where(rng.random((599, n, 3)) < 0.8, -128, 127)
    deltas[:, 0] = -128  # one vertex at the floor all along: -32640 per 255 frames
    lattice = np.concatenate([np.zeros((1, n, 3), np.int64), np.cumsum(deltas, axis=0)])
    q = UniformQuantizer(step=0.01)
    meta, body = coded_chunk(lattice, forest, q, 1, "none", ResidualLayout("forest", axes))
    saved, native._lib = native._lib, None
    try:
        slow = [decode_chunk_frame(meta, body, forest, j) for j in (254, 255, 256, 510, 599)]
    finally:
        native._lib = saved
    for j, want in zip((254, 255, 256, 510, 599), slow):
        one = decode_chunk_frame(meta, body, forest, j)
        assert one.view(np.uint32).tobytes() == want.view(np.uint32).tobytes(), j
    assert np.array_equal(np.rint(slow[-1].astype(np.float64) / q.step), lattice[599])


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), vertices=st.integers(1, 60), faces=st.integers(0, 40))
def test_native_forest_equals_the_scipy_forest(seed, vertices, faces):
    """Random polygon soups: n-gons, repeated and degenerate edges, isolated vertices."""
    from stages.intra import forest_from_faces
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 6, size=faces)
    idx = rng.integers(0, vertices, size=int(counts.sum()))
    fast = forest_from_faces(counts, idx, vertices)
    slow = spanning_forest(edge_graph(counts, idx, vertices))
    assert np.array_equal(fast.order, slow.order) and np.array_equal(fast.parent, slow.parent)
    assert len(fast.levels) == len(slow.levels) and all(np.array_equal(a, b) for a, b in zip(fast.levels, slow.levels))
    a = slow.earlier_neighbours
    ptr, ind = fast.native_neighbours
    rows = np.repeat(np.arange(vertices), np.diff(ptr))
    assert np.array_equal(ptr, a.indptr)
    assert np.array_equal(ind[np.lexsort((ind, rows))], a.indices[np.lexsort((a.indices, rows))])
    assert (fast.graph != slow.graph).nnz == 0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(1, 10), mode=st.sampled_from(MODES),
       axes=st.sampled_from(AXES), vertices=st.sampled_from(VERTEX_ORDERS))
def test_native_payload_of_given_residuals_matches_numpy(seed, frames, mode, axes, vertices):
    """Affine chunks hand their temporal residuals over as they are."""
    from pipeline.chunk import _InterCoder
    from stages.affine_predict import AffinePredictor
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(5, 5, extra_components=1)
    residuals = rng.integers(-3000, 3000, size=(frames, n, 3))
    lattice = np.zeros((frames + 1, n, 3), np.int64)  # unread when residuals are given
    layout = ResidualLayout(vertices, axes)
    fast = bytes(_InterCoder(lattice, forest, AffinePredictor(), SpatialPredictor(mode), residuals).payload(layout))
    saved, native._lib = native._lib, None
    try:
        slow = bytes(_InterCoder(lattice, forest, AffinePredictor(), SpatialPredictor(mode), residuals).payload(layout))
    finally:
        native._lib = saved
    assert fast == slow


def affine_chunk(rng, forest, n, frames, segments, mode, layout, a_bits, b_bits, magnitude, spread, quantizer):
    """An affine-predicted chunk of format 1.1 with random labels (some segments empty),
    parameters and residuals, each stream through the runner's numpy encode."""
    from stages.affine_predict import AffinePredictor
    entropy = ZstdResidualCodec(3)
    descriptors = inter_descriptors(frames, n, quantizer, AffinePredictor(a_bits, b_bits), SpatialPredictor(mode),
                                    layout, entropy, segments)
    ctx = ChainContext(forest)
    values = {"inter": rng.integers(-magnitude, magnitude + 1, size=(frames - 1, n, 3)),
              "key": rng.integers(-magnitude, magnitude + 1, size=(1, n, 3)),
              "labels": rng.integers(0, segments, size=n),
              "params": rng.integers(-spread, spread + 1, size=(frames - 1, segments, 3, 4))}
    streams = [encode_stream(d["codecs"][2:] if d["name"] == "inter" else d["codecs"], values[d["name"]], ctx)
               for d in descriptors]  # the inter stream from its residuals: after the predictor
    return {"count": frames, "vertices": n, "streams": descriptors}, pack_streams(streams)


def outcome(fn, *args):
    from stages.errors import FormatError
    try:
        out = fn(*args)
        return out.dtype, out.shape, out.view(np.uint32).tobytes()
    except FormatError as exc:
        return "FormatError", str(exc)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), frames=st.integers(2, 11), segments=st.integers(1, 6),
       mode=st.sampled_from(MODES), vertices=st.sampled_from(VERTEX_ORDERS), axes=st.sampled_from(AXES),
       bits=st.sampled_from([(16, 4), (0, 0), (24, 24), (8, 1)]), magnitude=st.sampled_from([3, 1000, 2**20, 2**40]),
       spread=st.sampled_from([0, 40, 2**27]), lossless=st.booleans(), data=st.data())
def test_native_affine_decode_matches_numpy(seed, frames, segments, mode, vertices, axes, bits, magnitude,
                                            spread, lossless, data):
    """Whole chunk, frames 0..upto, one frame, separate frames: the C kernel gives the numpy
    reference's values (or the same error), bit for bit, wrapped int64 arithmetic included."""
    from pipeline.chunk import decode_chunk_frame, decode_chunk_frames

    def paths():
        return [outcome(decode_chunk, meta, body, forest, upto), outcome(decode_chunk_frame, meta, body, forest, j),
                outcome(lambda *a: np.stack(decode_chunk_frames(*a)), meta, body, forest)]
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(5, 6, extra_components=2)
    q = Float32BitsQuantizer() if lossless else UniformQuantizer(step=0.00137)
    meta, body = affine_chunk(rng, forest, n, frames, segments, mode, ResidualLayout(vertices, axes), *bits,
                              magnitude, spread, q)
    upto = data.draw(st.one_of(st.none(), st.integers(0, frames)))
    j = data.draw(st.integers(1, frames - 1))
    calls = []
    real = native.decode_affine
    native.decode_affine = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        fast = paths()
    finally:
        native.decode_affine = real
    saved, native._lib = native._lib, None
    try:
        slow = paths()
    finally:
        native._lib = saved
    assert len(calls) == (3 if upto != 0 else 2)  # the kernel ran every time (frame 0 alone is the key stream)
    assert fast == slow


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), width=st.sampled_from([1, 2, 4, 8]), count=st.integers(0, 300))
def test_native_planes_to_integers_match_numpy(seed, width, count):
    """ZstdResidualCodec.decode through the kernel and through numpy's unzigzag."""
    from stages.entropy import unzigzag
    rng = np.random.default_rng(seed)
    planes = rng.integers(0, 256, size=(width, count), dtype=np.uint8)
    planes[:, :1] = 255  # the extremes: all-ones codes of the width
    codes = np.ascontiguousarray(planes.T).view({1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}[width]).ravel()
    assert np.array_equal(native.unzigzag_planes(planes), unzigzag(codes))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), width=st.sampled_from([1, 2, 4, 8]), count=st.integers(0, 300))
def test_native_bit_planes_match_numpy(seed, width, count):
    """zstd-bitplanes: the kernels and numpy split and join bit planes alike, and both refuse
    a set padding bit."""
    from stages.entropy import bit_planes, byte_planes
    planes = np.random.default_rng(seed).integers(0, 256, size=(width, count), dtype=np.uint8)
    bits = bit_planes(planes)
    assert bits.shape == (8 * width, -(-count // 8))
    assert np.array_equal(native.bits_from_bytes(planes), bits)
    assert np.array_equal(native.bytes_from_bits(bits, count), planes)
    assert np.array_equal(byte_planes(bits, count), planes)
    for b in range(width):  # the documented bit order: plane 8b + k, byte j, bit i <- bit k of byte 8j + i
        for k in (0, 7):
            for v in range(min(count, 17)):
                assert (bits[8 * b + k, v // 8] >> (v % 8)) & 1 == (planes[b, v] >> k) & 1
    if count % 8:
        bad = bits.copy()
        bad[-1, -1] |= 0x80
        assert native.bytes_from_bits(bad, count) is None and byte_planes(bad, count) is None


def test_bit_plane_kernel_refuses_padding_as_invalid_data_and_wrong_shapes():
    """native.h: ANIMZ_E_INVALID (not -1, ANIMZ_E_NOMEM) for a set padding bit; the wrapper
    refuses planes whose shape does not fit the count (the kernel would read past them)."""
    bits = np.zeros((8, 2), np.uint8)
    out = np.empty(9, np.uint8)
    assert native._lib.animz_bytes_from_bits(native._ptr(bits), 9, native._ptr(out)) == 0
    bits[7, 1] = 0x02  # bit 1 of the last column: integer 9 of 9
    assert native._lib.animz_bytes_from_bits(native._ptr(bits), 9, native._ptr(out)) == -2  # ANIMZ_E_INVALID
    from stages.entropy import byte_planes
    for shape, count in (((8, 1), 100), ((8, 3), 9), ((7, 2), 9), ((8, 0), 1)):
        for join in (native.bytes_from_bits, byte_planes):  # numpy alike: no unwritten bytes returned
            with pytest.raises(ValueError):
                join(np.zeros(shape, np.uint8), count)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), width=st.sampled_from([1, 2, 8]), count=st.integers(0, 120),
       block=st.integers(1, 4))
def test_numpy_bit_planes_by_blocks_match_the_kernels(seed, width, count, block):
    """The numpy fallback works ``BITS_BLOCK`` columns at a time: across block edges it gives
    the kernels' bits, and a padding bit in the last block is still refused."""
    from stages import entropy
    planes = np.random.default_rng(seed).integers(0, 256, size=(width, count), dtype=np.uint8)
    saved, entropy.BITS_BLOCK = entropy.BITS_BLOCK, block
    try:
        bits = entropy.bit_planes(planes)
        assert np.array_equal(bits, native.bits_from_bytes(planes))
        assert np.array_equal(entropy.byte_planes(bits, count), planes)
        if count % 8:
            bits[-1, -1] |= 0x80
            assert entropy.byte_planes(bits, count) is None
    finally:
        entropy.BITS_BLOCK = saved


@pytest.mark.parametrize("rows,cols,seed", [(60, 70, 1), (3, 900, 2), (90, 45, 3)])
def test_native_forest_of_large_meshes_equals_the_scipy_forest(rows, cols, seed):
    """Wide levels (the counting sort by depth), several components, shuffled vertex ids."""
    from stages.intra import forest_from_faces
    rng = np.random.default_rng(seed)
    idx = np.arange(rows * cols).reshape(rows, cols)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    quads = quads[rng.random(len(quads)) > 0.05].reshape(-1)  # holes: more components
    n = rows * cols + 5
    relabel = rng.permutation(n)
    quads = relabel[quads]
    counts = np.full(quads.size // 4, 4)
    fast = forest_from_faces(counts, quads, n)
    slow = spanning_forest(edge_graph(counts, quads, n))
    assert np.array_equal(fast.order, slow.order) and np.array_equal(fast.parent, slow.parent)
    assert [lv.tolist() for lv in fast.levels] == [lv.tolist() for lv in slow.levels]
    ptr, ind = fast.native_neighbours
    a = slow.earlier_neighbours
    assert np.array_equal(ptr, a.indptr)
    rows_of = np.repeat(np.arange(n), np.diff(ptr))
    assert np.array_equal(ind[np.lexsort((ind, rows_of))], a.indices[np.lexsort((a.indices, rows_of))])


def test_encoded_chunks_are_the_same_bytes_without_the_kernels():
    """Points and attribute chunks, both efforts: the encoder's choice between byte and bit
    planes (and the bit planes themselves) do not depend on the compiled library."""
    from helpers import grid, wave
    from pipeline.attrchunk import encode_attribute_chunk
    from pipeline.chunk import encode_chunk
    from stages.intra import forest_from_faces
    base, counts, idx = grid(23, 17)
    forest = forest_from_faces(counts, idx, base.shape[0])
    points = np.stack([wave(base, t) for t in range(9)]).astype(np.float32)
    heat = np.random.default_rng(2).random((9, base.shape[0]))

    def encodings():
        out = [encode_chunk(points.copy(), forest, tolerance, level, effort=effort)
               for tolerance in (1e-2, 1e-4) for effort, level in (("best", 19), ("default", 1), ("fast", 1))]
        out += [encode_attribute_chunk(heat, forest, "generic", {"absolute": 1e-3}, level, effort)
                for effort, level in (("best", 19), ("default", 1), ("fast", 1))]
        return [(c.meta, c.body) if hasattr(c, "body") else c[:2] for c in out]
    fast = encodings()
    saved, native._lib = native._lib, None
    try:
        slow = encodings()
    finally:
        native._lib = saved
    assert fast == slow
    ids = {meta["streams"][0]["codecs"][-1]["id"] for meta, _ in fast}
    assert "animz.entropy.zstd-bitplanes" in ids  # the test covers bit planes


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(1, 5), vertices=st.integers(1, 700), bad=st.booleans())
def test_native_frame_kernels_match_the_stacked_ones(seed, count, vertices, bad):
    """A chunk's frames quantised, measured and bounded one by one (no stacked copy): the same
    lattice and the same float64 results, to the last bit, as the stacked array."""
    if not native.available():
        pytest.skip("native kernels not built")
    rng = np.random.default_rng(seed)
    frames = [rng.normal(size=(vertices, 3)).astype(np.float32) for _ in range(count)]
    stacked = np.stack(frames)
    if bad:
        frames[-1][vertices // 2, 1] = np.inf
        stacked[-1, vertices // 2, 1] = np.inf
        assert native.max_abs_frames(frames)[1] is False and native.max_abs(stacked)[1] is False
        return
    assert native.max_abs_frames(frames) == native.max_abs(stacked)
    lattice = native.quantize_frames(frames, 1e-3)
    assert lattice.dtype == np.int32 and np.array_equal(lattice, native.quantize(stacked, 1e-3, np.int32))
    assert native.measure_frames(frames, lattice, 1e-3) == native.measure(stacked, lattice, 1e-3)
