"""Reproduction of the paper's experiment (section 4.3, Table 1) and its variants.

Chicken Crossing frames 0-10: segment frame 0 by the motion between keyframes 0 and 10,
fit a 12-parameter affine motion per segment, and rebuild frames 1-9 by linear interpolation
x(t) = x0 + (t/10)(A x0 + b). E_dist (Eq. 7) per frame, next to the paper's Table 1.
"""
from __future__ import annotations

import numpy as np

from pipeline.metrics import e_dist, kg_error
from stages.affine import apply_affine, fit_affine
from stages.intra import edge_graph
from stages.segment import (MotionSphereSegmenter, SpatialClusterSegmenter, TopologySegmenter,
                            merge_agreeing_segments, refine_by_motion, split_poor_segments)

PAPER_TABLE1 = [0.259724, 0.410400, 0.476859, 0.501918, 0.502291, 0.485860, 0.455056, 0.407002, 0.321586]


def interpolate(key0: np.ndarray, labels: np.ndarray, params: np.ndarray, steps: int) -> list:
    """In-between frames 1..steps-1 of an interval of ``steps`` frames."""
    return [apply_affine(key0, labels, params, alpha=t / steps) for t in range(1, steps)]


def segmentations(frames: np.ndarray, topology) -> dict:
    """Every segmentation the report compares, on frame 0 and the motion to the last frame."""
    key0, key1 = frames[0], frames[-1]
    graph = edge_graph(topology.face_counts, topology.face_indices, key0.shape[0])
    tris = topology.face_indices.reshape(-1, 3) if np.all(topology.face_counts == 3) else None
    out = {
        "motion 8-4 L1 (paper)": MotionSphereSegmenter("8-4", 1, min_size=1).segment(key0, key1, graph),
        "motion 6-4 L1": MotionSphereSegmenter("6-4", 1, min_size=1).segment(key0, key1, graph),
        "motion 8-4, 4 parts": MotionSphereSegmenter("8-4", 1, min_size=1, max_segments=4).segment(key0, key1, graph),
        "motion 8-4, 8 parts": MotionSphereSegmenter("8-4", 1, min_size=1, max_segments=8).segment(key0, key1, graph),
        "topology components": TopologySegmenter().segment(graph),
    }
    if tris is not None:
        for k in (2, 4, 32):
            out[f"spatial {k} clusters"] = SpatialClusterSegmenter(k).segment(key0, tris)
    out["8-4 L1 + motion refinement"] = refine_by_motion(key0, key1, out["motion 8-4 L1 (paper)"], graph)
    out["8-4 L2 + motion refinement"] = refine_by_motion(
        key0, key1, MotionSphereSegmenter("8-4", 2, min_size=1).segment(key0, key1, graph), graph)
    diag = float(np.linalg.norm(np.ptp(key0, axis=0)))
    split = split_poor_segments(key0, key1, out["8-4 L1 + motion refinement"], threshold=1e-3 * diag)
    out["8-4 L1 + refine + split + merge"] = merge_agreeing_segments(
        key0, key1, refine_by_motion(key0, key1, split, graph), graph, tolerance=2e-4 * diag)
    return out


def per_vertex_linear(frames: np.ndarray) -> list:
    """The lower bound of any interpolation from two keyframes: each vertex on its own line."""
    steps = frames.shape[0] - 1
    return [frames[0] + (t / steps) * (frames[-1] - frames[0]) for t in range(1, steps)]


def table1(frames: np.ndarray, topology) -> dict:
    """{variant: {"segments": S, "e_dist": [9 values], "kg": KG error over frames 1..9}}."""
    steps = frames.shape[0] - 1
    result = {}
    for name, labels in segmentations(frames, topology).items():
        params = fit_affine(frames[0], frames[-1], labels)
        rebuilt = interpolate(frames[0], labels, params, steps)
        result[name] = {
            "labels": labels,
            "segments": int(labels.max()) + 1,
            "e_dist": [e_dist(frames[t], rebuilt[t - 1]) for t in range(1, steps)],
            "kg": kg_error(frames[1:steps], np.stack(rebuilt)),
        }
    lower = per_vertex_linear(frames)
    result["per-vertex linear (bound)"] = {
        "labels": None, "segments": frames.shape[1],
        "e_dist": [e_dist(frames[t], lower[t - 1]) for t in range(1, steps)],
        "kg": kg_error(frames[1:steps], np.stack(lower)),
    }
    return result


def format_table(result: dict, diag: float) -> str:
    """Markdown: per frame E_dist of the paper and of every variant, then means and KG."""
    names = list(result)
    lines = ["| frame | paper Table 1 | " + " | ".join(names) + " |",
             "|---:|---:|" + "---:|" * len(names)]
    for t in range(len(PAPER_TABLE1)):
        row = [f"{result[n]['e_dist'][t]:.3e}" for n in names]
        lines.append(f"| {t + 1} | {PAPER_TABLE1[t]:.6f} | " + " | ".join(row) + " |")
    lines.append("| mean | {:.6f} | ".format(np.mean(PAPER_TABLE1)) +
                 " | ".join(f"{np.mean(result[n]['e_dist']):.3e}" for n in names) + " |")
    lines.append("| mean / diag^2 | n/a | " +
                 " | ".join(f"{np.mean(result[n]['e_dist']) / diag ** 2:.2e}" for n in names) + " |")
    lines.append("| segments | 32 | " + " | ".join(str(result[n]["segments"]) for n in names) + " |")
    lines.append("| KG error % | n/a | " + " | ".join(f"{result[n]['kg']:.3f}" for n in names) + " |")
    return "\n".join(lines)


def chicken_frames(data_dir: str, count: int = 11):
    """Frames 0..count-1 of Chicken Crossing straight from the shared archive, and the topology."""
    import os
    import tarfile

    from pipeline.importers.obj import natural_key, parse_obj
    from stages.errors import InputError
    from stages.read import Topology

    archive = os.path.join(data_dir, "chicken-crossing", "chickenCrossing.tar.xz")
    if not os.path.exists(archive):
        raise InputError(f"{archive}: not found (the paper's experiment needs ../shared/data)")
    with tarfile.open(archive, "r|*") as tar:
        raw = {m.name: tar.extractfile(m).read() for m in tar if m.isfile() and m.name.endswith(".obj")}
    names = sorted(raw, key=natural_key)[:count]
    parsed = [parse_obj(raw[n], n) for n in names]
    frames = np.stack([p[0] for p in parsed]).astype(np.float64)
    return frames, Topology(face_counts=parsed[0][1], face_indices=parsed[0][2])


def run_report(data_dir: str, out_dir: str, render: bool = True) -> str:
    """Print-ready Markdown of Table 1 and variants; writes report.md and the figures."""
    import os

    from pipeline.render import render_segmentation

    os.makedirs(out_dir, exist_ok=True)
    frames, topology = chicken_frames(data_dir)
    diag = float(np.linalg.norm(np.ptp(frames[0], axis=0)))
    result = table1(frames, topology)
    text = ("# Table 1 reproduction: Chicken Crossing frames 0-10, E_dist (Eq. 7) of the interpolated "
            "frames 1-9\n\n" + format_table(result, diag) + "\n\n"
            f"Frame-0 bounding-box diagonal {diag:.4f} (scene units of the shared OBJ files).\n")
    if render:
        figures = {"fig10a-spatial-2": "spatial 2 clusters", "fig10b-spatial-4": "spatial 4 clusters",
                   "fig11-topology": "topology components", "fig12a-motion-4": "motion 8-4, 4 parts",
                   "fig12b-motion-8": "motion 8-4, 8 parts", "motion-8-4-L1-32": "motion 8-4 L1 (paper)",
                   "refined-8-4-L1": "8-4 L1 + motion refinement"}
        for stem, name in figures.items():
            if name in result and result[name]["labels"] is not None:
                render_segmentation(frames[0], topology, result[name]["labels"],
                                    os.path.join(out_dir, f"{stem}.png"))
        text += "\nFigures: " + ", ".join(f"{s}.png" for s in figures) + "\n"
    with open(os.path.join(out_dir, "report.md"), "w") as fh:
        fh.write(text)
    return text
