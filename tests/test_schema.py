"""The reader's schema check (pipeline.schema.check, no jsonschema) gives jsonschema's verdicts."""
import copy
import json
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import SAMPLE
from pipeline.encoder import EncodeOptions, encode_file
from pipeline.schema import check, validate
from stages.errors import FormatError

JSON = st.recursive(st.none() | st.booleans() | st.integers(-3, 5000) | st.floats(-2.0, 1e3) |
                    st.sampled_from(["", "/a", "animz", "x" * 40, "0123456789abcdef" * 2, "forest", "mean",
                                     "animz.predict.affine", "inter", "key"]),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(
                        ["id", "step", "order", "a_bits", "mode", "lossless", "tolerance", "path", "frames"]),
                        inner, max_size=3), max_leaves=6)


@pytest.fixture(scope="module")
def metadata(tmp_path_factory):
    """Real metadata of every kind the reader checks, from an encoded file."""
    import pipeline
    from pipeline.container import KIND_CHUNK, KIND_TOPOLOGY
    path = str(tmp_path_factory.mktemp("sc") / "w.animz")
    encode_file(SAMPLE, path, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    with pipeline.open(path) as r:
        f = r._file
        out = [("header", f.header), ("index", f.index_meta)]
        out += [("chunk", ref.meta) for ref in f.records if ref.kind == KIND_CHUNK][:3]
        out += [("topology", ref.meta) for ref in f.records if ref.kind == KIND_TOPOLOGY][:1]
    return path, out


def verdict(fn, instance, name):
    try:
        fn(instance, name, "m")
        return True
    except FormatError:
        return False


def paths(value, at=()):
    """Every location inside a JSON value."""
    yield at
    if isinstance(value, dict):
        for k, v in value.items():
            yield from paths(v, at + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value[:6]):
            yield from paths(v, at + (i,))


def test_real_metadata_passes_both(metadata):
    _, items = metadata
    assert {name for name, _ in items} == {"header", "index", "chunk", "topology"}
    for name, meta in items:
        assert verdict(check, meta, name) and verdict(validate, meta, name), name


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), action=st.sampled_from(["replace", "delete", "add"]), value=JSON)
def test_mutated_metadata_same_verdict(metadata, data, action, value):
    _, items = metadata
    name, meta = data.draw(st.sampled_from(items))
    meta = copy.deepcopy(meta)
    where = data.draw(st.sampled_from(list(paths(meta))))
    parent = meta
    for step in where[:-1]:
        parent = parent[step]
    if not where:
        meta = value
    elif action == "replace":
        parent[where[-1]] = value
    elif action == "delete":
        del parent[where[-1]]
    elif isinstance(parent[where[-1]], dict):
        parent[where[-1]][data.draw(st.sampled_from(["id", "mode", "extra", "step"]))] = value
    else:
        parent[where[-1]] = [value, value] if data.draw(st.booleans()) else value
    assert verdict(check, meta, name) == verdict(validate, meta, name), json.dumps(meta)[:300]


def test_check_names_the_violation(metadata):
    chunk = copy.deepcopy(next(meta for name, meta in metadata[1] if name == "chunk"))
    chunk["streams"][1]["name"] = "Not A Name"  # format 1.1: the alternative that gets furthest is reported
    with pytest.raises(FormatError, match="chunk: streams/1/name: 'Not A Name' violates pattern"):
        check(chunk, "chunk", "chunk")
    chunk = copy.deepcopy(next(meta for name, meta in metadata[1] if name == "chunk"))
    chunk["quantizer"] = {"id": "animz.quantize.uniform", "step": 1.0}  # a 1.0 role slot in a 1.1 chunk
    with pytest.raises(FormatError, match="chunk: [(]top[)]: matches 0 of the 2 allowed forms"):
        check(chunk, "chunk", "chunk")
    with pytest.raises(FormatError, match="header: tracks/0/path"):
        check({"format": "animz", "format_version": [1, 0], "writer": "w", "mode": {"lossless": True},
               "pipeline": [], "tracks": [{"path": "no-slash", "frames": 1}]}, "header", "header")


def test_keywords_of_the_chain_schemas_give_jsonschemas_verdicts(metadata):
    """anyOf / not (a 1.1 chunk holds no 1.0 role slot), minLength (asset names), type lists."""
    chunk = next(meta for name, meta in metadata[1] if name == "chunk")
    asset = {"name": "tex/a.png", "source": "/src/tex/a.png", "bytes": 3, "sha256": "0" * 64}
    cases = [("chunk", chunk, True), ("chunk", {**chunk, "mode": "interpolate"}, False),
             ("chunk", {**chunk, "layout": {}}, False), ("asset", asset, True), ("asset", {**asset, "name": ""}, False),
             ("asset", {**asset, "source": ""}, False)]
    for name, meta, ok in cases:
        assert verdict(check, meta, name) == verdict(validate, meta, name) == ok, (name, meta)


def test_check_refuses_an_unknown_keyword():
    from pipeline.schema import _violation
    with pytest.raises(ValueError, match="not supported"):
        _violation(1, {"multipleOf": 2}, {}, ())


def test_reading_does_not_import_jsonschema(metadata):
    path, _ = metadata
    code = ("import sys, pipeline; r = pipeline.open(%r); r.frame(r.times(r.tracks[0])[-1], r.tracks[0]); "
            "print('jsonschema' in sys.modules, 'scipy' in sys.modules)" % path)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"], out


def test_attribute_metadata_gives_jsonschemas_verdicts(tmp_path):
    """Attribute tracks' header entries (a bound has exactly one key: min/maxProperties) and
    attribute chunks: the reader's checker and jsonschema agree, both ways."""
    import pipeline
    from pipeline.container import KIND_ATTRIBUTE
    from production_attrs import write_attrs_stage
    src, dst = str(tmp_path / "a.usdc"), str(tmp_path / "a.animz")
    write_attrs_stage(src, n=6, frames=4)
    encode_file(src, dst, EncodeOptions(relative_tolerance=1e-3))
    with pipeline.open(dst) as r:
        header = r._file.header
        chunk = next(ref.meta for ref in r._file.records if ref.kind == KIND_ATTRIBUTE)
    entry = next(i for i, t in enumerate(header["tracks"]) if "kind" in t)

    def with_bound(bound):
        tracks = [dict(t) for t in header["tracks"]]
        tracks[entry]["bound"] = bound
        return {**header, "tracks": tracks}
    cases = [("header", header, True), ("header", with_bound({}), False),
             ("header", with_bound({"lossless": True, "tolerance": 1.0}), False),
             ("attribute", chunk, True), ("attribute", {**chunk, "count": "4"}, False)]
    for name, meta, ok in cases:
        assert verdict(check, meta, name) == verdict(validate, meta, name) == ok, (name, meta)
