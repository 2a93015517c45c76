"""Attribute tracks (issue 11 parts 1-2): kind codecs, attribute chunks, end to end, CLI bounds."""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.attrchunk import decode_attribute_chunk, encode_attribute_chunk, error_in_own_terms
from stages.attributes import parse_bound
from stages.neighbours import chain, corners, curves
from stages.codec import codec_from_config
from stages.components import ComponentQuantizer, FloatBitsQuantizer, IntegerQuantizer
from stages.errors import ConfigError, FormatError
from stages.intra import forest_from_faces
from stages.octahedral import OctahedralQuantizer, angle_between, bits_for_angle
from stages.quaternion import QuaternionQuantizer, bits_for_rotation, rotation_angle

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from production_attrs import write_attrs_stage, write_points_only  # noqa: E402

finite = st.floats(-1.0, 1.0, allow_nan=False, width=32)
EDGE_VECTORS = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0],
                         [-0.0, -0.0, -1.0], [1, 1, 0], [1, -1, 0], [-1, 1, 0], [0.5, 0.5, -0.0], [1, 1, -1e-9]],
                        np.float64)


def _unit(v):
    v = np.asarray(v, np.float64)
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


# ---- octahedral --------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, (32, 3), elements=finite), st.floats(0.05, 10.0))
def test_octahedral_within_angle(raw, angle_deg):
    raw = np.where(np.abs(raw).sum(1, keepdims=True) < 1e-3, np.float32([0, 0, 1]), raw)
    vectors = _unit(np.concatenate([raw, EDGE_VECTORS]))
    q = OctahedralQuantizer(bits=bits_for_angle(math.radians(angle_deg)))
    decoded = q.decode(q.encode(vectors))
    assert np.degrees(angle_between(vectors, decoded)).max() <= angle_deg


def test_octahedral_folds_and_poles_exact_on_lattice():
    q = OctahedralQuantizer(bits=10)
    vectors = _unit(EDGE_VECTORS[:6])
    assert np.degrees(angle_between(vectors, q.decode(q.encode(vectors)))).max() < 1e-4
    assert (q.encode(np.float32([[0, 0, -1]])) == q.encode(np.float32([[-0.0, -0.0, -1]]))).all()


def test_octahedral_config_and_bad_configs():
    q = OctahedralQuantizer(bits=11, dtype="float16")
    assert codec_from_config(q.get_config()) == q
    for bad in ({"bits": 1}, {"bits": 25}, {"bits": "9"}, {"dtype": "int8"}):
        with pytest.raises(FormatError):
            codec_from_config({"id": OctahedralQuantizer.codec_id, **bad})
    with pytest.raises(ValueError):
        q.decode(np.array([[2000, 0]]))


# ---- quaternion --------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, (32, 4), elements=finite), st.floats(0.05, 10.0))
def test_quaternion_within_angle_and_sign_free(raw, angle_deg):
    raw = np.where(np.abs(raw).sum(1, keepdims=True) < 1e-3, np.float32([0, 0, 0, 1]), raw)
    quats = _unit(raw)
    q = QuaternionQuantizer(bits=bits_for_rotation(math.radians(angle_deg)))
    decoded = q.decode(q.encode(quats))
    assert np.degrees(rotation_angle(quats, decoded)).max() <= angle_deg
    assert (q.encode(quats) == q.encode(-quats)).all()   # q and -q: the same rotation, the same code


def test_quaternion_edge_cases():
    edge = _unit([[0, 0, 0, 1], [0, 0, 0, -1], [1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [-0.5, 0.5, -0.5, 0.5],
                  [0.7071, 0.7071, 0, 0], [0, -0.0, 0, 1]])
    q = QuaternionQuantizer(bits=12)
    assert np.degrees(rotation_angle(edge, q.decode(q.encode(edge)))).max() <= 0.1
    assert codec_from_config(q.get_config()) == q
    with pytest.raises(ValueError):
        q.decode(np.array([[0, 0, 0, 4]]))


# ---- generic quantisers ------------------------------------------------------------------

@pytest.mark.parametrize("dtype", ["float16", "float64"])
def test_float_bits_lossless(dtype):
    v = np.array([0.0, -0.0, 1.5, -2.25, np.inf, -np.inf, np.nan, 1e-7], dtype)
    q = FloatBitsQuantizer(dtype)
    bits = f"u{v.dtype.itemsize}"
    assert (q.decode(q.encode(v)).view(bits) == v.view(bits)).all()


def test_integer_and_component_configs():
    for q in (IntegerQuantizer("uint64"), IntegerQuantizer("bool"), ComponentQuantizer((0.5, 0.25), "float64")):
        assert codec_from_config(q.get_config()) == q
    with pytest.raises(FormatError):
        codec_from_config({"id": ComponentQuantizer.codec_id, "steps": [0.0], "dtype": "float32"})
    with pytest.raises(ValueError):
        IntegerQuantizer("int8").decode(np.array([300]))


# ---- neighbour structures ----------------------------------------------------------------

def test_chain_curves_and_corner_forests():
    f = forest_from_faces(*_parts(curves(np.array([3, 4]), 7)), 7)
    assert list(f.parent) == [-1, 0, 1, -1, 3, 4, 5]        # each vertex's parent: the one before it
    f = forest_from_faces(*_parts(chain(4)), 4)
    assert list(f.parent) == [-1, 0, 1, 2]
    counts, idx = np.array([4, 4]), np.array([0, 1, 4, 3, 1, 2, 5, 4])
    lifted = corners(counts, idx, 6, idx.size)
    f = forest_from_faces(*_parts(lifted), idx.size)
    assert f.parent[4] == 1 and f.parent[7] == 2            # a shared vertex's later corner hangs off its first


def _parts(t):
    return t.face_counts, t.face_indices


# ---- attribute chunks --------------------------------------------------------------------

def _forest(v):
    return forest_from_faces(*_parts(chain(v)), v)


@pytest.mark.parametrize("kind,bound,make", [
    ("unit_vector", {"angle_deg": 0.5}, lambda r: _unit(r.normal(size=(6, 50, 3)))),
    ("rotation", {"angle_deg": 0.3}, lambda r: _unit(r.normal(size=(6, 50, 4))).astype(np.float16)),
    ("generic", {"absolute": 1e-3}, lambda r: r.random((6, 50, 2)).astype(np.float32)),
    ("generic", {"absolute": 1e-2}, lambda r: r.random((6, 50)).astype(np.float64)),
    ("vector", {"tolerance": 1e-3}, lambda r: r.random((6, 50, 3)).astype(np.float32)),
    ("integer", {"lossless": True}, lambda r: r.integers(-5, 5, (6, 50)).astype(np.int64)),
    ("generic", {"lossless": True}, lambda r: r.random((6, 50, 3)).astype(np.float16)),
])
def test_attribute_chunk_round_trip_within_bound(kind, bound, make):
    values = make(np.random.default_rng(5))
    forest = _forest(values.shape[1])
    meta, body, error = encode_attribute_chunk(values, forest, kind, bound, 19)
    decoded = decode_attribute_chunk(meta, body, forest)
    assert decoded.shape == values.shape and decoded.dtype == values.dtype
    limit = 0.0 if "lossless" in bound else next(iter(bound.values()))
    worst = max(error_in_own_terms(kind, values[f], decoded[f]) for f in range(values.shape[0]))
    assert worst <= limit and abs(worst - error) <= 1e-6 * max(limit, 1)
    if limit == 0.0:
        assert decoded.tobytes() == values.tobytes()


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@pytest.mark.parametrize("kind,bound,make", [
    ("unit_vector", {"angle_deg": 0.5}, lambda r: _unit(r.normal(size=(1, 50, 3)))),
    ("generic", {"absolute": 1e-2}, lambda r: r.random((1, 50)).astype(np.float64)),
    ("integer", {"lossless": True}, lambda r: r.integers(-5, 5, (1, 50)).astype(np.int64)),
])
def test_single_frame_attribute_chunk_round_trips(kind, bound, make, effort):
    """One frame (a chunk cut at max_interval + 1 frames): no inter values, so an empty inter
    stream, which the runner requires of a stream holding none (not a zstd frame of nothing)."""
    values = make(np.random.default_rng(6))
    forest = _forest(values.shape[1])
    meta, body, error = encode_attribute_chunk(values, forest, kind, bound, 19, effort)
    decoded = decode_attribute_chunk(meta, body, forest)
    assert decoded.shape == values.shape and decoded.dtype == values.dtype
    limit = 0.0 if "lossless" in bound else next(iter(bound.values()))
    assert error_in_own_terms(kind, values[0], decoded[0]) <= limit


def test_non_unit_normals_are_kept_exactly():
    values = np.random.default_rng(1).normal(size=(3, 20, 3)).astype(np.float32) * 2
    forest = _forest(20)
    meta, body, _ = encode_attribute_chunk(values, forest, "unit_vector", {"angle_deg": 0.5}, 19)
    assert meta["streams"][0]["codecs"][0] == {"id": "animz.quantize.float-bits", "dtype": "float32"}
    assert decode_attribute_chunk(meta, body, forest).tobytes() == values.tobytes()


def test_error_in_own_terms_notices_damage():
    a = _unit(np.random.default_rng(2).normal(size=(10, 3)))
    b = a.copy()
    b[3] = _unit([[1, 0, 0]])[0]
    assert error_in_own_terms("unit_vector", a, b) > 1.0
    assert error_in_own_terms("integer", np.arange(3), np.array([0, 1, 3])) == math.inf
    assert error_in_own_terms("generic", None, a) == math.inf


# ---- --bound parsing ---------------------------------------------------------------------

def test_parse_bound():
    assert parse_bound("normals=0.25deg")[1].as_dict() == {"angle_deg": 0.25}
    assert parse_bound("velocities=0.01")[1].as_dict() == {"absolute": 0.01}
    assert parse_bound("displayColor=lossless")[1].as_dict() == {"lossless": True}
    assert parse_bound("primvars:heat = 1e-3rel")[1].key == "relative"
    for bad in ("normals", "normals=", "normals=-1", "normals=abc", "=1", "a=1e999", "a=0"):
        with pytest.raises(ConfigError):
            parse_bound(bad)


# ---- end to end --------------------------------------------------------------------------

def _animz(*args, check=True):
    env = {**os.environ, "PYTHONPATH": ROOT}
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True, env=env)
    if check and done.returncode:
        raise AssertionError(done.stderr)
    return done


@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("attrs")
    src = write_attrs_stage(str(folder / "cache.usdc"))
    out = str(folder / "cache.animz")
    report = json.loads(_animz("encode", src, "-o", out, "--json", "--bound", "heat=lossless").stdout)
    return src, out, report, folder


def test_every_attribute_is_a_track(encoded):
    src, out, report, _ = encoded
    kinds = {a["path"]: a["kind"] for a in report["attributes"]}
    assert kinds["/Root/Cloth.normals"] == "unit_vector" and kinds["/Root/Rocks.orientations"] == "rotation"
    assert kinds["/Root/Spray.points"] == "position" and kinds["/Root/Hair.points"] == "position"
    assert kinds["/Root/Spray.ids"] == "integer" and kinds["/Root/Cloth.velocities"] == "vector"
    assert {"/Root/Cloth.primvars:displayColor", "/Root/Cloth.extent", "/Root/Panel.primvars:wobble",
            "/Root/Panel.primvars:normals", "/Root/Rocks.protoIndices", "/Root/Hair.widths"} <= set(kinds)
    bounds = {a["path"]: a["bound"] for a in report["attributes"]}
    assert bounds["/Root/Cloth.normals"] == {"angle_deg": 0.5}
    assert bounds["/Root/Cloth.primvars:displayColor"] == {"absolute": 1 / 1024}
    assert bounds["/Root/Panel.primvars:heat"] == {"lossless": True}
    assert bounds["/Root/Cloth.velocities"]["tolerance"] == pytest.approx(report["tracks"][0]["tolerance"] * 24)
    spray = next(a for a in report["attributes"] if a["path"] == "/Root/Spray.points")
    assert spray["chunks"] == 2    # the particle count changes half way: a new interval


def test_verify_against_source_in_own_terms(encoded):
    src, out, _, _ = encoded
    done = _animz("verify", out, "--source", src, "--json")
    report = json.loads(done.stdout)
    assert report["bad"] == []
    rows = {a["path"]: a for a in report["against_source"]["attributes"]}
    assert rows["/Root/Panel.primvars:heat"]["max_error"] == 0.0
    assert 0 < rows["/Root/Cloth.normals"]["max_error"] <= 0.5


def test_decoded_stage_keeps_types_interpolation_and_values(encoded):
    from pxr import Usd, UsdGeom
    src, out, _, folder = encoded
    back = str(folder / "back.usdc")
    _animz("decode", out, "-o", back)
    a, b = Usd.Stage.Open(src), Usd.Stage.Open(back)
    for path in ("/Root/Cloth.normals", "/Root/Cloth.primvars:displayColor", "/Root/Rocks.orientations",
                 "/Root/Spray.ids", "/Root/Panel.primvars:heat", "/Root/Hair.widths", "/Root/Panel.primvars:normals"):
        x, y = a.GetAttributeAtPath(path), b.GetAttributeAtPath(path)
        assert y.GetTypeName() == x.GetTypeName(), path
        assert y.GetTimeSamples() == x.GetTimeSamples(), path
        assert y.GetMetadata("interpolation") == x.GetMetadata("interpolation"), path
    assert UsdGeom.Mesh(b.GetPrimAtPath("/Root/Cloth")).GetNormalsInterpolation() == "faceVarying"
    for t in (1.0, 7.0):
        assert list(b.GetAttributeAtPath("/Root/Spray.ids").Get(t)) == list(a.GetAttributeAtPath("/Root/Spray.ids").Get(t))
        heat_a = np.asarray(a.GetAttributeAtPath("/Root/Panel.primvars:heat").Get(t))
        assert np.asarray(b.GetAttributeAtPath("/Root/Panel.primvars:heat").Get(t)).tobytes() == heat_a.tobytes()
    indices = b.GetAttributeAtPath("/Root/Panel.primvars:normals:indices").Get()
    assert list(indices) == list(a.GetAttributeAtPath("/Root/Panel.primvars:normals:indices").Get())


def test_reader_api_and_header(encoded):
    import pipeline
    _, out, _, _ = encoded
    with pipeline.open(out) as r:
        assert r.tracks == ["/Root/Cloth"]
        assert r.header["format_version"] == [1, 6]
        info = r.attribute_info("/Root/Cloth.normals")
        assert info["kind"] == "unit_vector" and info["type"] == "normal3f[]" and info["neighbours"] == "corners"
        values = r.attribute_frame(3.0, "/Root/Cloth.normals")
        assert values.dtype == np.float32 and values.shape[1] == 3
        assert r.attribute_times("/Root/Spray.points").size == 12


def test_old_reader_refuses_a_1_1_header_cleanly(encoded):
    """A 1.0 reader validates the header first, with every track requiring ``frames``;
    attribute tracks have ``samples`` instead, so it refuses with one error rather than
    decoding the points and skipping the attribute records (kind 5) as damage."""
    import jsonschema
    from importlib import resources
    from pipeline.container import ContainerFile
    _, out, _, _ = encoded
    schema = json.loads(resources.files("schemas").joinpath("header.schema.json").read_text())
    item = schema["properties"]["tracks"]["items"]
    for key in ("if", "then", "else"):
        item.pop(key)
    item["required"] = ["path", "frames"]          # the 1.0 rule
    with ContainerFile(out) as f:
        header = f.header
    errors = list(jsonschema.Draft202012Validator(schema).iter_errors(header))
    assert errors and all("'frames' is a required property" in e.message for e in errors)
    assert len(errors) == len([t for t in header["tracks"] if "kind" in t])


def test_points_only_stage_is_accepted(tmp_path):
    src = write_points_only(str(tmp_path / "p.usdc"))
    out = str(tmp_path / "p.animz")
    report = json.loads(_animz("encode", src, "-o", out, "--json").stdout)
    assert [a["kind"] for a in report["attributes"]] == ["position"]
    done = _animz("verify", out, "--source", src)
    assert done.returncode == 0
    _animz("decode", out, "-o", str(tmp_path / "back.usda"))


def test_bad_bounds_exit_2_or_1(tmp_path, encoded):
    src = encoded[0]
    done = _animz("encode", src, "-o", str(tmp_path / "x.animz"), "--bound", "normals", check=False)
    assert done.returncode == 2 and "--bound" in done.stderr
    done = _animz("encode", src, "-o", str(tmp_path / "x.animz"), "--bound", "normals=0.25", check=False)
    assert done.returncode == 1 and done.stderr.startswith("animz: error:") and "angle" in done.stderr
    assert not os.path.exists(tmp_path / "x.animz")


def test_deterministic(tmp_path, encoded):
    src, out, _, _ = encoded
    again = str(tmp_path / "again.animz")
    _animz("encode", src, "-o", again, "--bound", "heat=lossless")
    assert open(again, "rb").read() == open(out, "rb").read()


def test_run_config_bounds(tmp_path, encoded):
    from pipeline.batch import load_config
    from pipeline.encoder import EncodeOptions
    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps({"bounds": {"normals": "0.25deg", "displayColor": "lossless"}}))
    options = EncodeOptions(bounds=load_config(str(cfg))["bounds"])
    assert options.bounds == ("normals=0.25deg", "displayColor=lossless")
    cfg.write_text(json.dumps({"bounds": {"normals": 5}}))
    with pytest.raises(ConfigError):
        load_config(str(cfg))
    with pytest.raises(ConfigError):
        EncodeOptions(bounds=("normals=xyz",))


def test_value_block_and_frame_slice(tmp_path):
    from pxr import Sdf, Usd
    src = write_attrs_stage(str(tmp_path / "b.usdc"), n=9, frames=8, particles=10, curves=2, instances=3)
    stage = Usd.Stage.Open(src)
    widths = stage.GetAttributeAtPath("/Root/Hair.widths")
    widths.Set(Sdf.ValueBlock(), 4.0)
    stage.GetRootLayer().Save()
    times, count = widths.GetTimeSamples(), len(widths.Get(5.0))
    out = str(tmp_path / "b.animz")
    _animz("encode", src, "-o", out)
    assert _animz("verify", out, "--source", src).returncode == 0
    back = str(tmp_path / "back.usda")
    _animz("decode", out, "-o", back)
    decoded_stage = Usd.Stage.Open(back)
    decoded = decoded_stage.GetAttributeAtPath("/Root/Hair.widths")
    assert decoded.GetTimeSamples() == times and decoded.Get(4.0) is None and len(decoded.Get(5.0)) == count
    part = str(tmp_path / "part.usda")
    _animz("decode", out, "-o", part, "--frames", "3:6")
    sliced = Usd.Stage.Open(part)
    assert sliced.GetAttributeAtPath("/Root/Cloth.normals").GetTimeSamples() == [3.0, 4.0, 5.0]
    assert sliced.GetAttributeAtPath("/Root/Rocks.orientations").GetTimeSamples() == [3.0, 4.0, 5.0]


def test_workers_give_the_same_bytes(tmp_path, encoded):
    src, out, _, _ = encoded
    parallel = str(tmp_path / "parallel.animz")
    _animz("encode", src, "-o", parallel, "--bound", "heat=lossless", "--workers", "2")
    assert open(parallel, "rb").read() == open(out, "rb").read()


def test_info_lists_attribute_tracks(encoded):
    _, out, report, _ = encoded
    info = json.loads(_animz("info", out, "--json").stdout)
    rows = {a["path"]: a for a in info["attributes"]}
    assert set(rows) == {a["path"] for a in report["attributes"]}
    assert rows["/Root/Cloth.normals"]["type"] == "normal3f[]" and rows["/Root/Cloth.normals"]["bytes"] > 0
    assert "/Root/Cloth.normals (unit_vector" in _animz("info", out).stdout


def test_emitted_particles_get_a_tolerance_and_new_intervals(tmp_path):
    src = write_points_only(str(tmp_path / "e.usdc"), frames=6, count=20, emitted=True)
    out = str(tmp_path / "e.animz")
    report = json.loads(_animz("encode", src, "-o", out, "--json").stdout)
    (track,) = report["attributes"]
    assert "tolerance" in track["bound"] and track["chunks"] == 6   # the count changes every frame
    assert _animz("verify", out, "--source", src).returncode == 0


def test_batch_encodes_points_only_stages_with_config_bounds(tmp_path):
    import pipeline
    from pipeline.batch import run_batch
    src = tmp_path / "src"
    src.mkdir()
    write_points_only(str(src / "p.usdc"))
    write_attrs_stage(str(src / "a.usdc"), n=7, frames=4, particles=6, curves=2, instances=2)
    records = run_batch(str(src), str(tmp_path / "dst"), {"bounds": {"normals": "0.25deg"}}, workers=1)
    assert sorted(r["status"] for r in records) == ["encoded", "encoded"]
    with pipeline.open(str(tmp_path / "dst" / "a.animz")) as r:
        assert r.attribute_info("/Root/Cloth.normals")["bound"] == {"angle_deg": 0.25}


def _with_quantizer(meta, **change):
    """``meta`` whose values' chain starts with a changed quantiser."""
    inter, *rest = meta["streams"]
    codecs = [{**inter["codecs"][0], **change}, *inter["codecs"][1:]]
    return {**meta, "streams": [{**inter, "codecs": codecs}, *rest]}


def test_damaged_attribute_chunks_are_format_errors():
    values = _unit(np.random.default_rng(4).normal(size=(4, 30, 3)))
    forest = _forest(30)
    meta, body, _ = encode_attribute_chunk(values, forest, "unit_vector", {"angle_deg": 1.0}, 19)
    for bad_meta, bad_body in (({**meta, "vertices": 31}, body), ({**meta, "dtype": "float64"}, body),
                               (meta, body[:-3]), (_with_quantizer(meta, bits=3), body),
                               (_with_quantizer(meta, id="animz.quantize.quaternion"), body)):
        with pytest.raises(FormatError):
            decode_attribute_chunk(bad_meta, bad_body, forest if bad_meta["vertices"] == 30 else _forest(31))


def test_flipped_byte_in_an_attribute_chunk_is_reported(tmp_path, encoded):
    import pipeline
    from pipeline.inspect import verify_file
    _, out, _, _ = encoded
    with pipeline.open(out) as r:
        entry = r.attribute_chunks("/Root/Cloth.normals")[0]
        at = entry.ref.body_offset + entry.ref.body_length // 2
    data = bytearray(open(out, "rb").read())
    data[at] ^= 0xFF
    broken = tmp_path / "broken.animz"
    broken.write_bytes(bytes(data))
    report = verify_file(str(broken))
    assert any("/Root/Cloth.normals" in b and "checksum" in b for b in report["bad"])
    with pipeline.open(str(broken)) as r:   # the other tracks still decode
        assert r.attribute_frame(2.0, "/Root/Cloth.velocities").shape[1] == 3


# ---- the decoded stage against the source, spec by spec ----------------------------------

MEASURES = {"unit_vector": "angle", "rotation": "rotation", "generic": "component",
            "position": "euclidean", "vector": "euclidean"}


def _decoded_diff(src, folder, tolerance=1e-3):
    """diff_stages of ``src`` and its round trip, each attribute track within its header bound
    measured in its kind's terms by tests/stage_diff.py (integers and lossless tracks exact)."""
    import pipeline
    from pipeline.encoder import EncodeOptions, encode_file
    from pipeline.usdio import write_decoded_stage
    from stage_diff import Bound, diff_stages
    dst, out = os.path.join(folder, "x.animz"), os.path.join(folder, "decoded.usdc")
    encode_file(src, dst, EncodeOptions(tolerance=tolerance))
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out)
        infos = [reader.attribute_info(p) for p in reader.attributes]
    bounds = {i["path"]: Bound(MEASURES[i["kind"]], next(iter(i["bound"].values())))
              for i in infos if "lossless" not in i["bound"]}
    return infos, diff_stages(src, out, {"points": tolerance, **bounds})


def test_production_attrs_stage_decodes_with_no_difference_beyond_bounds(tmp_path):
    src = write_attrs_stage(str(tmp_path / "a.usdc"), n=9, frames=6, particles=12, curves=3, instances=4)
    infos, diff = _decoded_diff(src, str(tmp_path))
    assert diff == []
    kinds = {i["kind"] for i in infos}
    assert {"unit_vector", "rotation", "generic", "position", "vector", "integer"} <= kinds
    by_path = {i["path"]: i["bound"] for i in infos}
    assert by_path["/Root/Cloth.normals"] == {"angle_deg": 0.5}
    assert by_path["/Root/Rocks.orientations"] == {"angle_deg": 0.5}


def test_production_stage_decodes_with_no_difference_beyond_bounds(tmp_path):
    from production import make_production_stage
    src = make_production_stage(str(tmp_path / "src" / "shot.usdc"))
    _, diff = _decoded_diff(src, str(tmp_path))
    assert diff == []


def test_stage_diff_sees_an_attribute_beyond_its_bound(tmp_path):
    """The differ is not blind: a normal turned by 1 degree fails a 0.5-degree bound, passes 2."""
    from pxr import Usd, Vt
    from stage_diff import Bound, diff_stages
    src = write_attrs_stage(str(tmp_path / "a.usdc"), n=5, frames=2, extras=False)
    other = str(tmp_path / "b.usdc")
    shutil.copyfile(src, other)
    stage = Usd.Stage.Open(other)
    attr = stage.GetAttributeAtPath("/Root/Cloth.normals")
    normals = np.asarray(attr.Get(2.0), np.float64)
    a = math.radians(1.0)
    x, z = normals[0, 0], normals[0, 2]
    normals[0, 0], normals[0, 2] = x * math.cos(a) - z * math.sin(a), x * math.sin(a) + z * math.cos(a)
    attr.Set(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)), 2.0)
    stage.GetRootLayer().Save()
    assert any("normals: time sample 2" in line for line in diff_stages(src, other, {"normals": Bound("angle", 0.5)}))
    assert diff_stages(src, other, {"normals": Bound("angle", 2.0)}) == []


def test_attribute_chunks_are_stream_chains_decoded_by_the_runner():
    """An attribute chunk's metadata lists descriptors like a point chunk's; the chain runner
    alone (no attribute-specific decoding) gives its values."""
    from pipeline.chain import decode_stream
    from pipeline.chunk import open_chunk
    values = _unit(np.random.default_rng(5).normal(size=(5, 30, 3)))
    forest = _forest(30)
    meta, body, _ = encode_attribute_chunk(values, forest, "unit_vector", {"angle_deg": 1.0}, 19)
    inter, key = meta["streams"]
    assert inter["name"] == "inter" and inter["shape"] == [5, 30, 3] and key["shape"] == [1, 30, 2]
    ids = [c["id"] for c in inter["codecs"]]
    assert ids[0] == "animz.quantize.octahedral" and ids[4] in ("animz.entropy.zstd-planes", "animz.entropy.zstd-bitplanes")
    assert [c["id"] for c in key["codecs"]] == ["animz.intra.tree-delta", "animz.layout.transpose",
                                                "animz.entropy.zstd-planes"]
    direct = decode_stream(*open_chunk(meta, body, forest, [5, 30, 3]))
    assert direct.tobytes() == decode_attribute_chunk(meta, body, forest).tobytes()
    assert np.degrees(angle_between(values.reshape(-1, 3), direct.reshape(-1, 3))).max() <= 1.0


@pytest.mark.parametrize("suffix,saves", [(".usdc", True), (".usda", False)])
def test_decoded_crate_is_saved_as_it_goes_and_slices(tmp_path, monkeypatch, suffix, saves):
    """Crate outputs are saved every SAVE_EVERY bytes of samples (bounded memory), text
    outputs once; either way --frames cuts every attribute track to the slice."""
    import pipeline
    from pipeline import usdio
    from pipeline.encoder import EncodeOptions, encode_file
    from pxr import Usd
    src = write_attrs_stage(str(tmp_path / "a.usdc"), n=7, frames=6, particles=6, curves=2, instances=2)
    dst = str(tmp_path / "a.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    done = []

    class Counting(usdio._Saver):
        def wrote(self, nbytes):
            super().wrote(nbytes)
            if self.layer is not None and self.pending == 0:
                done.append(nbytes)
    monkeypatch.setattr(usdio, "_Saver", Counting)
    monkeypatch.setattr(usdio, "SAVE_EVERY", 2000)
    out = str(tmp_path / f"part{suffix}")
    with pipeline.open(dst) as reader:
        usdio.write_decoded_stage(reader, out, start=2, stop=5)
    assert (len(done) > 3) == saves
    stage = Usd.Stage.Open(out)
    for path in ("/Root/Cloth.normals", "/Root/Rocks.orientations", "/Root/Spray.ids", "/Root/Cloth.points"):
        assert stage.GetAttributeAtPath(path).GetTimeSamples() == [2.0, 3.0, 4.0], path


def test_verify_reports_the_file_it_checked(tmp_path):
    """A file with attribute tracks: the report names the file, not the last attribute."""
    from pipeline.encoder import EncodeOptions, encode_file
    from pipeline.inspect import verify_file
    src, dst = write_attrs_stage(str(tmp_path / "a.usdc"), n=6, frames=4), str(tmp_path / "a.animz")
    encode_file(src, dst, EncodeOptions(relative_tolerance=1e-3))
    report = verify_file(dst)
    assert report["path"] == dst and report["bad"] == [] and report["complete"]


@pytest.mark.parametrize("kind,bound,length", [("generic", {"absolute": 1000.0}, None),
                                               ("unit_vector", {"angle_deg": 0.5}, 1.0)])
def test_half_values_near_the_top_of_their_range_stay_within_bound(kind, bound, length):
    """float16 values whose reach (value plus twice the bound) passes 65504: no NaN step (an
    internal error), the bound holds."""
    rng = np.random.default_rng(3)
    values = (rng.uniform(0.5, 1.0, (3, 12, 3)) * 6.5e4 / (math.sqrt(3.0) if kind == "unit_vector" else 1.0))
    values = values.astype(np.float16)
    forest = _forest(values.shape[1])
    meta, body, error = encode_attribute_chunk(values, forest, kind, bound, 19, length=length)
    decoded = decode_attribute_chunk(meta, body, forest)
    assert np.isfinite(decoded).all() and decoded.dtype == np.float16
    assert error <= next(iter(bound.values()))
    assert max(error_in_own_terms(kind, values[f], decoded[f]) for f in range(3)) <= next(iter(bound.values()))


@pytest.mark.parametrize("kind,bound,make", [
    ("generic", {"absolute": 1e-3}, lambda r: np.cumsum(r.normal(0, 0.01, (20, 600, 2)), axis=0).astype(np.float32)),
    ("unit_vector", {"angle_deg": 0.5}, lambda r: _unit(r.normal(size=(20, 600, 3)))),
])
def test_attribute_keys_follow_the_point_chunks_key_rule(kind, bound, make):
    """The default effort stores an attribute chunk's key as a point chunk's (``key_coding``):
    a key of fewer than 4,096 values in a larger chunk at zstd 19, fast at the chunk's level;
    both decode within the bound."""
    from pipeline.chunk import SMALL_CHUNK_VALUES
    values = make(np.random.default_rng(8))
    assert values.shape[1] * 2 < SMALL_CHUNK_VALUES < values.shape[0] * values.shape[1] * 2
    forest = _forest(values.shape[1])
    for effort, level in (("default", 19), ("fast", 1)):
        meta, body, error = encode_attribute_chunk(values, forest, kind, bound, 1, effort)
        key = next(s for s in meta["streams"] if s["name"] == "key")
        assert key["codecs"][-1]["level"] == level, effort
        decoded = decode_attribute_chunk(meta, body, forest)
        limit = next(iter(bound.values()))
        assert max(error_in_own_terms(kind, values[f], decoded[f]) for f in range(values.shape[0])) <= limit
