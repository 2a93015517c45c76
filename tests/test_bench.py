"""`animz bench --quick`: the smoke run inside make test; every field present, every bound held."""
import json
import subprocess
import sys

import numpy as np

from pipeline import peers
from helpers import grid, wave

FIELDS = {"sequence", "peer", "tolerance_rel", "tolerance", "bytes", "bpvf", "ratio_vs_usdc", "encode_vf_per_s",
          "decode_vf_per_s", "max_error", "rms_error", "max_error_over_tolerance", "kg_error", "e_dist"}
NO_BOUND = {"paper interpolate (no bound)"}


def test_quick_bench_writes_complete_results(tmp_path):
    out = tmp_path / "results"
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "bench", "--quick", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "results.json").read_text())
    rows = report["rows"]
    peers_seen = {row["peer"] for row in rows}
    assert {"raw float32", "usdc", "zstd-19 raw", "animz", "animz --effort fast", "animz lossless", "delta+zstd19 (baseline)",
            "meshopt+zstd per frame", "pca+residual", "paper interpolate (no bound)",
            "sz3 per axis", "zfp per axis", "fpzip lossless", "pcodec lossless"} <= peers_seen
    for row in rows:
        assert FIELDS <= set(row), FIELDS - set(row)
        if row["tolerance"] and row["peer"] not in NO_BOUND:
            assert row["max_error_over_tolerance"] <= 1.0, row
    lossless = [row for row in rows if row["tolerance"] is None]
    assert all(row["max_error"] == 0 for row in lossless)
    animz_1e3 = next(row for row in rows if row["peer"] == "animz" and row["tolerance_rel"] == 1e-3)
    assert {"cold_open_and_frame_s", "cold_open_and_frame_s_worst", "cold_import_s_middle", "warm_frame_s",
            "full_decode_s"} <= set(animz_1e3)
    assert (out / "results.md").read_text().count("| sample |") == len(rows)
    assert (out / "rd-sample.png").stat().st_size > 5000


def test_bounded_peers_hold_the_bound():
    pts, counts, idx = grid(9, 7, ngon=False)
    frames = np.stack([wave(pts, t) for t in range(20)])
    for fn in (peers.delta_zstd, peers.meshopt_per_frame, peers.pca_residual, peers.sz3_per_axis,
               peers.zfp_per_axis):
        n, back = fn(frames, 1e-3)
        assert n > 0 and np.linalg.norm(back.astype(np.float64) - frames, axis=2).max() <= 1e-3


def test_lossless_peers_are_bit_exact():
    pts, counts, idx = grid(9, 7, ngon=False)
    frames = np.stack([wave(pts, t) for t in range(20)])
    frames[3, 5, 1] = -0.0
    for fn in (peers.zstd_raw, peers.fpzip_lossless, peers.pcodec_lossless):
        n, back = fn(frames)
        assert 0 < n < frames.nbytes and back.shape == frames.shape
        assert back.view(np.uint32).tobytes() == frames.view(np.uint32).tobytes()


def test_target_table_says_met_or_not_from_the_figures():
    from pipeline.bench_targets import reference_bytes, target_table
    rows = [{"peer": "animz", "tolerance_rel": 1e-3, "sequence": s, "encode_vf_per_s": v, "decode_vf_per_s": 2e8}
            for s, v in (("chicken", 6e6), ("horse", 4e6))]
    report = {"rows": rows, "large": {"batch_speedup_2_over_1": 1.9}, "paper_seconds": 130.0}
    for row, n in zip(rows, (1030, 2100)):
        row["bytes"] = n
    table = {t: (v, m) for t, v, m in target_table(report, {("chicken", 1e-3): 1000, ("horse", 1e-3): 2000})}
    assert table["default effort files <= 1.03 x the default's when the issue was filed (largest of 2)"] == \
        ("1.050x", "not met")
    rows[1]["bytes"] = 2050
    assert ("1.030x", "met") in {(v, m) for _, v, m in target_table(report, {("chicken", 1e-3): 1000,
                                                                             ("horse", 1e-3): 2000})}
    assert len(reference_bytes()) == 24  # 8 sequences x 3 bounds, committed with the bench
    assert table["default effort encode >= 5 M vertex-frames/s (classic, 1e-3, slowest)"] == ("4.00 M/s", "not met")
    assert table["batch, 2 workers vs 1 >= 1.8x"] == ("1.90x", "met")
    assert table["make paper < 2 minutes (Table 1 and every figure)"][1] == "not met"
    assert table["decode >= 50 M vf/s on 3k-10k-vertex meshes (classic, 1e-3, slowest)"] == ("200 M/s", "met")
    assert not any("plain encoder" in t for t in table)  # no yardstick timed: no ratio rows


def test_target_table_reads_speed_targets_as_ratios_to_the_plain_encoder():
    """Where the run timed the plain encoder, each speed target is also read as a ratio to it:
    the issue's 5 and 30 M/s over the 18 M/s its plain encoder ran at."""
    from pipeline.bench_targets import target_table
    rows = [{"peer": peer, "tolerance_rel": 1e-3, "sequence": s, "encode_vf_per_s": v, "bytes": 1}
            for peer, s, v in (("animz", "chicken", 3e6), ("animz", "horse", 2e6), ("animz --effort fast", "horse", 20e6))]
    for r in rows:
        r["decode_vf_per_s"] = 1e8
    rows += [{"peer": "delta+zstd19 (baseline)", "tolerance_rel": 1e-3, "sequence": s, "plain_encode_vf_per_s": v}
             for s, v in (("chicken", 9e6), ("horse", 8e6))]
    large = {"frames_100": {"vertices": 10, "encode_vf_per_s": 2e6, "fast_encode_vf_per_s": 9e6, "plain_encode_vf_per_s": 6e6,
                            "peak_rss_encode_mb": 1, "decode_vf_per_s": 1}}
    table = {t: (v, m) for t, v, m in target_table({"rows": rows, "large": large}, {})}
    assert table["default effort encode / the plain encoder in this run >= 0.28 (the issue's 5 M/s over its "
                 "18 M/s; classic, 1e-3, slowest)"] == ("0.250", "not met")  # horse: 2 / 8
    assert table["fast effort encode / the plain encoder in this run >= 1.67 (the issue's 30 M/s over its "
                 "18 M/s; classic, 1e-3, slowest)"] == ("2.500", "met")
    assert table["default effort encode / the plain encoder in this run >= 0.28 (100k-vertex crowd)"] == ("0.333", "met")
    assert table["fast effort encode / the plain encoder in this run >= 1.67 (100k-vertex crowd)"] == ("1.500", "not met")


def test_the_plain_encoder_is_the_baseline_at_level_1():
    """peers.plain_encode stores what the baseline stores (same lattice, same deltas), at zstd 1."""
    from pipeline import peers
    frames = np.cumsum(np.random.default_rng(3).normal(0, 0.01, (6, 50, 3)), axis=0).astype(np.float32)
    n19, _ = peers.delta_zstd(frames, 1e-3)
    assert peers.plain_encode(frames, 1e-3, level=19) == n19
    assert peers.plain_encode(frames, 1e-3) != n19
