"""Which earlier frames a chunk is coded against (``animz.reference``, format 1.5): the
encoder's side.

A track's chunks take turns as *bases*: the first chunk of a run of one topology is one, and
so is every chunk whose first frame repeats none of the current base's frames (a sample of
its vertices within the bound, or bit for bit when lossless). A chunk whose first frame does
is *offered* the base: it is coded against the base's decoded frames (each frame against the
one its sampled vertices match best) as well as on its own, and keeps the smaller. An offered
chunk is never a base, so no chunk depends on one that depends on another, and which chunks
are offered depends on the source frames alone: the file is the same whatever the workers.
"""
from __future__ import annotations

import threading

import numpy as np

from pipeline.chunkmeta import expand as expand_chunk_meta

SAMPLE_VERTICES = 64     # the offer looks at about this many vertices of a frame
CHOICE_VERTICES = 256    # each frame's reference is chosen over about this many
OFFER_SHARE = 0.5        # the first frame repeats a base frame: at least this share within the bound
ACCEPT_BITS = 0.01       # a referenced chunk under this many bits a lattice value is kept untried


def sample(vertices: int, count: int) -> np.ndarray:
    return np.unique(np.linspace(0, max(vertices - 1, 0), min(vertices, count)).astype(np.int64))


def signature(frames: list) -> np.ndarray:
    """(N, S, 3) float32: the sampled vertices of a base's source frames."""
    pick = sample(frames[0].shape[0], SAMPLE_VERTICES)
    return np.stack([np.asarray(f)[pick] for f in frames])


def within(a: np.ndarray, b: np.ndarray, tolerance: float | None) -> np.ndarray:
    """Share of vertices (the last but one axis) of ``a`` within ``tolerance`` of ``b`` (None:
    bit for bit equal), per leading index."""
    if tolerance is None:
        same = (a.view(np.uint32) == b.view(np.uint32)).all(-1)
    else:
        d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
        same = np.einsum("...i,...i->...", d, d) <= tolerance * tolerance
    return same.mean(-1)


def offered(base_signature: np.ndarray, first: np.ndarray, tolerance: float | None) -> bool:
    """Whether a chunk beginning with frame ``first`` is offered the base of ``base_signature``."""
    pick = sample(first.shape[0], SAMPLE_VERTICES)
    if base_signature.shape[1] != pick.size or not pick.size:  # another vertex count, or none
        return False
    return bool(within(base_signature, np.asarray(first)[pick][None], tolerance).max() >= OFFER_SHARE)


def choose(base: np.ndarray, frames: list, tolerance: float | None):
    """Per frame of the chunk, the index of the base frame it is coded against (the next of the
    previous frame's when that one matches as well as the best), or None when the frames
    repeat the base's on average less than ``OFFER_SHARE``."""
    pick = sample(base.shape[1], CHOICE_VERTICES)
    ref = base[:, pick]
    chosen, shares = [], []
    for frame in frames:
        share = within(ref, np.asarray(frame)[pick][None], tolerance)
        best = int(share.argmax())
        if chosen and chosen[-1] + 1 < len(share) and share[chosen[-1] + 1] >= share[best]:
            best = chosen[-1] + 1
        chosen.append(best)
        shares.append(float(share[best]))
    return chosen if np.mean(shares) >= OFFER_SHARE else None


_lock = threading.Lock()  # offered chunks coded by worker threads share their base's decoding


def base_frames(base: dict, forest) -> np.ndarray:
    """(M, V, 3) float32: the base chunk's frames as the reader decodes them, decoded once for
    every chunk offered that ``base`` (a dict the encoder hands to each of them)."""
    from pipeline.chunk import decode_chunk
    with _lock:
        frames = base.get("frames")
        if frames is None:
            result = base["result"]
            meta, body = (result.result() if hasattr(result, "result") else result)[:2]
            frames = base["frames"] = decode_chunk(expand_chunk_meta(meta), body, forest)
    return frames
