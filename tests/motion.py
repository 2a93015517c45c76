"""Adversarial motion for the never-larger-than-the-baseline property: a walk cycle with large
per-frame motion, teleports and shot cuts, white noise, static meshes, on grid meshes of any size.

Every generator returns (F, V, 3) float32 frames for the mesh of ``grid_mesh(V)``; ``motion``
is the per-frame displacement in units of ``tolerance_rel`` x the first frame's diagonal.
"""
from __future__ import annotations

import numpy as np

from helpers import grid


def grid_mesh(vertices: int):
    """A (side x side) grid of quads with at least ``vertices`` points (3: one triangle)."""
    if vertices <= 3:
        return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64), np.array([3]), np.array([0, 1, 2])
    side = int(np.ceil(np.sqrt(vertices)))
    points, counts, idx = grid(side, side, ngon=False)
    return points.astype(np.float64), counts, idx


def _amplitude(base, motion, tolerance_rel):
    return motion * tolerance_rel * float(np.linalg.norm(np.ptp(base, axis=0)))


def walk_cycle(base, frames, motion, tolerance_rel, seed=0):
    """A gait: the body travels ``motion`` tolerances a frame while limb-like bands swing with a
    per-vertex phase (rough, not rigid: neighbours move apart by several tolerances)."""
    rng = np.random.default_rng(seed)
    amp = _amplitude(base, motion, tolerance_rel)
    phase = rng.uniform(0, 2 * np.pi, len(base)) * 0.3 + 6 * base[:, 0]
    out = []
    for t in range(frames):
        p = base.copy()
        swing = np.sin(0.6 * t + phase)
        p[:, 0] += amp * t
        p[:, 1] += 3 * amp * swing
        p[:, 2] += 2 * amp * np.cos(0.6 * t + phase)
        out.append(p)
    return np.array(out, np.float32)


def teleports(base, frames, motion, tolerance_rel, seed=0):
    """Large motion with jumps of the whole mesh (teleports) and a shot cut to a shuffled pose."""
    rng = np.random.default_rng(seed)
    out = walk_cycle(base, frames, motion, tolerance_rel, seed).astype(np.float64)
    for t in sorted(rng.choice(np.arange(1, max(frames, 2)), size=min(2, frames - 1), replace=False)):
        out[t:] += rng.normal(0, 3, 3)
    if frames > 3:
        cut = frames // 2
        out[cut:] = out[cut:][:, rng.permutation(len(base))]
    return out.astype(np.float32)


def white_noise(base, frames, motion, tolerance_rel, seed=0):
    """Independent random points every frame: nothing to predict."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, (frames,) + base.shape).astype(np.float32)


def static(base, frames, motion, tolerance_rel, seed=0):
    """The same pose every frame."""
    return np.repeat(base[None].astype(np.float32), frames, axis=0)


GENERATORS = {"walk": walk_cycle, "teleports": teleports, "noise": white_noise, "static": static}
