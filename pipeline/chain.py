"""One runner for every stream of a chunk: a declared chain of codecs, encoded forwards and
decoded in reverse (zarr v3's codec pipeline).

A stream is described as ``{"name", "shape", "codecs"}``: the codec configs in encode order,
array->array codecs first, then exactly one array->bytes codec, then bytes->bytes codecs.
Shapes are resolved forwards (each array->array codec's ``encoded_shape``) and every codec
decodes to the shape it was given. A stream whose array->bytes boundary holds no element is
the empty byte string. A codec that needs another stream of the chunk reads it by name from
the context, decoded once by its own chain. Whether a chain runs through a fused C kernel or
through the numpy codecs (the reference) is decided here, once per stream (``pipeline/fused.py``).
"""
from __future__ import annotations

import copy
import functools
import json
import math
from dataclasses import dataclass

import numpy as np

import stages.affine_predict  # noqa: F401  (each import registers its codecs)
import stages.components  # noqa: F401
import stages.entropy  # noqa: F401
import stages.interpolate  # noqa: F401
import stages.layout  # noqa: F401
import stages.normal_length  # noqa: F401
import stages.octahedral  # noqa: F401
import stages.quantize  # noqa: F401
import stages.quaternion  # noqa: F401
import stages.raw  # noqa: F401
import stages.reference  # noqa: F401
import stages.spatial  # noqa: F401
import stages.temporal  # noqa: F401
import stages.weld  # noqa: F401
from pipeline import fused
from stages.codec import ARRAY_ARRAY, ARRAY_BYTES, BYTES_BYTES, Codec, codec_from_config
from stages.errors import FormatError

MAX_ELEMENTS = 1 << 36  # no stream of a chunk (4096 frames x 200 M vertices x 3 at most) is larger


@dataclass(frozen=True)
class Select:
    """Which frames of a stream a reader wants: all, 0..``upto``, frame ``upto`` alone
    (``single``: (V, 3)), or all as a list of separate (V, 3) arrays (``separate``)."""
    upto: int | None = None
    single: bool = False
    separate: bool = False

    @property
    def limit(self):
        return None if self.upto is None else self.upto + 1


ALL, SEPARATE = Select(), Select(separate=True)


def through(j: int) -> Select:
    return Select(max(0, int(j)))


def frame(j: int) -> Select:
    return Select(int(j), single=True)


class ChainContext:
    """What codecs may read besides their input: the mesh's spanning forest, the chunk's
    times, the chunk's other streams by name (decoded lazily, once), ``reference``: the earlier
    frames of the track a chunk is coded against (``animz.reference``: a list of frame indices ->
    their float32 points), and, while a stream is decoded, ``limit``: how many of its leading
    frames are wanted (None: all)."""

    def __init__(self, forest=None, times=None, descriptors=(), data=None, arrays=None, reference=None):
        self.forest, self.times, self.limit, self.reference = forest, times, None, reference
        self._descriptors = {d["name"]: d for d in descriptors}
        self._data = data or {}
        self._arrays = dict(arrays or {})
        self._opening: set = set()

    def with_limit(self, limit):
        if limit == self.limit:
            return self
        other = copy.copy(self)  # shares the streams and their memo
        other.limit = limit
        return other

    def with_forest(self, forest):
        """The same chunk's streams seen on another mesh (a welded chunk's inner codecs)."""
        other = copy.copy(self)
        other.forest = forest
        return other

    def stream(self, name: str) -> np.ndarray:
        """The decoded array of stream ``name`` (at encode time: the array handed over or put)."""
        if name not in self._arrays:
            if name not in self._descriptors:
                raise FormatError(f"chunk has no {name!r} stream")
            if name in self._opening:
                raise FormatError(f"stream {name!r} needs itself")
            self._opening.add(name)
            try:
                self._arrays[name] = decode_stream(self._descriptors[name], self._data.get(name, b""),
                                                   self.with_limit(None))
            finally:
                self._opening.discard(name)
        return self._arrays[name]

    def has(self, name: str) -> bool:
        return name in self._arrays or name in self._descriptors

    def put(self, name: str, array: np.ndarray) -> None:
        """Side data a codec writes at encode time (Draco's EncodePredictionData)."""
        self._arrays[name] = array


def build_chain(configs) -> tuple:
    """The codecs of a chain, checked: array->array*, one array->bytes, bytes->bytes*."""
    if not isinstance(configs, (list, tuple)) or not configs:
        raise FormatError("a stream needs a non-empty list of codecs")
    try:  # codecs are frozen: a chain seen before (every chunk of a file, mostly) is reused
        # JSON text as the key: 1, 1.0 and True are different configs (a dict key would merge them)
        key = tuple(c if isinstance(c, Codec) else json.dumps(c, sort_keys=True) for c in configs)
        hash(key)
    except (AttributeError, TypeError):
        return _build_chain(configs)
    return _cached_chain(key)


@functools.lru_cache(maxsize=256)
def _cached_chain(key: tuple) -> tuple:
    return _build_chain([c if isinstance(c, Codec) else json.loads(c) for c in key])


def _build_chain(configs) -> tuple:
    codecs = tuple(c if isinstance(c, Codec) else codec_from_config(c) for c in configs)
    kinds = [c.kind for c in codecs]
    head = next((i for i, k in enumerate(kinds) if k != ARRAY_ARRAY), len(kinds))
    if head == len(kinds) or kinds[head] != ARRAY_BYTES or any(k != BYTES_BYTES for k in kinds[head + 1:]):
        raise FormatError("codecs must go array->array, then one array->bytes, then bytes->bytes; got "
                          + ", ".join(f"{c.codec_id} ({c.kind})" for c in codecs))
    return codecs


def _boundary(codecs) -> int:
    return next(i for i, c in enumerate(codecs) if c.kind == ARRAY_BYTES)


def _checked_shape(shape) -> tuple:
    if not isinstance(shape, (list, tuple)) or not shape or \
            not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise FormatError(f"stream shape must be a non-empty list of non-negative integers, got {shape!r:.80}")
    if math.prod(shape) > MAX_ELEMENTS:
        raise FormatError(f"stream shape {list(shape)} is too large")
    return tuple(shape)


def chain_shapes(codecs, shape) -> list:
    """The input shape of every array codec and of the array->bytes codec, forwards."""
    shapes = [_checked_shape(shape)]
    for codec in codecs[:_boundary(codecs)]:
        shapes.append(_checked_shape(tuple(codec.encoded_shape(shapes[-1]))))
    return shapes


def encode_stream(codecs, array: np.ndarray, ctx: ChainContext) -> bytes:
    """The stream's bytes: every codec's ``encode`` in order (the numpy reference path)."""
    codecs = build_chain(codecs)
    top = _boundary(codecs)
    for codec in codecs[:top]:
        array = codec.encode(array, ctx)
        ctx = codec.inner_context(ctx)
    if np.asarray(array).size == 0:
        return b""
    data = codecs[top].encode(array, ctx)
    for codec in codecs[top + 1:]:
        data = codec.encode(data, ctx)
    return bytes(data)


def decode_stream(descriptor: dict, data: bytes, ctx: ChainContext, select: Select = ALL):
    """The stream's array (the selected frames of it), decoding its chain in reverse."""
    if not isinstance(descriptor, dict) or not isinstance(descriptor.get("name"), str):
        raise FormatError(f"stream descriptor is not an object with a name: {descriptor!r:.80}")
    name = descriptor["name"]
    codecs = build_chain(descriptor.get("codecs"))
    shapes = chain_shapes(codecs, descriptor.get("shape"))
    top = _boundary(codecs)
    empty = math.prod(shapes[top]) == 0
    if empty and data:
        raise FormatError(f"stream {name!r} holds no value but carries {len(data)} bytes")
    contexts = [ctx]  # per codec, what it codes on (a welded chunk's inner codecs: the welded mesh)
    for codec in codecs[:top]:
        contexts.append(codec.inner_context(contexts[-1]))
    scoped = [c.with_limit(limit) for c, limit in zip(contexts, _limits(codecs[:top], shapes, select.limit))]
    head = _head(codecs[:top], shapes, scoped) if select.limit is not None else None
    kernel, start = (None, top + 1) if empty or head else fused.kernel_for(tuple(c.codec_id for c in codecs))
    if kernel is not None and shapes[start][2:] != (3,):
        kernel = None  # the kernels are written for (..., V, 3) point lattices; attribute lattices have 1 to 4
    # the kernel selects the frames itself when the codecs before it decode any selection alone
    whole = kernel is not None and all(c.framewise for c in codecs[:start])
    try:
        if head:
            value, start = head
        elif kernel is not None:  # before frame-wise codecs, frames as one array (one gather, not one each)
            inner = select if start == 0 or not select.separate else Select(select.upto)
            value = kernel(codecs[start:], data, contexts[start], shapes[start], inner if whole else ALL)
        elif empty:
            value, start = np.zeros(shapes[top], np.int64), top
        else:
            bound = codecs[top].max_encoded_size(shapes[top])
            for codec in reversed(codecs[top + 1:]):
                data = codec.decode(data, contexts[top], (bound,))
            value, start = codecs[top].decode(data, contexts[top], shapes[top]), top
        for i in reversed(range(start)):
            value = codecs[i].decode(value, scoped[i], shapes[i])
        if whole:
            return list(value) if select.separate and not isinstance(value, list) else value
    except FormatError:
        raise
    except ValueError as exc:  # e.g. a lattice value outside the float32 range
        raise FormatError(f"stream {name!r} does not decode ({exc})") from None
    return _selected(value, shapes[0], select, name)


def _limits(codecs, shapes, limit) -> list:
    """Per array codec, how many leading frames of its decoded output are wanted (None: all):
    the reader's limit, passed down through each codec's ``input_frames``."""
    out = []
    for codec, shape in zip(codecs, shapes):
        out.append(limit)
        limit = None if limit is None else codec.input_frames(limit, shape)
    return out


def _head(codecs, shapes, scoped):
    """(value, index) when codec ``index`` gives the wanted frames without its input."""
    for i, codec in enumerate(codecs):
        if scoped[i].limit is None:
            return None
        value = codec.decode_head(scoped[i], shapes[i])
        if value is not None:
            return value, i
    return None


def _selected(value: np.ndarray, shape: tuple, select: Select, name: str):
    frames = shape[0] if select.upto is None else min(select.upto + 1, shape[0])
    if tuple(value.shape[1:]) != tuple(shape[1:]) or value.shape[0] < frames:
        raise FormatError(f"stream {name!r} decodes to {list(value.shape)}, not {list(shape)}")
    if select.single:
        return value[select.upto]
    if select.separate:
        return list(value)
    return value[:frames]
