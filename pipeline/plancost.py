"""Cheap stand-ins for a plan's compressed size, so the plan search compresses few plans whole.

Measured on the classic sequences (chicken, horse, cow, dance, samba at 1e-3 and 1e-4): the
bit lengths of the residuals and the payload's byte entropy mis-rank the rounded-mean mode
against the others by up to 6%, and trials of the first frames alone by up to 28% (an interval's
motion changes along it); a trial of every few frames, spread over the interval, ranks like the
full trial.
"""
from __future__ import annotations

import numpy as np

SAMPLE_STRIDE = 4   # the sampled trial compresses every 4th inter frame


def sampled_size(payload, frames: int, layout, side_bytes: int, trial, stride: int = SAMPLE_STRIDE) -> int:
    """Trial bytes of every ``stride``-th inter frame of a payload in ``layout`` (the width
    byte, then byte planes each holding the (frames, vertices, components) residuals permuted
    by the layout's axes), plus that share of the side streams' ``side_bytes``. Frames are
    sampled on the frame axis wherever the layout puts it, so trajectory-major layouts keep
    their vertex runs."""
    if stride <= 1 or frames <= stride:
        return len(trial.compress(payload)) + side_bytes
    data = np.frombuffer(payload, np.uint8)
    width = int(data[0])
    perm = layout.permutation
    per_frame = (data.size - 1) // (width * frames)
    shape = [frames, per_frame // 3, 3]  # (frames, vertices, components) as the layout permutes them
    planes = data[1:].reshape((width,) + tuple(shape[i] for i in perm))  # ranked on the planes alone
    index = [slice(None)] * planes.ndim
    index[1 + perm.index(0)] = slice(None, None, stride)
    kept = -(-frames // stride)
    return len(trial.compress_planes(planes[tuple(index)])) + side_bytes * kept // frames
