"""A chunk's stream descriptors: stored in the metadata (format 1.1), or derived from the
role slots of format 1.0, so that every file decodes through the one runner."""
from __future__ import annotations

from stages.errors import FormatError

QUANTIZERS = ("animz.quantize.uniform", "animz.quantize.float32-bits")


def descriptors_from_v10(meta: dict) -> list:
    """The 1.0 role slots (``quantizer``, ``intra``, ``temporal``, ``spatial``, ``layout``,
    ``entropy``, ``mode``, ``segments``, ``target_time``) as 1.1 stream descriptors."""
    count, vertices, entropy, layout = meta["count"], meta["vertices"], meta["entropy"], meta["layout"]
    key = [meta["intra"], layout, entropy]
    labels = {"name": "labels", "shape": [vertices], "codecs": [entropy]}
    if meta.get("mode") == "interpolate":
        interpolate = {"id": "animz.predict.interpolate", "target_time": meta["target_time"]}
        params = {"name": "params", "shape": [_segments(meta), 3, 4],
                  "codecs": [{"id": "animz.bytes.raw", "dtype": "<f4"},
                             {"id": "animz.compress.zstd", "level": entropy["level"]}]}
        return [{"name": "key", "shape": [count, vertices, 3], "codecs": [interpolate, meta["quantizer"], *key]},
                labels, params]
    out = [{"name": "inter", "shape": [count, vertices, 3],
            "codecs": [meta["quantizer"], meta["temporal"], meta["spatial"], layout, entropy]},
           {"name": "key", "shape": [1, vertices, 3], "codecs": key}]
    if meta["temporal"].get("id") == "animz.predict.affine":
        out += [labels, {"name": "params", "shape": [count - 1, _segments(meta), 3, 4], "codecs": [entropy]}]
    return out


def _segments(meta: dict) -> int:
    segments = meta.get("segments")
    if not isinstance(segments, int) or isinstance(segments, bool) or not (1 <= segments <= max(meta["vertices"], 1)):
        raise FormatError(f"chunk declares an invalid segment count {segments!r}")
    return segments


def chunk_descriptors(meta: dict) -> tuple:
    """(stream descriptors, the first being the chunk's points; stream names in body order)."""
    streams = meta["streams"]
    if streams and all(isinstance(s, dict) for s in streams):  # 1.1: the chains are stored
        return streams, [s.get("name") for s in streams]
    return descriptors_from_v10(meta), list(streams)


def find_codec(meta: dict, ids) -> dict | None:
    """The first codec config of the chunk's output chain whose id is one of ``ids``."""
    return next((c for c in chunk_descriptors(meta)[0][0]["codecs"] if c.get("id") in ids), None)
