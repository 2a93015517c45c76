"""Direction cells on the unit sphere (paper section 2.3): 8-4 octahedral and 6-4 cube subdivision.

Every direction maps to exactly one cell; cells have near-equal area (see ``cell_areas``).
Vectorised over directions: the loop is over subdivision levels, never over vertices.
"""
from __future__ import annotations

import numpy as np


def spherical_coordinates(motion: np.ndarray):
    """Eq. (1): (MV_r, MV_theta, MV_phi) of motion vectors (n, 3); theta = atan2(y, x), phi = acos(z/r)."""
    m = np.asarray(motion, np.float64)
    r = np.linalg.norm(m, axis=-1)
    theta = np.arctan2(m[..., 1], m[..., 0])
    phi = np.arccos(np.clip(np.divide(m[..., 2], r, out=np.zeros_like(r), where=r > 0), -1, 1))
    return r, theta, phi


def _normalise(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _side(p, q, x):
    """Sign of det[p, q, x] per row: which side of the great circle through p and q."""
    return np.einsum("ij,ij->i", np.cross(p, q), x)


def octahedral_cells(directions: np.ndarray, level: int) -> np.ndarray:
    """8-4 subdivision: 3 octant bits, then ``level`` base-4 digits of geodesic triangle splits."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    n = d.shape[0]
    octant = (d[:, 0] < 0) * 4 + (d[:, 1] < 0) * 2 + (d[:, 2] < 0)
    p = np.abs(d)
    a = np.tile([1.0, 0.0, 0.0], (n, 1))
    b = np.tile([0.0, 1.0, 0.0], (n, 1))
    c = np.tile([0.0, 0.0, 1.0], (n, 1))
    cell = octant.astype(np.int64)
    for _ in range(level):
        ab, bc, ca = _normalise(a + b), _normalise(b + c), _normalise(c + a)
        in_a = _side(ab, ca, p) * _side(ab, ca, a) >= 0
        in_b = ~in_a & (_side(ab, bc, p) * _side(ab, bc, b) >= 0)
        in_c = ~in_a & ~in_b & (_side(bc, ca, p) * _side(bc, ca, c) >= 0)
        child = np.where(in_a, 0, np.where(in_b, 1, np.where(in_c, 2, 3)))
        na = np.where(in_a[:, None], a, np.where(in_b[:, None], ab, np.where(in_c[:, None], ca, ab)))
        nb = np.where(in_a[:, None], ab, np.where(in_b[:, None], b, np.where(in_c[:, None], bc, bc)))
        nc = np.where(in_a[:, None], ca, np.where(in_b[:, None], bc, np.where(in_c[:, None], c, ca)))
        a, b, c = na, nb, nc
        cell = cell * 4 + child
    return cell


def cube_cells(directions: np.ndarray, level: int) -> np.ndarray:
    """6-4 subdivision: cube face (major axis and sign), then a 2^L x 2^L equiangular grid in
    quadtree (Morton) order, so each cell splits into 4 at the next level."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    axis = np.argmax(np.abs(d), axis=1)
    rows = np.arange(d.shape[0])
    major = d[rows, axis]
    face = 2 * axis + (major < 0)
    others = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    scale = np.where(np.abs(major) > 0, np.abs(major), 1.0)
    uv = d[rows[:, None], others] / scale[:, None]
    uv = np.arctan(uv) / (np.pi / 4)  # equiangular: near-equal cell areas
    size = 1 << level
    ij = np.clip(np.floor((uv + 1) / 2 * size).astype(np.int64), 0, size - 1)
    morton = np.zeros(d.shape[0], np.int64)
    for bit in range(level):
        morton |= ((ij[:, 0] >> bit) & 1) << (2 * bit + 1)
        morton |= ((ij[:, 1] >> bit) & 1) << (2 * bit)
    return face.astype(np.int64) * (1 << (2 * level)) + morton


def cell_count(scheme: str, level: int) -> int:
    return (8 if scheme == "8-4" else 6) * 4 ** level


def direction_cells(directions: np.ndarray, scheme: str, level: int) -> np.ndarray:
    if scheme == "8-4":
        return octahedral_cells(directions, level)
    if scheme == "6-4":
        return cube_cells(directions, level)
    raise ValueError(f"scheme must be '8-4' or '6-4', got {scheme!r}")


def _triangle_area(a, b, c):
    """Solid angle of spherical triangles (Van Oosterom & Strackee)."""
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = 1 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    return 2 * np.arctan2(num, den)


def cell_areas(scheme: str, level: int) -> np.ndarray:
    """Exact solid angle of every cell (their sum is 4*pi)."""
    if scheme == "8-4":
        tris = []
        for sx in (1, -1):
            for sy in (1, -1):
                for sz in (1, -1):
                    tris.append((np.array([sx, 0, 0.0]), np.array([0, sy, 0.0]), np.array([0, 0, sz * 1.0])))
        for _ in range(level):
            nxt = []
            for a, b, c in tris:
                ab, bc, ca = (_normalise(a + b), _normalise(b + c), _normalise(c + a))
                nxt += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
            tris = nxt
        a, b, c = (np.array(x) for x in zip(*tris))
        return _triangle_area(a, b, c)
    size = 1 << level
    edges = np.tan(np.linspace(-1, 1, size + 1) * np.pi / 4)
    u0, v0 = np.meshgrid(edges[:-1], edges[:-1], indexing="ij")
    u1, v1 = np.meshgrid(edges[1:], edges[1:], indexing="ij")
    corner = lambda u, v: _normalise(np.stack([np.ones(u.size), u.ravel(), v.ravel()], -1))
    p00, p10, p11, p01 = corner(u0, v0), corner(u1, v0), corner(u1, v1), corner(u0, v1)
    per_face = _triangle_area(p00, p10, p11) + _triangle_area(p00, p11, p01)
    return np.tile(per_face, 6)
