"""The plan search's cheap stand-ins: the sampled trial compresses exactly the sampled frames;
the affine gate lets affine through where it predicts and keeps it out where it cannot."""
from __future__ import annotations

import numpy as np

from helpers import grid
from pipeline.chunk import _affine_worth
from pipeline.plancost import SAMPLE_STRIDE, sampled_size
from stages.entropy import ZstdResidualCodec, payload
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
