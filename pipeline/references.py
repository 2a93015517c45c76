"""Which earlier frames a chunk is coded against (``animz.reference``, format 1.5): the
encoder's side.

Every chunk of a run of one topology that is coded on its own is a *base*: later chunks may
be coded against its frames. A chunk whose first frame repeats a frame of an earlier chunk of
the run (a sample of its vertices within the bound, or bit for bit when lossless; frames at
least ``MIN_GAP`` before it: a continuation is not a repeat) is *offered* the earlier chunks
that repeat any of a few of its frames. Of those that are bases it takes up to
``CANDIDATES`` that between them repeat the most of those frames (a loop longer than an
interval repeats frames of two chunks), is coded against their decoded frames (each frame
against the one its sampled vertices match best) as well as on its own, and keeps the
smaller; coded on its own, it is a base too. No chunk depends on one that depends on another,
and what a chunk is offered and keeps depends on the source frames and the earlier chunks'
records alone, never on which is coded first (an offered chunk waits for the records it
reads): the file is the same whatever the workers.
"""
from __future__ import annotations

import collections
import threading

import numpy as np

from pipeline.chunkmeta import expand as expand_chunk_meta

SAMPLE_VERTICES = 64     # the offer looks at about this many vertices of a frame
CHOICE_VERTICES = 256    # each frame's reference is chosen over about this many
OFFER_SHARE = 0.5        # the first frame repeats a base frame: at least this share within the bound
ACCEPT_BITS = 0.01       # a referenced chunk under this many bits a lattice value is kept untried
CANDIDATES = 2           # bases a chunk is coded against at most: their decoded frames are held while it is
OFFERED = 8              # coded; the earlier chunks offered, among which the bases covering it are taken
PROBE_FRAMES = 8         # the chunk's frames (evenly spread, the first among them) the bases are judged on
MIN_GAP = 8              # a frame repeats frames this many frames before it or more
RECENT = 4               # a run's latest chunks kept for offers, with those offered before: at most
MAX_KEPT = 16            # this many (each holds its record, its body as large as the chunk's)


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


def offered(chunks: list, first: int, frames: list, tolerance: float | None) -> list:
    """The earlier chunks, of ``chunks`` (the encoder's entries: ``signature``, ``shared``
    with its ``first`` track frame, ``certain`` when a base for sure, coded when nothing was
    offered it), that a chunk of ``frames`` from track frame ``first`` on is offered, as
    (index, which of ``PROBE_FRAMES`` of its frames they repeat), best first: none unless its
    first frame repeats a frame of one; else those repeating any (the most first; of equals,
    the certain bases, then those repeating its first frame best, then the earlier): every
    certain base, the others up to ``OFFERED`` in all (whether they are bases is known only
    once coded)."""
    pick = sample(frames[0].shape[0], SAMPLE_VERTICES)
    if not pick.size:
        return []
    at = sample(len(frames), PROBE_FRAMES)  # frame 0 first
    probe = np.stack([np.asarray(frames[i])[pick] for i in at])
    found = []  # (index, probe frames repeated, the first frame's best share)
    for b, chunk in enumerate(chunks):
        sig, start = chunk["signature"], chunk["shared"]["first"]
        if sig.shape[1] != pick.size:  # another vertex count
            continue
        share = within(sig[None], probe[:, None], tolerance)  # (probe frame, chunk frame)
        share[start + np.arange(len(sig))[None] > first + at[:, None] - MIN_GAP] = 0.0
        best = share.max(axis=1)
        if (best >= OFFER_SHARE).any():
            found.append((b, tuple(bool(x) for x in best >= OFFER_SHARE), float(best[0])))
    if not any(share >= OFFER_SHARE for _, _, share in found):
        return []
    found.sort(key=lambda f: (-sum(f[1]), not chunks[f[0]]["certain"], -f[2], f[0]))
    room, out = OFFERED - sum(chunks[b]["certain"] for b, _, _ in found), []
    for b, repeats, _ in found:
        if chunks[b]["certain"] or room > 0:
            room -= not chunks[b]["certain"]
            out.append((b, repeats))
    return out


def kept(chunks: list) -> list:
    """Of a run's earlier chunks (the encoder's entries, in order: ``offered`` when offered to
    a later chunk, ``certain`` when a base for sure), those later chunks may be offered: the
    ``RECENT`` latest and those offered before (a loop's cycles), at most ``MAX_KEPT``, the
    oldest that may not be bases let go first, then the oldest bases. The others' records are
    let go: where nothing repeats, memory holds a few."""
    keep = [i for i, c in enumerate(chunks) if c.get("offered") or i >= len(chunks) - RECENT]
    older = keep[:-RECENT]
    drop = [i for i in older if not chunks[i].get("certain")] + [i for i in older if chunks[i].get("certain")]
    gone = set(drop[:max(len(keep) - MAX_KEPT, 0)])
    return [chunks[i] for i in keep if i not in gone]


def covering(offers: list, usable=lambda base: True) -> list:
    """Of ``offers`` ((base, which probe frames it repeats), best first), up to ``CANDIDATES``
    that together repeat the most probe frames, each next one for those the earlier miss (of
    equals, the earlier offered), skipping those that are not ``usable`` (asked only of a
    chunk about to be taken: asking waits until that chunk is coded)."""
    taken, skipped = [], set()
    missed = set(range(len(offers[0][1]))) if offers else set()
    while len(taken) < CANDIDATES:
        gains = [(sum(offers[i][1][k] for k in missed), -i) for i in range(len(offers))
                 if i not in skipped and i not in taken]
        if not gains or max(gains)[0] == 0:
            break
        i = -max(gains)[1]
        if not usable(offers[i][0]):
            skipped.add(i)
            continue
        taken.append(i)
        missed -= {k for k, r in enumerate(offers[i][1]) if r}
    return [offers[i][0] for i in taken]


def choose(bases: list, firsts: list, first: int, frames: list, tolerance: float | None):
    """Per frame of the chunk of ``frames`` from track frame ``first`` on, (base, index in it)
    of the frame it is coded against, among the decoded frames of ``bases`` (in track order;
    ``firsts``: each one's first track frame) ``MIN_GAP`` or more before it: the one its
    sampled vertices match best, or the track frame after the previous frame's when that
    matches as well; None when the frames repeat theirs on average less than ``OFFER_SHARE``."""
    pick = sample(bases[0].shape[1], CHOICE_VERTICES)
    rows = [(b, k) for b, base in enumerate(bases) for k in range(len(base))]
    track = np.array([firsts[b] + k for b, k in rows])
    row_of = {int(f): r for r, f in enumerate(track)}
    ref = np.concatenate([np.asarray(base)[:, pick] for base in bases])
    chosen, shares = [], []
    for i, frame in enumerate(frames):
        share = within(ref, np.asarray(frame)[pick][None], tolerance)
        share[track > first + i - MIN_GAP] = 0.0  # a continuation, not a repeat
        best = int(share.argmax())
        if chosen:
            b, k = rows[chosen[-1]]
            after = row_of.get(firsts[b] + k + 1)
            if after is not None and track[after] <= first + i - MIN_GAP and share[after] >= share[best]:
                best = after
        chosen.append(best)
        shares.append(float(share[best]))
    return [rows[r] for r in chosen] if np.mean(shares) >= OFFER_SHARE else None


_lock = threading.Lock()  # offered chunks coded by worker threads share their bases' decoding
KEEP_DECODED = CANDIDATES + 1  # bases whose decoded frames stay for the next offered chunks


def _record(base: dict) -> tuple:
    """(expanded metadata, body) of an earlier chunk's record, expanded once: waited for
    outside the lock (the chunk may be an offered one, still being coded)."""
    if "record" not in base:
        result = base["result"]
        meta, body = (result.result() if hasattr(result, "result") else result)[:2]
        base["record"] = (expand_chunk_meta(meta), body)  # (two threads may both: the same value)
    return base["record"]


def is_base(base: dict) -> bool:
    """Whether an earlier chunk (its dict) is coded on its own: a chunk may be coded against it."""
    from pipeline.chunk import references_others
    if "base" not in base:
        base["base"] = not references_others(_record(base)[0])
    return base["base"]


def decoded_bases() -> collections.OrderedDict:
    """What a track's offered chunks share: the bases whose decoded frames are kept (by id,
    the latest used last)."""
    return collections.OrderedDict()


def base_frames(base: dict, forest, decoded: collections.OrderedDict) -> np.ndarray:
    """(M, V, 3) float32: a base's frames as the reader decodes them, decoded once for the
    chunks offered it in a row (``base``: the dict the encoder hands to each of them; the
    latest ``KEEP_DECODED`` bases of ``decoded``, the track's ``decoded_bases``, keep theirs)."""
    from pipeline.chunk import decode_chunk
    meta, body = _record(base)
    with _lock:
        frames = base.get("frames")
        if frames is not None:
            decoded.move_to_end(id(base))
        else:
            frames = base["frames"] = decode_chunk(meta, body, forest)
            decoded[id(base)] = base
            while len(decoded) > KEEP_DECODED:
                decoded.popitem(last=False)[1].pop("frames")  # decoded again if offered again
        return frames
