"""Attribute tracks between samples: ``Reader.attribute_frame(t, path)`` gives what
``UsdAttribute.Get(t)`` gives on the source stage (within the track's bound; bit for bit from a
lossless file where USD's arithmetic is reproduced), and ``animz frame --attribute``."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

import pipeline
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.timesamples import bracket, interpolate
from stages.errors import FrameNotFoundError
from stages.quaternion import rotation_angle

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOL = 1e-3
TIMES = (1.0, 2.0, 3.0, 4.0, 5.0)
BETWEEN = (0.5, 1.25, 1.5, 2.7, 3.5, 4.01, 4.99, 7.0)
BLOCK = 4.0   # user:glow is blocked at 4: held before it, no value from it to 5


def _f32(a):
    return np.ascontiguousarray(a, np.float32)


def _write_stage(path: str) -> str:
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(24)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    n = 8
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    base = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    mesh = UsdGeom.Mesh.Define(stage, "/World/M")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([4] * a.size))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(np.stack([a, a + 1, a + n + 1, a + n], 1).ravel()
                                                              .astype(np.int32)))
    api = UsdGeom.PrimvarsAPI(mesh)
    colour = api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
    heat = api.CreatePrimvar("heat", Sdf.ValueTypeNames.HalfArray, UsdGeom.Tokens.vertex)
    label = api.CreatePrimvar("label", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
    spray = UsdGeom.Points.Define(stage, "/World/Spray")
    glow = spray.GetPrim().CreateAttribute("user:glow", Sdf.ValueTypeNames.FloatArray)
    rocks = UsdGeom.PointInstancer.Define(stage, "/World/Rocks")
    spin = rocks.GetPrim().CreateAttribute("user:spin", Sdf.ValueTypeNames.QuatfArray)
    rng = np.random.default_rng(3)
    axis = rng.normal(size=(12, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    for t in TIMES:
        z = 0.2 * np.sin(2 * base[:, 0] + 0.4 * t)
        points = base + np.stack([0 * z, 0 * z, z], 1)
        normals = np.stack([-0.4 * np.cos(2 * base[:, 0] + 0.4 * t), 0 * z, np.ones_like(z)], 1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(points)), t)
        mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(normals)), t)
        mesh.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.stack([0 * z, 0 * z, 2 + z], 1))), t)
        colour.Set(Vt.Vec3fArray.FromNumpy(_f32(np.clip(np.stack([0.5 + z, 0.2 + 0.1 * t + 0 * z, 0.8 + 0 * z], 1),
                                                        0, 1))), t)
        heat.Set(Vt.HalfArray.FromNumpy((np.sin(base[:, 0] + 0.3 * t) * 4).astype(np.float16)), t)
        label.Set(Vt.IntArray.FromNumpy((np.arange(n * n) + int(t)).astype(np.int32)), t)
        live = 6 if t < 3 else 9     # a size change between 2 and 3: USD holds the value at 2
        spray.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(rng.normal(size=(live, 3)) * 0.01 + t)), t)
        spray.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.ones((live, 3)))), t)
        spray.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(_f32(0.1 + 0.01 * t + 0.001 * np.arange(live))), t)
        glow.Set(Sdf.ValueBlock() if t == BLOCK else Vt.FloatArray.FromNumpy(_f32(np.arange(5) * t)), t)
        angle = 0.3 * t
        quat = np.concatenate([axis * np.sin(angle / 2), np.full((12, 1), np.cos(angle / 2))], 1)
        quat[::3] *= -1        # the sign flips: slerp takes the shorter arc, as GfSlerp does
        rocks.GetPositionsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(axis * t)), t)
        rocks.GetOrientationsAttr().Set(Vt.QuathArray.FromNumpy(quat.astype(np.float16)), t)
        spin.Set(Vt.QuatfArray.FromNumpy(_f32(quat)), t)
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("attrframe")
    src = _write_stage(str(folder / "src.usda"))
    bounded, lossless = str(folder / "b.animz"), str(folder / "l.animz")
    encode_file(src, bounded, EncodeOptions(tolerance=TOL))
    encode_file(src, lossless, EncodeOptions(lossless=True))
    return src, bounded, lossless


_STAGES: dict = {}


def _source(src, path):
    stage = _STAGES.setdefault(src, Usd.Stage.Open(src))   # kept open: an attribute needs its stage
    return stage.GetAttributeAtPath(path)


def _bound(reader, path) -> float:
    return next(iter(reader.attribute_info(path)["bound"].values()))


@pytest.mark.parametrize("path", ["/World/M.velocities", "/World/M.primvars:displayColor", "/World/M.primvars:heat",
                                  "/World/Spray.widths", "/World/Rocks.positions"])
def test_linear_attributes_match_usd_within_the_bound(files, path):
    src, bounded, _ = files
    attr = _source(src, path)
    with pipeline.open(bounded) as r:
        kind, bound = r.attribute_info(path)["kind"], _bound(r, path)
        for t in BETWEEN:
            want, got = np.asarray(attr.Get(t)), r.attribute_frame(t, path)
            assert got.dtype == want.dtype and got.shape == want.shape, t
            diff = np.abs(got.astype(np.float64) - want.astype(np.float64)).reshape(len(want), -1)
            error = np.linalg.norm(diff, axis=1) if kind in ("vector", "position") else diff.max(axis=1)
            slack = 2 * float(np.spacing(np.abs(want).max()))   # the output's own rounding
            assert error.max() <= bound + slack, (t, error.max(), bound)


def test_normals_are_lerped_not_renormalised(files):
    """USD lerps the components of normal3f[]: a between-sample normal is shorter than 1. Each
    end within the angle bound moves the lerp by at most that angle's chord."""
    src, bounded, _ = files
    attr = _source(src, "/World/M.normals")
    with pipeline.open(bounded) as r:
        chord = 2 * math.sin(math.radians(_bound(r, "/World/M.normals")) / 2)
        for t in BETWEEN:
            want, got = np.asarray(attr.Get(t), np.float64), r.attribute_frame(t, "/World/M.normals")
            assert np.linalg.norm(got - want, axis=1).max() <= chord * (1 + 1e-6), t
            if t in (1.5, 3.5):
                assert np.linalg.norm(want, axis=1).min() < 1 - 1e-6     # USD did not renormalise
                assert np.abs(np.linalg.norm(got, axis=1) - np.linalg.norm(want, axis=1)).max() < chord


@pytest.mark.parametrize("path, dtype, ulp", [("/World/Rocks.user:spin", np.float32, 4e-7),
                                             ("/World/Rocks.orientations", np.float16, 2e-3)])
def test_quaternions_are_slerped_like_usd(files, path, dtype, ulp):
    src, bounded, lossless = files
    attr = _source(src, path)
    with pipeline.open(bounded) as r, pipeline.open(lossless) as exact:
        bound = _bound(r, path)
        for t in BETWEEN:
            want = np.asarray(attr.Get(t))
            got = r.attribute_frame(t, path)
            assert got.dtype == dtype
            assert np.degrees(rotation_angle(want, got)).max() <= bound * 1.001, t
            # from the exact samples: USD's slerp to the element type's rounding, never the lerp
            same = exact.attribute_frame(t, path)
            assert np.abs(same.astype(np.float64) - want).max() <= ulp, t
        lo, hi = (exact.attribute_frame(x, path).astype(np.float64) for x in (2.0, 3.0))
        lerped = 0.5 * lo + 0.5 * np.where((np.sum(lo * hi, 1) < 0)[:, None], -hi, hi)
        if dtype == np.float32:  # slerp is not the lerp (half precision hides the difference)
            assert np.abs(lerped - np.asarray(attr.Get(2.5))).max() > 10 * ulp


def test_lossless_file_interpolates_bit_for_bit(files):
    """Where animz reproduces USD's arithmetic (GfLerp: a float array in double, rounded once;
    vectors per product in the element type; half through float), a lossless file's
    between-sample values are USD's bit for bit, points included."""
    src, _, lossless = files
    stage = Usd.Stage.Open(src)
    with pipeline.open(lossless) as r:
        for path in ("/World/M.velocities", "/World/M.normals", "/World/M.primvars:displayColor",
                     "/World/M.primvars:heat", "/World/Spray.widths", "/World/Spray.user:glow"):
            for t in BETWEEN:
                want, got = stage.GetAttributeAtPath(path).Get(t), r.attribute_frame(t, path)
                if want is None:
                    assert got is None, (path, t)
                else:
                    assert got.tobytes() == np.asarray(want).tobytes(), (path, t)
        for t in BETWEEN:
            assert r.frame(t, "/World/M").tobytes() == np.asarray(stage.GetAttributeAtPath("/World/M.points").Get(t)).tobytes()


def test_integer_arrays_are_held(files):
    src, bounded, _ = files
    attr = _source(src, "/World/M.primvars:label")
    with pipeline.open(bounded) as r:
        for t in BETWEEN:
            got = r.attribute_frame(t, "/World/M.primvars:label")
            assert got.dtype == np.int32 and np.array_equal(got, np.asarray(attr.Get(t))), t
        assert np.array_equal(r.attribute_frame(1.99, "/World/M.primvars:label"),
                              r.attribute_frame(1.0, "/World/M.primvars:label"))


def test_a_size_change_holds_the_earlier_sample(files):
    src, bounded, _ = files
    attr = _source(src, "/World/Spray.widths")
    with pipeline.open(bounded) as r:
        got = r.attribute_frame(2.5, "/World/Spray.widths")
        assert len(got) == len(attr.Get(2.5)) == 6
        assert np.array_equal(got, r.attribute_frame(2.0, "/World/Spray.widths"))
        assert len(r.attribute_frame(3.5, "/World/Spray.widths")) == 9


def test_value_blocks_as_usd(files):
    src, bounded, _ = files
    attr = _source(src, "/World/Spray.user:glow")
    with pipeline.open(bounded) as r:
        for t in (3.5, 3.99):   # before a block: the earlier sample, held
            assert attr.Get(t) is not None
            assert np.array_equal(r.attribute_frame(t, "/World/Spray.user:glow"),
                                  r.attribute_frame(3.0, "/World/Spray.user:glow"))
        for t in (BLOCK, 4.5):  # at a block and after it until the next sample: no value
            assert attr.Get(t) is None and r.attribute_frame(t, "/World/Spray.user:glow") is None
        assert attr.Get(5.5) is not None and r.attribute_frame(5.5, "/World/Spray.user:glow") is not None


def test_exact_and_clamping(files):
    _, bounded, _ = files
    with pipeline.open(bounded) as r:
        path = "/World/M.velocities"
        with pytest.raises(FrameNotFoundError, match="no sample at time 1.5"):
            r.attribute_frame(1.5, path, exact=True)
        assert np.array_equal(r.attribute_frame(-3, path), r.attribute_frame(1.0, path))
        assert np.array_equal(r.attribute_frame(99, path), r.attribute_frame(5.0, path))
        assert r.attribute_path("velocities", "/World/M") == path
        assert r.attribute_path("heat") == "/World/M.primvars:heat"
        assert r.attribute_path("points") == "/World/Spray.points"   # the mesh's points are a point track
        with pytest.raises(FrameNotFoundError, match="2 attribute tracks named 'velocities'"):
            r.attribute_path("velocities")
        with pytest.raises(FrameNotFoundError):
            r.attribute_path("nope")


def test_bracket_and_interpolate_rules():
    assert bracket(1.5, [1, 2]) == (1.0, 2.0, 0.5)
    assert bracket(0.0, [1, 2]) == (1.0, None, 0.0) and bracket(3.0, [1, 2]) == (2.0, None, 0.0)
    assert bracket(1.5, [1, 3], [2]) == (1.0, None, 0.0)      # a block above: held
    assert bracket(2.5, [1, 3], [2]) == (None, None, 0.0)     # a block below: no value
    assert bracket(0.5, [3], [1]) == (None, None, 0.0)        # a block first: nothing before it
    a, b = np.float32([[1, 0, 0]]), np.float32([[0, 1, 0]])
    assert np.allclose(interpolate(a, b, 0.5, "normal3f[]"), [[0.5, 0.5, 0]])
    assert np.array_equal(interpolate(np.int32([1]), np.int32([3]), 0.5, "int[]"), [1])
    assert np.array_equal(interpolate(np.float32([1]), np.float32([3, 4]), 0.5, "float[]"), [1])


# ---- CLI -----------------------------------------------------------------------------------

CLI = [sys.executable, "-m", "pipeline.cli"]


def run(*args):
    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, env=env)


def test_cli_attribute_frame_npy_and_json(files, tmp_path):
    _, bounded, _ = files
    out = tmp_path / "n.npy"
    r = run("frame", bounded, "2.5", "--attribute", "/World/M.normals", "-o", out)
    assert r.returncode == 0, r.stderr
    with pipeline.open(bounded) as reader:
        want = reader.attribute_frame(2.5, "/World/M.normals")
    assert np.load(out).tobytes() == want.tobytes()
    r = run("frame", bounded, "2.5", "--attribute", "label", "--track", "/World/M", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["path"] == "/World/M.primvars:label" and doc["dtype"] == "int32" and doc["values"][0] == 2
    r = run("frame", bounded, "2.5", "--track", "/World/M", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["shape"] == [64, 3]


def test_cli_attribute_frame_usda(files, tmp_path):
    src, bounded, _ = files
    out = tmp_path / "n.usda"
    r = run("frame", bounded, "2.5", "--attribute", "/World/M.primvars:displayColor", "-o", out)
    assert r.returncode == 0, r.stderr
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/M"))
    colour = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor")
    assert colour.GetTypeName() == Sdf.ValueTypeNames.Color3fArray and colour.GetInterpolation() == "vertex"
    with pipeline.open(bounded) as reader:
        assert np.asarray(colour.Get()).tobytes() == reader.attribute_frame(2.5, "/World/M.primvars:displayColor").tobytes()
        assert np.asarray(mesh.GetPointsAttr().Get()).tobytes() == reader.frame(2.5, "/World/M").tobytes()
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == 49
    out = tmp_path / "q.usda"
    r = run("frame", bounded, "2.5", "--attribute", "/World/Rocks.orientations", "-o", out)
    assert r.returncode == 0, r.stderr
    written = Usd.Stage.Open(str(out))
    prim = written.GetPrimAtPath("/World/Rocks")
    assert prim.GetTypeName() == "PointInstancer"
    assert prim.GetAttribute("orientations").GetTypeName() == Sdf.ValueTypeNames.QuathArray


@pytest.mark.parametrize("args, message", [
    (["--attribute", "/World/M.nope", "-o", "{tmp}/o.npy"], "no attribute tracks named"),
    (["--attribute", "positions", "--track", "/World/M", "-o", "{tmp}/o.npy"], "no attribute tracks named"),
    (["--attribute", "/World/M.normals", "--exact", "-o", "{tmp}/o.npy"], "no sample at time 2.5"),
    (["--attribute", "/World/Spray.user:glow", "-o", "{tmp}/o.npy", "--time-override", "4.5"], "value block"),
])
def test_cli_attribute_errors_are_one_line(files, tmp_path, args, message):
    _, bounded, _ = files
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    time = "2.5"
    if "--time-override" in args:
        time = args[args.index("--time-override") + 1]
        args = args[:args.index("--time-override")]
    r = run("frame", bounded, time, *args)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert r.stderr.startswith("animz: error: ") and message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not os.path.exists(tmp_path / "o.npy")


@pytest.mark.parametrize("args", [["--attribute", "/World/M.normals", "-o", "x.ply"], ["-o", "x.npy", "--json"], []])
def test_cli_attribute_usage_errors(files, args):
    r = run("frame", files[1], "2", *args)
    assert r.returncode == 2 and r.stderr.startswith("animz: error: ") and len(r.stderr.strip().splitlines()) == 1


def test_a_nan_time_is_an_error_not_the_last_sample(files, tmp_path):
    """UsdAttribute.Get(nan) has no value; the reader said the last sample was there."""
    _, bounded, _ = files
    with pipeline.open(bounded) as r:
        with pytest.raises(FrameNotFoundError, match="nan"):
            r.attribute_frame(math.nan, "/World/M.normals")
        with pytest.raises(FrameNotFoundError, match="nan"):
            r.frame(math.nan, "/World/M")
    for args in (["--attribute", "normals", "--track", "/World/M"], ["--track", "/World/M"]):
        done = run("frame", bounded, "nan", *args, "-o", tmp_path / "o.npy")
        assert done.returncode == 1 and done.stderr.startswith("animz: error: ") and "nan" in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and not os.path.exists(tmp_path / "o.npy")


def test_frame_json_is_strict_json_with_non_finite_values():
    from pipeline.export import frame_json
    values = np.array([[0.5, np.nan, np.inf], [-np.inf, 1.0, 2.0]], np.float32)
    text = json.dumps(frame_json("/M.points", float("inf"), values), allow_nan=False)  # raises on NaN tokens
    doc = json.loads(text)
    assert doc["values"] == [[0.5, "NaN", "Infinity"], ["-Infinity", 1.0, 2.0]] and doc["time"] == "Infinity"
    finite = values[:, 1:2].copy()
    finite[0, 0] = 3.0
    assert frame_json("/M.points", 2.0, finite)["values"] == [[3.0], [1.0]]


def test_a_first_visit_decodes_only_up_to_its_sample(files, monkeypatch):
    """Random access to an attribute sample decoded its whole chunk (114 ms for a 10,000-vertex
    cloth's faceVarying normals at its chunk's last sample, 6 ms at its first): a first visit
    now decodes that sample alone, a second one keeps the chunk for playback; the values are
    the chunk's either way."""
    from pipeline.decoder import Reader
    src, bounded, lossless = files
    calls = []
    real = Reader.decode_attribute

    def counting(self, entry, index=None):
        calls.append(index)
        return real(self, entry, index)
    monkeypatch.setattr(Reader, "decode_attribute", counting)
    for name in (bounded, lossless):
        with pipeline.open(name) as whole:
            chunks = {p: [(e, whole.decode_attribute(e)) for e in whole.attribute_chunks(p)] for p in whole.attributes}
        for path, decoded in chunks.items():
            for entry, values in decoded:
                for j, t in enumerate(entry.times):
                    with pipeline.open(name) as reader:
                        calls.clear()
                        first = reader.attribute_frame(t, path)
                        assert calls == [j] and np.array_equal(first, values[j]), (path, t)
                        first[...] = 0   # the caller's array: the reader holds nothing of it
                        again = reader.attribute_frame(t, path)
                        assert calls == [j, None] and np.array_equal(again, values[j])
                        assert np.array_equal(reader.attribute_frame(t, path), values[j]) and len(calls) == 2
