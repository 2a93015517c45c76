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


@pytest.fixture(scope="module")
def stored_forest_file(tmp_path_factory):
    """The sample encoded with its forests stored (the threshold lowered to every mesh)."""
    import pipeline.topology as topology_mod
    path = str(tmp_path_factory.mktemp("fzf") / "w.animz")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(topology_mod, "STORED_FOREST_VERTICES", 1)
        encode_file(SAMPLE, path, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    data = open(path, "rb").read()
    return path, data, records(data, path), reference_frames(path)


def test_mutated_stored_forests_never_crash_or_lie_unreported(stored_forest_file, tmp_path):
    """Forest metadata that lies and forest streams with one integer changed (checksums valid,
    so only the reader's checks stand between them and the kernels), native and numpy: a typed
    error or the original frames; a changed stream that is still a forest (two roots
    exchanged) may decode other frames, and then `animz verify` must report it."""
    import pipeline
    from pipeline.fuzzing import FOREST_MUTATIONS, mutate_forest
    from stages import native
    path, data, spans, reference = stored_forest_file
    assert any("forest" in meta for _, _, _, meta in spans)
    cases = {"ok": 0, "error": 0, "reported": 0}
    lib = native._lib

    @settings(max_examples=150, deadline=None, database=None)
    @given(kind=st.sampled_from(FOREST_MUTATIONS), seed=st.integers(0, 2**32 - 1), numpy=st.booleans())
    def mutated(kind, seed, numpy):
        target = tmp_path / "m.animz"
        target.write_bytes(mutate_forest(data, spans, random.Random(seed), kind))
        native._lib = None if numpy else lib
        try:
            cases[check(str(target), reference)] += 1
        except AssertionError:
            with pipeline.open(str(target)) as r:
                assert r.stored_forest_problems(), "a wrong frame that verify does not report"
            cases["reported"] += 1
        finally:
            native._lib = lib

    mutated()
    assert cases["error"] > 0, cases


@pytest.fixture(scope="module")
def corners_file(tmp_path_factory):
    """A mesh numbered at random (its faces coded as corner copies), its forest stored too."""
    import pipeline.topology as topology_mod
    from helpers import shuffled_stage
    work = tmp_path_factory.mktemp("fzc")
    path = str(work / "c.animz")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(topology_mod, "STORED_FOREST_VERTICES", 1)
        encode_file(shuffled_stage(str(work / "s.usdc"), nx=12, ny=9, frames=6), path,
                    EncodeOptions(relative_tolerance=1e-3, max_interval=4))
    data = open(path, "rb").read()
    return path, data, records(data, path), reference_frames(path)


def test_mutated_corner_copies_never_crash_or_lie(corners_file, tmp_path):
    """Corner-copy records whose length lies or with one integer changed (checksums valid):
    a typed error or the original frames, through the faces (``topology``) as well."""
    import pipeline
    from pipeline.fuzzing import CORNERS_MUTATIONS, mutate_corners
    from stages.errors import AnimzError
    path, data, spans, reference = corners_file
    assert any("corners" in meta for _, _, _, meta in spans)
    cases = {"ok": 0, "error": 0}

    @settings(max_examples=150, deadline=None, database=None)
    @given(kind=st.sampled_from(CORNERS_MUTATIONS), seed=st.integers(0, 2**32 - 1))
    def mutated(kind, seed):
        target = tmp_path / "m.animz"
        target.write_bytes(mutate_corners(data, spans, random.Random(seed), kind))
        cases[check(str(target), reference)] += 1
        try:
            with pipeline.open(str(target)) as r:
                r.topology(r.times()[0])
        except AnimzError:
            pass

    mutated()
    assert cases["error"] > 0, cases
