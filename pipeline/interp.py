"""Paper mode (``--mode interpolate``): keyframes coded as in bounded mode, in-between frames
rebuilt only from the keyframe and one affine motion per segment, by linear interpolation
x(t) = x0 + a (A x0 + b), a = (t - t0) / (t_target - t0). Lossy with no error bound: the
encoder measures and reports the error it made.
"""
from __future__ import annotations

import numpy as np

import zstandard

from pipeline.chunk import (EncodedChunk, choose_quantizer, decode_key, decode_labels, encode_key, pack_streams,
                            unpack_streams)
from pipeline.metrics import vertex_errors
from stages.affine import apply_affine, fit_affine
from stages.codec import codec_from_config
from stages.entropy import ZstdResidualCodec
from stages.errors import FormatError
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import ResidualLayout
from stages.segment import MotionSphereSegmenter


def paper_segmenter(tolerance: float | None) -> MotionSphereSegmenter:
    """Section 4.3: 8-4 subdivision at level 1 (32 cells); barely moving vertices are static."""
    return MotionSphereSegmenter("8-4", 1, static_threshold=float(tolerance or 0.0), min_size=4)


def encode_interp_chunk(points: np.ndarray, times: list, target: np.ndarray, target_time: float,
                        forest: SpanningForest, tolerance: float | None, zstd_level: int) -> EncodedChunk:
    quantizer = choose_quantizer(points[:1], tolerance)
    lattice = quantizer.encode(points[:1])
    key = quantizer.decode(lattice)[0].astype(np.float64)
    segmenter = paper_segmenter(tolerance)
    labels = segmenter.segment(key, target, forest.graph)
    count = int(labels.max()) + 1
    params = fit_affine(key, target, labels, count).astype(np.float32)
    rebuilt = interpolate_frames(key, labels, params, times, target_time)
    err = vertex_errors(points, rebuilt)
    intra, layout, entropy = TreeDeltaIntra(), ResidualLayout(), ZstdResidualCodec(zstd_level)
    streams = {
        "key": encode_key(lattice[0], forest, intra, layout, entropy),
        "labels": entropy.encode(labels),
        "params": zstandard.ZstdCompressor(level=zstd_level).compress(params.astype("<f4").tobytes()),
    }
    meta = {"mode": "interpolate", "count": len(times), "vertices": int(points.shape[1]),
            "quantizer": quantizer.get_config(), "intra": intra.get_config(), "layout": layout.get_config(),
            "entropy": entropy.get_config(), "segmenter": segmenter.get_config(), "segments": count,
            "target_time": float(target_time), "streams": list(streams)}
    return EncodedChunk(meta=meta, body=pack_streams(list(streams.values())),
                        max_error=float(err.max(initial=0.0)), sum_sq_error=float(np.square(err).sum()))


def interpolate_frames(key: np.ndarray, labels: np.ndarray, params: np.ndarray, times, target_time) -> np.ndarray:
    t0 = times[0]
    span = (target_time - t0) or 1.0
    return np.stack([apply_affine(key, labels, params.astype(np.float64), (t - t0) / span)
                     for t in times]).astype(np.float32)


def decode_interp_chunk(meta: dict, body: bytes, forest: SpanningForest, times) -> np.ndarray:
    vertices = meta["vertices"]
    quantizer, intra, layout, entropy = (codec_from_config(meta[k]) for k in ("quantizer", "intra", "layout", "entropy"))
    streams = dict(zip(meta["streams"], unpack_streams(body, len(meta["streams"]))))
    if {"key", "labels", "params"} - set(streams):
        raise FormatError("interpolation chunk lacks its key, labels or parameters")
    key = quantizer.decode(decode_key(streams["key"], forest, intra, layout, entropy)[None])[0].astype(np.float64)
    segments = meta.get("segments")
    labels = decode_labels(streams["labels"], vertices, segments, entropy)
    expected = segments * 12 * 4
    try:
        raw = zstandard.ZstdDecompressor().decompress(streams["params"], max_output_size=expected)
    except zstandard.ZstdError as exc:
        raise FormatError(f"affine parameters do not decompress ({exc})") from None
    if len(raw) != expected:
        raise FormatError("affine parameter stream has the wrong size")
    params = np.frombuffer(raw, "<f4").reshape(segments, 3, 4)
    return interpolate_frames(key, labels, params, list(times), meta["target_time"])
