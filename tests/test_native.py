"""The compiled kernels (stages/native.c) must give exactly what the numpy stages give."""
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.chunk import decode_chunk, encode_key, pack_streams
from stages import native
from stages.entropy import ZstdResidualCodec
from stages.intra import TreeDeltaIntra, edge_graph, spanning_forest
from stages.layout import AXES, VERTEX_ORDERS, ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer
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


def coded_chunk(lattice, forest, quantizer, order, mode, layout):
    entropy, intra = ZstdResidualCodec(3), TreeDeltaIntra()
    temporal, spatial = TemporalPredictor(order), SpatialPredictor(mode)
    residuals = spatial.encode(temporal.encode(lattice), forest)
    streams = [encode_key(lattice[0], forest, intra, layout, entropy),
               entropy.encode(layout.encode(residuals, forest.order))]
    meta = {"count": lattice.shape[0], "vertices": lattice.shape[1], "quantizer": quantizer.get_config(),
            "intra": intra.get_config(), "temporal": temporal.get_config(), "spatial": spatial.get_config(),
            "layout": layout.get_config(), "entropy": entropy.get_config(), "streams": ["key", "inter"]}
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
       magnitude=st.sampled_from([3, 200, 70000, 2**33]), upto=st.one_of(st.none(), st.integers(0, 10)))
def test_native_decode_matches_numpy(seed, frames, order, mode, vertices, axes, magnitude, upto):
    rng = np.random.default_rng(seed)
    forest, n = grid_forest(5, 7, extra_components=3)
    walk = np.cumsum(rng.integers(-magnitude, magnitude + 1, size=(frames, n, 3)), axis=0)
    lattice = walk + rng.integers(-2**20, 2**20, size=(1, n, 3))
    meta, body = coded_chunk(lattice, forest, UniformQuantizer(step=0.00137), order, mode,
                             ResidualLayout(vertices, axes))
    fast, slow = both_paths(meta, body, forest, upto)
    assert fast.dtype == slow.dtype == np.float32 and fast.shape == slow.shape
    assert fast.view(np.uint32).tobytes() == slow.view(np.uint32).tobytes()
    assert fast.shape[0] == (frames if upto is None else min(upto, frames - 1) + 1)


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
