"""A faithful stage: production-like stages round-trip with no difference but points within
the bound; slices, interpolated frames, frames as stages, packages."""
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

import pipeline
from helpers import make_clip_stage
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.usdio import write_decoded_stage
from production import BLOCKED_TIME, MESH, TIMES, make_production_stage, make_production_usdz
from stage_diff import diff_stages
from stages.errors import FrameNotFoundError
from stages.read import UsdMeshReader

TOL = 1e-3
CLI = [sys.executable, "-m", "pipeline.cli"]


def run(*args):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True)


def round_trip(src, folder, suffix=".usda", **decode):
    dst = os.path.join(folder, "out.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL))
    out = os.path.join(folder, "decoded" + suffix)
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out, **decode)
    return dst, out


@pytest.fixture(scope="module")
def production(tmp_path_factory):
    folder = tmp_path_factory.mktemp("prod")
    src = make_production_stage(str(folder / "src" / "shot.usda"))
    dst, out = round_trip(src, str(folder))
    return src, dst, out


@pytest.mark.parametrize("fmt", ["usda", "usdc"])
def test_production_stage_round_trips_with_no_difference(tmp_path, fmt):
    src = make_production_stage(str(tmp_path / "src" / f"shot.{fmt}"))
    _, out = round_trip(src, str(tmp_path), "." + fmt)
    assert diff_stages(src, out, {"points": TOL}) == []


def test_blocks_typeless_class_and_over_prims_survive(production):
    src, dst, out = production
    reader = UsdMeshReader(src)
    info = next(t for t in reader.tracks if t.path == MESH)
    assert BLOCKED_TIME not in info.times and info.blocked == (BLOCKED_TIME,)
    stage = Usd.Stage.Open(out)
    points = stage.GetAttributeAtPath(MESH + ".points")
    assert points.GetTimeSamples() == list(TIMES) and points.Get(BLOCKED_TIME) is None
    assert stage.GetPrimAtPath("/Root").GetTypeName() == "" and stage.GetPrimAtPath("/Root/Geo").GetTypeName() == ""
    assert stage.GetPrimAtPath("/_BaseLook").IsAbstract()
    assert stage.GetPrimAtPath("/Overlay").GetSpecifier() == Sdf.SpecifierOver
    off = stage.GetPrimAtPath("/Root/Geo/Off")
    assert not off.IsActive() and off.GetAttribute("user:why").Get() == "disabled in layout"
    assert [c.GetName() for c in stage.GetPrimAtPath("/Root/Geo").GetAllChildren()][:5] == \
        ["M", "Prop", "Before", "Off", "After"]
    rel = stage.GetPrimAtPath(MESH).GetRelationship("material:binding")
    assert rel.GetMetadata("bindMaterialAs") == "strongerThanDescendants"
    for key, value in (("comment", "written by tests/production.py"), ("colorManagementSystem", "OpenColorIO"),
                       ("renderSettingsPrimPath", "/Render/Settings")):
        assert stage.GetMetadata(key) == value


def test_relative_asset_paths_still_resolve_after_decoding(production, tmp_path):
    src, dst, _ = production
    out = str(tmp_path / "elsewhere" / "moved.usdc")
    os.makedirs(os.path.dirname(out))
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out)
    stage = Usd.Stage.Open(out)
    for path, name in (("/Root/Looks/Mat/Tex.inputs:file", "checker.png"), ("/Root/Set.user:texture", "wood.png")):
        asset = stage.GetAttributeAtPath(path).Get()
        assert asset.resolvedPath and os.path.basename(asset.resolvedPath) == name, path


def test_usdz_texture_is_carried_and_written_back_in_a_package(tmp_path):
    src = make_production_usdz(str(tmp_path))
    dst, out = round_trip(src, str(tmp_path), ".usdz")
    with pipeline.open(dst) as reader:
        assert [m["name"] for m, _ in reader.packaged_files()] == ["ocio/config.ocio", "tex/checker.png"]
    with zipfile.ZipFile(out) as zf:
        names = zf.namelist()
        assert names[0] == "decoded.usdc" and "tex/checker.png" in names
        with zipfile.ZipFile(src) as source:
            assert zf.read("tex/checker.png") == source.read("tex/checker.png")
    decoded = Usd.Stage.Open(out)
    asset = decoded.GetAttributeAtPath("/Root/Looks/Mat/Tex.inputs:file").Get()
    assert asset.path == "tex/checker.png" and asset.resolvedPath.endswith("decoded.usdz[tex/checker.png]")
    assert diff_stages(src, out, {"points": TOL}) == []
    package = Sdf.ZipFile.Open(out)  # what USD's own reader checks: stored and 64-byte aligned
    for name in package.GetFileNames():
        info = package.GetFileInfo(name)
        assert info.dataOffset % 64 == 0 and info.compressionMethod == 0, name
    again = os.path.join(str(tmp_path), "again", "decoded.usdz")
    os.makedirs(os.path.dirname(again))
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, again)
    assert open(again, "rb").read() == open(out, "rb").read()  # deterministic (no timestamps)

@pytest.mark.parametrize("given", ["shot.usdz", "./pkg/../shot.usdz"])
def test_a_package_encoded_by_a_relative_path_decodes_into_a_package_of_its_own(tmp_path, monkeypatch, given):
    """The asset records keep the package as the encoder was given it ("shot.usdz[tex/...]"),
    the flattened layer its absolute path: decode -o x.usdz left every asset pointing into the
    source package (gone once it moves) instead of its own copy."""
    from pxr import UsdUtils
    make_production_usdz(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    encode_file(given, "rel.animz", EncodeOptions(tolerance=TOL))
    with pipeline.open("rel.animz") as reader:
        assert all(not os.path.isabs(m["source"]) for m, _ in reader.packaged_files())
        write_decoded_stage(reader, str(tmp_path / "out" / "back.usdz"))
    os.rename(tmp_path / "shot.usdz", tmp_path / "moved.usdz")   # the source is gone: nothing may need it
    _, assets, unresolved = UsdUtils.ComputeAllDependencies(str(tmp_path / "out" / "back.usdz"))
    assert unresolved == [] and sorted(assets) == [str(tmp_path / "out" / f"back.usdz[{n}]")
                                                    for n in ("ocio/config.ocio", "tex/checker.png")]
    decoded = Usd.Stage.Open(str(tmp_path / "out" / "back.usdz"))
    assert decoded.GetAttributeAtPath("/Root/Looks/Mat/Tex.inputs:file").Get().path == "tex/checker.png"



def test_value_clips_and_sublayers_bake_without_difference(tmp_path):
    src = make_clip_stage(str(tmp_path), frames=10)
    _, out = round_trip(src, str(tmp_path))
    assert diff_stages(src, out, {"points": 1e-4 * 10}) == []


def test_instance_proxies_become_prims_of_their_own(tmp_path):
    src = str(tmp_path / "inst.usda")
    stage = Usd.Stage.CreateNew(src)
    body = UsdGeom.Mesh.Define(stage, "/Proto/Body")
    body.GetFaceVertexCountsAttr().Set([3])
    body.GetFaceVertexIndicesAttr().Set([0, 1, 2])
    for t in range(4):
        body.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(t, 0, 0), Gf.Vec3f(0, t, 0), Gf.Vec3f(0, 0, 1)]), t)
    stage.DefinePrim("/Proto/Look", "Material")
    body.GetPrim().CreateRelationship("user:look").SetTargets(["/Proto/Look"])
    for i in range(2):
        prim = stage.DefinePrim(f"/Crowd/A{i}", "Xform")
        prim.GetReferences().AddInternalReference("/Proto")
        prim.SetInstanceable(True)
    stage.Save()
    dst, out = round_trip(src, str(tmp_path))
    assert pipeline.open(dst).tracks == ["/Proto/Body", "/Crowd/A0/Body", "/Crowd/A1/Body"]
    decoded = Usd.Stage.Open(out)
    assert not any("Flattened_Prototype" in str(p.GetPath()) for p in decoded.Traverse(Usd.PrimAllPrimsPredicate))
    for track in ("/Crowd/A0/Body", "/Crowd/A1/Body"):
        attr = decoded.GetAttributeAtPath(track + ".points")
        assert attr.GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
        assert decoded.GetRelationshipAtPath(track + ".user:look").GetTargets() == [track.replace("Body", "Look")]
        assert np.abs(np.asarray(attr.Get(2)) - [[2, 0, 0], [0, 2, 0], [0, 0, 1]]).max() <= TOL


@pytest.mark.parametrize("mutate,needle", [
    (lambda s: s.GetPrimAtPath(MESH).GetRelationship("material:binding").SetMetadata("bindMaterialAs", "weakerThanDescendants"),
     "bindMaterialAs"),
    (lambda s: s.GetPrimAtPath(MESH).GetRelationship("material:binding").SetTargets([]), "targets"),
    (lambda s: s.GetAttributeAtPath(MESH + ".user:wind").Set(99.0, TIMES[0]), "time sample 1 differs"),
    (lambda s: s.GetAttributeAtPath(MESH + ".user:wind").Set(Sdf.ValueBlock(), TIMES[1]), "time sample 1.25"),
    (lambda s: s.SetMetadata("comment", "changed"), "comment"),
    (lambda s: s.GetAttributeAtPath(MESH + ".points").Set(
        Vt.Vec3fArray.FromNumpy(np.asarray(s.GetAttributeAtPath(MESH + ".points").Get(1.0), np.float32) + 0.01), 1.0),
     "points: time sample 1 differs"),
    (lambda s: s.GetPrimAtPath("/Overlay").SetSpecifier(Sdf.SpecifierDef), "specifier"),
    (lambda s: s.GetPrimAtPath("/Root/Geo/Off").SetActive(True), "composed prim"),
    (lambda s: s.GetPrimAtPath("/Root/Geo/Off").GetAttribute("user:why").Set("changed"), "composed prim"),
])
def test_the_differ_sees_every_kind_of_change(production, tmp_path, mutate, needle):
    src, _, out = production
    mutated = str(tmp_path / "mutated.usda")
    shutil.copyfile(out, mutated)
    stage = Usd.Stage.Open(mutated)
    mutate(stage)
    stage.Save()
    diff = diff_stages(src, mutated, {"points": TOL})
    assert diff and any(needle in line for line in diff), diff


def test_decode_slice_cuts_every_attribute_and_sets_the_time_codes(production, tmp_path):
    src, dst, _ = production
    out = str(tmp_path / "slice.usda")
    r = run("decode", dst, "-o", out, "--frames", "1.5:3")
    assert r.returncode == 0, r.stderr
    source, sliced = Usd.Stage.Open(src), Usd.Stage.Open(out)
    assert (sliced.GetStartTimeCode(), sliced.GetEndTimeCode()) == (1.5, 2.75)
    window = [t for t in TIMES if 1.5 <= t < 3]
    checked = 0
    for prim in sliced.Traverse(Usd.PrimAllPrimsPredicate):
        for attr in prim.GetAuthoredAttributes():
            times = attr.GetTimeSamples()
            if not times:
                continue
            assert min(times) >= 1.5 and max(times) <= 2.75, attr.GetPath()
            original = source.GetAttributeAtPath(attr.GetPath())
            for t in window:
                a, b = original.Get(t), attr.Get(t)
                if attr.GetName() == "points" and a is not None:
                    assert np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b), axis=1).max() <= TOL
                else:
                    assert a == b, (attr.GetPath(), t)
                checked += 1
    assert checked > 30
    light = sliced.GetAttributeAtPath("/Root/Light.user:intensity")
    assert light.GetTimeSamples() == [1.5, 1.75]


@pytest.mark.parametrize("frames", ["3:2", "100:200", "2.1:2.2"])
def test_empty_or_out_of_range_slice_is_a_usage_error(production, tmp_path, frames):
    _, dst, _ = production
    out = tmp_path / "x.usda"
    r = run("decode", dst, "-o", out, "--frames", frames)
    assert r.returncode == 2 and "--frames" in r.stderr and not out.exists()
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("animz: error: Invalid value for --frames")


def test_frame_between_samples_interpolates_like_usd(production):
    src, dst, _ = production
    source_stage = Usd.Stage.Open(src)
    source = source_stage.GetAttributeAtPath(MESH + ".points")
    with pipeline.open(dst) as reader:
        for t in (1.1, 1.3, 3.6):
            expected = np.asarray(source.Get(t), np.float64)
            got = reader.frame(t, MESH)
            assert np.linalg.norm(got - expected, axis=1).max() <= TOL, t
            lo = max(x for x in TIMES if x < t and x != BLOCKED_TIME)
            hi = min(x for x in TIMES if x > t and x != BLOCKED_TIME)
            a = (t - lo) / (hi - lo)
            # GfVec3f *= double rounds each product to float, then the sum is a float sum
            lerp = ((1 - a) * reader.frame(lo, MESH).astype(np.float64)).astype(np.float32) + \
                (a * reader.frame(hi, MESH).astype(np.float64)).astype(np.float32)
            assert np.array_equal(got, lerp)
        assert np.array_equal(reader.frame(-5, MESH), reader.frame(TIMES[0], MESH))
        assert np.array_equal(reader.frame(99, MESH), reader.frame(TIMES[-1], MESH))
        with pytest.raises(FrameNotFoundError):
            reader.frame(1.1, MESH, exact=True)
        assert reader.blocked_times(MESH) == (BLOCKED_TIME,)
        before = BLOCKED_TIME - 0.1  # before a block USD holds the previous sample; at and after it, no value
        assert np.array_equal(reader.frame(before, MESH), reader.frame(BLOCKED_TIME - 0.25, MESH))
        assert source.Get(BLOCKED_TIME + 0.1) is None
        for t in (BLOCKED_TIME, BLOCKED_TIME + 0.1):
            with pytest.raises(FrameNotFoundError, match="blocked"):
                reader.frame(t, MESH)


def test_frame_as_usda_keeps_the_prim_path_and_units(production, tmp_path):
    _, dst, _ = production
    out = tmp_path / "f.usda"
    r = run("frame", dst, "1.1", "--track", MESH, "-o", out)
    assert r.returncode == 0, r.stderr
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert stage.GetPrimAtPath("/Root").GetTypeName() == "" and stage.GetPrimAtPath("/Root/Geo").GetTypeName() == ""
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
    with pipeline.open(dst) as reader:
        assert np.array_equal(np.asarray(mesh.GetPointsAttr().Get(), np.float32), reader.frame(1.1, MESH))


def test_a_reader_without_asset_records_still_decodes_every_chunk(tmp_path, monkeypatch):
    import pipeline.container as container
    src = make_production_usdz(str(tmp_path))
    dst = str(tmp_path / "z.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL))
    expected = pipeline.open(dst).frame(TIMES[0], MESH)
    old = {k: v for k, v in container.KIND_NAMES.items() if k != container.KIND_ASSET}
    monkeypatch.setattr(container, "KIND_NAMES", old)  # a 1.0 reader that predates kind 5
    with pipeline.open(dst) as reader:
        assert any("unknown kind 5" in d for d in reader.damage)
        assert np.array_equal(reader.frame(TIMES[0], MESH), expected)


def test_a_read_error_of_a_source_package_names_the_package(tmp_path, monkeypatch):
    """Its packaged files are read while the output is written; an I/O error there has no file
    name, and was reported as the output's ('x.animz: Input/output error', say)."""
    import errno
    from click.testing import CliRunner
    from pipeline.cli import main
    src = make_production_usdz(str(tmp_path))

    def failing_read(self, name, pwd=None):
        raise OSError(errno.EIO, os.strerror(errno.EIO))
    monkeypatch.setattr(zipfile.ZipFile, "read", failing_read)
    out = tmp_path / "x.animz"
    r = CliRunner().invoke(main, ["encode", src, "-o", str(out), "--tolerance", "1e-3"])
    assert r.exit_code == 1 and r.output.strip() == f"animz: error: {src}: Input/output error", r.output
    assert not out.exists()
