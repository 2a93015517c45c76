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
from stages.components import ComponentQuantizer, FloatBitsQuantizer, IntegerQuantizer
from stages.codec import ARRAY_ARRAY, ARRAY_BYTES, BYTES_BYTES, Component, codec_from_config, register, registered_codecs
from stages.entropy import ZstdBitPlanesCodec, ZstdCompressor, ZstdResidualCodec
from stages.errors import FormatError
from stages.interpolate import InterpolateCodec, interpolate_frames
from pipeline.chunkmeta import compact_config, full_config
from stages.intra import RawIntra, TreeDeltaIntra, forest_from_faces
from stages.keyframes import AdaptiveKeyframes, CostKeyframes
from stages.layout import ResidualLayout
from stages.normal_length import OctahedralLengthQuantizer, lengths
from stages.octahedral import OctahedralQuantizer, angle_between
from stages.quantize import Float32BitsQuantizer, UniformQuantizer
from stages.quaternion import QuaternionQuantizer, rotation_angle
from stages.raw import RawBytes
from stages.reference import ReferenceCodec
from stages.segment import MotionSphereSegmenter
from stages.spatial import SpatialPredictor
from stages.temporal import TemporalPredictor
from stages.weld import WeldCodec, codes_of, trajectory_groups


def _strip(n=40):
    """A triangle strip: a connected forest with a few levels."""
    tris = np.array([[i, i + 1, i + 2] for i in range(n - 2)], np.int32)
    return forest_from_faces(np.full(len(tris), 3, np.int32), tris.ravel(), n)


def _lattice(rng, frames=5, vertices=40, spread=1000, width=3):
    base = rng.integers(-spread, spread, (1, vertices, width))
    return base + np.cumsum(rng.integers(-20, 21, (frames, vertices, width)), axis=0)


WIDTHS = (3, 1, 2, 4)  # points; attribute lattices (scalars, octahedral, quaternions)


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
    for wrong in (1, 8, -1):  # any other count, within the same 8 or not
        with pytest.raises(FormatError):
            codec.decode(codec.encode(values), None, (values.size + wrong,))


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
    for width in WIDTHS:
        ctx, lat = ChainContext(_strip()), _lattice(rng, width=width)[:1]
        assert np.array_equal(_round_trip(codec, lat, ctx), lat)


def _temporal(codec, rng):
    for width in WIDTHS:
        lat = _lattice(rng, width=width)
        assert np.array_equal(_round_trip(codec, lat, ChainContext()), lat)  # frame 0 through the key stream


def _spatial(codec, rng):
    for width in WIDTHS:
        res = _lattice(rng, width=width)
        assert np.array_equal(_round_trip(codec, res, ChainContext(_strip())), res)


def _layout(codec, rng):
    for width in WIDTHS:
        res = _lattice(rng, width=width)
        assert np.array_equal(_round_trip(codec, res, ChainContext(_strip())), res)


def _unit_rows(rng, shape):
    v = rng.normal(size=shape)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _octahedral(codec, rng):
    vectors = _unit_rows(rng, (3, 20, 3)).astype(codec.dtype)
    back = _round_trip(codec, vectors, None)
    assert back.dtype == vectors.dtype
    step = 1.0 / ((1 << (codec.bits - 1)) - 1)
    assert np.degrees(angle_between(vectors.reshape(-1, 3), back.reshape(-1, 3))).max() <= np.degrees(2.2 * step)
    with pytest.raises(FormatError):
        codec.encoded_shape((3, 20, 4))


def _octahedral_length(codec, rng):
    vectors = _unit_rows(rng, (3, 20, 3)) * rng.uniform(0, 3, (3, 20, 1))
    vectors[0, :2] = 0.0                                  # zero normals: exactly zero again
    vectors = vectors.astype(codec.dtype)
    back = _round_trip(codec, vectors, None)
    assert back.dtype == vectors.dtype and not back[0, :2].any()
    step = 1.0 / ((1 << (codec.bits - 1)) - 1)
    live = lengths(vectors).reshape(-1) > 0
    angles = angle_between(vectors.reshape(-1, 3)[live], back.reshape(-1, 3)[live])
    assert np.degrees(angles).max() <= np.degrees(2.2 * step) + 0.05 * (codec.dtype == "float16")
    slack = 4 * float(np.spacing(np.asarray(3.0 * np.sqrt(3), codec.dtype)))
    assert np.abs(lengths(back) - lengths(vectors)).max() <= codec.length_step / 2 + slack
    with pytest.raises(FormatError):
        codec.encoded_shape((3, 20, 2))
    with pytest.raises(ValueError):
        codec.decode(np.array([[[0, 0, -1]]]))              # a negative length index


def _quaternion(codec, rng):
    quats = _unit_rows(rng, (3, 20, 4)).astype(codec.dtype)
    back = _round_trip(codec, quats, None)
    step = (2 ** -0.5) / ((1 << (codec.bits - 1)) - 1)
    assert back.dtype == quats.dtype
    assert rotation_angle(quats.reshape(-1, 4), back.reshape(-1, 4)).max() <= 4 * step + 1e-3
    with pytest.raises(FormatError):
        codec.encoded_shape((3, 20, 3))


def _components(codec, rng):
    c = len(codec.steps)
    values = rng.normal(0, 3, (3, 10) + ((c,) if c > 1 else ())).astype(codec.dtype)
    back = _round_trip(codec, values, None)
    assert back.shape == values.shape and back.dtype == values.dtype
    error = np.abs(back.astype(np.float64) - values.astype(np.float64)).reshape(3, 10, c)
    assert (error <= np.asarray(codec.steps) / 2 + np.spacing(np.abs(values).max().astype(codec.dtype))).all()
    with pytest.raises(FormatError):
        codec.encoded_shape((3, 10, c + 1))


def _float_bits_any(codec, rng):
    values = rng.normal(0, 3, (2, 7, 2)).astype(codec.dtype)
    values[0, 0] = [-0.0, np.nan]
    for v in (values, values[..., 0]):  # (N, V, C) and scalar (N, V) arrays
        back = _round_trip(codec, v, None)
        assert back.shape == v.shape and back.tobytes() == v.tobytes()


def _integer(codec, rng):
    info = np.iinfo(np.uint8 if codec.dtype == "bool" else codec.dtype)
    values = rng.integers(max(info.min, -1000), min(info.max, 1000) + 1, (3, 9)).astype(codec.dtype)
    back = _round_trip(codec, values, None)
    assert back.dtype == values.dtype and np.array_equal(back, values)
    if info.bits < 64:
        with pytest.raises(ValueError):  # outside the dtype: never wrapped around
            codec.decode(np.full((1, 2, 1), int(info.max) + 1, np.int64), None, (1, 2))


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


def _weld(codec, rng):
    lat = _lattice(rng, vertices=40)
    lat[:, 40 - (40 - codec.vertices):] = lat[:, :40 - codec.vertices]  # the last ones copy the first
    codes = codes_of(trajectory_groups(lat))
    ctx = ChainContext(forest=_strip(40), arrays={"welds": codes})
    assert int((codes == 0).sum()) == codec.vertices
    assert np.array_equal(_round_trip(codec, lat, ctx), lat)
    assert ctx.stream("welds") is codes and codec.inner_context(ctx).forest.order.size == codec.vertices
    for bad in (codes[:-1], np.r_[1, codes[1:]], np.r_[codes[:-1], 99]):  # short, first not new, too far back
        with pytest.raises(FormatError):
            codec.decode(lat[:, :codec.vertices], ChainContext(arrays={"welds": bad}), lat.shape)


def _reference(codec, rng):
    quantizer = codec_from_config(codec.lattice)
    lat = _lattice(rng, frames=len(codec.frames), vertices=30)
    earlier = {f: quantizer.decode(_lattice(rng, frames=1, vertices=30))[0] for f in set(codec.frames)}
    asked = []

    def frames(indices):
        asked.append(list(indices))
        return np.stack([earlier[f] for f in indices])
    ctx = ChainContext(reference=frames)
    under = quantizer.encode(np.stack([earlier[f] for f in codec.frames]))
    assert np.array_equal(codec.encode(lat, ctx), lat - under)  # the residual to each frame's reference
    assert np.array_equal(_round_trip(codec, lat, ctx), lat)
    residuals = lat - under
    asked.clear()
    assert np.array_equal(codec.decode(residuals[2], ctx.with_limit(3), lat.shape), lat[2])  # frame 2 alone
    assert asked == [[codec.frames[2]]]  # reads the one frame it is coded against
    assert np.array_equal(codec.decode(residuals[:2], ctx.with_limit(2), lat.shape), lat[:2])
    with pytest.raises(FormatError):  # the frames it is coded against are part of its decoding
        codec.decode(residuals, ChainContext(), lat.shape)
    with pytest.raises(FormatError):
        codec.decode(residuals, ChainContext(reference=lambda idx: np.stack([earlier[f] for f in idx])[:, :29]),
                     lat.shape)


CONTRACTS = {
    "animz.reference": ([ReferenceCodec((0, 1, 1, 2, 0), UniformQuantizer(0.25).get_config()),
                         ReferenceCodec((3, 4, 5, 6, 7), Float32BitsQuantizer().get_config())],
                        [{"frames": [], "lattice": {"id": "animz.quantize.float32-bits"}},
                         {"frames": [-1], "lattice": {"id": "animz.quantize.float32-bits"}},
                         {"frames": [True], "lattice": {"id": "animz.quantize.float32-bits"}},
                         {"frames": [0], "lattice": {"id": "animz.quantize.uniform", "step": 0}},
                         {"frames": [0], "lattice": "uniform"}, {"frames": [0]},
                         {"frames": [0], "lattice": {"id": "animz.predict.spatial", "mode": "none"}}], _reference),
    "animz.quantize.uniform": ([UniformQuantizer(0.25), UniformQuantizer(1e-3)],
                               [{"step": 0}, {"step": -1.0}, {"step": "x"}, {}], _uniform),
    "animz.quantize.float32-bits": ([Float32BitsQuantizer()], [{"step": 1.0}], _float_bits),
    "animz.entropy.zstd-planes": ([ZstdResidualCodec(3), ZstdResidualCodec(19, long_distance=True)],
                                  [{"level": 0}, {"level": 99}, {"long_distance": "yes"}], _zstd_planes),
    "animz.entropy.zstd-bitplanes": ([ZstdBitPlanesCodec(3), ZstdBitPlanesCodec(19, long_distance=True)],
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
    "animz.quantize.octahedral": ([OctahedralQuantizer(12), OctahedralQuantizer(9, "float16"),
                                   OctahedralQuantizer(20, "float64")],
                                  [{"bits": 1}, {"bits": 25}, {"bits": "9"}, {"dtype": "int8"}], _octahedral),
    "animz.quantize.octahedral-length": ([OctahedralLengthQuantizer(12, 1e-3), OctahedralLengthQuantizer(9, 0.01, "float16"),
                                          OctahedralLengthQuantizer(20, 1e-6, "float64")],
                                         [{"bits": 1}, {"length_step": 0}, {"length_step": -1e-3}, {"length_step": "x"},
                                          {"length_step": float("inf")}, {"length_step": True}, {"dtype": "int8"}],
                                         _octahedral_length),
    "animz.quantize.quaternion": ([QuaternionQuantizer(12), QuaternionQuantizer(10, "float16")],
                                  [{"bits": 0}, {"bits": 30}, {"dtype": "float128"}], _quaternion),
    "animz.quantize.components": ([ComponentQuantizer((0.01,)), ComponentQuantizer((0.5, 0.25, 0.125), "float64"),
                                   ComponentQuantizer((0.01, 0.02), "float16")],
                                  [{"steps": []}, {"steps": [0.0]}, {"steps": [-1.0]}, {"dtype": "int32"}],
                                  _components),
    "animz.quantize.float-bits": ([FloatBitsQuantizer("float16"), FloatBitsQuantizer("float32"),
                                   FloatBitsQuantizer("float64")], [{"dtype": "int16"}, {"dtype": 3}],
                                  _float_bits_any),
    "animz.quantize.integer": ([IntegerQuantizer(d) for d in ("bool", "uint8", "int32", "int64")],
                               [{"dtype": "float32"}, {"dtype": "int128"}], _integer),
    "animz.weld": ([WeldCodec(20), WeldCodec(30)], [{"vertices": 0}, {"vertices": "3"}, {"vertices": True}], _weld),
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
