"""Normals that are not unit length (format 1.2): a direction within the angle bound and a
length within the length bound (``animz.quantize.octahedral-length``), zero normals exactly
zero, ``--bound normals.length=...``, and ``verify --source`` checking both bounds."""
from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest
from pxr import Usd, Vt

import pipeline
from pipeline.attrchunk import choose_quantizer
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.inspect import verify_against_source
from stages.errors import ConfigError
from stages.normal_length import OctahedralLengthQuantizer, length_error, lengths
from stages.octahedral import OctahedralQuantizer, angle_between

sys.path.insert(0, os.path.dirname(__file__))
from production_attrs import scale_normals, write_attrs_stage  # noqa: E402

NORMALS = "/Root/Cloth.normals"


@pytest.fixture(scope="module")
def scaled(tmp_path_factory):
    folder = tmp_path_factory.mktemp("normal-length")
    src = scale_normals(write_attrs_stage(str(folder / "src.usdc"), n=9, frames=6, extras=False))
    out = str(folder / "s.animz")
    encode_file(src, out, EncodeOptions(tolerance=1e-3))
    return src, out, folder


def _codec(path, attr=NORMALS):
    with pipeline.open(path) as r:
        return [next(c for c in e.ref.meta["streams"][0]["codecs"] if c["id"] != "animz.weld")  # the quantiser
                for e in r.attribute_chunks(attr)]


def test_non_unit_normals_within_both_bounds(scaled):
    src, out, _ = scaled
    assert {c["id"] for c in _codec(out)} == {"animz.quantize.octahedral-length"}
    stage = Usd.Stage.Open(src)
    attr = stage.GetAttributeAtPath(NORMALS)
    with pipeline.open(out) as r:
        info = r.attribute_info(NORMALS)
        angle, length = info["bound"]["angle_deg"], info["length_bound"]["absolute"]
        first = np.asarray(attr.Get(1.0), np.float64)
        assert length == pytest.approx(1e-4 * lengths(first).max())   # the default: 1e-4 x the longest
        for t in attr.GetTimeSamples():
            want, got = np.asarray(attr.Get(t)), r.attribute_frame(t, NORMALS)
            zero = ~want.any(axis=1)
            assert zero.sum() == 3 and got[zero].tobytes() == np.zeros((3, 3), np.float32).tobytes()
            assert got[~zero].any(axis=1).all()
            assert np.degrees(angle_between(want[~zero], got[~zero])).max() <= angle
            assert np.abs(lengths(got) - lengths(want)).max() <= length
            assert np.abs(lengths(want) - 1).max() > 0.1   # really not unit
    report = verify_against_source(out, src)
    row = next(a for a in report["attributes"] if a["path"] == NORMALS)
    assert not report["violations"] and 0 < row["max_length_error"] <= length and 0 < row["max_error"] <= angle


def test_length_bound_override_and_lossless(scaled, tmp_path):
    src, out, _ = scaled
    loose, exact = str(tmp_path / "loose.animz"), str(tmp_path / "exact.animz")
    encode_file(src, loose, EncodeOptions(tolerance=1e-3, bounds=("normals.length=1e-2",)))
    encode_file(src, exact, EncodeOptions(tolerance=1e-3, bounds=("/Root/Cloth.normals.length=lossless",)))
    with pipeline.open(loose) as r:
        assert r.attribute_info(NORMALS)["length_bound"] == {"absolute": 1e-2}
    assert _codec(loose)[0]["length_step"] > 10 * _codec(out)[0]["length_step"]
    assert {c["id"] for c in _codec(exact)} == {"animz.quantize.float-bits"}   # as format 1.1 stored them
    sizes = {p: os.path.getsize(p) for p in (loose, out, exact)}
    assert sizes[loose] < sizes[out] < sizes[exact]
    assert not verify_against_source(exact, src)["violations"]


@pytest.mark.parametrize("text", ["normals.length=0.5deg"])
def test_length_bound_must_be_a_length(scaled, tmp_path, text):
    src, _, _ = scaled
    with pytest.raises(ConfigError, match="a length, not an angle"):
        encode_file(src, str(tmp_path / "x.animz"), EncodeOptions(tolerance=1e-3, bounds=(text,)))


def test_verify_catches_a_length_off_bound(scaled, tmp_path):
    """The same directions, lengths 1% longer in the source: the angle holds, the length fails."""
    src, out, _ = scaled
    other = str(tmp_path / "longer.usdc")
    stage = Usd.Stage.Open(src)
    stage.Export(other)
    longer = Usd.Stage.Open(other)
    attr = longer.GetAttributeAtPath(NORMALS)
    for t in attr.GetTimeSamples():
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(attr.Get(t), np.float32) * np.float32(1.01)), t)
    longer.GetRootLayer().Save()
    report = verify_against_source(out, other)
    assert any("max length error" in v and NORMALS in v for v in report["violations"])
    assert not any("max error" in v and NORMALS in v and "length" not in v for v in report["violations"])


def test_unit_normals_keep_the_plain_octahedral_coding(tmp_path):
    src = write_attrs_stage(str(tmp_path / "unit.usdc"), n=7, frames=4, extras=False)
    out = str(tmp_path / "u.animz")
    encode_file(src, out, EncodeOptions(tolerance=1e-3))
    assert {c["id"] for c in _codec(out)} == {"animz.quantize.octahedral"}
    with pipeline.open(out) as r:
        assert r.attribute_info(NORMALS)["length_bound"] == {"absolute": pytest.approx(1e-4)}
    assert not verify_against_source(out, src)["violations"]


def test_chooser_falls_back_to_exact_when_the_length_cannot_be_met():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(2, 30, 3)).astype(np.float16)
    q, error = choose_quantizer("unit_vector", {"angle_deg": 0.5}, v, length=1e-6)  # below half resolution
    assert q.codec_id == "animz.quantize.float-bits" and error == 0.0
    q, error = choose_quantizer("unit_vector", {"angle_deg": 0.5}, v.astype(np.float32), length=1e-3)
    assert isinstance(q, OctahedralLengthQuantizer) and 0 < error <= 0.5
    q, _ = choose_quantizer("unit_vector", {"angle_deg": 0.5}, v.astype(np.float32), length=None)
    assert q.codec_id == "animz.quantize.float-bits"   # no length bound: stored exactly, as in 1.1


def test_length_error_counts_unit_pairs_as_exact():
    unit = np.float32([[1.0005, 0, 0], [0, 2.0, 0]])
    assert length_error(unit, OctahedralQuantizer(12).decode(OctahedralQuantizer(12).encode(unit[None]))[0]) \
        == pytest.approx(1.0)  # the second row: length 2 decoded as 1; the first counts 0
    assert length_error(unit[:1], np.float32([[1.0, 0, 0]])) == 0.0
    assert math.isinf(length_error(np.float32([[np.nan, 0, 0]]), np.float32([[1, 0, 0]])))


def test_exactly_stored_non_finite_normals_verify_clean(scaled, tmp_path):
    """A NaN or inf normal makes its chunk stored exactly: verify --source finds no length error
    there (identical values, NaN included, count 0 as for the angle)."""
    src, _, _ = scaled
    other, out = str(tmp_path / "nan.usdc"), str(tmp_path / "nan.animz")
    Usd.Stage.Open(src).Export(other)
    stage = Usd.Stage.Open(other)
    attr = stage.GetAttributeAtPath(NORMALS)
    first = attr.GetTimeSamples()[0]
    n = np.asarray(attr.Get(first), np.float32).copy()
    n[4], n[5, 0] = np.nan, np.inf
    attr.Set(Vt.Vec3fArray.FromNumpy(n), first)
    stage.GetRootLayer().Save()
    encode_file(other, out, EncodeOptions(tolerance=1e-3))
    assert "animz.quantize.float-bits" in {c["id"] for c in _codec(out)}
    report = verify_against_source(out, other)
    row = next(a for a in report["attributes"] if a["path"] == NORMALS)
    assert report["violations"] == [] and 0 <= row["max_length_error"] <= row["length_bound"]["absolute"]
    assert length_error(n, n.copy()) == 0.0 < length_error(n, np.where(np.isfinite(n), n, 0))


def test_a_hostile_length_step_is_one_error_without_numpy_warnings():
    """Lengths past the float range are refused by the codec (FormatError upstream), with no
    RuntimeWarning printed as a second line."""
    import warnings
    q = OctahedralLengthQuantizer(12, 1e308)
    lattice = np.array([[[0, 0, 10]]], np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="outside the float32 range"):
            q.decode(lattice, None, (1, 1, 3))
