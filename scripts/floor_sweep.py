"""The floor property at a larger scale than `make test` runs it: random generated shots
(tests/motion.py: walk, teleports, noise, static; on grids, seams and soups) encoded and held
to the allowance of tests/test_floor.py against the simple baseline's single stream. Prints
one line per shot and FAIL where a file is over; exits 1 if any is.

    .venv/bin/python scripts/floor_sweep.py --seed 1 --count 40 --frames long
    .venv/bin/python scripts/floor_sweep.py --seed 21 --count 80 --frames short

`long` shots (70-300 frames) span several intervals; `short` ones (1-64 frames, 1-3 tracks)
are the property test's own domain, sampled more widely than its fixed examples. The sweeps
of animz 0.8.1 found small and short soups over the allowance (now mended) this way.
"""
from __future__ import annotations

import argparse
import os
import random
import shutil
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

from test_floor import allowed, encode_tracks, make_track  # noqa: E402

FRAMES = {"long": [70, 100, 130, 200, 300], "short": [1, 2, 3, 4, 5, 9, 17, 40, 64]}
VERTICES = {"long": [3, 40, 600, 2500], "short": [3, 40, 100, 250, 600, 2500]}


def shot(rng: random.Random, kind: str) -> dict:
    v = rng.choice(VERTICES[kind])
    return {"motion": rng.choice(["walk", "teleports", "noise", "static"]), "vertices": v,
            "frames": rng.choice(FRAMES[kind]),
            "amount": rng.uniform(0.3, 100) if rng.random() < 0.7 else rng.uniform(0.01, 1.0),
            "tolerance": rng.choice([1e-2, 1e-3, 1e-4]),
            "effort": rng.choice(["default", "fast", "best"] if v <= 600 or kind == "short" else ["default", "fast"]),
            "split": rng.choice(["grid", "seams", "soup"]), "seed": rng.randrange(1 << 16),
            "tracks": rng.choice([1, 1, 2, 3]) if kind == "short" else 1}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--count", type=int, default=40)
    parser.add_argument("--frames", choices=sorted(FRAMES), default="short")
    args = parser.parse_args()
    rng, failed = random.Random(args.seed), 0
    for _ in range(args.count):
        s = shot(rng, args.frames)
        tracks = [make_track(s["motion"], s["vertices"], s["frames"], s["amount"], s["tolerance"], s["seed"] + k,
                             s["split"]) for k in range(s["tracks"])]
        work = tempfile.mkdtemp(prefix="animz-floor-")
        try:
            size, base, structure, chunks = encode_tracks(work, tracks, s["tolerance"], effort=s["effort"])
        finally:
            shutil.rmtree(work, ignore_errors=True)
        limit = allowed(base, structure, chunks)
        failed += size > limit
        print(f"{'ok  ' if size <= limit else 'FAIL'} {s}: {size} bytes, baseline {base} "
              f"({size / max(base, 1):.3f}x), allowed {limit:.0f}, {chunks} chunks", flush=True)
    print(f"{args.count - failed} of {args.count} within the floor")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
