"""Small chunk metadata (format 1.1): written without default parameters and with a time range,
read back as the full descriptors; 1.0 role slots untouched."""
import json

import numpy as np
import pytest

import pipeline
from pipeline import chunk, chunkmeta
from pipeline.choices import EFFORTS
from pipeline.container import KIND_CHUNK, ContainerFile
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.schema import validate
from stages.errors import FormatError

ENTROPY = {"id": "animz.entropy.zstd-planes", "level": 19, "long_distance": False}
LAYOUT = {"id": "animz.layout.transpose", "vertices": "native", "axes": "fva"}
FULL = {"track": 0, "topology": 0, "topology_digest": "0" * 32, "first": 0, "count": 4, "vertices": 3,
        "times": [1001.0, 1002.0, 1003.0, 1004.0],
        "streams": [{"name": "inter", "shape": [4, 3, 3],
                     "codecs": [{"id": "animz.quantize.uniform", "step": 0.01},
                                {"id": "animz.predict.temporal", "order": 1},
                                {"id": "animz.predict.spatial", "mode": "none"}, LAYOUT, ENTROPY]},
                    {"name": "key", "shape": [1, 3, 3], "codecs": [{"id": "animz.intra.none"}, LAYOUT, ENTROPY]}]}


@pytest.mark.parametrize("times", [[1001.0, 1002.0, 1003.0, 1004.0], [0.0, 0.1, 0.2, 0.3], [0.0, 1.0, 3.0, 4.0],
                                   [5.0], [5.0, 7.5]])
def test_compact_then_expand_gives_the_full_metadata_back(times):
    full = {**FULL, "count": len(times), "times": times}
    small = chunkmeta.compact(full)
    assert small["streams"][1]["codecs"][1:] == [{"id": "layout.transpose"}, {"id": "entropy.zstd-planes"}]
    assert small["streams"][0]["codecs"][2] == {"id": "predict.spatial", "mode": "none"}  # not the default
    assert len(json.dumps(small)) < len(json.dumps(full))
    validate(small, "chunk", "chunk")
    back = chunkmeta.expand(json.loads(json.dumps(small)))
    assert back == full  # times exactly, bit for bit
    validate(back, "chunk", "chunk")


def test_uniform_times_become_a_range_and_others_stay_listed():
    assert "time_range" in chunkmeta.compact(FULL) and "times" not in chunkmeta.compact(FULL)
    irregular = {**FULL, "times": [0.0, 0.1, 0.2, 0.30000000000000004 + 1e-9]}
    assert chunkmeta.compact(irregular)["times"] == irregular["times"]
    inexact = {**FULL, "times": [0.0, 0.1, 0.2, 0.3]}  # 0.1 * 3 != 0.3 in float64
    assert chunkmeta.compact(inexact)["times"] == inexact["times"]


def test_role_slot_chunks_are_read_as_written():
    v10 = {**{k: v for k, v in FULL.items() if k != "streams"}, "streams": ["key", "inter"],
           "layout": {"id": "animz.layout.transpose"}, "time_range": [0, 1]}
    assert chunkmeta.expand(v10) is v10  # format 1.0: nothing filled in


@pytest.mark.parametrize("bad", [{"time_range": [0.0]}, {"time_range": [0.0, "x"]}, {"time_range": [0, 1], "count": 10 ** 9}])
def test_a_malformed_range_is_refused_by_the_schema(bad):
    small = {**chunkmeta.compact(FULL), **bad}
    with pytest.raises(FormatError):
        validate(chunkmeta.expand(small), "chunk", "chunk")


def test_an_unknown_or_bad_codec_is_left_for_the_runner():
    odd = [{"id": "animz.no-such-codec", "x": 1}, {"id": "animz.predict.temporal", "order": 7}]
    meta = {**FULL, "streams": [{**FULL["streams"][0], "codecs": odd}]}
    assert chunkmeta.expand(meta)["streams"][0]["codecs"] == odd


def test_files_store_small_chunks_and_read_full_ones(tmp_path, stage_path):
    dst = str(tmp_path / "c.animz")
    encode_file(stage_path, dst, EncodeOptions(relative_tolerance=1e-3))
    raw = open(dst, "rb").read()
    with ContainerFile(dst) as f:
        assert f.header["format_version"] == [1, 6]
        chunks = [r for r in f.records if r.kind == KIND_CHUNK]
        stored = [json.loads(raw[r.offset + 24:r.body_offset]) for r in chunks]
        assert all("time_range" in s and "times" not in s for s in stored)
        # the entropy codec stored small: short id, long_distance (false, its default) left out,
        # the level only where it is not 19 (the effort's, a small payload's deeper level
        # (chunk.deeper_level), or 19 for a small chunk, left out)
        levels = (EFFORTS["default"], chunk.SMALL_PAYLOAD_LEVEL, 19)
        small = [s["streams"][0]["codecs"][-1] for s in stored]
        assert all(c["id"] in ("entropy.zstd-planes", "entropy.zstd-bitplanes") and set(c) <= {"id", "level"}
                   and c.get("level", 19) in levels and c.get("level") != 19 for c in small)
        assert all(len(r.meta["times"]) == r.meta["count"] for r in chunks)
        full = [r.meta["streams"][0]["codecs"][-1] for r in chunks]
        assert all(c == {**ENTROPY, "id": "animz." + s["id"], "level": s.get("level", 19)} for c, s in zip(full, small))
    with pipeline.open(dst) as r:
        assert np.array_equal(r.times(r.tracks[0]), np.arange(1.0, 41.0))


def test_full_descriptors_are_read_as_they_are(tmp_path, stage_path):
    """What animz 0.2 wrote before descriptors were made small (every parameter, full ids,
    listed times) is what the reader expands small chunks to: it reads unchanged."""
    dst = str(tmp_path / "c.animz")
    encode_file(stage_path, dst, EncodeOptions(relative_tolerance=1e-2))
    with ContainerFile(dst) as f:
        for r in f.records:
            if r.kind == KIND_CHUNK:
                assert chunkmeta.expand(r.meta) == r.meta
                assert all(c["id"].startswith("animz.") for s in r.meta["streams"] for c in s["codecs"])


def test_attribute_chunks_are_stored_small_too(tmp_path):
    from pipeline.container import KIND_ATTRIBUTE
    from production_attrs import write_points_only
    src = write_points_only(str(tmp_path / "p.usdc"), frames=6, count=12, emitted=True)
    dst = str(tmp_path / "p.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    raw = open(dst, "rb").read()
    with ContainerFile(dst) as f:
        records = [r for r in f.records if r.kind == KIND_ATTRIBUTE and r.meta["streams"]]
        assert records
        for r in records:
            stored = json.loads(raw[r.offset + 24:r.body_offset])
            assert not any(c["id"].startswith("animz.") for s in stored["streams"] for c in s["codecs"])
            assert all(c["id"].startswith("animz.") for s in r.meta["streams"] for c in s["codecs"])
            assert len(r.meta["times"]) == r.meta["count"]
