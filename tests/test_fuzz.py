"""Structure-aware fuzzing of the container reader (hypothesis): every mutated file ends in a
typed error or in frames equal to the original's; never a crash or a wrong frame."""
import random

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import SAMPLE
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.fuzzing import MUTATIONS, check, mutate, records, reference_frames

CASES = {"ok": 0, "error": 0}


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("fz") / "w.animz")
    encode_file(SAMPLE, path, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    data = open(path, "rb").read()
    return path, data, records(data, path), reference_frames(path)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(MUTATIONS), seed=st.integers(0, 2**32 - 1))
def test_mutated_containers_never_crash_or_lie(original, tmp_path, kind, seed):
    path, data, spans, reference = original
    bad = mutate(data, spans, random.Random(seed), kind)
    target = tmp_path / "m.animz"
    target.write_bytes(bad)
    CASES[check(str(target), reference)] += 1


def test_fuzz_cases_were_run():
    assert sum(CASES.values()) >= 400 and CASES["error"] > 0, CASES
