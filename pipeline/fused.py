"""Fused C kernels for whole chains (or chain tails), looked up once per stream by the runner.

``FUSED`` maps a chain's codec ids, in encode order, to a kernel computing exactly what the
numpy codecs compute (tests/test_native.py compares them bit for bit). A chain without an
entry, or without the compiled library, runs on the numpy codecs. A kernel is called as
``kernel(codecs, data, ctx, shape, select)`` with the codecs of the signature it was found
under and the shape their decoding must give; when it covers only a chain's tail it gets
``select`` = all and the runner decodes the codecs before it. Adding a kernel is one entry
(read once per signature, at first use).
"""
from __future__ import annotations

import dataclasses
import functools

from stages import native
from stages.errors import FormatError

UNIFORM, FLOAT_BITS = "animz.quantize.uniform", "animz.quantize.float32-bits"
TEMPORAL, AFFINE, SPATIAL = "animz.predict.temporal", "animz.predict.affine", "animz.predict.spatial"
TREE_DELTA, TRANSPOSE = "animz.intra.tree-delta", "animz.layout.transpose"
REFERENCE = "animz.reference"
PLANES, BITPLANES = "animz.entropy.zstd-planes", "animz.entropy.zstd-bitplanes"  # both give byte planes


def _decode_key(codecs, data, ctx, shape, select):
    """tree-delta, layout, zstd-planes or zstd-bitplanes -> (1, V, 3) lattice of a keyframe."""
    intra, layout, entropy = codecs
    forest = ctx.forest
    if len(shape) != 3 or shape[0] != 1 or forest is None or forest.order.size != shape[1]:
        raise FormatError(f"keyframe stream of shape {list(shape)} does not fit its mesh")
    planes = entropy.decode_planes(data, shape[1] * 3)
    return native.decode_key(planes, shape[1], layout.axes, layout.vertices == "forest", forest)[None]


def _decode_inter(codecs, data, ctx, shape, select, uniform: bool, predictor, planes=None):
    """quantizer, predictor, spatial, layout, zstd-(bit)planes -> float32 frames, all or selected:
    one pass over the byte planes; a frame alone by summing the residuals before it (or, for
    a predictor whose frames depend on the previous one, by rebuilding those). With a
    ``uniform`` quantizer the kernel dequantises too; otherwise it gives the lattice.
    ``predictor`` runs the kernel of the temporal codec (the chain's second); ``planes``: the
    byte planes, when decoded already."""
    quantizer, temporal, spatial, layout, entropy = codecs
    count, vertices = shape[0], shape[1]
    key = ctx.stream("key")
    if tuple(key.shape) != (1, vertices, 3) or ctx.forest is None or ctx.forest.order.size != vertices:
        raise FormatError(f"inter frames of shape {list(shape)} do not fit their key or mesh")
    last = count - 1 if select.upto is None else min(select.upto, count - 1)
    step = quantizer.step if uniform else None
    if last == 0:  # the keyframe: its stream alone
        frames = quantizer.decode(key)
    else:
        planes = entropy.decode_planes(data, (count - 1) * vertices * 3) if planes is None else planes
        common = (planes, count - 1, vertices, layout.axes, layout.vertices == "forest", ctx.forest, spatial.mode)
        frames = predictor(temporal, common, key[0], ctx, shape, last, -last if select.single else last, step,
                           select.separate and step is not None)
        if step is None:
            frames = quantizer.decode(frames)
    if select.single:
        return frames[0] if last == 0 else frames
    return list(frames) if select.separate and not isinstance(frames, list) else frames


def _temporal(temporal, common, key, ctx, shape, last, upto, step, separate, reference=None):
    return native.decode_inter(*common, temporal.order, key, upto, step, separate=separate, reference=reference)


def _affine(affine, common, key, ctx, shape, last, upto, step, separate):
    """The ``labels`` and ``params`` streams read through the chain context, as the codec does."""
    labels, params = affine.side(ctx, shape, last)
    return native.decode_affine(*common, key, labels, params, affine.a_bits, affine.b_bits, upto, step,
                                separate=separate)


FUSED = {(quantizer, temporal, SPATIAL, TRANSPOSE, entropy):
         functools.partial(_decode_inter, uniform=quantizer == UNIFORM, predictor=predictor)
         for quantizer in (UNIFORM, FLOAT_BITS) for temporal, predictor in ((TEMPORAL, _temporal), (AFFINE, _affine))
         for entropy in (PLANES, BITPLANES)}


class _Lattice:
    """The identity in a quantiser's place: the frames stay on the lattice."""
    @staticmethod
    def decode(lattice):
        return lattice


def _decode_referenced(codecs, data, ctx, shape, select, predictor):
    """reference, predictor, spatial, layout, zstd-(bit)planes -> int64 lattice frames, all or
    selected: the residuals' frames as ``_decode_inter`` gives them, plus the lattice of the
    frames they are coded against (``animz.reference``)."""
    reference, *rest = codecs
    reference.check_count(shape[0])
    whole = dataclasses.replace(select, separate=False)  # one array: the references added at once
    frames = _decode_inter((_Lattice, *rest), data, ctx, shape, whole, uniform=False, predictor=predictor)
    if select.single:
        return reference.add(frames[None], ctx, [min(select.upto, shape[0] - 1)])[0]
    frames = reference.add(frames, ctx, range(frames.shape[0]))
    return list(frames) if select.separate else frames


def _decode_referenced_points(codecs, data, ctx, shape, select):
    """uniform quantiser, reference, temporal, spatial, layout, zstd-(bit)planes -> float32
    frames, all or selected: the kernel adds each referenced point's lattice value as it
    dequantises (the keyframe alone: the numpy codecs)."""
    quantizer, reference, *rest = codecs
    reference.check_count(shape[0])
    last = shape[0] - 1 if select.upto is None else min(select.upto, shape[0] - 1)
    if last == 0:
        frames = quantizer.decode(reference.decode(ctx.stream("key"), ctx.with_limit(1), shape))
        return frames[0] if select.single else (list(frames) if select.separate else frames)
    points = reference.points(ctx, [last] if select.single else range(last + 1), shape)  # checked for the kernels
    planes = rest[-1].decode_planes(data, (shape[0] - 1) * shape[1] * 3)
    key = ctx.stream("key")
    if tuple(key.shape) != (1, shape[1], 3):
        raise FormatError(f"inter frames of shape {list(shape)} do not fit their key")
    if not key.any() and not planes.any():  # an exact repeat: nothing to sum
        frames = native.requantize(points, quantizer.step, separate=select.separate)
        return frames[0] if select.single else frames
    return _decode_inter((quantizer, *rest), data, ctx, shape, select, uniform=True,
                         predictor=functools.partial(_temporal, reference=points), planes=planes)


FUSED.update({(REFERENCE, temporal, SPATIAL, TRANSPOSE, entropy):
              functools.partial(_decode_referenced, predictor=predictor)
              for temporal, predictor in ((TEMPORAL, _temporal), (AFFINE, _affine)) for entropy in (PLANES, BITPLANES)})
FUSED.update({(UNIFORM, REFERENCE, TEMPORAL, SPATIAL, TRANSPOSE, entropy): _decode_referenced_points
              for entropy in (PLANES, BITPLANES)})
FUSED.update({(TREE_DELTA, TRANSPOSE, entropy): _decode_key for entropy in (PLANES, BITPLANES)})


def kernel_for(signature: tuple):
    """(kernel, index of the first codec it covers) for the longest fused tail of the chain,
    or (None, len) when the numpy codecs decode it all."""
    return _longest_tail(signature, native.available())


@functools.lru_cache(maxsize=256)
def _longest_tail(signature: tuple, available: bool):
    if available:
        for start in range(len(signature)):
            kernel = FUSED.get(signature[start:])
            if kernel is not None:
                return kernel, start
    return None, len(signature)
