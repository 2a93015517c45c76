"""The contract every registered codec keeps, generated from the registry.

A codec registered without an entry in CONTRACTS fails ``test_every_registered_codec_has_a_contract``,
so a new codec cannot skip these tests. Each entry gives example instances, configs a reader
must refuse, and a round trip on random data (encode then decode gives the input back, or
within the codec's bound).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import stages.affine_predict  # noqa: F401  (registers its codec)
import stages.entropy  # noqa: F401
import stages.intra  # noqa: F401
import stages.layout  # noqa: F401
import stages.quantize  # noqa: F401
import stages.spatial  # noqa: F401
import stages.temporal  # noqa: F401
from stages.affine_predict import AffinePredictor
from stages.codec import Component, codec_from_config, register, registered_codecs
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError
from stages.intra import TreeDeltaIntra, forest_from_faces
from stages.keyframes import AdaptiveKeyframes
from stages.layout import ResidualLayout
from stages.quantize import Float32BitsQuantizer, UniformQuantizer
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


def _uniform(codec, rng):
    pts = rng.normal(0, 3, (6, 3)).astype(np.float32)
    back = codec.decode(codec.encode(pts))
    assert back.dtype == np.float32 and np.abs(back - pts).max() <= codec.step / 2 * 1.0001


def _float_bits(codec, rng):
    pts = rng.normal(0, 3, (6, 3)).astype(np.float32)
    pts[0] = [-0.0, np.inf, np.nan]
    assert codec.decode(codec.encode(pts)).view(np.uint32).tobytes() == pts.view(np.uint32).tobytes()


def _zstd(codec, rng):
    values = rng.integers(-(1 << 40), 1 << 40, 257)
    assert np.array_equal(codec.decode(codec.encode(values), values.size), values)
    with pytest.raises(FormatError):
        codec.decode(codec.encode(values), values.size + 1)


def _intra(codec, rng):
    forest, lat = _strip(), _lattice(rng)[0]
    assert np.array_equal(codec.decode(codec.encode(lat, forest), forest), lat)


def _temporal(codec, rng):
    lat = _lattice(rng)
    assert np.array_equal(codec.decode(lat[0], codec.encode(lat)), lat)


def _spatial(codec, rng):
    forest, res = _strip(), _lattice(rng)
    assert np.array_equal(codec.decode(codec.encode(res, forest), forest), res)


def _layout(codec, rng):
    forest, res = _strip(), _lattice(rng)
    flat = codec.encode(res, forest.order).ravel()
    assert np.array_equal(codec.decode(flat, res.shape[0], res.shape[1], forest.order), res)


def _affine(codec, rng):
    lat = _lattice(rng, vertices=80)
    labels = (np.arange(80) // 20).astype(np.int64)
    residuals, deltas = codec.encode(lat, labels, 4)
    assert np.array_equal(codec.decode(lat[0], residuals, labels, deltas), lat)


CONTRACTS = {
    "animz.quantize.uniform": ([UniformQuantizer(0.25), UniformQuantizer(1e-3)],
                               [{"step": 0}, {"step": -1.0}, {"step": "x"}, {}], _uniform),
    "animz.quantize.float32-bits": ([Float32BitsQuantizer()], [{"step": 1.0}], _float_bits),
    "animz.entropy.zstd-planes": ([ZstdResidualCodec(3), ZstdResidualCodec(19, long_distance=True)],
                                  [{"level": 0}, {"level": 99}, {"long_distance": "yes"}], _zstd),
    "animz.intra.tree-delta": ([TreeDeltaIntra()], [{"order": 1}], _intra),
    "animz.predict.temporal": ([TemporalPredictor(1), TemporalPredictor(2)], [{"order": 3}, {"order": "1"}],
                               _temporal),
    "animz.predict.spatial": ([SpatialPredictor(m) for m in ("none", "parent", "mean")],
                              [{"mode": "median"}], _spatial),
    "animz.layout.transpose": ([ResidualLayout(v, a) for v in ("native", "forest") for a in ("fva", "avf", "afv")],
                               [{"vertices": "random"}, {"axes": "vaf"}], _layout),
    "animz.predict.affine": ([AffinePredictor(), AffinePredictor(12, 2)], [{"a_bits": 4, "b_bits": 8},
                                                                           {"a_bits": 30}], _affine),
}


def test_every_registered_codec_has_a_contract():
    assert set(registered_codecs()) == set(CONTRACTS)


def test_only_codecs_are_registered():
    """Keyframe policies and segmenters have configs but decode nothing: not in the registry."""
    for component in (AdaptiveKeyframes(16), MotionSphereSegmenter()):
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
