"""`animz batch SRC DST`: every USD stage of a tree to .animz, in parallel, resumable, with a
JSON Lines manifest. Each file is independent, so the outputs are byte-identical whatever
the number of workers or the scheduler (local processes or a Dask cluster)."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from importlib import metadata

from pipeline.atomic import atomic_output
from pipeline.schema import validate
from stages.errors import AnimzError, ConfigError
from stages.read import USD_SUFFIXES

OPTION_KEYS = ("tolerance", "relative_tolerance", "lossless", "mode", "max_interval", "zstd_level", "predictors",
               "effort", "bounds", "keep_layers", "references")


def load_config(path: str | None) -> dict:
    if path is None:
        return {}
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
        if path.endswith(".toml"):
            import tomllib
            config = tomllib.loads(raw.decode())
        else:
            config = json.loads(raw)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read the run config ({exc})") from None
    try:
        validate(config, "run-config", path)
    except AnimzError as exc:
        raise ConfigError(str(exc)) from None
    return config


def versions() -> dict:
    out = {}
    for name in ("animz", "numpy", "usd-core", "zstandard", "scipy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def source_sha256(path: str) -> str:
    if is_url(path):
        fs, inner = filesystem(path)
        h = hashlib.sha256()
        with fs.open(inner, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()
    return sha256_file(path)


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def config_digest(options: dict) -> str:
    return hashlib.sha256(json.dumps({**options, "animz": versions()["animz"]}, sort_keys=True).encode()).hexdigest()


def is_url(path: str) -> bool:
    return "://" in str(path)


def filesystem(url: str):
    """(fsspec filesystem, path inside it) of a URL such as s3://bucket/key or file:///tmp/x."""
    try:
        import fsspec
    except ImportError:
        raise ConfigError(f"{url}: URLs need fsspec (and its filesystem package, e.g. s3fs)") from None
    try:
        return fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as exc:
        raise ConfigError(f"{url}: no filesystem for this URL ({exc})") from None


def join(root: str, rel: str) -> str:
    return root.rstrip("/") + "/" + rel if is_url(root) else os.path.join(root, rel)


def walk_sources(src: str) -> list:
    """(absolute path, path relative to the tree) of every file, sorted; a .txt lists files."""
    if is_url(src):
        fs, root = filesystem(src)
        files = sorted(fs.find(root))
        protocol = src.split("://", 1)[0]
        return [(f"{protocol}://{f}" if not f.startswith(protocol) else f, f[len(root):].lstrip("/")) for f in files]
    if os.path.isfile(src):
        base = os.path.dirname(os.path.abspath(src))
        with open(src) as fh:
            names = [line.strip() for line in fh if line.strip() and not line.startswith("#")]
        paths = [os.path.abspath(os.path.join(base, n)) for n in names]
        root = os.path.commonpath([os.path.dirname(p) for p in paths]) if paths else base
        return sorted((p, os.path.relpath(p, root)) for p in paths)
    if not os.path.isdir(src):
        raise ConfigError(f"{src}: no such folder or list file")
    out = []
    for folder, dirs, files in os.walk(src):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(folder, name)
            out.append((os.path.abspath(path), os.path.relpath(path, src)))
    return out


def failure_message(exc: BaseException) -> str:
    """One line for a manifest: the message of animz and OS errors, type and message of
    anything else (a plain string: USD's exceptions do not pickle across processes)."""
    from pxr import Tf

    from stages.read import usd_error_message
    if isinstance(exc, (AnimzError, OSError)):
        text = str(exc)
    elif isinstance(exc, Tf.ErrorException):
        text = f"USD error: {usd_error_message(exc)}"
    else:
        text = f"internal error: {type(exc).__name__}: {exc}"
    return " ".join(text.split())[:1000] or type(exc).__name__


def failed_record(job: dict, message: str, started: float | None = None) -> dict:
    """A manifest row for a file that failed before (or instead of) a worker's own record."""
    source = job["source"]
    try:
        size, sha = (os.path.getsize(source), sha256_file(source)) if not is_url(source) else (0, "0" * 64)
    except OSError:
        size, sha = 0, "0" * 64
    return {"source": job["rel"], "source_bytes": size, "source_sha256": sha, "output": None,
            "output_bytes": None, "ratio": None, "bits_per_vertex_frame": None, "max_error": None,
            "status": "failed", "error": message[:1000],
            "seconds": time.perf_counter() - started if started is not None else 0.0,
            "config_sha256": job["config_sha256"], "versions": job["versions"]}


def process_one(job: dict) -> dict:
    """Encode (or copy, or skip) one file; never raises: any failure (USD's, ours, a bug)
    becomes a manifest record whose error is a plain string."""
    started = time.perf_counter()
    try:
        return _process_one(job, started)
    except Exception as exc:  # noqa: BLE001 - one bad file must never stop the batch
        return failed_record(job, failure_message(exc), started)


def _process_one(job: dict, started: float) -> dict:
    from pipeline.encoder import EncodeOptions, encode_file, has_animated_geometry

    if is_url(job["source"]) or is_url(job["dst"]):
        return _process_staged(job, started)
    src, rel, dst_root, options, other = job["source"], job["rel"], job["dst"], job["options"], job["other"]
    record = {"source": rel, "source_bytes": os.path.getsize(src), "source_sha256": sha256_file(src),
              "output": None, "output_bytes": None, "ratio": None, "bits_per_vertex_frame": None,
              "max_error": None, "error": None, "config_sha256": job["config_sha256"], "versions": job["versions"]}
    is_usd = src.lower().endswith(USD_SUFFIXES)
    try:
        if is_usd and has_animated_geometry(src, bool(options.get("keep_layers"))):
            out_rel = os.path.splitext(rel)[0] + ".animz"
            out = os.path.join(dst_root, out_rel)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            summary = encode_file(src, out, EncodeOptions(**options)).as_dict()
            record.update(status="encoded", output=out_rel, output_bytes=summary["output_bytes"],
                          ratio=summary["ratio_vs_source"], bits_per_vertex_frame=summary["bits_per_vertex_frame"],
                          max_error=max((t["max_error"] for t in summary["tracks"]), default=0.0))
        elif other == "copy":
            out = os.path.join(dst_root, rel)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with atomic_output(out) as tmp:
                shutil.copyfile(src, tmp)
            record.update(status="copied", output=rel, output_bytes=os.path.getsize(out))
        else:
            record.update(status="skipped")
    except Exception as exc:  # noqa: BLE001 - see process_one
        record.update(status="failed", error=failure_message(exc))
    record["seconds"] = time.perf_counter() - started
    return record


def _process_staged(job: dict, started: float) -> dict:
    """Object storage: fetch the source to a local temporary folder, code it there, and upload
    the output (a whole-object PUT, so the final name never holds a partial file)."""
    import tempfile
    with tempfile.TemporaryDirectory(prefix="animz-stage-") as tmp:
        local_src = os.path.join(tmp, "src", job["rel"])
        os.makedirs(os.path.dirname(local_src), exist_ok=True)
        try:
            if is_url(job["source"]):
                fs, path = filesystem(job["source"])
                fs.get_file(path, local_src)
            else:
                shutil.copyfile(job["source"], local_src)
        except OSError as exc:
            return failed_record(job, f"cannot fetch: {exc}", started)
        local_dst = os.path.join(tmp, "dst")
        record = _process_one({**job, "source": local_src, "dst": local_dst}, started)
        if record.get("output") and is_url(job["dst"]):
            fs, root = filesystem(job["dst"])
            target = root.rstrip("/") + "/" + record["output"]
            fs.makedirs(target.rsplit("/", 1)[0], exist_ok=True)
            fs.put_file(os.path.join(local_dst, record["output"]), target)
        elif record.get("output"):
            out = os.path.join(job["dst"], record["output"])
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with atomic_output(out) as tmp:
                shutil.copyfile(os.path.join(local_dst, record["output"]), tmp)
    record["seconds"] = time.perf_counter() - started
    return record


def previous_records(manifest: str) -> dict:
    done = {}
    if os.path.exists(manifest):
        with open(manifest) as fh:
            for line in fh:
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line cut by a kill: ignored, the file is redone
                done[rec.get("source")] = rec
    return done


def up_to_date(rec: dict | None, sha: str, config_sha: str, dst_root: str) -> bool:
    if not rec or rec.get("status") not in ("encoded", "copied", "skipped") or rec.get("source_sha256") != sha \
            or rec.get("config_sha256") != config_sha:
        return False
    if rec["status"] == "skipped":
        return True
    if is_url(dst_root):
        fs, root = filesystem(dst_root)
        target = root.rstrip("/") + "/" + rec["output"]
        return fs.exists(target) and fs.size(target) == rec.get("output_bytes")
    out = os.path.join(dst_root, rec["output"])
    if not os.path.exists(out) or os.path.getsize(out) != rec.get("output_bytes"):
        return False
    if rec["status"] == "encoded":
        import pipeline
        try:
            with pipeline.open(out) as r:
                return r.complete
        except AnimzError:
            return False
    return True


def longest_first(jobs: list) -> list:
    """Jobs by source size, largest first (ties in walk order): a long shot started last would
    keep one worker busy while the others wait; started first, the short ones fill around it."""
    def size(job):
        source = job["source"]
        try:
            if is_url(source):
                fs, path = filesystem(source)
                return fs.size(path)
            return os.path.getsize(source)
        except OSError:
            return 0  # process_one reports it
    return sorted(jobs, key=size, reverse=True)


def run_batch(src: str, dst: str, options: dict, workers: int = 1, other: str = "skip",
              scheduler: str | None = None, progress=None) -> list:
    """Process the tree; appends to DST/manifest.jsonl; returns this run's records."""
    from pipeline.encoder import EncodeOptions
    try:
        EncodeOptions(**options)
    except TypeError as exc:
        raise ConfigError(f"bad encode options: {exc}") from None
    if not is_url(dst):
        return _run_batch(src, dst, options, workers, other, scheduler, progress, None)
    import tempfile
    with tempfile.TemporaryDirectory(prefix="animz-manifest-") as mirror_dir:  # removed however the run ends
        return _run_batch(src, dst, options, workers, other, scheduler, progress, mirror_dir)


def _run_batch(src, dst, options, workers, other, scheduler, progress, mirror_dir) -> list:
    """``run_batch`` once its options are checked; ``mirror_dir``: the local copy of a remote
    manifest (None when DST is a local folder)."""
    remote = mirror_dir is not None
    if remote:
        fs, root = filesystem(dst)
        fs.makedirs(root, exist_ok=True)
        manifest = os.path.join(mirror_dir, "manifest.jsonl")
        remote_manifest = root.rstrip("/") + "/manifest.jsonl"
        if fs.exists(remote_manifest):
            fs.get_file(remote_manifest, manifest)
    else:
        os.makedirs(dst, exist_ok=True)
        manifest = os.path.join(dst, "manifest.jsonl")
    before = previous_records(manifest)
    config_sha = config_digest({**options, "other": other})
    vers = versions()
    jobs, records = [], []
    for path, rel in walk_sources(src):
        if not is_url(path) and not remote and os.path.abspath(path).startswith(os.path.abspath(dst) + os.sep):
            continue
        if rel == "manifest.jsonl" or rel.endswith(".animz"):
            continue
        rec = before.get(rel)
        try:
            fresh = bool(rec) and up_to_date(rec, source_sha256(path), config_sha, dst)
        except (OSError, AnimzError):  # unreadable now: the worker reports it as a failed row
            fresh = False
        if fresh:
            records.append({**rec, "status": "up-to-date", "seconds": 0.0})
            if progress:
                progress(1)
            continue
        jobs.append({"source": path, "rel": rel, "dst": dst, "options": options, "other": other,
                     "config_sha256": config_sha, "versions": vers})
    with open(manifest, "a") as out:
        def write(rec, job):
            try:
                validate(rec, "manifest", "manifest record")
            except AnimzError as exc:  # a row that does not fit the schema is still a row
                rec = failed_record(job, f"internal error: bad manifest record ({exc})")
            out.write(json.dumps(rec, sort_keys=True) + "\n")
            out.flush()
            if remote:
                fs.put_file(manifest, remote_manifest)
            records.append(rec)
            if progress:
                progress(1)
        if scheduler:
            _run_dask(longest_first(jobs), scheduler, write)
        else:  # one worker: the order cannot shorten the run, so rows stay in walk order
            run_local(longest_first(jobs) if workers > 1 else jobs, workers, write)
    return records


def _run_dask(jobs: list, scheduler: str, write) -> None:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed (pip install distributed)") from None
    with Client(scheduler) as client:
        futures = client.map(process_one, jobs, pure=False)
        job_of = {f.key: job for f, job in zip(futures, jobs)}
        for future in as_completed(futures):
            job = job_of[future.key]
            try:
                rec = future.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker fails its file only
                rec = failed_record(job, f"worker failed: {failure_message(exc)}")
            write(rec, job)


CRASHED = "the worker process died while coding this file (crash, or killed by the system)"


def run_local(jobs: list, workers: int, write) -> None:
    """Run ``jobs`` in worker processes (also for one worker, so a crash cannot take the batch
    down) and ``write(record, job)`` each in job order. When a worker dies the pool breaks
    and every file in flight fails with it: those files are run again one at a time in a
    fresh process, the one that crashes alone gets a failed row, and the rest go on."""
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = deque(enumerate(jobs))
    done: dict = {}
    next_row = 0
    suspects: list = []
    while queue or suspects:
        alone = bool(suspects)
        batch = deque([suspects.pop(0)]) if alone else queue
        pool = ProcessPoolExecutor(max_workers=1 if alone else workers)
        in_flight: dict = {}
        try:
            while batch or in_flight:
                broken = False
                while batch and len(in_flight) < (1 if alone else workers):
                    i, job = batch.popleft()
                    try:
                        in_flight[pool.submit(process_one, job)] = (i, job)
                    except (BrokenProcessPool, RuntimeError) as exc:  # a worker died since the last
                        # wait (the pool breaks, then shuts down: either refuses): not run, not at
                        # fault; a fresh pool of one that refuses fails the file (no endless retry)
                        if alone:
                            done[i] = failed_record(job, failure_message(exc))
                        else:
                            suspects.append((i, job))
                        broken = True
                        break
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for future in finished:
                    i, job = in_flight.pop(future)
                    try:
                        done[i] = future.result()
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            done[i] = failed_record(job, CRASHED)
                        else:
                            suspects.append((i, job))
                    except Exception as exc:  # noqa: BLE001 - e.g. a result that does not unpickle
                        done[i] = failed_record(job, failure_message(exc))
                while next_row in done:  # rows as soon as they are in order: a killed batch keeps them
                    write(done.pop(next_row), jobs[next_row])
                    next_row += 1
                if broken:
                    suspects.extend(in_flight.values())  # they died with the pool: not their fault yet
                    in_flight.clear()
                    break
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        suspects.sort(key=lambda item: item[0])
    while next_row in done:
        write(done.pop(next_row), jobs[next_row])
        next_row += 1
