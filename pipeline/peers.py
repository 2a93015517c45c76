"""The codecs a user would otherwise pick, each at the same error bound where it has one.

Every peer returns (stored bytes, decoded frames) so sizes are counted exactly as stored and
errors are measured on what a reader would get back. Frames: (F, V, 3) float32.
"""
from __future__ import annotations

import math

import numpy as np
import zstandard

from stages.quantize import UniformQuantizer, step_for_tolerance


def lattice_step(frames: np.ndarray, tolerance: float) -> UniformQuantizer:
    return UniformQuantizer(step_for_tolerance(tolerance, float(np.abs(frames).max())))


def raw_float32(frames, tolerance=None):
    return frames.nbytes, frames


def zstd_raw(frames, tolerance=None, level=19):
    data = zstandard.ZstdCompressor(level=level).compress(np.ascontiguousarray(frames).tobytes())
    back = np.frombuffer(zstandard.ZstdDecompressor().decompress(data), np.float32).reshape(frames.shape)
    return len(data), back


def _delta_stream(frames, tolerance, level) -> tuple:
    """(zstd bytes, quantiser): quantise to the bound, subtract the previous frame, one zstd call."""
    q = lattice_step(frames, tolerance)
    lattice = q.encode(frames)
    lattice[1:] = np.diff(lattice, axis=0)
    return zstandard.ZstdCompressor(level=level).compress(lattice.astype(np.int32).tobytes()), q


def delta_zstd(frames, tolerance, level=19):
    """The simple baseline: quantise to the bound, subtract the previous frame, zstd level 19."""
    data, q = _delta_stream(frames, tolerance, level)
    back = np.cumsum(np.frombuffer(zstandard.ZstdDecompressor().decompress(data), np.int32)
                     .reshape(frames.shape).astype(np.int64), axis=0)
    return len(data) + 8, q.decode(back)  # + the step


def plain_encode(frames, tolerance, level=1) -> int:
    """Bytes of the plainest bounded encoder, as the issue "Fast by default" timed it beside
    animz: numpy quantise to the bound, previous-frame delta, one zstd call at ``level``
    (encode only, from points in memory). The bench times it as the machine's own yardstick."""
    return len(_delta_stream(frames, tolerance, level)[0]) + 8


def draco_per_frame(frames, tolerance, faces):
    """Google Draco per frame (connectivity included, as a per-frame .drc would store it);
    quantisation bits: the fewest whose decoded error meets the bound. Draco reorders vertices
    and welds those that quantise together, so each original vertex is matched to its nearest
    decoded vertex (an optimistic error; Draco's own step/2 rounding bounds it anyway)."""
    import DracoPy
    from scipy.spatial import cKDTree
    extent = float(np.ptp(frames.reshape(-1, 3), axis=0).max())
    bits = max(1, min(30, math.ceil(math.log2(extent * math.sqrt(3) / (2 * tolerance) + 1))))
    while True:
        total, out = 0, []
        for f in frames:
            buf = DracoPy.encode(f, faces, quantization_bits=bits, compression_level=10)
            total += len(buf)
            dec = np.asarray(DracoPy.decode(buf).points, np.float32).reshape(-1, 3)
            out.append(dec[cKDTree(dec).query(f)[1]])
        back = np.stack(out)
        err = np.linalg.norm(back.astype(np.float64) - frames, axis=2).max()
        if err <= tolerance or bits >= 30:
            return total, back
        bits += 1


def _meshopt_lib():
    """The meshoptimizer package's C library with declared argument types. (The package's
    own 0.2.30a0 wrapper corrupted the heap here when decoding.)"""
    import ctypes

    import meshoptimizer.encoder
    lib = ctypes.CDLL(meshoptimizer.encoder.lib._name)
    size_t = ctypes.c_size_t
    lib.meshopt_encodeVertexBufferBound.argtypes = [size_t, size_t]
    lib.meshopt_encodeVertexBufferBound.restype = size_t
    lib.meshopt_encodeVertexBuffer.argtypes = [ctypes.c_void_p, size_t, ctypes.c_void_p, size_t, size_t]
    lib.meshopt_encodeVertexBuffer.restype = size_t
    lib.meshopt_decodeVertexBuffer.argtypes = [ctypes.c_void_p, size_t, size_t, ctypes.c_void_p, size_t]
    lib.meshopt_decodeVertexBuffer.restype = ctypes.c_int
    return lib


def meshopt_per_frame(frames, tolerance, level=19):
    """meshoptimizer's vertex codec per frame on the quantised positions (uint16x4 or
    uint32x4 lanes relative to the sequence minimum), then zstd."""
    lib = _meshopt_lib()
    q = lattice_step(frames, tolerance)
    lattice = q.encode(frames)
    lo = lattice.reshape(-1, 3).min(axis=0)
    rel = lattice - lo
    dtype = np.uint16 if rel.max() < 65536 else np.uint32
    size = 4 * np.dtype(dtype).itemsize
    total, out = 24, []
    cctx = zstandard.ZstdCompressor(level=level)
    for f in rel:
        n = f.shape[0]
        lanes = np.zeros((n, 4), dtype)
        lanes[:, :3] = f
        bound = lib.meshopt_encodeVertexBufferBound(n, size)
        enc = np.zeros(bound, np.uint8)
        used = lib.meshopt_encodeVertexBuffer(enc.ctypes.data, bound, lanes.ctypes.data, n, size)
        buf = cctx.compress(enc[:used].tobytes())
        total += len(buf)
        raw = np.frombuffer(zstandard.ZstdDecompressor().decompress(buf), np.uint8)
        dec = np.zeros((n, 4), dtype)
        if lib.meshopt_decodeVertexBuffer(dec.ctypes.data, n, size, raw.ctypes.data, raw.size) != 0:
            raise RuntimeError("meshoptimizer could not decode its own buffer")
        out.append(dec[:, :3].astype(np.int64) + lo)
    return total, q.decode(np.stack(out))


def pca_residual(frames, tolerance, chunk=64, ranks=(2, 4, 8, 16), level=19):
    """Alexa & Mueller style: per chunk, an SVD of the trajectories keeps r components
    (float16 mean, basis and coefficients, zstd); what they miss is quantised to the bound and zstd-coded,
    so the bound holds. The two ranks with the fewest bytes at zstd level 3 are stored at
    ``level`` and the smaller kept, per chunk (a search like animz's own)."""
    q = lattice_step(frames, tolerance)
    trial, cctx = zstandard.ZstdCompressor(level=3), zstandard.ZstdCompressor(level=level)
    total, out = 8, []
    for s in range(0, frames.shape[0], chunk):
        block = frames[s:s + chunk].astype(np.float64)
        n, v, _ = block.shape
        x = block.reshape(n, -1)
        mean = x.mean(axis=0)
        u, sig, vt = np.linalg.svd(x - mean, full_matrices=False)
        lattice = q.encode(block)
        tried = []
        for r in dict.fromkeys(min(r, len(sig)) for r in ranks):
            mean16, coeff, basis = (a.astype(np.float16) for a in (mean, u[:, :r] * sig[:r], vt[:r]))
            approx = (mean16.astype(np.float64) + coeff.astype(np.float64) @ basis.astype(np.float64)).reshape(n, v, 3)
            resid = (lattice - np.rint(approx / q.step).astype(np.int64)).astype(np.int32).tobytes()
            model = mean16.tobytes() + coeff.tobytes() + basis.tobytes()
            tried.append((len(trial.compress(resid)) + len(trial.compress(model)), resid, model))
        tried.sort(key=lambda t: t[0])
        total += min(len(cctx.compress(resid)) + len(cctx.compress(model)) for _, resid, model in tried[:2])
        out.append(q.decode(lattice))
    return total, np.concatenate(out)


# Error-bounded compressors of scientific computing: each axis as a (frames x vertices) array
# with the per-axis bound tolerance / sqrt(3), so the Euclidean error stays within the tolerance.
def _per_axis(frames) -> list:
    return [np.ascontiguousarray(frames[:, :, a]) for a in range(3)]


def sz3_per_axis(frames, tolerance):
    """SZ3 (pysz), absolute error mode, one (F, V) float32 array per axis."""
    from pysz import sz, szConfig, szErrorBoundMode
    total, out = 0, []
    for axis in _per_axis(frames):
        config = szConfig()
        config.errorBoundMode = szErrorBoundMode.ABS
        config.absErrorBound = tolerance / math.sqrt(3)
        data, _ = sz.compress(axis, config)
        total += data.size
        out.append(sz.decompress(data, np.float32, axis.shape)[0])
    return total, np.stack(out, axis=-1)


def zfp_per_axis(frames, tolerance):
    """zfp (zfpy), fixed-accuracy mode with accuracy tolerance / sqrt(3), one (F, V) array per
    axis. zfp's accuracy is a target, not a promise; should the Euclidean error exceed the
    tolerance, the accuracy is halved until it holds (never observed on the test data)."""
    import zfpy
    accuracy = tolerance / math.sqrt(3)
    while True:
        total, out = 0, []
        for axis in _per_axis(frames):
            data = zfpy.compress_numpy(axis, tolerance=accuracy)
            total += len(data)
            out.append(zfpy.decompress_numpy(data))
        back = np.stack(out, axis=-1)
        if np.linalg.norm(back.astype(np.float64) - frames, axis=2).max() <= tolerance:
            return total, back
        accuracy /= 2


def fpzip_lossless(frames, tolerance=None):
    """fpzip, lossless (precision 0), the three axes as one (3, F, V) float32 array."""
    import fpzip
    axes = np.ascontiguousarray(frames.transpose(2, 0, 1))
    data = fpzip.compress(axes, precision=0)
    back = fpzip.decompress(data).reshape(axes.shape).transpose(1, 2, 0)
    return len(data), np.ascontiguousarray(back)


def pcodec_lossless(frames, tolerance=None):
    """pcodec (standalone format, default level), lossless, the floats in trajectory order
    (per axis, per vertex, all frames: the order that compressed best on the sample)."""
    from pcodec import ChunkConfig, standalone
    trajectories = np.ascontiguousarray(frames.transpose(2, 1, 0)).ravel()
    data = standalone.simple_compress(trajectories, ChunkConfig())
    back = standalone.simple_decompress(data).reshape(frames.shape[2], frames.shape[1], frames.shape[0])
    return len(data), np.ascontiguousarray(back.transpose(2, 1, 0))
