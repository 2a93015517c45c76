"""Hostile input and faults: clear errors, nothing lost, nothing silently wrong."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

import pipeline
from conftest import SAMPLE
from helpers import grid, make_stage, wave
from pipeline.encoder import EncodeOptions, encode_file
from stages.errors import InputError, ToleranceError

CLI = [sys.executable, "-m", "pipeline.cli"]


def mesh_stage(path, frames, points_at, topology_at=None):
    stage = Usd.Stage.CreateNew(path)
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    for t in range(frames):
        counts, idx = topology_at(t) if topology_at else topology_at_default
        if topology_at:
            mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts), t)
            mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(idx), t)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points_at(t)), t)
    if not topology_at:
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(topology_at_default[0]))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(topology_at_default[1]))
    stage.GetRootLayer().Save()
    return path


BASE, COUNTS, IDX = grid(8, 6)
topology_at_default = (COUNTS, IDX)


def test_changing_vertex_count_and_topology_start_new_intervals(tmp_path):
    small, sc, si = grid(5, 4, ngon=False)

    def pts(t):
        return wave(BASE, t) if t < 6 else wave(small, t)

    def topo(t):
        return (COUNTS, IDX) if t < 6 else (sc, si)
    src = mesh_stage(str(tmp_path / "topo.usdc"), 12, pts, topo)
    dst = str(tmp_path / "topo.animz")
    encode_file(src, dst, EncodeOptions(tolerance=1e-3))
    r = pipeline.open(dst)
    assert [c.first for c in r.chunks()] == [0, 6]
    assert r.frame(3).shape == (len(BASE), 3) and r.frame(9).shape == (len(small), 3)
    assert np.array_equal(r.topology(9).face_indices, si)
    for t in range(12):
        assert np.linalg.norm(r.frame(t).astype(np.float64) - pts(t), axis=1).max() <= 1e-3


def test_non_finite_points_refused_in_lossy_kept_in_lossless(tmp_path):
    def pts(t):
        p = wave(BASE, t)
        if t == 4:
            p[3] = [np.nan, np.inf, -np.inf]
        return p
    src = mesh_stage(str(tmp_path / "nan.usdc"), 8, pts)
    with pytest.raises(ToleranceError, match="NaN or infinite"):
        encode_file(src, str(tmp_path / "x.animz"), EncodeOptions(tolerance=1e-3))
    assert not os.path.exists(tmp_path / "x.animz")
    dst = str(tmp_path / "l.animz")
    encode_file(src, dst, EncodeOptions(lossless=True))
    assert pipeline.open(dst).frame(4).tobytes() == pts(4).tobytes()


def test_huge_and_tiny_coordinates(tmp_path):
    src = mesh_stage(str(tmp_path / "huge.usdc"), 4, lambda t: (wave(BASE, t) + 1e7).astype(np.float32))
    with pytest.raises(ToleranceError, match="float32 resolution"):
        encode_file(src, str(tmp_path / "h.animz"), EncodeOptions(tolerance=1e-4))
    dst = str(tmp_path / "h2.animz")
    encode_file(src, dst, EncodeOptions(tolerance=2.0))
    for t in range(4):
        expect = (wave(BASE, t) + 1e7).astype(np.float32)
        assert np.linalg.norm(pipeline.open(dst).frame(t).astype(np.float64) - expect, axis=1).max() <= 2.0
    tiny = mesh_stage(str(tmp_path / "tiny.usdc"), 4, lambda t: (wave(BASE, t) * 1e-30).astype(np.float32))
    dst = str(tmp_path / "t.animz")
    encode_file(tiny, dst, EncodeOptions(relative_tolerance=1e-3))
    assert pipeline.open(dst).frame(2).shape == (len(BASE), 3)


def test_tolerance_larger_than_the_model_still_holds(tmp_path):
    src = make_stage(str(tmp_path / "s.usdc"), frames=6, tracks=1)
    dst = str(tmp_path / "s.animz")
    encode_file(src, dst, EncodeOptions(tolerance=100.0))
    from stages.read import UsdMeshReader
    for f in UsdMeshReader(src).frames("/Root/Mesh0"):
        assert np.linalg.norm(pipeline.open(dst).frame(f.time).astype(np.float64) - f.points, axis=1).max() <= 100


def test_faces_beyond_the_points_are_refused(tmp_path):
    src = mesh_stage(str(tmp_path / "short.usdc"), 3, lambda t: wave(BASE, t)[:10])
    with pytest.raises(InputError, match="only 10 points"):
        encode_file(src, str(tmp_path / "x.animz"), EncodeOptions())


@pytest.mark.parametrize("damage", ["truncated-usdc", "broken-usdz", "garbage-usda"])
def test_broken_usd_files(tmp_path, damage):
    data = open(SAMPLE, "rb").read()
    if damage == "truncated-usdc":
        path = tmp_path / "t.usdc"
        path.write_bytes(data[: len(data) // 3])
    elif damage == "broken-usdz":
        path = tmp_path / "b.usdz"
        path.write_bytes(b"PK\x03\x04" + os.urandom(200))
    else:
        path = tmp_path / "g.usda"
        path.write_bytes(b"#usda 1.0\n(\n  garbage ((( \n")
    r = subprocess.run(CLI + ["encode", str(path), "-o", str(tmp_path / "o.animz")], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("animz: error:") and len(r.stderr.strip().splitlines()) == 1
    assert str(path) in r.stderr and not (tmp_path / "o.animz").exists()


def test_source_is_never_modified(tmp_path):
    src = str(tmp_path / "ro.usdc")
    make_stage(src, frames=6, tracks=1)
    os.chmod(src, 0o444)
    before = (os.stat(src).st_mtime_ns, open(src, "rb").read())
    encode_file(src, str(tmp_path / "o.animz"), EncodeOptions())
    assert (os.stat(src).st_mtime_ns, open(src, "rb").read()) == before


def test_disk_full_gives_a_clear_error_and_no_output(tmp_path):
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (40000, 40000)); "
            "from pipeline.cli import main; sys.argv=['animz','encode',%r,'-o',%r,'--lossless','-q']; main()")
    out = str(tmp_path / "full.animz")
    r = subprocess.run([sys.executable, "-c", code % (SAMPLE, out)], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert r.stderr.startswith("animz: error:") and "File too large" in r.stderr
    assert os.listdir(tmp_path) == []


def test_killed_encoder_leaves_a_complete_file_or_none_and_a_rerun_completes(tmp_path):
    src = str(tmp_path / "long.usdc")
    make_stage(src, frames=300, tracks=2, nx=40, ny=30)
    out = str(tmp_path / "o.animz")
    for delay in (0.4, 0.9, 1.6, 2.5):
        p = subprocess.Popen(CLI + ["encode", src, "-o", out, "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        if os.path.exists(out):
            assert pipeline.open(out).complete
            os.unlink(out)
    r = subprocess.run(CLI + ["encode", src, "-o", out, "-q"], capture_output=True, text=True)
    assert r.returncode == 0 and pipeline.open(out).complete
    assert [n for n in os.listdir(tmp_path) if ".tmp-" in n] == []  # stale temporaries cleaned


def test_a_bad_chunk_far_away_stops_only_its_own_frames(tmp_path):
    """Chunk metadata is checked when the chunk is read (a cold open reads one): a chunk whose
    metadata breaks its schema (checksums valid) leaves the other chunks readable, fails with a
    one-line error when read, and `animz verify` reports it."""
    from pipeline.container import KIND_CHUNK, ContainerFile, encode_record
    src = str(tmp_path / "s.animz")
    encode_file(SAMPLE, src, EncodeOptions(relative_tolerance=1e-3, max_interval=16))
    with pipeline.open(src) as r:
        track = r.tracks[0]
        first, last = r.chunks(track)[0], r.chunks(track)[-1]
        good = {t: r.frame(t, track) for t in (first.times[0], first.times[-1])}
    data = open(src, "rb").read()
    with ContainerFile(src) as f:
        ref = next(x for x in f.records if x.kind == KIND_CHUNK and x.offset == last.ref.offset)
    meta = dict(ref.meta, streams=[{**ref.meta["streams"][0], "codecs": "x"}] + ref.meta["streams"][1:])
    body = data[ref.body_offset:ref.body_offset + ref.body_length]
    bad = str(tmp_path / "bad.animz")
    with open(bad, "wb") as fh:  # the last chunk rewritten: the index no longer fits, records are scanned
        fh.write(data[:ref.offset] + encode_record(KIND_CHUNK, meta, body) + data[ref.end:])
    with pipeline.open(bad) as r:
        for t, points in good.items():
            assert np.array_equal(r.frame(t, track), points)
        with pytest.raises(pipeline.decoder.FormatError, match=f"chunk at byte {ref.offset}: streams/0"):
            r.frame(last.times[-1], track)
        with pytest.raises(pipeline.decoder.FormatError):
            r.chunks(track)  # what `animz info` lists is checked
    done = subprocess.run(CLI + ["frame", bad, str(last.times[-1]), "--track", track, "-o", str(tmp_path / "f.npy")],
                          capture_output=True, text=True)
    assert done.returncode == 1 and done.stderr.startswith("animz: error: ") and done.stderr.count("\n") == 1, done.stderr
    done = subprocess.run(CLI + ["verify", bad], capture_output=True, text=True)
    assert done.returncode == 1 and f"BAD {bad}: chunk at byte {ref.offset}: streams/0" in done.stdout, done.stdout
