"""Golden files: .animz files written by earlier releases decode bit-identically, forever.

Each folder ``tests/golden/vX.Y`` was written once by ``scripts/make_golden.py`` with the
release that introduced format X.Y, one file per chain kind, with the hashes of its decoded
frames, topologies and attribute samples in ``expected.json``. A change made symmetrically to the encoder and
the decoder (zigzag, plane order, the forest's tie-break) passes every round-trip test but
fails here. Never rewrite these files: a format change adds a new folder beside them.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))

import pipeline  # noqa: E402
from pipeline.inspect import verify_file  # noqa: E402
from stages import native  # noqa: E402
from make_golden import attribute_hashes, digest, frame_hashes, topology_hashes  # noqa: E402

GOLDEN = os.path.join(os.path.dirname(__file__), "golden")
CASES = [(os.path.basename(folder), name, case)
         for folder in sorted(glob.glob(os.path.join(GOLDEN, "v*")))
         for name, case in sorted(json.load(open(os.path.join(folder, "expected.json"))).items())]


def _version(folder: str) -> tuple:
    """(1, 6) of ``v1.6``: folder versions compared as numbers (as strings, v1.10 < v1.6)."""
    return tuple(int(part) for part in folder.lstrip("v").split("."))


def _path(version, case):
    return os.path.join(GOLDEN, version, case["file"])


def test_golden_corpus_covers_every_chain_kind():
    kinds = {(c["temporal"] or {}).get("id", "interpolate") + "/" + str((c["temporal"] or {}).get("order", ""))
             for _, _, case in CASES for c in case["chains"]}
    modes = {(c["spatial"] or {}).get("mode") for _, _, case in CASES for c in case["chains"]}
    layouts = {(c["layout"]["vertices"], c["layout"]["axes"]) for _, _, case in CASES for c in case["chains"]}
    assert {"animz.predict.temporal/1", "animz.predict.temporal/2", "animz.predict.affine/", "interpolate/"} <= kinds
    assert {"none", "parent", "mean"} <= modes
    assert len(layouts) == 6
    assert {"lossless", "fast", "interpolate", "tracks", "topology-change"} <= {n for _, n, _ in CASES}
    assert {"raw-key", "one-frame"} <= {n for v, n, _ in CASES if v == "v1.1"}  # animz.intra.none, one stream


def test_golden_corpus_covers_bit_planes_under_every_predictor():
    """Format 1.3's zstd-bitplanes inter streams, under each temporal predictor and spatial mode,
    lossless, and with a count of integers that is not a multiple of 8."""
    bits = [(c["temporal"] or {}).get("id", "") + "/" + str((c["temporal"] or {}).get("order", "")) + "/" +
            c["spatial"]["mode"] for version, _, case in CASES if _version(version) >= (1, 3) for c in case["chains"]
            if (c.get("entropy") or {}).get("id") == "animz.entropy.zstd-bitplanes"]
    assert {"animz.predict.temporal/1/parent", "animz.predict.temporal/2/mean", "animz.predict.affine//none"} <= set(bits)
    assert {"bitplanes-lossless", "bitplanes-odd"} <= {n for v, n, _ in CASES if v == "v1.3"}


def test_golden_corpus_covers_welded_chunks():
    """Format 1.4's animz.weld under both efforts, affine (labels per welded vertex), the forest
    order of the welded mesh, bit planes, lossless, a stored forest and vector attributes."""
    welded = {n: case for v, n, case in CASES if _version(v) >= (1, 4) and any(c.get("weld") for c in case["chains"])}
    assert {"weld-split", "weld-soup-fast", "weld-affine-mean", "weld-bitplanes-forest-avf", "weld-lossless",
            "weld-stored-forest"} <= set(welded)
    chains = [c for case in welded.values() for c in case["chains"] if c.get("weld")]
    assert {"animz.predict.affine", "animz.predict.temporal"} <= {c["temporal"]["id"] for c in chains if c.get("temporal")}
    assert ("forest", "avf") in {(c["layout"]["vertices"], c["layout"]["axes"]) for c in chains}
    assert "animz.entropy.zstd-bitplanes" in {c["entropy"]["id"] for c in chains}
    welded_attributes = [c for v, n, case in CASES if _version(v) >= (1, 4) for c in case["attribute_chains"]]
    assert ["vector", "animz.weld"] in welded_attributes and ["unit_vector", "animz.weld"] in welded_attributes


def test_golden_corpus_covers_chunks_coded_against_earlier_frames():
    """Format 1.5's animz.reference: an exact and a near loop, lossless, fast, and forced chains
    through each kernel path (delta and velocity, none, parent and mean, bit planes, affine)."""
    cases = {n: case for v, n, case in CASES if _version(v) >= (1, 5) and any(c.get("reference") for c in case["chains"])}
    assert {"reference-loop", "reference-near", "reference-lossless", "reference-fast", "reference-delta-none",
            "reference-velocity-mean", "reference-bitplanes-parent", "reference-affine"} <= set(cases)
    chains = [c for case in cases.values() for c in case["chains"] if c.get("reference")]
    assert {"none", "parent", "mean"} <= {c["spatial"]["mode"] for c in chains}
    assert {"animz.predict.affine", "animz.predict.temporal"} <= {c["temporal"]["id"] for c in chains if c.get("temporal")}
    assert {1, 2} <= {c["temporal"].get("order") for c in chains if c["temporal"]["id"] == "animz.predict.temporal"}
    assert "animz.entropy.zstd-bitplanes" in {c["entropy"]["id"] for c in chains}
    assert "animz.quantize.float32-bits" in {c["reference"]["lattice"]["id"] for c in chains}


def test_golden_corpus_has_a_chunk_coded_against_two_chunks():
    """A cycle longer than an interval (animz 0.8.1): one chunk's frames lie in two bases."""
    import pipeline
    from pipeline.chunk import referenced_frames
    name, case = next((n, c) for v, n, c in CASES if v == "v1.5" and n == "reference-two-bases")
    with pipeline.open(_path("v1.5", case)) as r:
        metas = [e.ref.meta for e in r.chunks()]
    firsts = [m["first"] for m in metas]
    spans = [{max(i for i, f in enumerate(firsts) if f <= frame) for frame in referenced_frames(m)} for m in metas]
    assert max(map(len, spans)) == 2, spans


def test_golden_corpus_covers_corner_copies():
    """Format 1.6's topology key ``corners``: alone, before a stored forest, in both records of
    a topology change, and n-gons among the faces; decoded to the faces' digests."""
    import pipeline
    found = {}
    for version, name, case in CASES:
        if _version(version) >= (1, 6) and name.startswith("corners"):
            with pipeline.open(_path(version, case)) as r:
                refs = [x for x in r.records if x.kind == 2]
                found[name] = [(sorted(x.meta), r._load_topology(x)) for x in refs]
    assert set(found) == {"corners", "corners-stored-forest", "corners-topology-change"}
    assert all("corners" in keys for recs in found.values() for keys, _ in recs)
    assert any("forest" in keys for keys, _ in found["corners-stored-forest"])
    assert len(found["corners-topology-change"]) == 2
    assert any((t.face_counts > 4).any() for recs in found.values() for _, t in recs)


def test_golden_corpus_covers_every_attribute_kind_and_quantiser():
    chains = {tuple(c) for version, _, case in CASES if version == "v1.1" for c in case["attribute_chains"]}
    assert {"animz.quantize.octahedral", "animz.quantize.quaternion", "animz.quantize.components",
            "animz.quantize.float-bits", "animz.quantize.integer", "animz.quantize.uniform",
            "animz.quantize.float32-bits"} <= {q for _, q in chains}
    assert {"unit_vector", "rotation", "generic", "integer", "position", "vector"} <= {k for k, _ in chains}
    paths = {p for version, _, case in CASES if version == "v1.1" for p in case["attributes"]}
    assert {"/Root/Cloth.normals", "/Root/Rocks.orientations", "/Root/Spray.ids", "/Root/Spray.points",
            "/Root/Hair.points", "/Particles.points"} <= paths


@pytest.mark.parametrize("version,name,case", CASES, ids=[f"{v}-{n}" for v, n, _ in CASES])
def test_golden_file_decodes_bit_identically(version, name, case):
    path = _path(version, case)
    with open(path, "rb") as fh:
        assert hashlib.sha256(fh.read()).hexdigest() == case["sha256"], "a golden file was rewritten"
    assert frame_hashes(path) == case["frames"]
    assert topology_hashes(path) == case["topology"]
    assert attribute_hashes(path) == case.get("attributes", {})
    report = verify_file(path)
    assert report["bad"] == [] and report["complete"]


@pytest.mark.parametrize("version,name,case", CASES, ids=[f"{v}-{n}" for v, n, _ in CASES])
def test_golden_file_random_access(version, name, case):
    """Every frame alone (first visit: the single-frame path) and again (playback path)."""
    with pipeline.open(_path(version, case)) as reader:
        for track, frames in case["frames"].items():
            for visit in range(2):
                got = [digest(np.asarray(reader.frame(t, track=track), "<f4")) for t, _ in reversed(frames)]
                assert got == [h for _, h in reversed(frames)], f"visit {visit}"
        for path, expected in case.get("attributes", {}).items():
            samples = expected["samples"]
            for visit in range(2):
                got = [digest(np.asarray(v, v.dtype.newbyteorder("<")))
                       for v in (reader.attribute_frame(t, path) for t, _ in reversed(samples))]
                assert got == [h for _, h in reversed(samples)], f"{path} visit {visit}"


@pytest.mark.skipif(not native.available(), reason="native kernels not built: the numpy path is the only one")
@pytest.mark.parametrize("version,name,case", CASES, ids=[f"{v}-{n}" for v, n, _ in CASES])
def test_golden_file_numpy_path(version, name, case):
    saved, native._lib = native._lib, None
    try:
        assert frame_hashes(_path(version, case)) == case["frames"]
        assert attribute_hashes(_path(version, case)) == case.get("attributes", {})
    finally:
        native._lib = saved


def test_golden_check_can_fail(tmp_path):
    """One flipped bit in a chunk body is caught (by its CRC) and a changed frame by the hashes."""
    version, name, case = next(c for c in CASES if c[1] == "delta-parent")
    data = bytearray(open(_path(version, case), "rb").read())
    with pipeline.open(_path(version, case)) as reader:
        entry = reader.chunks(reader.tracks[0])[0]
        middle = entry.ref.body_offset + entry.ref.body_length // 2
    data[middle] ^= 0x10
    bad = tmp_path / "bad.animz"
    bad.write_bytes(bytes(data))
    assert verify_file(str(bad))["bad"]
    hashes = case["frames"]
    first_track = next(iter(hashes))
    changed = {**hashes, first_track: [[t, "0" * 32] for t, _ in hashes[first_track]]}
    assert frame_hashes(_path(version, case)) != changed
