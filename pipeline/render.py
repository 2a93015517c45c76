"""Pictures with Open3D's headless renderer: segmentations coloured by segment, error heat maps."""
from __future__ import annotations

import os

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


_RENDERERS: dict = {}


def _renderer(size):
    """One OffscreenRenderer per size for the whole process: Open3D hangs when several are made."""
    import open3d as o3d
    if size not in _RENDERERS:
        _RENDERERS[size] = o3d.visualization.rendering.OffscreenRenderer(*size)
    renderer = _RENDERERS[size]
    renderer.scene.clear_geometry()
    return renderer


def render_mesh(points, triangles, colors, path: str, size=(800, 600), view=(0.0, 0.3, 1.0)) -> str:
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(points, np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(triangles, np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.asarray(colors, np.float64))
    mesh.compute_vertex_normals()
    renderer = _renderer(tuple(size))
    material = o3d.visualization.rendering.MaterialRecord()
    material.shader = "defaultLit"
    renderer.scene.set_background([1, 1, 1, 1])
    renderer.scene.add_geometry("mesh", mesh, material)
    lo, hi = np.min(points, axis=0), np.max(points, axis=0)
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) or 1.0
    eye = center + radius * 1.9 * np.asarray(view) / np.linalg.norm(view)
    renderer.setup_camera(40.0, center, eye, [0, 1, 0])
    o3d.io.write_image(path, renderer.render_to_image())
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
    return render_mesh(points, triangulate(topology.face_counts, topology.face_indices), colors, path)


def render_error(points, topology, errors, vmax, path: str) -> str:
    return render_mesh(points, triangulate(topology.face_counts, topology.face_indices), heat(errors, vmax), path)
