"""Raw array -> bytes serialisation (zarr's "bytes" codec): little-endian values, no header.

For small float side data (the interpolation mode's affine parameters), usually followed by a
bytes -> bytes compressor.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.codec import ARRAY_BYTES, Codec, register
from stages.errors import FormatError

DTYPES = ("<f4", "<f8", "<i4", "<i8")


@register
@dataclass(frozen=True)
class RawBytes(Codec):
    codec_id = "animz.bytes.raw"
    kind = ARRAY_BYTES
    dtype: str = "<f4"

    def __post_init__(self):
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")

    def max_encoded_size(self, shape) -> int:
        return int(np.prod(shape, dtype=np.int64)) * np.dtype(self.dtype).itemsize

    def encode(self, array: np.ndarray, ctx=None) -> bytes:
        return np.ascontiguousarray(array, dtype=self.dtype).tobytes()

    def decode(self, data: bytes, ctx=None, shape=None) -> np.ndarray:
        if len(data) != self.max_encoded_size(shape):
            raise FormatError(f"raw {self.dtype} stream holds {len(data)} bytes, expected "
                              f"{self.max_encoded_size(shape)} for shape {list(shape)}")
        return np.frombuffer(data, self.dtype).reshape(shape)
