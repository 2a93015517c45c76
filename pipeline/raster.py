"""A small software rasteriser in numpy: z-buffered triangles, Lambert shading, PNG out.

Vectorised per batch of triangles: every pixel centre inside a triangle's bounding box is a
candidate, tested with barycentric coordinates; the nearest candidate per pixel wins
(np.maximum.at on 1/depth, ties to the lowest triangle index), so the picture is the same
bytes on every machine and run. No GPU, no OpenGL, no threads.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

_BATCH = 1 << 20  # candidate pixels per batch: about 150 MB of temporary arrays at most
_LIGHT = np.array([-0.35, 0.55, 1.0]) / np.linalg.norm([-0.35, 0.55, 1.0])  # camera space


def look_at(points: np.ndarray, view, up=(0.0, 1.0, 0.0)):
    """Camera-space coordinates (right, up, depth) of ``points`` seen from direction ``view``
    at 1.9 bounding-box diagonals from the centre of the bounds."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) or 1.0
    back = np.asarray(view, float) / np.linalg.norm(view)
    eye = center + 1.9 * radius * back
    forward = -back
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking along ``up``: any other up will do
        right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    upward = np.cross(right, forward)
    rel = points - eye
    return np.stack([rel @ right, rel @ upward, rel @ forward], axis=1)


def project(cam: np.ndarray, width: int, height: int, margin: float = 0.05) -> np.ndarray:
    """Perspective projection to pixel coordinates (x right, y down), framing the bounds."""
    sx, sy = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    span = max((sx.max() - sx.min()) / width, (sy.max() - sy.min()) / height, 1e-300)
    scale = (1 - 2 * margin) / span
    x = (sx - (sx.max() + sx.min()) / 2) * scale + width / 2
    y = height / 2 - (sy - (sy.max() + sy.min()) / 2) * scale
    return np.stack([x, y], axis=1)


def _candidates(xy: np.ndarray, tris: np.ndarray, width: int, height: int):
    """Bounding box in pixels of every triangle, clipped to the image (empty boxes allowed)."""
    txy = xy[tris]  # (T, 3, 2)
    x0 = np.clip(np.ceil(txy[..., 0].min(1) - 0.5), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(txy[..., 0].max(1) - 0.5) + 1, 0, width).astype(np.int64)
    y0 = np.clip(np.ceil(txy[..., 1].min(1) - 0.5), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(txy[..., 1].max(1) - 0.5) + 1, 0, height).astype(np.int64)
    w, h = np.maximum(x1 - x0, 0), np.maximum(y1 - y0, 0)
    return x0, y0, w, h


def rasterize(xy: np.ndarray, depth: np.ndarray, tris: np.ndarray, width: int, height: int):
    """Per pixel: the nearest triangle (-1 for none) and its barycentric weights (H*W, 3)."""
    inv_z = 1.0 / depth
    owner = np.full(width * height, -1, np.int64)
    best = np.full(width * height, -np.inf)
    bary = np.zeros((width * height, 3))
    x0, y0, w, h = _candidates(xy, tris, width, height)
    txy, tz = xy[tris], inv_z[tris]  # per triangle corner, gathered once
    area = w * h
    ends = np.cumsum(area)
    first = 0
    while first < len(tris):
        last = int(np.searchsorted(ends, (ends[first - 1] if first else 0) + _BATCH, side="right"))
        last = max(last, first + 1)
        _paint(txy, tz, x0, y0, w, area, first, last, width, owner, best, bary)
        first = last
    return owner, bary


def _paint(txy, tz, x0, y0, w, area, first, last, width, owner, best, bary):
    counts = area[first:last]
    tri = np.repeat(np.arange(first, last), counts)
    if tri.size == 0:
        return
    local = np.arange(tri.size) - np.repeat(np.cumsum(counts) - counts, counts)
    px = x0[tri] + local % w[tri]
    py = y0[tri] + local // w[tri]
    corners = txy[tri]
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    cx, cy = px + 0.5, py + 0.5
    signed = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        wa = ((b[:, 0] - cx) * (c[:, 1] - cy) - (b[:, 1] - cy) * (c[:, 0] - cx)) / signed
        wb = ((c[:, 0] - cx) * (a[:, 1] - cy) - (c[:, 1] - cy) * (a[:, 0] - cx)) / signed
        wc = 1.0 - wa - wb
    inside = (signed != 0) & (wa >= 0) & (wb >= 0) & (wc >= 0)
    tri, wa, wb, wc = tri[inside], wa[inside], wb[inside], wc[inside]
    pix = (py * width + px)[inside]
    zc = tz[tri]
    z = wa * zc[:, 0] + wb * zc[:, 1] + wc * zc[:, 2]
    np.maximum.at(best, pix, z)
    won = z >= best[pix]
    # Candidates are in triangle order: the first winner of a pixel is its lowest triangle.
    pix_won, keep = np.unique(pix[won], return_index=True)
    sel = np.flatnonzero(won)[keep]
    owner[pix_won] = tri[sel]
    bary[pix_won] = np.stack([wa[sel], wb[sel], wc[sel]], axis=1)


def face_shade(cam: np.ndarray, tris: np.ndarray, ambient: float = 0.3) -> np.ndarray:
    """Two-sided Lambert factor per triangle from its face normal (winding may be mixed)."""
    a, b, c = cam[tris[:, 0]], cam[tris[:, 1]], cam[tris[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    lam = np.abs(n @ _LIGHT) / np.where(norm > 0, norm, 1.0)
    return ambient + (1 - ambient) * lam


def draw(points, triangles, colors, size=(800, 600), view=(0.0, 0.3, 1.0), colors_of: str = "vertex",
         supersample: int = 2, background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """(H, W, 3) uint8 picture of the mesh. ``colors_of``: "vertex" (interpolated, for heat
    maps), "nearest-vertex" (crisp boundaries, for labels) or "face"."""
    points = np.asarray(points, np.float64)
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    colors = np.asarray(colors, np.float64)
    width, height = int(size[0]) * supersample, int(size[1]) * supersample
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():  # lossless caches may hold NaN or infinite points: leave their faces out
        keep = finite[tris].all(axis=1)
        tris, colors = tris[keep], (colors[keep] if colors_of == "face" else colors)
        points = np.where(finite[:, None], points, points[finite].mean(axis=0) if finite.any() else 0.0)
    cam = look_at(points, view)
    xy = project(cam, width, height)
    owner, bary = rasterize(xy, cam[:, 2], tris, width, height)
    hit = owner >= 0
    t = owner[hit]
    if colors_of == "face":
        rgb = colors[t]
    elif colors_of == "nearest-vertex":
        rgb = colors[tris[t, np.argmax(bary[hit], axis=1)]]
    elif colors_of == "vertex":
        rgb = np.einsum("pk,pkc->pc", bary[hit], colors[tris[t]])
    else:
        raise ValueError(f"unknown colors_of {colors_of!r}")
    image = np.empty((width * height, 3))
    image[:] = background
    image[hit] = np.clip(rgb * face_shade(cam, tris)[t, None], 0, 1)
    image = image.reshape(int(size[1]), supersample, int(size[0]), supersample, 3).mean(axis=(1, 3))
    return np.round(image * 255).astype(np.uint8)


def png_bytes(image: np.ndarray) -> bytes:
    """An 8-bit RGB PNG (no metadata: the same picture gives the same bytes)."""
    height, width, _ = image.shape
    rows = np.concatenate([np.zeros((height, 1), np.uint8), image.reshape(height, width * 3)], axis=1)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) +
            chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)) + chunk(b"IEND", b""))
