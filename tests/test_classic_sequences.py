"""The five classic sequences from ../shared/data: import counts, error bound, lossless, CLI."""
import os
import subprocess
import sys

import numpy as np
import pytest

import pipeline
from conftest import SHARED
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.importers import import_any
from stages.read import UsdMeshReader

pytestmark = pytest.mark.slow

SEQUENCES = {  # name: (archive, vertices, triangles, frames, whole-sequence bbox diagonal), data README
    "chicken": ("chicken-crossing/chickenCrossing.tar.xz", 3030, 5664, 400, 19.0686),
    "horse": ("horse-gallop/horse-gallop.tar.xz", 8431, 16843, 48, 2.7081),
    "cow": ("cow/pcow.tar.xz", 2904, 5804, 204, 6.3015),
    "dance": ("dance/pdance.tar.xz", 7061, 14118, 201, 4.0668),
    "samba": ("samba/samba.tar.xz", 9971, 19938, 175, 2.8738),
}


@pytest.fixture(scope="session")
def imported(tmp_path_factory):
    root = tmp_path_factory.mktemp("classic")
    cache = {}

    def get(name):
        archive = os.path.join(SHARED, SEQUENCES[name][0])
        if not os.path.exists(archive):
            pytest.skip("../shared/data is absent")
        if name not in cache:
            out = str(root / f"{name}.usdc")
            cache[name] = (out, import_any(archive, out))
        return cache[name]
    return get


@pytest.mark.parametrize("name", list(SEQUENCES))
def test_import_matches_the_readme(imported, name):
    _, v, t, f, diag = SEQUENCES[name]
    path, report = imported(name)
    assert (report["vertices"], report["faces"], report["frames"]) == (v, t, f)
    frames = [f.points for f in UsdMeshReader(path).frames("/Animated/Mesh")]
    lo = np.min([p.min(axis=0) for p in frames], axis=0)
    hi = np.max([p.max(axis=0) for p in frames], axis=0)
    assert np.linalg.norm(hi - lo) == pytest.approx(diag, rel=1e-4)


@pytest.mark.parametrize("name", list(SEQUENCES))
@pytest.mark.parametrize("rel", [1e-3, 1e-4])
def test_bound_holds_on_every_vertex_of_every_frame(imported, tmp_path, name, rel):
    path, _ = imported(name)
    dst = str(tmp_path / "o.animz")
    summary = encode_file(path, dst, EncodeOptions(relative_tolerance=rel))
    tol = summary.tracks[0].tolerance
    reader = pipeline.open(dst)
    source = {f.time: f.points for f in UsdMeshReader(path).frames("/Animated/Mesh")}
    assert tol == pytest.approx(rel * np.linalg.norm(np.ptp(source[0.0], axis=0)), rel=1e-6)
    worst = 0.0
    for t, pts in reader.frames():
        worst = max(worst, float(np.linalg.norm(pts.astype(np.float64) - source[t], axis=1).max()))
    assert len(reader.times()) == SEQUENCES[name][3]
    assert 0 < worst <= tol
    assert 8 * summary.output_bytes / summary.vertex_frames < 96 / 4  # far below raw float32


def test_lossless_chicken_is_bit_exact(imported, tmp_path):
    path, _ = imported("chicken")
    dst = str(tmp_path / "l.animz")
    encode_file(path, dst, EncodeOptions(lossless=True))
    reader = pipeline.open(dst)
    for frame in UsdMeshReader(path).frames("/Animated/Mesh"):
        assert reader.frame(frame.time).tobytes() == frame.points.tobytes()


def test_samba_cli_encode_then_frame(imported, tmp_path):
    path, _ = imported("samba")
    dst = str(tmp_path / "samba.animz")
    cli = [sys.executable, "-m", "pipeline.cli"]
    assert subprocess.run(cli + ["encode", path, "-o", dst, "--relative-tolerance", "1e-3", "-q"]).returncode == 0
    source = {f.time: f.points for f in UsdMeshReader(path).frames("/Animated/Mesh")}
    tol = 1e-3 * np.linalg.norm(np.ptp(source[0.0], axis=0))
    for t in (0.0, 31.0, 32.0, 87.0, 174.0):
        npy = str(tmp_path / f"f{t:g}.npy")
        assert subprocess.run(cli + ["frame", dst, f"{t:g}", "-o", npy]).returncode == 0
        err = np.linalg.norm(np.load(npy).astype(np.float64) - source[t], axis=1)
        assert err.max() <= tol * (1 + 1e-4)
