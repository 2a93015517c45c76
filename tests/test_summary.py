"""Summaries that are true: vertex counts over time, the composed stage's source bytes,
per-track bytes, and no made-up ratios where there is nothing to divide."""
import json
import os
import subprocess
import sys

from pipeline.encoder import EncodeOptions, EncodeSummary, encode_file
from pipeline.inspect import describe
from pipeline.summary import vertices_text
from production import make_production_stage

CLI = [sys.executable, "-m", "pipeline.cli"]


def test_vertex_counts_over_time_source_bytes_and_track_bytes(tmp_path):
    src = make_production_stage(str(tmp_path / "src" / "shot.usda"))
    dst = str(tmp_path / "s.animz")
    report = encode_file(src, dst, EncodeOptions(tolerance=1e-3)).as_dict()
    layers = [os.path.join(d, f) for d, _, fs in os.walk(tmp_path / "src") for f in fs if f.endswith((".usda", ".usdc"))]
    assert len(layers) == 6  # root, sublayer, two references, two value clips
    assert report["source_bytes"] == sum(os.path.getsize(p) for p in layers) > os.path.getsize(src)
    grow = next(t for t in report["tracks"] if t["path"] == "/Root/Geo/Grow")
    assert [(r["vertices"], r["frames"]) for r in grow["vertex_runs"]] == [(30, 6), (12, 6)]
    assert (grow["vertices_min"], grow["vertices_max"]) == (12, 30)
    assert vertices_text(grow["vertex_runs"]) == "12-30 vertices (30 at 1..2.25, 12 at 2.5..3.75)"
    info = describe(dst)
    by_path = {t["path"]: t for t in info["tracks"]}
    for t in report["tracks"]:
        assert by_path[t["path"]]["bytes"] == t["bytes"] > 0
        assert by_path[t["path"]]["vertex_runs"] == t["vertex_runs"]
    stored = info["layer_bytes"] + sum(t["bytes"] for t in report["tracks"])
    assert stored == report["layer_bytes"] + sum(t["bytes"] for t in report["tracks"])
    # the files beside the stage (textures, its colour config), carried as asset records
    assert sorted(a["name"] for a in info["assets"]) == ["assets/prop/wood.png", "ocio/config.ocio", "tex/checker.png"]
    assert report["asset_bytes"] > sum(a["bytes"] for a in info["assets"])
    assert stored < info["bytes"] - report["asset_bytes"] < stored + 2048  # the rest: header, index, trailer
    r = subprocess.run(CLI + ["info", dst], capture_output=True, text=True)
    assert "12-30 vertices" in r.stdout and "stored USD layer" in r.stdout


def test_no_vertex_frames_gives_no_ratio_rather_than_a_wrong_one():
    report = EncodeSummary(source="a.usd", output="a.animz", source_bytes=1000, output_bytes=500).as_dict()
    assert report["bits_per_vertex_frame"] is None and report["ratio_vs_raw_points"] is None
    assert report["ratio_vs_source"] == 2.0
    json.dumps(report, allow_nan=False)


def test_an_attribute_track_whose_length_changes_says_so(tmp_path):
    """info said "12 samples, 40 values" for particles that have 20 values in half of them."""
    import pipeline
    from production_attrs import write_attrs_stage
    src, dst = str(tmp_path / "a.usdc"), str(tmp_path / "a.animz")
    write_attrs_stage(src, n=9, frames=12)
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    with pipeline.open(dst) as reader:
        lengths = [(t, len(v)) for t, v in reader.attribute_frames("/Root/Spray.widths")]
    assert len({n for _, n in lengths}) > 1
    row = next(a for a in describe(dst)["attributes"] if a["path"] == "/Root/Spray.widths")
    assert sum(r["frames"] for r in row["value_runs"]) == len(lengths)
    assert [n for r in row["value_runs"] for n in [r["vertices"]] * r["frames"]] == [n for _, n in lengths]
    text = subprocess.run(CLI + ["info", dst], capture_output=True, text=True).stdout
    line = next(x for x in text.splitlines() if x.strip().startswith("/Root/Spray.widths"))
    assert vertices_text(row["value_runs"], "values") in line and "values (" in line, line
