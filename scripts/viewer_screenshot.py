"""Write docs/viewer.png: the shipped sample in `animz view`, as the browser test draws it.

    python scripts/viewer_screenshot.py [-o docs/viewer.png]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from pipeline.viewer_browser import browser_missing, page_at, screenshot, serving  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=os.path.join(ROOT, "docs", "viewer.png"))
    ap.add_argument("--colour", default="error", choices=["plain", "segments", "error"])
    args = ap.parse_args()
    missing = browser_missing()
    if missing:
        sys.exit(f"viewer_screenshot: {missing}")
    sample = os.path.join(ROOT, "samples", "walker.usdc")
    with tempfile.TemporaryDirectory(prefix="animz-shot-") as tmp:
        animz = os.path.join(tmp, "walker.animz")
        subprocess.run([sys.executable, "-m", "pipeline.cli", "encode", sample, "-o", animz, "-q",
                        "--max-interval", "16"], check=True, cwd=ROOT)
        with serving(animz, source=sample) as server, page_at(server.url) as page:
            page.select_option("#colour", args.colour)
            png = screenshot(page)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    with open(args.output, "wb") as fh:
        fh.write(png)
    print(f"{args.output}: {len(png):,} bytes")


if __name__ == "__main__":
    main()
