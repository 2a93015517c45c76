"""The speed and memory targets (issue "Fast by default") next to the figures of one bench run.

Each row: the target, the figure this run measured, and whether it is met. Speeds are medians
of the run's timing runs; they vary with the machine, so the row says what it was measured on.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

CLASSIC = ("chicken", "horse", "cow", "dance", "samba")


def time_paper(data_dir: str) -> float | None:
    """Wall-clock seconds of ``animz paper`` (Table 1 and all its figures), in a new process."""
    if not data_dir or not os.path.isdir(os.path.join(data_dir, "chicken-crossing")):
        return None
    with tempfile.TemporaryDirectory(prefix="animz-paper-") as out:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pipeline.cli", "paper", "--data", data_dir, "-o", out],
                       check=True, capture_output=True)
        return time.perf_counter() - t0


REFERENCE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench", "reference",
                         "issue13-default-bytes.json")


def reference_bytes(path: str = REFERENCE) -> dict:
    """{(sequence, tolerance_rel): bytes} of the default effort when the issue was filed, {} if absent."""
    if not os.path.isfile(path):
        return {}
    with open(path) as fh:
        data = json.load(fh)["bytes"]
    return {(seq, float(rel)): int(n) for seq, by_rel in data.items() for rel, n in by_rel.items()}


# The issue's speed targets were set on a machine where its plain encoder (peers.plain_encode)
# ran at 18 M vf/s: the bench times that encoder too, so that each speed target can also be
# read as a ratio to it, whatever machine the run is on
ISSUE_PLAIN_VF_PER_S = 18e6
SPEED_TARGETS = {"default": 5e6, "fast": 30e6}  # the issue's encode speeds, vertex-frames/s


def _relative(rows, peer, names=CLASSIC) -> list:
    """Per sequence: ``peer``'s encode speed over the plain encoder's, at 1e-3."""
    plain = {r["sequence"]: r.get("plain_encode_vf_per_s") for r in _rows(rows, "delta+zstd19 (baseline)", names=names)}
    return [r["encode_vf_per_s"] / plain[r["sequence"]] for r in _rows(rows, peer, names=names)
            if plain.get(r["sequence"]) and r.get("encode_vf_per_s")]


def _rows(rows, peer, tol=1e-3, names=CLASSIC):
    return [r for r in rows if r["peer"] == peer and r["tolerance_rel"] == tol and r["sequence"] in names]


def target_table(report: dict, reference: dict | None = None) -> list:
    """(target, figure, met) rows from a bench report; ``reference``: ``reference_bytes()``'s."""
    rows, large, out = report["rows"], report.get("large") or {}, []

    def add(target, value, met, fmt):
        if value is not None:
            out.append((target, fmt.format(value), "met" if met(value) else "not met"))
    default = _rows(rows, "animz")
    fast = _rows(rows, "animz --effort fast")
    if default:
        add("default effort encode >= 5 M vertex-frames/s (classic, 1e-3, slowest)",
            min(r["encode_vf_per_s"] for r in default) / 1e6, lambda v: v >= SPEED_TARGETS["default"] / 1e6,
            "{:.2f} M/s")
    for peer, effort in (("animz", "default"), ("animz --effort fast", "fast")):
        target = SPEED_TARGETS[effort]
        ratios, want = _relative(rows, peer), target / ISSUE_PLAIN_VF_PER_S
        if ratios:
            add(f"{effort} effort encode / the plain encoder in this run >= {want:.2f} (the issue's "
                f"{target / 1e6:g} M/s over its 18 M/s; classic, 1e-3, slowest)", min(ratios),
                lambda v, want=want: v >= want, "{:.3f}")
    then = reference or {}
    sizes = [r["bytes"] / then[(r["sequence"], r["tolerance_rel"])] for r in rows
             if r["peer"] == "animz" and (r["sequence"], r["tolerance_rel"]) in then]
    if sizes:
        add(f"default effort files <= 1.03 x the default's when the issue was filed (largest of {len(sizes)})",
            max(sizes), lambda v: v <= 1.03, "{:.3f}x")
    if large.get("frames_100"):
        big = large["frames_100"]
        add("default effort encode >= 5 M vf/s (100k-vertex crowd)", big["encode_vf_per_s"] / 1e6,
            lambda v: v >= SPEED_TARGETS["default"] / 1e6, "{:.2f} M/s")
        add("fast effort encode >= 30 M vf/s (100k-vertex crowd)", big["fast_encode_vf_per_s"] / 1e6,
            lambda v: v >= SPEED_TARGETS["fast"] / 1e6, "{:.1f} M/s")
        if big.get("plain_encode_vf_per_s"):
            for key, effort in (("encode_vf_per_s", "default"), ("fast_encode_vf_per_s", "fast")):
                want = SPEED_TARGETS[effort] / ISSUE_PLAIN_VF_PER_S
                add(f"{effort} effort encode / the plain encoder in this run >= {want:.2f} (100k-vertex crowd)",
                    big[key] / big["plain_encode_vf_per_s"], lambda v, want=want: v >= want, "{:.3f}")
        interval_mb = big["vertices"] * 50 * 12 / 2**20   # the crowd is coded in 50-frame intervals
        add(f"encoder peak RSS <= 3 x one interval ({interval_mb:.0f} MB) + 200 MB",
            big["peak_rss_encode_mb"], lambda v: v <= 3 * interval_mb + 200, "{:.0f} MB")
        add("decode >= 100 M vf/s through Reader.frames() (100k-vertex crowd)", big["decode_vf_per_s"] / 1e6,
            lambda v: v >= 100, "{:.0f} M/s")
    if fast:
        add("fast effort encode >= 30 M vf/s (classic, 1e-3, slowest)",
            min(r["encode_vf_per_s"] for r in fast) / 1e6, lambda v: v >= SPEED_TARGETS["fast"] / 1e6, "{:.1f} M/s")
    if default:
        add("decode >= 50 M vf/s on 3k-10k-vertex meshes (classic, 1e-3, slowest)",
            min(r["decode_vf_per_s"] for r in default) / 1e6, lambda v: v >= 50, "{:.0f} M/s")
        add("decode >= 100 M vf/s on ordinary files (classic, 1e-3, median)", statistics.median(r["decode_vf_per_s"] for r in default) / 1e6,
            lambda v: v >= 100, "{:.0f} M/s")
    if large.get("frames_500"):
        add("cold random access, costliest frame <= 1/20 of a full decode",
            large["frames_500"]["random_access_cold_worst_over_full_decode"], lambda v: v <= 0.05, "{:.3f}")
    if large.get("batch_speedup_2_over_1"):
        add("batch, 2 workers vs 1 >= 1.8x", large["batch_speedup_2_over_1"], lambda v: v >= 1.8, "{:.2f}x")
    if report.get("paper_seconds") is not None:
        add("make paper < 2 minutes (Table 1 and every figure)", report["paper_seconds"], lambda v: v < 120,
            "{:.1f} s")
    return out


def markdown(report: dict) -> str:
    table = target_table(report, reference_bytes())
    if not table:
        return ""
    return "\n".join(["| target | this run | |", "|---|---:|---|"] + [f"| {t} | {v} | {m} |" for t, v, m in table])
