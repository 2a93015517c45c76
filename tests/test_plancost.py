"""The plan search's cheap stand-ins: the sampled trial compresses exactly the sampled frames;
the affine gate lets affine through where it predicts and keeps it out where it cannot."""
from __future__ import annotations

import json

import numpy as np

from helpers import grid
from pipeline.chunk import _affine_worth
from pipeline.plancost import SAMPLE_STRIDE, sampled_size
from motion import grid_mesh, teleports
from stages.entropy import ZstdBitPlanesCodec, ZstdResidualCodec, payload
from stages.intra import forest_from_faces
from stages.layout import ResidualLayout
from stages.temporal import TemporalPredictor


def _residuals(frames=9, vertices=1000):
    rng = np.random.default_rng(5)
    return rng.integers(-300, 300, size=(frames, vertices, 3))


def test_sampled_size_compresses_every_stride_th_frame():
    """Under every layout: the sample is exactly the layout's stream of the strided frames."""
    r, trial = _residuals(), ZstdResidualCodec(3)
    for axes in ("fva", "avf", "afv"):
        lay = ResidualLayout("native", axes)
        whole = payload(lay.encode(r, None))
        expected = payload(lay.encode(r[::SAMPLE_STRIDE], None))[1:]
        assert sampled_size(whole, r.shape[0], lay, 40, trial) == len(trial.compress(expected)) + 40 * 3 // 9, axes
        assert sampled_size(whole, r.shape[0], lay, 40, trial, stride=1) == len(trial.compress(whole)) + 40


def test_sampled_size_under_bit_planes_is_the_bit_plane_stream_of_the_sampled_frames():
    r, trial = _residuals(), ZstdBitPlanesCodec(3)
    for axes in ("fva", "avf", "afv"):
        lay = ResidualLayout("native", axes)
        expected = payload(lay.encode(r[::SAMPLE_STRIDE], None))
        assert sampled_size(payload(lay.encode(r, None)), r.shape[0], lay, 0, trial) == \
            len(trial.compress(expected)), axes


def _teleports():
    """Large motion with whole-mesh jumps on 1,600 vertices, at 1e-3: a chunk whose smallest
    plan is the one bit planes rank first (byte planes' differs)."""
    base, counts, idx = grid_mesh(1600)
    forest = forest_from_faces(counts, idx, len(base))
    points = teleports(base, 24, 5, 1e-3, seed=1)
    return points, forest, 1e-3 * float(np.linalg.norm(np.ptp(points[0], axis=0)))


def test_the_bit_plane_rival_is_stored_where_its_chunk_is_smaller(monkeypatch):
    """The search's second finalist (best under bit planes) is coded and kept when smaller; the
    chunk decodes to the same frames as the byte-plane plan's, within the bound."""
    from pipeline import chunk as chunk_module
    points, forest, tol = _teleports()
    lattice = chunk_module.quantize_points(points, tol)[1]
    plan = chunk_module._best_plan(lattice, forest)
    assert plan.rival is not None and not chunk_module._same_plan(plan, plan.rival)
    with_rival = chunk_module.encode_chunk(points, forest, tol, 19, effort="best")
    assert with_rival.meta["streams"][0]["codecs"][-1]["id"] == ZstdBitPlanesCodec.codec_id
    assert chunk_module.encode_chunk(points, forest, tol, 19, effort="best").body == with_rival.body  # deterministic
    monkeypatch.setattr(chunk_module, "_same_plan", lambda a, b: True)  # no rival
    alone = chunk_module.encode_chunk(points, forest, tol, 19, effort="best")
    assert len(with_rival.body) < len(alone.body)
    a = chunk_module.decode_chunk(with_rival.meta, with_rival.body, forest)
    b = chunk_module.decode_chunk(alone.meta, alone.body, forest)
    assert np.array_equal(a, b) and np.linalg.norm(a - points, axis=2).max() <= tol



def test_the_finalists_are_weighed_with_all_their_metadata(monkeypatch):
    """The smaller of the two finalists' chunks counts everything stored that differs between
    them: an affine chunk's segment count, segmenter config and side streams' names and shapes,
    not only the streams' codec configs (they are 200 bytes here, its body 10 fewer)."""
    from pipeline import chunk as chunk_module
    from pipeline.chunkmeta import compact
    points, forest, tol = _teleports()
    inter = {"name": "inter", "shape": [24, 1600, 3], "codecs": [{"id": "animz.entropy.zstd-planes", "level": 19}]}
    plain = ({"count": 24, "vertices": 1600, "streams": [inter]}, b"p" * 1000)
    affine = ({"count": 24, "vertices": 1600, "segments": 16, "segmenter": {"id": "animz.segment.x" + "x" * 150},
               "streams": [inter, {"name": "labels", "shape": [1600], "codecs": []}]}, b"a" * 990)

    def bounded_chunk(plan, *args):
        return affine if plan.rival_of else plain
    search = chunk_module._best_plan

    def with_rival(*args):
        plan = search(*args)
        plan.rival = plan.rival or chunk_module.dataclasses.replace(plan)
        plan.rival.rival_of = plan
        return plan
    monkeypatch.setattr(chunk_module.Plan, "rival_of", None, raising=False)
    monkeypatch.setattr(chunk_module, "_best_plan", with_rival)
    monkeypatch.setattr(chunk_module, "_bounded_chunk", bounded_chunk)
    stored = [len(body) + len(json.dumps(compact({**meta, "times": [0.0]}), separators=(",", ":")))
              for meta, body in (plain, affine)]
    assert stored[0] < stored[1]
    assert chunk_module.encode_chunk(points, forest, tol, 19).body == plain[1]


def _lattices(frames=10):
    base, counts, idx = grid(12, 12)
    forest = forest_from_faces(counts, idx, len(base))
    centred = base.astype(np.float64) - 0.5
    turns = []
    for t in range(frames):  # a rigid turn speeding up: neither delta nor velocity predicts it
        a = 0.02 * t * t
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        turns.append(centred @ rot.T)
    rigid = np.rint(np.stack(turns) * 4000).astype(np.int64)
    jitter = np.rint(np.random.default_rng(1).normal(0, 30, rigid.shape)).astype(np.int64) + rigid[:1]
    return rigid, jitter, forest


def test_affine_is_fitted_only_where_its_bit_cost_may_win():
    rigid, jitter, forest = _lattices()
    labels = np.zeros(rigid.shape[1], np.int64)
    rivals = [TemporalPredictor(1), TemporalPredictor(2)]
    assert _affine_worth(rigid, forest, labels, rivals)
    assert not _affine_worth(jitter, forest, labels, rivals)
    assert _affine_worth(jitter, forest, labels, [])  # affine alone asked for: always tried


def test_trial_bytes_with_only_affine_allowed():
    """The keyframe decision's trial of a chunk when the fast plan falls back to the plan
    search (only affine allowed): its coding is the smaller of byte and bit planes, as stored."""
    from helpers import wave
    from pipeline.chunk import CHUNK_OVERHEAD, encode_chunk, trial_bytes
    base, counts, idx = grid(12, 9)
    forest = forest_from_faces(counts, idx, len(base))
    points = np.stack([wave(base, t) for t in range(6)]).astype(np.float32)
    size = trial_bytes(points, forest, 1e-3, ("affine",))
    stored = encode_chunk(points.copy(), forest, 1e-3, 3, ("affine",), "fast")
    assert stored.meta["streams"][0]["codecs"][1]["id"] == "animz.predict.affine"
    assert CHUNK_OVERHEAD < size and abs(size - CHUNK_OVERHEAD - len(stored.body)) <= 0.2 * len(stored.body)


def test_only_affine_allowed_where_it_does_not_apply_codes_by_delta():
    """Affine needs 64 vertices and 3 frames; where it does not apply, a chunk allowed only
    affine is coded by delta (as two-frame chunks always were), not an internal error."""
    from helpers import wave
    from pipeline.chunk import decode_chunk, encode_chunk
    base, counts, idx = grid(8, 6)  # 54 vertices
    forest = forest_from_faces(counts, idx, len(base))
    points = np.stack([wave(base, t) for t in range(6)]).astype(np.float32)
    for effort in ("default", "fast"):
        coded = encode_chunk(points.copy(), forest, 1e-3, 3, ("affine",), effort)
        assert coded.meta["streams"][0]["codecs"][1] == {"id": "animz.predict.temporal", "order": 1}
        assert np.linalg.norm(decode_chunk(coded.meta, coded.body, forest) - points, axis=-1).max() <= 1e-3
