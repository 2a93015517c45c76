"""Never larger than the simple baseline (quantise to the bound, previous-frame delta, one zstd-19
stream, + 8 bytes; `pipeline.peers.delta_zstd`), on adversarial motion.

The comparison, per file: bytes on disk <= 1.01 x the baseline summed over the tracks + what
the baseline does not store + a fixed allowance:
- not stored by the baseline, measured in the file itself: the file header, the stored USD
  layer record and the topology records (every .animz has them, whatever its points);
- ``FILE_ALLOWANCE``: the index record's own framing and the trailer;
- ``TRACK_ALLOWANCE`` per track: one chunk's record framing, JSON metadata (its stream
  descriptors) and index entry.
Sequences are at most ``max_interval`` frames here, so the baseline's single stream and animz's
one interval per track see the same frames; for longer ones see
``test_long_sequence_against_the_windowed_baseline``.
"""
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

import pipeline
from motion import GENERATORS, grid_mesh
from pipeline import peers
from pipeline.container import KIND_CHUNK, ContainerFile
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.importers.usdwrite import write_animated_meshes

SLACK = 1.01
FILE_ALLOWANCE = 100
# 700, not the 450 of role-slot metadata: a chunk lists its streams' codec chains (format 1.1
# descriptors, ~490-530 B stored for a multi-frame bounded chunk even with default parameters
# and id prefixes left out, against 210-350 B for compact role slots), + 28 B framing and
# ~85 B index entry; measured worst case here 666 B per track (one 3-vertex static track of 2
# frames at 1e-2, every effort: 612 B for 3 tracks of 3-vertex noise, until the test ran each
# effort and met it).
TRACK_ALLOWANCE = 700


def encode_tracks(tmp, tracks, tolerance_rel, **options):
    """Write ``tracks`` (list of (frames, counts, indices)) to USD and encode them; returns
    (file bytes, baseline bytes summed over tracks, bytes the baseline does not store, chunks);
    ``encode_tracks.tolerances`` holds the tracks' tolerances."""
    usd, out = os.path.join(tmp, "floor.usdc"), os.path.join(tmp, "floor.animz")
    write_animated_meshes(usd, [{"path": f"/Floor/T{k}", "face_counts": c, "face_indices": i,
                                 "frames": ((float(t), p) for t, p in enumerate(frames))}
                                for k, (frames, c, i) in enumerate(tracks)], fps=24)
    summary = encode_file(usd, out, EncodeOptions(relative_tolerance=tolerance_rel, **options))
    encode_tracks.tolerances = [ts.tolerance for ts in summary.tracks]
    baseline = sum(peers.delta_zstd(frames, ts.tolerance)[0] for (frames, _, _), ts in zip(tracks, summary.tracks))
    with ContainerFile(out) as f:
        structure = f.records[0].offset + sum(r.end - r.offset for r in f.records if r.kind != KIND_CHUNK)
        chunks = sum(r.kind == KIND_CHUNK for r in f.records)
    with pipeline.open(out) as r:  # decodes within the bound (the encoder measured it; check it here)
        for k, (frames, _, _) in enumerate(tracks):
            back = np.stack([p for _, p in r.frames(track=r.tracks[k])])
            err = np.linalg.norm(back.astype(np.float64) - frames, axis=2).max()
            assert err <= summary.tracks[k].tolerance
    return os.path.getsize(out), baseline, structure, chunks


def allowed(baseline, structure, tracks):
    return SLACK * baseline + structure + FILE_ALLOWANCE + TRACK_ALLOWANCE * tracks


def make_track(kind, vertices, frames, motion, tolerance_rel, seed, split="grid"):
    """``split``: the grid as it is, cut at seams (the seam vertices copied, as UV seams and
    hard edges are in glTF and game assets), or a triangle soup (every face its own corners):
    the motion is the grid's, so copies move together, and animz welds them (format 1.4)."""
    base, counts, idx = grid_mesh(vertices)
    frames = GENERATORS[kind](base, frames, motion, tolerance_rel, seed)
    if split == "soup":
        return np.ascontiguousarray(frames[:, idx]), counts, np.arange(idx.size)
    if split == "seams" and len(base) > 3:
        seam = np.flatnonzero(np.isin(np.round(base[:, 0], 6), np.unique(np.round(base[:, 0], 6))[1:-1:3]))
        copy = dict(zip(seam.tolist(), range(len(base), len(base) + seam.size)))
        starts = np.cumsum(counts) - counts
        idx = idx.copy()
        for s, c in zip(starts, counts):  # faces right of a seam vertex take its copy
            corners = idx[s:s + c]
            right = base[corners, 0].mean()
            idx[s:s + c] = [copy.get(int(v), int(v)) if right > base[v, 0] else int(v) for v in corners]
        return np.ascontiguousarray(np.concatenate([frames, frames[:, seam]], axis=1)), counts, idx
    return frames, counts, idx


shots = st.tuples(st.sampled_from(sorted(GENERATORS)), st.sampled_from([3, 40, 600, 2500]),
                  st.sampled_from([1, 2, 5, 17, 40, 64]), st.floats(25, 100), st.integers(0, 2 ** 16),
                  st.sampled_from(["grid", "seams", "soup"]))


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@settings(max_examples=14, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(shot=shots, tolerance_rel=st.sampled_from([1e-2, 1e-3, 1e-4]), tracks=st.integers(1, 3))
# a soup of 144 points too small for the weld rule, noise: the baseline's int32 rows match the
# copies, byte planes cannot (1.22x under fast, 1.19x default, until small soups were tried welded)
@example(shot=("noise", 40, 64, 24.64, 45020, "soup"), tolerance_rel=1e-4, tracks=1)
# soups of one and two frames, too short for the weld rule (1.97x and 1.59x until tried welded)
@example(shot=("noise", 600, 1, 36.6, 60346, "soup"), tolerance_rel=1e-3, tracks=1)
@example(shot=("noise", 600, 2, 36.6, 60346, "soup"), tolerance_rel=1e-3, tracks=1)
def test_never_larger_than_the_baseline(tmp_path_factory, shot, tolerance_rel, tracks, effort):
    kind, vertices, frames, motion, seed, split = shot
    shot_tracks = [make_track(kind, vertices, frames, motion, tolerance_rel, seed + k, split) for k in range(tracks)]
    size, baseline, structure, _ = encode_tracks(str(tmp_path_factory.mktemp("floor")), shot_tracks, tolerance_rel,
                                                 effort=effort)
    assert size <= allowed(baseline, structure, tracks), (size, baseline, structure)


@pytest.mark.parametrize("split", ["seams", "soup"])
@pytest.mark.parametrize("kind, tolerance_rel", [("walk", 1e-2), ("walk", 1e-3), ("noise", 1e-3), ("static", 1e-3),
                                                 ("teleports", 1e-4)])
def test_welded_meshes_never_larger_than_the_baseline(tmp_path, split, kind, tolerance_rel):
    """Copies of points (seams, soups) are welded; the floor holds on them as on any mesh."""
    tracks = [make_track(kind, 600, 40, 30, tolerance_rel, 2, split)]
    size, baseline, structure, _ = encode_tracks(str(tmp_path), tracks, tolerance_rel)
    assert size <= allowed(baseline, structure, 1), (size, baseline, structure)
    with ContainerFile(str(tmp_path / "floor.animz")) as f:
        welded = [r.meta["streams"][0]["codecs"][0]["id"] == "animz.weld" for r in f.records if r.kind == KIND_CHUNK]
    assert any(welded)


def test_many_tiny_tracks(tmp_path):
    tracks = [make_track("walk", 3 + 6 * (k % 3), 12, 40, 1e-3, k) for k in range(12)]
    size, baseline, structure, chunks = encode_tracks(str(tmp_path), tracks, 1e-3)
    assert chunks == 12 and size <= allowed(baseline, structure, 12), (size, baseline, structure)


@pytest.mark.parametrize("tolerance_rel, motion", [(1e-3, 25), (1e-4, 25)])
def test_large_motion_walk_is_one_interval_and_below_the_baseline(tmp_path, tolerance_rel, motion):
    """The issue's case: a walk cycle moving ~25 tolerances a frame was cut into 5 intervals by
    the old rule; a cut must now pay for itself, and the file stays under the baseline."""
    tracks = [make_track("walk", 2500, 28, motion, tolerance_rel, 1)]
    size, baseline, structure, chunks = encode_tracks(str(tmp_path), tracks, tolerance_rel)
    assert chunks == 1
    assert size - structure <= baseline, (size, baseline, structure)


def test_a_cut_that_pays_is_still_made(tmp_path):
    """A shot cut to another pose of a large mesh costs far more than a keyframe: it is cut."""
    tracks = [make_track("teleports", 2500, 40, 1, 1e-3, 3)]
    _, _, _, chunks = encode_tracks(str(tmp_path), tracks, 1e-3)
    assert chunks >= 2


def test_long_sequence_against_the_windowed_baseline(tmp_path):
    """Longer than ``max_interval``: animz must start a keyframe every interval (random access),
    the single-stream baseline never does; compared with the baseline coded per interval window."""
    frames, counts, idx = make_track("walk", 600, 100, 25, 1e-2, 5)
    size, _, structure, chunks = encode_tracks(str(tmp_path), [(frames, counts, idx)], 1e-2, max_interval=32)
    tolerance = encode_tracks.tolerances[0]
    windowed = sum(peers.delta_zstd(frames[s:s + 32], tolerance)[0] for s in range(0, 100, 32))
    assert chunks == 4 and size <= SLACK * windowed + structure + FILE_ALLOWANCE + TRACK_ALLOWANCE * chunks


@pytest.mark.parametrize("effort", ["default", "fast"])
def test_a_small_chunk_keeps_the_baseline_plan_where_it_is_smaller(effort, monkeypatch):
    """A 13-frame loop of 2,500 vertices at 1e-2: the probe's plan (parent prediction on bit
    planes) misses the repeats the baseline's stream matches; its own plan is tried beside it."""
    from pipeline import chunk as chunk_module
    from stages.intra import forest_from_faces
    from test_reference import looping
    frames, counts, idx = looping(2500, 5, 13, 1e-2)
    tolerance = 1e-2 * float(np.linalg.norm(np.ptp(frames[0].astype(np.float64), axis=0)))
    forest = forest_from_faces(counts, idx, frames.shape[1])
    baseline = peers.delta_zstd(frames.astype(np.float64), tolerance)[0]
    sizes = {}
    for tried in (True, False):
        monkeypatch.setattr(chunk_module, "FLOOR_PLAN_VALUES", (1 << 17) if tried else 0)
        sizes[tried] = len(chunk_module.encode_chunk(list(frames), forest, tolerance, 1, effort=effort).body)
    assert sizes[False] > baseline > sizes[True] * 1.5, (sizes, baseline)
