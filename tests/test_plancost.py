"""The plan search's sampled trials compress exactly the sampled frames / vertex blocks."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.plancost import SAMPLE_BLOCK, SAMPLE_STRIDE, sampled_layout_size, sampled_size
from stages.entropy import ZstdResidualCodec, payload
from stages.layout import AXES, ResidualLayout


def _residuals(frames=9, vertices=3 * SAMPLE_STRIDE * SAMPLE_BLOCK + 17):
    rng = np.random.default_rng(5)
    return rng.integers(-300, 300, size=(frames, vertices, 3))


def test_sampled_size_compresses_every_stride_th_frame():
    r, trial = _residuals(), ZstdResidualCodec(3)
    lay = ResidualLayout("native", "fva")
    whole = payload(lay.encode(r, None))
    expected = payload(lay.encode(r[::SAMPLE_STRIDE], None))[1:]
    assert sampled_size(whole, r.shape[0], 40, trial) == len(trial.compress(expected)) + 40 * 3 // 9
    assert sampled_size(whole, r.shape[0], 40, trial, stride=1) == len(trial.compress(whole)) + 40


@pytest.mark.parametrize("axes", AXES)
def test_sampled_layout_size_keeps_every_stride_th_vertex_block(axes):
    r, trial = _residuals(), ZstdResidualCodec(3)
    lay = ResidualLayout("native", axes)
    keep = np.arange(r.shape[1]) // SAMPLE_BLOCK % SAMPLE_STRIDE == 0
    expected = payload(lay.encode(r[:, keep], None))[1:]
    assert sampled_layout_size(payload(lay.encode(r, None)), r.shape, lay, trial) == len(trial.compress(expected))
