"""animz render: segmentation pictures and error heat maps with Open3D's headless renderer."""
import os
import subprocess
import sys

import numpy as np

from conftest import SAMPLE

CLI = [sys.executable, "-m", "pipeline.cli"]


def colours(path):
    import open3d as o3d
    img = np.asarray(o3d.io.read_image(path))
    return img.shape, len(np.unique(img.reshape(-1, img.shape[-1]), axis=0))


def test_segmentation_and_heat_map_pictures(tmp_path):
    env = {**os.environ, "EGL_PLATFORM": "surfaceless"}
    seg = str(tmp_path / "seg.png")
    r = subprocess.run(CLI + ["render", SAMPLE, "-o", seg, "--segmentation", "spatial", "--parts", "4"],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "4 segments" in r.stdout
    shape, n = colours(seg)
    assert shape[:2] == (600, 800) and n > 20  # a shaded, coloured mesh, not a blank image
    enc = str(tmp_path / "w.animz")
    subprocess.run(CLI + ["encode", SAMPLE, "-o", enc, "-q", "--relative-tolerance", "1e-2"], check=True)
    heat = str(tmp_path / "heat.png")
    r = subprocess.run(CLI + ["render", SAMPLE, "-o", heat, "--error-from", enc, "--time", "40"],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "error heat map" in r.stdout and colours(heat)[1] > 20
