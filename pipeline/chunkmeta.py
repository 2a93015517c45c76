"""Small chunk metadata (format 1.1) by two generic rules, undone by the reader.

- A codec config in a stream descriptor may omit any parameter equal to its dataclass
  default (``from_config`` fills it in: the config is the same codec either way).
- A codec id may leave out the ``animz.`` prefix every animz codec id has
  (``"entropy.zstd-planes"`` is ``"animz.entropy.zstd-planes"``).
- ``times`` may be given as ``time_range`` [t0, step], the times being ``t0 + k * step`` in
  float64 for k < ``count``; written only when that gives every time exactly.

The container reader expands a descriptor-form chunk (points and attribute chunks) with
``expand`` when its metadata is first asked for (``RecordRef.meta``), so the rest of the reader
sees full configs and listed times; opening needs only the times (``expand_times``). Chunks of
format 1.0 (role slots) are read as written. At coarse bounds and for small tracks this metadata is a
large part of a chunk, so the plan search weighs it too (``config_bytes``).
"""
from __future__ import annotations

import dataclasses
import functools
import json

import pipeline.chain  # noqa: F401  (registers every codec: expand needs their defaults)
from stages.codec import codec_class, codec_from_config, registered_codecs
from stages.errors import FormatError

MAX_COUNT = 4096  # the schema's bound on a chunk's frame count
PREFIX = "animz."


def _json(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _defaults(codec_id: str) -> dict:
    """Parameter -> its default as JSON text, of the codec registered as ``codec_id``."""
    cls = codec_class(codec_id)
    return {} if cls is None else _class_defaults(cls)


@functools.lru_cache(maxsize=None)
def _class_defaults(cls) -> dict:  # a class's defaults never change: every chunk written asks
    return {f.name: _json(f.default) for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


def compact_config(config: dict) -> dict:
    """``config`` without the parameters equal to their defaults (compared as JSON: 1 is not
    True, -0.0 is not 0.0) and without the id's ``animz.`` prefix."""
    codec_id = config.get("id")
    defaults = _defaults(codec_id)
    out = {k: v for k, v in config.items() if k != "id" and (k not in defaults or _json(v) != defaults[k])}
    short = codec_id[len(PREFIX):] if isinstance(codec_id, str) and codec_id.startswith(PREFIX) else codec_id
    return {"id": short, **out}


def full_config(config):
    """The codec's full config (its full id, every parameter); anything malformed is left for
    the runner, which names it."""
    codec_id = config.get("id")
    if isinstance(codec_id, str) and not codec_id.startswith(PREFIX) and PREFIX + codec_id in registered_codecs():
        config = {**config, "id": PREFIX + codec_id}
    try:
        return codec_from_config(config).get_config()
    except FormatError:
        return config


def config_bytes(configs) -> int:
    """Bytes a list of codec configs takes in compact metadata (the plan search weighs them)."""
    return len(_json([compact_config(c) for c in configs]))


def meta_bytes(meta: dict) -> int:
    """Bytes a chunk's descriptor-form metadata takes as stored, the writer's fields (track,
    times) aside: what two codings of one chunk differ by beside their bodies."""
    return len(_json(_map_codecs(meta, compact_config)))


def _descriptor_form(meta: dict) -> bool:
    """Streams listed as descriptors (1.1), or none at all (an attribute chunk of no values);
    1.0 chunks list stream names."""
    streams = meta.get("streams")
    return isinstance(streams, list) and all(isinstance(s, dict) for s in streams)


def _map_codecs(meta: dict, fn) -> dict:
    streams = [{**s, "codecs": [fn(c) if isinstance(c, dict) else c for c in s["codecs"]]}
               if isinstance(s.get("codecs"), list) else s for s in meta["streams"]]
    return {**meta, "streams": streams}


def compact(meta: dict) -> dict:
    """The stored form of a chunk's full descriptor-form metadata (``expand`` undoes it)."""
    out = _map_codecs(meta, compact_config)
    times = out["times"]
    if len(times) > 2 and out["streams"]:   # no streams (no values): listed, as earlier readers need
        t0, step = times[0], times[1] - times[0]
        if all(t0 + k * step == t for k, t in enumerate(times)):
            del out["times"]
            out["time_range"] = [t0, step]
    return out


def expand(meta: dict) -> dict:
    """The full metadata of a chunk as stored by any 1.x writer; 1.0 chunks are returned as they are."""
    if not _descriptor_form(meta):
        return meta
    return expand_times(_map_codecs(meta, full_config))


def expand_times(meta: dict) -> dict:
    """``meta`` with a valid ``time_range`` listed as ``times`` (codec configs as stored: what a
    reader indexes the chunks by without expanding every codec config)."""
    rng, count = meta.get("time_range"), meta.get("count")
    if not _descriptor_form(meta) or "times" in meta or not (
            isinstance(rng, list) and len(rng) == 2 and isinstance(count, int) and not isinstance(count, bool)
            and 0 < count <= MAX_COUNT and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in rng)):
        return meta
    t0, step = float(rng[0]), float(rng[1])
    out = {k: v for k, v in meta.items() if k != "time_range"}
    out["times"] = [t0 + k * step for k in range(count)]
    return out
