"""Pictures: the numpy rasteriser (pipeline.raster) and `animz render` (segmentations, heat maps)."""
import io
import subprocess
import sys
import time

import numpy as np
from PIL import Image

from conftest import SAMPLE
from pipeline.raster import draw, png_bytes
from pipeline.render import palette

CLI = [sys.executable, "-m", "pipeline.cli"]


def read_png(path_or_bytes):
    data = path_or_bytes if isinstance(path_or_bytes, bytes) else open(path_or_bytes, "rb").read()
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def chroma(rgb):
    """Colour with the shading divided out (Lambert scales all channels alike)."""
    rgb = np.asarray(rgb, float).reshape(-1, 3)
    return rgb / np.maximum(rgb.max(axis=1, keepdims=True), 1e-9)


def quad(z, x0, x1, y0, y1):
    """Two triangles facing the camera (+z) at depth z."""
    pts = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return pts, np.array([[0, 1, 2], [0, 2, 3]])


def test_nearer_triangle_wins_in_either_order():
    far, far_t = quad(0.0, -1, 1, -1, 1)
    near, near_t = quad(0.5, -0.3, 0.3, -0.3, 0.3)
    red, blue = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    for order in (0, 1):
        parts = [(far, far_t, red), (near, near_t, blue)][::1 if order == 0 else -1]
        pts = np.concatenate([p for p, _, _ in parts])
        tris = np.concatenate([t + 4 * i for i, (_, t, _) in enumerate(parts)])
        cols = np.concatenate([np.tile(c, (4, 1)) for _, _, c in parts])
        img = draw(pts, tris, cols, size=(80, 60), view=(0, 0, 1))
        centre, corner = img[30, 40], img[4, 40]
        assert centre[2] > 100 and centre[0] == 0, (order, centre)  # blue quad in front
        assert corner[0] > 100 and corner[2] == 0, (order, corner)  # red quad behind it
        assert tuple(img[0, 0]) == (255, 255, 255)  # the framing margin is background


def test_non_finite_points_leave_their_faces_out():
    pts, tris = quad(0.0, -1, 1, -1, 1)
    pts = np.concatenate([pts, [[np.nan, 0, 0]]])
    tris = np.concatenate([tris, [[0, 1, 4]]])
    img = draw(pts, tris, np.tile([0.0, 0.0, 1.0], (5, 1)), size=(40, 30), view=(0, 0, 1))
    assert img[15, 20, 2] > 100 and img[15, 20, 0] == 0  # the finite quad is drawn


def test_png_round_trip_and_determinism():
    img = (np.arange(7 * 5 * 3) * 11 % 256).astype(np.uint8).reshape(5, 7, 3)
    assert np.array_equal(read_png(png_bytes(img)), img)
    pts, tris = quad(0.0, -1, 1, -1, 1)
    cols = np.eye(3)[[0, 1, 2, 0]]
    assert png_bytes(draw(pts, tris, cols)) == png_bytes(draw(pts, tris, cols))


def test_twenty_thousand_triangles_in_seconds():
    n = 100
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, n, endpoint=False), indexing="ij")
    pts = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n), indexing="ij")
    a, b = i * n + j, i * n + (j + 1) % n
    tris = np.concatenate([np.stack([a, b, a + n], -1).reshape(-1, 3), np.stack([b, b + n, a + n], -1).reshape(-1, 3)])
    labels = (pts[:, 0] > 0).astype(int) + 2 * (pts[:, 1] > 0)
    start = time.perf_counter()
    img = draw(pts, tris, palette(4)[labels], colors_of="nearest-vertex")
    elapsed = time.perf_counter() - start
    assert len(tris) == 19800 and elapsed < 10, elapsed  # ~0.5 s alone; loose for loaded machines
    covered = np.any(img != 255, axis=2).mean()
    assert 0.2 < covered < 0.9, covered  # a sphere framed in the picture


def test_segmentation_and_heat_map_pictures(tmp_path):
    seg = str(tmp_path / "seg.png")
    r = subprocess.run(CLI + ["render", SAMPLE, "-o", seg, "--segmentation", "spatial", "--parts", "4"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "4 segments" in r.stdout
    img = read_png(seg)
    assert img.shape == (600, 800, 3)
    drawn = img[np.any(img < 250, axis=2)]
    assert len(drawn) > 0.05 * 600 * 800  # not a blank picture
    # Every segment's colour is in the picture, shading aside.
    found = chroma(drawn)
    for colour in chroma(palette(4)):
        assert np.sum(np.abs(found - colour).max(axis=1) < 0.04) > 200, colour
    again = str(tmp_path / "again.png")
    subprocess.run(CLI + ["render", SAMPLE, "-o", again, "--segmentation", "spatial", "--parts", "4"], check=True,
                   capture_output=True)
    assert open(seg, "rb").read() == open(again, "rb").read()
    enc = str(tmp_path / "w.animz")
    subprocess.run(CLI + ["encode", SAMPLE, "-o", enc, "-q", "--relative-tolerance", "1e-2"], check=True)
    heat = str(tmp_path / "heat.png")
    r = subprocess.run(CLI + ["render", SAMPLE, "-o", heat, "--error-from", enc, "--time", "40"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "error heat map" in r.stdout
    assert len(np.unique(read_png(heat).reshape(-1, 3), axis=0)) > 20


def test_render_refuses_what_it_would_draw_wrongly(tmp_path):
    """A time that is not authored drew the first frame ("at t=1", exit 0); --parts below 1 and a
    vertex count that differs between the two frames or from --error-from's were internal errors."""
    from helpers import make_stage
    out = tmp_path / "r.png"

    def render(*args):
        return subprocess.run(CLI + ["render", *map(str, args), "-o", str(out)], capture_output=True, text=True)
    for args, code, needle in [((SAMPLE, "--time", "40.5"), 1, "no frame at time 40.5 (authored times 1..80"),
                               ((SAMPLE, "--time", "40", "--to", "33.3"), 1, "no frame at time 33.3"),
                               ((SAMPLE, "--parts", "-3", "--segmentation", "spatial"), 2, "--parts")]:
        r = render(*args)
        assert r.returncode == code and r.stderr.startswith("animz: error:") and needle in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    small, large = make_stage(str(tmp_path / "s.usdc"), tracks=1, nx=4, ny=3), make_stage(str(tmp_path / "l.usdc"), tracks=1)
    enc = tmp_path / "l.animz"
    subprocess.run(CLI + ["encode", large, "-o", str(enc), "-q", "--tolerance", "1e-3"], check=True)
    r = render(small, "--error-from", enc)
    from pxr import Usd
    stages = [Usd.Stage.Open(p) for p in (small, large)]
    count = [len(s.GetAttributeAtPath("/Root/Mesh0.points").Get(1)) for s in stages]
    assert count[0] != count[1]
    assert r.returncode == 1 and f"has {count[0]} points at 1 but {count[1]} in" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    r = render(SAMPLE, "--time", "40", "--to", "43")
    assert r.returncode == 0 and "at t=40" in r.stdout, r.stderr
