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

from pipeline.schema import validate
from stages.errors import AnimzError, ConfigError
from stages.read import USD_SUFFIXES

OPTION_KEYS = ("tolerance", "relative_tolerance", "lossless", "mode", "max_interval", "zstd_level", "predictors")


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


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def config_digest(options: dict) -> str:
    return hashlib.sha256(json.dumps({**options, "animz": versions()["animz"]}, sort_keys=True).encode()).hexdigest()


def walk_sources(src: str) -> list:
    """(absolute path, path relative to the tree) of every file, sorted; a .txt lists files."""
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


def process_one(job: dict) -> dict:
    """Encode (or copy, or skip) one file; never raises: failures become manifest records."""
    from pipeline.encoder import EncodeOptions, encode_file
    from stages.read import UsdMeshReader

    started = time.perf_counter()
    src, rel, dst_root, options, other = job["source"], job["rel"], job["dst"], job["options"], job["other"]
    record = {"source": rel, "source_bytes": os.path.getsize(src), "source_sha256": sha256_file(src),
              "output": None, "output_bytes": None, "ratio": None, "bits_per_vertex_frame": None,
              "max_error": None, "error": None, "config_sha256": job["config_sha256"], "versions": job["versions"]}
    is_usd = src.lower().endswith(USD_SUFFIXES)
    try:
        if is_usd and UsdMeshReader(src).tracks:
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
            tmp = f"{out}.tmp-{os.getpid()}"
            shutil.copyfile(src, tmp)
            os.replace(tmp, out)
            record.update(status="copied", output=rel, output_bytes=os.path.getsize(out))
        else:
            record.update(status="skipped")
    except (AnimzError, OSError) as exc:
        record.update(status="failed", error=str(exc)[:1000])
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


def run_batch(src: str, dst: str, options: dict, workers: int = 1, other: str = "skip",
              scheduler: str | None = None, progress=None) -> list:
    """Process the tree; appends to DST/manifest.jsonl; returns this run's records."""
    from pipeline.encoder import EncodeOptions
    try:
        EncodeOptions(**options)
    except TypeError as exc:
        raise ConfigError(f"bad encode options: {exc}") from None
    os.makedirs(dst, exist_ok=True)
    manifest = os.path.join(dst, "manifest.jsonl")
    before = previous_records(manifest)
    config_sha = config_digest({**options, "other": other})
    vers = versions()
    jobs, records = [], []
    for path, rel in walk_sources(src):
        if os.path.abspath(path).startswith(os.path.abspath(dst) + os.sep):
            continue
        rec = before.get(rel)
        if rec and up_to_date(rec, sha256_file(path), config_sha, dst):
            records.append({**rec, "status": "up-to-date", "seconds": 0.0})
            if progress:
                progress(1)
            continue
        jobs.append({"source": path, "rel": rel, "dst": dst, "options": options, "other": other,
                     "config_sha256": config_sha, "versions": vers})
    with open(manifest, "a") as out:
        def write(rec):
            validate(rec, "manifest", "manifest record")
            out.write(json.dumps(rec, sort_keys=True) + "\n")
            out.flush()
            records.append(rec)
            if progress:
                progress(1)
        if scheduler:
            try:
                from dask.distributed import Client, as_completed
            except ImportError:
                raise ConfigError("--scheduler needs dask.distributed (pip install distributed)") from None
            with Client(scheduler) as client:
                for future in as_completed(client.map(process_one, jobs, pure=False)):
                    write(future.result())
        elif workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for rec in pool.map(process_one, jobs):
                    write(rec)
        else:
            for job in jobs:
                write(process_one(job))
    return records
