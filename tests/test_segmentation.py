"""Sphere subdivision geometry, segmentation stages and the affine fit."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from helpers import grid
from stages.affine import apply_affine, fit_affine
from stages.intra import edge_graph
from stages.segment import (MotionSphereSegmenter, SpatialClusterSegmenter, TopologySegmenter,
                            merge_segments, refine_by_motion)
from stages.sphere import cell_areas, cell_count, direction_cells, spherical_coordinates

AREA_RATIO = {"8-4": 2.1, "6-4": 1.35}  # max/min cell area, stated in the docs, levels 0-4


@pytest.mark.parametrize("scheme", ["8-4", "6-4"])
@pytest.mark.parametrize("level", [0, 1, 2, 3, 4])
def test_cell_counts_and_areas(scheme, level):
    areas = cell_areas(scheme, level)
    assert areas.size == cell_count(scheme, level) == (8 if scheme == "8-4" else 6) * 4 ** level
    assert areas.sum() == pytest.approx(4 * np.pi)
    assert areas.max() / areas.min() <= AREA_RATIO[scheme]


@pytest.mark.parametrize("scheme", ["8-4", "6-4"])
@pytest.mark.parametrize("level", [1, 3])
def test_every_direction_maps_to_one_cell_in_proportion_to_its_area(scheme, level):
    rng = np.random.default_rng(3)
    d = rng.normal(size=(400_000, 3))
    cells = direction_cells(d, scheme, level)
    assert cells.min() >= 0 and cells.max() < cell_count(scheme, level)
    freq = np.bincount(cells, minlength=cell_count(scheme, level)) / len(d)
    assert np.abs(freq - cell_areas(scheme, level) / (4 * np.pi)).max() < 0.002


def test_axes_and_boundaries_map_deterministically():
    special = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1], [1, 1, 0], [1, 1, 1], [-1, -1, -1]], float)
    for scheme in ("8-4", "6-4"):
        a = direction_cells(special, scheme, 2)
        assert np.array_equal(a, direction_cells(special * 3.7, scheme, 2))  # scale invariant
        assert len(a) == len(special)


@given(st.integers(0, 5), st.integers(0, 2**31))
@settings(max_examples=30, deadline=None)
def test_cells_nest_across_levels(level, seed):
    d = np.random.default_rng(seed).normal(size=(500, 3))
    for scheme in ("8-4", "6-4"):
        assert np.array_equal(direction_cells(d, scheme, level + 1) // 4, direction_cells(d, scheme, level))


def test_spherical_coordinates_eq1():
    r, theta, phi = spherical_coordinates(np.array([[0.0, 2.0, 0.0], [0, 0, -3.0]]))
    assert r.tolist() == [2.0, 3.0]
    assert theta[0] == pytest.approx(np.pi / 2) and phi[1] == pytest.approx(np.pi)


@given(st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_affine_fit_recovers_a_known_motion_exactly(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(300, 3)) * 5 + 100  # far from the origin: centring must keep it exact
    labels = rng.integers(0, 4, 300)
    true = rng.normal(size=(4, 3, 4)) * 0.3
    y = apply_affine(x, labels, true)
    fitted = fit_affine(x, y, labels)
    assert np.allclose(fitted, true, atol=1e-7)
    assert np.allclose(apply_affine(x, labels, fitted), y, atol=1e-8)


def test_affine_falls_back_for_coplanar_and_tiny_segments():
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [5, 5, 5]], float)  # seg 0 coplanar, seg 1 single
    labels = np.array([0, 0, 0, 0, 1])
    theta = 0.3
    rot = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
    y = x.copy()
    y[:4] = x[:4] @ rot.T * 1.5 + [1, 2, 3]
    y[4] = x[4] + [0.5, 0, 0]
    p = fit_affine(x, y, labels)
    assert np.all(np.isfinite(p))
    assert np.allclose(apply_affine(x, labels, p), y, atol=1e-9)  # similarity and translation fit exactly


def _two_part_mesh():
    pts, counts, idx = grid(10, 6, ngon=False)
    graph = edge_graph(counts, idx, len(pts))
    moved = pts.astype(np.float64).copy()
    left = pts[:, 0] < 0.5
    moved[left] += [0, 0, 0.2]
    moved[~left] += [0.3, 0, 0]
    return pts.astype(np.float64), moved, graph, left


def test_motion_segmentation_separates_two_motions_and_a_static_part():
    pts, moved, graph, left = _two_part_mesh()
    still = pts[:, 1] > 0.9
    moved[still] = pts[still]
    labels = MotionSphereSegmenter("8-4", 2, static_threshold=1e-9, min_size=1).segment(pts, moved, graph)
    assert len(np.unique(labels)) == 3
    assert len(np.unique(labels[left & ~still])) == 1 and len(np.unique(labels[~left & ~still])) == 1
    assert len(np.unique(labels[still])) == 1


def test_segment_count_is_controllable():
    pts, moved, graph, _ = _two_part_mesh()
    moved += np.random.default_rng(0).normal(scale=0.05, size=moved.shape)
    for n in (2, 4, 8):
        labels = MotionSphereSegmenter("8-4", 2, min_size=1, max_segments=n).segment(pts, moved, graph)
        assert labels.max() + 1 <= n
    tiny = merge_segments(np.arange(len(pts)) % 7, graph, min_size=20)
    assert np.bincount(tiny).min() >= 20


def test_spatial_and_topology_segmenters():
    pts, counts, idx = grid(8, 8)
    tris = np.array([[0, 1, 9], [1, 2, 10], [50, 51, 59]])
    labels = SpatialClusterSegmenter(3).segment(pts, tris)
    assert labels.shape == (len(pts),) and labels.max() == 2
    comps = TopologySegmenter().segment(edge_graph(counts, idx, len(pts)))
    assert comps.max() + 1 == 2  # the grid and the n-gon pair


def test_refinement_does_not_increase_the_fit_error():
    pts, moved, graph, left = _two_part_mesh()
    rough = (pts[:, 0] < 0.3).astype(int)  # wrong boundary
    refined = refine_by_motion(pts, moved, rough, graph, min_size=1)
    err = lambda lab: np.linalg.norm(apply_affine(pts, lab, fit_affine(pts, moved, lab)) - moved)
    assert err(refined) < err(rough) * 0.5


def test_split_finds_two_motions_and_merge_joins_agreeing_ones():
    from stages.segment import merge_agreeing_segments, split_poor_segments
    pts, moved, graph, left = _two_part_mesh()
    rot = np.array([[0.9, -0.43589, 0], [0.43589, 0.9, 0], [0, 0, 1]])
    moved[~left] = pts[~left] @ rot.T  # a second, different motion on the right half
    one = np.zeros(len(pts), np.int64)
    split = split_poor_segments(pts, moved, one, threshold=1e-6, min_size=4)
    assert split.max() >= 1
    err = lambda lab: np.linalg.norm(apply_affine(pts, lab, fit_affine(pts, moved, lab)) - moved)
    assert err(split) ** 2 < 0.5 * err(one) ** 2  # the kept split removes at least half the error
    refined = refine_by_motion(pts, moved, split, graph, min_size=1)
    assert err(refined) < 1e-3 * err(one)  # and reassignment then finds the true boundary
    quarters = (pts[:, 0] > 0.25).astype(int) + (pts[:, 0] > 0.5) + (pts[:, 0] > 0.75)
    merged = merge_agreeing_segments(pts, moved, quarters, graph, tolerance=1e-9)
    assert merged.max() + 1 == 2  # the two quarters on each side share one motion
    assert len(np.unique(merged[left])) == 1 and len(np.unique(merged[~left])) == 1
