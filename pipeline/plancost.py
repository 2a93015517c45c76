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


def sampled_size(payload, frames: int, side_bytes: int, trial, stride: int = SAMPLE_STRIDE) -> int:
    """Trial bytes of every ``stride``-th inter frame of a frames-outermost (``fva``) payload
    (the width byte, then byte planes each holding ``frames`` frames one after the other), plus
    that share of the side streams' ``side_bytes``."""
    if stride <= 1 or frames <= stride:
        return len(trial.compress(payload)) + side_bytes
    data = np.frombuffer(payload, np.uint8)
    planes = data[1:].reshape(int(data[0]), frames, -1)[:, ::stride]
    return len(trial.compress(np.ascontiguousarray(planes))) + side_bytes * planes.shape[1] // frames

