"""Entropy stage: signed integer residuals <-> bytes (zigzag, narrowest width, byte planes, zstd).

Splitting the integers into byte planes puts the mostly-zero high bytes together, which zstd
then squeezes to almost nothing; the low bytes keep their spatial order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import zstandard

from stages.codec import Codec, register
from stages.errors import FormatError

_WIDTHS = (1, 2, 4, 8)
_DTYPES = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


def zigzag(values: np.ndarray) -> np.ndarray:
    """Signed -> unsigned codes (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...), in 32 bits when the
    values fit (half the memory), else 64."""
    flat = np.asarray(values)
    if flat.size == 0 or (-(1 << 31) <= int(flat.min()) and int(flat.max()) < (1 << 31)):
        v = flat.astype(np.int32)
        return ((v << 1) ^ (v >> 31)).view(np.uint32)
    v = flat.astype(np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def unzigzag(codes: np.ndarray) -> np.ndarray:
    """Inverse of ``zigzag``, as int64; codes narrower than 32 bits are undone in 32."""
    if codes.dtype.itemsize < 4:
        c = codes.astype(np.int32)
        return ((c >> 1) ^ -(c & 1)).astype(np.int64)
    c = codes.astype(np.uint64)
    return ((c >> np.uint64(1)).view(np.int64)) ^ -((c & np.uint64(1)).view(np.int64))


def narrowest_width(codes: np.ndarray) -> int:
    top = int(codes.max()) if codes.size else 0
    return next(w for w in _WIDTHS if top < (1 << (8 * w)))


def payload(residuals: np.ndarray) -> bytes:
    """Width byte, then the zigzag codes' byte planes, least significant plane first."""
    codes = zigzag(residuals.ravel())
    width = narrowest_width(codes)
    planes = codes.astype(_DTYPES[width]).view(np.uint8).reshape(-1, width).T
    return bytes([width]) + np.ascontiguousarray(planes).tobytes()


@register
@dataclass(frozen=True)
class ZstdResidualCodec(Codec):
    codec_id = "animz.entropy.zstd-planes"
    level: int = 19
    long_distance: bool = False  # zstd long-distance matching, 128 MiB window: repeats far apart

    def __post_init__(self):
        if not (isinstance(self.level, int) and 1 <= self.level <= 22):
            raise ValueError(f"zstd level must be 1..22, got {self.level!r}")
        if not isinstance(self.long_distance, bool):
            raise ValueError(f"long_distance must be true or false, got {self.long_distance!r}")

    def encode(self, residuals: np.ndarray) -> bytes:
        return self.compress(payload(residuals))

    def compress(self, payload) -> bytes:
        """zstd of a payload made by ``payload`` (or by the native kernels, byte for byte)."""
        if self.long_distance:
            params = zstandard.ZstdCompressionParameters.from_level(self.level, window_log=27, enable_ldm=True)
            return zstandard.ZstdCompressor(compression_params=params).compress(payload)
        return zstandard.ZstdCompressor(level=self.level).compress(payload)

    def decode(self, data: bytes, count: int) -> np.ndarray:
        """Decode exactly ``count`` residuals; anything else is a format error."""
        planes = self.decode_planes(data, count)
        codes = np.ascontiguousarray(planes.T).view(_DTYPES[planes.shape[0]]).ravel()
        return unzigzag(codes)

    def decode_planes(self, data: bytes, count: int) -> np.ndarray:
        """The stream's byte planes, (width, count) uint8, least significant first (zero-copy;
        what the native kernels read directly)."""
        expected = 1 + 8 * count
        try:
            declared = zstandard.frame_content_size(data)
        except zstandard.ZstdError as exc:
            raise FormatError(f"residual stream is not a zstd frame ({exc})") from None
        if declared > expected:  # a lying header must not make us allocate
            raise FormatError(f"residual stream declares {declared} bytes, at most {expected} allowed")
        try:
            payload = zstandard.ZstdDecompressor().decompress(data, max_output_size=expected)
        except zstandard.ZstdError as exc:
            raise FormatError(f"residual stream does not decompress ({exc})") from None
        if not payload or payload[0] not in _WIDTHS:
            raise FormatError("residual stream has no valid width byte")
        width = payload[0]
        if len(payload) != 1 + width * count:
            raise FormatError(f"residual stream holds {len(payload) - 1} bytes, "
                              f"expected {width * count}")
        return np.frombuffer(payload, dtype=np.uint8, offset=1).reshape(width, count)
