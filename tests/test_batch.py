"""animz batch: mixed trees, workers, resume, manifest schema, Dask."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import pytest

from conftest import SAMPLE
from helpers import make_stage
from pipeline.batch import run_batch
from pipeline.schema import validate

CLI = [sys.executable, "-m", "pipeline.cli"]


@pytest.fixture
def tree(tmp_path):
    src = tmp_path / "src"
    (src / "shots" / "a").mkdir(parents=True)
    (src / "props").mkdir()
    for i in range(4):
        make_stage(str(src / "shots" / "a" / f"s{i}.usdc"), frames=10 + i, tracks=1 + i % 2)
    shutil.copy(SAMPLE, src / "shots" / "walker.usdc")
    (src / "props" / "static.usda").write_text('#usda 1.0\ndef Mesh "M"\n{\n    point3f[] points = [(0,0,0)]\n}\n')
    (src / "props" / "broken.usdc").write_bytes(b"PXR-USDC" + b"\0" * 50)
    (src / "props" / "notes.txt").write_text("not usd")
    return src


def read_manifest(dst):
    with open(os.path.join(dst, "manifest.jsonl")) as fh:
        return [json.loads(line) for line in fh]


def test_mixed_tree_one_bad_file_does_not_stop_the_batch(tree, tmp_path):
    dst = tmp_path / "dst"
    records = run_batch(str(tree), str(dst), {"relative_tolerance": 1e-3}, workers=2, other="copy")
    by = {r["source"]: r for r in records}
    assert by["props/broken.usdc"]["status"] == "failed" and "not a readable USD stage" in by["props/broken.usdc"]["error"]
    assert by["props/static.usda"]["status"] == "copied" and by["props/notes.txt"]["status"] == "copied"
    assert all(by[f"shots/a/s{i}.usdc"]["status"] == "encoded" for i in range(4))
    assert (dst / "shots" / "a" / "s0.animz").exists() and (dst / "props" / "notes.txt").exists()
    for rec in read_manifest(dst):
        validate(rec, "manifest", "manifest")
    assert all(r["max_error"] is not None for r in records if r["status"] == "encoded")


def test_workers_do_not_change_the_bytes_and_rerun_is_up_to_date(tree, tmp_path):
    outs = {}
    for workers in (1, 2):
        dst = tmp_path / f"dst{workers}"
        run_batch(str(tree), str(dst), {"tolerance": 1e-3}, workers=workers)
        outs[workers] = {p: open(os.path.join(dst, p), "rb").read() for p in
                         ("shots/a/s0.animz", "shots/a/s3.animz", "shots/walker.animz")}
    assert outs[1] == outs[2]
    again = run_batch(str(tree), str(tmp_path / "dst1"), {"tolerance": 1e-3}, workers=2)
    assert {r["status"] for r in again if r["source"].endswith(".usdc") and "broken" not in r["source"]} == {"up-to-date"}
    changed = run_batch(str(tree), str(tmp_path / "dst1"), {"tolerance": 2e-3}, workers=2)
    assert {r["status"] for r in changed if r["source"].startswith("shots")} == {"encoded"}  # config changed


def test_killed_batch_resumes_without_loss_or_duplicates(tree, tmp_path):
    dst = tmp_path / "dst"
    make_stage(str(tree / "shots" / "z-long.usdc"), frames=300, tracks=1, nx=60, ny=60)  # coded last, for seconds
    p = subprocess.Popen(CLI + ["batch", str(tree), str(dst), "--workers", "1"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    manifest, deadline = dst / "manifest.jsonl", time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:  # kill once one file is done, not after a guess
        if manifest.exists() and '"status": "encoded"' in manifest.read_text():
            break
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)  # the batch and its worker processes
    p.wait()
    done = [json.loads(line) for line in manifest.read_text().splitlines() if line.strip()]
    assert any(rec["status"] == "encoded" for rec in done) and len(done) < 9, "the kill came too late to test a resume"
    r = subprocess.run(CLI + ["batch", str(tree), str(dst), "--workers", "2", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    final = {rec["source"]: rec["status"] for rec in json.loads(r.stdout)}
    assert "up-to-date" in final.values() and "encoded" in final.values()  # resumed, not redone
    assert len(final) == 9 and final["props/broken.usdc"] == "failed"
    assert all(final[f"shots/a/s{i}.usdc"] in ("encoded", "up-to-date") for i in range(4))
    assert final["shots/z-long.usdc"] == "encoded"
    leftovers = [f for _, _, fs in os.walk(dst) for f in fs if ".tmp-" in f]
    assert leftovers == []
    import pipeline
    for i in range(4):
        assert pipeline.open(str(dst / "shots" / "a" / f"s{i}.animz")).complete


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="zombies are told apart through /proc")
def test_a_killed_unreaped_worker_does_not_keep_its_temporary(tmp_path):
    """A killed worker is a zombie until reaped: its dst.tmp-PID is stale all the same."""
    from pipeline.encoder import _running, remove_stale_temporaries
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dst = tmp_path / "x.animz"
        (tmp_path / f"x.animz.tmp-{child.pid}").write_bytes(b"partial")
        assert _running(child.pid)
        remove_stale_temporaries(str(dst))
        assert (tmp_path / f"x.animz.tmp-{child.pid}").exists()  # alive: left alone
        os.kill(child.pid, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while _running(child.pid) and time.monotonic() < deadline:  # not waited on: a zombie
            time.sleep(0.01)
        assert not _running(child.pid)
        remove_stale_temporaries(str(dst))
        assert not (tmp_path / f"x.animz.tmp-{child.pid}").exists()
    finally:
        child.kill()
        child.wait()


def test_config_file_is_validated(tree, tmp_path):
    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps({"tolerance": -1}))
    r = subprocess.run(CLI + ["batch", str(tree), str(tmp_path / "d"), "--config", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 1 and "animz: error:" in r.stderr
    cfg.write_text(json.dumps({"relative_tolerance": 1e-3, "max_interval": 8, "workers": 2, "other": "skip"}))
    r = subprocess.run(CLI + ["batch", str(tree), str(tmp_path / "d"), "--config", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 0 and "encoded" in r.stdout


def test_dask_local_cluster_gives_the_same_bytes(tree, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run_batch(str(tree), str(tmp_path / "dask"), {"tolerance": 1e-3}, scheduler=cluster.scheduler_address)
    run_batch(str(tree), str(tmp_path / "local"), {"tolerance": 1e-3}, workers=1)
    for rel in ("shots/a/s1.animz", "shots/walker.animz"):
        assert open(tmp_path / "dask" / rel, "rb").read() == open(tmp_path / "local" / rel, "rb").read()


def test_fsspec_urls_for_sources_and_outputs(tree, tmp_path):
    pytest.importorskip("fsspec")
    src_url = "file://" + str(tree)
    dst_url = "file://" + str(tmp_path / "remote")
    records = run_batch(src_url, dst_url, {"tolerance": 1e-3}, workers=2, other="copy")
    by = {r["source"]: r["status"] for r in records}
    assert by["shots/a/s0.usdc"] == "encoded" and by["props/notes.txt"] == "copied" and by["props/broken.usdc"] == "failed"
    local = run_batch(str(tree), str(tmp_path / "local"), {"tolerance": 1e-3}, workers=1, other="copy")
    assert open(tmp_path / "remote" / "shots" / "a" / "s2.animz", "rb").read() == \
        open(tmp_path / "local" / "shots" / "a" / "s2.animz", "rb").read()
    again = run_batch(src_url, dst_url, {"tolerance": 1e-3}, workers=1, other="copy")
    assert {r["status"] for r in again if r["source"].startswith("shots")} == {"up-to-date"}
    assert len(local) == len(records)


def test_one_long_stage_split_over_a_dask_cluster_is_byte_identical(tmp_path):
    distributed = pytest.importorskip("distributed")
    from pipeline.encoder import EncodeOptions, encode_file
    src = make_stage(str(tmp_path / "long.usdc"), frames=70, tracks=1, nx=16, ny=12)
    options = EncodeOptions(relative_tolerance=1e-3, max_interval=10)
    encode_file(src, str(tmp_path / "local.animz"), options)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        encode_file(src, str(tmp_path / "dask.animz"), options, scheduler=cluster.scheduler_address)
    assert open(tmp_path / "dask.animz", "rb").read() == open(tmp_path / "local.animz", "rb").read()


def _hostile_encode(real):
    """encode_file that crashes its process on files named crash*, and raises an exception
    that does not pickle (USD's own) on files named tferror*."""
    def encode(src, dst, *args, **kwargs):
        name = os.path.basename(src)
        if name.startswith("crash"):
            os._exit(7)
        if name.startswith("tferror"):
            from pxr import Tf
            Tf.RaiseRuntimeError("boom from USD")
        if name.startswith("bug"):
            raise KeyError("an internal error")
        return real(src, dst, *args, **kwargs)
    return encode


@pytest.mark.parametrize("workers", [1, 2])
def test_crashes_internal_and_unpicklable_errors_are_failed_rows_and_the_batch_goes_on(tmp_path, monkeypatch,
                                                                                        workers):
    import pipeline.encoder
    src = tmp_path / "src"
    src.mkdir()
    names = ["a_ok.usdc", "bug.usdc", "crash.usdc", "m_ok.usdc", "tferror.usdc", "z_ok.usdc"]
    for i, name in enumerate(names):
        make_stage(str(src / name), frames=4 + i, tracks=1)
    (src / "bad.usdc").write_bytes(b"PXR-USDC" + b"\0" * 50)
    monkeypatch.setattr(pipeline.encoder, "encode_file", _hostile_encode(pipeline.encoder.encode_file))
    dst = tmp_path / "dst"
    records = run_batch(str(src), str(dst), {"tolerance": 1e-3}, workers=workers)
    by = {r["source"]: r for r in records}
    walk = sorted(["bad.usdc", *names])
    if workers > 1:  # a pool is fed the largest sources first (stable: ties keep walk order)
        walk.sort(key=lambda n: -os.path.getsize(src / n))
    assert [r["source"] for r in records] == walk  # scheduling order, every file once
    assert {n: by[n]["status"] for n in ("a_ok.usdc", "m_ok.usdc", "z_ok.usdc")} == dict.fromkeys(
        ("a_ok.usdc", "m_ok.usdc", "z_ok.usdc"), "encoded")
    assert "not a readable USD stage" in by["bad.usdc"]["error"]
    assert "worker process died" in by["crash.usdc"]["error"]
    assert by["tferror.usdc"]["error"].startswith("USD error:") and "boom from USD" in by["tferror.usdc"]["error"]
    assert "internal error: KeyError" in by["bug.usdc"]["error"]
    assert all(by[n]["status"] == "failed" for n in ("bad.usdc", "bug.usdc", "crash.usdc", "tferror.usdc"))
    written = read_manifest(dst)
    assert [r["source"] for r in written] == [r["source"] for r in records]
    for rec in written:
        validate(rec, "manifest", "manifest")


@pytest.mark.parametrize("refusal", ["broken", "shut down"])
def test_a_pool_that_breaks_between_a_wait_and_a_submit_loses_no_file(tmp_path, monkeypatch, refusal):
    """A worker can die after a wait returned and before the next submit, which then raises
    BrokenProcessPool itself (seen under load), or RuntimeError once the broken pool has shut
    down: the refused file is run again, as those in flight are, and every file gets its row,
    encoded."""
    import pipeline.batch as batch_module
    from concurrent.futures.process import BrokenProcessPool
    src = tmp_path / "src"
    src.mkdir()
    for i in range(4):
        make_stage(str(src / f"s{i}.usdc"), frames=3 + i, tracks=1)
    refusals = []

    class Breaking(ProcessPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            if not refusals and getattr(self, "_submitted", 0) == 2:  # the third submit, once
                refusals.append(args[0]["rel"])
                raise BrokenProcessPool("a child process terminated abruptly") if refusal == "broken" else \
                    RuntimeError("cannot schedule new futures after shutdown")
            self._submitted = getattr(self, "_submitted", 0) + 1
            return super().submit(fn, *args, **kwargs)
    monkeypatch.setattr(batch_module, "ProcessPoolExecutor", Breaking)
    records = run_batch(str(src), str(tmp_path / "dst"), {"tolerance": 1e-3}, workers=2)
    assert len(refusals) == 1
    assert sorted(r["source"] for r in records) == [f"s{i}.usdc" for i in range(4)]
    assert all(r["status"] == "encoded" for r in records), records


def test_a_pool_that_refuses_every_submit_fails_each_file_once(tmp_path, monkeypatch):
    """No endless retry: a file that a fresh pool of one refuses gets a failed row with the
    refusal's message, and the batch goes on to the end."""
    import pipeline.batch as batch_module
    src = tmp_path / "src"
    src.mkdir()
    for i in range(3):
        make_stage(str(src / f"s{i}.usdc"), frames=3, tracks=1)

    class Refusing(ProcessPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            raise RuntimeError("cannot schedule new futures after shutdown")
    monkeypatch.setattr(batch_module, "ProcessPoolExecutor", Refusing)
    records = run_batch(str(src), str(tmp_path / "dst"), {"tolerance": 1e-3}, workers=2)
    assert sorted(r["source"] for r in records) == ["s0.usdc", "s1.usdc", "s2.usdc"]
    assert all(r["status"] == "failed" and "cannot schedule new futures" in r["error"] for r in records), records


def test_longest_first_schedules_the_largest_sources_first(tmp_path):
    from pipeline.batch import longest_first
    sizes = {"a.usdc": 10, "b.usdc": 300, "c.usdc": 10, "d.usdc": 50, "missing.usdc": None}
    jobs = []
    for name, size in sizes.items():
        if size is not None:
            (tmp_path / name).write_bytes(b"x" * size)
        jobs.append({"source": str(tmp_path / name)})
    order = [os.path.basename(j["source"]) for j in longest_first(jobs)]
    assert order == ["b.usdc", "d.usdc", "a.usdc", "c.usdc", "missing.usdc"]  # ties keep walk order
