"""Container robustness: truncation, corruption, lying lengths, growing files, atomic output."""
import os
import random
import struct
import zlib

import numpy as np
import pytest

import pipeline
from conftest import SAMPLE
from pipeline.container import KIND_CHUNK, ContainerFile, encode_record
from pipeline.encoder import EncodeOptions, encode_file
from stages.errors import AnimzError, CorruptChunkError, FormatError


@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    d = tmp_path_factory.mktemp("c")
    dst = str(d / "w.animz")
    encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3, max_interval=10))
    reader = pipeline.open(dst)
    reference = {track: dict(reader.frames(track=track)) for track in reader.tracks}
    return dst, open(dst, "rb").read(), reference


def chunk_spans(path):
    with ContainerFile(path) as f:
        return [(r.offset, r.end, r.meta["track"], r.meta["times"]) for r in f.records if r.kind == KIND_CHUNK]


def test_truncated_file_decodes_exactly_the_complete_chunks(encoded, tmp_path):
    dst, data, reference = encoded
    spans = chunk_spans(dst)
    cut_points = sorted({s for s, _, _, _ in spans} | {e for _, e, _, _ in spans} |
                        set(random.Random(7).sample(range(len(data)), 60)))
    for cut in cut_points:
        path = str(tmp_path / "cut.animz")
        with open(path, "wb") as fh:
            fh.write(data[:cut])
        try:
            reader = pipeline.open(path)
        except AnimzError:
            assert cut <= spans[0][0], f"cut at {cut} lost the header"
            continue
        expected = {(tr, t) for _, end, tr, times in spans if end <= cut for t in times}
        got = set()
        for tid, track in enumerate(reader.tracks):
            for t, pts in reader.frames(track=track):
                assert np.array_equal(pts, reference[track][t])
                got.add((tid, t))
        assert got == expected, f"cut at {cut}"
        assert reader.complete == (cut == len(data))


def test_corrupted_chunk_is_reported_and_others_still_decode(encoded, tmp_path):
    dst, data, reference = encoded
    start, end, track, times = chunk_spans(dst)[2]
    bad = bytearray(data)
    bad[end - 10] ^= 0x40  # inside the body
    path = str(tmp_path / "bad.animz")
    open(path, "wb").write(bytes(bad))
    reader = pipeline.open(path)
    name = reader.tracks[track]
    with pytest.raises(CorruptChunkError, match="checksum") as info:
        reader.frame(times[0], track=name)
    assert info.value.track == track
    other = chunk_spans(dst)[3]
    assert np.array_equal(reader.frame(other[3][0], track=reader.tracks[other[2]]),
                          reference[reader.tracks[other[2]]][other[3][0]])
    from pipeline.chunk import referenced_frames
    from pipeline.inspect import verify_file
    report = verify_file(path)
    with ContainerFile(dst) as f:  # chunks coded against the damaged one's frames (format 1.5) fail with it
        chunks = [r.meta for r in f.records if r.kind == KIND_CHUNK]
        damaged = range(chunks[2]["first"], chunks[2]["first"] + chunks[2]["count"])
        against = [m for m in chunks if m["track"] == track and set(referenced_frames(m)) & set(damaged)]
    assert len(report["bad"]) == 1 + len(against) and "checksum" in report["bad"][0]
    assert all("whose chunk does not decode" in line for line in report["bad"][1:])


def test_random_bit_flips_never_give_wrong_frames(encoded, tmp_path):
    dst, data, reference = encoded
    rng = random.Random(11)
    path = str(tmp_path / "flip.animz")
    from pipeline.fuzzing import check
    outcomes = set()
    for case in range(150):
        bad = bytearray(data)
        for _ in range(rng.choice([1, 1, 2, 8])):
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
        open(path, "wb").write(bytes(bad))
        outcomes.add(check(path, reference))  # raises AssertionError on a wrong frame
    assert "error" in outcomes


def test_lying_lengths_are_caught_before_allocation(tmp_path):
    rec = bytearray(encode_record(KIND_CHUNK, {"track": 0}, b"x" * 10))
    struct.pack_into("<Q", rec, 12, 2**60)  # body length, without fixing the head crc
    from pipeline.container import encode_file_header
    path = str(tmp_path / "lie.animz")
    with open(path, "wb") as fh:
        fh.write(encode_file_header({"format": "animz"}) + bytes(rec))
    with ContainerFile(path) as f:
        assert f.records == [] and f.damage
    struct.pack_into("<I", rec, 20, zlib.crc32(bytes(rec[:20])))  # now the head crc agrees
    with open(path, "wb") as fh:
        fh.write(encode_file_header({"format": "animz"}) + bytes(rec))
    with ContainerFile(path) as f:
        assert f.records == [] and any("past the end" in d for d in f.damage)


def test_not_an_animz_file(tmp_path):
    p = tmp_path / "x.animz"
    p.write_bytes(b"hello world, definitely not a container" * 3)
    with pytest.raises(FormatError, match="not an .animz file"):
        pipeline.open(str(p))
    p.write_bytes(b"")
    with pytest.raises(FormatError):
        pipeline.open(str(p))


def test_duplicated_chunk_is_refused(encoded, tmp_path):
    dst, data, _ = encoded
    start, end, _, _ = chunk_spans(dst)[1]
    spans = chunk_spans(dst)
    last_end = spans[-1][1]
    doubled = data[:last_end] + data[start:end]  # no index: forces the scanning path
    path = str(tmp_path / "dup.animz")
    open(path, "wb").write(doubled)
    with pytest.raises(FormatError, match="duplicated"):
        pipeline.open(path)


def test_growing_file_is_readable_while_written(tmp_path):
    dst = str(tmp_path / "w.animz")
    encode_file(SAMPLE, dst, EncodeOptions(relative_tolerance=1e-3, max_interval=10))
    data = open(dst, "rb").read()
    spans = chunk_spans(dst)
    partial = str(tmp_path / "growing.animz")
    with open(partial, "wb") as fh:
        fh.write(data[:spans[3][1]])
        fh.flush()
        r = pipeline.open(partial)
        assert not r.complete and len(r.chunks(r.tracks[spans[0][2]])) >= 1
        fh.write(data[spans[3][1]:])
    assert pipeline.open(partial).complete


def test_interrupted_encode_leaves_no_output(tmp_path, monkeypatch):
    import pipeline.encoder as enc
    dst = str(tmp_path / "x.animz")

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(enc, "code_chunk", boom)
    with pytest.raises(KeyboardInterrupt):
        encode_file(SAMPLE, dst, EncodeOptions())
    assert os.listdir(tmp_path) == []


def test_schemas_are_valid():
    """Every schema under schemas/ is a valid JSON Schema (the runtime skips this check)."""
    import glob
    import json
    import jsonschema
    paths = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "schemas", "*.schema.json")))
    assert len(paths) >= 6
    for path in paths:
        with open(path) as fh:
            schema = json.load(fh)
        jsonschema.validators.validator_for(schema).check_schema(schema)


def test_a_truncated_file_decodes_to_a_stage_of_its_whole_chunks(encoded, tmp_path):
    """A track whose topology record is there but no chunk yet (cut before its first chunk):
    the decode writes the other frames (it stopped on an IndexError)."""
    from pipeline.usdio import write_decoded_stage
    dst, data, _ = encoded
    spans = chunk_spans(dst)
    for cut in sorted({s for s, _, _, _ in spans}):
        path, out = str(tmp_path / "cut.animz"), str(tmp_path / f"cut{cut}.usda")
        with open(path, "wb") as fh:
            fh.write(data[:cut])
        with pipeline.open(path) as reader:
            written = write_decoded_stage(reader, out)
        assert written == sum(len(times) for _, end, _, times in spans if end <= cut)
