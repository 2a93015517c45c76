"""Importers: OBJ sequences (folder, tar.xz, natural order) and glTF baking."""
import os
import tarfile

import numpy as np
import pytest

from conftest import SHARED
from pipeline.importers import import_any
from pipeline.importers.obj import natural_key
from stages.errors import InputError
from stages.read import UsdMeshReader


def obj_text(points, faces):
    return "".join(f"v {x} {y} {z}\n" for x, y, z in points) + "".join(
        "f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces)


def write_frames(folder, n=12):
    base = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    faces = [[0, 1, 2, 3], [1, 4, 2]]
    for t in range(n):
        (folder / f"frame{t}.obj").write_text(obj_text(base + [0, 0, 0.1 * t], faces))
    return base, faces


def test_natural_sort():
    assert sorted(["f10.obj", "f2.obj", "f1.obj"], key=natural_key) == ["f1.obj", "f2.obj", "f10.obj"]


def test_obj_folder_and_tar_xz_agree(tmp_path):
    src = tmp_path / "seq"
    src.mkdir()
    write_frames(src)
    tar_path = tmp_path / "seq.tar.xz"
    with tarfile.open(tar_path, "w:xz") as tar:
        for name in sorted(os.listdir(src), reverse=True):  # archive order must not matter
            tar.add(src / name, arcname=f"seq/{name}")
    for source in (str(src), str(tar_path)):
        out = str(tmp_path / "o.usdc")
        report = import_any(source, out)
        assert report == {"tracks": 1, "vertices": 5, "faces": 2, "frames": 12}
        reader = UsdMeshReader(out)
        frames = list(reader.frames(reader.tracks[0].path))
        assert [f.time for f in frames] == [float(t) for t in range(12)]
        z = [float(f.points[0, 2]) for f in frames]
        assert z == pytest.approx([0.1 * t for t in range(12)])  # natural, not lexicographic, order
        assert frames[0].topology.face_counts.tolist() == [4, 3]


def test_obj_sequence_with_changing_faces_is_refused(tmp_path):
    write_frames(tmp_path, 3)
    (tmp_path / "frame2.obj").write_text(obj_text(np.zeros((5, 3)), [[0, 1, 2]]))
    with pytest.raises(InputError, match="differ"):
        import_any(str(tmp_path), str(tmp_path / "o.usdc"))


def test_bad_gltf_is_refused(tmp_path):
    p = tmp_path / "x.glb"
    p.write_bytes(b"glTF" + b"\0" * 20)
    with pytest.raises(InputError):
        import_any(str(p), str(tmp_path / "o.usdc"))
    assert not (tmp_path / "o.usdc").exists()

def write_morph_triangle(path, indices=(0, 1, 2), mesh=0, sampler=0):
    """A .gltf of one triangle whose one morph target is animated over a second."""
    import base64
    import json
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    blob = b"".join([positions.tobytes(), np.ones((3, 3), np.float32).tobytes(),
                     np.array(indices, np.uint16).tobytes().ljust(8, b"\0"), np.array([0, 1], np.float32).tobytes(),
                     np.array([0, 1], np.float32).tobytes()])
    views = [{"buffer": 0, "byteOffset": o, "byteLength": n} for o, n in ((0, 36), (36, 36), (72, 2 * len(indices)), (80, 8), (88, 8))]
    acc = [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
           {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"},
           {"bufferView": 2, "componentType": 5123, "count": len(indices), "type": "SCALAR"},
           {"bufferView": 3, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0], "max": [1]},
           {"bufferView": 4, "componentType": 5126, "count": 2, "type": "SCALAR"}]
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": mesh}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 2, "targets": [{"POSITION": 1}]}],
                       "weights": [0]}],
           "animations": [{"channels": [{"sampler": sampler, "target": {"node": 0, "path": "weights"}}],
                           "samplers": [{"input": 3, "output": 4}]}],
           "accessors": acc, "bufferViews": views,
           "buffers": [{"byteLength": len(blob),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    path.write_text(json.dumps(doc))
    return str(path)


def test_a_valid_gltf_imports(tmp_path):
    report = import_any(write_morph_triangle(tmp_path / "ok.gltf"), str(tmp_path / "o.usdc"), fps=4)
    assert report == {"tracks": 1, "vertices": 3, "faces": 1, "frames": 5}
    frames = list(UsdMeshReader(str(tmp_path / "o.usdc")).frames("/Scene/mesh0_0"))
    assert np.allclose(frames[-1].points, [[1, 1, 1], [2, 1, 1], [1, 2, 1]])  # the target at weight 1


@pytest.mark.parametrize("broken,needle", [
    ({"mesh": 3}, "not a valid glTF file"),        # a node's mesh that does not exist (was an IndexError)
    ({"sampler": 2}, "not a valid glTF file"),     # a channel's sampler that does not exist
    ({"indices": (0, 1, 7)}, "face index out of range for 3 vertices"),   # was written, a broken mesh
    ({"indices": (0, 1)}, "2 triangle indices, not a multiple of 3"),      # was written with no face
])
def test_a_malformed_gltf_is_an_input_error(tmp_path, broken, needle):
    src = write_morph_triangle(tmp_path / "bad.gltf", **broken)
    with pytest.raises(InputError, match=needle):
        import_any(src, str(tmp_path / "o.usdc"))
    assert not (tmp_path / "o.usdc").exists()



GLTF_EXPECTED = [  # file, animation, vertices, triangles, frames (../shared/data/README.md)
    ("gltf-fox/Fox.glb", "Survey", 1728, 576, 103),
    ("gltf-fox/Fox.glb", "Walk", 1728, 576, 22),
    ("gltf-fox/Fox.glb", "Run", 1728, 576, 35),
    ("gltf-sample-models/AnimatedMorphCube.glb", None, 24, 12, 126),
    ("gltf-sample-models/AnimatedMorphSphere.glb", None, 1876, 960, 216),
    ("gltf-sample-models/CesiumMan.glb", None, 3273, 4672, 61),
    ("gltf-sample-models/RiggedFigure.glb", None, 370, 256, 38),
    ("gltf-sample-models/RiggedSimple.glb", None, 96, 188, 62),
    ("threejs-morph-animals/Flamingo.glb", None, 337, 542, 42),
    ("threejs-morph-animals/Horse.glb", None, 796, 984, 46),
    ("threejs-morph-animals/Parrot.glb", None, 497, 626, 37),
    ("threejs-morph-animals/Stork.glb", None, 358, 542, 39),
    ("gltf-sample-models/BrainStem.glb", None, 34159, 61666, 1047),
]


@pytest.mark.slow
@pytest.mark.parametrize("rel,anim,v,t,f", GLTF_EXPECTED)
def test_gltf_datasets_match_the_readme(tmp_path, rel, anim, v, t, f):
    src = os.path.join(SHARED, rel)
    if not os.path.exists(src):
        pytest.skip("../shared/data is absent")
    out = str(tmp_path / "o.usdc")
    report = import_any(src, out, animation=anim)
    assert (report["vertices"], report["faces"], report["frames"]) == (v, t, f)
    reader = UsdMeshReader(out)
    frames = list(reader.frames(reader.tracks[0].path))
    assert len(frames) == f and all(np.isfinite(fr.points).all() for fr in frames)
    assert any(not np.array_equal(frames[0].points, fr.points) for fr in frames)  # really animated


@pytest.mark.slow
@pytest.mark.parametrize("rel,max_edge_change", [("gltf-sample-models/CesiumMan.glb", 0.016),
                                                 ("gltf-fox/Fox.glb", 0.016),
                                                 ("gltf-sample-models/RiggedFigure.glb", 1e-4)])
def test_skinning_keeps_the_shape_of_the_rest_pose(tmp_path, rel, max_edge_change):
    """The README's check of the baking: median relative edge-length change against the rest
    pose stays small, and the bounding box stays within 1.5x of the rest pose's."""
    src = os.path.join(SHARED, rel)
    if not os.path.exists(src):
        pytest.skip("../shared/data is absent")
    from pipeline.importers.gltf import Gltf
    g = Gltf(src)
    rest = np.concatenate([g.accessor(p.attributes.POSITION) for p in g.doc.meshes[0].primitives])
    out = str(tmp_path / "o.usdc")
    import_any(src, out)
    reader = UsdMeshReader(out)
    frames = list(reader.frames(reader.tracks[0].path))
    tri = frames[0].topology.face_indices.reshape(-1, 3)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])

    def lengths(p):
        return np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1)
    l0 = lengths(rest)
    keep = l0 > 0
    diag0 = np.linalg.norm(np.ptp(rest, axis=0))
    for fr in frames:
        change = np.abs(lengths(fr.points)[keep] - l0[keep]) / l0[keep]
        assert np.median(change) <= max_edge_change
        ratio = np.linalg.norm(np.ptp(fr.points, axis=0)) / diag0
        assert 1 / 1.5 <= ratio <= 1.5


@pytest.mark.parametrize("prim", ["bad path", "relative/Mesh", "/1abc", "/", "/A.attr", "/A{v=x}B"])
def test_a_bad_prim_path_is_an_input_error(tmp_path, prim):
    """--prim that is no absolute prim path was a multi-line internal error from USD."""
    write_frames(tmp_path, 2)
    with pytest.raises(InputError, match="not an absolute prim path"):
        import_any(str(tmp_path), str(tmp_path / "o.usdc"), prim=prim)
    assert not (tmp_path / "o.usdc").exists()
    assert import_any(str(tmp_path), str(tmp_path / "o.usdc"), prim="/A/B_2")["frames"] == 2


@pytest.mark.parametrize("fps", [0, -24, float("nan"), 1e308])
def test_an_fps_out_of_range_says_what_range(tmp_path, fps):
    """--fps 1e308 was refused as 'must be positive'."""
    write_frames(tmp_path, 2)
    with pytest.raises(InputError, match="positive and below 1e6"):
        import_any(str(tmp_path), str(tmp_path / "o.usdc"), fps=fps)


@pytest.mark.parametrize("face", ["f 1 2", "f 1"])
def test_an_obj_face_of_fewer_than_three_vertices_is_refused(tmp_path, face):
    """'f 1 2' was imported as a face of two vertices (an invalid USD mesh, exit 0)."""
    (tmp_path / "f1.obj").write_text(f"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n{face}\n")
    with pytest.raises(InputError, match="a face with . vertices"):
        import_any(str(tmp_path), str(tmp_path / "o.usdc"))
    assert not (tmp_path / "o.usdc").exists()
