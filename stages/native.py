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

from stages.entropy import HUGE_PAGE_BYTES, few_faults_empty, width_for

VERSION = 21
_LIB_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_native.so")


class _Codes(dict):
    """name -> code of the C kernels' layout and spatial-mode enums: the name's index in the
    codec's own tuple (stages/layout.py AXES, stages/spatial.py MODES), read on first use
    (those modules import this one)."""

    def __init__(self, module: str, table: str):
        super().__init__()
        self._source = (module, table)

    def __missing__(self, name):
        import importlib
        module, table = self._source
        self.update({n: i for i, n in enumerate(getattr(importlib.import_module(module), table))})
        return dict.__getitem__(self, name)


_AXES = _Codes("stages.layout", "AXES")
_SPATIAL = _Codes("stages.spatial", "MODES")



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
    decode = [ptr, i64, i64, i64, i32, i32, ptr, i32, ptr, ptr, ptr, i32, ptr, i64]
    affine = decode[:11] + [ptr, ptr, i64, ptr, i32, i32, i64]
    for name, args in (("inter", decode), ("frame", decode), ("affine", affine), ("affine_frame", affine)):
        getattr(lib, f"animz_decode_{name}_points").argtypes = args + [ctypes.c_double, ptr]
        getattr(lib, f"animz_decode_{name}_lattice").argtypes = args + [ptr]
        for output in ("points", "lattice"):
            getattr(lib, f"animz_decode_{name}_{output}").restype = ctypes.c_int
    for suffix in ("", "32"):  # int64 and int32 lattices
        getattr(lib, f"animz_quantize{suffix}").restype = None
        getattr(lib, f"animz_quantize{suffix}").argtypes = [ptr, i64, ctypes.c_double, ptr]
        getattr(lib, f"animz_measure{suffix}").restype = None
        getattr(lib, f"animz_measure{suffix}").argtypes = [ptr, ptr, i64, ctypes.c_double, ptr, ptr]
        getattr(lib, f"animz_encode_inter_planes{suffix}").restype = ctypes.c_int
        getattr(lib, f"animz_encode_inter_planes{suffix}").argtypes = \
            [ptr, i64, i64, i32, i32, ptr, ptr, ptr, ptr, i32, i32, i64, ptr, ptr, ptr]
        getattr(lib, f"animz_inter_cost{suffix}").restype = ctypes.c_int
        getattr(lib, f"animz_inter_cost{suffix}").argtypes = [ptr, i64, i64, i32, i32, ptr, ptr, ptr, ptr, ptr, ptr]
    lib.animz_requantize.restype = None
    lib.animz_requantize.argtypes = [ptr, i64, i64, ctypes.c_double, ptr]
    for name in ("inter", "frame"):  # chunks coded against earlier frames (animz.reference)
        getattr(lib, f"animz_decode_{name}_referenced").argtypes = decode + [ctypes.c_double, ptr, ptr]
        getattr(lib, f"animz_decode_{name}_referenced").restype = ctypes.c_int
    lib.animz_max_abs.restype = ctypes.c_double
    lib.animz_max_abs.argtypes = [ptr, i64, ptr]
    lib.animz_max_abs_frames.restype = ctypes.c_double
    lib.animz_max_abs_frames.argtypes = [ptr, i64, i64, ptr]
    lib.animz_quantize_frames32.restype = None
    lib.animz_quantize_frames32.argtypes = [ptr, i64, i64, ctypes.c_double, ptr]
    lib.animz_measure_frames32.restype = None
    lib.animz_measure_frames32.argtypes = [ptr, ptr, i64, i64, ctypes.c_double, ptr, ptr]
    lib.animz_cut_costs.restype = None
    lib.animz_cut_costs.argtypes = [ptr, ptr, i64, i64, ctypes.c_double, ptr, ptr, i64, ptr, ptr]
    lib.animz_edge_csr.restype = i64
    lib.animz_first_equal_rows.restype = i64
    lib.animz_first_equal_rows.argtypes = [ptr, i64, i64, ptr]
    lib.animz_first_equal_columns.restype = i64
    lib.animz_first_equal_columns.argtypes = [ptr, i64, i64, i64, ptr, i64, ptr]
    lib.animz_edge_csr.argtypes = [ptr, i64, ptr, i64, ptr, ptr]
    lib.animz_choose_lattice.restype = ctypes.c_int
    lib.animz_choose_lattice.argtypes = [ptr, i64, i64, ctypes.c_double, ctypes.c_double, ptr, ptr, ptr, i32, ptr, ptr,
                                         ptr, i32, ptr, i32, ptr, ptr]
    lib.animz_choose_frame.restype = ctypes.c_int
    lib.animz_choose_frame.argtypes = [ptr, i64, ptr, i64, i64, ptr, ptr, ptr, i32, ptr, i32, ptr, ptr, ptr, ptr]
    lib.animz_octahedral_errors.restype = None
    lib.animz_octahedral_errors.argtypes = [ptr, i64, ptr, ptr, ptr, i64, ptr, i64, ctypes.c_double, ptr]
    lib.animz_move_lattice.restype = None
    lib.animz_move_lattice.argtypes = [ptr, i32, ptr, i64, i32]
    lib.animz_spanning_forest.restype = i64
    lib.animz_spanning_forest.argtypes = [ptr, ptr, i64, ptr, ptr, ptr]
    lib.animz_earlier_neighbours.restype = i64
    lib.animz_earlier_neighbours.argtypes = [ptr, ptr, i64, ptr, ptr, ptr]
    lib.animz_unzigzag_planes.restype = None
    lib.animz_unzigzag_planes.argtypes = [ptr, i64, i64, ptr]
    lib.animz_bits_from_bytes.restype = None
    lib.animz_bits_from_bytes.argtypes = [ptr, i64, ptr]
    lib.animz_bytes_from_bits.restype = i64
    lib.animz_bytes_from_bits.argtypes = [ptr, i64, ptr]
    lib.animz_forest_from_stream.restype = ctypes.c_int
    lib.animz_forest_from_stream.argtypes = [ptr, i64, i64, ptr, ptr, ptr]
    lib.animz_decode_key.restype = ctypes.c_int
    lib.animz_decode_key.argtypes = [ptr, i64, i64, i32, i32, ptr, ptr, i64, ptr]
    return lib


_lib = _load()


def available() -> bool:
    return _lib is not None


def _ptr(a: np.ndarray) -> int:
    """The address of ``a``'s data (half the cost of ``data_as``, which small meshes pay per
    frame); it holds no reference: every caller keeps ``a`` in a name across the call."""
    return a.ctypes.data


def decode_inter(planes: np.ndarray, frames: int, vertices: int, axes: str, forest_order: bool,
                 forest, spatial: str, temporal_order: int, key: np.ndarray, upto: int,
                 step: float | None, separate: bool = False, reference=None):
    """Frames 0..upto of a delta/velocity chunk from the inter stream's byte planes
    (``planes``: (width, frames*vertices*3) uint8); ``upto`` = -j: frame j alone, (V, 3).
    ``step`` given: float32 points, (upto+1, V, 3), or with ``separate`` a list of (V, 3)
    arrays (fresh frame-sized allocations reuse freed memory; one big array would be new
    pages each chunk); None: the int64 lattice. ``reference`` (with ``step``): the float32
    points each output frame is coded against (``animz.reference``), (upto+1 or 1, V, 3)."""
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    key = np.ascontiguousarray(key, dtype=np.int64)
    order, parent, nb_ptr, nb_idx = _forest_args(forest, spatial)
    args = (_ptr(planes), planes.shape[0], frames, vertices, _AXES[axes], int(forest_order), _ptr(order),
            _SPATIAL[spatial], _ptr(parent), _ptr(nb_ptr), _ptr(nb_idx), temporal_order, _ptr(key))
    if reference is not None:  # (k, V, 3) or k separate (V, 3) frames: row pointers, no stacked copy
        reference = [np.ascontiguousarray(r, dtype=np.float32) for r in reference]
        if step is None or len(reference) != (1 if upto < 0 else upto + 1) or \
                any(r.shape != (vertices, 3) for r in reference):
            raise ValueError(f"{len(reference)} referenced frames, not one for each frame up to {upto}")
    return _decode("inter", "frame", args, vertices, upto, step, separate, reference)


def decode_affine(planes: np.ndarray, frames: int, vertices: int, axes: str, forest_order: bool, forest,
                  spatial: str, key: np.ndarray, labels: np.ndarray, params: np.ndarray, a_bits: int, b_bits: int,
                  upto: int, step: float | None, separate: bool = False):
    """``decode_inter`` for an affine-predicted chunk: ``labels`` (V,) checked to be in
    0..S-1, ``params`` (at least |upto|, S, 3, 4) int64, summed over time and range-checked
    (``AffinePredictor.side``)."""
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    key = np.ascontiguousarray(key, dtype=np.int64)
    labels = np.ascontiguousarray(labels, dtype=np.int32)
    params = np.ascontiguousarray(params, dtype=np.int64)
    if params.ndim != 4 or params.shape[0] < abs(upto) or params.shape[2:] != (3, 4):
        raise ValueError(f"affine parameters of shape {list(params.shape)} for {abs(upto)} frames")
    order, parent, nb_ptr, nb_idx = _forest_args(forest, spatial)
    args = (_ptr(planes), planes.shape[0], frames, vertices, _AXES[axes], int(forest_order), _ptr(order),
            _SPATIAL[spatial], _ptr(parent), _ptr(nb_ptr), _ptr(nb_idx), _ptr(key), _ptr(labels), params.shape[1],
            _ptr(params), int(a_bits), int(b_bits))
    return _decode("affine", "affine_frame", args, vertices, upto, step, separate)


def _decode(frames_kernel: str, frame_kernel: str, args: tuple, vertices: int, upto: int, step, separate: bool,
            reference=None):
    """Allocate the output ``decode_inter`` describes and run the export that fills it:
    animz_decode_{frames_kernel or, for upto = -j, frame_kernel}_{points, referenced or lattice}."""
    single = upto < 0  # -target: that frame alone
    frames = -upto if single else upto
    name = frame_kernel if single else frames_kernel
    points = lattice = None
    if step is None:
        lattice = np.empty((vertices, 3) if single else (frames + 1, vertices, 3), np.int64)
        rc = getattr(_lib, f"animz_decode_{name}_lattice")(*args, frames, _ptr(lattice))
    elif single:
        points = few_faults_empty((vertices, 3), np.float32)  # a frame alone: often a cold process's
        if reference is None:
            rc = getattr(_lib, f"animz_decode_{name}_points")(*args, frames, float(step), _ptr(points))
        else:
            rc = getattr(_lib, f"animz_decode_{name}_referenced")(*args, frames, float(step), _ptr(points),
                                                                  _ptr(reference[0]))
    else:
        points = [np.empty((vertices, 3), np.float32) for _ in range(frames + 1)] if separate \
            else np.empty((frames + 1, vertices, 3), np.float32)
        rows = (ctypes.c_void_p * (frames + 1))(*[p.ctypes.data for p in points])
        if reference is None:
            rc = getattr(_lib, f"animz_decode_{name}_points")(*args, frames, float(step), rows)
        else:
            refs = (ctypes.c_void_p * (frames + 1))(*[r.ctypes.data for r in reference])
            rc = getattr(_lib, f"animz_decode_{name}_referenced")(*args, frames, float(step), rows, refs)
    if rc != 0:
        raise MemoryError("animz native decode: out of memory")
    return points if points is not None else lattice


def requantize(frames, step: float, separate: bool = False):
    """float32 ``frames`` ((k, V, 3) or k (V, 3) arrays) on the lattice of ``step`` and back:
    a chunk coded against them whose residuals are all zero. A (k, V, 3) array, or with
    ``separate`` k (V, 3) arrays."""
    frames = [np.ascontiguousarray(f, dtype=np.float32) for f in frames]
    if any(f.shape != frames[0].shape for f in frames):
        raise ValueError("frames of more than one shape")
    out = [np.empty(frames[0].shape, np.float32) for _ in frames] if separate else \
        few_faults_empty((len(frames), *frames[0].shape), np.float32)
    rows = (ctypes.c_void_p * len(frames))(*[f.ctypes.data for f in frames])
    outs = (ctypes.c_void_p * len(frames))(*[o.ctypes.data for o in out])
    _lib.animz_requantize(rows, len(frames), frames[0].size, float(step), outs)
    return out


def quantize(points: np.ndarray, step: float, dtype=np.int64) -> np.ndarray:
    """``UniformQuantizer.encode`` of float32 points; ``dtype`` int32 only when the caller has
    checked the values fit (``pipeline.chunk.quantize_points``)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty(points.shape, dtype)
    kernel = _lib.animz_quantize32 if out.dtype == np.int32 else _lib.animz_quantize
    kernel(_ptr(points), points.size, float(step), _ptr(out))
    return out


def _lattice(lattice) -> tuple:
    """(the lattice as the kernels read it: int32 kept as it is, else int64; its ``...32``
    kernel-name suffix)."""
    if isinstance(lattice, np.ndarray) and lattice.dtype == np.int32:
        return np.ascontiguousarray(lattice), "32"
    return np.ascontiguousarray(lattice, dtype=np.int64), ""


def max_abs(points: np.ndarray) -> tuple:
    """(largest |coordinate|, all finite) of float32 points, in one pass."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    finite = ctypes.c_int32()
    value = _lib.animz_max_abs(_ptr(points), points.size, ctypes.byref(finite))
    return value, bool(finite.value)


class Frames(list):
    """A chunk's frames (one shape) as contiguous float32 arrays, with the C array of their
    addresses that the ``..._frames`` kernels read: made once for all of them."""

    def __init__(self, frames):
        super().__init__(np.ascontiguousarray(f, dtype=np.float32) for f in frames)
        if not self or any(f.shape != self[0].shape for f in self):
            raise ValueError("frames must be one or more arrays of one shape")
        self.rows = (ctypes.c_void_p * len(self))(*[f.ctypes.data for f in self])


def _frames(frames) -> Frames:
    return frames if isinstance(frames, Frames) else Frames(frames)


def max_abs_frames(frames) -> tuple:
    """``max_abs`` of frames as if stacked: (largest |coordinate|, all finite)."""
    frames = _frames(frames)
    finite = ctypes.c_int32()
    value = _lib.animz_max_abs_frames(frames.rows, len(frames), frames[0].size, ctypes.byref(finite))
    return value, bool(finite.value)


def quantize_frames(frames, step: float) -> np.ndarray:
    """``quantize(np.stack(frames), step, np.int32)`` without the stacked copy (the caller has
    checked the values fit)."""
    frames = _frames(frames)
    out = np.empty((len(frames), *frames[0].shape), np.int32)
    _lib.animz_quantize_frames32(frames.rows, len(frames), frames[0].size, float(step), _ptr(out))
    return out


def measure_frames(frames, lattice: np.ndarray, step: float) -> tuple:
    """``measure(np.stack(frames), lattice, step)`` of an int32 lattice, to the last bit."""
    frames = _frames(frames)
    lattice = np.ascontiguousarray(lattice, dtype=np.int32)
    if lattice.size != len(frames) * frames[0].size:
        raise ValueError("lattice does not hold the frames' values")
    mx, total = ctypes.c_double(), ctypes.c_double()
    _lib.animz_measure_frames32(frames.rows, _ptr(lattice), len(frames), frames[0].size // 3, float(step),
                                ctypes.byref(mx), ctypes.byref(total))
    return mx.value, total.value


def measure(points: np.ndarray, lattice: np.ndarray, step: float) -> tuple:
    """(max, summed square) Euclidean error of the float32 decoding of ``lattice``."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    lattice, suffix = _lattice(lattice)
    mx, total = ctypes.c_double(), ctypes.c_double()
    getattr(_lib, f"animz_measure{suffix}")(_ptr(points), _ptr(lattice), points.size // 3, float(step), ctypes.byref(mx),
                       ctypes.byref(total))
    return mx.value, total.value


def _forest_args(forest, spatial: str) -> tuple:
    """order, parent and (for the mean mode; otherwise unread) the earlier-neighbour CSR."""
    order, parent = forest.native_order_parent
    nb_ptr, nb_idx = forest.native_neighbours if spatial == "mean" else (order, order)
    return order, parent, nb_ptr, nb_idx


def _inter_args(lattice, forest, temporal_order, spatial):
    """(the lattice kept alive, its kernel suffix, the arguments); temporal_order 0:
    ``lattice`` holds temporal residual rows already (one per inter frame)."""
    lattice, suffix = _lattice(lattice)
    order, parent, nb_ptr, nb_idx = _forest_args(forest, spatial)
    frames, vertices = lattice.shape[0] - (temporal_order != 0), lattice.shape[1]
    return lattice, suffix, (_ptr(lattice), frames, vertices, temporal_order, _SPATIAL[spatial], _ptr(order), _ptr(parent),
                     _ptr(nb_ptr), _ptr(nb_idx))


def inter_cost(lattice, forest, temporal_order: int, spatial: str, frames: int | None = None) -> int:
    """Bit cost (sum of zigzag code bit lengths) of the inter stream of ``lattice``, of its
    first ``frames`` inter frames only if given (the layout does not change it)."""
    return inter_cost_and_width(lattice, forest, temporal_order, spatial, frames)[0]


def inter_cost_and_width(lattice, forest, temporal_order: int, spatial: str, frames: int | None = None) -> tuple:
    """(``inter_cost``, the byte width of those codes: what ``inter_payload`` of the same
    frames finds, so its one pass writes no plane too many)."""
    if frames is not None:
        lattice = lattice[:int(frames) + 1]
    keep, suffix, args = _inter_args(lattice, forest, temporal_order, spatial)
    top, bits = ctypes.c_uint64(), ctypes.c_int64()
    if getattr(_lib, f"animz_inter_cost{suffix}")(*args, ctypes.byref(top), ctypes.byref(bits)) != 0:
        raise MemoryError("animz native encode: out of memory")
    return bits.value, width_for(top.value)


def inter_payload(lattice, forest, temporal_order: int, spatial: str, layout, guess: int = 2) -> np.ndarray:
    """The entropy stage's payload (width byte, then byte planes) of the inter stream: one
    pass writing ``guess`` planes, a second only when the codes turn out wider."""
    keep, suffix, args = _inter_args(lattice, forest, temporal_order, spatial)
    kernel = getattr(_lib, f"animz_encode_inter_planes{suffix}")
    args += (_AXES[layout.axes], int(layout.vertices == "forest"))
    count = args[1] * args[2] * 3
    top, bits = ctypes.c_uint64(), ctypes.c_int64()
    width = guess
    while True:
        buffer = None  # a too-narrow pass's buffer is freed before the wider one is allocated
        buffer = np.empty(1 + width * count, np.uint8)
        if kernel(*args, width, ctypes.c_void_p(buffer.ctypes.data + 1),
                                        ctypes.byref(top), ctypes.byref(bits)) != 0:
            raise MemoryError("animz native encode: out of memory")
        need = width_for(top.value)
        if need <= width:
            buffer[0] = need
            return buffer[:1 + need * count]  # the first planes are the narrower payload
        width = need


class CutCosts:
    """(inter, intra) bit costs of ``now`` after ``previous`` for the keyframe decision, over
    every ``stride``-th vertex, on one forest frame after frame: the forest's addresses and the
    outputs are set up once (on a small mesh the call's ctypes overhead was a fifth of its time)."""

    def __init__(self, forest):
        _, parent = forest.native_order_parent
        roots = forest.native_roots
        self._inter, self._intra = ctypes.c_int64(), ctypes.c_int64()
        self._keep = parent, roots  # the addresses below stay valid while this object lives
        self._tail = (_ptr(parent), _ptr(roots), roots.size, ctypes.byref(self._inter), ctypes.byref(self._intra))

    def __call__(self, now: np.ndarray, previous: np.ndarray, inverse_step: float, stride: int) -> tuple:
        now = np.ascontiguousarray(now, dtype=np.float32)
        previous = np.ascontiguousarray(previous, dtype=np.float32)
        _lib.animz_cut_costs(_ptr(now), _ptr(previous), now.shape[0], int(stride), float(inverse_step), *self._tail)
        return self._inter.value, self._intra.value


def first_equal_rows(rows: np.ndarray) -> np.ndarray:
    """Per row of a 2-D array, the index of the first row equal to it (``stages.weld``'s rule)."""
    rows = np.ascontiguousarray(rows)
    first = np.empty(rows.shape[0], np.int64)
    if _lib.animz_first_equal_rows(_ptr(rows), rows.shape[0], rows.strides[0] if rows.shape[0] else 0,
                                   _ptr(first)) < 0:
        raise MemoryError("animz native weld: out of memory")
    return first


def first_equal_columns(lattice: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Per candidate vertex of an (N, V, W) lattice, the index (into ``candidates``) of the
    first candidate whose trajectory equals its own, read in place."""
    lattice = np.ascontiguousarray(lattice)
    candidates = np.ascontiguousarray(candidates, dtype=np.int64)
    first = np.empty(candidates.size, np.int64)
    row = lattice.strides[1] if lattice.shape[1] else 0
    if _lib.animz_first_equal_columns(_ptr(lattice), lattice.shape[0], lattice.shape[1], row, _ptr(candidates),
                                      candidates.size, _ptr(first)) < 0:
        raise MemoryError("animz native weld: out of memory")
    return first


def choose_lattice(frames, lattice: np.ndarray, step: float, limit_sq: float, member_ptr: np.ndarray,
                   members: np.ndarray, forest, temporal_order: int, spatial: str) -> tuple:
    """``pipeline.rdo.choose_lattice``: (codes (N, U) uint8, largest squared error, their sum);
    ``frames`` a list of (P, 3) float32 point arrays or an (N, P, 3) array, ``lattice`` int32
    or int64."""
    frames = _frames(frames)
    member_ptr = np.ascontiguousarray(member_ptr, dtype=np.int64)
    members = np.ascontiguousarray(members, dtype=np.int64)
    lattice, suffix = _lattice(lattice)
    codes = np.empty(lattice.shape[:2], np.uint8)
    stats = np.zeros(2, np.float64)
    order, parent, nb_ptr, nb_idx = _forest_args(forest, spatial)
    if _lib.animz_choose_lattice(frames.rows, lattice.shape[0], lattice.shape[1], float(step), float(limit_sq),
                                 _ptr(member_ptr), _ptr(members), _ptr(order), _SPATIAL[spatial], _ptr(parent),
                                 _ptr(nb_ptr), _ptr(nb_idx), int(temporal_order), _ptr(lattice), int(suffix == "32"),
                                 _ptr(codes), _ptr(stats)) != 0:
        raise MemoryError("animz native lattice choice: out of memory")
    return codes, float(stats[0]), float(stats[1])


def choose_frame(errors: np.ndarray, offsets: np.ndarray, nearest: np.ndarray, prev: np.ndarray, back: np.ndarray,
                 temporal_order: int, forest, spatial: str) -> np.ndarray:
    """One frame of ``pipeline.rdo.choose_among``: (U, W) int64 chosen from ``nearest`` (U, W)
    and the candidates' ``errors`` (U, K) over the bound; ``prev``/``back`` the chosen frames
    t-1 and t-2 (``back`` read for temporal order 2 only)."""
    errors = np.ascontiguousarray(errors, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    nearest, prev, back = (np.ascontiguousarray(a, dtype=np.int64) for a in (nearest, prev, back))
    rows, width = nearest.shape
    if errors.shape != (rows, offsets.shape[0]) or offsets.shape[1:] != (width,) or prev.shape != nearest.shape \
            or back.shape != nearest.shape or forest.order.size != rows:
        raise ValueError("choose_frame: errors, offsets, frames and forest do not fit")
    order, parent, nb_ptr, nb_idx = _forest_args(forest, spatial)
    out = np.empty_like(nearest)
    if _lib.animz_choose_frame(_ptr(errors), offsets.shape[0], _ptr(offsets), width, rows, _ptr(nearest), _ptr(prev),
                               _ptr(back), int(temporal_order), _ptr(order), _SPATIAL[spatial], _ptr(parent),
                               _ptr(nb_ptr), _ptr(nb_idx), _ptr(out)) != 0:
        raise MemoryError("animz native lattice choice: out of memory")
    return out


def members_fit(member_ptr: np.ndarray, members: np.ndarray, rows: int, points: int) -> bool:
    """Whether ``member_ptr`` (rows + 1) and ``members`` give each of ``rows`` lattice rows one
    or more of ``points`` point rows (``pipeline.rdo.members_of``'s layout): what the choice
    kernels read without bounds checks."""
    member_ptr, members = np.asarray(member_ptr), np.asarray(members)
    return member_ptr.shape == (rows + 1,) and member_ptr[0] == 0 and member_ptr[-1] == members.size and \
        not (np.diff(member_ptr) < 1).any() and (not members.size or 0 <= members.min() <= members.max() < points)


def octahedral_errors(values: np.ndarray, member_ptr: np.ndarray, members: np.ndarray, nearest: np.ndarray,
                      offsets: np.ndarray, scale: int, chord_sq: float) -> np.ndarray:
    """``pipeline.rdo.octahedral_errors`` for float32 values and float32 decoding: (U, K)."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    member_ptr, members, nearest, offsets = (np.ascontiguousarray(a, dtype=np.int64)
                                             for a in (member_ptr, members, nearest, offsets))
    rows = nearest.shape[0]
    if values.ndim != 2 or values.shape[1] != 3 or nearest.shape != (rows, 2) or offsets.ndim != 2 \
            or offsets.shape[1] != 2 or not members_fit(member_ptr, members, rows, values.shape[0]):
        raise ValueError("octahedral_errors: values, rows, members and offsets do not fit")
    out = np.empty((rows, offsets.shape[0]), np.float64)
    _lib.animz_octahedral_errors(_ptr(values), rows, _ptr(member_ptr), _ptr(members), _ptr(nearest),
                                 offsets.shape[0], _ptr(offsets), int(scale), float(chord_sq), _ptr(out))
    return out


def move_lattice(lattice: np.ndarray, codes: np.ndarray, sign: int) -> None:
    """``pipeline.rdo``'s move, in place on a C-contiguous int32 or int64 (N, U, 3) lattice."""
    codes = np.ascontiguousarray(codes, dtype=np.uint8)
    if not (lattice.flags.c_contiguous and lattice.dtype in (np.int32, np.int64)) or codes.shape != lattice.shape[:2]:
        raise ValueError("move_lattice moves a C-contiguous int32 or int64 lattice in place, a code per row")
    _lib.animz_move_lattice(_ptr(lattice), int(lattice.dtype == np.int32), _ptr(codes), codes.size, int(sign))


def edge_csr(face_counts: np.ndarray, face_indices: np.ndarray, vertices: int) -> tuple:
    """(indptr, indices) int64 of the polygon edge graph (distinct neighbours, unsorted); faces
    already checked (counts >= 1 summing to the indices, indices in range)."""
    counts = np.ascontiguousarray(face_counts, dtype=np.int64)
    idx = np.ascontiguousarray(face_indices, dtype=np.int64)
    indptr = np.empty(vertices + 1, np.int64)
    indices = np.empty(max(2 * idx.size, 1), np.int64)
    nnz = _lib.animz_edge_csr(_ptr(counts), counts.size, _ptr(idx), vertices, _ptr(indptr), _ptr(indices))
    if nnz < 0:
        raise MemoryError("animz native forest: out of memory")
    return indptr, indices[:nnz].copy()


def spanning_forest(face_counts: np.ndarray, face_indices: np.ndarray, vertices: int) -> tuple:
    """(indptr, indices, order, parent, level ends) of the edge graph's breadth-first forest;
    faces already checked (counts >= 1 summing to the indices, indices in range)."""
    indptr, indices = edge_csr(face_counts, face_indices, vertices)
    order, parent, ends = np.empty(vertices, np.int64), np.empty(vertices, np.int64), np.empty(vertices + 1, np.int64)
    levels = _lib.animz_spanning_forest(_ptr(indptr), _ptr(indices), vertices, _ptr(parent), _ptr(order), _ptr(ends))
    if levels < 0:
        raise MemoryError("animz native forest: out of memory")
    return indptr, indices, order, parent, ends[:levels].copy()


def earlier_neighbours(indptr: np.ndarray, indices: np.ndarray, depth: np.ndarray) -> tuple:
    """(indptr, indices) int64 of the edge graph's rows kept where the neighbour is on a
    shallower level (``SpanningForest.earlier_neighbours``, from the native CSR)."""
    indptr = np.ascontiguousarray(indptr, dtype=np.int64)
    indices = np.ascontiguousarray(indices, dtype=np.int64)
    depth = np.ascontiguousarray(depth, dtype=np.int64)
    vertices = depth.size
    out_ptr, out_idx = np.empty(vertices + 1, np.int64), np.empty(max(int(indptr[vertices]), 1), np.int64)
    kept = _lib.animz_earlier_neighbours(_ptr(indptr), _ptr(indices), vertices, _ptr(depth), _ptr(out_ptr),
                                         _ptr(out_idx))
    return out_ptr, out_idx[:kept]


def unzigzag_planes(planes: np.ndarray) -> np.ndarray:
    """The int64 values of zstd-planes byte planes ((width, count) uint8): ``unzigzag`` of
    the codes the planes spell."""
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    out = few_faults_empty(planes.shape[1], np.int64)
    _lib.animz_unzigzag_planes(_ptr(planes), planes.shape[0], planes.shape[1], _ptr(out))
    return out


def bits_from_bytes(planes: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(width * 8, ceil(count / 8)) uint8 bit planes of (width, count) byte planes
    (``stages.entropy.bit_planes``), into ``out`` (C-contiguous, that shape) if given."""
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    width, count = planes.shape
    if out is None:
        out = np.empty((width * 8, -(-count // 8)), np.uint8)
    if out.shape != (width * 8, -(-count // 8)) or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError("bit planes output has the wrong shape or layout")
    for b in range(width):
        _lib.animz_bits_from_bytes(_ptr(planes[b]), count, _ptr(out[8 * b:8 * b + 8]))
    return out


def bytes_from_bits(bits: np.ndarray, count: int):
    """(width, count) uint8 byte planes of bit planes, or None when a padding bit is set
    (``stages.entropy.byte_planes``)."""
    bits = np.ascontiguousarray(bits, dtype=np.uint8)
    width = bits.shape[0] // 8
    if count < 0 or bits.ndim != 2 or bits.shape != (8 * width, -(-count // 8)):
        raise ValueError("bit planes have the wrong shape for their count")  # the kernel would read past them
    out = few_faults_empty((width, count), np.uint8, at=HUGE_PAGE_BYTES)  # one a chunk: large ones only
    bad = 0
    for b in range(width):
        plane = bits[8 * b:8 * b + 8]
        bad |= _lib.animz_bytes_from_bits(_ptr(plane), count, _ptr(out[b]))
    return None if bad else out


def forest_from_stream(values: np.ndarray, levels: int, vertices: int):
    """(order, parent, level ends) of a stored forest's integers, or None when they do not
    describe one (``pipeline.topology.forest_from_body`` checks the same on numpy)."""
    values = np.ascontiguousarray(values, dtype=np.int64)
    both = few_faults_empty((2, vertices), np.int64)  # order and parent on one huge page where large
    order, parent, ends = both[0], both[1], np.empty(levels, np.int64)
    rc = _lib.animz_forest_from_stream(_ptr(values), levels, vertices, _ptr(order), _ptr(parent), _ptr(ends))
    if rc == -1:
        raise MemoryError("animz native forest: out of memory")
    return None if rc else (order, parent, ends)


def decode_key(planes: np.ndarray, vertices: int, axes: str, forest_order: bool, forest) -> np.ndarray:
    """Keyframe lattice (V, 3) from its stream's byte planes ((width, V*3) uint8)."""
    planes = np.ascontiguousarray(planes, dtype=np.uint8)
    order, parent = forest.native_order_parent
    out = few_faults_empty((vertices, 3), np.int64)
    if _lib.animz_decode_key(_ptr(planes), planes.shape[0], vertices, _AXES[axes], int(forest_order), _ptr(order),
                             _ptr(parent), forest.native_roots.size, _ptr(out)) != 0:
        raise MemoryError("animz native decode: out of memory")
    return out
