"""The contract every registered codec keeps, generated from the registry.

A codec registered without an entry in CONTRACTS fails ``test_every_registered_codec_has_a_contract``,
so a new codec cannot skip these tests. Each entry gives example instances, configs a reader
must refuse, and a round trip on random data (encode then decode gives the input back, or
within the codec's bound).
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pipeline.chain import ChainContext  # noqa: F401  (imports every codec module: all registered)
from stages.affine_predict import AffinePredictor
from stages.codec import ARRAY_ARRAY, ARRAY_BYTES, BYTES_BYTES, Component, codec_from_config, register, registered_codecs
from stages.entropy import ZstdCompressor, ZstdResidualCodec
from stages.errors import FormatError
from stages.interpolate import InterpolateCodec, interpolate_frames
from pipeline.chunkmeta import compact_config, full_config
from stages.intra import RawIntra, TreeDeltaIntra, forest_from_faces
from stages.keyframes import AdaptiveKeyframes, CostKeyframes
from stages.layout import ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer
from stages.raw import RawBytes
from stages.segment import MotionSphereSegmenter
from stages.spatial import SpatialPredictor
from stages.temporal import TemporalPredictor


def _strip(n=40):
    """A triangle strip: a connected forest with a few levels."""
    tris = np.array([[i, i + 1, i + 2] for i in range(n - 2)], np.int32)
    return forest_from_faces(np.full(len(tris), 3, np.int32), tris.ravel(), n)


def _lattice(rng, frames=5, vertices=40, spread=1000):
    base = rng.integers(-spread, spread, (1, vertices, 3))
    return base + np.cumsum(rng.integers(-20, 21, (frames, vertices, 3)), axis=0)


def _round_trip(codec, value, ctx):
    """decode(encode(value, ctx), ctx, shape) through the verbs every codec has; for
    array->array codecs the encoded value has the shape ``encoded_shape`` announces."""
    encoded = codec.encode(value, ctx)
    if codec.kind == ARRAY_ARRAY:
        assert tuple(encoded.shape) == tuple(codec.encoded_shape(value.shape))
    else:
        assert isinstance(encoded, bytes)
    if codec.kind == ARRAY_BYTES:
        assert codec.max_encoded_size(value.shape) >= value.size
    return codec.decode(encoded, ctx, (len(value),) if codec.kind == BYTES_BYTES else value.shape)


def _uniform(codec, rng):
    pts = rng.normal(0, 3, (2, 6, 3)).astype(np.float32)
    back = _round_trip(codec, pts, ChainContext())
    assert back.dtype == np.float32 and np.abs(back - pts).max() <= codec.step / 2 * 1.0001


def _float_bits(codec, rng):
    pts = rng.normal(0, 3, (1, 6, 3)).astype(np.float32)
    pts[0, 0] = [-0.0, np.inf, np.nan]
    assert _round_trip(codec, pts, ChainContext()).view(np.uint32).tobytes() == pts.view(np.uint32).tobytes()


def _zstd_planes(codec, rng):
    values = rng.integers(-(1 << 40), 1 << 40, (257,))
    assert np.array_equal(_round_trip(codec, values, None), values)
    assert np.array_equal(_round_trip(codec, values.reshape(1, 257), None), values.reshape(1, 257))
    with pytest.raises(FormatError):
        codec.decode(codec.encode(values), None, (values.size + 1,))


def _zstd(codec, rng):
    data = rng.integers(0, 4, 5000).astype(np.uint8).tobytes()
    assert _round_trip(codec, data, None) == data
    with pytest.raises(FormatError):  # more than the bound it is told: refused, not allocated
        codec.decode(codec.encode(data), None, (len(data) - 1,))


def _raw(codec, rng):
    values = rng.normal(size=(4, 3, 4)).astype(codec.dtype)
    assert _round_trip(codec, values, None).tobytes() == values.tobytes()
    with pytest.raises(FormatError):
        codec.decode(codec.encode(values)[:-1], None, values.shape)


def _intra(codec, rng):
    ctx, lat = ChainContext(_strip()), _lattice(rng)[:1]
    assert np.array_equal(_round_trip(codec, lat, ctx), lat)


def _temporal(codec, rng):
    lat = _lattice(rng)
    assert np.array_equal(_round_trip(codec, lat, ChainContext()), lat)  # frame 0 through the key stream


def _spatial(codec, rng):
    res = _lattice(rng)
    assert np.array_equal(_round_trip(codec, res, ChainContext(_strip())), res)


def _layout(codec, rng):
    res = _lattice(rng)
    assert np.array_equal(_round_trip(codec, res, ChainContext(_strip())), res)


def _affine(codec, rng):
    lat = _lattice(rng, vertices=80)
    ctx = ChainContext(arrays={"labels": (np.arange(80) // 20).astype(np.int64)})
    assert np.array_equal(_round_trip(codec, lat, ctx), lat)
    assert ctx.stream("params").shape == (4, 4, 3, 4)


def _interpolate(codec, rng):
    times = [1.0, 2.0, 3.5, 4.0]
    key = rng.normal(size=(30, 3)).astype(np.float32)
    labels = (np.arange(30) // 10).astype(np.int64)
    params = (rng.normal(size=(3, 3, 4)) * 0.1).astype(np.float32)
    frames = interpolate_frames(key.astype(np.float64), labels, params, times, codec.target_time)
    ctx = ChainContext(times=times, arrays={"labels": labels, "params": params})
    assert _round_trip(codec, frames, ctx).tobytes() == frames.tobytes()
    with pytest.raises(FormatError):  # the chunk's times are part of its decoding
        codec.decode(frames[:1], ChainContext(times=times[:2], arrays={"labels": labels, "params": params}),
                     frames.shape)


CONTRACTS = {
    "animz.quantize.uniform": ([UniformQuantizer(0.25), UniformQuantizer(1e-3)],
                               [{"step": 0}, {"step": -1.0}, {"step": "x"}, {}], _uniform),
    "animz.quantize.float32-bits": ([Float32BitsQuantizer()], [{"step": 1.0}], _float_bits),
    "animz.entropy.zstd-planes": ([ZstdResidualCodec(3), ZstdResidualCodec(19, long_distance=True)],
                                  [{"level": 0}, {"level": 99}, {"long_distance": "yes"}], _zstd_planes),
    "animz.compress.zstd": ([ZstdCompressor(3), ZstdCompressor(19)], [{"level": 0}, {"level": "3"}], _zstd),
    "animz.bytes.raw": ([RawBytes("<f4"), RawBytes("<i8")], [{"dtype": "float32"}, {"dtype": ">f4"}], _raw),
    "animz.intra.tree-delta": ([TreeDeltaIntra()], [{"order": 1}], _intra),
    "animz.intra.none": ([RawIntra()], [{"order": 1}], _intra),
    "animz.predict.temporal": ([TemporalPredictor(1), TemporalPredictor(2)], [{"order": 3}, {"order": "1"}],
                               _temporal),
    "animz.predict.spatial": ([SpatialPredictor(m) for m in ("none", "parent", "mean")],
                              [{"mode": "median"}], _spatial),
    "animz.layout.transpose": ([ResidualLayout(v, a) for v in ("native", "forest") for a in ("fva", "avf", "afv")],
                               [{"vertices": "random"}, {"axes": "vaf"}], _layout),
    "animz.predict.affine": ([AffinePredictor(), AffinePredictor(12, 2)], [{"a_bits": 4, "b_bits": 8},
                                                                           {"a_bits": 30}], _affine),
    "animz.predict.interpolate": ([InterpolateCodec(4.0), InterpolateCodec(6.5)],
                                  [{"target_time": "x"}, {"target_time": float("inf")}], _interpolate),
}


def test_every_registered_codec_has_a_contract():
    assert set(registered_codecs()) == set(CONTRACTS)


@pytest.mark.parametrize("codec_id", sorted(CONTRACTS))
def test_codec_declares_its_kind_and_needs(codec_id):
    """The runner orders chains by kind and hands codecs the streams they need by name."""
    cls = registered_codecs()[codec_id]
    assert cls.kind in (ARRAY_ARRAY, ARRAY_BYTES, BYTES_BYTES)
    assert isinstance(cls.needs, tuple) and all(isinstance(n, str) for n in cls.needs)
    if cls.kind == ARRAY_BYTES:
        assert callable(getattr(cls, "max_encoded_size", None))


def test_only_codecs_are_registered():
    """Keyframe policies and segmenters have configs but decode nothing: not in the registry."""
    for component in (AdaptiveKeyframes(16), CostKeyframes(16), MotionSphereSegmenter()):
        assert isinstance(component, Component)
        assert component.codec_id not in registered_codecs()
        with pytest.raises(TypeError):
            register(type(component))


@pytest.mark.parametrize("codec_id", sorted(CONTRACTS))
def test_codec_config_is_its_identity(codec_id):
    examples, _, _ = CONTRACTS[codec_id]
    for codec in examples:
        config = codec.get_config()
        assert config["id"] == codec_id
        assert json.loads(json.dumps(config)) == config          # JSON as stored in a chunk
        again = codec_from_config(json.loads(json.dumps(config)))
        assert again == codec and hash(again) == hash(codec)     # equality by config
    distinct = {json.dumps(c.get_config(), sort_keys=True) for c in examples}
    assert len(distinct) == len(examples)
    assert all((a == b) == (a is b) for a in examples for b in examples)


@pytest.mark.parametrize("codec_id", sorted(CONTRACTS))
def test_codec_refuses_bad_configs(codec_id):
    _, bad, _ = CONTRACTS[codec_id]
    for params in bad + [{"no_such_parameter": 1}]:
        with pytest.raises(FormatError):
            codec_from_config({"id": codec_id, **params})


@pytest.mark.parametrize("codec_id", sorted(CONTRACTS))
@pytest.mark.parametrize("seed", range(3))
def test_codec_round_trip(codec_id, seed):
    examples, _, round_trip = CONTRACTS[codec_id]
    for codec in examples:
        round_trip(codec, np.random.default_rng(seed))


@pytest.mark.parametrize("codec_id", sorted(CONTRACTS))
def test_compact_config_is_the_same_codec(codec_id):
    """Format 1.1 writes configs without their default parameters: the reader's codec is the same."""
    cls = registered_codecs()[codec_id]
    examples, _, _ = CONTRACTS[codec_id]
    for codec in examples + ([cls()] if all(f.default is not dataclasses.MISSING for f in dataclasses.fields(cls)) else []):
        full = codec.get_config()
        small = compact_config(full)
        assert "animz." + small["id"] == codec_id and set(small) <= set(full)
        assert codec_from_config(full_config(json.loads(json.dumps(small)))) == codec_from_config(full) == codec
        assert codec_from_config({**small, "id": codec_id}) == codec  # from_config fills the defaults
        assert full_config(small) == full
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        assert all(json.dumps(full[k]) == json.dumps(defaults[k]) for k in set(full) - set(small))


def test_compact_config_keeps_values_that_only_compare_equal():
    """-0.0 == 0.0 and True == 1 in Python, but they are not the default in the file."""
    assert compact_config(InterpolateCodec(-0.0).get_config()) == {"id": "predict.interpolate", "target_time": -0.0}
    assert compact_config(InterpolateCodec(0.0).get_config()) == {"id": "predict.interpolate"}
