"""Pictures of meshes: segmentations coloured by segment, error heat maps (pipeline.raster)."""
from __future__ import annotations

import numpy as np


def palette(count: int) -> np.ndarray:
    """Distinct colours: golden-ratio hues at fixed saturation and value."""
    import colorsys
    return np.array([colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.65, 0.95) for i in range(max(count, 1))])


def heat(values: np.ndarray, vmax: float) -> np.ndarray:
    """Blue (0) -> red (vmax) per vertex."""
    u = np.clip(np.asarray(values, float) / max(vmax, 1e-300), 0, 1)[:, None]
    return (1 - u) * np.array([0.15, 0.3, 0.9]) + u * np.array([0.95, 0.15, 0.1])


def triangulate(face_counts: np.ndarray, face_indices: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons, vectorised over faces."""
    counts = np.asarray(face_counts, np.int64)
    starts = np.cumsum(counts) - counts
    fan = np.maximum(counts - 2, 0)
    face_of = np.repeat(np.arange(counts.size), fan)
    k = np.arange(int(fan.sum())) - np.repeat(np.cumsum(fan) - fan, fan)
    s = starts[face_of]
    idx = np.asarray(face_indices, np.int64)
    return np.stack([idx[s], idx[s + k + 1], idx[s + k + 2]], axis=1)


def render_mesh(points, triangles, colors, path: str, size=(800, 600), view=(0.0, 0.3, 1.0),
                colors_of: str = "vertex") -> str:
    """Write a PNG of the mesh (software rasteriser: seconds, no GPU); see raster.draw."""
    from pipeline.atomic import atomic_output
    from pipeline.raster import draw, png_bytes

    data = png_bytes(draw(points, triangles, colors, size=size, view=view, colors_of=colors_of))
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return path


def segment_labels(points0, points1, topology, method: str, parts: int | None):
    """Labels of one of the report's segmentations (see pipeline.paper)."""
    from stages.intra import edge_graph
    from stages.segment import MotionSphereSegmenter, SpatialClusterSegmenter, TopologySegmenter

    graph = edge_graph(topology.face_counts, topology.face_indices, len(points0))
    if method in ("motion-8-4", "motion-6-4"):
        return MotionSphereSegmenter(method[-3:], 1, min_size=1, max_segments=parts).segment(points0, points1, graph)
    if method == "spatial":
        return SpatialClusterSegmenter(parts or 4).segment(points0, triangulate(topology.face_counts,
                                                                               topology.face_indices))
    if method == "topology":
        return TopologySegmenter().segment(graph)
    raise ValueError(f"unknown segmentation {method!r}")


def render_segmentation(points, topology, labels, path: str) -> str:
    colors = palette(int(labels.max()) + 1)[labels]
    return render_mesh(points, triangulate(topology.face_counts, topology.face_indices), colors, path,
                       colors_of="nearest-vertex")


def render_error(points, topology, errors, vmax, path: str) -> str:
    return render_mesh(points, triangulate(topology.face_counts, topology.face_indices), heat(errors, vmax), path)
