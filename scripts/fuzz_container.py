"""Coverage-guided fuzzing of the container reader with atheris, time-boxed.

Usage: python scripts/fuzz_container.py SECONDS
Seeds: a real .animz of the shipped sample. Every input must open and decode to a typed
AnimzError or to exactly the original frames; anything else (another exception, a wrong
frame) is a failure. Prints a running count of cases; libFuzzer's closing "Done N runs" line gives the total. The
first failure stops the run with a non-zero exit and the crashing input saved by libFuzzer.
"""
import os
import sys
import tempfile
import time

import atheris

with atheris.instrument_imports():
    import pipeline  # noqa: F401
    from pipeline.fuzzing import check, reference_frames

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SECONDS = int(sys.argv[1]) if len(sys.argv) > 1 else 60
work = tempfile.mkdtemp(prefix="animz-fuzz-")
seed_path = os.path.join(work, "seed.animz")

from pipeline.encoder import EncodeOptions, encode_file  # noqa: E402

encode_file(os.path.join(ROOT, "samples", "walker.usdc"), seed_path, EncodeOptions(max_interval=16))
REFERENCE = reference_frames(seed_path)
os.makedirs(os.path.join(work, "corpus"))
with open(os.path.join(work, "corpus", "seed"), "wb") as fh:
    fh.write(open(seed_path, "rb").read())
CASE = os.path.join(work, "case.animz")
stats = {"cases": 0, "failures": 0, "start": time.time()}


def one_input(data: bytes):
    stats["cases"] += 1
    if stats["cases"] & (stats["cases"] - 1) == 0:  # powers of two: a running count
        print(f"fuzz: {stats['cases']} cases in {time.time() - stats['start']:.0f} s, "
              f"{stats['failures']} failures", file=sys.stderr, flush=True)
    with open(CASE, "wb") as fh:
        fh.write(data)
    try:
        check(CASE, REFERENCE)
    except Exception as exc:  # anything but a typed error or right frames
        stats["failures"] += 1
        print(f"FAILURE on case {stats['cases']}: {type(exc).__name__}: {exc}", file=sys.stderr)
        raise


atheris.Setup([sys.argv[0], f"-max_total_time={SECONDS}", "-rss_limit_mb=4096", "-max_len=400000",
               os.path.join(work, "corpus")], one_input)
atheris.Fuzz()
