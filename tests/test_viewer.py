"""`animz view`: the HTTP endpoints (always), and the page in headless Chromium (where present)."""
import base64
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

import pipeline
from conftest import SAMPLE
from pipeline.viewer_browser import browser_missing, page_at, screenshot, serving

ANIMZ = [sys.executable, "-m", "pipeline.cli"]
BODY, FLAG = "/World/Character/Body", "/World/Flag"


def encode(out, *options):
    r = subprocess.run(ANIMZ + ["encode", SAMPLE, "-o", str(out), "-q", *options], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return str(out)


@pytest.fixture(scope="module")
def walker(tmp_path_factory):
    """The sample in 16-frame chunks: 5 chunks per track."""
    return encode(tmp_path_factory.mktemp("view") / "w.animz", "--max-interval", "16")


@pytest.fixture(scope="module")
def walker_affine(tmp_path_factory):
    return encode(tmp_path_factory.mktemp("view") / "wa.animz", "--predictor", "affine", "--max-interval", "40")


def decoded(animz_path, folder):
    """The decoded stage: the viewer shows its transforms (animated xform ops are coded within
    their bounds, format 1.2), so its matrices are the expected ones, bit for bit."""
    from pxr import Usd

    from pipeline.usdio import write_decoded_stage
    out = os.path.join(str(folder), os.path.basename(animz_path) + ".usdc")
    with pipeline.open(animz_path) as reader:
        write_decoded_stage(reader, out)
    return Usd.Stage.Open(out)


def get(server, path):
    """(status, headers, body) of GET path."""
    try:
        with urllib.request.urlopen(server.url + path.lstrip("/"), timeout=30) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers, exc.read()


def frame_url(track, t, extra=""):
    return f"/api/frame?track={track}&t={t:g}{extra}"


def wait_idle(server):
    for _ in range(200):
        stats = json.loads(get(server, "/api/stats")[2])
        if not stats["busy"]:
            return stats
        time.sleep(0.05)
    raise AssertionError("the read-ahead never finished")


def test_info_describes_stage_tracks_and_chunks(walker):
    from pxr import Usd, UsdGeom

    from pipeline.inspect import verify_against_source
    with serving(walker, source=SAMPLE) as server:
        status, headers, body = get(server, "/api/info")
    assert status == 200 and headers["Content-Type"] == "application/json"
    info = json.loads(body)
    stage = Usd.Stage.Open(SAMPLE)
    assert info["fps"] == stage.GetTimeCodesPerSecond() and info["up_axis"] == UsdGeom.GetStageUpAxis(stage)
    tolerances = {t["path"]: t["tolerance"] for t in verify_against_source(walker, SAMPLE)["tracks"]}
    with pipeline.open(walker) as reader:
        assert [t["path"] for t in info["tracks"]] == reader.tracks
        for t in info["tracks"]:
            assert t["times"] == reader.times(t["path"]).tolist()
            assert [(c["first"], c["count"]) for c in t["chunks"]] == \
                [(e.first, len(e.times)) for e in reader.chunks(t["path"])]
            assert all(c["predictor"] in ("delta", "velocity", "affine") and c["bytes_per_frame"] > 0
                       for c in t["chunks"])
            assert t["tolerance"] == pytest.approx(tolerances[t["path"]], rel=1e-12)
    lo, hi = np.array(info["bounds"]["min"]), np.array(info["bounds"]["max"])
    assert (hi - lo > 0).all()


def test_an_interpolate_file_claims_no_bound(tmp_path):
    """--mode interpolate has no error bound (its tolerance quantises the keys): the page was
    given that tolerance and painted every vertex as over it; it now scales each frame's errors."""
    path = encode(tmp_path / "i.animz", "--mode", "interpolate")
    with serving(path, source=SAMPLE) as server:
        info = json.loads(get(server, "/api/info")[2])
        body = [t for t in info["tracks"] if t["path"] == BODY][0]
        code, headers, _ = get(server, f"/api/error?track={BODY}&t=40")
    assert body["unbounded"] is True and body["tolerance"] is None
    assert code == 200 and float(headers["X-Animz-Max-Error"]) > 0
    with serving(encode(tmp_path / "b.animz"), source=SAMPLE) as server:
        bounded = json.loads(get(server, "/api/info")[2])["tracks"][0]
    assert bounded["unbounded"] is False and bounded["tolerance"] > 0


def test_a_fluid_s_tolerance_is_of_its_first_frame_with_extent(tmp_path):
    """A mesh with no points at first (a fluid): the page's bound is the encoder's, relative to
    the first frame with extent, of the source or decoded (the viewer asked the first frame alone)."""
    from helpers import fluid_stage
    from pipeline.inspect import verify_against_source
    src, dst = fluid_stage(str(tmp_path / "f.usda")), str(tmp_path / "f.animz")
    r = subprocess.run(ANIMZ + ["encode", src, "-o", dst, "-q", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    expect = json.loads(r.stdout)["tracks"][0]["tolerance"]
    assert expect > 0 and verify_against_source(dst, src)["tracks"][0]["tolerance"] == expect
    for source in (src, None):
        with serving(dst, source=source) as server:
            assert json.loads(get(server, "/api/info")[2])["tracks"][0]["tolerance"] == \
                pytest.approx(expect, rel=1e-2 if source is None else 1e-12)  # decoded: within the bound


def test_frames_are_the_readers_frames_bit_exact(walker, tmp_path):
    from pxr import UsdGeom
    stage = decoded(walker, tmp_path)
    with serving(walker) as server, pipeline.open(walker) as reader:
        for track in (BODY, FLAG):
            for t in (1.0, 17.0, 18.0, 40.0, 80.0, 17.0):  # cold chunks, a cached one, a revisit
                status, headers, body = get(server, frame_url(track, t))
                assert status == 200 and headers["Content-Type"] == "application/octet-stream"
                assert body == reader.frame(t, track).astype("<f4").tobytes()
                matrix = UsdGeom.Xformable(stage.GetPrimAtPath(track)).ComputeLocalToWorldTransform(t)
                expected = [matrix[i][j] for i in range(4) for j in range(4)]
                assert [float(x) for x in headers["X-Animz-Matrix"].split(",")] == expected
                assert float(headers["X-Animz-Time"]) == t and float(headers["X-Animz-Decode-Ms"]) >= 0


def test_topology_is_a_fan_triangulation(walker):
    with serving(walker) as server, pipeline.open(walker) as reader:
        status, _, body = get(server, "/api/topology?track=/World/Flag&t=5")
        topology = reader.topology(5.0, FLAG)
    triangles = np.frombuffer(body, "<u4").reshape(-1, 3)
    counts, indices = topology.face_counts, topology.face_indices
    assert status == 200 and len(triangles) == int(np.maximum(counts - 2, 0).sum())
    assert triangles[0].tolist() == indices[:3].tolist()
    assert set(triangles.ravel().tolist()) == set(indices.tolist())


def stored_labels(reader, entry):
    """The chunk's `labels` stream, unpacked by hand (FORMAT.md: u8 n, n u32 lengths, streams)
    and decoded by its own chain."""
    from pipeline.chain import ChainContext, decode_stream
    from pipeline.chunk import unpack_streams
    descriptors = entry.ref.meta["streams"]
    data = dict(zip([d["name"] for d in descriptors],
                    unpack_streams(reader._file.body(entry.ref), len(descriptors))))
    labels = next(d for d in descriptors if d["name"] == "labels")
    return decode_stream(labels, data["labels"], ChainContext())


def test_segments_of_affine_chunks_and_a_clear_answer_otherwise(walker, walker_affine):
    with serving(walker_affine) as server, pipeline.open(walker_affine) as reader:
        entry = next(e for e in reader.chunks(BODY) if e.ref.meta.get("segments"))
        status, headers, body = get(server, f"/api/segments?track={BODY}&t={entry.times[3]:g}")
        assert status == 200 and headers["Content-Type"] == "application/octet-stream"
        labels = np.frombuffer(body, "<i4")
        assert labels.tolist() == reader.segment_labels(entry).tolist() == stored_labels(reader, entry).tolist()
        assert int(headers["X-Animz-Segments"]) == entry.ref.meta["segments"] == labels.max() + 1
    with serving(walker) as server:
        status, headers, body = get(server, f"/api/segments?track={BODY}&t=3")
    answer = json.loads(body)
    assert status == 200 and answer["segments"] is None and "no segments" in answer["message"]


def test_error_against_the_source(walker):
    from stages.read import UsdMeshReader
    source = UsdMeshReader(SAMPLE)
    with serving(walker, source=SAMPLE) as server, pipeline.open(walker) as reader:
        info = json.loads(get(server, "/api/info")[2])
        tolerance = next(t["tolerance"] for t in info["tracks"] if t["path"] == BODY)
        status, headers, body = get(server, f"/api/error?track={BODY}&t=33")
        errors = np.frombuffer(body, "<f4")
        original = next(source.frames(BODY, 32, 33)).points
        expected = np.linalg.norm(reader.frame(33.0, BODY).astype(np.float64) - original, axis=1)
    assert status == 200 and errors.shape == (original.shape[0],)
    np.testing.assert_allclose(errors, expected, rtol=1e-6)
    assert 0 < errors.max() <= tolerance
    with serving(walker) as server:
        status, _, body = get(server, f"/api/error?track={BODY}&t=33")
    assert status == 404 and "--source" in json.loads(body)["error"]


def test_the_other_meshes_of_the_stage_with_their_transforms(walker, tmp_path):
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(SAMPLE)
    ground = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Ground"))
    with serving(walker) as server:
        info = json.loads(get(server, "/api/info")[2])
        points = get(server, "/api/static-mesh?path=/World/Ground&part=points")[2]
        triangles = np.frombuffer(get(server, "/api/static-mesh?path=/World/Ground&part=triangles")[2], "<u4")
        moved = json.loads(get(server, "/api/transform?path=/World/Character&t=40")[2])["matrix"]
        assert get(server, "/api/static-mesh?path=/World/Ground&part=uv")[0] == 400
        assert get(server, "/api/static-mesh?path=/World/Flag&part=points")[0] == 404  # a track, not static
        assert get(server, "/api/transform?path=not//a/path&t=1")[0] == 404
    assert [m["path"] for m in info["static_meshes"]] == ["/World/Ground"]
    assert points == np.asarray(ground.GetPointsAttr().Get(), "<f4").tobytes()
    assert len(triangles) == 3 * int(np.maximum(np.asarray(ground.GetFaceVertexCountsAttr().Get()) - 2, 0).sum())
    shown = decoded(walker, tmp_path)   # held: a prim does not keep its stage alive
    m = UsdGeom.Xformable(shown.GetPrimAtPath("/World/Character")).ComputeLocalToWorldTransform(40)
    assert moved == [m[i][j] for i in range(4) for j in range(4)]


@pytest.mark.parametrize("path, status", [
    ("/api/frame?track=/World/Nope&t=3", 404),            # unknown track
    ("/api/frame?track=/World/Flag&t=500", 404),          # time outside the range
    ("/api/frame?track=/World/Flag&t=2.5", 404),          # between authored times
    ("/api/frame?track=/World/Flag&t=abc", 400),          # malformed
    ("/api/frame?track=/World/Flag&t=nan", 400),
    ("/api/frame?track=/World/Flag", 400),                # missing parameter
    ("/api/frame?track=/World/Flag&t=1&t=2", 400),        # twice
    ("/api/topology?t=1", 400),
    ("/api/nothing", 404),
    ("/static/../viewer.py", 404),                        # outside the static folder
    ("/static/vendor/three/nothing.js", 404),
])
def test_bad_requests_get_4xx_and_the_server_keeps_serving(walker, path, status):
    with serving(walker) as server:
        code, headers, body = get(server, path)
        assert code == status and headers["Content-Type"] == "application/json"
        assert json.loads(body)["error"]
        assert get(server, frame_url(FLAG, 3))[0] == 200


def test_a_raw_request_outside_the_static_folder_is_refused(walker):
    with serving(walker) as server:
        host, port = server.server_address[:2]
        with socket.create_connection((host, port), timeout=10) as s:
            s.sendall(b"GET /static/../../pipeline/viewer.py HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            reply = b""
            while chunk := s.recv(65536):
                reply += chunk
        assert reply.startswith(b"HTTP/1.1 404")
        assert get(server, "/")[0] == 200


def test_scrubbing_decodes_exactly_the_chunks_visited(walker):
    with serving(walker) as server, pipeline.open(walker) as reader:
        firsts = {t: [e.first for e in reader.chunks(BODY) if t in e.times][0] for t in (5.0, 40.0, 41.0, 75.0)}
        for t in (5.0, 40.0, 41.0, 75.0, 6.0):  # a user who looks at each frame a while: the
            assert get(server, frame_url(BODY, t))[0] == 200  # read-ahead skips a chunk left before
            stats = wait_idle(server)                         # it got to it (under load, it did)
        revisit = get(server, frame_url(BODY, 42))[1]
    decoded = [first for track, first in stats["decoded_chunks"]]
    alone = [first for track, first in stats["decoded_frames_alone"]]
    assert {track for track, _ in stats["decoded_chunks"] + stats["decoded_frames_alone"]} == {BODY}
    assert sorted(decoded) == sorted(set(firsts.values()))      # each visited chunk once, no other
    assert sorted(set(alone)) == sorted(set(firsts.values()))   # each cold seek: its frame alone first
    assert float(revisit["X-Animz-Decode-Ms"]) == 0.0           # then served from the cache


def test_playback_reads_the_next_chunk_ahead(walker):
    with serving(walker) as server, pipeline.open(walker) as reader:
        chunks = reader.chunks(FLAG)
        late = chunks[0].times[-2]
        assert get(server, frame_url(FLAG, late, "&play=1"))[0] == 200
        stats = wait_idle(server)
    assert [first for _, first in stats["decoded_chunks"]] == [chunks[0].first, chunks[1].first]


def test_view_command_prints_the_url_serves_and_stops_on_ctrl_c(walker):
    # Python ignores SIGINT in a child of a shell that ran it in the background: restore it
    cli = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); " \
          "from pipeline.cli import main; main()"
    proc = subprocess.Popen([sys.executable, "-c", cli, "view", walker, "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = line.split(" at ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url + "api/info", timeout=30) as r:
            assert json.loads(r.read())["tracks"][0]["path"] == BODY
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0 and err == ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def test_view_command_errors_are_one_line(walker, tmp_path):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        for args in ([str(tmp_path / "missing.animz")], [SAMPLE], [walker, "--port", str(port)],
                     [walker, "--source", str(tmp_path / "missing.usdc")]):
            r = subprocess.run(ANIMZ + ["view", *args], capture_output=True, text=True, timeout=60)
            assert r.returncode == 1, args
            assert r.stderr.startswith("animz: error: ") and r.stderr.count("\n") == 1, r.stderr
    finally:
        busy.close()


# -- the page in a real browser ---------------------------------------------------------------
needs_browser = pytest.mark.skipif(browser_missing() is not None, reason=f"browser test: {browser_missing()}")


@needs_browser
def test_page_draws_scrubs_and_receives_exact_frames(walker):
    from PIL import Image
    with serving(walker, source=SAMPLE) as server, page_at(server.url) as page, pipeline.open(walker) as reader:
        picture = Image.open(io.BytesIO(screenshot(page))).convert("RGB")
        colours = len(picture.getcolors(maxcolors=1 << 24))
        assert colours > 500, f"the canvas looks blank: {colours} colours"
        timeline = page.evaluate("animzTimeline()")
        assert timeline == reader.times(BODY).tolist()
        visits = [3, 70, 71, 50, 12]                                   # positions on the timeline
        for i in visits:
            page.evaluate("(i) => animzSeek(i)", i)
            for track in (BODY, FLAG):
                got = page.evaluate("(p) => { const f = animzFrames[p]; return [f.t, "
                                    "btoa(String.fromCharCode(...new Uint8Array(f.data.buffer)))]; }", track)
                assert got[0] == timeline[i]
                data = np.frombuffer(base64.b64decode(got[1]), "<f4").reshape(-1, 3)
                assert data.tobytes() == reader.frame(timeline[i], track).tobytes()
            stats = wait_idle(server)  # looked at a while: the read-ahead skips a chunk left before it ran
        page.select_option("#colour", "error")
        page.select_option("#track", FLAG)
        page.evaluate("(i) => animzSeek(i)", 20)
        assert page.evaluate("animzLastTime") == timeline[20]
        assert page.errors == []
    shown = {timeline[i] for i in [0, 30, *visits]}   # the page drew frame 0 on load, 30 for the screenshot
    for track in (BODY, FLAG):
        expected = sorted({e.first for e in reader.chunks(track) if shown & set(e.times)})
        decoded = sorted(first for name, first in stats["decoded_chunks"] if name == track)
        assert decoded == expected, track


@needs_browser
def test_page_respects_z_up_and_animated_transforms(stage_path, tmp_path):
    """helpers.make_stage: Z-up, meshes under an animated Xform, n-gons, a static mesh."""
    from pxr import Usd, UsdGeom
    out = str(tmp_path / "z.animz")
    r = subprocess.run(ANIMZ + ["encode", stage_path, "-o", out, "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    stage = decoded(out, tmp_path)
    z_up = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)  # -90 degrees about x
    with serving(out) as server, page_at(server.url) as page:
        assert server.view.info["up_axis"] == "Z"
        timeline = page.evaluate("animzTimeline()")
        for i in (0, 25):
            page.evaluate("(i) => animzSeek(i)", i)
            for path in ("/Root/Mesh0", "/Root/Static"):
                usd = UsdGeom.Xformable(stage.GetPrimAtPath(path)).ComputeLocalToWorldTransform(timeline[i])
                expected = z_up @ np.array(usd).T          # USD row vectors -> column vectors
                world = np.array(page.evaluate("(p) => animzWorldMatrix(p)", path)).reshape(4, 4).T
                np.testing.assert_allclose(world, expected, atol=1e-6)
        assert page.errors == []


@needs_browser
def test_page_colours_by_segment_and_by_error(walker_affine):
    with serving(walker_affine, source=SAMPLE) as server, page_at(server.url) as page, \
            pipeline.open(walker_affine) as reader:
        entry = next(e for e in reader.chunks(BODY) if e.ref.meta.get("segments"))
        i = page.evaluate("animzTimeline()").index(entry.times[2])
        page.select_option("#colour", "segments")
        page.evaluate("(i) => animzSeek(i)", i)
        painted = page.evaluate("(p) => animzPainted(p)", BODY)
        assert painted["mode"] == "segments" and painted["labels"] == reader.segment_labels(entry).tolist()
        page.select_option("#colour", "error")
        page.evaluate("(i) => animzSeek(i)", i)
        painted = page.evaluate("(p) => animzPainted(p)", BODY)
        errors = np.frombuffer(get(server, f"/api/error?track={BODY}&t={entry.times[2]:g}")[2], "<f4")
        assert painted["mode"] == "error" and np.array(painted["errors"], np.float32).tobytes() == errors.tobytes()
        assert page.is_visible("#legend") and page.errors == []


def test_a_damaged_chunk_is_a_500_and_the_others_still_play(walker, tmp_path):
    damaged = tmp_path / "damaged.animz"
    data = bytearray(open(walker, "rb").read())
    with pipeline.open(walker) as reader:
        bad = reader.chunks(BODY)[2]
        good = reader.chunks(BODY)[3]
    data[(bad.ref.offset + bad.ref.end) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    with serving(str(damaged)) as server:
        for extra in ("", "&play=1"):
            status, _, body = get(server, frame_url(BODY, bad.times[1], extra))
            assert status == 500 and "frames" in json.loads(body)["error"]
        assert get(server, frame_url(BODY, good.times[1]))[0] == 200


@needs_browser
def test_page_plays_in_order_reading_ahead(walker):
    with serving(walker) as server, page_at(server.url) as page:
        page.evaluate("animzPlay(true, 0)")               # as fast as frames arrive, none dropped
        page.wait_for_function("animzStats.log.length >= 40", timeout=30000)
        page.evaluate("animzPlay(false)")
        shown = [i for _, i in page.evaluate("animzStats.log")]
        stats = wait_idle(server)
        assert shown[:40] == list(range(1, 41)) and page.errors == []
        body = [first for track, first in stats["decoded_chunks"] if track == BODY]
    assert body[:3] == [0, 16, 32]                         # each chunk once, in order
