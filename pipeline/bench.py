"""`animz bench`: animz and its peers on the same data in one run: size, error, speed, memory.

Writes bench/results/results.json, results.md and one rate-distortion PNG per sequence.
Timings are medians of several runs in this process (noisy 2-core machines: compare ratios).
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from pipeline.metrics import e_dist, kg_error, vertex_errors

CLASSIC = {
    "chicken": "chicken-crossing/chickenCrossing.tar.xz", "horse": "horse-gallop/horse-gallop.tar.xz",
    "cow": "cow/pcow.tar.xz", "dance": "dance/pdance.tar.xz", "samba": "samba/samba.tar.xz",
}
GLTF = {"cesiumman": ("gltf-sample-models/CesiumMan.glb", None), "fox-run": ("gltf-fox/Fox.glb", "Run"),
        "brainstem": ("gltf-sample-models/BrainStem.glb", None)}
TOLERANCES = (1e-2, 1e-3, 1e-4)
LOSSLESS_PEERS = {"zstd-19 raw": "zstd_raw", "fpzip lossless": "fpzip_lossless", "pcodec lossless": "pcodec_lossless"}


def _median_time(fn, runs):
    times = []
    result = None
    for _ in range(runs):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def load_frames(usd_path):
    from stages.read import UsdMeshReader
    reader = UsdMeshReader(usd_path)
    track = reader.tracks[0].path
    frames = list(reader.frames(track))
    return track, np.stack([f.points for f in frames]), frames[0].topology


def distortion(original, decoded, tolerance, edist_frames=12):
    err = vertex_errors(original, decoded)
    picks = np.unique(np.linspace(0, len(original) - 1, min(edist_frames, len(original))).astype(int))
    return {"max_error": float(err.max()), "rms_error": float(np.sqrt(np.mean(err ** 2))),
            "max_error_over_tolerance": float(err.max() / tolerance) if tolerance else 0.0,
            "kg_error": kg_error(original, decoded),
            "e_dist": float(np.mean([e_dist(original[i], decoded[i]) for i in picks]))}


def animz_run(usd_path, out_path, tolerance, runs, **options):
    from pipeline import open as open_animz
    from pipeline.encoder import EncodeOptions, encode_file
    opts = EncodeOptions(lossless=True, **options) if tolerance is None else EncodeOptions(tolerance=tolerance, **options)
    enc_s, summary = _median_time(lambda: encode_file(usd_path, out_path, opts), runs)

    def decode_all():  # Reader.frames() as playback and export read it, the frames kept
        with open_animz(out_path) as r:
            return [p for _, p in r.frames()]
    dec_s, decoded = _median_time(decode_all, runs)
    return os.path.getsize(out_path), np.stack(decoded), enc_s, dec_s  # stacked for the errors, untimed


def points_bytes(path) -> int:
    """Bytes of an .animz file's chunk records: the coded points alone, without the stored USD
    layer, the topology records, the header and the index (what the point-only peers store)."""
    from pipeline import open as open_animz
    with open_animz(path) as r:
        return sum(e.ref.end - e.ref.offset for track in range(len(r.tracks)) for e in r.chunks(track))


def random_access(path, runs=3):
    """Cold: a new process imports animz, then opens the file and decodes one frame, timed
    apart (the interpreter and numpy import are the same for any file format). Frames: the
    middle one, and the costliest: the last of the longest keyframe interval, and where chunks
    are coded against others (format 1.5) the last of the longest of those too (its own
    interval up to it and the frame it is coded against, in its base), the slower kept."""
    from pipeline import open as open_animz
    from pipeline.chunk import references_others
    with open_animz(path) as r:
        times = r.times()
        chunks = r.chunks()
        longest = max(chunks, key=lambda e: len(e.times))
        against = [e for e in chunks if references_others(e.ref.meta)]
    picks = {"middle": float(times[len(times) // 2]), "worst": float(longest.times[-1])}
    if against:
        picks["worst_referenced"] = float(max(against, key=lambda e: len(e.times)).times[-1])
    code = ("import time; t=time.perf_counter(); import pipeline, pipeline.decoder; u=time.perf_counter(); "
            "r=pipeline.open(%r); r.frame(%r); print(u-t, time.perf_counter()-u)")
    out = {}
    for name, t in picks.items():
        samples = [subprocess.run([sys.executable, "-c", code % (path, t)], capture_output=True, text=True,
                                  check=True).stdout.split() for _ in range(runs)]
        out[f"cold_open_and_frame_s_{name}"] = statistics.median(float(b) for _, b in samples)
        out[f"cold_import_s_{name}"] = statistics.median(float(a) for a, _ in samples)
        out[f"frame_time_{name}"] = t
    out["cold_open_and_frame_s"] = out["cold_open_and_frame_s_middle"]
    if against and out["cold_open_and_frame_s_worst_referenced"] > out["cold_open_and_frame_s_worst"]:
        for key in ("cold_open_and_frame_s", "cold_import_s", "frame_time"):
            out[f"{key}_worst_alone"] = out[f"{key}_worst"]
            out[f"{key}_worst"] = out[f"{key}_worst_referenced"]
    with open_animz(path) as r:
        mid = picks["middle"]
        r.frame(mid)
        r.frame(mid)  # a second visit to a chunk keeps it decoded (playback)
        nxt = float(times[min(len(times) - 1, len(times) // 2 + 1)])
        warm, _ = _median_time(lambda: r.frame(nxt), runs)
    out["warm_frame_s"] = warm
    return out


def plain_speed(frames, tolerance, runs) -> float:
    """Vertex-frames a second of ``peers.plain_encode`` (quantise, delta, zstd 1) on these
    frames, median of ``runs``: what this machine does in the time animz is timed against, so
    that speed targets set on another machine can be read as ratios."""
    from pipeline import peers as P
    seconds, _ = _median_time(lambda: P.plain_encode(frames, tolerance), runs)
    return frames.shape[0] * frames.shape[1] / seconds


def bench_sequence(name, usd_path, tolerance_rel, runs, workdir, peers=True, lossless=True):
    from pipeline import peers as P
    track, frames, topology = load_frames(usd_path)
    f, v, _ = frames.shape
    vf = f * v
    lo, hi = frames.reshape(-1, 3).min(axis=0), frames.reshape(-1, 3).max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    faces = topology.face_indices.reshape(-1, 3) if np.all(topology.face_counts == 3) else None
    rows = []

    def row(peer, tol_rel, nbytes, decoded, tolerance, enc_s=None, dec_s=None, extra=None):
        r = {"sequence": name, "peer": peer, "tolerance_rel": tol_rel, "tolerance": tolerance,
             "bytes": int(nbytes), "bpvf": 8 * nbytes / vf, "ratio_vs_usdc": os.path.getsize(usd_path) / nbytes,
             "encode_vf_per_s": vf / enc_s if enc_s else None, "decode_vf_per_s": vf / dec_s if dec_s else None,
             **distortion(frames, decoded, tolerance)}
        r.update(extra or {})
        rows.append(r)
        return r

    raw_bytes, _ = P.raw_float32(frames)
    row("raw float32", None, raw_bytes, frames, None)
    row("usdc", None, os.path.getsize(usd_path), frames, None)
    if peers and lossless:
        for peer, function in LOSSLESS_PEERS.items():
            n, back = getattr(P, function)(frames)
            row(peer, None, n, back, None)
    out = os.path.join(workdir, f"{name}.animz")
    if lossless:
        n, back, enc_s, dec_s = animz_run(usd_path, out, None, 1)
        row("animz lossless", None, n, back, None, enc_s, dec_s, {"timing_runs": 1})
        n, back, enc_s, dec_s = animz_run(usd_path, out, None, 1, effort="best")
        row("animz lossless --effort best", None, n, back, None, enc_s, dec_s, {"timing_runs": 1})
    for rel in tolerance_rel:
        tol = rel * diag  # the data README's convention: the whole sequence's bounding box
        n, back, enc_s, dec_s = animz_run(usd_path, out, tol, runs if rel == 1e-3 else 1)
        r = row("animz", rel, n, back, tol, enc_s, dec_s, {"timing_runs": runs if rel == 1e-3 else 1,
                                                          "points_bytes": points_bytes(out)})
        if rel == 1e-3:
            r.update(random_access(out))
            r["full_decode_s"] = vf / r["decode_vf_per_s"]
        n, back, enc_s, dec_s = animz_run(usd_path, out, tol, runs if rel == 1e-3 else 1, effort="best")
        row("animz --effort best", rel, n, back, tol, enc_s, dec_s, {"timing_runs": runs if rel == 1e-3 else 1,
                                                                    "points_bytes": points_bytes(out)})
        n, back, enc_s, dec_s = animz_run(usd_path, out, tol, runs if rel == 1e-3 else 1, effort="fast")
        row("animz --effort fast", rel, n, back, tol, enc_s, dec_s, {"timing_runs": runs if rel == 1e-3 else 1})
        if not peers:
            continue
        for peer, fn in (("delta+zstd19 (baseline)", lambda: P.delta_zstd(frames, tol)),
                         ("meshopt+zstd per frame", lambda: P.meshopt_per_frame(frames, tol)),
                         ("pca+residual", lambda: P.pca_residual(frames, tol)),
                         ("sz3 per axis", lambda: P.sz3_per_axis(frames, tol)),
                         ("zfp per axis", lambda: P.zfp_per_axis(frames, tol))):
            n, back = fn()
            r = row(peer, rel, n, back, tol)
            if rel == 1e-3 and peer.endswith("(baseline)"):
                r["plain_encode_vf_per_s"] = plain_speed(frames, tol, runs)
        if faces is not None:
            n, back = P.draco_per_frame(frames, tol, faces)
            row("draco per frame", rel, n, back, tol)
        n, back, enc_s, dec_s = animz_run(usd_path, out, tol, 1, mode="interpolate", max_interval=10)
        row("paper interpolate (no bound)", rel, n, back, tol, enc_s, dec_s)
        if rel == 1e-3:  # the paper's predictor alone, at the comparison point
            n, back, enc_s, dec_s = animz_run(usd_path, out, tol, 1, predictors=("affine",))
            row("animz affine only", rel, n, back, tol, enc_s, dec_s)
    return rows


def plot(rows, name, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for peer in sorted({r["peer"] for r in rows if r["sequence"] == name and r["tolerance_rel"]}):
        pts = sorted((r["bpvf"], r["kg_error"], r["max_error"]) for r in rows
                     if r["sequence"] == name and r["peer"] == peer and r["tolerance_rel"])
        b, kg, mx = zip(*pts)
        axes[0].plot(kg, b, "o-", label=peer)
        axes[1].plot(mx, b, "o-", label=peer)
    for ax, xl in zip(axes, ("KG error (%)", "max vertex error (scene units)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("bits per vertex per frame")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{name}: rate-distortion")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def markdown(rows) -> str:
    lines = ["| sequence | peer | tol (rel) | bpvf | vs usdc | max err / tol | KG % | enc Mvf/s | dec Mvf/s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        tol = f"{r['tolerance_rel']:g}" if r["tolerance_rel"] else ("lossless" if "raw" not in r["peer"] and r["peer"] != "usdc" else "-")
        fmt = lambda x: f"{x / 1e6:.2f}" if x else ""
        lines.append(f"| {r['sequence']} | {r['peer']} | {tol} | {r['bpvf']:.3f} | {r['ratio_vs_usdc']:.1f}x | "
                     f"{r['max_error_over_tolerance']:.3f} | {r['kg_error']:.4f} | {fmt(r['encode_vf_per_s'])} | "
                     f"{fmt(r['decode_vf_per_s'])} |")
    return "\n".join(lines)


def summary_lines(rows) -> list:
    """animz bytes / best peer bytes, per sequence, tolerance and effort (the default and best)."""
    out = []
    for (seq, rel) in sorted({(r["sequence"], r["tolerance_rel"]) for r in rows if r["tolerance_rel"]}):
        group = [r for r in rows if r["sequence"] == seq and r["tolerance_rel"] == rel]
        bounded = [r for r in group if not r["peer"].startswith("animz") and r["peer"] != "paper interpolate (no bound)"]
        base = next((r for r in group if r["peer"].startswith("delta+zstd19")), None)
        for peer in ("animz", "animz --effort best"):
            ours = next((r for r in group if r["peer"] == peer), None)
            if ours and bounded:
                best = min(bounded, key=lambda r: r["bytes"])
                pts = ours.get("points_bytes", ours["bytes"])
                out.append(f"{seq} @ {rel:g}: {peer}/best peer ({best['peer']}) = {ours['bytes'] / best['bytes']:.3f}"
                           + (f", {peer}/baseline = {ours['bytes'] / base['bytes']:.3f}" if base else "")
                           + f"; points only: {peer}/best peer = {pts / best['bytes']:.3f}")
    for seq in sorted({r["sequence"] for r in rows}):
        others = [r for r in rows if r["sequence"] == seq and r["peer"] in LOSSLESS_PEERS]
        for peer in ("animz lossless", "animz lossless --effort best"):
            ours = next((r for r in rows if r["sequence"] == seq and r["peer"] == peer), None)
            if ours and others:
                out.append(f"{seq} lossless: {peer} / " + ", ".join(f"{r['peer']} = {ours['bytes'] / r['bytes']:.3f}"
                                                                     for r in others))
    return out


def make_crowd(path: str, frames: int, copies: int = 110):
    """The large synthetic case: a tiled crowd of the sample's walker, each with its own phase
    (110 copies x 928 vertices = 102,080 vertices), as one mesh with time-sampled points."""
    import importlib.util
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("make_sample", os.path.join(root, "scripts", "make_sample.py"))
    sample = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sample)
    parts = sample.build_walker()
    _, quads = sample.pose_walker(parts, 0)
    v = len(sample.pose_walker(parts, 0)[0])
    offsets = np.stack(np.meshgrid(np.arange(11), np.arange(copies // 11 + 1)), -1).reshape(-1, 2)[:copies] * 1.5
    from pipeline.importers.usdwrite import write_animated_meshes

    def gen():
        for t in range(frames):
            pts = [sample.pose_walker(parts, t + 3.7 * k)[0] + [ox, 0, oz] for k, (ox, oz) in enumerate(offsets)]
            yield float(t), np.concatenate(pts).astype(np.float32)
    faces = np.concatenate([quads + k * v for k in range(copies)])
    write_animated_meshes(path, [{"path": "/Crowd/Mesh", "face_counts": np.full(len(faces), 4, np.int32),
                                  "face_indices": faces.ravel().astype(np.int32), "frames": gen()}], fps=24)
    return v * copies


def peak_rss_mb(argv: list) -> tuple:
    """(peak resident set in MB, standard output) of a command run in its own process."""
    code = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:], check=True, capture_output=True, "
            "text=True); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); print(p.stdout)")
    out = subprocess.run([sys.executable, "-c", code] + argv, capture_output=True, text=True, check=True)
    first, _, rest = out.stdout.partition("\n")
    return int(first.strip()) / 1024.0, rest


def bench_large(work: str, runs: int, progress=print) -> dict:
    """Speed and memory on >= 100,000 vertices; streaming (RSS at 100 vs 500 frames); random
    access on the 500-frame file; batch scaling with 1 and 2 workers on 8 files.

    Keyframe intervals of 50 frames for every encode here, so that 100 frames are already two
    full intervals:
    memory is bounded by the interval, and a partial last interval would make the 100-frame
    peak look smaller than the steady state."""
    from pipeline import open as open_animz
    from pipeline.batch import run_batch
    cli = [sys.executable, "-m", "pipeline.cli"]
    result = {}
    for frames in (100, 500):
        progress(f"large case: {frames} frames")
        usd = os.path.join(work, f"crowd{frames}.usdc")
        vertices = make_crowd(usd, frames)
        out = os.path.join(work, f"crowd{frames}.animz")
        options = ["-q", "--json", "--relative-tolerance", "1e-3", "--max-interval", "50"]
        enc, printed = peak_rss_mb(cli + ["encode", usd, "-o", out, *options])
        first_run_s = json.loads(printed)["seconds"]
        # as `animz decode` reads it: the process claimed, so freed frames are reused (pipeline/heap.py)
        code = ("import pipeline,sys; from pipeline import heap; heap.claim_process(); "
                "r=pipeline.open(sys.argv[1]); [None for _ in r.frames()]")
        dec, _ = peak_rss_mb([sys.executable, "-c", code, out])
        vf = vertices * frames
        row = {"vertices": vertices, "frames": frames, "bytes": os.path.getsize(out),
               "bpvf": 8 * os.path.getsize(out) / vf, "peak_rss_encode_mb": enc, "peak_rss_decode_mb": dec}

        def decode_all(path=out):
            with open_animz(path) as r:
                for _ in r.frames():
                    pass
        decode_all()  # page cache warm for the timings, as for the sequences
        if frames == 100:
            def encode(*extra, target=out):  # in-process time, as the summary reports it (no interpreter start)
                done = subprocess.run(cli + ["encode", usd, "-o", target, *options, *extra], check=True,
                                      capture_output=True, text=True)
                return json.loads(done.stdout)["seconds"]
            enc_s = statistics.median([first_run_s] + [encode() for _ in range(runs - 1)])
            enc2_s = statistics.median(encode("--workers", "2") for _ in range(max(1, runs - 1)))
            fast = os.path.join(work, "crowd100-fast.animz")
            fast_s = statistics.median(encode("--effort", "fast", target=fast) for _ in range(runs))
            fast2_s = statistics.median(encode("--effort", "fast", "--workers", "2", target=fast)
                                        for _ in range(max(1, runs - 1)))
            dec_s, _ = _median_time(decode_all, runs)
            fast_dec_s, _ = _median_time(lambda: decode_all(fast), runs)
            points = load_frames(usd)[1]
            lo, hi = points[0].min(axis=0), points[0].max(axis=0)  # --relative-tolerance's diagonal
            row["plain_encode_vf_per_s"] = plain_speed(points, 1e-3 * float(np.linalg.norm(hi - lo)), runs)
            del points
            row.update(encode_vf_per_s=vf / enc_s, encode_vf_per_s_2_workers=vf / enc2_s, decode_vf_per_s=vf / dec_s,
                       fast_bytes=os.path.getsize(fast), fast_bpvf=8 * os.path.getsize(fast) / vf,
                       fast_encode_vf_per_s=vf / fast_s, fast_encode_vf_per_s_2_workers=vf / fast2_s,
                       fast_decode_vf_per_s=vf / fast_dec_s, timing_runs=runs)
        else:
            dec_s, _ = _median_time(decode_all, runs)
            row.update(random_access(out, runs), full_decode_s=dec_s, decode_vf_per_s=vf / dec_s)
            row["random_access_cold_over_full_decode"] = row["cold_open_and_frame_s"] / dec_s
            row["random_access_cold_worst_over_full_decode"] = row["cold_open_and_frame_s_worst"] / dec_s
        result[f"frames_{frames}"] = row
        os.unlink(usd)
    progress("batch scaling: 8 files, 1 and 2 workers")
    src = os.path.join(work, "batch-src")
    os.makedirs(src, exist_ok=True)
    make_crowd(os.path.join(src, "crowd0.usdc"), 12)
    for k in range(1, 8):
        os.link(os.path.join(src, "crowd0.usdc"), os.path.join(src, f"crowd{k}.usdc"))
    trials = {1: [], 2: []}
    for trial in range(runs):  # alternating, each into a fresh folder: one run's speedup varied 1.56-2.05x here
        for workers in (1, 2):
            t0 = time.perf_counter()
            run_batch(src, os.path.join(work, f"batch-out{workers}-{trial}"), {"relative_tolerance": 1e-3},
                      workers=workers)
            trials[workers].append(time.perf_counter() - t0)
    times = {workers: statistics.median(t) for workers, t in trials.items()}
    result["batch_8_files_seconds"] = times
    result["batch_speedup_2_over_1"] = times[1] / times[2]
    result["batch_timing_runs"] = runs
    result["rss_ratio_500_over_100_encode"] = result["frames_500"]["peak_rss_encode_mb"] / result["frames_100"]["peak_rss_encode_mb"]
    result["rss_ratio_500_over_100_decode"] = result["frames_500"]["peak_rss_decode_mb"] / result["frames_100"]["peak_rss_decode_mb"]
    return result


LONG_TOLERANCES = (1e-3,)


def run(data_dir, out_dir, quick=False, sample=None, runs=3, progress=print, large=True, only=frozenset(),
        long_case=False):
    from pipeline.importers import import_any
    os.makedirs(out_dir, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="animz-bench-") as work:
        sources = []
        if sample and (not only or "sample" in only):
            from pipeline.importers.usdwrite import write_animated_meshes
            track, frames, topology = load_frames(sample)
            single = os.path.join(work, "sample.usdc")  # one track, so every peer sees the same data
            write_animated_meshes(single, [{"path": "/Sample/Body", "face_counts": topology.face_counts,
                                            "face_indices": topology.face_indices,
                                            "frames": ((float(t), p) for t, p in enumerate(frames))}], fps=24)
            sources.append(("sample", single))
        if not quick and data_dir and os.path.isdir(data_dir):
            for name, rel in CLASSIC.items():
                src = os.path.join(data_dir, rel)
                if os.path.exists(src) and (not only or name in only):
                    usd = os.path.join(work, f"{name}.usdc")
                    progress(f"importing {name}")
                    import_any(src, usd)
                    sources.append((name, usd))
            for name, (rel, anim) in GLTF.items():
                src = os.path.join(data_dir, rel)
                wanted = name != "brainstem" or long_case or "brainstem" in only
                if os.path.exists(src) and wanted and (not only or name in only):
                    usd = os.path.join(work, f"{name}.usdc")
                    import_any(src, usd, animation=anim)
                    sources.append((name, usd))
        phases = {}
        for name, usd in sources:
            progress(f"benchmarking {name}")
            t0 = time.perf_counter()
            long_one = name == "brainstem"  # 35 M vertex-frames: one tolerance, one timing run
            rows += bench_sequence(name, usd, LONG_TOLERANCES if long_one else TOLERANCES,
                                   1 if quick or long_one else runs, work, lossless=not long_one)
            phases[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        large_result = bench_large(work, runs, progress) if large and not quick and not only else None
        phases["large"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        from pipeline.bench_production import bench_production, markdown as production_markdown
        production = bench_production(work, progress) if large and not quick and not only else None
        phases["production"] = time.perf_counter() - t0
        from pipeline.bench_targets import markdown as targets_markdown, time_paper
        paper_s = time_paper(data_dir) if large and not quick and not only else None
    report = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                          "platform": platform.platform()}, "quick": quick, "rows": rows, "large": large_result,
              "production": production, "paper_seconds": paper_s,
              "phase_seconds": phases,
              "summary": summary_lines(rows)}
    with open(os.path.join(out_dir, "results.json"), "w") as fh:
        json.dump(report, fh, indent=1)
    text = markdown(rows) + "\n\n" + "\n".join(f"- {s}" for s in report["summary"]) + "\n"
    if large_result:
        text += "\nLarge case (tiled crowd):\n```\n" + json.dumps(large_result, indent=1) + "\n```\n"
    targets = targets_markdown(report)
    if targets:
        text += "\nSpeed and memory targets, this run:\n\n" + targets + "\n"
    if production:
        text += "\nProduction-like caches (every animated attribute, default bounds):\n\n" + \
            production_markdown(production) + "\n"
    with open(os.path.join(out_dir, "results.md"), "w") as fh:
        fh.write(text)
    for name in sorted({r["sequence"] for r in rows}):
        plot(rows, name, os.path.join(out_dir, f"rd-{name}.png"))
    return report, text
