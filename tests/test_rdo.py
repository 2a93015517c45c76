"""The encoder's choice of lattice points within the bound (pipeline/rdo.py)."""
import os

import numpy as np
import pytest

from helpers import grid, wave
from pipeline import chunk as chunk_module
from pipeline.chunk import _InterCoder, decode_chunk, encode_chunk, quantize_points
from pipeline.metrics import vertex_errors
from pipeline.rdo import OFFSETS, apply, choose_among, choose_lattice, members_of, moved, offsets_around
from stages import native
from stages.intra import forest_from_faces
from stages.layout import ResidualLayout
from stages.spatial import MODES, SpatialPredictor
from stages.temporal import TemporalPredictor, residual_cost

needs_native = pytest.mark.skipif(not native.available(), reason="native kernels not built")


def moving_grid(frames=12, nx=14, ny=11, seed=0, noise=0.0):
    """A waving grid (neighbours move alike) with optional per-vertex jitter."""
    base, counts, idx = grid(nx, ny)
    rng = np.random.default_rng(seed)
    points = np.stack([wave(base, 0.7 * t) for t in range(frames)]).astype(np.float32)
    points += (noise * rng.standard_normal(points.shape)).astype(np.float32)
    return points, forest_from_faces(counts, idx, base.shape[0])


def decoded_errors(lattice, step, points):
    decoded = np.multiply(lattice, step, dtype=np.float64).astype(np.float32)
    return np.stack([vertex_errors(points[t], decoded[t]) for t in range(len(points))])


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("spatial", MODES)
def test_chosen_points_hold_the_bound_and_keep_frame_zero(order, spatial):
    points, forest = moving_grid(noise=0.002)
    tol = 0.01
    quantizer, nearest = quantize_points(points, tol)
    codes, max_err, sum_sq = choose_lattice(points, nearest, quantizer.step, tol, forest, order, spatial)
    chosen = apply(nearest, codes)
    assert chosen.dtype == nearest.dtype and chosen.shape == nearest.shape
    assert np.array_equal(chosen[0], nearest[0])
    errors = decoded_errors(chosen, quantizer.step, points)
    assert errors.max() <= tol
    assert max_err == errors[1:].max() and sum_sq == pytest.approx(float(np.square(errors[1:]).sum()), rel=1e-12)
    assert np.abs(chosen.astype(np.int64) - nearest).max() <= 1  # a corner of the nearest point's cell
    assert (chosen != nearest).any()  # the bound leaves a choice, and the rule takes it


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("spatial", ["parent", "mean"])
def test_chosen_points_cost_fewer_bits_under_their_predictors(order, spatial):
    points, forest = moving_grid(frames=16)
    tol = 0.02
    quantizer, nearest = quantize_points(points, tol)
    chosen = apply(nearest, choose_lattice(points, nearest, quantizer.step, tol, forest, order, spatial)[0])
    cost = [_InterCoder(lat, forest, TemporalPredictor(order), SpatialPredictor(spatial)).cost(15)
            for lat in (nearest, chosen)]
    assert cost[1] < 0.9 * cost[0], cost


@needs_native
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("spatial", MODES)
def test_native_and_numpy_choose_the_same_points(seed, spatial):
    points, forest = moving_grid(frames=7, seed=seed, noise=0.004)
    tol = 0.008 * (seed + 1)
    for narrow in (True, False):
        quantizer, nearest = quantize_points(points, tol, narrow)
        for order in (1, 2):
            a = choose_lattice(points, nearest, quantizer.step, tol, forest, order, spatial, use_native=True)
            b = choose_lattice(list(points), nearest, quantizer.step, tol, forest, order, spatial, use_native=False)
            assert a[0].dtype == b[0].dtype == np.uint8 and np.array_equal(a[0], b[0])
            assert a[1] == b[1] and a[2] == pytest.approx(b[2], rel=1e-12)


@pytest.mark.parametrize("use_native", [True, False])
def test_a_welded_row_holds_the_bound_for_every_copy(use_native):
    if use_native and not native.available():
        pytest.skip("native kernels not built")
    points, forest = moving_grid(frames=6, nx=6, ny=5)
    tol = 0.02
    rows = points.shape[1]
    # each of the first 10 rows has a copy whose point differs by up to a third of the bound
    copies = np.arange(10)
    rng = np.random.default_rng(5)
    extra = points[:, copies] + (tol / 3 * rng.uniform(-1, 1, size=(6, 10, 3))).astype(np.float32)
    all_points = np.concatenate([points, extra], axis=1)
    groups = np.concatenate([np.arange(rows), copies])
    quantizer, nearest_all = quantize_points(all_points, tol, narrow=False)
    nearest = nearest_all[:, :rows].copy()
    nearest_all[:, rows:] = nearest[:, copies]  # the copies decode as their row (a weld)
    codes, max_err, _ = choose_lattice(all_points, nearest, quantizer.step, tol * 1.5, forest, 1, "parent",
                                       members_of(rows, groups), use_native=use_native)
    errors = decoded_errors(apply(nearest, codes)[:, groups], quantizer.step, all_points)
    assert errors.max() <= tol * 1.5 and max_err == errors[1:].max()
    assert (codes != 13).any()


def test_the_encoder_stores_the_chosen_points_where_they_are_smaller(monkeypatch):
    points, forest = moving_grid(frames=20, nx=30, ny=24, noise=0.002)
    tol = 0.004
    coded = encode_chunk(points, forest, tol, 19, effort="best")
    monkeypatch.setattr(chunk_module, "_with_chosen_points", lambda stored, *args: stored)
    nearest = encode_chunk(points, forest, tol, 19, effort="best")
    assert len(coded.body) < 0.9 * len(nearest.body)
    decoded = decode_chunk(coded.meta, coded.body, forest)
    errors = np.stack([vertex_errors(points[t], decoded[t]) for t in range(len(points))])
    assert errors.max() <= tol
    assert coded.max_error == pytest.approx(float(errors.max()), rel=0, abs=0)  # measured on what it stores
    assert coded.sum_sq_error == pytest.approx(float(np.square(errors).sum()), rel=1e-9)
    assert coded.max_error > nearest.max_error  # the chosen points sit nearer the bound


def test_points_the_predictors_guess_exactly_stay_the_nearest():
    """A rigid translation by a whole number of lattice steps a frame: delta + parent predicts
    every nearest point exactly, so no other corner is nearer the prediction."""
    base, counts, idx = grid(16, 12)
    forest = forest_from_faces(counts, idx, base.shape[0])
    quantizer, _ = quantize_points(base[None].astype(np.float32), 0.01)
    rng = np.random.default_rng(3)
    jitter = rng.uniform(-1, 1, size=base.shape) * quantizer.step * 0.4
    points = np.stack([base + jitter + [t * 7 * quantizer.step, 0, 0] for t in range(12)]).astype(np.float32)
    _, nearest = quantize_points(points, 0.01)
    coded = encode_chunk(points, forest, 0.01, 19)
    assert np.array_equal(quantizer.encode(decode_chunk(coded.meta, coded.body, forest)), nearest)


def test_fast_effort_and_lossless_keep_the_nearest_points():
    points, forest = moving_grid(frames=10)
    quantizer, nearest = quantize_points(points, 0.02)
    fast = encode_chunk(points, forest, 0.02, 1, effort="fast")
    assert np.array_equal(quantizer.encode(decode_chunk(fast.meta, fast.body, forest)), nearest)
    lossless = encode_chunk(points, forest, None, 19)
    assert np.array_equal(decode_chunk(lossless.meta, lossless.body, forest), points)


def test_moved_holds_the_chosen_points_inside_and_restores_the_nearest_exactly():
    rng = np.random.default_rng(9)
    nearest = rng.integers(-(1 << 30), 1 << 30, size=(5, 40, 3)).astype(np.int32)
    codes = rng.integers(0, 27, size=(5, 40)).astype(np.uint8)
    lattice = nearest.copy()
    with pytest.raises(RuntimeError):
        with moved(lattice, codes):
            assert np.array_equal(lattice, apply(nearest, codes))
            assert np.array_equal(lattice.astype(np.int64) - nearest, OFFSETS[codes])
            raise RuntimeError("restored on the way out too")
    assert lattice.dtype == np.int32 and np.array_equal(lattice, nearest)


def tiled(tiles: int):
    """One waving, jittered grid repeated ``tiles`` times side by side (a crowd of one character)."""
    base, counts, idx = grid(12, 10)
    rng = np.random.default_rng(1)
    jitter = rng.normal(0, 0.003, size=(16,) + base.shape)
    one = np.stack([wave(base, 0.5 * t) + jitter[t] for t in range(16)])
    points = np.concatenate([one + [3.0 * k, 0, 0] for k in range(tiles)], axis=1).astype(np.float32)
    faces = np.concatenate([idx + k * base.shape[0] for k in range(tiles)])
    return points, forest_from_faces(np.tile(counts, tiles), faces, points.shape[1])


@pytest.mark.parametrize("quick", [False, True])
@pytest.mark.parametrize("tiles, chosen", [(1, True), (30, False)])
def test_points_are_chosen_only_where_the_probe_frames_say_they_pay(tiles, chosen, quick):
    """A crowd of one character: zstd finds each copy's residuals repeated over the nearest
    points, which bit costs do not see; the chosen points break the repeats."""
    points, forest = tiled(tiles)
    quantizer, lattice = quantize_points(points, 0.004)
    picked = chunk_module._chosen_points(points, lattice, quantizer, 0.004, forest, None, ("delta", "velocity"),
                                         quick=quick)
    assert bool(picked) is chosen
    assert len(picked) <= (1 if quick else chunk_module.CHOSEN_CANDIDATES)
    assert all(c.codes.shape == lattice.shape[:2] and (c.codes[0] == 13).all() for c in picked)
    assert not quick or all(c.spatial.mode == "parent" for c in picked)


def test_the_default_effort_keeps_its_chosen_points_under_their_own_predictors():
    """The probe's choice over the whole chunk, planned by the fast probe for those predictors
    alone: smaller than the fast effort's nearest points, within the bound, errors exact."""
    points, forest = moving_grid(frames=20, nx=30, ny=24, noise=0.002)
    tol = 0.004
    coded = encode_chunk(points, forest, tol, 1)
    fast = encode_chunk(points, forest, tol, 1, effort="fast")
    assert len(coded.body) < 0.9 * len(fast.body)
    codecs = {c["id"]: c for c in coded.meta["streams"][0]["codecs"]}
    assert codecs["animz.predict.spatial"]["mode"] == "parent"
    decoded = decode_chunk(coded.meta, coded.body, forest)
    errors = np.stack([vertex_errors(points[t], decoded[t]) for t in range(len(points))])
    assert coded.max_error == float(errors.max()) <= tol and coded.max_error > fast.max_error
    assert coded.sum_sq_error == pytest.approx(float(np.square(errors).sum()), rel=1e-9)
    quantizer, nearest = quantize_points(points, tol)
    assert not np.array_equal(quantizer.encode(decoded), nearest)


def test_small_chunks_are_stored_at_level_19_whatever_the_effort():
    """Their chains then leave the level out (the floor's margin on tiny meshes)."""
    points, forest = moving_grid(frames=3, nx=4, ny=3)
    for effort in ("default", "fast"):
        coded = encode_chunk(points, forest, 0.01, 1, effort=effort)
        levels = {c.get("level") for s in coded.meta["streams"] for c in s["codecs"] if "zstd" in c["id"]}
        assert levels == {19}
    # beyond FLOOR_PLAN_VALUES (below it the baseline's plan is tried at level 15 too)
    large = encode_chunk(*moving_grid(frames=20, nx=60, ny=40), 0.01, 1, effort="fast")
    assert {c.get("level") for c in large.meta["streams"][0]["codecs"] if "zstd" in c["id"]} == {1}


@pytest.mark.parametrize("use_native", [True, False])
def test_moved_refuses_codes_that_do_not_fit_before_moving_anything(use_native, monkeypatch):
    """Codes for fewer frames than the lattice, or above 26, are refused whole: a lattice is
    never left half moved, and the numpy and native moves agree."""
    if use_native and not native.available():
        pytest.skip("native kernels not built")
    monkeypatch.setattr(native, "available", lambda: use_native)
    rng = np.random.default_rng(4)
    nearest = rng.integers(-1000, 1000, size=(4, 9, 3)).astype(np.int32)
    good = rng.integers(0, 27, size=(4, 9)).astype(np.uint8)
    for codes in (good[:3], np.where(np.arange(9) == 5, 27, good).astype(np.uint8)):
        lattice = nearest.copy()
        with pytest.raises(ValueError):
            with moved(lattice, codes):
                pass
        assert np.array_equal(lattice, nearest)


@pytest.mark.parametrize("use_native", [True, False])
def test_choose_lattice_refuses_inputs_that_do_not_match(use_native):
    """Frames, lattice and members that do not fit each other are refused (the kernel would
    read past its arrays), by the numpy reference alike."""
    if use_native and not native.available():
        pytest.skip("native kernels not built")
    points, forest = moving_grid(frames=5, nx=4, ny=4)
    quantizer, nearest = quantize_points(points, 0.01)
    rows = nearest.shape[1]
    no_member = np.arange(rows)
    no_member[-1] = 0  # the last row has no point
    bad = [(points[:2], None), (points[:, :3], None), (points, members_of(rows, no_member)),
           (points, (np.arange(rows + 1), np.arange(rows) + 1))]
    for frames, members in bad:
        with pytest.raises(ValueError):
            choose_lattice(frames, nearest, quantizer.step, 0.01, forest, 1, "parent", members, use_native=use_native)
    _, smaller = moving_grid(frames=5, nx=3, ny=4)
    with pytest.raises(ValueError):
        choose_lattice(points, nearest, quantizer.step, 0.01, smaller, 1, "mean", use_native=use_native)


def test_points_that_are_not_float32_keep_the_bound():
    """The rule holds the bound on the float32 points (what the kernel reads); float64 points
    lie between them, so a chosen point at the bound could miss it (1.0000057 x tolerance here):
    they keep the nearest points, measured against themselves."""
    points, forest = moving_grid(frames=12, nx=40, ny=30, noise=0.002, seed=3)
    rng = np.random.default_rng(3)
    points = points.astype(np.float64) + rng.uniform(-1, 1, points.shape) * 6e-8
    tol = 0.001
    coded = encode_chunk(points, forest, tol, 3)
    decoded = decode_chunk(coded.meta, coded.body, forest)
    errors = np.stack([vertex_errors(points[t], decoded[t]) for t in range(len(points))])
    assert errors.max() <= tol and coded.max_error == float(errors.max())


@pytest.mark.parametrize("spatial", MODES)
@pytest.mark.parametrize("order", [1, 2])
def test_choose_among_native_and_numpy_agree_and_keep_allowed_candidates(spatial, order):
    if not native.available():
        pytest.skip("native kernels not built")
    rng = np.random.default_rng(4)
    _, forest = moving_grid(frames=2, nx=9, ny=7)
    rows = forest.order.size
    nearest = np.cumsum(rng.integers(-3, 4, size=(6, rows, 2)), axis=0)
    offsets = offsets_around(2)
    tables = rng.uniform(0, 1.6, size=(6, rows, offsets.shape[0]))

    def errors(t, candidates):
        assert candidates.shape == (rows, 9, 2) and np.array_equal(candidates[:, 0], a_lat[t])
        return tables[t]

    a_lat = nearest
    a = choose_among(nearest, forest, order, spatial, offsets, errors, use_native=True)
    b = choose_among(nearest, forest, order, spatial, offsets, errors, use_native=False)
    assert np.array_equal(a, b) and np.array_equal(a[0], nearest[0])
    moved = a - nearest
    code = np.array([[np.flatnonzero((offsets == m).all(axis=1))[0] for m in frame] for frame in moved])
    picked = np.take_along_axis(tables, code[..., None], axis=2)[..., 0]
    assert ((picked <= 1) | (code == 0))[1:].all() and (code[1:] != 0).any()


def smooth_normals(frames=20, nx=40, ny=30):
    """Unit vertex normals of the waving grid (area-weighted face normals), float32."""
    points, forest = moving_grid(frames=frames, nx=nx, ny=ny)
    counts, idx = grid(nx, ny)[1:]
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    tri = np.array([(idx[s], idx[s + k], idx[s + k + 1]) for s, c in zip(starts, counts) for k in range(1, c - 1)])
    out = []
    for p in points.astype(np.float64):
        face = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
        normal = np.zeros_like(p)
        for j in range(3):
            np.add.at(normal, tri[:, j], face)
        out.append(normal / np.linalg.norm(normal, axis=1, keepdims=True))
    return np.stack(out).astype(np.float32), forest


def split(values, forest, jitter=0.0, nx=40, ny=30):
    """Every vertex twice, the copies' faces the originals' (a faceVarying split), their
    values ``jitter`` off (``smooth_normals``' grid)."""
    counts, idx = grid(nx, ny)[1:]
    extra = values + jitter * np.random.default_rng(0).standard_normal(values.shape)
    extra /= np.linalg.norm(extra, axis=2, keepdims=True)
    n = len(values)
    extra[[0, (n - 1) // 2, n // 2, n - 1]] = values[[0, (n - 1) // 2, n // 2, n - 1]]  # where welding looks
    both = np.concatenate([values, extra.astype(np.float32)], axis=1)
    return both, forest_from_faces(np.r_[counts, counts], np.r_[idx, idx + values.shape[1]], both.shape[1])


def directions_coded(monkeypatch, values, forest, effort="default", chosen=True):
    from pipeline import attrchunk
    if not chosen:
        monkeypatch.setattr(attrchunk, "_by_trials", lambda plans, theirs: plans)
    meta, body, error = attrchunk.encode_attribute_chunk(values, forest, "unit_vector", {"angle_deg": 0.5}, 19, effort)
    decoded = attrchunk.decode_attribute_chunk(meta, body, forest)
    real = max(attrchunk.error_in_own_terms("unit_vector", values[t], decoded[t]) for t in range(len(values)))
    monkeypatch.undo()
    return meta, body, error, real


@pytest.mark.parametrize("welded", [False, True])
def test_chosen_directions_hold_the_angle_bound_and_are_smaller(monkeypatch, welded):
    values, forest = smooth_normals()
    if welded:
        values, forest = split(values, forest)
    meta, body, error, real = directions_coded(monkeypatch, values, forest)
    _, nearest_body, nearest_error, _ = directions_coded(monkeypatch, values, forest, chosen=False)
    assert ("animz.weld" in str(meta)) is welded
    assert error == real <= 0.5 and error > nearest_error  # measured on what is stored, nearer the bound
    assert len(body) < 0.97 * len(nearest_body)


def test_chosen_directions_bound_every_copy_of_a_welded_row(monkeypatch):
    values, forest = split(*smooth_normals(), jitter=2e-7)  # copies a few float32 steps off between
    half = values.shape[1] // 2
    assert (values[:, :half] != values[:, half:]).any()
    meta, _, error, real = directions_coded(monkeypatch, values, forest)
    assert "animz.weld" in str(meta) and error == real <= 0.5


def test_fast_effort_keeps_the_nearest_directions(monkeypatch):
    values, forest = smooth_normals(frames=8)
    fast = directions_coded(monkeypatch, values, forest, effort="fast")
    near = directions_coded(monkeypatch, values, forest, effort="fast", chosen=False)
    assert fast[1] == near[1] and fast[2] < 0.5


def octahedral_case(seed=5, rows=300, copies=3, bits=9):
    """Unit float32 values, each row's copies a little apart (some equal), the row's nearest
    octahedral point, and rows at the square's edge (candidates off it)."""
    from stages.octahedral import OctahedralQuantizer
    rng = np.random.default_rng(seed)
    q = OctahedralQuantizer(bits=bits)
    base = rng.standard_normal((rows, 3))
    base[:20] = [0.0, 0.0, -1.0] + 1e-3 * base[:20]  # the south pole: the square's corners
    values = np.repeat(base, copies, axis=0) + rng.standard_normal((rows * copies, 3)) * 1e-3
    values[::2] = np.repeat(base, copies, axis=0)[::2]
    values = (values / np.linalg.norm(values, axis=1, keepdims=True)).astype(np.float32)
    groups = np.repeat(np.arange(rows), copies)
    member_ptr, members = members_of(rows, groups)
    nearest = q.encode(values[members[member_ptr[:-1]]][None])[0]
    return q, values, member_ptr, members, nearest


@needs_native
def test_octahedral_errors_native_and_numpy_agree_bit_for_bit():
    from pipeline.rdo import octahedral_errors
    q, values, member_ptr, members, nearest = octahedral_case()
    offsets = offsets_around(2)
    a = octahedral_errors(values, member_ptr, members, nearest, offsets, q, 1e-4, use_native=True)
    b = octahedral_errors(values, member_ptr, members, nearest, offsets, q, 1e-4, use_native=False)
    assert a.shape == (300, 9) and np.array_equal(a, b)
    assert np.isinf(a).any() and np.isfinite(a[:, 0]).all()  # off the square: inf; the nearest is on it


def test_octahedral_errors_allow_what_the_angle_allows():
    """The squared-chord errors order candidates as their angles do: a candidate is allowed
    (<= 1) exactly where every value of its row is within the angle, away from the limit."""
    import math
    from pipeline.rdo import octahedral_errors
    from stages.octahedral import angle_between
    q, values, member_ptr, members, nearest = octahedral_case(bits=10)
    offsets = offsets_around(2)
    limit = 0.4  # degrees: about a step and a half of 10 bits, so the neighbours straddle it
    chord = 2 * math.sin(math.radians(limit) / 2)
    err = octahedral_errors(values, member_ptr, members, nearest, offsets, q, chord * chord)
    cand = nearest[:, None, :] + offsets[None]
    on = (np.abs(cand) <= q.scale).all(axis=-1)
    decoded = q.decode(np.clip(cand, -q.scale, q.scale).reshape(1, -1, 2))[0].reshape(300, 9, 3)
    rows = np.repeat(np.arange(300), np.diff(member_ptr))
    angles = np.degrees(angle_between(np.repeat(values[members], 9, axis=0),
                                      decoded[rows].reshape(-1, 3))).reshape(-1, 9)
    worst = np.zeros((300, 9))
    np.maximum.at(worst, rows, angles)
    clear = np.abs(worst - limit) > 1e-6
    assert ((err <= 1) == (worst <= limit))[on & clear].all() and np.isinf(err[~on]).all()
    assert (err[on] <= 1).any() and (err[on] > 1).any()
    assert (np.argsort(err, axis=1, kind="stable") == np.argsort(np.where(on, worst, np.inf), axis=1,
                                                                 kind="stable"))[clear.all(axis=1)].all()


@needs_native
def test_octahedral_errors_refuse_inputs_that_do_not_fit():
    q, values, member_ptr, members, nearest = octahedral_case(rows=10)
    offsets = offsets_around(2)
    bad = [(values[:5], member_ptr, members, nearest), (values, member_ptr[:-1], members, nearest),
           (values, member_ptr, members, nearest[:, :1]), (values, member_ptr, members + 100, nearest)]
    for v, ptr, mem, near in bad:
        with pytest.raises(ValueError, match="do not fit"):
            native.octahedral_errors(v, ptr, mem, near, offsets, q.scale, 1e-4)


def test_the_default_effort_keeps_the_nearest_points_where_they_store_smaller(monkeypatch):
    """A crowd of one character whose probe frames said the chosen points pay: the fast plan
    over the nearest points is stored beside them, and the smaller chunk kept (the fast one,
    its plan ranked by trial as the default effort ranks it)."""
    points, forest = tiled(30)
    real = chunk_module._fast_plan
    with monkeypatch.context() as m:
        m.setattr(chunk_module, "_fast_plan", lambda *args, **kwargs: real(*args, **{**kwargs, "by_trial": True}))
        fast = encode_chunk(points, forest, 0.004, 1, effort="fast")
    monkeypatch.setattr(chunk_module, "_chosen_pays", lambda *args: True)
    # stored as fast stores them: what is compared is the points and plan kept
    monkeypatch.setattr(chunk_module, "deeper_level", lambda *args: None)
    monkeypatch.setattr(chunk_module, "key_coding", lambda entropy, *args: entropy)
    coded = encode_chunk(points, forest, 0.004, 1)
    assert coded.body == fast.body and coded.max_error == fast.max_error


def test_the_default_effort_stores_large_payloads_at_the_deeper_level_where_smaller(monkeypatch):
    """From LONG_DISTANCE_BYTES of payload on, the default effort tries DEEPER_LEVEL (without
    long-distance matching) beside the probe's level (with it) and keeps the smaller stream,
    recorded with its level and matching; fast does not."""
    from stages.entropy import ZstdBitPlanesCodec, ZstdResidualCodec
    points, forest = moving_grid(frames=12, nx=30, ny=24)
    lattice = quantize_points(points, 0.002)[1]
    payload = _InterCoder(lattice, forest, TemporalPredictor(1), SpatialPredictor("parent")).payload(
        ResidualLayout())
    monkeypatch.setattr(chunk_module, "LONG_DISTANCE_BYTES", 1)
    monkeypatch.setattr(chunk_module, "SMALL_PAYLOAD_BYTES", 0)
    probe = ZstdBitPlanesCodec(1)
    deeper = chunk_module.DEEPER_LEVEL
    sizes = {lv: len(chunk_module.dataclasses.replace(probe, level=lv, long_distance=lv == 1).compress(payload))
             for lv in (1, deeper)}
    codec, data = chunk_module.stored_inter(payload, ZstdResidualCodec(1), "default", probe)
    assert len(data) == min(sizes.values()) and codec.level == min(sizes, key=lambda lv: (sizes[lv], lv))
    assert codec.long_distance == (codec.level == 1)
    assert sizes[chunk_module.DEEPER_LEVEL] != sizes[1]
    codec, data = chunk_module.stored_inter(payload, ZstdResidualCodec(1), "fast", probe)
    assert codec.level == 1 and len(data) == sizes[1]


def test_the_default_effort_skips_the_deeper_level_where_level_1_is_2_to_the_10_smaller(monkeypatch):
    """An exact repeat of its base (all zeros, the crowd's second chunk): level 1 makes it
    more than 2^DEEPER_RATIO_BITS times smaller, so the deeper level, which could save at most
    those bytes, is not tried; a payload just under that ratio is."""
    from stages.entropy import ZstdResidualCodec, payload as entropy_payload
    monkeypatch.setattr(chunk_module, "LONG_DISTANCE_BYTES", 1)
    monkeypatch.setattr(chunk_module, "SMALL_PAYLOAD_BYTES", 0)
    levels = []
    real = ZstdResidualCodec.compress

    def counted(self, payload):
        levels.append(self.level)
        return real(self, payload)
    monkeypatch.setattr(ZstdResidualCodec, "compress", counted)
    zeros = entropy_payload(np.zeros(1 << 20, np.int64))
    codec, data = chunk_module.stored_inter(zeros, ZstdResidualCodec(1), "default")
    assert chunk_module.DEEPER_LEVEL not in levels and codec.level == 1
    assert len(data) <= len(zeros) >> chunk_module.DEEPER_RATIO_BITS
    levels.clear()
    noise = entropy_payload(np.random.default_rng(3).integers(-2, 2, 1 << 20))  # 2 bits a value: ~4x
    chunk_module.stored_inter(noise, ZstdResidualCodec(1), "default")
    assert chunk_module.DEEPER_LEVEL in levels
    levels.clear()  # a small payload is tried at its deeper level whatever its ratio
    monkeypatch.setattr(chunk_module, "LONG_DISTANCE_BYTES", 1 << 30)
    monkeypatch.setattr(chunk_module, "SMALL_PAYLOAD_BYTES", 1 << 30)
    chunk_module.stored_inter(zeros, ZstdResidualCodec(1), "default")
    assert chunk_module.SMALL_PAYLOAD_LEVEL in levels


def test_the_default_effort_ranks_its_nearest_points_plan_by_trial(tmp_path, monkeypatch):
    """A crowd of one walker (22 copies, each its own phase): exact bit costs put parent
    prediction first, zstd finds more in no spatial prediction; the default effort's plan over
    the nearest points is ranked by compressing the probe's frames, so the file is smaller
    than with the bit-cost ranking; fast keeps the bit costs."""
    from pipeline.bench import make_crowd
    from pipeline.encoder import EncodeOptions, encode_file
    src, out = str(tmp_path / "crowd.usdc"), str(tmp_path / "crowd.animz")
    make_crowd(src, 12, copies=22)
    real, asked = chunk_module._fast_plan, []

    def plan(*args, by_trial=False, **kwargs):
        asked.append(by_trial)
        return real(*args, by_trial=by_trial and ranked_by_trial, **kwargs)
    monkeypatch.setattr(chunk_module, "_fast_plan", plan)
    sizes = {}
    for ranked_by_trial in (True, False):
        encode_file(src, out, EncodeOptions(relative_tolerance=1e-3))
        sizes[ranked_by_trial] = os.path.getsize(out)
    assert sizes[True] < 0.95 * sizes[False]
    asked.clear()
    encode_file(src, out, EncodeOptions(relative_tolerance=1e-3, effort="fast"))
    assert asked and not any(asked)


def test_the_default_effort_stores_small_payloads_at_the_small_level_where_smaller():
    """Below SMALL_PAYLOAD_BYTES the default effort tries SMALL_PAYLOAD_LEVEL beside the
    probe's level, for the probe's coding or for both plane codings, and keeps the smaller
    stream with its level; fast and best store at their own level."""
    from stages.entropy import ZstdBitPlanesCodec, ZstdResidualCodec
    points, forest = tiled(12)
    lattice = quantize_points(points, 0.004)[1]
    payload = _InterCoder(lattice, forest, TemporalPredictor(1), SpatialPredictor("parent")).payload(
        ResidualLayout())
    assert len(payload) < chunk_module.SMALL_PAYLOAD_BYTES
    level = chunk_module.SMALL_PAYLOAD_LEVEL
    probe = ZstdBitPlanesCodec(1)
    sizes = {lv: len(chunk_module.dataclasses.replace(probe, level=lv).compress(payload)) for lv in (1, level)}
    assert sizes[level] < sizes[1]  # the case has repeats that level 1 misses
    codec, data = chunk_module.stored_inter(payload, ZstdResidualCodec(1), "default", probe)
    assert (codec, len(data)) == (ZstdBitPlanesCodec(level), sizes[level])
    every = {(type(c), lv): len(type(c)(lv).compress(payload)) for c in (ZstdResidualCodec(1), probe) for lv in (1, level)}
    codec, data = chunk_module.stored_inter(payload, ZstdResidualCodec(1), "default")
    assert len(data) == min(every.values()) and every[(type(codec), codec.level)] == len(data)
    for effort in ("fast", "best"):
        codec, data = chunk_module.stored_inter(payload, ZstdResidualCodec(1), effort, probe)
        assert codec.level == 1 and len(data) == sizes[1]
    assert chunk_module.deeper_level(len(payload), "default", level) is None  # nothing deeper to try


def test_the_default_effort_stores_small_keys_at_the_small_chunks_level():
    """A keyframe of fewer than SMALL_CHUNK_VALUES values is stored at zstd 19 by the default
    effort, one of a chunk of LONG_DISTANCE_BYTES values or more at LARGE_KEY_LEVEL, others at the
    chunk's level; fast keeps the chunk's level."""
    from stages.entropy import ZstdResidualCodec
    one = ZstdResidualCodec(1)
    small = chunk_module.SMALL_CHUNK_VALUES - 1
    large = chunk_module.LONG_DISTANCE_BYTES
    assert chunk_module.key_coding(one, "default", small, 10 * small) == ZstdResidualCodec(19)
    assert chunk_module.key_coding(one, "default", small + 1, 10 * small) == one
    assert chunk_module.key_coding(one, "default", large // 50, large) == ZstdResidualCodec(chunk_module.LARGE_KEY_LEVEL)
    assert chunk_module.key_coding(one, "default", large // 50, large - 1) == one
    assert chunk_module.key_coding(one, "fast", small, 10 * small) == one
    assert chunk_module.key_coding(one, "fast", large // 50, large) == one
    points, forest = tiled(8)
    assert points.shape[1] * 3 < chunk_module.SMALL_CHUNK_VALUES < points.size
    for effort, level in (("default", 19), ("fast", 1)):
        meta = encode_chunk(points, forest, 0.004, 1, effort=effort).meta
        key = next(s for s in meta["streams"] if s["name"] == "key")
        assert key["codecs"][-1].get("level") == level, effort


def error_cases():
    """(points, forest, tolerance): welded copies, chunks of 2 and 3 frames, points far from
    the origin, tolerances from 1e-2 to 1e-4, and a crowd of one character (whose nearest
    points store smaller than its chosen ones)."""
    rng = np.random.default_rng(7)
    for frames, copies, offset, tol in [(2, 1, 0.0, 1e-2), (12, 3, 0.0, 1e-3), (12, 2, 1e3, 1e-3),
                                        (20, 1, 0.0, 1e-4), (3, 1, -5e2, 1e-4), (3, 2, 0.0, 3e-3)]:
        base, counts, idx = grid(int(rng.integers(10, 16)), int(rng.integers(10, 12)))
        one = np.stack([wave(base, 0.5 * t) for t in range(frames)]) + rng.normal(0, tol, (frames,) + base.shape)
        points = (np.concatenate([one] * copies, axis=1) + offset).astype(np.float32)
        faces = np.concatenate([idx + k * base.shape[0] for k in range(copies)])
        yield points, forest_from_faces(np.tile(counts, copies), faces, points.shape[1]), tol
    yield (*tiled(30), 0.004)


@pytest.mark.parametrize("effort", ["default", "best", "fast"])
@pytest.mark.parametrize("pays", [None, True])
def test_every_effort_reports_the_decoded_chunks_own_errors(monkeypatch, effort, pays):
    """Each chunk of ``error_cases`` decodes within the tolerance, and its reported errors are
    the decoded points' own, whichever candidate is kept (``pays``: the chosen points are
    stored beside the nearest ones wherever they are chosen)."""
    if pays is not None:
        monkeypatch.setattr(chunk_module, "_chosen_pays", lambda *args: pays)
    kept = set()
    for points, forest, tol in error_cases():
        coded = encode_chunk(points, forest, tol, 1, effort=effort)
        decoded = decode_chunk(coded.meta, coded.body, forest)
        errors = np.stack([vertex_errors(points[t], decoded[t]) for t in range(len(points))])
        assert coded.max_error == float(errors.max()) <= tol, (points.shape, tol)
        assert coded.sum_sq_error == pytest.approx(float(np.square(errors).sum()), rel=1e-9)
        quantizer, nearest = quantize_points(points, tol)
        kept.add(("weld" in str(coded.meta), bool(np.array_equal(quantizer.encode(decoded), nearest))))
    assert (True, effort == "fast") in kept  # welded chunks among them
    assert effort == "fast" or {(False, True), (False, False)} <= kept  # both candidates kept somewhere
