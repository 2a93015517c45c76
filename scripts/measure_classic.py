"""The spine's figures for the issue note: the five classic sequences at --relative-tolerance
1e-3 and 1e-4 (relative to each track's first-frame bounding box, as the CLI defines it):
size, bits per vertex per frame, ratio against the usdc, max error / tolerance, and encode
and decode throughput (median of RUNS runs, one process).

Usage: python scripts/measure_classic.py [DATA_DIR] [RUNS]
"""
import os
import statistics
import sys
import tempfile
import time

import pipeline
from pipeline.bench import CLASSIC
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.importers import import_any

data = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")
runs = int(sys.argv[2]) if len(sys.argv) > 2 else 3
print("| sequence | rel tol | usdc bytes | animz bytes | bpvf | vs usdc | max err / tol | encode Mvf/s | decode Mvf/s |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
with tempfile.TemporaryDirectory() as work:
    for name, rel in CLASSIC.items():
        usd = os.path.join(work, f"{name}.usdc")
        import_any(os.path.join(data, rel), usd)
        for tol in (1e-3, 1e-4):
            out = os.path.join(work, f"{name}.animz")
            enc, dec = [], []
            for _ in range(runs):
                t = time.perf_counter()
                summary = encode_file(usd, out, EncodeOptions(relative_tolerance=tol))
                enc.append(time.perf_counter() - t)
                t = time.perf_counter()
                with pipeline.open(out) as r:
                    for _ in r.frames():
                        pass
                dec.append(time.perf_counter() - t)
            d = summary.as_dict()
            vf = d["vertex_frames"]
            print(f"| {name} | {tol:g} | {os.path.getsize(usd):,} | {d['output_bytes']:,} | "
                  f"{d['bits_per_vertex_frame']:.3f} | {os.path.getsize(usd) / d['output_bytes']:.1f}x | "
                  f"{d['tracks'][0]['max_error_over_tolerance']:.3f} | {vf / statistics.median(enc) / 1e6:.2f} | "
                  f"{vf / statistics.median(dec) / 1e6:.2f} |", flush=True)
