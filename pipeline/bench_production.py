"""The production-like corpus in `animz bench`: whole-file ratio to usdc per attribute kind,
peak RSS of encoding and decoding at two shot lengths and two mesh sizes next to the raw size
of one interval, and the faithful round trip (differences found by tests/stage_diff.py).

The stages come from the repository's own generators (tests/production.py, production_attrs.py);
an installed package without the tests/ folder skips this part. Every step runs in its own
process started from a small launcher: Linux carries a parent's resident set at fork into the
child's ``ru_maxrss``, so measuring from the large benchmark process would inflate it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.join(ROOT, "tests")
SIZES = (100, 141)          # grid side: 10,000 and 19,881 vertices
LENGTHS = (50, 100)         # frames
INTERVAL = 64               # the default --max-interval
CROWD = (100, 100)          # walkers (928-vertex meshes under animated Xforms), frames

_CHILD = """
import json, resource, sys
what, src, dst, arg = sys.argv[1:5]
out = {}
if what == "write":
    from production_attrs import write_attrs_stage
    n, frames, jitter = json.loads(arg)
    write_attrs_stage(src, n=n, frames=frames, extras=False, jitter=jitter)
elif what == "encode":
    from pipeline.encoder import EncodeOptions, encode_file
    out = encode_file(src, dst, EncodeOptions()).as_dict()
elif what == "crowd":
    import os
    from pipeline.encoder import EncodeOptions, encode_file
    from production_xforms import write_crowd
    copies, frames = json.loads(arg)
    write_crowd(src, copies, frames)
    enc = encode_file(src, dst, EncodeOptions()).as_dict()
    out = {"usdc_bytes": os.path.getsize(src), "animz_bytes": os.path.getsize(dst), "layer_bytes": enc["layer_bytes"],
           "xform_bytes": sum(a["bytes"] for a in enc["attributes"] if a["kind"] == "xform"),
           "xform_raw_bytes": sum(a["raw_bytes"] for a in enc["attributes"] if a["kind"] == "xform")}
elif what == "decode":
    import pipeline
    from pipeline.usdio import write_decoded_stage
    with pipeline.open(src) as r:
        write_decoded_stage(r, dst)
else:  # faithful: encode + decode + spec-by-spec comparison of a production stage
    import os, pipeline
    from pipeline.encoder import EncodeOptions, encode_file
    from pipeline.usdio import write_decoded_stage
    from production import make_production_stage
    from production_attrs import write_attrs_stage
    from stage_diff import Bound, diff_stages
    kinds = {"unit_vector": "angle", "rotation": "rotation", "generic": "component",
             "position": "euclidean", "vector": "euclidean"}
    if arg == "production":
        make_production_stage(src)
    else:
        write_attrs_stage(src, n=17, frames=12)
    packed, back = dst + ".animz", dst + ".usdc"
    encode_file(src, packed, EncodeOptions(tolerance=1e-3))
    with pipeline.open(packed) as r:
        write_decoded_stage(r, back)
        infos = [r.attribute_info(p) for p in r.attributes]
    bounds = {m: Bound(kinds[i.get("measure", i["kind"])], next(iter(i["bound"].values())))
              for i in infos if "lossless" not in i["bound"] for m in i.get("members", [i["path"]])}
    diff = diff_stages(src, back, {"points": 1e-3, **bounds})
    out = {"differences": len(diff), "first": diff[:3], "attribute_tracks": len(infos),
           "source_bytes": os.path.getsize(src), "animz_bytes": os.path.getsize(packed)}
print(json.dumps(out))
"""

# A small launcher runs each step and reports its peak RSS (RUSAGE_CHILDREN): the step is
# forked from the launcher's small process, not from the benchmark's large one.
_LAUNCH = """
import json, resource, subprocess, sys
done = subprocess.run(sys.argv[1:], check=True, capture_output=True, text=True)
out = json.loads(done.stdout.strip().splitlines()[-1])
out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(json.dumps(out))
"""


def _child(*args) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, TESTS])}
    done = subprocess.run([sys.executable, "-c", _LAUNCH, sys.executable, "-c", _CHILD, *args], env=env,
                          check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _cache_case(work: str, n: int, frames: int, jitter: bool = False) -> dict:
    """One deforming mesh with faceVarying normals, velocities, displayColor and extent."""
    src, dst, back = (os.path.join(work, f"cache-{n}-{frames}{'-j' if jitter else ''}.{e}")
                      for e in ("usdc", "animz", "back.usdc"))
    _child("write", src, "", json.dumps([n, frames, jitter]))
    enc = _child("encode", src, dst, "")
    dec = _child("decode", dst, back, "")
    usdc, animz = os.path.getsize(src), os.path.getsize(dst)
    raw = enc["raw_points_bytes"] + enc["raw_attribute_bytes"]
    interval_raw = raw * min(INTERVAL, frames) / frames
    kinds: dict = {}
    for a in enc["attributes"]:
        k = kinds.setdefault(a["kind"], {"bytes": 0, "raw_bytes": 0, "max_error_over_bound": 0.0})
        k["bytes"] += a["bytes"]
        k["raw_bytes"] += a["raw_bytes"]
        bound = next(iter(a["bound"].values()))
        if isinstance(bound, (int, float)) and not isinstance(bound, bool) and bound > 0:
            k["max_error_over_bound"] = max(k["max_error_over_bound"], a["max_error"] / bound)
    points = animz - sum(k["bytes"] for k in kinds.values())
    kinds["points, layer, topology, index"] = {"bytes": points, "raw_bytes": enc["raw_points_bytes"]}
    for k in kinds.values():
        k["ratio_vs_raw"] = k["raw_bytes"] / k["bytes"] if k["bytes"] else None
    for name in (src, dst, back):
        os.unlink(name)
    return {"vertices": n * n, "frames": frames, "jitter": jitter, "usdc_bytes": usdc, "animz_bytes": animz,
            "ratio_vs_usdc": usdc / animz, "by_kind": kinds,
            "max_error_over_tolerance_points": max(t["max_error_over_tolerance"] for t in enc["tracks"]),
            "interval_raw_mb": interval_raw / 2**20,
            "peak_rss_encode_mb": enc["peak_rss_bytes"] / 2**20, "peak_rss_decode_mb": dec["peak_rss_bytes"] / 2**20,
            "rss_target_mb": (3 * interval_raw + 200 * 2**20) / 2**20,
            "encode_seconds": enc["seconds"]}


def _crowd_case(work: str) -> dict:
    """Issue 11's crowd: the xform groups' bytes against the raw samples they replace."""
    src, dst = os.path.join(work, "crowd.usdc"), os.path.join(work, "crowd.animz")
    out = _child("crowd", src, dst, json.dumps(list(CROWD)))
    for name in (src, dst):
        os.unlink(name)
    return {"meshes": CROWD[0], "frames": CROWD[1], **out, "ratio_vs_usdc": out["usdc_bytes"] / out["animz_bytes"]}


def bench_production(work: str, progress=print) -> dict | None:
    if not os.path.isfile(os.path.join(TESTS, "production_attrs.py")):
        return None
    out = {"caches": []}
    for n in SIZES:
        for frames in LENGTHS:
            progress(f"production cache: {n * n} vertices x {frames} frames")
            out["caches"].append(_cache_case(work, n, frames))
    progress("production cache with simulation-like noise")
    out["caches"].append(_cache_case(work, SIZES[-1], LENGTHS[-1], jitter=True))
    progress(f"crowd of {CROWD[0]} meshes under animated Xforms, {CROWD[1]} frames")
    out["crowd"] = _crowd_case(work)
    for what in ("production", "attributes"):
        progress(f"faithful round trip: {what} stage")
        folder = os.path.join(work, f"faithful-{what}")
        os.makedirs(folder, exist_ok=True)
        out[f"faithful_{what}"] = _child("faithful", os.path.join(folder, "shot.usdc"),
                                         os.path.join(folder, "out"), what)
    return out


def markdown(result: dict) -> str:
    lines = ["| mesh | frames | usdc MB | animz MB | ratio | " + " | ".join(
        ("normals", "colours etc.", "velocities", "points+rest")) + " | encode RSS MB | decode RSS MB | "
        "one interval raw MB | RSS target MB |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in result["caches"]:
        k = c["by_kind"]

        def cell(name):
            v = k.get(name)
            return f"{v['bytes'] / 1e6:.2f} MB ({v['ratio_vs_raw']:.0f}x)" if v and v["ratio_vs_raw"] else "-"
        lines.append(f"| {c['vertices']:,}{' noisy' if c['jitter'] else ''} | {c['frames']} | "
                     f"{c['usdc_bytes'] / 1e6:.1f} | {c['animz_bytes'] / 1e6:.2f} | {c['ratio_vs_usdc']:.1f}x | "
                     f"{cell('unit_vector')} | {cell('generic')} | {cell('vector')} | "
                     f"{cell('points, layer, topology, index')} | {c['peak_rss_encode_mb']:.0f} | "
                     f"{c['peak_rss_decode_mb']:.0f} | {c['interval_raw_mb']:.0f} | {c['rss_target_mb']:.0f} |")
    crowd = result.get("crowd")
    if crowd:
        lines += ["", "| stage | usdc MB | animz MB | ratio | stored layer KB | xform groups KB (raw KB) |",
                  "|---|---:|---:|---:|---:|---:|",
                  f"| crowd of {crowd['meshes']} meshes under animated Xforms, {crowd['frames']} frames | "
                  f"{crowd['usdc_bytes'] / 1e6:.2f} | {crowd['animz_bytes'] / 1e6:.2f} | {crowd['ratio_vs_usdc']:.1f}x | "
                  f"{crowd['layer_bytes'] / 1e3:.0f} | {crowd['xform_bytes'] / 1e3:.1f} ({crowd['xform_raw_bytes'] / 1e3:.0f}) |"]
    for what in ("production", "attributes"):
        f = result.get(f"faithful_{what}")
        if f:
            lines.append(f"\nFaithful round trip of the {what} stage: {f['differences']} differences "
                         f"({f['attribute_tracks']} attribute tracks)")
    return "\n".join(lines)
