"""Files written by one release decode bit-identically with a later one, on the bench corpus.

    python scripts/corpus_compat.py write DIR [DATA_DIR]   # with the old release: files + hashes
    python scripts/corpus_compat.py check DIR              # with the new release: same hashes?

The corpus files are derived from licence-limited sequences, so they stay out of the
repository (the committed golden files are tests/golden); DIR is any scratch folder.
"""
from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from make_golden import frame_hashes  # noqa: E402

OPTIONS = {"1e-3": {"relative_tolerance": 1e-3}, "1e-4": {"relative_tolerance": 1e-4},
           "fast": {"relative_tolerance": 1e-3, "effort": "fast"}, "lossless": {"lossless": True}}


def write(out: str, data: str) -> None:
    from pipeline.bench import CLASSIC
    from pipeline.encoder import EncodeOptions, encode_file
    from pipeline.importers import import_any

    os.makedirs(out, exist_ok=True)
    expected = {}
    for name, rel in CLASSIC.items():
        usd = os.path.join(out, f"{name}.usdc")
        import_any(os.path.join(data, rel), usd)
        for label, kwargs in OPTIONS.items():
            dst = os.path.join(out, f"{name}-{label}.animz")
            encode_file(usd, dst, EncodeOptions(**kwargs))
            expected[os.path.basename(dst)] = frame_hashes(dst)
            print(f"wrote {dst}", flush=True)
        os.unlink(usd)
    with open(os.path.join(out, "expected.json"), "w") as fh:
        json.dump(expected, fh)


def check(out: str) -> int:
    with open(os.path.join(out, "expected.json")) as fh:
        expected = json.load(fh)
    bad = [name for name, hashes in sorted(expected.items()) if frame_hashes(os.path.join(out, name)) != hashes]
    print(f"{len(expected) - len(bad)} of {len(expected)} files decode bit-identically" +
          (f"; different: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    verb, folder = sys.argv[1], sys.argv[2]
    if verb == "write":
        default = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data")
        write(folder, sys.argv[3] if len(sys.argv) > 3 else default)
    else:
        sys.exit(check(folder))
