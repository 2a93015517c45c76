"""The command line: happy paths, --json, and one-line errors with no output left behind."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import SAMPLE

ANIMZ = [sys.executable, "-m", "pipeline.cli"]


def run(*args, cwd=None):
    return subprocess.run(ANIMZ + list(args), capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def sample_animz(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("cli") / "w.animz")
    r = run("encode", SAMPLE, "-o", out, "--relative-tolerance", "1e-3", "--json")
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout)


def test_encode_summary_json(sample_animz):
    out, report = sample_animz
    assert report["output_bytes"] == os.path.getsize(out)
    assert report["bits_per_vertex_frame"] > 0
    assert all(t["max_error_over_tolerance"] <= 1 for t in report["tracks"])


def test_info_and_verify(sample_animz):
    out, _ = sample_animz
    info = json.loads(run("info", out, "--json").stdout)
    assert [t["path"] for t in info["tracks"]] == ["/World/Character/Body", "/World/Flag"]
    assert info["complete"] and all(t["frames"] == 80 for t in info["tracks"])
    r = run("verify", out)
    assert r.returncode == 0 and "0 bad" in r.stdout


@pytest.mark.parametrize("ext", ["npy", "ply", "obj", "usda"])
def test_frame_exports(sample_animz, tmp_path, ext):
    out, _ = sample_animz
    dst = str(tmp_path / f"f.{ext}")
    r = run("frame", out, "40", "--track", "/World/Flag", "-o", dst)
    assert r.returncode == 0, r.stderr
    if ext == "npy":
        import pipeline
        assert np.array_equal(np.load(dst), pipeline.open(out).frame(40, "/World/Flag"))
    else:
        assert os.path.getsize(dst) > 1000


COUNT_POINTS_READS = """
import collections, json, sys
from pxr import Usd
reads = collections.Counter()
get = Usd.Attribute.Get
def counted(attr, *time):
    if attr.GetName() == "points" and time:
        reads[str(attr.GetPath()), float(time[0])] += 1
    return get(attr, *time)
Usd.Attribute.Get = counted
from pipeline.cli import main
try:
    main(sys.argv[1:])
finally:
    print(json.dumps(sorted(collections.Counter(reads.values()).items())), file=sys.stderr)
"""


def test_encode_reads_each_points_sample_once_beside_the_block_scan(tmp_path):
    """The command opened the stage once to count frames for its progress bar and encode_file
    again: each points sample was read three times (two scans for value blocks, then the
    values). Now twice: one scan (USD tells a block only by reading the sample), then the values."""
    r = subprocess.run([sys.executable, "-c", COUNT_POINTS_READS, "encode", SAMPLE, "-o", str(tmp_path / "x.animz"),
                        "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    from stages.read import UsdMeshReader
    samples = sum(len(t.times) for t in UsdMeshReader(SAMPLE).tracks)   # no value blocks: all frames
    assert json.loads(r.stderr.splitlines()[-1]) == [[2, samples]]


@pytest.mark.parametrize("time", ["-3", "-2.5", "-1e1"])
def test_frame_at_a_negative_time_code(sample_animz, time):
    """A negative TIME is a time code, not an unknown option (it was "No such option '-3'")."""
    import pipeline
    out, _ = sample_animz
    r = run("frame", out, time, "--track", "/World/Flag", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["time"] == float(time)
    with pipeline.open(out) as reader:   # before the first frame: held, as UsdAttribute.Get
        assert np.array_equal(np.asarray(got["values"], np.float32), reader.frame(float(time), "/World/Flag"))
        assert np.array_equal(reader.frame(float(time), "/World/Flag"), reader.frame(1, "/World/Flag"))
    assert run("frame", out, "-3", "--exact", "--track", "/World/Flag", "--json").returncode == 1
    typo = run("frame", out, "5", "--trak", "/World/Flag", "--json")   # options are still checked
    assert typo.returncode == 2 and "No such option '--trak'" in typo.stderr


@pytest.mark.parametrize("extra", [["-4"], ["-4", "7", "-5.5"]])
def test_an_extra_negative_argument_is_named_as_typed(sample_animz, extra):
    """``frame f.animz -3 -4``: the extra argument showed as ' -4', the padding that keeps a
    negative time code from being read as an option."""
    r = run("frame", sample_animz[0], "-3", *extra, "--json")
    s = "s" if len(extra) > 1 else ""
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith(f"animz: error: Got unexpected extra argument{s} ({' '.join(extra)}) (see ")
    assert r.stderr.count("\n") == 1 and r.stderr.endswith(" frame --help)\n")


@pytest.mark.parametrize("args", [["decode", "{animz}", "-o", "{out}.usdz"], ["decode", "{animz}", "-o", "{out}.usdc"]]
                         + [["frame", "{animz}", "3", "--track", "/World/Flag", "-o", "{out}." + e]
                            for e in ("npy", "ply", "obj", "usda")])
def test_decode_and_frame_make_the_output_folder_whatever_the_suffix(sample_animz, tmp_path, args):
    """USD made a missing folder for .usdc/.usda outputs, while .usdz, .npy, .ply and .obj
    failed with 'No such file or directory'; now every suffix makes it."""
    out = tmp_path / "new" / "folder" / "o"
    r = run(*[a.format(animz=sample_animz[0], out=out) for a in args])
    assert r.returncode == 0, r.stderr
    assert os.listdir(out.parent) == [out.name + "." + args[-1].rsplit(".", 1)[1]]


def test_decode_range(sample_animz, tmp_path):
    from pxr import Usd
    out, _ = sample_animz
    dst = str(tmp_path / "d.usdc")
    r = run("decode", out, "-o", dst, "--frames", "10:20")
    assert r.returncode == 0, r.stderr
    stage = Usd.Stage.Open(dst)
    assert stage.GetAttributeAtPath("/World/Flag.points").GetTimeSamples() == [float(t) for t in range(10, 20)]


@pytest.mark.parametrize("args,needle", [
    (["encode", "missing.usd", "-o", "{tmp}/o.animz"], "no such file"),
    (["encode", "{tmp}/junk.usda", "-o", "{tmp}/o.animz"], "not a readable USD stage"),
    (["encode", "{tmp}/empty.usdc", "-o", "{tmp}/o.animz"], "empty file"),
    (["encode", "{tmp}/static.usda", "-o", "{tmp}/o.animz"], "no time-sampled geometry"),
    (["encode", SAMPLE, "-o", "{tmp}/o.animz", "--tolerance", "-1"], "positive"),
    (["encode", SAMPLE, "-o", "{tmp}/o.animz", "--tolerance", "nan"], "positive"),
    (["encode", SAMPLE, "-o", "{tmp}/o.animz", "--tolerance", "1", "--lossless"], "only one"),
    (["encode", SAMPLE, "-o", "{tmp}/o.animz", "--max-interval", "0"], "max-interval must be"),
    (["frame", "{tmp}/junk.animz", "3", "-o", "{tmp}/o.npy"], "not an .animz file"),
    (["frame", "{animz}", "3.5", "--exact", "--track", "/World/Flag", "-o", "{tmp}/o.npy"], "no frame at time 3.5"),
    (["frame", "{animz}", "3", "-o", "{tmp}/o.npy"], "name one with --track"),
    (["frame", "{animz}", "3", "--track", "/Nope", "-o", "{tmp}/o.npy"], "no track"),
    (["import", "{tmp}/nothing", "-o", "{tmp}/o.usdc"], "no such file"),
    (["encode", SAMPLE, "-o", "{tmp}/no/o.animz"], "no/o.animz: No such file or directory"),  # not its temporary
])
def test_errors_are_one_line_and_leave_nothing(tmp_path, sample_animz, args, needle):
    (tmp_path / "junk.usda").write_text("this is not usd\n")
    (tmp_path / "junk.animz").write_bytes(b"garbage" * 10)
    (tmp_path / "empty.usdc").write_bytes(b"")
    (tmp_path / "static.usda").write_text('#usda 1.0\ndef Mesh "M"\n{\n    point3f[] points = [(0,0,0)]\n}\n')
    before = set(os.listdir(tmp_path))
    argv = [a.format(tmp=tmp_path, animz=sample_animz[0]) for a in args]
    r = run(*argv)
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("animz: error:") and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert set(os.listdir(tmp_path)) == before


def run_on_a_full_disk(*args, limit=8192):
    """``animz ARGS`` with every file write failing past ``limit`` bytes, as on a full disk."""
    import resource

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}   # nothing of ours may write before the CLI runs
    return subprocess.run(ANIMZ + [str(a) for a in args], capture_output=True, text=True, env=env,
                          preexec_fn=small_files)


@pytest.mark.parametrize("args,output", [
    (["decode", "{animz}", "-o", "{tmp}/d.usdc"], "d.usdc"),
    (["decode", "{animz}", "-o", "{tmp}/d.usda"], "d.usda"),
    (["decode", "{animz}", "-o", "{tmp}/d.usdz"], "d.usdz"),        # was a multi-line internal error
    (["frame", "{animz}", "3", "--track", "/World/Character/Body", "-o", "{tmp}/f.npy"], "f.npy"),  # was numpy's
    (["frame", "{animz}", "3", "--track", "/World/Character/Body", "-o", "{tmp}/f.obj"], "f.obj"),  # no name
    (["frame", "{animz}", "3", "--track", "/World/Character/Body", "-o", "{tmp}/f.usda"], "f.usda"),
    (["render", SAMPLE, "-o", "{tmp}/r.png"], "r.png"),
    (["decode", "{animz}", "-o", "{tmp}/new/deeper/d.usdz"], "new/deeper/d.usdz"),  # the folders made go too
    (["frame", "{animz}", "3", "--track", "/World/Character/Body", "-o", "{tmp}/new/f.npy"], "new/f.npy"),
])
def test_a_full_disk_is_one_line_naming_the_output(tmp_path, sample_animz, args, output):
    r = run_on_a_full_disk(*[a.format(tmp=tmp_path, animz=sample_animz[0]) for a in args])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith("animz: error:"), r.stderr
    assert str(tmp_path / output) in lines[0] and ".tmp-" not in lines[0], lines[0]
    assert os.listdir(tmp_path) == []


def test_an_encode_on_a_full_disk_is_one_line_naming_the_output(tmp_path):
    """The static layer is exported to a temporary file before the first chunk: its failed
    export was a multi-line internal error (Tf.ErrorException), not an OSError."""
    out = tmp_path / "e.animz"
    r = run_on_a_full_disk("encode", SAMPLE, "-o", out, "-q", limit=4000)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith(f"animz: error: {out}: "), r.stderr
    assert "USD could not write" in lines[0] and "File too large" in lines[0], lines[0]
    assert os.listdir(tmp_path) == []


def test_an_import_on_a_full_disk_is_one_line(tmp_path):
    folder = tmp_path / "objs"
    folder.mkdir()
    for k in range(3):
        rows = [f"v {x} {y} {k * 0.1}" for x in range(30) for y in range(30)]
        (folder / f"f{k}.obj").write_text("\n".join(rows + ["f 1 2 31", "f 2 32 31"]) + "\n")
    out = tmp_path / "o.usdc"
    r = run_on_a_full_disk("import", folder, "-o", out)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and f"USD could not write {out}" in lines[0], r.stderr
    assert sorted(os.listdir(tmp_path)) == ["objs"]


class _FailingReads:
    """A file object whose reads fail as a bad disk's do (EIO, no file name)."""

    def __init__(self, fh):
        self._fh = fh

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def read(self, *args):
        import errno
        raise OSError(errno.EIO, os.strerror(errno.EIO))


def test_a_read_error_of_the_source_is_not_blamed_on_the_output(tmp_path, sample_animz, monkeypatch):
    """atomic_output names the output in an OSError about no file (a full disk); a read error of
    the .animz during decode has no file name either, and was reported as the output's."""
    from click.testing import CliRunner
    from pipeline import container
    from pipeline.cli import main
    opened = container.ContainerFile.__init__

    def failing_after_open(self, path):
        opened(self, path)
        self._fh = _FailingReads(self._fh)
    monkeypatch.setattr(container.ContainerFile, "__init__", failing_after_open)
    out = tmp_path / "o.usdc"
    r = CliRunner().invoke(main, ["decode", sample_animz[0], "-o", str(out), "-q"])
    assert r.exit_code == 1 and r.output.strip() == f"animz: error: {sample_animz[0]}: Input/output error", r.output
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("code,blamed", [("EIO", False), ("ENOSPC", True), ("EFBIG", True)])
def test_only_a_full_output_is_named_for_an_error_about_no_file(tmp_path, code, blamed):
    import errno
    from pipeline.atomic import atomic_output
    out = str(tmp_path / "o.usdc")
    with pytest.raises(OSError) as caught:
        with atomic_output(out):
            raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)))
    assert caught.value.errno == getattr(errno, code) and (caught.value.filename == out) == blamed
    assert os.listdir(tmp_path) == []


def test_usage_errors_exit_2(tmp_path):
    r = run("encode", SAMPLE, "-o", str(tmp_path / "o.txt"))
    assert r.returncode == 2 and "animz" in r.stderr
    r = run("decode", "x.animz", "-o", str(tmp_path / "o.usdc"), "--frames", "abc")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("animz: error: ") and "--help" in r.stderr


def test_help_reads_like_a_man_page():
    r = run("encode", "--help")
    assert r.returncode == 0 and "--relative-tolerance" in r.stdout and "bounding-box" in r.stdout


def test_verify_against_the_source(sample_animz, tmp_path):
    out, _ = sample_animz
    r = run("verify", out, "--source", SAMPLE, "--json")
    report = json.loads(r.stdout)
    assert r.returncode == 0 and report["bad"] == []
    assert all(t["max_error"] <= t["tolerance"] for t in report["against_source"]["tracks"])
    other = str(tmp_path / "other.usdc")
    from helpers import make_stage
    make_stage(other, frames=5, tracks=1)
    r = run("verify", out, "--source", other)
    assert r.returncode == 1 and "missing" in r.stdout


def test_verify_does_not_claim_a_bound_for_an_interpolate_file(tmp_path):
    """--mode interpolate has no error bound: verify --source printed "max error 0.81 <= tolerance
    0.001" (and "tolerance": 0.001 in its JSON) over errors far above it."""
    out = str(tmp_path / "i.animz")
    assert run("encode", SAMPLE, "-o", out, "--mode", "interpolate", "--tolerance", "1e-3", "-q").returncode == 0
    r = run("verify", out, "--source", SAMPLE, "--json")
    tracks = json.loads(r.stdout)["against_source"]["tracks"]
    assert r.returncode == 0 and any(t["max_error"] > 1e-3 for t in tracks)
    assert all(t["tolerance"] is None and t["unbounded"] for t in tracks)
    text = run("verify", out, "--source", SAMPLE).stdout
    assert "<= tolerance" not in text and text.count("no error bound") == 2, text


def test_info_gives_no_times_for_a_track_cut_before_its_first_chunk(sample_animz, tmp_path):
    """info said "0 frames (times 0..0)" and "t0": 0.0 for a track with no readable frame: no time is 0."""
    from pipeline.container import KIND_CHUNK, ContainerFile
    out, _ = sample_animz
    with ContainerFile(out) as f:
        first = min((r for r in f.records if r.kind == KIND_CHUNK), key=lambda r: r.offset)
    path = tmp_path / "cut.animz"
    path.write_bytes(open(out, "rb").read()[:first.end + 5])
    tracks = json.loads(run("info", str(path), "--json").stdout)["tracks"]
    empty = [t for t in tracks if t["frames"] == 0]
    assert empty and len(empty) < len(tracks)
    assert all(t["t0"] is None and t["t1"] is None for t in empty)
    assert all(t["t0"] == 1.0 for t in tracks if t["frames"])
    text = run("info", str(path)).stdout
    assert f"{empty[0]['path']}: 0 frames (none readable)" in text and "times 0..0" not in text, text


def test_verify_against_a_source_that_lacks_part_of_the_file_fails(tmp_path):
    """A source with fewer meshes or frames than the file passed ("0 bad", exit 0): what it
    lacks was never checked. Now each is a violation."""
    from helpers import make_stage
    out = str(tmp_path / "m.animz")
    full = make_stage(str(tmp_path / "full.usdc"), frames=12, tracks=2)
    assert run("encode", full, "-o", out, "--tolerance", "1e-3", "-q").returncode == 0
    assert run("verify", out, "--source", full).returncode == 0
    one = make_stage(str(tmp_path / "one.usdc"), frames=12, tracks=1)
    r = run("verify", out, "--source", one)
    assert r.returncode == 1 and "BAD /Root/Mesh1: in " in r.stdout and "not in the source" in r.stdout, r.stdout
    short = make_stage(str(tmp_path / "short.usdc"), frames=8, tracks=2)
    r = run("verify", out, "--source", short, "--json")
    bad = json.loads(r.stdout)["bad"]
    assert r.returncode == 1 and any(b.startswith("/Root/Mesh0: frame 9 in ") and "4 such frames" in b for b in bad), bad


def test_new_options_refuse_bad_values(tmp_path):
    r = run("bench", "--only", "nosuch", "-o", str(tmp_path / "b"))
    assert r.returncode == 2 and "unknown sequence nosuch" in r.stderr and not (tmp_path / "b").exists()
    r = run("encode", SAMPLE, "-o", str(tmp_path / "e.animz"), "--effort", "turbo")
    assert r.returncode == 2 and "--effort" in r.stderr and not (tmp_path / "e.animz").exists()


def test_fast_effort_from_the_command_line(tmp_path):
    out = str(tmp_path / "f.animz")
    r = run("encode", SAMPLE, "-o", out, "--effort", "fast", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert all(t["max_error_over_tolerance"] <= 1.0 for t in report["tracks"])
    info = json.loads(run("info", out, "--json").stdout)
    plan = next(p for p in info["pipeline"] if p["id"] == "animz.plan.search")
    assert plan["effort"] == "fast" and plan["zstd_level"] == 1


@pytest.mark.parametrize("args", [
    ["decode", "{animz}", "-o", "{tmp}/file/x.usda"],
    ["decode", "{animz}", "-o", "{tmp}/file/x.usdc"],
    ["frame", "{animz}", "3", "--track", "/World/Flag", "-o", "{tmp}/file/x.usda"],
])
def test_a_stage_usd_cannot_write_is_one_line_naming_the_output(tmp_path, sample_animz, args):
    (tmp_path / "file").write_text("")  # a file where the output's folder should be
    argv = [a.format(tmp=tmp_path, animz=sample_animz[0]) for a in args]
    r = run(*argv)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert r.stderr.strip().splitlines() == [f"animz: error: USD could not write {argv[-1]}"], r.stderr
    assert os.listdir(tmp_path) == ["file"]


def _cut_in_the_middle(animz, path):
    """``animz`` cut 5 bytes into the chunk after its middle one, written to ``path``:
    (the cut's offset, {chunk end: its frame count})."""
    from pipeline.container import KIND_CHUNK, ContainerFile
    with ContainerFile(animz) as f:
        ends = sorted(r.end for r in f.records if r.kind == KIND_CHUNK)
        times = {r.end: len(r.meta["times"]) for r in f.records if r.kind == KIND_CHUNK}
    cut = ends[len(ends) // 2] + 5
    path.write_bytes(open(animz, "rb").read()[:cut])
    return cut, times


def test_a_cut_file_is_refused_unless_partial_then_written_with_a_warning(sample_animz, tmp_path):
    """Readable when cut, but never silently short: a plain decode refuses it and writes nothing;
    --partial writes the frames of the complete chunks and says so on stderr; frame warns."""
    from pxr import Usd
    out, _ = sample_animz
    path = tmp_path / "cut.animz"
    cut, times = _cut_in_the_middle(out, path)
    dst = str(tmp_path / "d.usda")
    r = run("decode", str(path), "-o", dst)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "is incomplete" in lines[0] and "--partial" in lines[0], r.stderr
    assert not os.path.exists(dst)
    r = run("decode", str(path), "-o", dst, "--partial")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 0 and len(lines) == 1 and lines[0].startswith("animz: warning:"), r.stderr
    kept = sum(n for end, n in times.items() if end <= cut)
    assert f"only the {kept} frames" in lines[0]
    stage = Usd.Stage.Open(dst)
    assert sum(len(stage.GetAttributeAtPath(f"{p}.points").GetTimeSamples())
               for p in ("/World/Character/Body", "/World/Flag")) == kept
    r = run("frame", str(path), "3", "--track", "/World/Character/Body", "--json")
    assert r.returncode == 0 and "warning" in r.stderr and json.loads(r.stdout)["time"] == 3
    whole = run("decode", out, "-o", str(tmp_path / "w.usda"))
    assert whole.returncode == 0 and whole.stderr == ""


def test_a_partial_slice_says_the_frames_are_those_of_the_slice(sample_animz, tmp_path):
    """decode --partial --frames 1:5 of a cut file held all 8 frames of the slice, and the
    warning said it 'holds only the 8 frames of its complete chunks' as if the rest were lost."""
    path = tmp_path / "cut.animz"
    _cut_in_the_middle(sample_animz[0], path)
    r = run("decode", str(path), "-o", str(tmp_path / "d.usda"), "--partial", "--frames", "1:5")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 0 and len(lines) == 1 and lines[0].startswith("animz: warning:"), r.stderr
    assert lines[0].endswith("holds only the 8 frames in --frames 1:5 of its complete chunks"), lines[0]
