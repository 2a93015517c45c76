"""Entropy stage: signed integer residuals <-> bytes (zigzag, narrowest width, byte planes, zstd).

Splitting the integers into byte planes puts the mostly-zero high bytes together, which zstd
then squeezes to almost nothing; the low bytes keep their spatial order. Splitting them
further into bit planes (``zstd-bitplanes``) suits residuals of a few lattice steps, where a
byte carries less than the one bit Huffman coding spends on it at least: 3-8% smaller on
most classic sequences at 1e-3 and 1e-4, but larger where zstd finds byte repeats (repeating
motion, coarse bounds), so the encoder tries both.
"""
from __future__ import annotations

import mmap
from dataclasses import dataclass

import numpy as np
import zstandard

from stages.codec import ARRAY_BYTES, BYTES_BYTES, Codec, register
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


def width_for(top: int) -> int:
    """The narrowest byte width (1, 2, 4 or 8) holding codes up to ``top`` (the native kernels too)."""
    return next(w for w in _WIDTHS if int(top) < (1 << (8 * w)))


def narrowest_width(codes: np.ndarray) -> int:
    return width_for(codes.max() if codes.size else 0)


def payload(residuals: np.ndarray) -> bytes:
    """Width byte, then the zigzag codes' byte planes, least significant plane first."""
    codes = zigzag(residuals.ravel())
    width = narrowest_width(codes)
    planes = codes.astype(_DTYPES[width]).view(np.uint8).reshape(-1, width).T
    return bytes([width]) + np.ascontiguousarray(planes).tobytes()


BITS_BLOCK = 1 << 13  # bit-plane bytes per numpy step: temporaries under 1 MiB, whatever the stream


def bit_planes(planes: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(width, count) byte planes -> (8 * width, ceil(count / 8)) bit planes, least
    significant bit first: byte j of plane 8b + k holds bit k of byte plane b's bytes
    8j .. 8j + 7 in its bits 0..7 (zero past ``count``). The native kernel computes the same.
    Into ``out`` if given; ``BITS_BLOCK`` columns at a time (unpacked bits take 8x their bytes)."""
    width, count = planes.shape
    stride = -(-count // 8)
    if out is None:
        out = np.empty((width * 8, stride), np.uint8)
    for b in range(width):
        for j in range(0, stride, BITS_BLOCK):
            n = min(BITS_BLOCK, stride - j)
            block = planes[b, 8 * j:8 * (j + n)]
            if block.size < 8 * n:  # the last block: zero bits past ``count``
                block = np.concatenate([block, np.zeros(8 * n - block.size, np.uint8)])
            bits = np.unpackbits(block.reshape(n, 8, 1), axis=2, bitorder="little")  # [j, i, k]
            out[8 * b:8 * b + 8, j:j + n] = np.packbits(bits.transpose(2, 0, 1), axis=2, bitorder="little")[..., 0]
    return out


def byte_planes(bits: np.ndarray, count: int):
    """Inverse of ``bit_planes``: (width, count) byte planes, or None when a padding bit is set
    (``BITS_BLOCK`` columns at a time, as there)."""
    width, stride = bits.shape[0] // 8, bits.shape[1]
    if count < 0 or bits.shape != (8 * width, -(-count // 8)):  # as the native wrapper refuses them
        raise ValueError("bit planes have the wrong shape for their count")
    out = np.empty((width, count), np.uint8)
    for b in range(width):
        for j in range(0, stride, BITS_BLOCK):
            n = min(BITS_BLOCK, stride - j)
            unpacked = np.unpackbits(bits[8 * b:8 * b + 8, j:j + n, None], axis=2, bitorder="little")  # [k, j, i]
            block = np.packbits(unpacked.transpose(1, 2, 0), axis=2, bitorder="little").reshape(8 * n)
            end = min(count - 8 * j, 8 * n)
            if block[end:].any():
                return None
            out[b, 8 * j:8 * j + end] = block[:end]
    return out


def zstd_compress(data, level: int, long_distance: bool = False) -> bytes:
    if long_distance:  # 128 MiB window: repeats far apart; a decoder needs nothing more
        params = zstandard.ZstdCompressionParameters.from_level(level, window_log=27, enable_ldm=True)
        return zstandard.ZstdCompressor(compression_params=params).compress(data)
    return zstandard.ZstdCompressor(level=level).compress(data)


POPULATE_BYTES = 1 << 20  # outputs from this size on may go into pages mapped in one go
HUGE_PAGE_BYTES = 1 << 22  # numpy asks for transparent huge pages for arrays from this size on
HUGE_PAGE = 1 << 21        # x86-64's: only the whole ones inside an array can be huge
FEW_FAULTS_BYTES = 1 << 20  # arrays a cold reader fills from this size on go on huge pages
_populate = [True]  # until the process's first large output


def few_faults_empty(shape, dtype, at: int = FEW_FAULTS_BYTES) -> np.ndarray:
    """``np.empty(shape, dtype)``, on huge pages (``huge_page_empty``) from ``at`` bytes on: a
    cold process's stored forest of the crowd (1.6 MB of values, then its order and parent)
    took 970 page faults of 4 KiB, 6.3 ms. Arrays made for every chunk pass a larger ``at``:
    in animz's own process the heap serves them without faults, and a 1 MB one on huge pages
    took a second decode 271 faults there (0-5 on the heap)."""
    dtype = np.dtype(dtype)
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size < at:
        return np.empty(shape, dtype)
    return huge_page_empty(max(size, HUGE_PAGE))[:size].view(dtype).reshape(shape)


def huge_page_empty(size: int) -> np.ndarray:
    """An uninitialised uint8 array of ``size`` bytes (``HUGE_PAGE`` or more: the allocation is
    then ``HUGE_PAGE_BYTES`` or more, which numpy advises) starting on a huge page and padded
    to a whole one: every page it touches can be a huge page (a malloc'd array keeps 4 KiB
    pages at its unaligned ends: 953 faults cold on a 15 MB stream of the crowd's, 8 of 2
    MiB aligned; its 2.4 MB key lattice, 599 faults unadvised)."""
    whole = -(-size // HUGE_PAGE) * HUGE_PAGE
    raw = np.empty(whole + HUGE_PAGE, np.uint8)
    start = -raw.ctypes.data % HUGE_PAGE
    return raw[start:start + size]


def zstd_decompress(data: bytes, bound: int, what: str, large_pages: bool = False):
    """One zstd frame holding at most ``bound`` bytes (a lying header must not make us allocate).
    ``large_pages`` (residual planes, read in place): a large output goes where pages cost
    fewer faults, as a buffer, not bytes. From ``HUGE_PAGE_BYTES`` on, a numpy array: numpy
    asks the kernel for transparent huge pages, so a 15 MB stream of the crowd decompresses
    cold in 3-5 ms against 11 ms into bytes (a fault a 4 KiB page, about 3 us each on a VM)
    and 8 ms into populated pages. From ``POPULATE_BYTES`` on, the process's first output
    goes into pages the kernel maps at once (``_populated``); later ones reuse freed pages."""
    try:
        declared = zstandard.frame_content_size(data)
    except zstandard.ZstdError as exc:
        raise FormatError(f"{what} is not a zstd frame ({exc})") from None
    if declared > bound:
        raise FormatError(f"{what} declares {declared} bytes, at most {bound} allowed")
    if large_pages and declared >= POPULATE_BYTES:
        out = None
        if declared >= HUGE_PAGE_BYTES:
            out = _into(huge_page_empty(declared), data)
        elif _populate[0]:
            _populate[0] = False
            out = _into(_populated(declared), data)
        if out is not None:
            return out
    try:
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=bound)
    except zstandard.ZstdError as exc:
        raise FormatError(f"{what} does not decompress ({exc})") from None


def _populated(size: int):
    """An anonymous mmap of ``size`` bytes populated at creation, or None: a cold process has
    no freed pages for its allocator to reuse, and the kernel maps a whole populated range
    faster than it serves the decompressor's page faults one by one (about 1.3 ms of 4 on a
    15 MB stream)."""
    if not hasattr(mmap, "MAP_POPULATE"):
        return None
    try:
        return mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | mmap.MAP_POPULATE)
    except OSError:
        return None


def _into(out, data: bytes):
    """``out`` (a writable buffer of the frame's declared size) holding the frame, as a
    memoryview; None unless the frame is well formed and ends there (then ``decompress``
    gives the verdict)."""
    if out is None:
        return None
    try:
        reader, view, done = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=False), \
            memoryview(out).cast("B"), 0
        while done < view.nbytes:
            n = reader.readinto(view[done:])
            if not n:
                return None
            done += n
        return view if reader.read(1) == b"" else None
    except (zstandard.ZstdError, OSError, ValueError):
        return None


def _check_level(level):
    if not (isinstance(level, int) and not isinstance(level, bool) and 1 <= level <= 22):
        raise ValueError(f"zstd level must be 1..22, got {level!r}")


def _count(shape) -> int:
    return int(np.prod(shape, dtype=np.int64)) if isinstance(shape, (tuple, list)) else int(shape)


def _width_byte(payload) -> int:
    """The byte width a residual stream's payload starts with (a format error unless valid)."""
    if not payload or payload[0] not in _WIDTHS:
        raise FormatError("residual stream has no valid width byte")
    return payload[0]


@register
@dataclass(frozen=True)
class ZstdResidualCodec(Codec):
    """array -> bytes: integers as one zstd frame of a width byte and zigzag byte planes."""
    codec_id = "animz.entropy.zstd-planes"
    kind = ARRAY_BYTES
    level: int = 19
    long_distance: bool = False  # zstd long-distance matching, 128 MiB window: repeats far apart

    def __post_init__(self):
        _check_level(self.level)
        if not isinstance(self.long_distance, bool):
            raise ValueError(f"long_distance must be true or false, got {self.long_distance!r}")

    def max_encoded_size(self, shape) -> int:
        """Largest payload (before zstd) of ``shape`` integers: the width byte and 8 planes."""
        return 1 + 8 * _count(shape)

    def encode(self, residuals: np.ndarray, ctx=None) -> bytes:
        return self.compress(payload(residuals))

    def compress(self, payload) -> bytes:
        """zstd of a payload made by ``payload`` (or by the native kernels, byte for byte)."""
        return zstd_compress(payload, self.level, self.long_distance)

    def compress_planes(self, planes: np.ndarray) -> bytes:
        """zstd of (width, ...) byte planes without the width byte: a trial's size (plan search)."""
        return zstd_compress(np.ascontiguousarray(planes), self.level, self.long_distance)

    def decode(self, data: bytes, ctx=None, shape=None) -> np.ndarray:
        """Exactly the integers of ``shape`` (a shape, or a count), int64; anything else is a
        format error."""
        planes = self.decode_planes(data, _count(shape))
        from stages import native  # it imports this module
        if native.available():
            values = native.unzigzag_planes(planes)
        else:
            values = unzigzag(np.ascontiguousarray(planes.T).view(_DTYPES[planes.shape[0]]).ravel())
        return values.reshape(shape) if isinstance(shape, (tuple, list)) else values

    def decode_planes(self, data: bytes, count: int) -> np.ndarray:
        """The stream's byte planes, (width, count) uint8, least significant first (zero-copy;
        what the native kernels read directly)."""
        payload = zstd_decompress(data, self.max_encoded_size(count), "residual stream", large_pages=True)
        width = _width_byte(payload)
        if len(payload) != 1 + width * count:
            raise FormatError(f"residual stream holds {len(payload) - 1} bytes, "
                              f"expected {width * count}")
        return np.frombuffer(payload, dtype=np.uint8, offset=1).reshape(width, count)


@register
@dataclass(frozen=True)
class ZstdBitPlanesCodec(ZstdResidualCodec):
    """array -> bytes: as ``zstd-planes``, each byte plane split into its 8 bit planes
    (``bit_planes``) before zstd; after the width byte, one byte of the count modulo 8 (so the
    planes' length and it fix the count exactly)."""
    codec_id = "animz.entropy.zstd-bitplanes"

    def max_encoded_size(self, shape) -> int:
        return 2 + 8 * 8 * -(-_count(shape) // 8)

    def compress(self, payload) -> bytes:
        """zstd of the bit planes of a ``payload``-made byte-plane payload."""
        data = np.frombuffer(payload, np.uint8)
        return self.compress_planes(data[1:].reshape(int(data[0]), -1))

    def compress_planes(self, planes: np.ndarray) -> bytes:
        """The stream ``compress`` makes of a payload holding these (width, ...) byte planes."""
        width = planes.shape[0]
        planes = np.ascontiguousarray(planes).reshape(width, -1)
        count = planes.shape[1]
        out = np.empty(2 + width * 8 * -(-count // 8), np.uint8)  # one buffer: no copy of the planes
        out[0], out[1] = width, count % 8
        from stages import native
        (native.bits_from_bytes if native.available() else bit_planes)(planes, out[2:].reshape(width * 8, -1))
        return zstd_compress(out, self.level, self.long_distance)

    def decode_planes(self, data: bytes, count: int) -> np.ndarray:
        payload = zstd_decompress(data, self.max_encoded_size(count), "residual stream", large_pages=True)
        width, stride = _width_byte(payload), -(-count // 8)
        if len(payload) < 2 or payload[1] != count % 8:
            said = "no count byte" if len(payload) < 2 else f"a count of {payload[1]} mod 8"
            raise FormatError(f"residual stream has {said}, expected {count % 8} for {count} integers")
        if len(payload) != 2 + width * 8 * stride:
            raise FormatError(f"residual stream holds {len(payload) - 2} bytes of bit planes, "
                              f"expected {width * 8 * stride} for {count} integers")
        bits = np.frombuffer(payload, dtype=np.uint8, offset=2).reshape(width * 8, stride)
        from stages import native
        planes = native.bytes_from_bits(bits, count) if native.available() else byte_planes(bits, count)
        if planes is None:
            raise FormatError("residual stream has bits set past its last integer")
        return planes


@register
@dataclass(frozen=True)
class ZstdCompressor(Codec):
    """bytes -> bytes: one zstd frame."""
    codec_id = "animz.compress.zstd"
    kind = BYTES_BYTES
    level: int = 19

    def __post_init__(self):
        _check_level(self.level)

    def encode(self, data: bytes, ctx=None) -> bytes:
        return zstd_compress(data, self.level)

    def decode(self, data: bytes, ctx=None, shape=None) -> bytes:
        """``shape``: (n,), the most bytes the frame may hold."""
        return zstd_decompress(data, _count(shape), "zstd stream")
