"""Paper mode (``--mode interpolate``): keyframes coded as in bounded mode, in-between frames
rebuilt only from the keyframe and one affine motion per segment, by linear interpolation
x(t) = x0 + a (A x0 + b), a = (t - t0) / (t_target - t0). Lossy with no error bound: the
encoder measures and reports the error it made. The chunk is one chain on its key stream
(``animz.predict.interpolate`` first), so it decodes through ``pipeline/chunk.py`` like any other.
"""
from __future__ import annotations

import numpy as np

from pipeline.chain import ChainContext, encode_stream
from pipeline.chunk import EncodedChunk, choose_quantizer, pack_streams
from pipeline.metrics import vertex_errors
from stages.affine import fit_affine
from stages.entropy import ZstdCompressor, ZstdResidualCodec
from stages.interpolate import InterpolateCodec, interpolate_frames
from stages.intra import SpanningForest, TreeDeltaIntra
from stages.layout import ResidualLayout
from stages.raw import RawBytes
from stages.segment import MotionSphereSegmenter


def paper_segmenter(tolerance: float | None) -> MotionSphereSegmenter:
    """Section 4.3: 8-4 subdivision at level 1 (32 cells); barely moving vertices are static."""
    return MotionSphereSegmenter("8-4", 1, static_threshold=float(tolerance or 0.0), min_size=4)


def encode_interp_chunk(points: np.ndarray, times: list, target: np.ndarray, target_time: float,
                        forest: SpanningForest, tolerance: float | None, zstd_level: int) -> EncodedChunk:
    quantizer = choose_quantizer(points[:1], tolerance)
    key = quantizer.decode(quantizer.encode(points[:1]))[0].astype(np.float64)
    segmenter = paper_segmenter(tolerance)
    labels = segmenter.segment(key, target, forest.graph)
    count = int(labels.max()) + 1
    params = fit_affine(key, target, labels, count).astype(np.float32)
    rebuilt = interpolate_frames(key, labels, params, times, target_time)
    err = vertex_errors(points, rebuilt)
    entropy, vertices = ZstdResidualCodec(zstd_level), int(points.shape[1])
    chains = [("key", [len(times), vertices, 3], [InterpolateCodec(float(target_time)), quantizer, TreeDeltaIntra(),
                                                   ResidualLayout(), entropy]),
              ("labels", [vertices], [entropy]),
              ("params", [count, 3, 4], [RawBytes("<f4"), ZstdCompressor(zstd_level)])]
    ctx = ChainContext(forest, times, arrays={"labels": labels, "params": params})
    data = [encode_stream(codecs, points if name == "key" else ctx.stream(name), ctx) for name, _, codecs in chains]
    meta = {"count": len(times), "vertices": vertices, "segmenter": segmenter.get_config(), "segments": count,
            "streams": [{"name": name, "shape": shape, "codecs": [c.get_config() for c in codecs]}
                        for name, shape, codecs in chains]}
    return EncodedChunk(meta=meta, body=pack_streams(data),
                        max_error=float(err.max(initial=0.0)), sum_sq_error=float(np.square(err).sum()))
