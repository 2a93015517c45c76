"""`animz view` on the benchmark's sequences: import, encode (--effort fast), open the page in
headless Chromium, seek to the first, a middle and the last frame, and check that every track's
drawn bytes are the reader's (SHA-256) and that the canvas is not blank.

    python scripts/check_viewer_sequences.py [--data ../shared/data] [--work out/check-viewer] [NAME ...]
"""
from __future__ import annotations

import argparse
import hashlib
import io
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import pipeline  # noqa: E402
from pipeline.bench import CLASSIC, GLTF  # noqa: E402
from pipeline.viewer_browser import browser_missing, page_at, serving  # noqa: E402


def animz_cli(*args):
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"check_viewer_sequences: animz {args[0]} failed: {r.stderr.strip()}")


def prepared(name: str, data: str, work: str) -> tuple:
    usd, out = os.path.join(work, f"{name}.usdc"), os.path.join(work, f"{name}.animz")
    if not os.path.exists(usd):
        if name in CLASSIC:
            animz_cli("import", os.path.join(data, CLASSIC[name]), "-o", usd)
        else:
            path, animation = GLTF[name]
            animz_cli("import", os.path.join(data, path), "-o", usd, *(["--animation", animation] if animation else []))
    if not os.path.exists(out):
        animz_cli("encode", usd, "-o", out, "--effort", "fast", "-q")
    return usd, out


def check(usd: str, path: str) -> str:
    from PIL import Image
    with serving(path, source=usd) as server, page_at(server.url) as page, pipeline.open(path) as reader:
        timeline = page.evaluate("animzTimeline()")
        for i in (0, len(timeline) // 2, len(timeline) - 1):
            page.evaluate("(i) => animzSeek(i)", i)
            for track in reader.tracks:
                if timeline[i] in set(reader.times(track).tolist()):
                    expected = hashlib.sha256(reader.frame(timeline[i], track).tobytes()).hexdigest()
                    assert page.evaluate("(p) => animzDigest(p)", track) == expected, (track, timeline[i])
        page.select_option("#colour", "error")
        page.evaluate("(i) => animzSeek(i)", len(timeline) // 3)
        colours = len(Image.open(io.BytesIO(page.screenshot())).convert("RGB").getcolors(1 << 24))
        assert colours > 200 and not page.errors, (colours, page.errors)
        vertices = sum(t["vertices"] for t in server.view.info["tracks"])
        return (f"{len(reader.tracks)} track(s), {vertices} vertices, {len(timeline)} frames, "
                f"up {server.view.info['up_axis']}, {colours} colours: ok")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=[*CLASSIC, *GLTF])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--work", default=os.path.join(ROOT, "out", "check-viewer"))
    args = ap.parse_args()
    missing = browser_missing()
    if missing:
        sys.exit(f"check_viewer_sequences: {missing}")
    os.makedirs(args.work, exist_ok=True)
    for name in args.names:
        usd, path = prepared(name, args.data, args.work)
        print(f"{name}: {check(usd, path)}", flush=True)


if __name__ == "__main__":
    main()
