"""The chain runner: a chunk's stream descriptors really describe its bytes, and the runner
refuses chains it cannot run (wrong order, unknown codecs, shapes that do not fit)."""
import copy
import json
import os

import numpy as np
import pytest

from helpers import grid, wave
from pipeline.chain import ChainContext, build_chain, decode_stream, encode_stream
from pipeline.chunk import decode_chunk, encode_chunk, unpack_streams
from pipeline.interp import encode_interp_chunk
from pipeline.schema import validate
from pipeline.streams import chunk_descriptors, descriptors_from_v10
from stages.errors import FormatError
from stages.intra import forest_from_faces

GOLDEN_V10 = os.path.join(os.path.dirname(__file__), "golden", "v1.0")


def _mesh(frames=7):
    base, counts, idx = grid(10, 8)
    points = np.stack([wave(base, 1.0 + t) for t in range(frames)])
    return points, forest_from_faces(counts, idx, len(base))


def _streams(meta, body):
    descriptors, names = chunk_descriptors(meta)
    return descriptors, dict(zip(names, unpack_streams(body, len(names))))


def _chunk_meta(chunk, times):
    """The metadata as the encoder stores it (with the keys code_chunk adds), schema-checked."""
    meta = {"track": 0, "topology": 0, "topology_digest": "0" * 32, "first": 0, "times": times, **chunk.meta}
    validate(meta, "chunk", "chunk metadata")
    return meta


@pytest.mark.parametrize("predictors,tolerance,effort", [
    (("delta",), 1e-3, "best"), (("velocity",), 1e-4, "best"), (("affine",), 1e-3, "best"),
    (("delta", "velocity", "affine"), None, "best"), (("delta", "velocity"), 1e-3, "fast"),
    (("delta", "velocity"), 1e-3, "default")])
def test_descriptors_reproduce_the_stored_bytes(predictors, tolerance, effort):
    """Each stream's numpy chain, run forwards from the chunk's points (and the labels the
    segmenter chose), gives the stored bytes exactly: the description is the format."""
    points, forest = _mesh()
    chunk = encode_chunk(points, forest, tolerance, 19, predictors, effort)
    meta = _chunk_meta(chunk, [float(t) for t in range(7)])
    descriptors, stored = _streams(meta, chunk.body)
    assert descriptors[0]["name"] == "inter" and descriptors[0]["shape"] == [7, forest.order.size, 3]
    decoded = ChainContext(forest, meta["times"], descriptors, stored)
    given = {"labels": decoded.stream("labels")} if "labels" in stored else {}
    ctx = ChainContext(forest, meta["times"], arrays=given)
    assert encode_stream(descriptors[0]["codecs"], points, ctx) == stored["inter"]
    for d in descriptors[1:]:  # the key (and params) written by the predictor, the labels given
        assert encode_stream(d["codecs"], ctx.stream(d["name"]), ctx) == stored[d["name"]], d["name"]
    if predictors == ("affine",):
        assert [d["name"] for d in descriptors] == ["inter", "key", "labels", "params"]
        assert descriptors[0]["codecs"][1]["id"] == "animz.predict.affine"
    out = decode_chunk(meta, chunk.body, forest)
    assert out.shape == points.shape and (tolerance is not None or out.tobytes() == points.tobytes())


def test_interpolation_descriptors_reproduce_the_stored_bytes():
    points, forest = _mesh(5)
    times = [1.0, 2.0, 3.0, 4.0, 5.0]
    chunk = encode_interp_chunk(points, times, points[-1].astype(np.float64), 5.0, forest, 1e-3, 19)
    meta = _chunk_meta(chunk, times)
    descriptors, stored = _streams(meta, chunk.body)
    assert [c["id"] for c in descriptors[2]["codecs"]] == ["animz.bytes.raw", "animz.compress.zstd"]
    decoded = ChainContext(forest, times, descriptors, stored)
    ctx = ChainContext(forest, times, arrays={n: decoded.stream(n) for n in ("labels", "params")})
    for d in descriptors:
        value = points if d is descriptors[0] else ctx.stream(d["name"])
        assert encode_stream(d["codecs"], value, ctx) == stored[d["name"]], d["name"]
    assert decode_chunk(meta, chunk.body, forest).shape == points.shape


def test_v10_role_slots_map_to_the_same_chains():
    """The adapter of format 1.0, on the metadata of committed golden files."""
    import pipeline
    seen = set()
    for name in ("affine-parent.animz", "interpolate.animz", "delta-mean.animz"):
        with pipeline.open(os.path.join(GOLDEN_V10, name)) as reader:
            meta = reader.chunks(reader.tracks[0])[0].ref.meta
        original = copy.deepcopy(meta)
        descriptors = descriptors_from_v10(meta)
        assert meta == original  # pure
        assert descriptors[0]["shape"] == [meta["count"], meta["vertices"], 3]
        ids = [c["id"] for c in descriptors[0]["codecs"]]
        assert ids[-1] == "animz.entropy.zstd-planes" and ids[-2] == "animz.layout.transpose"
        seen.add(ids[0] if "mode" in meta else ids[1])
        for d in descriptors:
            build_chain(d["codecs"])
        assert json.loads(json.dumps(descriptors)) == descriptors
    assert seen == {"animz.predict.interpolate", "animz.predict.affine", "animz.predict.temporal"}


def _one_stream(codecs, shape, data=b"\x00", forest=None):
    d = {"name": "s", "shape": shape, "codecs": codecs}
    return decode_stream(d, data, ChainContext(forest, descriptors=[d], data={"s": data}))


PLANES = {"id": "animz.entropy.zstd-planes", "level": 3}
LAYOUT = {"id": "animz.layout.transpose", "vertices": "native", "axes": "fva"}
ZSTD = {"id": "animz.compress.zstd", "level": 3}


@pytest.mark.parametrize("codecs", [
    [PLANES, LAYOUT],                                       # array->array after the array->bytes
    [LAYOUT],                                               # no array->bytes codec
    [LAYOUT, PLANES, PLANES],                               # two array->bytes codecs
    [ZSTD, LAYOUT, PLANES],                                 # bytes->bytes first
    [LAYOUT, {"id": "animz.no.such.codec"}, PLANES],        # unknown id
    [],                                                     # nothing
])
def test_runner_refuses_bad_chains(codecs):
    with pytest.raises(FormatError):
        _one_stream(codecs, [1, 4, 3])


@pytest.mark.parametrize("shape", [[1, 4], [2, 4, 2], [-1, 4, 3], [1.5, 4, 3], "1x4x3", [1 << 30, 1 << 30, 3]])
def test_runner_refuses_shapes_that_do_not_fit(shape):
    with pytest.raises(FormatError):
        _one_stream([LAYOUT, PLANES], shape)


def test_runner_refuses_data_in_an_empty_stream_and_missing_or_circular_streams():
    with pytest.raises(FormatError, match="holds no value"):
        _one_stream([LAYOUT, PLANES], [0, 4, 3], data=b"\x01")
    points, forest = _mesh(3)
    chunk = encode_chunk(points, forest, 1e-3, 3, ("delta",))
    meta = _chunk_meta(chunk, [0.0, 1.0, 2.0])
    descriptors, stored = _streams(meta, chunk.body)
    inter = descriptors[0]
    with pytest.raises(FormatError, match="no 'key' stream"):
        decode_stream(inter, stored["inter"], ChainContext(forest, descriptors=[inter], data=stored))
    key = {**descriptors[1], "codecs": [{"id": "animz.predict.temporal", "order": 1}] + descriptors[1]["codecs"],
           "shape": [2, forest.order.size, 3]}
    with pytest.raises(FormatError, match="needs itself"):
        decode_stream(key, stored["key"], ChainContext(forest, descriptors=[key], data=stored))
    wrong = {**descriptors[1], "shape": [1, forest.order.size + 1, 3]}
    with pytest.raises(FormatError):
        decode_stream(inter, stored["inter"], ChainContext(forest, descriptors=[inter, wrong], data=stored))
    bad = copy.deepcopy(meta)
    bad["streams"][0]["shape"] = [2, forest.order.size, 3]
    with pytest.raises(FormatError, match="first stream"):
        decode_chunk(bad, chunk.body, forest)


def test_a_new_chain_decodes_with_no_decoder_code_and_must_give_float32_points():
    """Points stored raw (float32, zstd): described by the metadata alone, decoded by the runner."""
    from pipeline.chunk import decode_chunk_frame, decode_chunk_frames, pack_streams
    points, forest = _mesh(3)
    shape = list(points.shape)
    raw = [{"id": "animz.bytes.raw", "dtype": "<f4"}, {"id": "animz.compress.zstd", "level": 3}]
    meta = {"count": 3, "vertices": shape[1], "times": [0.0, 1.0, 2.0],
            "streams": [{"name": "points", "shape": shape, "codecs": raw}]}
    body = pack_streams([encode_stream(raw, points, ChainContext())])
    assert decode_chunk(meta, body, forest).tobytes() == points.tobytes()
    assert decode_chunk_frame(meta, body, forest, 2).tobytes() == points[2].tobytes()
    assert [f.tobytes() for f in decode_chunk_frames(meta, body, forest)] == [p.tobytes() for p in points]
    planes = [PLANES]
    ints = {**meta, "streams": [{"name": "points", "shape": shape, "codecs": planes}]}
    body = pack_streams([encode_stream(planes, np.zeros(shape, np.int64), ChainContext())])
    with pytest.raises(FormatError, match="float32"):
        decode_chunk(ints, body, forest)


_HOSTILE = [0, 1, -1, 3, 10**12, 2**31, "x", None, [], {}, [0, 80, 3], {"id": "animz.nope"}, 1.5, True,
            {"id": "animz.layout.transpose", "vertices": "native", "axes": "fva"},
            {"id": "animz.bytes.raw", "dtype": "<f4"}, {"id": "animz.predict.temporal", "order": 2},
            {"id": "animz.predict.interpolate", "target_time": 3.0}]


def _paths(value, prefix):
    yield prefix
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        yield from _paths(v, prefix + (k,))


def test_mutated_descriptors_raise_format_errors_only():
    """Schema-valid metadata with nested descriptor values replaced, inserted or dropped:
    every read either decodes or raises an AnimzError (never a KeyError, IndexError, ...)."""
    import random
    from pipeline.chunk import decode_chunk_frame, decode_chunk_frames
    from stages.errors import AnimzError
    points, forest = _mesh(5)
    times = [0.0, 1.0, 2.0, 3.0, 4.0]
    chunks = [encode_chunk(points, forest, tol, 3, p) for tol, p in ((1e-3, ("velocity",)), (1e-3, ("affine",)),
                                                                     (None, ("delta",)))]
    chunks.append(encode_interp_chunk(points, times, points[-1].astype(np.float64), 4.0, forest, 1e-3, 3))
    rng, checked = random.Random(5), 0
    for _ in range(600):
        chunk = rng.choice(chunks)
        meta = copy.deepcopy(_chunk_meta(chunk, times))
        path = rng.choice([p for p in _paths(meta["streams"], ()) if p])
        parent = meta["streams"]
        for k in path[:-1]:
            parent = parent[k]
        if rng.random() < 0.7:
            parent[path[-1]] = copy.deepcopy(rng.choice(_HOSTILE))
        else:
            del parent[path[-1]]
        try:
            validate(meta, "chunk", "mutated")
        except AnimzError:
            continue
        checked += 1
        for read in (lambda: decode_chunk(meta, chunk.body, forest), lambda: decode_chunk(meta, chunk.body, forest, 1),
                     lambda: decode_chunk_frame(meta, chunk.body, forest, 4),
                     lambda: decode_chunk_frames(meta, chunk.body, forest)):
            try:
                read()
            except AnimzError:
                pass
    assert checked > 100


@pytest.mark.parametrize("predictors", [("delta",), ("affine",)])
@pytest.mark.parametrize("kernels", [True, False])
def test_the_keyframe_alone_reads_only_the_key_stream(predictors, kernels, monkeypatch):
    """Frame 0 of a chunk is its key stream: the inter stream is not even decompressed."""
    from pipeline.chunk import decode_chunk_frame, pack_streams
    from stages import native
    if not kernels:
        monkeypatch.setattr(native, "_lib", None)
    points, forest = _mesh(6)
    chunk = encode_chunk(points, forest, 1e-3, 3, predictors)
    meta = _chunk_meta(chunk, [float(t) for t in range(6)])
    descriptors, stored = _streams(meta, chunk.body)
    garbage = pack_streams([b"not zstd" if d["name"] == "inter" else stored[d["name"]] for d in descriptors])
    first = decode_chunk_frame(meta, garbage, forest, 0)
    assert first.tobytes() == decode_chunk(meta, chunk.body, forest)[0].tobytes()
    assert decode_chunk(meta, garbage, forest, 0).shape == (1,) + points.shape[1:]
    with pytest.raises(FormatError):
        decode_chunk_frame(meta, garbage, forest, 1)


def test_chain_cache_tells_true_from_one():
    """A chain built once is reused, but 1 is not True: a bad config stays refused afterwards."""
    from pipeline.chain import build_chain
    good = {"id": "animz.entropy.zstd-planes", "long_distance": True}
    assert build_chain([good])[0].long_distance is True
    with pytest.raises(FormatError):
        build_chain([{**good, "long_distance": 1}])
