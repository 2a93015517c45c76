"""Issue 11's headline case: a 141 x 141 (19,881-vertex) x 100-frame deforming mesh with
faceVarying normals, velocities, vertex displayColor and extent. Prints usdc bytes, animz
bytes, the ratio, per-attribute bytes and max error / bound, and the peak RSS of encoding and
decoding (each in its own process, ``resource.getrusage``).

    PYTHONPATH=$PWD:$PWD/tests python scripts/measure_attrs.py [--n 141] [--frames 100] [--extras]
        [--scaled-normals] [--bound normals.length=lossless ...]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Every step runs in its own process, and this one never imports USD: Linux carries the
# parent's resident set at fork into the child's ru_maxrss, so a fat parent would inflate it.
_CHILD = """
import json, resource, sys
what, src, dst = sys.argv[1:4]
if what == "write":
    from production_attrs import scale_normals, write_attrs_stage
    n, frames, extras, exported, jitter, scaled = json.loads(dst)
    write_attrs_stage(src, n=n, frames=frames, extras=extras, exported=exported, jitter=jitter)
    if scaled:
        scale_normals(src)
    out = {}
elif what == "encode":
    from pipeline.encoder import EncodeOptions, encode_file
    out = encode_file(src, dst, EncodeOptions(bounds=tuple(json.loads(sys.argv[4])))).as_dict()
else:
    import pipeline
    from pipeline.usdio import write_decoded_stage
    with pipeline.open(src) as r:
        write_decoded_stage(r, dst)
    out = {}
out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(out))
"""


def _child(*args) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.path.join(ROOT, "tests")])}
    done = subprocess.run([sys.executable, "-c", _CHILD, *args], env=env, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=141)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--extras", action="store_true", help="add particles, hair, instancer, primvars")
    ap.add_argument("--exported", action="store_true",
                    help="normals and velocities computed from the float32 points, as an exporter writes them")
    ap.add_argument("--jitter", action="store_true", help="simulation-like noise on points, normals, velocities")
    ap.add_argument("--scaled-normals", action="store_true",
                    help="normals scaled by a smooth per-vertex factor (0.5..1.5), three zero per sample")
    ap.add_argument("--bound", action="append", default=[], help="as animz encode --bound (repeatable)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="animz-measure-") as tmp:
        src, dst, back = (os.path.join(tmp, n) for n in ("cache.usdc", "cache.animz", "back.usdc"))
        _child("write", src, json.dumps([args.n, args.frames, args.extras, args.exported, args.jitter,
                                         args.scaled_normals]))
        enc = _child("encode", src, dst, json.dumps(args.bound))
        dec = _child("decode", dst, back)
        usdc, animz = os.path.getsize(src), os.path.getsize(dst)
        vertices = args.n * args.n
        interval_raw = enc["raw_points_bytes"] + enc["raw_attribute_bytes"]
        interval_raw = interval_raw * min(64, args.frames) / args.frames   # one 64-frame interval
        print(f"mesh {vertices} vertices x {args.frames} frames: usdc {usdc:,} bytes, animz {animz:,} bytes, "
              f"ratio {usdc / animz:.2f}x")
        for t in enc["tracks"]:
            print(f"  {t['path']}.points: max error {t['max_error']:.4g} / tolerance {t['tolerance']:.4g}")
        for a in enc["attributes"]:
            bound = next(iter(a["bound"].items()))
            limit = "" if bound[0] == "lossless" else f" / {bound[0]} {bound[1]:.4g}"
            print(f"  {a['path']} ({a['kind']}): {a['bytes']:,} bytes of {a['raw_bytes']:,} raw, "
                  f"max error {a['max_error']:.4g}{limit}")
        print(f"  everything else (point chunks, layer, topology records, index): "
              f"{animz - sum(a['bytes'] for a in enc['attributes']):,} bytes")
        print(f"encode peak RSS {enc['peak_rss_bytes'] / 2**20:.0f} MB, decode peak RSS "
              f"{dec['peak_rss_bytes'] / 2**20:.0f} MB; raw arrays of one 64-frame interval "
              f"{interval_raw / 2**20:.0f} MB (target encode <= 3x that + 200 MB = "
              f"{(3 * interval_raw + 200 * 2**20) / 2**20:.0f} MB)")


if __name__ == "__main__":
    main()
