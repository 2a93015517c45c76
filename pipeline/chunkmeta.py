"""Compact chunk metadata (format 1.1): what a chunk leaves out, readers fill back in.

A chunk marked ``"compact": 1`` may give its times as ``time_range`` [t0, step] (the times
being ``t0 + k * step`` in float64, exactly) and may omit any of the stage configs below when
it equals the default given here. Readers expand every compact chunk to the full form before
anything else sees it, so the rest of the reader, and every chunk of format 1.0, are unchanged.
At coarse bounds and for small tracks this metadata is a large part of a chunk.
"""
from __future__ import annotations

import json

DEFAULTS = {
    "intra": {"id": "animz.intra.tree-delta"},
    "temporal": {"id": "animz.predict.temporal", "order": 1},
    "spatial": {"id": "animz.predict.spatial", "mode": "none"},
    "layout": {"id": "animz.layout.transpose", "vertices": "native", "axes": "fva"},
    "entropy": {"id": "animz.entropy.zstd-planes", "level": 19, "long_distance": False},
    "streams": ["key", "inter"],
}
MAX_COUNT = 4096  # the schema's bound on a chunk's frame count


def compact(meta: dict) -> dict:
    """The compact form of a bounded chunk's full metadata (expand(compact(m)) == m + the mark)."""
    out = {k: v for k, v in meta.items() if DEFAULTS.get(k) != v}
    times = out.pop("times")
    t0, step = times[0], (times[1] - times[0] if len(times) > 1 else 0.0)
    if len(times) > 2 and all(t0 + k * step == t for k, t in enumerate(times)):
        out["time_range"] = [t0, step]
    else:
        out["times"] = list(times)
    out["compact"] = 1
    return out


def expand(meta: dict) -> dict:
    """Full metadata of a chunk of either format; anything malformed is left for the schema."""
    if meta.get("compact") != 1:
        return meta
    out = {**{k: v for k, v in DEFAULTS.items() if k not in meta}, **meta}
    rng, count = meta.get("time_range"), meta.get("count")
    if "times" not in out and isinstance(rng, list) and len(rng) == 2 and isinstance(count, int) \
            and 0 < count <= MAX_COUNT and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in rng):
        t0, step = float(rng[0]), float(rng[1])
        del out["time_range"]
        out["times"] = [t0 + k * step for k in range(count)]
    return out


def stage_bytes(**configs) -> int:
    """Bytes the given stage configs add to compact metadata (0 for a default), so the plan
    search can weigh a choice's metadata against the stream bytes it saves (small chunks)."""
    return sum(len(json.dumps({k: v}, separators=(",", ":"))) for k, v in configs.items() if DEFAULTS.get(k) != v)
