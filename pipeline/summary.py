"""Figures that describe what was stored: vertex counts over time, source size of a composed
stage, and ratios that are ``None`` (not 0 or infinite) when there is nothing to divide by."""
from __future__ import annotations

import os


def add_vertex_run(runs: list, time: float, vertices: int, frames: int = 1, last_time: float | None = None):
    """Extend ``runs`` ([{t0, t1, vertices, frames}]) by ``frames`` frames of ``vertices``."""
    last_time = time if last_time is None else last_time
    if runs and runs[-1]["vertices"] == vertices:
        runs[-1].update(t1=last_time, frames=runs[-1]["frames"] + frames)
    else:
        runs.append({"t0": time, "t1": last_time, "vertices": vertices, "frames": frames})


def vertices_text(runs: list, noun: str = "vertices") -> str:
    """"1600 vertices", or "900-1600 vertices (900 at 1..20, 1600 at 21..40)" when it changes
    (``noun``: what is counted, "values" for an attribute track's runs)."""
    if not runs:
        return f"no {noun}"
    counts = [r["vertices"] for r in runs]
    if min(counts) == max(counts):
        return f"{counts[0]} {noun}"
    parts = ", ".join(f"{r['vertices']} at {r['t0']:g}..{r['t1']:g}" for r in runs[:6])
    more = f", ... ({len(runs)} runs)" if len(runs) > 6 else ""
    return f"{min(counts)}-{max(counts)} {noun} ({parts}{more})"


def ratio(numerator, denominator):
    return numerator / denominator if numerator and denominator else None


def stage_source_bytes(stage, fallback_path: str | None = None) -> int:
    """Bytes of every file the composed stage reads: all its used layers (sublayers,
    references, payloads, value clips; a package counted once) and the root."""
    from pxr import Ar

    files = set()
    for layer in [stage.GetRootLayer(), *stage.GetUsedLayers()]:
        real = layer.realPath or ""
        outer = Ar.SplitPackageRelativePathOuter(real)[0] if real else ""
        if outer and os.path.isfile(outer):
            files.add(os.path.realpath(outer))
    if not files and fallback_path:
        files.add(os.path.realpath(fallback_path))
    return sum(os.path.getsize(f) for f in files)
