"""Animated xform ops as grouped attribute tracks (format 1.2, ``stages/xforms.py``)."""
import os
import shutil

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import pipeline
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.inspect import verify_against_source
from pipeline.usdio import exported_bytes, stripped_layer, write_decoded_stage
from production_xforms import write_crowd, write_xform_stage
from stage_diff import Bound, diff_stages
from stages import xforms
from stages.errors import ConfigError

MEASURES = {"position": "euclidean", "rotation": "rotation", "generic": "component"}


@pytest.fixture
def every_group(monkeypatch):
    """Small groups stay raw (``MIN_RAW_BYTES``); the tests' stages are small."""
    monkeypatch.setattr(xforms, "MIN_RAW_BYTES", 0)


@pytest.fixture
def ops_stage(tmp_path):
    return write_xform_stage(str(tmp_path / "ops.usdc"), frames=8)


def _encode(src, folder, name="x.animz", **options):
    dst = os.path.join(str(folder), name)
    summary = encode_file(src, dst, EncodeOptions(**{"tolerance": 1e-3, **options}))
    return dst, summary


def _groups(path) -> list:
    with pipeline.open(path) as reader:
        return [reader.attribute_info(p) for p in reader.attributes if reader.attribute_info(p)["kind"] == "xform"]


def _decode(path, folder, start=None, stop=None) -> str:
    out = os.path.join(str(folder), f"decoded-{start}-{stop}.usdc")
    with pipeline.open(path) as reader:
        write_decoded_stage(reader, out, start, stop)
    return out


def test_every_op_kind_round_trips_within_its_bound(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path)
    groups = _groups(dst)
    assert {g["op"] for g in groups} == {"translate", "rotateXYZ", "scale", "rotateY", "orient", "transform"}
    assert {g["type"] for g in groups} >= {"double3", "float3", "float", "quatf", "quatd", "matrix4d"}
    bounds = {m: Bound(MEASURES[g["measure"]], next(iter(g["bound"].values())))
              for g in groups if "lossless" not in g["bound"] for m in g["members"]}
    out = _decode(dst, tmp_path)
    assert diff_stages(ops_stage, out, {"points": 1e-3, **bounds}) == []
    # the differ is not blind: with the transforms held exact, the coded ones differ
    assert any("xformOp" in d for d in diff_stages(ops_stage, out, {"points": 1e-3}))
    decoded = Usd.Stage.Open(out)
    assert isinstance(decoded.GetAttributeAtPath("/Root/A_0.xformOp:translate").Get(2), Gf.Vec3d)  # double stays double
    assert decoded.GetAttributeAtPath("/Root/A_0.xformOp:translate:pivot").Get() == Gf.Vec3f(0.1, 0.2, 0.3)
    assert decoded.GetAttributeAtPath("/Root/A_1.xformOp:translate").GetDocumentation() == "agent 1"


def test_ops_group_by_name_type_and_times_members_in_path_order(ops_stage, tmp_path, every_group):
    groups = {(g["attribute"], g["type"], g["samples"]): g["members"] for g in _groups(_encode(ops_stage, tmp_path)[0])}
    assert groups[("xformOp:translate", "double3", 8)] == [f"/Root/A_{k}.xformOp:translate" for k in range(3)]
    assert groups[("xformOp:translate", "double3", 4)] == ["/Root/A_3.xformOp:translate"]   # other times
    assert groups[("xformOp:translate", "float3", 8)] == ["/Root/B_0.xformOp:translate", "/Root/B_1.xformOp:translate"]
    assert groups[("xformOp:orient", "quatf", 8)] == ["/Root/B_0.xformOp:orient"]
    assert groups[("xformOp:scale", "float3", 7)] == ["/Root/A_2.xformOp:scale"]              # its block


def test_a_member_with_a_value_block_keeps_it(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path)
    (blocked,) = [g for g in _groups(dst) if g.get("blocked")]
    assert blocked["members"] == ["/Root/A_2.xformOp:scale"] and blocked["blocked"] == [3.0]
    layer = Sdf.Layer.FindOrOpen(_decode(dst, tmp_path))
    path = Sdf.Path("/Root/A_2.xformOp:scale")
    assert isinstance(layer.QueryTimeSample(path, 3.0), Sdf.ValueBlock)
    assert list(layer.ListTimeSamplesForPath(path)) == [float(t) for t in range(8)]


def test_lossless_is_bit_exact(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path, tolerance=None, lossless=True)
    assert all(g["bound"] == {"lossless": True} for g in _groups(dst)) and _groups(dst)
    assert diff_stages(ops_stage, _decode(dst, tmp_path)) == []


def test_small_groups_stay_in_the_stored_layer_as_authored(ops_stage, tmp_path):
    dst, _ = _encode(ops_stage, tmp_path)
    assert _groups(dst) == []
    assert diff_stages(ops_stage, _decode(dst, tmp_path), {"points": 1e-3}) == []
    assert verify_against_source(dst, ops_stage)["violations"] == []


def test_verify_against_the_source_sees_a_changed_value(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path)
    assert verify_against_source(dst, ops_stage)["violations"] == []
    changed = str(tmp_path / "changed.usdc")
    shutil.copyfile(ops_stage, changed)
    stage = Usd.Stage.Open(changed)
    (translate,) = [g for g in _groups(dst) if g["type"] == "double3" and g["samples"] == 8]
    limit = translate["bound"]["tolerance"]
    attr = stage.GetAttributeAtPath("/Root/A_1.xformOp:translate")
    attr.Set(attr.Get(5) + Gf.Vec3d(3 * limit, 0, 0), 5)
    stage.GetRootLayer().Save()
    violations = verify_against_source(dst, changed)["violations"]
    assert len(violations) == 1 and "xformOp:translate" in violations[0] and "> bound" in violations[0]


def test_bound_overrides_in_the_ops_own_terms(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path, bounds=("rotateY=0.001deg", "xformOp:translate=1e-5",
                                                  "/Root/A_0.xformOp:scale=lossless"))
    by = {(g["op"], g["members"][0]): g["bound"] for g in _groups(dst)}
    assert by[("rotateY", "/Root/B_0.xformOp:rotateY")] == {"angle_deg": 0.001}
    assert by[("translate", "/Root/A_0.xformOp:translate")] == {"tolerance": 1e-5}
    assert by[("scale", "/Root/A_0.xformOp:scale")] == {"lossless": True}        # a group of its own
    assert by[("scale", "/Root/A_1.xformOp:scale")] != {"lossless": True}
    assert verify_against_source(dst, ops_stage)["violations"] == []
    with pytest.raises(ConfigError, match="xformOp:translate"):
        _encode(ops_stage, tmp_path, name="bad.animz", bounds=("translate=0.5deg",))
    with pytest.raises(ConfigError, match="angle"):
        _encode(ops_stage, tmp_path, name="bad.animz", bounds=("rotateXYZ=0.01",))


def test_default_rotation_bound_keeps_the_reach_within_a_quarter_of_the_tolerance(ops_stage, tmp_path, every_group):
    from stages.xforms import descendant_bound
    dst, _ = _encode(ops_stage, tmp_path)
    (rotate,) = [g for g in _groups(dst) if g["op"] == "rotateXYZ"]
    stage = Usd.Stage.Open(ops_stage)
    reach = max(descendant_bound(stage, stage.GetPrimAtPath(m.split(".")[0]), lambda p: 1e-3)[1] for m in rotate["members"])
    angle = np.radians(rotate["bound"]["angle_deg"]) * 3   # three Euler angles
    assert reach > 0 and angle * reach == pytest.approx(1e-3 / 4, rel=1e-9)


def test_encoding_is_deterministic(ops_stage, tmp_path, every_group):
    a, _ = _encode(ops_stage, tmp_path, name="a.animz")
    b, _ = _encode(ops_stage, tmp_path, name="b.animz")
    assert open(a, "rb").read() == open(b, "rb").read()


def test_decode_frames_slices_the_groups(ops_stage, tmp_path, every_group):
    dst, _ = _encode(ops_stage, tmp_path)
    whole, part = Usd.Stage.Open(_decode(dst, tmp_path)), Usd.Stage.Open(_decode(dst, tmp_path, 2, 5))
    attr = "/Root/A_1.xformOp:translate"
    assert part.GetAttributeAtPath(attr).GetTimeSamples() == [2.0, 3.0, 4.0]
    assert all(part.GetAttributeAtPath(attr).Get(t) == whole.GetAttributeAtPath(attr).Get(t) for t in (2, 3, 4))


def test_a_crowd_under_animated_xforms_stores_its_transforms_compressed(tmp_path):
    """The bench-like measurement (small crowd: 30 walkers, 40 frames): the xform groups
    against the stored layer with the samples raw (what the file held before format 1.2)."""
    src = write_crowd(str(tmp_path / "crowd.usdc"), copies=30, frames=40)
    dst, summary = _encode(src, tmp_path, tolerance=None)
    groups = _groups(dst)
    assert sorted(g["op"] for g in groups) == ["rotateY", "translate"] and all(len(g["members"]) == 30 for g in groups)
    with pipeline.open(dst) as reader:
        xform_bytes = sum(c.ref.end - c.ref.offset for p in reader.attributes for c in reader.attribute_chunks(p))
        points = [f"{t}.points" for t in reader.tracks]
    raw_layer = len(exported_bytes(stripped_layer(Usd.Stage.Open(src), set(points)), "static.usdc"))
    before = summary.output_bytes - summary.layer_bytes - xform_bytes + raw_layer
    assert summary.layer_bytes + xform_bytes < 0.5 * raw_layer
    assert summary.output_bytes < before
    assert verify_against_source(dst, src)["violations"] == []


def test_the_viewer_shows_the_decoded_transforms(ops_stage, tmp_path, every_group):
    from pxr import UsdGeom

    from pipeline.viewer_browser import serving
    dst, _ = _encode(ops_stage, tmp_path)
    decoded = Usd.Stage.Open(_decode(dst, tmp_path))
    source = Usd.Stage.Open(ops_stage)
    with serving(dst) as server:
        for path, t in (("/Root/A_1/M", 5.0), ("/Root/B_1/M", 3.0), ("/Root/C/M", 7.0)):
            shown = server.view.matrix(path, t)
            m = UsdGeom.Xformable(decoded.GetPrimAtPath(path)).ComputeLocalToWorldTransform(t)
            assert shown == [m[i][j] for i in range(4) for j in range(4)]
            original = UsdGeom.Xformable(source.GetPrimAtPath(path)).ComputeLocalToWorldTransform(t)
            assert np.allclose(shown, np.asarray(original).ravel(), atol=1e-3)
        still = UsdGeom.Xformable(decoded.GetPrimAtPath("/Root/A_1/M")).ComputeLocalToWorldTransform(0.0)
        assert server.view.matrix("/Root/A_1/M", 5.0) != [still[i][j] for i in range(4) for j in range(4)]


def test_frame_of_a_group_as_usda_is_a_one_line_error(ops_stage, tmp_path, every_group):
    import subprocess
    import sys
    dst, _ = _encode(ops_stage, tmp_path)
    out = tmp_path / "f.usda"
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "frame", dst, "3", "--attribute",
                        "/Root/A_0.xformOp:translate", "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("animz: error:") and "xform ops" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "frame", dst, "3", "--attribute",
                        "/Root/A_0.xformOp:translate", "--json"], capture_output=True, text=True)
    assert r.returncode == 0 and '"shape": [3, 3]' in r.stdout


def test_the_benchmarks_crowd_row(tmp_path, monkeypatch):
    from pipeline import bench_production
    monkeypatch.setattr(bench_production, "CROWD", (20, 30))
    crowd = bench_production._crowd_case(str(tmp_path))
    assert crowd["meshes"] == 20 and crowd["animz_bytes"] < crowd["usdc_bytes"]
    assert 0 < crowd["xform_bytes"] < crowd["xform_raw_bytes"] == 20 * 30 * (24 + 4)   # double3 + float
    row = bench_production.markdown({"caches": [], "crowd": crowd}).splitlines()[-1]
    assert row.startswith("| crowd of 20 meshes under animated Xforms, 30 frames |")
    assert f"{crowd['usdc_bytes'] / 1e6:.2f}" in row and f"{crowd['xform_bytes'] / 1e3:.1f}" in row
    assert os.listdir(str(tmp_path)) == []


def test_batch_encodes_a_stage_whose_only_animation_is_transforms(tmp_path, every_group):
    from pipeline.batch import run_batch
    from pxr import UsdGeom
    src = tmp_path / "src"
    src.mkdir()
    stage = Usd.Stage.CreateNew(str(src / "walk.usda"))
    for k in range(3):
        op = UsdGeom.Xform.Define(stage, f"/R/A_{k}").AddTranslateOp()
        for t in range(4):
            op.Set(Gf.Vec3d(k + 0.1 * t, 0, 0), t)
    stage.GetRootLayer().Save()
    run_batch(str(src), str(tmp_path / "out"), {"tolerance": 1e-3}, workers=1)
    assert os.path.exists(tmp_path / "out" / "walk.animz")
    # --keep-layers files keep transforms in their layers: nothing to code, skipped (not failed)
    records = run_batch(str(src), str(tmp_path / "kept"), {"tolerance": 1e-3, "keep_layers": True}, workers=1)
    assert [r["status"] for r in records] == ["skipped"]


@pytest.mark.parametrize("type_name", ["float3[]", "string", "int3"])
def test_an_op_of_a_non_float_value_type_stays_in_the_stored_layer(tmp_path, every_group, type_name):
    """Xform ops hold half, float or double scalars, vectors, quaternions or matrices; an
    attribute named like one with another type is not an op to code: kept as authored."""
    from pxr import UsdGeom, Vt
    value = {"float3[]": lambda t: Vt.Vec3fArray([Gf.Vec3f(t, 0, 0)]), "string": lambda t: f"s{t}",
             "int3": lambda t: Gf.Vec3i(t, 1, 2)}[type_name]
    src = str(tmp_path / "odd.usda")
    stage = Usd.Stage.CreateNew(src)
    for k in range(3):
        prim = UsdGeom.Xform.Define(stage, f"/R/A_{k}").GetPrim()
        good, odd = UsdGeom.Xformable(prim).AddTranslateOp(), prim.CreateAttribute(
            "xformOp:translate:odd", Sdf.ValueTypeNames.Find(type_name))
        for t in range(4):
            good.Set(Gf.Vec3d(k + 0.1 * t, 0, 0), t)
            odd.Set(value(t), t)
    stage.GetRootLayer().Save()
    dst, _ = _encode(src, tmp_path)
    assert [g["members"] for g in _groups(dst)] == [[f"/R/A_{k}.xformOp:translate" for k in range(3)]]
    decoded_stage = Usd.Stage.Open(_decode(dst, tmp_path))
    decoded = decoded_stage.GetAttributeAtPath("/R/A_1.xformOp:translate:odd")
    assert [decoded.Get(t) for t in range(4)] == [value(t) for t in range(4)]
    assert verify_against_source(dst, src)["violations"] == []


def test_decode_frames_of_a_file_whose_only_tracks_are_xform_groups(tmp_path):
    """`--frames` counts the attribute tracks' times too: a range holding only transforms'
    samples is decoded, and one holding none is a one-line error."""
    import subprocess
    import sys
    from pxr import UsdGeom
    src = str(tmp_path / "walk.usda")
    stage = Usd.Stage.CreateNew(src)
    for k in range(40):
        op = UsdGeom.Xform.Define(stage, f"/R/A_{k:02d}").AddTranslateOp()
        for t in range(10):
            op.Set(Gf.Vec3d(k + 0.1 * t, 0, 0), t)
    stage.GetRootLayer().Save()
    dst, _ = _encode(src, tmp_path)
    out = tmp_path / "cut.usda"
    cli = [sys.executable, "-m", "pipeline.cli", "decode", dst, "-o", str(out), "--frames"]
    r = subprocess.run(cli + ["3:6"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cut = Usd.Stage.Open(str(out))
    assert cut.GetAttributeAtPath("/R/A_07.xformOp:translate").GetTimeSamples() == [3.0, 4.0, 5.0]
    r = subprocess.run(cli + ["30:40"], capture_output=True, text=True)
    assert r.returncode != 0 and r.stderr.startswith("animz: error:") and "0..9" in r.stderr


def test_a_frame_of_a_file_without_point_tracks_points_to_attribute(tmp_path, every_group):
    from pxr import UsdGeom
    from stages.errors import FrameNotFoundError
    src = str(tmp_path / "walk.usda")
    stage = Usd.Stage.CreateNew(src)
    op = UsdGeom.Xform.Define(stage, "/R/A").AddTranslateOp()
    for t in range(4):
        op.Set(Gf.Vec3d(0.1 * t, 0, 0), t)
    stage.GetRootLayer().Save()
    dst, _ = _encode(src, tmp_path)
    with pipeline.open(dst) as reader, pytest.raises(FrameNotFoundError, match="no point tracks.*--attribute"):
        reader.frame(2.0)


def test_decode_frames_past_an_xform_groups_last_sample_holds_its_value(tmp_path):
    """A slice keeps the values the whole stage shows over it: a group whose samples end
    before the slice gets its held value at the slice's start (as the stored layer's ops do)."""
    from pxr import UsdGeom
    from production_xforms import _mesh
    src = str(tmp_path / "held.usda")
    stage = Usd.Stage.CreateNew(src)
    for k in range(40):
        op = UsdGeom.Xform.Define(stage, f"/R/A_{k:02d}").AddTranslateOp()
        for t in range(10):
            op.Set(Gf.Vec3d(k + 0.1 * t, 0.3 * t, 0), t)
    _mesh(stage, "/R/A_00/M", 20)
    stage.GetRootLayer().Save()
    dst, _ = _encode(src, tmp_path)
    assert _groups(dst)
    whole, cut = Usd.Stage.Open(_decode(dst, tmp_path)), Usd.Stage.Open(_decode(dst, tmp_path, 12, 15))
    for t in (12, 13, 14):
        assert cut.GetAttributeAtPath("/R/A_03.xformOp:translate").Get(t) == \
            whole.GetAttributeAtPath("/R/A_03.xformOp:translate").Get(t)
    part = Usd.Stage.Open(_decode(dst, tmp_path, 5, 8))
    inside = part.GetAttributeAtPath("/R/A_03.xformOp:translate")
    assert inside.GetTimeSamples() == [5.0, 6.0, 7.0]
    assert [inside.Get(t) for t in (5, 6, 7)] == [whole.GetAttributeAtPath("/R/A_03.xformOp:translate").Get(t)
                                                  for t in (5, 6, 7)]


def test_verify_of_a_keep_layers_file_sees_a_changed_op(tmp_path):
    """--keep-layers files keep transforms in their layers: `verify --source` checks them there."""
    src = write_xform_stage(str(tmp_path / "ops.usda"), frames=8)
    dst, _ = _encode(src, tmp_path, keep_layers=True)
    assert verify_against_source(dst, src)["violations"] == []
    changed_dir = tmp_path / "changed"
    changed_dir.mkdir()
    changed = str(changed_dir / "ops.usda")   # the same layer name
    stage = Usd.Stage.Open(src)
    stage.GetAttributeAtPath("/Root/B_1.xformOp:rotateY").Set(1.5, 4)
    stage.GetRootLayer().Export(changed)
    violations = verify_against_source(dst, changed)["violations"]
    assert [v for v in violations if v.startswith("/Root/B_1.xformOp:rotateY:")], violations


def test_a_stage_animating_only_small_transforms_is_refused_saying_why(tmp_path):
    from stages.errors import InputError
    src = str(tmp_path / "tiny.usda")
    stage = Usd.Stage.CreateNew(src)
    op = UsdGeom.Xform.Define(stage, "/Rig").AddTranslateOp()
    for t in range(4):
        op.Set(Gf.Vec3d(t, 0, 0), t)
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="only animation is 1 transform op"):
        encode_file(src, str(tmp_path / "o.animz"), EncodeOptions(tolerance=1e-3))
    assert not os.path.exists(tmp_path / "o.animz")
