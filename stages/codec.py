"""The config protocol every stage follows (numcodecs style) and the id -> class registry.

Every codec has the same two verbs, ``encode(value, ctx)`` and ``decode(data, ctx, shape)``
(``shape``: what the decoded value must be), and one of zarr v3's three kinds: array->array
(with ``encoded_shape``), array->bytes (with ``max_encoded_size``) or bytes->bytes. ``ctx`` is the
chain context of ``pipeline/chain.py`` (the forest, the chunk's times, the other streams of the
chunk by name, the frames wanted); a codec that reads another stream names it in ``needs``.

A stage is a frozen dataclass; its config is its fields plus an ``id``. ``Component`` is the
protocol alone: keyframe policies and segmenters record their config in the header, but no
file is decoded with them. ``Codec`` adds registry membership: chunks record the configs of
their codecs, so a decoder rebuilds every codec from the file alone, and the registry holds
codecs only.
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from stages.errors import FormatError

_REGISTRY: dict[str, type] = {}


def register(cls):
    """Class decorator: make the codec ``cls`` constructible from its config id."""
    if not issubclass(cls, Codec):
        raise TypeError(f"{cls.__name__} is not a Codec: only codecs are registered")
    if cls.codec_id in _REGISTRY and _REGISTRY[cls.codec_id] is not cls:
        raise ValueError(f"duplicate codec id {cls.codec_id}")
    _REGISTRY[cls.codec_id] = cls
    return cls


def registered_codecs() -> dict[str, type]:
    """Codec id -> class, for every registered codec (the contract tests walk it)."""
    return dict(_REGISTRY)


def codec_class(codec_id):
    """The codec class registered as ``codec_id``, or None (without copying the registry)."""
    return _REGISTRY.get(codec_id) if isinstance(codec_id, str) else None


class Component:
    """A stage with a JSON config: ``get_config`` and ``from_config`` (config = identity)."""
    codec_id: ClassVar[str] = ""   # the config's ``id``

    def get_config(self) -> dict[str, Any]:
        return {"id": self.codec_id, **dataclasses.asdict(self)}

    @classmethod
    def from_config(cls, config: dict[str, Any]):
        fields = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in config.items() if k != "id"}
        unknown = set(kwargs) - fields
        if unknown:
            raise FormatError(f"codec {cls.codec_id}: unknown parameters {sorted(unknown)}")
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise FormatError(f"codec {cls.codec_id}: bad parameters ({exc})") from None


ARRAY_ARRAY, ARRAY_BYTES, BYTES_BYTES = "array->array", "array->bytes", "bytes->bytes"


class Codec(Component):
    """A component a file is decoded with: registered, rebuilt from its stored config."""
    kind: ClassVar[str] = ARRAY_ARRAY
    needs: ClassVar[tuple] = ()    # names of the chunk's other streams its decoding reads
    framewise: ClassVar[bool] = False  # decodes any selection of frames (one, a list, the first k) alone

    def encoded_shape(self, shape: tuple) -> tuple:
        """Shape of ``encode``'s output for an input of ``shape`` (array->array codecs)."""
        return tuple(shape)

    def input_frames(self, frames: int, shape: tuple):
        """How many leading frames of the encoded input decode the first ``frames`` frames of
        an output of ``shape`` (None: all of them). Frame-wise codecs keep the count."""
        encoded = self.encoded_shape(shape)
        return frames if len(encoded) and encoded[0] == shape[0] else None

    def inner_context(self, ctx):
        """The chain context of the codecs after this one (encode order); the same one unless
        this codec changes what they code on (``animz.weld``: the welded mesh)."""
        return ctx

    def decode_head(self, ctx, shape):
        """The ``ctx.limit`` leading frames of the decoded value when they need none of the
        encoded input (a predictor's frame 0 is another stream), else None: the runner then
        skips decoding this stream's bytes."""
        return None


def codec_from_config(config: Any) -> Codec:
    """Rebuild a stage from the dict ``get_config`` produced."""
    if not isinstance(config, dict) or not isinstance(config.get("id"), str):
        raise FormatError(f"codec config is not an object with an id: {config!r:.80}")
    cls = _REGISTRY.get(config["id"])
    if cls is None:
        raise FormatError(f"unknown codec id {config['id']!r}")
    return cls.from_config(config)
