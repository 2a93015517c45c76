"""``--keep-layers``: every layer of a production-like stage stored as its own record and written
back as a tree that composes to the same stage, each layer the same spec by spec but for the
compressed values within their bounds."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

import pipeline
from helpers import grid, wave
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.layertree import layer_names, write_layer_tree
from production import make_production_stage
from production_attrs import write_attrs_stage
from stage_diff import Bound, diff_layers, diff_stages

TOL = 1e-3
CLI = [sys.executable, "-m", "pipeline.cli"]
MEASURES = {"unit_vector": "angle", "rotation": "rotation", "generic": "component", "position": "euclidean",
            "vector": "euclidean"}


def run(*args):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True)


def animated_mesh_layer(path: str, prim: str, topology: bool = True, specifier=Sdf.SpecifierDef) -> None:
    """A layer with a mesh at ``prim`` whose points are time-sampled (``topology`` False and an
    ``over``: an override layer that animates a mesh defined elsewhere)."""
    layer = Sdf.Layer.CreateNew(path)
    spec = Sdf.CreatePrimInLayer(layer, prim)
    spec.specifier = specifier
    if specifier == Sdf.SpecifierDef:
        spec.typeName = "Mesh"
    base, counts, idx = grid(5, 4)
    if topology:
        for name, values in (("faceVertexCounts", counts), ("faceVertexIndices", idx)):
            Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.IntArray).default = Vt.IntArray.FromNumpy(values)
    points = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    for t in range(5):
        layer.SetTimeSample(points.path, float(t), Vt.Vec3fArray.FromNumpy(wave(base, t)))
    for p in Sdf.Path(prim).GetPrefixes()[:-1]:
        layer.GetPrimAtPath(p).specifier = specifier
    layer.defaultPrim = Sdf.Path(prim).GetPrefixes()[0].name
    layer.Save()


def make_tree(folder) -> str:
    """The production stage, plus a referenced layer of every attribute kind (once with a layer
    offset, once instanceable), a referenced layer outside the root's folder, a payload, a
    variant set whose variants reference layers of their own, and a sublayer of ``over``s that
    animates a mesh the root defines (topology only)."""
    src = make_production_stage(os.path.join(folder, "src", "shot.usda"))
    write_attrs_stage(os.path.join(folder, "src", "fx", "cloth.usdc"), n=33, frames=16, particles=40, curves=6,
                      instances=4)
    ext = Usd.Stage.CreateNew(os.path.join(folder, "lib", "ext.usda"))
    base, counts, idx = grid(6, 4)
    mesh = UsdGeom.Mesh.Define(ext, "/Ext/Body")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    for t in range(6):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, t)), float(t))
    ext.SetDefaultPrim(ext.GetPrimAtPath("/Ext"))
    ext.GetRootLayer().Save()
    stage = Usd.Stage.Open(src)
    stage.DefinePrim("/Root/FX").GetReferences().AddReference("./fx/cloth.usdc", Sdf.LayerOffset(2.0, 1.0))
    crowd = stage.DefinePrim("/Root/FXCopy")
    crowd.GetReferences().AddReference("./fx/cloth.usdc")
    crowd.SetInstanceable(True)
    stage.DefinePrim("/Root/Ext").GetReferences().AddReference("../lib/ext.usda")
    src_folder = os.path.dirname(src)
    os.makedirs(os.path.join(src_folder, "variants"))
    os.makedirs(os.path.join(src_folder, "payloads"))
    animated_mesh_layer(os.path.join(src_folder, "payloads", "rock.usda"), "/Rock/Body")
    stage.DefinePrim("/Root/Rock").GetPayloads().AddPayload("./payloads/rock.usda")
    looks = stage.DefinePrim("/Root/Look")
    vset = looks.GetVariantSets().AddVariantSet("look")
    for name in ("a", "b"):
        animated_mesh_layer(os.path.join(src_folder, "variants", f"{name}.usda"), "/Look/Body")
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            looks.GetReferences().AddReference(f"./variants/{name}.usda")
    vset.SetVariantSelection("a")
    base, counts, idx = grid(5, 4)
    shell = UsdGeom.Mesh.Define(stage, "/Root/Geo/Shell")
    shell.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    shell.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    animated_mesh_layer(os.path.join(src_folder, "layers", "shell_anim.usda"), "/Root/Geo/Shell", topology=False,
                        specifier=Sdf.SpecifierOver)
    stage.GetRootLayer().subLayerPaths.append("./layers/shell_anim.usda")
    stage.GetRootLayer().Save()
    return src


def bounds_of(reader) -> dict:
    """Bounds by attribute name (the largest of the tracks of that name) for the differ."""
    out = {"points": Bound("euclidean", TOL)}
    for path in reader.attributes:
        info = reader.attribute_info(path)
        if "lossless" not in info["bound"]:
            bound = Bound(MEASURES[info["kind"]], next(iter(info["bound"].values())))
            if info["attribute"] not in out or out[info["attribute"]].limit < bound.limit:
                out[info["attribute"]] = bound
    return out


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("tree"))
    src = make_tree(folder)
    dst = os.path.join(folder, "shot.animz")
    summary = encode_file(src, dst, EncodeOptions(tolerance=TOL, keep_layers=True))
    out = os.path.join(folder, "out", "shot.usda")
    os.makedirs(os.path.dirname(out))
    with pipeline.open(dst) as reader:
        write_layer_tree(reader, out)
        tolerances = bounds_of(reader)
        names = layer_names(reader)
    return {"folder": folder, "src": src, "dst": dst, "out": out, "summary": summary, "tolerances": tolerances,
            "names": names}


def test_the_tree_composes_to_the_same_stage(tree):
    assert diff_stages(tree["src"], tree["out"], tree["tolerances"]) == []
    assert diff_stages(tree["src"], tree["out"], {}) != []  # the points did change, within the bound


def test_every_layer_is_stored_and_written_back_under_its_name(tree):
    external = [n for n in tree["names"] if n.startswith("_external/")]
    assert len(external) == 1 and external[0].endswith("/ext.usda")
    assert set(tree["names"]) - set(external) == {
        "shot.usda", "fx/cloth.usdc", "layers/lights.usda", "assets/prop/prop.usda", "assets/spin.usda",
        "clips/cache0.usdc", "clips/cache1.usdc", "payloads/rock.usda", "variants/a.usda", "variants/b.usda",
        "layers/shell_anim.usda"}
    out_folder = os.path.dirname(tree["out"])
    written = {os.path.relpath(os.path.join(d, f), out_folder).replace(os.sep, "/")
               for d, _, files in os.walk(out_folder) for f in files}
    assert written == set(tree["names"])
    root = Sdf.Layer.FindOrOpen(tree["out"])
    assert list(root.subLayerPaths) == ["./layers/lights.usda", "./layers/shell_anim.usda"]  # as authored
    refs = root.GetPrimAtPath("/Root/Ext").referenceList.GetAddedOrExplicitItems()
    assert [r.assetPath for r in refs] == ["./" + external[0]]   # outside: rewritten into the tree


def test_each_layer_equals_its_source_spec_by_spec(tree):
    src_folder = os.path.dirname(tree["src"])
    out_folder = os.path.dirname(tree["out"])
    for name in tree["names"]:
        source = source_of(tree, name)
        decoded = os.path.join(out_folder, name)
        diff = diff_layers(source, decoded, tree["tolerances"])
        if name.startswith("_external/"):  # the one arc from the root: none in this layer
            assert diff == [], name
        elif name == "shot.usda":
            assert [d for d in diff if not d.startswith("/Root/Ext: metadata references")] == []
        else:
            assert diff == [], name
    animated = ("shot.usda", "fx/cloth.usdc", "clips/cache0.usdc")
    for name in animated:  # and the differ sees the compressed values move without the bounds
        assert diff_layers(os.path.join(src_folder, name), os.path.join(out_folder, name)) != []


def source_of(tree, name: str) -> str:
    return os.path.join(tree["folder"], "lib", "ext.usda") if name.startswith("_external/") \
        else os.path.join(os.path.dirname(tree["src"]), name)


def test_arrays_are_compressed_in_each_layers_own_time(tree):
    with pipeline.open(tree["dst"]) as reader:
        assert "fx/cloth.usdc:/Root/Cloth" in reader.tracks
        assert {"fx/cloth.usdc:/Root/Cloth.normals", "fx/cloth.usdc:/Root/Cloth.velocities"} <= set(reader.attributes)
        times = reader.times("fx/cloth.usdc:/Root/Cloth")
        source = Usd.Stage.Open(os.path.join(os.path.dirname(tree["src"]), "fx", "cloth.usdc"))
        attr = source.GetAttributeAtPath("/Root/Cloth.points")
        assert times.tolist() == attr.GetTimeSamples()  # 1..8, not shifted by the reference's offset of 2
        got = reader.frame(times[3], "fx/cloth.usdc:/Root/Cloth")
        assert np.linalg.norm(got - np.asarray(attr.Get(times[3])), axis=1).max() <= TOL
        clip = reader.times("clips/cache1.usdc:/Cache/Mesh")
        assert len(clip) == 6
        # an override layer's points (its prim an untyped over: typed by the composed stage),
        # a payload's, and those of the variant not selected are tracks of their layers too
        assert {"layers/shell_anim.usda:/Root/Geo/Shell", "payloads/rock.usda:/Rock/Body",
                "variants/b.usda:/Look/Body"} <= set(reader.tracks)
        stored = tmp_layer(reader.tree_layer_bytes("fx/cloth.usdc"))
        for attr in ("points", "normals", "velocities"):  # their samples live in the chunks only
            assert stored.ListTimeSamplesForPath(f"/Root/Cloth.{attr}") == []
        assert stored.GetAttributeAtPath("/Root/Cloth.faceVertexIndices") is not None


def tmp_layer(data: bytes):
    import tempfile
    folder = tempfile.mkdtemp(prefix="animz-test-")
    path = os.path.join(folder, "stored.usdc")
    with open(path, "wb") as fh:
        fh.write(data)
    return Sdf.Layer.FindOrOpen(path)


def test_much_smaller_than_the_source_layers_and_deterministic(tree, tmp_path):
    source_bytes = sum(os.path.getsize(source_of(tree, name)) for name in tree["names"])
    assert tree["summary"].source_bytes == source_bytes
    assert os.path.getsize(tree["dst"]) * 4 < source_bytes
    again = str(tmp_path / "again.animz")
    encode_file(tree["src"], again, EncodeOptions(tolerance=TOL, keep_layers=True), workers=2)
    with open(again, "rb") as a, open(tree["dst"], "rb") as b:
        assert a.read() == b.read()


def test_the_flattened_mode_stays_the_default(tree, tmp_path):
    flat = str(tmp_path / "flat.animz")
    encode_file(tree["src"], flat, EncodeOptions(tolerance=TOL))
    with pipeline.open(flat) as reader, pipeline.open(tree["dst"]) as kept:
        assert reader.keep_layers is None and "/Root/FX/Cloth" in reader.tracks
        assert kept.keep_layers == {"root": "shot.usda", "position_bound": kept.header["keep_layers"]["position_bound"]}


def test_a_usdz_holds_every_layer_and_composes_the_same(tree, tmp_path):
    from pipeline.usdio import write_decoded_stage
    out = str(tmp_path / "pkg.usdz")
    with pipeline.open(tree["dst"]) as reader:
        write_decoded_stage(reader, out)  # the flattened decoder's entry point writes the tree too
    import zipfile
    with zipfile.ZipFile(out) as zf:
        assert zf.namelist()[0] == "shot.usda" and set(zf.namelist()) == set(tree["names"])
    assert diff_stages(tree["src"], out, tree["tolerances"]) == []


def test_cli_decode_verify_info_and_frame(tree, tmp_path):
    out = tmp_path / "cli" / "back.usdc"
    out.parent.mkdir()
    done = run("decode", tree["dst"], "-o", out)
    assert done.returncode == 0, done.stderr
    assert (out.parent / "clips" / "cache0.usdc").is_file()
    assert diff_stages(tree["src"], str(out), tree["tolerances"]) == []
    sliced = run("decode", tree["dst"], "-o", tmp_path / "s.usda", "--frames", "1:2")
    assert sliced.returncode == 2 and "own time" in sliced.stderr and len(sliced.stderr.strip().splitlines()) == 1
    verified = run("verify", tree["dst"], "--source", tree["src"])
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert "clips/cache1.usdc:/Cache/Mesh: max error" in verified.stdout
    info = run("info", tree["dst"])
    assert "kept as layers" in info.stdout and "fx/cloth.usdc:/Root/Cloth.normals" in info.stdout
    frame = run("frame", tree["dst"], "3", "--track", "shot.usda:/Root/Geo/M", "-o", tmp_path / "f.usda")
    assert frame.returncode == 0, frame.stderr
    assert Usd.Stage.Open(str(tmp_path / "f.usda")).GetPrimAtPath("/Root/Geo/M").IsA(UsdGeom.Mesh)


def test_an_unresolvable_layer_is_a_one_line_error(tmp_path):
    src = make_production_stage(str(tmp_path / "shot.usda"), features=("deforming_mesh",))
    stage = Usd.Stage.Open(src)
    stage.DefinePrim("/Root/Missing").GetReferences().AddReference("./nowhere/gone.usda")
    stage.GetRootLayer().Save()
    dst = tmp_path / "x.animz"
    done = run("encode", src, "-o", dst, "--keep-layers", "-q")
    assert done.returncode == 1 and not dst.exists()
    assert done.stderr.startswith("animz: error:") and "gone.usda cannot be resolved" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert run("encode", src, "-o", dst, "-q").returncode == 0  # flattened, the missing reference is ignored


def test_a_failed_decode_leaves_no_part_of_the_tree(tree, tmp_path, monkeypatch):
    import pipeline.usdio
    real, calls = pipeline.usdio.write_decoded_stage, []

    def failing(view, target, **kw):
        calls.append(view.name)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(view, target, **kw)
    monkeypatch.setattr(pipeline.usdio, "write_decoded_stage", failing)
    out = tmp_path / "t" / "shot.usda"
    out.parent.mkdir()
    with pipeline.open(tree["dst"]) as reader, pytest.raises(OSError):
        write_layer_tree(reader, str(out))
    assert len(calls) == 3 and os.listdir(out.parent) == []


def test_a_full_disk_names_the_layer_not_the_temporary_tree(tree, tmp_path):
    from test_cli import run_on_a_full_disk
    out = tmp_path / "t" / "deeper" / "shot.usda"
    done = run_on_a_full_disk("decode", tree["dst"], "-o", out, "-q", limit=4096)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1 and lines[0].startswith("animz: error:"), done.stderr
    assert str(out.parent) in lines[0] and ".animz-tree-" not in lines[0], lines[0]
    assert os.listdir(tmp_path) == []   # the folders made for the tree go too, as a flattened decode's


def test_a_partial_decode_says_which_layers_the_cut_took(tree, tmp_path):
    """A cut among the layer records: --partial wrote a tree whose root refers to layers it
    lacks (the stage composes without them) and warned only about frames."""
    from pipeline.container import KIND_TREE_LAYER, ContainerFile
    with ContainerFile(tree["dst"]) as f:
        layers = sorted((r for r in f.records if r.kind == KIND_TREE_LAYER), key=lambda r: r.offset)
    kept = [r.meta["name"] for r in layers[:2]]
    cut = tmp_path / "cut.animz"
    cut.write_bytes(open(tree["dst"], "rb").read()[:layers[1].end + 5])
    done = run("decode", cut, "-o", tmp_path / "t" / "shot.usda", "--partial", "-q")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 0 and len(lines) == 1 and lines[0].startswith("animz: warning:"), done.stderr
    assert " and lacks the layers " in lines[0], lines[0]
    lost = lines[0].split(" and lacks the layers ")[1].removesuffix(" it refers to").split(", ")
    assert lost and all(n in tree["names"] and n not in kept for n in lost), lost
    whole = run("decode", tree["dst"], "-o", tmp_path / "w" / "shot.usda", "-q")
    assert whole.returncode == 0 and whole.stderr == ""


def test_run_configs_carry_keep_layers(tmp_path):
    from pipeline.batch import OPTION_KEYS, load_config
    config = tmp_path / "run.json"
    config.write_text('{"keep_layers": true, "tolerance": 0.001}')
    options = {k: v for k, v in load_config(str(config)).items() if k in OPTION_KEYS}
    assert EncodeOptions(**options).keep_layers is True
    config.write_text('{"keep_layers": "yes"}')
    with pytest.raises(Exception, match="keep_layers"):
        load_config(str(config))


def test_the_viewer_serves_the_layer_tracks(tree):
    from pipeline.viewer_data import ArchiveView
    view = ArchiveView(tree["dst"])
    try:
        names = [t["path"] for t in view.info["tracks"]]
        assert "clips/cache1.usdc:/Cache/Mesh" in names and view.info["up_axis"] == "Z"
        body = view.frame({"track": ["shot.usda:/Root/Geo/M"], "t": ["1"]})[0]
        with pipeline.open(tree["dst"]) as reader:
            assert bytes(body) == reader.frame(1.0, "shot.usda:/Root/Geo/M").astype("<f4").tobytes()
    finally:
        view.close()


def test_lossless_layers_come_back_bit_identical(tree, tmp_path):
    dst, out = str(tmp_path / "l.animz"), tmp_path / "l" / "shot.usda"
    out.parent.mkdir()
    encode_file(tree["src"], dst, EncodeOptions(lossless=True, keep_layers=True))
    with pipeline.open(dst) as reader:
        write_layer_tree(reader, str(out))
    for name in tree["names"]:
        diff = diff_layers(source_of(tree, name), str(out.parent / name))
        assert diff == [] or name == "shot.usda" and all(d.startswith("/Root/Ext: metadata references") for d in diff)
    assert diff_stages(tree["src"], str(out)) == []


@pytest.mark.parametrize("name,ok", [("shot.usda", True), ("refs/char.usdc", True), ("_external/0a1b2c3d/x.usd", True),
                                     ("../x.usda", False), ("/abs/x.usda", False), ("a//b.usda", False),
                                     ("./a.usda", False), ("a/../b.usda", False), ("tex/a.png", False),
                                     ("pkg.usdz[a.usda]", False)])
def test_tree_layer_names_are_checked_alike_by_both_validators(name, ok):
    from pipeline.schema import check, validate
    from stages.errors import FormatError
    meta = {"name": name, "format": "usdc", "topology_from_records": []}
    verdicts = []
    for run_check in (check, validate):
        try:
            run_check(meta, "tree-layer", "tree layer")
            verdicts.append(True)
        except FormatError:
            verdicts.append(False)
    assert verdicts == [ok, ok]


def test_a_decode_never_overwrites_other_files_beside_the_root(tree, tmp_path):
    """Only the root's name is the user's to give: a file already at another layer's name (the
    source's own layers, say) is refused in one line, before anything is written."""
    folder = tmp_path / "busy"
    (folder / "fx").mkdir(parents=True)
    mine = folder / "fx" / "cloth.usdc"
    mine.write_bytes(b"the user's own file")
    done = run("decode", tree["dst"], "-o", folder / "shot.usda", "-q")
    assert done.returncode == 1 and done.stderr.startswith("animz: error:")
    assert len(done.stderr.strip().splitlines()) == 1 and "fx/cloth.usdc" in done.stderr
    assert mine.read_bytes() == b"the user's own file"
    assert sorted(os.listdir(folder)) == ["fx"] and os.listdir(folder / "fx") == ["cloth.usdc"]
    again = tmp_path / "again" / "shot.usda"   # a folder the same file was decoded into: same bytes, fine
    again.parent.mkdir()
    assert run("decode", tree["dst"], "-o", again, "-q").returncode == 0
    done = run("decode", tree["dst"], "-o", again, "-q")
    assert done.returncode == 0, done.stderr
    assert diff_stages(tree["src"], str(again), tree["tolerances"]) == []


def test_a_folder_in_the_way_leaves_the_output_folder_as_it_was(tree, tmp_path):
    folder = tmp_path / "blocked"
    (folder / "payloads" / "rock.usda").mkdir(parents=True)
    done = run("decode", tree["dst"], "-o", folder / "shot.usda", "-q")
    assert done.returncode == 1 and "payloads/rock.usda" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert sorted(os.listdir(folder)) == ["payloads"] and os.listdir(folder / "payloads") == ["rock.usda"]


def test_the_root_may_not_take_another_layers_name(tmp_path):
    animated_mesh_layer(str(tmp_path / "src" / "anim.usdc"), "/World/M")
    root = Sdf.Layer.CreateNew(str(tmp_path / "src" / "shot.usda"))
    root.subLayerPaths.append("anim.usdc")
    root.Save()
    dst = tmp_path / "s.animz"
    assert run("encode", root.realPath, "-o", dst, "--keep-layers", "-q").returncode == 0
    out = tmp_path / "out" / "anim.usdc"   # the root at the sublayer's place: one of them would be lost
    out.parent.mkdir()
    done = run("decode", dst, "-o", out, "-q")
    assert done.returncode == 1 and "anim.usdc" in done.stderr and ".animz-tree-" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and os.listdir(out.parent) == []


def test_the_output_folder_is_made_as_for_a_flattened_decode(tree, tmp_path):
    out = tmp_path / "new" / "deeper" / "shot.usda"
    done = run("decode", tree["dst"], "-o", out, "-q")
    assert done.returncode == 0, done.stderr
    assert diff_stages(tree["src"], str(out), tree["tolerances"]) == []


def test_frame_finds_an_attribute_by_its_name_in_a_layer_file(tree):
    with pipeline.open(tree["dst"]) as reader:
        full = "fx/cloth.usdc:/Root/Cloth.velocities"
        assert reader.attribute_path("orientations") == "fx/cloth.usdc:/Root/Rocks.orientations"
        assert reader.attribute_path("velocities", "fx/cloth.usdc:/Root/Cloth") == full
        assert reader.attribute_path(full) == full == reader.attribute_path(full, "fx/cloth.usdc:/Root/Cloth")
        expected = reader.attribute_frame(2.5, full)
    done = run("frame", tree["dst"], "2.5", "--attribute", "velocities", "--track", "fx/cloth.usdc:/Root/Cloth",
               "--json")
    assert done.returncode == 0, done.stderr
    assert np.array_equal(np.array(json.loads(done.stdout)["values"], expected.dtype), expected)


def outside_clips_stage(tmp_path) -> str:
    """A root whose reference and own prim read value clips by templates from folders outside
    the root's folder."""
    for i in (1, 2, 3):
        animated_mesh_layer(str(tmp_path / "lib" / "clips" / f"c.{i:03d}.usdc"), "/ClipMesh")
    asset = Usd.Stage.CreateNew(str(tmp_path / "lib" / "asset" / "asset.usda"))
    for stage, prim, template in ((asset, "/Asset", "../clips/c.###.usdc"), (None, "/W/Direct", "../lib/clips/c.###.usdc")):
        if stage is None:
            stage = Usd.Stage.CreateNew(str(tmp_path / "shot" / "shot.usda"))
            stage.DefinePrim("/W/A").GetReferences().AddReference("../lib/asset/asset.usda")
        clips = Usd.ClipsAPI(stage.DefinePrim(prim, "Mesh"))
        clips.SetClipTemplateAssetPath(template)
        clips.SetClipTemplateStartTime(1)
        clips.SetClipTemplateEndTime(3)
        clips.SetClipTemplateStride(1)
        clips.SetClipPrimPath("/ClipMesh")
        stage.SetDefaultPrim(stage.GetPrimAtPath(Sdf.Path(prim).GetPrefixes()[0]))
        stage.GetRootLayer().Save()
    return str(tmp_path / "shot" / "shot.usda")


def test_clip_templates_follow_clips_outside_the_roots_folder(tmp_path):
    """Value clips named by a template (``c.###.usdc``) in folders outside the root's: their
    layers are stored under _external/, and the templates must name them there (the
    decoded stage had no clip values at all)."""
    src, dst, out = outside_clips_stage(tmp_path), str(tmp_path / "s.animz"), str(tmp_path / "out" / "shot.usda")
    encode_file(src, dst, EncodeOptions(tolerance=TOL, keep_layers=True))
    with pipeline.open(dst) as reader:
        write_layer_tree(reader, out)
    decoded = Usd.Stage.Open(out)
    for prim in ("/W/A", "/W/Direct"):
        assert decoded.GetAttributeAtPath(f"{prim}.points").Get(2.0) is not None
    assert diff_stages(src, out, {"points": Bound("euclidean", TOL)}) == []


def test_an_encode_of_clip_templates_prints_no_usd_warning(tmp_path):
    """The stored copy is an anonymous layer: USD cannot list a relative template's folder
    from it and warned on stderr while the asset paths were rewritten."""
    done = run("encode", outside_clips_stage(tmp_path), "-o", tmp_path / "s.animz", "--keep-layers", "-q")
    assert done.returncode == 0 and done.stderr == ""


def test_a_root_other_layers_refer_to_keeps_its_name(tmp_path):
    """A layer that references the root by its file name (a library prim of the shot) would
    find nothing once the root is written under another name: refused in one line."""
    animated_mesh_layer(str(tmp_path / "src" / "shot.usda"), "/Lib/Geo")
    asset = Usd.Stage.CreateNew(str(tmp_path / "src" / "assets" / "a.usda"))
    asset.SetDefaultPrim(asset.DefinePrim("/A"))
    asset.GetPrimAtPath("/A").GetReferences().AddReference("../shot.usda", "/Lib")
    asset.GetRootLayer().Save()
    root = Sdf.Layer.FindOrOpen(str(tmp_path / "src" / "shot.usda"))
    Sdf.CreatePrimInLayer(root, "/W/A").referenceList.Prepend(Sdf.Reference("./assets/a.usda"))
    root.Save()
    dst = tmp_path / "s.animz"
    assert run("encode", root.realPath, "-o", dst, "--keep-layers", "-q", "--tolerance", TOL).returncode == 0
    renamed = tmp_path / "out" / "decoded.usda"
    done = run("decode", dst, "-o", renamed, "-q")
    assert done.returncode == 1 and "shot.usda" in done.stderr and "assets/a.usda" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not renamed.parent.exists()   # the folder made goes too
    kept = tmp_path / "out" / "shot.usda"
    assert run("decode", dst, "-o", kept, "-q").returncode == 0
    assert diff_stages(root.realPath, str(kept), {"points": Bound("euclidean", TOL)}) == []


def test_a_frame_of_a_sublayer_track_has_the_stages_up_axis(tree, tmp_path):
    """The layer that animates a track often authors no upAxis or metersPerUnit: the frame
    takes the root's (the composed stage's), as a flattened file's frame does."""
    out = tmp_path / "shell.usda"
    done = run("frame", tree["dst"], "2", "--track", "layers/shell_anim.usda:/Root/Geo/Shell", "-o", out)
    assert done.returncode == 0, done.stderr
    source = Usd.Stage.Open(tree["src"])
    frame = Usd.Stage.Open(str(out))
    assert not Sdf.Layer.FindOrOpen(source_of(tree, "layers/shell_anim.usda")).pseudoRoot.HasInfo("upAxis")
    assert UsdGeom.GetStageUpAxis(frame) == UsdGeom.GetStageUpAxis(source) == "Z"
    assert UsdGeom.GetStageMetersPerUnit(frame) == UsdGeom.GetStageMetersPerUnit(source)


def test_a_missing_source_is_a_one_line_error(tmp_path):
    done = run("encode", tmp_path / "nowhere.usda", "-o", tmp_path / "x.animz", "--keep-layers", "-q")
    assert done.returncode == 1 and done.stderr.startswith("animz: error:") and "internal" not in done.stderr
    assert "nowhere.usda" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_an_arc_that_leaves_the_folder_and_comes_back_names_the_decoded_layer(tmp_path):
    """``../shot/anim.usda`` from ``shot/shot.usda`` is the root folder's own ``anim.usda``:
    kept as written, the decoded root read the source's layer instead of its decoded copy."""
    animated_mesh_layer(str(tmp_path / "shot" / "anim.usda"), "/M")
    root = Usd.Stage.CreateNew(str(tmp_path / "shot" / "shot.usda"))
    root.DefinePrim("/W").GetReferences().AddReference("../shot/anim.usda")
    root.GetRootLayer().Save()
    dst, out = str(tmp_path / "s.animz"), tmp_path / "out" / "shot.usda"
    encode_file(str(tmp_path / "shot" / "shot.usda"), dst, EncodeOptions(tolerance=TOL, keep_layers=True))
    with pipeline.open(dst) as reader:
        write_layer_tree(reader, str(out))
    decoded = Usd.Stage.Open(str(out))
    used = [layer.realPath for layer in decoded.GetUsedLayers() if layer.realPath]
    assert sorted(used) == sorted([str(out), str(out.parent / "anim.usda")])
    assert diff_stages(str(tmp_path / "shot" / "shot.usda"), str(out), {"points": Bound("euclidean", TOL)}) == []


def test_a_killed_decoders_temporary_tree_is_removed_by_the_next_decode(tree, tmp_path):
    from pipeline.layertree import TREE_PREFIX
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # a PID that no longer runs, as a killed decoder's
    out = tmp_path / "shot.usda"
    stale = tmp_path / f"{TREE_PREFIX}{child.pid}-abc"
    live = tmp_path / f"{TREE_PREFIX}{os.getpid()}-xyz"  # a decoder still running keeps its own
    for d in (stale, live):
        (d / "sub").mkdir(parents=True)
        (d / "sub" / "half.usdc").write_bytes(b"partial")
    with pipeline.open(tree["dst"]) as reader:
        write_layer_tree(reader, str(out))
    assert not stale.exists() and live.exists() and out.exists()
