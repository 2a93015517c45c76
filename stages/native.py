"""Optional compiled kernels (stages/native.c, loaded with ctypes) for the hot decode loops.

The numpy code in the stages is the reference; these kernels compute the same integers and
the same float32 values, fused into one pass so the data is touched once. ``make install``
builds ``stages/_native.so``; without it (no C compiler, or ``ANIMZ_NATIVE=0``) everything
runs on numpy alone, just slower.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

VERSION = 1
_LIB_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_native.so")
_AXES = {"fva": 0, "avf": 1, "afv": 2}
_SPATIAL = {"none": 0, "parent": 1, "mean": 2}


def _load():
    if os.environ.get("ANIMZ_NATIVE", "1") == "0" or not os.path.exists(_LIB_PATH):
        return None
    try:
        lib = ctypes.CDLL(_LIB_PATH)
        lib.animz_native_version.restype = ctypes.c_int
        if lib.animz_native_version() != VERSION:
            return None
    except OSError:
        return None
    i64, i32, ptr = ctypes.c_int64, ctypes.c_int32, ctypes.c_void_p
    lib.animz_decode_inter.restype = ctypes.c_int
    lib.animz_decode_inter.argtypes = [ptr, i64, i64, i64, i32, i32, ptr, i32, ptr, ptr, ptr, i32, ptr,
                                       i64, ctypes.c_double, ptr, ptr]
    return lib


_lib = _load()


def available() -> bool:
    return _lib is not None


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.c_void_p)


def decode_inter(planes: np.ndarray, frames: int, vertices: int, axes: str, forest_order: bool,
                 forest, spatial: str, temporal_order: int, key: np.ndarray, upto: int,
                 step: float | None) -> np.ndarray:
    """Frames 0..upto of a delta/velocity chunk from the inter stream's byte planes
    (``planes``: (width, frames*vertices*3) uint8). ``step`` given: float32 points
    (upto+1, V, 3); None: the int64 lattice."""
    width = planes.shape[0]
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    key = np.ascontiguousarray(key, dtype=np.int64)
    order, parent = forest.native_order_parent
    nb_ptr, nb_idx = forest.native_neighbours if spatial == "mean" else (order, order)  # unread
    shape = (upto + 1, vertices, 3)
    points = np.empty(shape, np.float32) if step is not None else None
    lattice = None if step is not None else np.empty(shape, np.int64)
    rc = _lib.animz_decode_inter(
        _ptr(planes), width, frames, vertices, _AXES[axes], int(forest_order), _ptr(order),
        _SPATIAL[spatial], _ptr(parent), _ptr(nb_ptr), _ptr(nb_idx), temporal_order, _ptr(key),
        upto, float(step) if step is not None else 0.0,
        _ptr(points) if points is not None else None, _ptr(lattice) if lattice is not None else None)
    if rc != 0:
        raise MemoryError("animz native decode: out of memory")
    return points if points is not None else lattice
