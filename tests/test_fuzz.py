"""Structure-aware fuzzing of the container reader (hypothesis): every mutated file ends in a
typed error or in frames equal to the original's; never a crash or a wrong frame."""
import random

import pytest
from hypothesis import given, settings, strategies as st

from conftest import SAMPLE
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.fuzzing import MUTATIONS, check, mutate, records, reference_frames

@pytest.fixture(scope="module")
def original(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("fz") / "w.animz")
    encode_file(SAMPLE, path, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    data = open(path, "rb").read()
    return path, data, records(data, path), reference_frames(path)


def test_mutated_containers_never_crash_or_lie(original, tmp_path):
    """400 mutations; each is checked, and the run counts what they ended in (some must be errors)."""
    path, data, spans, reference = original
    cases = {"ok": 0, "error": 0}

    @settings(max_examples=400, deadline=None, database=None)
    @given(kind=st.sampled_from(MUTATIONS), seed=st.integers(0, 2**32 - 1))
    def mutated(kind, seed):
        bad = mutate(data, spans, random.Random(seed), kind)
        target = tmp_path / "m.animz"
        target.write_bytes(bad)
        cases[check(str(target), reference)] += 1

    mutated()
    assert sum(cases.values()) >= 400 and cases["error"] > 0, cases
