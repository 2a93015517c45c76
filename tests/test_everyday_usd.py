"""Everyday USD round-trips exactly: stages a studio has, each decoded and compared with its
source spec by spec (``tests/stage_diff.py``), the compressed values within their bounds."""
import os

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

import pipeline
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.usdio import write_decoded_stage
from helpers import fluid_stage
from stage_diff import Bound, diff_stages

TOL = 1e-3
TIMES = (1.0, 2.0, 3.0, 4.0)
MEASURES = {"unit_vector": "angle", "rotation": "rotation", "generic": "component",
            "position": "euclidean", "vector": "euclidean"}


def _grid_mesh(stage, path: str):
    """(mesh, rest points) of a 4 x 3 quad grid defined at ``path``."""
    from helpers import grid
    base, counts, idx = grid(4, 3, ngon=False)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    return mesh, base


def _f32(a):
    return np.ascontiguousarray(a, np.float32)


def round_trip(src, folder, suffix=".usdc", **options):
    """(decoded path, diff_stages of ``src`` against it): the decode goes into another folder,
    each attribute track within its header bound in its kind's terms."""
    dst = os.path.join(folder, "x.animz")
    encode_file(src, dst, EncodeOptions(**({} if options.get("lossless") else {"tolerance": TOL}), **options))
    out = os.path.join(folder, "elsewhere", "decoded" + suffix)
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out)
        infos = [reader.attribute_info(p) for p in reader.attributes]
    bounds = {} if options.get("lossless") else {
        "points": TOL, **{i["path"]: Bound(MEASURES[i["kind"]], next(iter(i["bound"].values())))
                          for i in infos if "lossless" not in i["bound"]}}
    return out, diff_stages(src, out, bounds)


def _instancer(stage, path, n=6):
    inst = UsdGeom.PointInstancer.Define(stage, path)
    proto = UsdGeom.Cube.Define(stage, path + "/Protos/Cube")
    inst.GetPrototypesRel().SetTargets([proto.GetPath()])
    for i, t in enumerate(TIMES):
        inst.GetPositionsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.arange(3 * n).reshape(n, 3) * 0.2 + 0.05 * t)), t)
        inst.GetProtoIndicesAttr().Set(Vt.IntArray([0] * n), t)
        inst.GetInvisibleIdsAttr().Set(Vt.Int64Array([i % n]), t)
    return inst


def test_a_schema_fallback_is_not_authored_as_a_default(tmp_path):
    """invisibleIds has a fallback ([]) and only samples here: the decoded stage used to author
    the fallback as the attribute's default, on an active prim and on an inactive one."""
    src = str(tmp_path / "src" / "s.usda")
    os.makedirs(os.path.dirname(src))
    stage = Usd.Stage.CreateNew(src)
    _instancer(stage, "/World/I")
    _instancer(stage, "/World/Off").GetPrim().SetActive(False)
    stage.GetRootLayer().Save()
    out, diff = round_trip(src, str(tmp_path))
    assert diff == []
    layer = Sdf.Layer.FindOrOpen(out)
    for prim in ("/World/I", "/World/Off"):
        spec = layer.GetAttributeAtPath(prim + ".invisibleIds")
        assert spec is not None and not spec.HasDefaultValue(), prim



@pytest.mark.parametrize("suffix", [".usdz", ".usdc", ".usda"])
def test_a_decode_makes_the_output_folder_for_a_package_too(tmp_path, suffix):
    """USD makes a layer's missing folder; a .usdz output into one used to fail."""
    src = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(src)
    _instancer(stage, "/World/I")
    stage.GetRootLayer().Save()
    dst = str(tmp_path / "x.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL))
    out = str(tmp_path / "new" / "folder" / ("decoded" + suffix))
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out)
    assert diff_stages(src, out, {"positions": TOL}) == []


def _udim_package(folder):
    """A usdz whose shader reads UDIM tiles (tex/a.<UDIM>.png: tiles 1001, 1002) inside it."""
    from pxr import UsdUtils
    inner = _udim_stage(os.path.join(folder, "pkg"), "shot.usdc")
    package = os.path.join(folder, "shot.usdz")
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(inner), package)
    return package


@pytest.mark.parametrize("relative", [False, True])
def test_a_udim_texture_in_a_package_points_inside_the_decoded_package(tmp_path, monkeypatch, relative):
    """The tiles were carried into the decoded package, but its UDIM path still named the
    source package: once that was moved, the decoded package had no texture. ``relative``: the
    package encoded as 'shot.usdz' (its records relative, the flattened layer's paths absolute)."""
    from pxr import UsdShade
    src = _udim_package(str(tmp_path / "src"))
    if relative:
        monkeypatch.chdir(tmp_path / "src")
    out, diff = round_trip(os.path.basename(src) if relative else src, str(tmp_path), ".usdz")
    assert diff == []
    os.rename(src, src + ".moved")
    stage = Usd.Stage.Open(out)
    path = stage.GetAttributeAtPath("/W/Looks/U.inputs:file").Get().path
    tiles = UsdShade.UdimUtils.ResolveUdimTilePaths(path, stage.GetRootLayer())
    assert [(os.path.normpath(p), int(t)) for p, t in tiles] == \
        [(os.path.normpath(f"{out}[tex/a.{t}.png]"), t) for t in (1001, 1002)]


def test_a_slice_between_a_tracks_samples_keeps_its_values(tmp_path):
    """decode --frames 2:4 of a stage whose particles are sampled every frame and whose mesh
    only at 1 and 7 (its normals blocked at 1.5): the mesh's compressed tracks got no sample
    in the slice, so the sliced stage had no points at all; USD gives the lerp there (and no
    normals after the block), and so must the slice."""
    from helpers import wave
    src = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(src)
    mesh, base = _grid_mesh(stage, "/M")
    for t in (1.0, 7.0):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
        mesh.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.full((len(base), 3), 0.1 * t))), t)
    mesh.GetVelocitiesAttr().Set(Sdf.ValueBlock(), 1.5)
    spray = UsdGeom.Points.Define(stage, "/P")
    for t in (1.0, 2.0, 3.0, 4.0, 5.0):
        spray.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_f32(np.arange(12).reshape(4, 3) + t)), t)
    stage.GetRootLayer().Save()
    dst, out = str(tmp_path / "x.animz"), str(tmp_path / "slice.usda")
    encode_file(src, dst, EncodeOptions(lossless=True))
    with pipeline.open(dst) as reader:
        write_decoded_stage(reader, out, start=2, stop=4)
    source, sliced = Usd.Stage.Open(src), Usd.Stage.Open(out)
    assert (sliced.GetStartTimeCode(), sliced.GetEndTimeCode()) == (2.0, 3.0)
    for path in ("/M.points", "/M.velocities", "/P.points"):
        a, b = source.GetAttributeAtPath(path), sliced.GetAttributeAtPath(path)
        for t in (2.0, 2.5, 3.0):   # the edges exact; between them a lerp of rounded lerps
            x, y = a.Get(t), b.Get(t)
            assert (x is None) == (y is None), (path, t)
            assert x is None or np.allclose(np.asarray(x), np.asarray(y), rtol=0, atol=0 if t != 2.5 else 1e-6), \
                (path, t)
    assert sliced.GetAttributeAtPath("/M.points").Get(2.5) is not None
    assert sliced.GetAttributeAtPath("/M.velocities").Get(2.5) is None


def _udim_stage(folder, name="s.usda"):
    """A loose stage (not a package) whose shader reads UDIM tiles beside it, ./tex/a.<UDIM>.png."""
    from pxr import UsdShade
    from helpers import wave
    os.makedirs(os.path.join(folder, "tex"))
    for tile in (1001, 1002):
        with open(os.path.join(folder, "tex", f"a.{tile}.png"), "wb") as fh:
            fh.write(b"tile %d" % tile)
    src = os.path.join(folder, name)
    stage = Usd.Stage.CreateNew(src)
    mesh, base = _grid_mesh(stage, "/W/M")
    for t in TIMES:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
    shader = UsdShade.Shader.Define(stage, "/W/Looks/U")
    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./tex/a.<UDIM>.png"))
    stage.GetRootLayer().Save()
    return src


@pytest.mark.parametrize("suffix", [".usdz", ".usdc"])
def test_a_udim_path_outside_any_package_stays_anchored(tmp_path, suffix):
    """The UDIM rewrite of a package's paths (previous commit) raised ValueError on a UDIM path
    that was not inside a package, decoding to .usdz."""
    src = _udim_stage(str(tmp_path / "src"))
    out, diff = round_trip(src, str(tmp_path), suffix)
    assert diff == []


def test_a_keep_layers_tree_anchors_a_udim_path_like_any_texture(tmp_path):
    """--keep-layers anchors asset paths to files it does not store; a UDIM pattern stayed as
    authored (./tex/a.<UDIM>.png), so a tree decoded into another folder lost its tiles."""
    src = _udim_stage(str(tmp_path / "src"))
    out, diff = round_trip(src, str(tmp_path), ".usda", keep_layers=True)
    assert diff == []
    layer = Sdf.Layer.FindOrOpen(out)
    path = layer.GetAttributeAtPath("/W/Looks/U.inputs:file").default.path
    assert path == os.path.join(str(tmp_path / "src"), "tex", "a.<UDIM>.png")


def test_lossless_keeps_nan_points_bit_for_bit_and_the_differ_sees_it(tmp_path):
    """NaN points (a broken simulation frame) are kept by --lossless; the differ compared them
    with == and called every sample different."""
    from helpers import wave
    src = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(src)
    mesh, base = _grid_mesh(stage, "/M")
    for t in TIMES:
        p = wave(base, t)
        p[2] = np.nan
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
    stage.GetRootLayer().Save()
    out, diff = round_trip(src, str(tmp_path), lossless=True)
    assert diff == []
    decoded = Usd.Stage.Open(out)
    decoded.GetAttributeAtPath("/M.points").Set(Vt.Vec3fArray.FromNumpy(wave(base, 9.0)), TIMES[1])
    assert diff_stages(src, decoded) == [f"/M.points: time sample {TIMES[1]:g} differs"]


def _package_with_texture(folder, name, prim, texture, nested=None):
    """``folder/name.usdz``: a mesh under ``prim``, a shader reading ./tex/``texture`` packed
    with it, and (``nested``: a usdz path) a prim referencing that package packed inside."""
    from pxr import UsdShade, UsdUtils
    from helpers import grid, wave
    inner = os.path.join(folder, name + "_src")
    os.makedirs(os.path.join(inner, "tex"))
    with open(os.path.join(inner, "tex", texture), "wb") as fh:
        fh.write(f"{name} {texture}".encode())
    stage = Usd.Stage.CreateNew(os.path.join(inner, "root.usdc"))
    base, counts, idx = grid(4, 3, ngon=False)
    mesh = UsdGeom.Mesh.Define(stage, prim + "/M")
    stage.SetDefaultPrim(stage.GetPrimAtPath(prim))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    for t in TIMES:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
    shader = UsdShade.Shader.Define(stage, prim + "/S")
    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./tex/{texture}"))
    if nested:
        os.replace(nested, os.path.join(inner, "inner.usdz"))
        stage.DefinePrim(prim + "/Nested").GetReferences().AddReference("./inner.usdz")
    stage.GetRootLayer().Save()
    package = os.path.join(folder, name + ".usdz")
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(os.path.join(inner, "root.usdc")), package)
    return package


@pytest.mark.parametrize("relative", [False, True])
def test_a_texture_of_a_package_inside_the_package_resolves_in_the_decoded_one(tmp_path, monkeypatch, relative):
    """A usdz holding another usdz (a referenced asset) whose shader reads its own texture: the
    inner package was carried, but the texture's path still named the source package.
    ``relative``: encoded as 'outer.usdz', whose inner layer USD names '/abs/outer.usdz[...]':
    every file of the package was stored twice (and carried twice into the decoded one)."""
    folder = str(tmp_path / "src")
    os.makedirs(folder)
    src = _package_with_texture(folder, "outer", "/Out", "y.png",
                                nested=_package_with_texture(folder, "inner", "/In", "x.png"))
    if relative:
        monkeypatch.chdir(folder)
    out, diff = round_trip(os.path.basename(src) if relative else src, str(tmp_path), ".usdz")
    assert diff == []
    with pipeline.open(str(tmp_path / "x.animz")) as reader:
        assert [meta["name"] for meta, _ in reader.packaged_files()] == ["inner.usdz", "tex/y.png"]
    os.rename(src, src + ".moved")
    stage = Usd.Stage.Open(out)
    for prim, texture in (("/Out/S", "tex/y.png"), ("/Out/Nested/S", "inner.usdz[tex/x.png]")):
        asset = stage.GetAttributeAtPath(prim + ".inputs:file").Get()
        assert os.path.normpath(asset.resolvedPath) == os.path.normpath(f"{out}[{texture}]"), prim


def test_an_attribute_empty_at_every_sample_decodes(tmp_path):
    """Velocities and ids of particles not emitted yet: empty arrays at every one of 4 samples.
    The chunk (no values, no streams) was written with a time_range its reader did not expand,
    so the file could not be decoded ('times' is a required property)."""
    src = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(src)
    spray = UsdGeom.Points.Define(stage, "/P")
    for t in TIMES:
        spray.GetPointsAttr().Set(Vt.Vec3fArray(), t)
        spray.GetVelocitiesAttr().Set(Vt.Vec3fArray(), t)
        spray.GetIdsAttr().Set(Vt.Int64Array(), t)
    stage.GetRootLayer().Save()
    for options in ({}, {"lossless": True}):
        out, diff = round_trip(src, str(tmp_path), **options)
        assert diff == []
        assert Usd.Stage.Open(out).GetAttributeAtPath("/P.velocities").GetTimeSamples() == list(TIMES)


def test_a_chunk_of_no_values_with_a_time_range_is_read():
    """What the earlier writer stored for such a chunk: its times as a time_range."""
    from pipeline.chunkmeta import compact, expand_times
    meta = {"track": 0, "first": 0, "count": 4, "vertices": 0, "components": 3, "dtype": "float32",
            "streams": [], "time_range": [1.0, 1.0]}
    assert expand_times(meta)["times"] == list(TIMES)
    full = {k: v for k, v in expand_times(meta).items()}
    assert compact(full)["times"] == list(TIMES)   # written listed now


@pytest.mark.parametrize("name, type_name", [("normals", Sdf.ValueTypeNames.Normal3fArray),
                                             ("primvars:heat", Sdf.ValueTypeNames.FloatArray)])
def test_an_attribute_blocked_at_every_sample_is_encoded(tmp_path, name, type_name):
    """Normals blocked at every sample (an exporter that switched them off): choosing their
    length bound read the first sample and raised IndexError; the blocks must come back."""
    from helpers import wave
    src = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(src)
    mesh, base = _grid_mesh(stage, "/M")
    attr = mesh.GetPrim().CreateAttribute(name, type_name)
    for t in TIMES:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
        attr.Set(Sdf.ValueBlock(), t)
    stage.GetRootLayer().Save()
    out, diff = round_trip(src, str(tmp_path))
    assert diff == []
    decoded_stage = Usd.Stage.Open(out)
    decoded = decoded_stage.GetAttributeAtPath(f"/M.{name}")
    assert decoded.GetTimeSamples() == list(TIMES) and all(decoded.Get(t) is None for t in TIMES)


@pytest.mark.parametrize("options", [{}, {"lossless": True}, {"effort": "fast"}])
def test_a_mesh_with_no_points_for_a_while_is_encoded(tmp_path, options):
    """An interval of a mesh's frames with no points raised IndexError in the key coder (a
    forest of no vertices has no roots) and in the cut search, and a lossy one wrote bytes
    for an inter stream of no values, which the reader refused."""
    src = fluid_stage(str(tmp_path / "s.usda"))
    out, diff = round_trip(src, str(tmp_path), **options)
    assert diff == []
    stage = Usd.Stage.Open(out)
    assert len(stage.GetAttributeAtPath("/Fluid.points").Get(2.0)) == 0
    assert len(stage.GetAttributeAtPath("/Fluid.points").Get(5.0)) == 12


def test_the_paper_s_interpolate_mode_codes_a_mesh_with_no_points_for_a_while(tmp_path):
    """--mode interpolate segmented an interval of no vertices (labels.max() of nothing: an
    internal error); such an interval is a bounded chunk of empty streams, the rest the paper's."""
    import subprocess
    import sys
    src = fluid_stage(str(tmp_path / "s.usda"))
    dst = str(tmp_path / "x.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL, mode="interpolate"))
    with pipeline.open(dst) as reader:
        assert [len(reader.frame(t)) for t in (1.0, 3.0, 4.0, 6.0)] == [0, 0, 12, 12]
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "verify", dst, "--source", src],
                          capture_output=True, text=True)
    assert done.returncode == 0 and "no error bound" in done.stdout, (done.stdout, done.stderr)


def test_verify_against_the_source_of_a_mesh_with_no_points_for_a_while(tmp_path):
    """verify --source took the max error of a frame of no points: an internal error."""
    import subprocess
    import sys
    src = fluid_stage(str(tmp_path / "s.usda"))
    dst = str(tmp_path / "x.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL))
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "verify", dst, "--source", src],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "/Fluid: max error against the source" in done.stdout and "<= tolerance 0.001" in done.stdout


def _cli(*args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True)


def test_a_relative_tolerance_is_of_the_first_frame_with_extent(tmp_path):
    """The default relative tolerance refused a mesh whose first frame has no points (a fluid,
    a particle cache); it is relative to the first frame with a non-zero bounding box, and
    encode and verify --source report that tolerance."""
    import json
    from helpers import grid, wave
    src, dst = fluid_stage(str(tmp_path / "s.usda")), str(tmp_path / "x.animz")
    first = _f32(wave(grid(4, 3, ngon=False)[0], 4.0)).astype(np.float64)  # frame 4: the first with points
    expect = 1e-3 * float(np.linalg.norm(np.ptp(first, axis=0)))
    done = _cli("encode", src, "-o", dst, "--json")
    assert done.returncode == 0, done.stderr
    track = json.loads(done.stdout)["tracks"][0]
    assert track["tolerance"] == pytest.approx(expect, rel=1e-12) and 0 < track["max_error"] <= expect
    done = _cli("verify", dst, "--source", src, "--json")
    assert done.returncode == 0, done.stdout
    row = json.loads(done.stdout)["against_source"]["tracks"][0]
    assert row["tolerance"] == pytest.approx(expect, rel=1e-12) and row["max_error"] == track["max_error"]


@pytest.mark.parametrize("mode", ["bounded", "interpolate"])
def test_a_mesh_never_with_extent_is_kept_exactly_at_a_relative_tolerance(tmp_path, mode):
    """No frame with a non-zero bounding box (a lone emitter point, after no points at all):
    nothing to be relative to, so the track is kept exactly, as an attribute track is."""
    src, dst = str(tmp_path / "s.usda"), str(tmp_path / "x.animz")
    stage = Usd.Stage.CreateNew(src)
    mesh = UsdGeom.Mesh.Define(stage, "/Emitter")
    dots = {t: _f32([[0.1 * t, 1.0 / 3.0, -t]] if t > 1 else np.zeros((0, 3))) for t in TIMES}
    for t, p in dots.items():
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
    stage.GetRootLayer().Save()
    done = _cli("encode", src, "-o", dst, "--mode", mode)
    assert done.returncode == 0, done.stderr
    assert "/Emitter" in done.stdout and "lossless (bit exact)" in done.stdout
    with pipeline.open(dst) as reader:
        assert all(reader.frame(t, "/Emitter").tobytes() == p.tobytes() for t, p in dots.items())
    done = _cli("verify", dst, "--source", src)
    assert done.returncode == 0 and "kept exactly" in done.stdout, (done.stdout, done.stderr)


def _timecode_stage(folder):
    """A mesh with a ``timecode[]`` attribute (a default and samples): a crate holding one
    must be crate 0.9, and USD warns on stderr each time it upgrades a layer it writes."""
    from helpers import wave
    os.makedirs(folder)
    src = os.path.join(folder, "s.usda")
    stage = Usd.Stage.CreateNew(src)
    mesh, base = _grid_mesh(stage, "/W/M")
    cues = mesh.GetPrim().CreateAttribute("cues", Sdf.ValueTypeNames.TimeCodeArray)
    cues.Set(Vt.TimeCodeArray([1.0, 2.0, 3.0]))
    for t in TIMES:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), t)
        cues.Set(Vt.TimeCodeArray([t, t + 1.0]), t)
    stage.GetRootLayer().Save()
    return src


def _cli(*args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], capture_output=True, text=True)


@pytest.mark.parametrize("stage,keep_layers", [("timecode", False), ("timecode", True), ("udim package", False),
                                               ("udim loose", False)])
def test_a_clean_encode_and_decode_print_nothing_on_stderr(tmp_path, stage, keep_layers):
    """One line per problem, nothing else: USD's warnings that a crate holding timecodes was
    upgraded to version 0.9 (every encode and decode of such a stage) and that a UDIM pattern
    inside a package resolved its first tile ambiguously (decode to .usdz) reached stderr."""
    src = {"timecode": _timecode_stage, "udim package": _udim_package,
           "udim loose": _udim_stage}[stage](str(tmp_path / "src"))
    dst = tmp_path / "x.animz"
    done = _cli("encode", src, "-o", dst, "--tolerance", TOL, *(["--keep-layers"] if keep_layers else []))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    for suffix in (".usdz", ".usdc", ".usda"):
        out = tmp_path / "out" / ("decoded" + suffix)
        done = _cli("decode", dst, "-o", out)
        assert done.returncode == 0 and done.stderr == "", (suffix, done.stderr)
        assert Usd.Stage.Open(str(out)).GetPrimAtPath("/W/M")


def test_only_harmless_usd_warnings_are_dropped(capfd):
    """The warnings held back around a USD call are written out, but for the harmless ones."""
    from pipeline.usdwarnings import usd_warnings_dropped
    with usd_warnings_dropped():
        os.write(2, b"Warning: in RequestWriteVersionUpgrade -- Upgrading crate file </t/x.usdc> from version "
                    b"0.8.0 to 0.9.0: A timecode or timecode[] value type was detected\n")
        os.write(2, b"Warning: in SomethingElse -- a warning the user needs\n")
    assert capfd.readouterr().err == "Warning: in SomethingElse -- a warning the user needs\n"


def _textured_stage(folder, missing=False):
    """The loose UDIM stage plus a texture beside it (./tex/checker.png), one outside its
    folder (../lib/wood.png) and, ``missing``, one that is nowhere (./tex/gone.png)."""
    from pxr import UsdShade
    src = _udim_stage(folder)
    os.makedirs(os.path.join(folder, "..", "lib"))
    for name, body in (("tex/checker.png", b"checker"), ("../lib/wood.png", b"wood")):
        with open(os.path.join(folder, name), "wb") as fh:
            fh.write(body)
    stage = Usd.Stage.Open(src)
    shader = UsdShade.Shader.Define(stage, "/W/Looks/T")
    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./tex/checker.png"))
    stage.GetPrimAtPath("/W/M").CreateAttribute("user:texture", Sdf.ValueTypeNames.Asset).Set(
        Sdf.AssetPath("../lib/wood.png"))
    if missing:
        stage.GetPrimAtPath("/W/M").CreateAttribute("user:gone", Sdf.ValueTypeNames.Asset).Set(
            Sdf.AssetPath("./tex/gone.png"))
    stage.GetRootLayer().Save()
    return src


def _package_assets(package):
    """(the asset paths the package's stage authors, by attribute) after checking that every
    file it uses resolves inside it."""
    from pxr import UsdUtils
    _, assets, unresolved = UsdUtils.ComputeAllDependencies(package)
    assert unresolved == [] and all(a.startswith(package + "[") for a in assets), (assets, unresolved)
    stage = Usd.Stage.Open(package)
    return {p: stage.GetAttributeAtPath(p).Get().path
            for p in ("/W/Looks/T.inputs:file", "/W/Looks/U.inputs:file", "/W/M.user:texture")}


def test_a_loose_stage_s_textures_are_packed_into_a_decoded_package(tmp_path):
    """decode -o x.usdz of a loose source wrote a package whose textures still named the source
    folder (anchored), lost once it moved: the files are carried and the package points inside."""
    import shutil
    import zipfile
    from pxr import UsdShade
    src = _textured_stage(str(tmp_path / "shot" / "src"))
    dst, out = tmp_path / "x.animz", str(tmp_path / "out" / "decoded.usdz")
    done = _cli("encode", src, "-o", dst, "--tolerance", TOL)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    shutil.rmtree(tmp_path / "shot")   # the source folder and the one beside it are gone
    done = _cli("decode", dst, "-o", out)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    paths = _package_assets(out)
    external = paths["/W/M.user:texture"]
    assert paths["/W/Looks/T.inputs:file"] == "tex/checker.png" and paths["/W/Looks/U.inputs:file"] == \
        "./tex/a.<UDIM>.png" and external.startswith("_external/") and external.endswith("/wood.png")
    with zipfile.ZipFile(out) as zf:
        assert [zf.read(n) for n in ("tex/checker.png", "tex/a.1001.png", "tex/a.1002.png", external)] == \
            [b"checker", b"tile 1001", b"tile 1002", b"wood"]
    stage = Usd.Stage.Open(out)
    tiles = UsdShade.UdimUtils.ResolveUdimTilePaths(paths["/W/Looks/U.inputs:file"], stage.GetRootLayer())
    assert [(os.path.normpath(p), int(t)) for p, t in tiles] == \
        [(os.path.normpath(f"{out}[tex/a.{t}.png]"), t) for t in (1001, 1002)]
    assert stage.GetAttributeAtPath("/W/Looks/T.inputs:file").Get().resolvedPath == f"{out}[tex/checker.png]"


def test_a_loose_output_keeps_the_anchored_texture_paths(tmp_path):
    """decode -o x.usdc writes no files beside the layer: its asset paths stay anchored to the source."""
    src = _textured_stage(str(tmp_path / "shot" / "src"))
    out, diff = round_trip(src, str(tmp_path), ".usdc")
    assert diff == []
    layer = Sdf.Layer.FindOrOpen(out)
    assert layer.GetAttributeAtPath("/W/Looks/T.inputs:file").default.path == \
        os.path.join(str(tmp_path / "shot" / "src"), "tex", "checker.png")


def test_a_texture_missing_when_decoded_to_a_package_is_one_warning(tmp_path):
    """A texture the source names but nobody has: the package is written with the others and
    the path left as it was, and stderr says so in one line; a loose output says nothing."""
    src = _textured_stage(str(tmp_path / "shot" / "src"), missing=True)
    dst, out = tmp_path / "x.animz", tmp_path / "out" / "decoded.usdz"
    assert _cli("encode", src, "-o", dst, "--tolerance", TOL).stderr == ""
    done = _cli("decode", dst, "-o", out)
    gone = os.path.join(str(tmp_path / "shot" / "src"), "tex", "gone.png")
    assert done.returncode == 0 and done.stderr == \
        f"animz: warning: {out}: {gone} is not in the package (no such file); its asset path is left as it was\n"
    stage = Usd.Stage.Open(str(out))
    assert stage.GetAttributeAtPath("/W/M.user:gone").Get().path == gone
    assert stage.GetAttributeAtPath("/W/Looks/T.inputs:file").Get().path == "tex/checker.png"
    done = _cli("decode", dst, "-o", tmp_path / "out" / "decoded.usdc")
    assert done.returncode == 0 and done.stderr == ""


def test_a_file_without_loose_records_packs_the_textures_still_where_they_were(tmp_path, monkeypatch):
    """A file written before animz carried loose files (its asset records only a package's) is
    packed from the anchored paths when they still name files, and warns for those that do not."""
    from pipeline import encoder, packaging
    src = _textured_stage(str(tmp_path / "shot" / "src"))
    monkeypatch.setattr(encoder, "carried_files", lambda stage, static: packaging.packaged_files(stage))
    dst = str(tmp_path / "x.animz")
    encode_file(src, dst, EncodeOptions(tolerance=TOL))
    with pipeline.open(dst) as reader:
        assert reader.packaged_files() == []
        out = str(tmp_path / "out" / "decoded.usdz")
        write_decoded_stage(reader, out)
        paths = _package_assets(out)
        assert all(p.startswith(("_external/", "./_external/")) for p in paths.values())   # its folder unknown
        os.remove(os.path.join(str(tmp_path / "shot" / "lib"), "wood.png"))
        with pytest.warns(packaging.MissingAssetWarning, match="wood.png is not in the package"):
            write_decoded_stage(reader, str(tmp_path / "out" / "again.usdz"))



def test_usd_writes_without_a_file_descriptor_2(tmp_path, monkeypatch):
    """A process started with file descriptor 2 closed: holding USD's warnings back must not
    fail every USD write (os.dup(2): EBADF)."""
    import errno
    from pipeline import usdwarnings
    from pipeline.usdio import usd_write

    def closed(fd):
        raise OSError(errno.EBADF, os.strerror(errno.EBADF))
    monkeypatch.setattr(usdwarnings.os, "dup", closed)
    out = str(tmp_path / "x.usdc")
    layer = Sdf.Layer.CreateAnonymous("x.usdc")
    layer.pseudoRoot.SetInfo("comment", "written")
    usd_write(lambda: layer.Export(out), out)
    assert Sdf.Layer.FindOrOpen(out).comment == "written"
