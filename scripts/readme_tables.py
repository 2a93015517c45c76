"""Print the README's benchmark tables from bench/results/results.json (so they are never typed by hand).

    .venv/bin/python scripts/readme_tables.py [bench/results/results.json]
"""
import json
import sys

COLUMNS = ("usdc", "zstd-19 raw", "draco per frame", "meshopt+zstd per frame", "pca+residual",
           "sz3 per axis", "zfp per axis", "delta+zstd19 (baseline)", "animz affine only", "animz --effort fast", "animz",
           "animz --effort best")
PEERS = ("draco per frame", "meshopt+zstd per frame", "pca+residual", "sz3 per axis", "zfp per axis",
         "delta+zstd19 (baseline)")
LOSSLESS = ("zstd-19 raw", "fpzip lossless", "pcodec lossless")
BEST = "animz --effort best"


def bpvf_table(rows, rel):
    seqs = [s for s in dict.fromkeys(r["sequence"] for r in rows) if s != "sample"]
    out = [f"Bits per vertex per frame at a bound of {rel:g} x the sequence's bounding-box diagonal "
           "(usdc and zstd-19: lossless):", "",
           "| sequence | " + " | ".join(COLUMNS) + " | animz / baseline | best / baseline | animz / best peer "
           "| best / best peer | points only: best / best peer |",
           "|---|" + "---:|" * (len(COLUMNS) + 5)]
    for seq in seqs:
        def find(peer):
            return next((r for r in rows if r["sequence"] == seq and r["peer"] == peer
                         and (r["tolerance_rel"] in (rel, None))), None)
        cells = [f"{find(c)['bpvf']:.2f}" if find(c) else "-" for c in COLUMNS]
        ours, top, base = find("animz"), find(BEST), find("delta+zstd19 (baseline)")
        best = min((find(p) for p in PEERS if find(p)), key=lambda r: r["bytes"])
        pts = top.get("points_bytes")
        out.append(f"| {seq} | " + " | ".join(cells) +
                   f" | {ours['bytes'] / base['bytes']:.2f} | {top['bytes'] / base['bytes']:.2f}"
                   f" | {ours['bytes'] / best['bytes']:.2f} | {top['bytes'] / best['bytes']:.2f} | "
                   + (f"{pts / best['bytes']:.2f} |" if pts else "- |"))
    return "\n".join(out)


def speed_table(rows):
    out = ["Throughput at 1e-3, M vertex-frames/s (median of 3, one process):", "",
           "| sequence | default encode | default decode | best encode | fast encode | fast decode "
           "| best / default bytes | fast / default bytes |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for seq in [s for s in dict.fromkeys(r["sequence"] for r in rows) if s != "sample"]:
        d = next(r for r in rows if r["sequence"] == seq and r["peer"] == "animz" and r["tolerance_rel"] == 1e-3)
        f = next(r for r in rows if r["sequence"] == seq and r["peer"] == "animz --effort fast"
                 and r["tolerance_rel"] == 1e-3)
        b = next(r for r in rows if r["sequence"] == seq and r["peer"] == BEST and r["tolerance_rel"] == 1e-3)
        out.append(f"| {seq} | {d['encode_vf_per_s'] / 1e6:.2f} | {d['decode_vf_per_s'] / 1e6:.1f} | "
                   f"{b['encode_vf_per_s'] / 1e6:.2f} | {f['encode_vf_per_s'] / 1e6:.2f} | "
                   f"{f['decode_vf_per_s'] / 1e6:.1f} | {b['bytes'] / d['bytes']:.2f} | {f['bytes'] / d['bytes']:.2f} |")
    return "\n".join(out)


def lossless_line(rows):
    parts = []
    for seq in [s for s in dict.fromkeys(r["sequence"] for r in rows) if s != "sample"]:
        ours = next(r for r in rows if r["sequence"] == seq and r["peer"] == "animz lossless")
        best = next((r for r in rows if r["sequence"] == seq and r["peer"] == "animz lossless --effort best"), None)
        assert best is None or best["bytes"] == ours["bytes"]  # lossless default is best
        ratios = [f"{ours['bytes'] / r['bytes']:.2f}" for peer in LOSSLESS for r in rows
                  if r["sequence"] == seq and r["peer"] == peer]
        parts.append(f"{seq} {' / '.join(ratios)}")
    return ("Lossless (the default effort codes it as best), animz / zstd-19 on the raw float32 / fpzip / pcodec: "
            + ", ".join(parts) + ".")


def main(path="bench/results/results.json"):
    with open(path) as fh:
        report = json.load(fh)
    rows = report["rows"]
    print(bpvf_table(rows, 1e-2), end="\n\n")
    print(bpvf_table(rows, 1e-3), end="\n\n")
    print(bpvf_table(rows, 1e-4), end="\n\n")
    print(lossless_line(rows), end="\n\n")
    print(speed_table(rows))
    if report.get("large"):
        print("\nLarge case:\n" + json.dumps(report["large"], indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])
