"""Structure-aware mutations of .animz files, and the oracle every mutated file must satisfy:
opening and reading it either raises an AnimzError or returns frames equal to the original's."""
from __future__ import annotations

import random
import struct
import zlib

import numpy as np

from pipeline.container import ContainerFile, encode_record

MUTATIONS = ("flip", "truncate", "duplicate", "swap", "lie-length", "lie-meta", "insert", "zero-run")
FOREST_MUTATIONS = ("lie-forest", "forest-value")  # topology records with a stored forest (format 1.2)
CORNERS_MUTATIONS = ("lie-corners", "corners-value")  # topology records of corner copies (format 1.6)


def records(data: bytes, path: str):
    with ContainerFile(path) as f:
        return [(r.offset, r.end, r.kind, r.meta) for r in f.records]


def mutate(data: bytes, spans: list, rng: random.Random, kind: str) -> bytes:
    b = bytearray(data)
    if kind == "flip":
        for _ in range(rng.choice([1, 2, 4, 16])):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        del b[rng.randrange(len(b)):]
    elif kind == "insert":
        pos = rng.randrange(len(b))
        b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
    elif kind == "zero-run":
        pos = rng.randrange(len(b))
        b[pos:pos + rng.randrange(1, 200)] = bytes(min(200, len(b) - pos))
    elif spans:
        i, j = rng.randrange(len(spans)), rng.randrange(len(spans))
        (s0, e0, kind0, meta0), (_, e1, _, _) = spans[i], spans[j]
        if kind == "duplicate":
            b[e1:e1] = data[s0:e0]
        elif kind == "swap" and i != j:
            lo, hi = sorted([spans[i], spans[j]])
            b = bytearray(data[:lo[0]] + data[hi[0]:hi[1]] + data[lo[1]:hi[0]] + data[lo[0]:lo[1]] + data[hi[1]:])
        elif kind == "lie-length":
            struct.pack_into("<Q", b, s0 + 12, rng.choice([2**63 - 1, 2**40, len(data) * 2, 0]))
            struct.pack_into("<I", b, s0 + 20, zlib.crc32(bytes(b[s0:s0 + 20])))
        elif kind == "lie-meta":
            meta = dict(meta0)
            key = rng.choice(sorted(meta))
            meta[key] = rng.choice([10**12, -1, 0, 4096, "x", None, [], {"id": "animz.nope"}, 2**31])
            body = data[s0 + 24 + struct.unpack_from("<I", data, s0 + 8)[0]:e0 - 4]
            b = bytearray(data[:s0] + encode_record(kind0, meta, body) + data[e0:])
    return bytes(b)


def _topology_span(data: bytes, spans: list, rng: random.Random, key: str):
    """(start, end, meta, body) of a random topology record whose metadata has ``key``."""
    from pipeline.container import KIND_TOPOLOGY
    found = [(s0, e0, meta) for s0, e0, kind, meta in spans if kind == KIND_TOPOLOGY and key in meta]
    s0, e0, meta = rng.choice(found)
    return s0, e0, meta, data[s0 + 24 + struct.unpack_from("<I", data, s0 + 8)[0]:e0 - 4]


def mutate_forest(data: bytes, spans: list, rng: random.Random, kind: str) -> bytes:
    """A topology record's stored forest rewritten with a valid checksum: a metadata value that
    lies ("lie-forest"), or one integer of its stream changed ("forest-value")."""
    from pipeline.container import KIND_TOPOLOGY
    from stages.entropy import ZstdResidualCodec
    s0, e0, meta, body = _topology_span(data, spans, rng, "forest")
    meta, forest = dict(meta), dict(meta["forest"])
    if kind == "lie-forest":
        key = rng.choice(sorted(forest))
        forest[key] = rng.choice([forest[key] + 1, forest[key] - 1, forest["vertices"] + 1, len(body), 0, -1,
                                  2**31, 10**9, 2**62, 1.5, True, None, "x"])
    else:
        codec, size = ZstdResidualCodec(19), forest["bytes"]
        values = codec.decode(body[len(body) - size:], None, (forest["levels"] + 2 * forest["vertices"],)).copy()
        i = rng.randrange(values.size)
        values[i] = rng.choice([values[i] + 1, values[i] - 1, 0, -1, 2**62, -2**62, 2**63 - 1, -2**63, forest["vertices"]])
        stream = codec.encode(values)
        body, forest["bytes"] = body[:len(body) - size] + stream, len(stream)
    meta["forest"] = forest
    return data[:s0] + encode_record(KIND_TOPOLOGY, meta, body) + data[e0:]


def mutate_corners(data: bytes, spans: list, rng: random.Random, kind: str) -> bytes:
    """A topology record of corner copies rewritten with a valid checksum (its digest left as
    it was): its first stream's length lying ("lie-corners"), or one integer of either stream
    changed ("corners-value": a count, a symbol or an explicit delta)."""
    from pipeline.container import KIND_TOPOLOGY
    from stages.entropy import ZstdResidualCodec
    s0, e0, meta, body = _topology_span(data, spans, rng, "corners")
    meta, size = dict(meta), meta["corners"]["bytes"]
    if kind == "lie-corners":
        meta["corners"] = {"bytes": rng.choice([size + 1, size - 1, len(body), 1, 0, -1, 2**62, 1.5, None, "x"])}
    else:
        codec = ZstdResidualCodec(19)
        end = len(body) - meta["forest"]["bytes"] if "forest" in meta else len(body)
        head = codec.decode(body[:size], None, (meta["faces"] + meta["indices"],)).copy()
        explicit = int(np.count_nonzero(head[meta["faces"]:] == 0))
        tail = codec.decode(body[size:end], None, (explicit,)).copy()
        values = rng.choice([v for v in (head, tail) if v.size])
        i = rng.randrange(values.size)
        values[i] = rng.choice([values[i] + 1, values[i] - 1, 0, -1, 1, 2**62, -2**62, 2**63 - 1, -2**63,
                                meta["indices"], 2**31])
        first = codec.encode(head)
        body = first + codec.encode(tail) + body[end:]
        meta["corners"] = {"bytes": len(first)}
    return data[:s0] + encode_record(KIND_TOPOLOGY, meta, body) + data[e0:]


def check(path: str, reference: dict) -> str:
    """'error' (typed), 'ok' (all frames right), or raises AssertionError on a wrong frame."""
    import pipeline
    from stages.errors import AnimzError
    try:
        with pipeline.open(path) as reader:
            for track in reader.tracks:
                for t in reader.times(track):
                    try:
                        pts = reader.frame(t, track=track)
                    except AnimzError:
                        continue
                    want = reference.get(track, {}).get(float(t))
                    assert want is not None and np.array_equal(pts, want), f"wrong frame {track} t={t}"
        return "ok"
    except AnimzError:
        return "error"


def reference_frames(path: str) -> dict:
    import pipeline
    with pipeline.open(path) as r:
        return {tr: {float(t): p for t, p in r.frames(track=tr)} for tr in r.tracks}
