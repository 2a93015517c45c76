"""Scrub latency and playback rate of `animz view` in headless Chromium, on the benchmark's large
case (the tiled crowd of pipeline/bench.py, 102,080 vertices).

    python scripts/measure_viewer.py [--frames 200] [--max-interval 50] [--work out/measure-viewer]

Scrub: a cold server, the page loaded, then --seeks random frames; each timed in the page from
the request to the frame drawn (gl.finish). Playback: another cold server and page, played at
the stage's rate for --seconds; frames shown per second (late frames are dropped, not waited
for) and, separately, as fast as frames arrive (speed "max", none dropped). Data path: a cold
server, every frame fetched into the page without drawing (what decoding and transfer sustain;
on a machine without a GPU the drawing is SwiftShader's software rasterizer).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pipeline.bench import make_crowd  # noqa: E402
from pipeline.viewer_browser import CHROMIUM_ARGS, LLVMPIPE_ARGS, browser_missing, page_at, serving  # noqa: E402

GL = {"swiftshader": CHROMIUM_ARGS, "llvmpipe": LLVMPIPE_ARGS}


def crowd_archive(work: str, frames: int, max_interval: int) -> str:
    usd, out = os.path.join(work, f"crowd{frames}.usdc"), os.path.join(work, f"crowd{frames}-{max_interval}.animz")
    if not os.path.exists(usd):
        make_crowd(usd, frames)
    if not os.path.exists(out):
        subprocess.run([sys.executable, "-m", "pipeline.cli", "encode", usd, "-o", out,
                        "--max-interval", str(max_interval), "-q"], check=True)
    return out


def scrub(path: str, seeks: int, seed: int, args) -> dict:
    with serving(path) as server, page_at(server.url, args=args) as page:
        n = page.evaluate("animzTimeline().length")
        chunks = [(c["first"], c["first"] + c["count"]) for c in server.view.info["tracks"][0]["chunks"]]
        seen = {server.view.info["tracks"][0]["chunks"][0]["first"]}  # the page drew frame 0 on load
        rng = random.Random(seed)
        timings, fetches, cold = [], [], []
        for i in (rng.randrange(n) for _ in range(seeks)):
            ms, fetch_ms = page.evaluate("async (i) => { const t0 = performance.now(); const r = await animzSeek(i); "
                                         "return [performance.now() - t0, r.fetchMs]; }", i)
            timings.append(ms)
            fetches.append(fetch_ms)
            first = next(a for a, b in chunks if a <= i < b)
            if first not in seen:
                seen.add(first)
                cold.append(ms)
        decoded = len(server.view.cache.decoded)
    return {"seeks": seeks, "median_ms": statistics.median(timings), "worst_ms": max(timings),
            "fetch_median_ms": statistics.median(fetches), "fetch_worst_ms": max(fetches),
            "cold_chunk_seeks": len(cold), "cold_chunk_median_ms": statistics.median(cold) if cold else None,
            "cold_chunk_worst_ms": max(cold) if cold else None, "chunks_decoded": decoded}


def playback(path: str, seconds: float, speed: int, args, draft: bool | None = None) -> dict:
    """Frames shown per second; ``draft`` None: the page's default (half resolution while playing
    on a software rasterizer)."""
    with serving(path) as server, page_at(server.url, args=args) as page:
        fps = page.evaluate("animzInfo.fps")
        page.evaluate("([speed, draft]) => animzPlay(true, speed, draft ?? undefined)", [speed, draft])
        drafted = page.evaluate("document.getElementById('draft').checked")
        time.sleep(seconds)
        page.evaluate("animzPlay(false)")
        log = page.evaluate("animzStats.log")
    span = (log[-1][0] - log[0][0]) / 1000 if len(log) > 1 else 0.0
    return {"speed": "stage rate" if speed else "max", "draft": drafted, "stage_fps": fps, "frames_shown": len(log),
            "seconds": span, "frames_per_second": (len(log) - 1) / span if span else 0.0,
            "frames_dropped": sum(max(b[1] - a[1] - 1, 0) for a, b in zip(log, log[1:]) if b[1] > a[1])}


DATA_PATH = """async () => {
  const track = animzInfo.tracks[0], times = track.times;
  let next = 0, received = 0;
  const worker = async () => {
    while (next < times.length) {
      const r = await fetch(`/api/frame?track=${encodeURIComponent(track.path)}&t=${times[next++]}&play=1`);
      const points = new Float32Array(await r.arrayBuffer());
      if (points.length) received += 1;
    }
  };
  const t0 = performance.now();
  await Promise.all([worker(), worker(), worker(), worker()]);
  return [received, (performance.now() - t0) / 1000];
}"""


def data_path(path: str, args) -> dict:
    """Every frame fetched into the page in order (4 requests in flight, as the page plays),
    nothing drawn: what the server, the archive and the transfer sustain without the rasterizer."""
    with serving(path) as server, page_at(server.url, args=args) as page:
        received, seconds = page.evaluate(DATA_PATH)
    return {"frames": received, "seconds": seconds, "frames_per_second": received / seconds}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--max-interval", type=int, default=50)
    ap.add_argument("--work", default="out/measure-viewer")
    ap.add_argument("--seeks", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--gl", choices=sorted(GL), default="swiftshader",
                    help="WebGL backend: SwiftShader (as the tests) or Mesa llvmpipe (both software)")
    args = ap.parse_args()
    if args.gl == "llvmpipe":
        os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    missing = browser_missing()
    if missing:
        sys.exit(f"measure_viewer: {missing}")
    os.makedirs(args.work, exist_ok=True)
    path = crowd_archive(args.work, args.frames, args.max_interval)
    gl = GL[args.gl]
    report = {"file": path, "gl": args.gl, "scrub": scrub(path, args.seeks, args.seed, gl),
              "playback": playback(path, args.seconds, 1, gl),
              "playback_full_resolution": playback(path, args.seconds, 1, gl, draft=False),
              "playback_max": playback(path, args.seconds, 0, gl), "data_path": data_path(path, gl)}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
