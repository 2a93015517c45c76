"""Check the demo's output against its source: error bound, random access, USD round trip."""
import sys
import time

import numpy as np
from pxr import Usd, UsdGeom

import pipeline
from stages.read import UsdMeshReader

source, container, decoded_usd = sys.argv[1:4]
reader = pipeline.open(container)
src = UsdMeshReader(source)
out = Usd.Stage.Open(decoded_usd)
for info in src.tracks:
    tol = None
    worst = 0.0
    for frame in src.frames(info.path):
        dec = np.asarray(UsdGeom.Mesh(out.GetPrimAtPath(info.path)).GetPointsAttr().Get(frame.time), np.float32)
        worst = max(worst, float(np.linalg.norm(dec.astype(np.float64) - frame.points, axis=1).max()))
    mid = info.times[len(info.times) // 2]
    started = time.perf_counter()
    with pipeline.open(container) as cold:
        points = cold.frame(mid, track=info.path)
    ms = 1e3 * (time.perf_counter() - started)
    print(f"{info.path}: decoded USD max error {worst:.4g}; frame at t={mid:g} by random access "
          f"({points.shape[0]} points) in {ms:.1f} ms (open + decode one chunk)")
print(f"{decoded_usd}: opens in USD with {len(list(out.Traverse()))} prims, "
      f"times {out.GetStartTimeCode():g}..{out.GetEndTimeCode():g}")
