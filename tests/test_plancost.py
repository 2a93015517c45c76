"""The plan search's sampled trial compresses exactly the sampled frames."""
from __future__ import annotations

import numpy as np
from pipeline.plancost import SAMPLE_STRIDE, sampled_size
from stages.entropy import ZstdResidualCodec, payload
from stages.layout import ResidualLayout


def _residuals(frames=9, vertices=1000):
    rng = np.random.default_rng(5)
    return rng.integers(-300, 300, size=(frames, vertices, 3))


def test_sampled_size_compresses_every_stride_th_frame():
    r, trial = _residuals(), ZstdResidualCodec(3)
    lay = ResidualLayout("native", "fva")
    whole = payload(lay.encode(r, None))
    expected = payload(lay.encode(r[::SAMPLE_STRIDE], None))[1:]
    assert sampled_size(whole, r.shape[0], 40, trial) == len(trial.compress(expected)) + 40 * 3 // 9
    assert sampled_size(whole, r.shape[0], 40, trial, stride=1) == len(trial.compress(whole)) + 40

