"""Compact chunk metadata (format 1.1): written small, read back as the full form; 1.0 unchanged."""
import json

import numpy as np
import pytest

import pipeline
from pipeline import chunkmeta
from pipeline.container import KIND_CHUNK, ContainerFile
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.schema import validate
from stages.errors import FormatError

FULL = {"track": 0, "topology": 0, "topology_digest": "0" * 32, "first": 0, "count": 4, "vertices": 3,
        "times": [1001.0, 1002.0, 1003.0, 1004.0],
        "quantizer": {"id": "animz.quantize.uniform", "step": 0.01}, **chunkmeta.DEFAULTS}


@pytest.mark.parametrize("times", [[1001.0, 1002.0, 1003.0, 1004.0], [0.0, 0.1, 0.2, 0.3], [0.0, 1.0, 3.0, 4.0],
                                   [5.0], [5.0, 7.5]])
def test_compact_then_expand_gives_the_full_metadata_back(times):
    full = {**FULL, "count": len(times), "times": times}
    small = chunkmeta.compact(full)
    assert set(chunkmeta.DEFAULTS).isdisjoint(small)
    back = chunkmeta.expand(json.loads(json.dumps(small)))
    assert back.pop("compact") == 1 and back == full  # times exactly, bit for bit
    validate({**back, "compact": 1}, "chunk", "chunk")


def test_uniform_times_become_a_range_and_others_stay_listed():
    assert "time_range" in chunkmeta.compact(FULL) and "times" not in chunkmeta.compact(FULL)
    irregular = {**FULL, "times": [0.0, 0.1, 0.2, 0.30000000000000004 + 1e-9]}
    assert chunkmeta.compact(irregular)["times"] == irregular["times"]


def test_a_chunk_without_the_mark_is_read_as_written():
    plain = {k: v for k, v in FULL.items() if k != "temporal"}
    assert chunkmeta.expand(plain) is plain  # format 1.0: nothing filled in


@pytest.mark.parametrize("bad", [{"time_range": [0.0]}, {"time_range": [0.0, "x"]}, {"time_range": [0, 1], "count": 10 ** 9}])
def test_a_malformed_range_is_refused_by_the_schema(bad):
    small = {**chunkmeta.compact(FULL), **bad}
    with pytest.raises(FormatError):
        validate(chunkmeta.expand(small), "chunk", "chunk")


def test_files_store_compact_chunks_and_read_full_ones(tmp_path, stage_path):
    dst = str(tmp_path / "c.animz")
    encode_file(stage_path, dst, EncodeOptions(relative_tolerance=1e-3))
    raw = open(dst, "rb").read()
    with ContainerFile(dst) as f:
        assert f.header["format_version"] == [1, 1]
        chunks = [r for r in f.records if r.kind == KIND_CHUNK]
        stored = [json.loads(raw[r.offset + 24:r.body_offset]) for r in chunks]
        assert all(s["compact"] == 1 and "times" not in s for s in stored)
        assert all(len(r.meta["times"]) == r.meta["count"] and "intra" in r.meta for r in chunks)
    with pipeline.open(dst) as r:
        assert np.array_equal(r.times(r.tracks[0]), np.arange(1.0, 41.0))
