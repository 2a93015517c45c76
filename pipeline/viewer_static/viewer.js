// animz view: plays and scrubs an .animz file served by `animz view`, frame by frame, by time code.
import * as THREE from 'three';
import { OrbitControls } from '/static/vendor/three/OrbitControls.js';

const $ = (id) => document.getElementById(id);
const AHEAD = 12;          // frames requested ahead of the playhead
const MAX_INFLIGHT = 4;    // concurrent frame requests
const KEEP = 48;           // received frames kept per track
const PREDICTOR_COLOURS = { delta: '#5b8def', velocity: '#58c48a', affine: '#f0a040', interpolate: '#b07cf0' };

const info = await (await fetch('/api/info')).json();
const stats = { bytes: 0, shown: 0, requests: 0, log: [] };  // log: [clock ms, frame index] per frame shown in playback
window.animzInfo = info;  // also animzSeek, animzPlay, animzFrames, animzDigest below: for tests and scripts
window.animzStats = stats;
window.animzFrames = {};      // track path -> {t, data: Float32Array} last drawn
window.animzLastFrame = null; // Float32Array of the last drawn frame of the first visible track

// --- scene ---------------------------------------------------------------------------------
const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: false });
renderer.setPixelRatio(1);
$('view').appendChild(renderer.domElement);
// A software rasterizer (no GPU: SwiftShader, llvmpipe) is fill-bound on large meshes: there,
// playback draws at half resolution by default ("draft while playing"); paused frames are full.
const glInfo = (() => {
  const gl = renderer.getContext(), ext = gl.getExtension('WEBGL_debug_renderer_info');
  return String(ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
})();
const software = /swiftshader|llvmpipe|software/i.test(glInfo);
$('draft').checked = software;
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x2a2d33);
scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(1, 2, 1.5);
scene.add(sun);
const root = new THREE.Group();      // USD world; rotated so that the stage's up axis is +Y
if (info.up_axis === 'Z') root.rotation.x = -Math.PI / 2;
root.updateMatrixWorld(true);
scene.add(root);
const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
const controls = new OrbitControls(camera, renderer.domElement);
controls.addEventListener('change', () => requestRender());

function frameCamera() {
  const box = new THREE.Box3(new THREE.Vector3(...info.bounds.min), new THREE.Vector3(...info.bounds.max));
  box.applyMatrix4(root.matrixWorld);
  const centre = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-6);
  const dist = (0.8 * radius) / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));  // a box fills less than its sphere
  camera.position.copy(centre).add(new THREE.Vector3(0.45, 0.35, 1).normalize().multiplyScalar(dist));
  camera.near = dist / 100;
  camera.far = dist * 10;
  camera.updateProjectionMatrix();
  controls.target.copy(centre);
  controls.update();
}

function resize() {
  const el = $('view');
  renderer.setSize(el.clientWidth, el.clientHeight, false);
  camera.aspect = el.clientWidth / Math.max(el.clientHeight, 1);
  camera.updateProjectionMatrix();
  requestRender();
}
window.addEventListener('resize', resize);

let renderPending = false;
function requestRender() { renderPending = true; }
function render() {
  renderer.render(scene, camera);
  renderPending = false;
}

// --- tracks --------------------------------------------------------------------------------
const tracks = info.tracks.map((t, i) => {
  const material = new THREE.MeshLambertMaterial({ vertexColors: true, flatShading: true, side: THREE.DoubleSide });
  const mesh = new THREE.Mesh(new THREE.BufferGeometry(), material);
  mesh.matrixAutoUpdate = false;
  mesh.frustumCulled = false;
  mesh.visible = false;
  root.add(mesh);
  const at = new Map(t.times.map((time, j) => [time, j]));
  const chunkOf = (time) => t.chunks.find((c) => c.first <= at.get(time) && at.get(time) < c.first + c.count);
  const tint = new THREE.Color().setHSL((0.58 + i * 0.618) % 1, 0.35, 0.62);
  return { ...t, mesh, at, chunkOf, tint, frames: new Map(), inflight: new Map(), topologyId: null,
           topologies: new Map(), labels: new Map(), errors: new Map() };
});

// The stage's other meshes (not animated points): drawn grey, with their transforms, with all tracks.
const statics = info.static_meshes.map((m) => {
  const mesh = new THREE.Mesh(new THREE.BufferGeometry(), new THREE.MeshLambertMaterial({
    color: 0x7d828c, flatShading: true, side: THREE.DoubleSide }));
  mesh.matrixAutoUpdate = false;
  mesh.frustumCulled = false;
  root.add(mesh);
  return { ...m, mesh, placedAt: null };
});

async function loadStatics() {
  await Promise.all(statics.map(async (s) => {
    const url = (part) => `/api/static-mesh?path=${encodeURIComponent(s.path)}&part=${part}`;
    const [points, triangles] = await Promise.all([fetchBinary(url('points')), fetchBinary(url('triangles'))]);
    s.mesh.geometry.setAttribute('position', new THREE.BufferAttribute(new Float32Array(points.buffer), 3));
    s.mesh.geometry.setIndex(new THREE.BufferAttribute(new Uint32Array(triangles.buffer), 1));
  }));
}

async function placeStatics(time) {
  const todo = statics.filter((s) => s.placedAt === null || (s.animated_transform && s.placedAt !== time));
  await Promise.all(todo.map(async (s) => {
    const answer = await (await fetch(`/api/transform?path=${encodeURIComponent(s.path)}&t=${time}`)).json();
    s.mesh.matrix.fromArray(answer.matrix);
    s.mesh.matrixWorldNeedsUpdate = true;
    s.placedAt = time;
  }));
}

let visible = tracks;
let timeline = [];
function selectTracks(value) {
  visible = value === 'all' ? tracks : tracks.filter((t) => t.path === value);
  for (const t of tracks) t.mesh.visible = false;
  for (const m of statics) m.mesh.visible = value === 'all';
  timeline = [...new Set(visible.flatMap((t) => t.times))].sort((a, b) => a - b);
  $('scrub').max = String(Math.max(timeline.length - 1, 0));
  drawStrip();
}

async function fetchBinary(url) {
  const response = await fetch(url);
  if (!response.ok) {
    let text = await response.text();
    try { text = JSON.parse(text).error || text; } catch (e) { /* plain text */ }
    throw new Error(`${response.status}: ${text}`);
  }
  const type = response.headers.get('Content-Type') || '';
  if (type.startsWith('application/json')) return { json: await response.json(), headers: response.headers };
  const buffer = await response.arrayBuffer();
  stats.bytes += buffer.byteLength;
  return { buffer, headers: response.headers };
}

const q = (track, time) => `track=${encodeURIComponent(track.path)}&t=${time}`;

// A frame of one track: points, transform, decode time; kept in a small per-track map.
function requestFrame(track, time, play = false) {
  if (track.frames.has(time)) return Promise.resolve(track.frames.get(time));
  if (track.inflight.has(time)) return track.inflight.get(time);
  stats.requests += 1;
  const promise = fetchBinary(`/api/frame?${q(track, time)}${play ? '&play=1' : ''}`).then(({ buffer, headers }) => {
    const frame = { t: time, data: new Float32Array(buffer), bytes: buffer.byteLength,
                    matrix: headers.get('X-Animz-Matrix').split(',').map(Number),
                    decodeMs: Number(headers.get('X-Animz-Decode-Ms')), chunk: Number(headers.get('X-Animz-Chunk')) };
    track.frames.set(time, frame);
    while (track.frames.size > KEEP) track.frames.delete(track.frames.keys().next().value);
    return frame;
  }).finally(() => track.inflight.delete(time));
  track.inflight.set(time, promise);
  return promise;
}

// A per-track memo of fetched things (a failed fetch is forgotten, so it is tried again).
function remember(map, key, fetcher, keep = Infinity) {
  if (!map.has(key)) {
    map.set(key, fetcher().catch((e) => { map.delete(key); throw e; }));
    while (map.size > keep) map.delete(map.keys().next().value);
  }
  return map.get(key);
}

const topologyFor = (track, chunk, time) => remember(track.topologies, chunk.topology,
  () => fetchBinary(`/api/topology?${q(track, time)}`).then(({ buffer }) => new Uint32Array(buffer)));

async function coloursFor(track, chunk, time) {
  const mode = $('colour').value;
  if (mode === 'segments') {   // labels, or {segments: null, message} for a chunk without them
    return { mode, labels: await remember(track.labels, chunk.first, () => fetchBinary(`/api/segments?${q(track, time)}`)
      .then((r) => (r.json ? r.json : new Int32Array(r.buffer)))) };
  }
  if (mode === 'error' && track.error_available) {
    return { mode, errors: await remember(track.errors, time, () => fetchBinary(`/api/error?${q(track, time)}`)
      .then((r) => new Float32Array(r.buffer)), KEEP) };
  }
  return { mode: 'plain' };
}

const palette = (k) => new THREE.Color().setHSL((k * 0.618034) % 1, 0.65, 0.55);  // golden-ratio hues

const LOW = new THREE.Color(0.15, 0.3, 0.9), HIGH = new THREE.Color(0.95, 0.15, 0.1), OVER = new THREE.Color(1, 0, 1);
function paint(track, colours, count) {
  const geometry = track.mesh.geometry;
  let attr = geometry.getAttribute('color');
  if (!attr || attr.count !== count) {
    attr = new THREE.BufferAttribute(new Float32Array(count * 3), 3);
    geometry.setAttribute('color', attr);
  }
  const a = attr.array, c = new THREE.Color();
  // no bound (--mode interpolate): each frame's errors scaled to its largest
  const tol = track.unbounded && colours.errors ? colours.errors.reduce((m, e) => Math.max(m, e), 0)
    : (track.tolerance || 0);
  const labels = colours.labels instanceof Int32Array ? colours.labels : null;
  const hues = labels ? Array.from({ length: labels.reduce((m, l) => Math.max(m, l), 0) + 1 }, (_, k) => palette(k)) : [];
  for (let v = 0; v < count; v++) {
    if (labels) c.copy(hues[labels[v]]);
    else if (colours.errors) {
      const u = tol > 0 ? colours.errors[v] / tol : (colours.errors[v] > 0 ? 2 : 0);
      if (u > 1) c.copy(OVER); else c.copy(LOW).lerp(HIGH, u);
    } else c.copy(track.tint);
    a[3 * v] = c.r; a[3 * v + 1] = c.g; a[3 * v + 2] = c.b;
  }
  attr.needsUpdate = true;
  track.painted = colours;
}

// Put one received frame on its mesh (topology and colours fetched when they change).
async function apply(track, frame) {
  const chunk = track.chunkOf(frame.t);
  const colours = await coloursFor(track, chunk, frame.t);
  const geometry = track.mesh.geometry;
  const vertices = frame.data.length / 3;
  let position = geometry.getAttribute('position');
  if (!position || position.count !== vertices) {
    position = new THREE.BufferAttribute(new Float32Array(frame.data.length), 3);
    position.setUsage(THREE.DynamicDrawUsage);
    geometry.setAttribute('position', position);
    track.painted = null;
  }
  if (track.topologyId !== chunk.topology) {
    geometry.setIndex(new THREE.BufferAttribute(await topologyFor(track, chunk, frame.t), 1));
    track.topologyId = chunk.topology;
  }
  position.array.set(frame.data);
  position.needsUpdate = true;
  const p = track.painted;
  if (!p || p.mode !== colours.mode || p.labels !== colours.labels || p.errors !== colours.errors) {
    paint(track, colours, vertices);
  }
  track.mesh.matrix.fromArray(frame.matrix);
  track.mesh.matrixWorldNeedsUpdate = true;
  track.mesh.visible = true;
  window.animzFrames[track.path] = { t: frame.t, data: frame.data };
}

function showMessage(text) {
  $('message').style.display = text ? 'block' : 'none';
  $('message').textContent = text || '';
}

// --- the playhead --------------------------------------------------------------------------
let index = 0;            // position in the timeline of the frame shown
let wanted = 0;           // the latest frame asked to be shown (stale answers are dropped)
let last = { decodeMs: 0, bytes: 0 };

async function show(i, play = false) {
  wanted = i;
  const time = timeline[i];
  const present = visible.filter((t) => t.at.has(time));
  const t0 = performance.now();
  const frames = await Promise.all(present.map((t) => requestFrame(t, time, play)));
  if (wanted !== i && !play) return false;
  const t1 = performance.now();
  await Promise.all([...present.map((t, k) => apply(t, frames[k])), placeStatics(time)]);
  stats.fetchMs = t1 - t0;
  stats.applyMs = performance.now() - t1;
  for (const t of visible) if (!t.at.has(time)) t.mesh.visible = false;
  if ($('colour').value === 'segments') {   // say so when a chunk shown stores no segments
    const without = present.map((t) => t.painted.labels).find((l) => l && !(l instanceof Int32Array));
    showMessage(without ? without.message : '');
  }
  index = i;
  last = { decodeMs: Math.max(...frames.map((f) => f.decodeMs)), bytes: frames.reduce((s, f) => s + f.bytes, 0),
           chunk: frames.length ? frames[0].chunk : null };
  window.animzLastFrame = frames.length ? frames[0].data : null;
  window.animzLastTime = time;
  render();
  const now = performance.now();
  if (!play || now - lastDecor > 200) {   // the page around the canvas: at most 5 times a second while playing
    lastDecor = now;
    $('scrub').value = String(i);
    drawOverlay();
    markStrip();
  }
  return true;
}
let lastDecor = 0;

// Seek and resolve once drawn (tests and scripts/measure_viewer.py time this).
window.animzSeek = async (i) => {
  await show(i);
  const gl = renderer.getContext();   // reading a pixel waits until the frame is drawn
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
  return { t: timeline[i], decodeMs: last.decodeMs, fetchMs: stats.fetchMs, applyMs: stats.applyMs };
};
window.animzTimeline = () => timeline;
window.animzPainted = (path) => {   // how a track is coloured now: mode and the labels or errors it used
  const p = tracks.find((t) => t.path === path).painted || {};
  return { mode: p.mode, labels: p.labels instanceof Int32Array ? [...p.labels] : null,
           errors: p.errors ? [...p.errors] : null };
};
window.animzWorldMatrix = (path) => [...(tracks.find((t) => t.path === path)
  || statics.find((m) => m.path === path)).mesh.matrixWorld.elements];
// SHA-256 (hex) of the bytes of the last frame drawn for a track: checked against the reader.
window.animzDigest = async (path) => {
  const digest = await crypto.subtle.digest('SHA-256', window.animzFrames[path].data);
  return [...new Uint8Array(digest)].map((b) => b.toString(16).padStart(2, '0')).join('');
};

function drawOverlay() {
  const time = timeline[index];
  const lines = [
    `${info.file}  ${info.fps} fps  up ${info.up_axis}  ${software ? 'software GL' : 'GPU'}`,
    `time code ${time}  (frame ${index + 1} / ${timeline.length})`,
    `decode ${last.decodeMs.toFixed(1)} ms   this frame ${(last.bytes / 1e6).toFixed(2)} MB`,
    `fetched ${(stats.bytes / 1e6).toFixed(1)} MB in ${stats.requests} frame requests`,
  ];
  if (playing) lines.push(`playing: ${measuredFps.toFixed(1)} frames shown / s${renderer.getPixelRatio() < 1 ? ' (draft)' : ''}`);
  $('overlay').textContent = lines.join('\n');
}

// The per-chunk strip of the first visible track: built when the tracks change, marked per frame.
function drawStrip() {
  const strip = $('strip');
  const track = visible[0];
  strip.replaceChildren();
  if (!track || !timeline.length) return;
  const n = timeline.length, pos = new Map(timeline.map((time, k) => [time, k]));
  strip.replaceChildren(...track.chunks.map((c) => {
    const div = document.createElement('div');
    const left = pos.get(c.t0), right = pos.get(c.t1) + 1;
    div.style.left = `${(100 * left) / n}%`;
    div.style.width = `${(100 * (right - left)) / n}%`;
    div.style.background = PREDICTOR_COLOURS[c.predictor] || '#999';
    div.textContent = `${c.predictor} ${(c.bytes_per_frame / 1024).toFixed(1)} KB/f`;
    div.title = `${track.path}\nframes ${c.t0}..${c.t1} (${c.count})\npredictor ${c.predictor}` +
      `${c.segments ? `, ${c.segments} segments` : ''}, spatial ${c.spatial}\n` +
      `${c.bytes.toLocaleString()} bytes, ${Math.round(c.bytes_per_frame).toLocaleString()} bytes/frame\n` +
      `step ${c.step}, tolerance ${track.tolerance}`;
    div.dataset.first = String(c.first);
    return div;
  }));
  markStrip();
}

function markStrip() {
  const track = visible[0];
  const current = track && track.at.has(timeline[index]) ? track.chunkOf(timeline[index]) : null;
  for (const div of $('strip').children) {
    div.classList.toggle('current', current !== null && div.dataset.first === String(current.first));
  }
}

function drawLegend() {
  const track = visible.find((t) => t.error_available);
  const on = $('colour').value === 'error' && track;
  $('legend').style.display = on ? 'block' : 'none';
  if (!on) return;
  const tol = track.tolerance || 0;
  $('legend-title').textContent = track.unbounded
    ? `error vs source (${track.path}; no bound: each frame to its largest)` : `error vs source (${track.path})`;
  $('legend-lo').textContent = '0';
  $('legend-mid').textContent = track.unbounded ? '' : (tol / 2).toPrecision(3);
  $('legend-hi').textContent = track.unbounded ? 'largest' : `${tol.toPrecision(3)} units`;
}

// --- playback ------------------------------------------------------------------------------
let playing = false, startClock = 0, startIndex = 0, measuredFps = 0, busy = false;
const shownTimes = [];

function prefetch(from) {
  let inflight = visible.reduce((s, t) => s + t.inflight.size, 0);
  for (let k = from; k < Math.min(from + AHEAD, timeline.length) && inflight < MAX_INFLIGHT; k++) {
    for (const t of visible) {
      const time = timeline[k];
      if (t.at.has(time) && !t.frames.has(time) && !t.inflight.has(time)) {
        requestFrame(t, time, true).catch((e) => showMessage(e.message));
        inflight++;
      }
    }
  }
}

const ready = (i) => visible.every((t) => !t.at.has(timeline[i]) || t.frames.has(timeline[i]));

function setPlaying(on) {
  playing = on && timeline.length > 1;
  const ratio = playing && $('draft').checked ? 0.5 : 1;
  if (renderer.getPixelRatio() !== ratio) { renderer.setPixelRatio(ratio); resize(); }
  $('play').textContent = playing ? 'pause' : 'play';
  startClock = performance.now();
  startIndex = index;
  shownTimes.length = 0;
  $('scrub').value = String(index);
  drawOverlay();
  markStrip();
}

function tick(now) {
  if (playing && !busy) {
    const speed = Number($('speed').value);
    let target = speed === 0 ? index + 1   // max: every frame, as fast as they arrive
      : startIndex + Math.floor(((now - startClock) / 1000) * info.fps * speed);
    if (target >= timeline.length) { target = 0; startIndex = 0; startClock = now; }  // loop
    prefetch(target);
    let i = -1;   // the newest frame up to the target that is here; later ones wait, late ones are dropped
    if (target < index) i = ready(target) ? target : -1;
    else for (let k = target; k > index; k--) if (ready(k)) { i = k; break; }
    if (i >= 0) {
      busy = true;
      show(i, true).then(() => {
        stats.shown += 1;
        stats.log.push([now, i]);
        if (stats.log.length > 10000) stats.log.shift();
        shownTimes.push(now);
        while (now - shownTimes[0] > 2000) shownTimes.shift();
        measuredFps = shownTimes.length > 1 ? (1000 * (shownTimes.length - 1)) / (now - shownTimes[0]) : 0;
      }).catch((e) => showMessage(e.message)).finally(() => { busy = false; });
    }
  }
  if (renderPending) render();
  requestAnimationFrame(tick);
}
window.animzPlay = (on, speed, draft) => {
  if (speed !== undefined) $('speed').value = String(speed);
  if (draft !== undefined) $('draft').checked = draft;
  setPlaying(on);
};

// --- controls ------------------------------------------------------------------------------
const step = (d) => { setPlaying(false); show(Math.min(Math.max(index + d, 0), timeline.length - 1)).catch((e) => showMessage(e.message)); };
$('play').onclick = () => setPlaying(!playing);
$('back').onclick = () => step(-1);
$('forward').onclick = () => step(1);
$('scrub').oninput = () => { setPlaying(false); show(Number($('scrub').value)).catch((e) => showMessage(e.message)); };
$('speed').onchange = () => setPlaying(playing);
$('draft').onchange = () => setPlaying(playing);
$('colour').onchange = () => {
  showMessage('');
  drawLegend();
  for (const t of tracks) t.painted = null;
  show(index).catch((e) => showMessage(e.message));
};
$('track').onchange = () => {
  const time = timeline[index];
  selectTracks($('track').value);
  drawLegend();
  const i = Math.max(timeline.findIndex((x) => x >= time), 0);
  show(i).catch((e) => showMessage(e.message));
};
window.addEventListener('keydown', (e) => {
  if (e.target.tagName === 'SELECT') return;
  if (e.key === ' ') { setPlaying(!playing); e.preventDefault(); }
  if (e.key === 'ArrowLeft') step(-1);
  if (e.key === 'ArrowRight') step(1);
});

$('track').replaceChildren(...[['all', `all tracks (${tracks.length})`], ...tracks.map((t) => [t.path, t.path])]
  .map(([value, label]) => Object.assign(document.createElement('option'), { value, textContent: label })));
if (!info.source) $('colour').querySelector('option[value=error]').disabled = true;
selectTracks('all');
frameCamera();
resize();
try { await loadStatics(); await show(0); } catch (e) { showMessage(e.message); }
window.animzReady = true;
requestAnimationFrame(tick);
