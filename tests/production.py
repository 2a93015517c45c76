"""Production-like USD stages, written by usd-core as DCC exporters write them.

One function per feature, each adding to an open stage; ``make_production_stage(path,
features=...)`` composes them. Features that write other files (textures, referenced and
sub-layers) put them beside the stage, with relative asset paths, as exporters do.
"""
from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from helpers import grid, make_usdz, wave

PNG = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x02\x00\x00\x00\x90wS\xde"
       b"\x00\x00\x00\x0cIDATx\x9cc\xf8\xcf\xc0\x00\x00\x03\x01\x01\x00\xc9\xfe\x92\xef\x00\x00\x00\x00IEND"
       b"\xaeB`\x82")  # a valid 1x1 PNG
MESH = "/Root/Geo/M"
TIMES = tuple(1.0 + 0.25 * i for i in range(12))  # sub-frame samples
BLOCKED_TIME = 2.0                                 # points are blocked at this time


def stage_metadata(stage, folder):
    """Stage metadata beyond the usual keys, as renderers and colour pipelines author them."""
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    stage.SetStartTimeCode(TIMES[0])
    stage.SetEndTimeCode(TIMES[-1])
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    _write(os.path.join(folder, "ocio", "config.ocio"), b"ocio_profile_version: 2\n")
    layer = stage.GetRootLayer()
    layer.comment = "written by tests/production.py"
    layer.customLayerData = {"exporter": "animz-tests", "revision": 7}
    layer.pseudoRoot.SetInfo("colorConfiguration", Sdf.AssetPath("./ocio/config.ocio"))
    layer.pseudoRoot.SetInfo("colorManagementSystem", "OpenColorIO")
    layer.pseudoRoot.SetInfo("renderSettingsPrimPath", "/Render/Settings")
    stage.SetMetadata("documentation", "production-like test stage")


def deforming_mesh(stage, folder):
    """A mesh at /Root/Geo/M (typeless /Root and /Root/Geo made by Define), sub-frame samples,
    and a value block on its points at BLOCKED_TIME."""
    base, counts, idx = grid(9, 7)
    mesh = UsdGeom.Mesh.Define(stage, MESH)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    mesh.GetSubdivisionSchemeAttr().Set("none")
    for t in TIMES:
        value = Sdf.ValueBlock() if t == BLOCKED_TIME else Vt.Vec3fArray.FromNumpy(wave(base, 4 * t))
        mesh.GetPointsAttr().Set(value, t)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Root"))


def value_blocks(stage, folder):
    """Blocks on an attribute that is not points: a time sample and a blocked default."""
    prim = stage.GetPrimAtPath(MESH) or stage.DefinePrim(MESH)
    wind = prim.CreateAttribute("user:wind", Sdf.ValueTypeNames.Float, custom=True)
    for i, t in enumerate(TIMES[:6]):
        wind.Set(Sdf.ValueBlock() if i == 3 else float(i), t)
    gone = prim.CreateAttribute("user:gone", Sdf.ValueTypeNames.Double, custom=True)
    gone.Set(Sdf.ValueBlock())


def class_and_over(stage, folder):
    """An abstract ``class``, a prim inheriting from it, and an ``over`` with no definition."""
    base = stage.CreateClassPrim("/_BaseLook")
    base.CreateAttribute("user:look", Sdf.ValueTypeNames.String).Set("matte")
    base.SetMetadata("documentation", "a class prim")
    child = stage.DefinePrim("/Root/Geo/Prop", "Xform")
    child.GetInherits().AddInherit("/_BaseLook")
    over = stage.OverridePrim("/Overlay")
    over.CreateAttribute("user:note", Sdf.ValueTypeNames.Token).Set("pending")
    over.SetMetadata("kind", "component")


def inactive_prim(stage, folder):
    """A deactivated prim with metadata and an attribute, between two active siblings."""
    stage.DefinePrim("/Root/Geo/Before", "Xform")
    off = stage.DefinePrim("/Root/Geo/Off", "Xform")
    off.CreateAttribute("user:why", Sdf.ValueTypeNames.String).Set("disabled in layout")
    stage.DefinePrim("/Root/Geo/Off/Child", "Xform")
    off.SetMetadata("kind", "subcomponent")
    off.SetActive(False)
    stage.DefinePrim("/Root/Geo/After", "Xform")


def _write(path, data: bytes):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(data)


def material_binding(stage, folder):
    """A material with a texture at a relative asset path, bound with bindMaterialAs metadata,
    and a GeomSubset with its own (weaker) binding."""
    _write(os.path.join(folder, "tex", "checker.png"), PNG)
    material = UsdShade.Material.Define(stage, "/Root/Looks/Mat")
    tex = UsdShade.Shader.Define(stage, "/Root/Looks/Mat/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./tex/checker.png"))
    surface = UsdShade.Shader.Define(stage, "/Root/Looks/Mat/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.ConnectableAPI(), "rgb")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    other = UsdShade.Material.Define(stage, "/Root/Looks/Other")
    mesh = stage.GetPrimAtPath(MESH) or UsdGeom.Mesh.Define(stage, MESH).GetPrim()
    UsdShade.MaterialBindingAPI.Apply(mesh).Bind(material, UsdShade.Tokens.strongerThanDescendants)
    subset = UsdGeom.Subset.Define(stage, MESH + "/Front")
    subset.CreateElementTypeAttr("face")
    subset.CreateIndicesAttr(Vt.IntArray([0, 1, 2]))
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(other)


def composition(stage, folder):
    """A sublayer, a reference to a layer in a subfolder with its own relative asset path, and
    a variant set."""
    sub = os.path.join(folder, "layers", "lights.usda")
    os.makedirs(os.path.dirname(sub), exist_ok=True)
    lights = Sdf.Layer.CreateNew(sub)
    light = Sdf.CreatePrimInLayer(lights, "/Root/Light")
    light.specifier = Sdf.SpecifierDef
    light.typeName = "Xform"
    intensity = Sdf.AttributeSpec(light, "user:intensity", Sdf.ValueTypeNames.Float)
    for t in TIMES[:4]:
        lights.SetTimeSample(intensity.path, t, 10.0 * t)
    lights.Save()
    stage.GetRootLayer().subLayerPaths.append("./layers/lights.usda")

    _write(os.path.join(folder, "assets", "prop", "wood.png"), PNG)
    ref_path = os.path.join(folder, "assets", "prop", "prop.usda")
    ref_stage = Usd.Stage.CreateNew(ref_path)
    prop = UsdGeom.Xform.Define(ref_stage, "/Prop")
    prop.GetPrim().CreateAttribute("user:texture", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./wood.png"))
    ref_stage.SetDefaultPrim(prop.GetPrim())
    ref_stage.GetRootLayer().Save()
    referenced = stage.DefinePrim("/Root/Set", "Xform")
    referenced.GetReferences().AddReference("./assets/prop/prop.usda")

    looks = stage.DefinePrim("/Root/Variant", "Xform")
    vset = looks.GetVariantSets().AddVariantSet("size")
    for name, value in (("small", 1.0), ("large", 3.0)):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            looks.CreateAttribute("user:size", Sdf.ValueTypeNames.Double).Set(value)
    vset.SetVariantSelection("large")


def vertex_count_change(stage, folder):
    """A second mesh whose vertex count (and topology) changes half way."""
    big, bc, bi = grid(6, 5, ngon=False)
    small, sc, si = grid(4, 3, ngon=False)
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Geo/Grow")
    for i, t in enumerate(TIMES):
        pts, counts, idx = (big, bc, bi) if i < len(TIMES) // 2 else (small, sc, si)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(pts, t) + np.float32(2)), t)
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts), t)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx), t)


def animated_xform(stage, folder):
    """An Xform with an animated translate op (sliced along with the points)."""
    op = UsdGeom.Xform.Define(stage, "/Root/Rig").AddTranslateOp()
    for t in TIMES:
        op.Set(Gf.Vec3d(0.1 * t, 0, 0), t)


def offset_reference(stage, folder):
    """A reference with a layer offset to a layer with its own animation (times shift)."""
    path = os.path.join(folder, "assets", "spin.usda")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    ref = Usd.Stage.CreateNew(path)
    spin = UsdGeom.Xform.Define(ref, "/Spin")
    op = spin.AddRotateZOp()
    for t in range(4):
        op.Set(30.0 * t, float(t))
    ref.SetDefaultPrim(spin.GetPrim())
    ref.GetRootLayer().Save()
    prim = stage.DefinePrim("/Root/Spinner", "Xform")
    prim.GetReferences().AddReference("./assets/spin.usda", Sdf.LayerOffset(offset=1.0, scale=0.5))


def value_clips(stage, folder):
    """A mesh whose points come from two value-clip layers (a cache split in files)."""
    base, counts, idx = grid(5, 4, ngon=False)
    half = len(TIMES) // 2
    assets = []
    for c, times in enumerate((TIMES[:half], TIMES[half:])):
        clip_path = os.path.join(folder, "clips", f"cache{c}.usdc")
        os.makedirs(os.path.dirname(clip_path), exist_ok=True)
        clip = Usd.Stage.CreateNew(clip_path)
        mesh = UsdGeom.Mesh.Define(clip, "/Cache/Mesh")
        for t in times:
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wave(base, 2 * t) - np.float32(2)), t)
        clip.GetRootLayer().Save()
        assets.append(f"./clips/cache{c}.usdc")
    UsdGeom.Xform.Define(stage, "/Root/Cache")
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Cache/Mesh")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx))
    mesh.CreatePointsAttr()
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/Root/Cache"))
    clips.SetClipAssetPaths(Sdf.AssetPathArray(assets))
    clips.SetClipPrimPath("/Cache")
    clips.SetClipActive([(TIMES[0], 0), (TIMES[half], 1)])
    clips.SetClipTimes([(t, t) for t in TIMES])
    clips.SetClipManifestAssetPath(Sdf.AssetPath(assets[0]))


FEATURES = {
    "stage_metadata": stage_metadata,
    "deforming_mesh": deforming_mesh,
    "value_blocks": value_blocks,
    "class_and_over": class_and_over,
    "inactive_prim": inactive_prim,
    "material_binding": material_binding,
    "composition": composition,
    "vertex_count_change": vertex_count_change,
    "animated_xform": animated_xform,
    "offset_reference": offset_reference,
    "value_clips": value_clips,
}


def make_production_stage(path: str, features=tuple(FEATURES)) -> str:
    """Write a stage at ``path`` with the named features (all by default); returns ``path``."""
    folder = os.path.dirname(os.path.abspath(path))
    stage = Usd.Stage.CreateNew(path)
    for name in features:
        FEATURES[name](stage, folder)
    stage.GetRootLayer().Save()
    return path


def make_production_usdz(folder: str, features=("stage_metadata", "deforming_mesh", "material_binding")) -> str:
    """A usdz package of a production stage with its texture packed inside."""
    inner = make_production_stage(os.path.join(folder, "pkg", "shot.usdc"), features)
    return make_usdz(inner, os.path.join(folder, "shot.usdz"))
