// The example page: loads ?file=URL (default animation.vhma) with VhmaLoader and plays it.
import {
  AnimationMixer, Color, DirectionalLight, HemisphereLight, MathUtils, MeshBasicMaterial, MeshLambertMaterial, MeshNormalMaterial,
  MeshStandardMaterial, PerspectiveCamera, Scene, Vector3, WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { VhmaLoader } from '../src/three/VhmaLoader.js';

const params = new URLSearchParams(location.search);
const url = params.get('file') || 'animation.vhma';
const $ = (id) => document.getElementById(id);
const status = $('status');
const timings = { start: performance.now() };
/** what the page exposes to scripts (and the browser test) */
const state = { player: null, file: null, timings, error: null, ticks: 0, onTime: 0, renders: 0, shown: 0, renderMs: 0, loopMs: 0 };
window.vhma = state;
let resolveFirst;
state.firstFrame = new Promise((r) => { resolveFirst = r; });

const view = $('view');
// antialiasing only where the device pixel ratio is 1 and asked for (software rasterizers pay 4x for it)
const renderer = new WebGLRenderer({ antialias: params.get('aa') === '1', powerPreference: 'high-performance' });
renderer.setPixelRatio(Number(params.get('scale')) || Math.min(window.devicePixelRatio, 2));
view.appendChild(renderer.domElement);
const scene = new Scene();
scene.background = new Color(0x1d2127);
scene.add(new HemisphereLight(0xffffff, 0x303040, 1.6));
const sun = new DirectionalLight(0xffffff, 2.2);
sun.position.set(1, 2, 1.5);
scene.add(sun);
const camera = new PerspectiveCamera(40, 1, 0.01, 1000);
const controls = new OrbitControls(camera, renderer.domElement);

function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

/** Whether WebGL runs on a software rasterizer (SwiftShader, llvmpipe): no GPU. */
function softwareRenderer() {
  const gl = renderer.getContext();
  const ext = gl.getExtension('WEBGL_debug_renderer_info');
  const name = ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  state.glRenderer = String(name);
  return /swiftshader|llvmpipe|softpipe|software/i.test(state.glRenderer);
}

const fmtBytes = (n) => n.toLocaleString('en-US');

function showReadout(file) {
  const h = file.header;
  const bound = h.hasResiduals ? `error bound ${+((100 * h.maxError) / h.diagonal).toPrecision(3)}% of the diagonal (${h.maxError.toPrecision(4)})`
    : 'no error bound (harmonic approximation only)';
  $('readout').textContent = `${bound} · ${fmtBytes(file.size)} bytes (${((8 * file.size) / (h.nFrames * h.nPoints)).toFixed(2)} bits per point per frame) · ` +
    `${h.nPoints.toLocaleString('en-US')} points · ${h.nFrames} frames at ${h.fps} fps`;
}

/** @param {number} i @param {number} n */
function frameCounter(i, n) {
  $('counter').textContent = `frame ${i + 1} / ${n}`;
  $('timeline').value = String(i);
}

function frameCamera(object) {
  const sphere = object.geometry.boundingSphere;
  const d = sphere.radius / Math.sin(MathUtils.degToRad(camera.fov / 2));
  camera.position.copy(sphere.center).add(new Vector3(0.55, 0.25, 1).normalize().multiplyScalar(d * 1.05));
  camera.near = d / 100;
  camera.far = d * 10;
  camera.updateProjectionMatrix();
  controls.target.copy(sphere.center);
  controls.update();
}

const loader = new VhmaLoader().setDracoDecoderPath(new URL('./draco/', import.meta.url).href);
// ?side=front|back|double: which faces to draw (default: what the player finds visible)
if (params.get('side')) loader.setPlayerOptions({ side: params.get('side') });
// ?workers=N: the basis across N Web Workers and the page's thread; 0: the page's thread alone.
// Default: one worker per core beyond two. (On two cores, measured with the machine shared with other
// work, workers made the first frame slower: they compete with the page, the renderer and the rest.)
const cores = navigator.hardwareConcurrency || 1;
const workers = params.has('workers') ? Number(params.get('workers')) : (cores > 2 ? cores - 1 : 0);
if (workers > 0) loader.setBasisWorker(new URL('./vhma-basis-worker.js', import.meta.url), workers);
// ?mode=mixer: once every frame is decoded, play the file's AnimationClip (morph targets) with
// three.js's AnimationMixer instead of the player's clock (?interpolation=discrete: no blending)
const mode = params.get('mode') === 'mixer' ? 'mixer' : 'player';
state.mode = mode;

/** @type {Record<string, typeof MeshLambertMaterial>} */
const MATERIALS = { standard: MeshStandardMaterial, lambert: MeshLambertMaterial, basic: MeshBasicMaterial, normal: MeshNormalMaterial };

loader.load(url, (player) => {
  timings.headerReady = performance.now();
  state.player = player;
  // a software rasterizer (no GPU) gets the cheaper Lambert shading; ?material=standard|lambert|basic|normal overrides
  const mat = params.get('material') || (softwareRenderer() ? 'lambert' : 'standard');
  state.material = mat;
  state.side = player.side ?? null;
  if (mat !== 'standard' && player.object.isMesh) {
    const side = player.object.material.side; // the faces the player found visible (player.side)
    player.object.material.dispose();
    player.object.material = new (MATERIALS[mat] ?? MeshLambertMaterial)({ color: 0xb0a090, side });
  }
  state.file = player.file;
  scene.add(player.object);
  frameCamera(player.object);
  showReadout(player.file);
  const timeline = $('timeline');
  timeline.max = String(player.frameCount - 1);
  player.onFrame = (i) => { if (!state.mixer) { state.shown++; frameCounter(i, player.frameCount); } };
  player.onError = (e) => fail(e);
  player.onProgress = (n, total) => { status.textContent = n < total ? `decoded ${n} / ${total} frames` : ''; };
  const t0 = performance.now();
  player.file.basisMatrix().then(() => { timings.basis = performance.now() - t0; });
  player.seek(0).then(() => {
    renderer.render(scene, camera);
    timings.firstFrame = performance.now();
    status.textContent = `first frame in ${(timings.firstFrame - timings.firstByte).toFixed(0)} ms`;
    $('play').disabled = false;
    timeline.disabled = false;
    resolveFirst(timings.firstFrame);
    if (params.get('autoplay') !== '0') player.play();
    player.decodeAll().then(async () => {
      timings.allDecoded = performance.now();
      if (mode === 'mixer') await startMixer(player);
      timings.ready = performance.now();
    }).catch(fail);
  }, fail);
  $('play').onclick = () => {
    if (state.action) state.action.paused = !state.action.paused;
    else if (player.playing) player.pause();
    else player.play();
  };
  timeline.oninput = () => {
    const i = Number(timeline.value);
    if (state.action) {
      state.action.paused = true;
      state.action.time = i / player.fps;
      state.mixer.update(0);
      dirty = true;
    } else {
      player.pause();
      player.seek(i);
    }
  };
}, (e) => { timings.firstByte ??= performance.now(); timings.bytes = e.loaded; }, fail);

/**
 * Swap the streaming player's mesh for the morph-target mesh of the file's AnimationClip, played by
 * an AnimationMixer from where the player's clock stands.
 * @param {import('../src/three/VhmaLoader.js').VhmaPlayer} player
 */
async function startMixer(player) {
  const { mesh, clip } = await player.animation({ material: player.object.material, interpolation: params.get('interpolation') || 'linear' });
  const mixer = new AnimationMixer(mesh);
  const action = mixer.clipAction(clip).play();
  action.paused = !player.playing;
  action.time = player.time; // (mixer.setTime would not move a paused action)
  mixer.update(0);
  scene.remove(player.object);
  scene.add(mesh);
  Object.assign(state, { mixer, action, clip, mesh, influences: new Float64Array(mesh.morphTargetInfluences.length) });
  dirty = true;
}

function fail(e) {
  state.error = String(e && e.message ? e.message : e);
  status.textContent = state.error;
  status.className = 'error';
  resolveFirst(null);
}

// Dynamic resolution: while playing, when the display loop stays below 55 ticks a second (a
// software rasterizer, a slow GPU), draw fewer pixels, down to half the resolution; ?adaptive=0 keeps it.
let scale = renderer.getPixelRatio();
state.renderScale = scale;
let slow = 0;
const fullScale = scale;
function adapt(dt, playing) {
  if (state.player && !playing && scale !== fullScale) {
    // paused: the full resolution again
    scale = fullScale;
    renderer.setPixelRatio(scale);
    resize();
    state.renderScale = scale;
    dirty = true;
  }
  if (params.get('adaptive') === '0' || !playing || dt <= 0 || dt > 0.5) return;
  slow = dt > 1 / 55 ? slow + 1 : Math.max(0, slow - 1);
  if (slow > 30 && scale > 0.5 * window.devicePixelRatio) {
    scale = Math.max(0.5 * window.devicePixelRatio, scale - 0.125);
    renderer.setPixelRatio(scale);
    resize();
    state.renderScale = scale;
    slow = 0;
    dirty = true;
  }
}

// The loop runs at the display's rate; it renders when something changed (a new animation frame,
// the camera, the window), so a 30 fps animation costs 30 renders a second at any refresh rate.
let last = performance.now();
let dirty = true;
controls.addEventListener('change', () => { dirty = true; });
window.addEventListener('resize', () => { dirty = true; });
let playLabel = '';
function loop(now) {
  const tl = performance.now();
  const dt = (now - last) / 1000;
  last = now;
  const p = state.player;
  let playing = false;
  if (state.mixer) {
    // the mixer: a new blend of two frames every tick while playing
    playing = !state.action.paused;
    if (playing) {
      state.mixer.update(dt);
      // render when the influences changed (every tick while blending; with discrete ones, at each frame)
      const w = state.mesh.morphTargetInfluences, seen = state.influences;
      for (let k = 0; k < w.length; k++) if (w[k] !== seen[k]) { seen.set(w); dirty = true; break; }
    }
    const i = Math.min(p.frameCount - 1, Math.floor(state.action.time * p.fps + 1e-9));
    if (i !== state.frame) { state.frame = i; state.shown++; frameCounter(i, p.frameCount); }
    state.onTime++;
  } else if (p) {
    playing = p.playing;
    if (p.update(dt)) dirty = true;
    // a tick is on time when the frame the clock asks for is the one on screen
    if (p.currentFrame === Math.min(p.frameCount - 1, Math.floor(p.time * p.fps + 1e-9))) state.onTime++;
  }
  const label = playing ? 'Pause' : 'Play';
  if (label !== playLabel) { $('play').textContent = label; playLabel = label; } // no DOM write per tick
  controls.update();
  if (dirty || params.get('render') === 'always') {
    const t0 = performance.now();
    renderer.render(scene, camera);
    state.renderMs += performance.now() - t0;
    state.renders++;
    dirty = false;
  }
  state.ticks++;
  adapt(dt, playing);
  state.loopMs += performance.now() - tl;
  requestAnimationFrame(loop);
}
requestAnimationFrame(loop);

/**
 * Render now and read the canvas back: how many pixels differ from the background, and how many
 * distinct colours they hold (a blank or broken render has next to none).
 */
/** Render now and read the canvas back as grey levels, every `step`-th pixel of every `step`-th row. */
state.canvasGrey = (step = 2) => {
  renderer.render(scene, camera);
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const px = new Uint8Array(4 * w * h);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
  const out = [];
  for (let y = 0; y < h; y += step) for (let x = 0; x < w; x += step) { const i = 4 * (y * w + x); out.push((px[i] + px[i + 1] + px[i + 2]) / 3); }
  return { width: w, height: h, grey: out };
};
state.canvasStats = () => {
  renderer.render(scene, camera);
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const px = new Uint8Array(4 * w * h);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
  const bg = [px[0], px[1], px[2]];
  let differ = 0;
  const colours = new Set();
  for (let i = 0; i < px.length; i += 4) {
    if (Math.abs(px[i] - bg[0]) + Math.abs(px[i + 1] - bg[1]) + Math.abs(px[i + 2] - bg[2]) > 12) {
      differ++;
      colours.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
    }
  }
  return { width: w, height: h, foreground: differ / (w * h), colours: colours.size };
};
