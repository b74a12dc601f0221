// The web player in a real browser: Debian's chromium driven by playwright-core (nothing downloaded).
//
// 1. Every conformance vector decodes in the page (the bundled decoder, three.js's Draco wasm) to its
//    expected frames and coefficients.
// 2. With VHMA_WEB_FILE (a .vhma file; web/ci.sh encodes horse-gallop at 0.05% from the corpus into
//    it), the example page plays it: decoded frames pulled from the page equal the Python decoder's to
//    1e-9 of the diagonal, the screenshot is not blank; then the page plays the file's AnimationClip
//    with an AnimationMixer (?mode=mixer): at each frame's time the mesh is the Python decoder's frame
//    to 1e-6 of the diagonal (float32), and frame 12 renders as the player rendered it. The time to first frame and the display loop's rate
//    (requestAnimationFrame ticks per second over 4 s, renders and animation frames per second, CPU
//    per render) of both are measured and printed, not asserted (one JSON line,
//    "vhma-web-browser: {...}", and web/test-output/browser-result.json).
//
// Skips, saying why, when chromium, the build (web/dist) or the file is absent.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, readdirSync, rmSync, statSync, writeFileSync } from 'node:fs';
import { spawnSync } from 'node:child_process';
import { loadavg, tmpdir } from 'node:os';
import { join } from 'node:path';
import { parseNpy, parseNpz } from '../test/npz.js';
import { chromiumCpu, chromiumPath, dist, launch, serve as serveFiles, tickRate, vectors, web } from './harness.js';

const horse = process.env.VHMA_WEB_FILE || '';
const outDir = join(web, 'test-output');
const python = process.env.VHMA_PYTHON || (existsSync(join(web, '../.venv/bin/python')) ? join(web, '../.venv/bin/python') : 'python3');

const why = !existsSync(chromiumPath) ? `no chromium at ${chromiumPath} (apt-get install chromium)`
  : !existsSync(join(dist, 'vhma-player.js')) ? 'web/dist is not built (npm run build)' : null;

/** dist at /, the vectors at /vectors/, the corpus file at /animation.vhma, an empty WebGL page at /baseline.html */
const serve = () => serveFiles(horse);

const f64 = (b64) => { const b = Buffer.from(b64, 'base64'); return new Float64Array(b.buffer, b.byteOffset, b.length / 8); };

test('every conformance vector decodes in the browser', { skip: why ?? false }, async () => {
  const server = await serve();
  const { context, close } = await launch();
  try {
    const page = await context.newPage();
    const base = `http://127.0.0.1:${server.address().port}/`;
    await page.goto(`${base}index.html?file=none.vhma`);
    const names = readdirSync(vectors).filter((f) => f.endsWith('.vhma')).map((f) => f.slice(0, -5)).sort();
    assert.ok(names.length >= 13);
    for (const name of names) {
      const got = await page.evaluate(async ([base, name]) => {
        const lib = await import(`${base}vhma.min.js`);
        const draco = await lib.loadDracoDecoderFrom(`${base}draco/`);
        const bytes = new Uint8Array(await (await fetch(`${base}vectors/${name}.vhma`)).arrayBuffer());
        const file = await lib.openVhma(bytes, { draco });
        const b64 = (a) => { let s = ''; const u = new Uint8Array(a.buffer, a.byteOffset, a.byteLength); for (let i = 0; i < u.length; i += 8192) s += String.fromCharCode(...u.subarray(i, i + 8192)); return btoa(s); };
        return { frames: b64(await file.frames()), coefficients: b64(file.coefficients()) };
      }, [base, name]);
      const expected = parseNpz(new Uint8Array(readFileSync(join(vectors, `${name}.expected.npz`))));
      const frames = f64(got.frames), coef = f64(got.coefficients);
      assert.equal(frames.length, expected.frames.data.length, name);
      assert.equal(coef.length, expected.coefficients.data.length, name);
      let scale = 0, cerr = 0, ferr = 0;
      for (const v of expected.coefficients.data) scale = Math.max(scale, Math.abs(v));
      expected.coefficients.data.forEach((v, i) => { cerr = Math.max(cerr, Math.abs(coef[i] - v)); });
      expected.frames.data.forEach((v, i) => { ferr = Math.max(ferr, Math.abs(frames[i] - v)); });
      const src = expected.source.data;
      const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
      src.forEach((v, i) => { lo[i % 3] = Math.min(lo[i % 3], v); hi[i % 3] = Math.max(hi[i % 3], v); });
      const diag = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
      assert.ok(cerr <= 1e-12 * scale, `${name}: coefficients differ by ${cerr}`);
      assert.ok(ferr <= 1e-9 * diag, `${name}: frames differ by ${ferr / diag} of the diagonal`);
    }
  } finally {
    await close();
    server.close();
  }
});

test('the example page plays a mesh and a point cloud as AnimationClips (the shaders compile)', { skip: why ?? false }, async () => {
  const server = await serve();
  const { context, close } = await launch({ width: 480, height: 360 });
  try {
    const page = await context.newPage();
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    page.on('console', (msg) => { if (msg.type() === 'error') errors.push(`${msg.text()} (${msg.location().url})`); });
    const base = `http://127.0.0.1:${server.address().port}/`;
    for (const [name, points] of [['tube-low-rank-bcc', false], ['points-trajectory-model', true]]) {
      await page.goto(`${base}index.html?file=vectors/${name}.vhma&mode=mixer`);
      await page.waitForFunction(() => window.vhma.timings.ready || window.vhma.error, null, { timeout: 60000 });
      const got = await page.evaluate(() => ({ error: window.vhma.error, points: window.vhma.mesh.isPoints === true, renders: window.vhma.renders }));
      await page.waitForTimeout(300);
      assert.equal(got.error, null, name);
      assert.equal(got.points, points, name);
      const canvas = await page.evaluate(() => window.vhma.canvasStats());
      assert.ok(canvas.foreground > 0.001, `${name}: nothing drawn: ${JSON.stringify(canvas)}`);
    }
    assert.deepEqual(errors, []);
  } finally {
    await close();
    server.close();
  }
});

const horseWhy = why ?? (!horse ? 'VHMA_WEB_FILE is not set (web/ci.sh sets it when the corpus is present)'
  : !existsSync(horse) ? `${horse} does not exist` : null);

/**
 * The display loop of the page now open, over `ms`: requestAnimationFrame ticks, renders and
 * animation frames shown per second, the main thread's milliseconds per tick, and the chromium
 * processes' CPU milliseconds per render (from /proc: less sensitive to other work than the rates).
 */
async function displayLoop(page, profile, ms) {
  const sample = () => page.evaluate(() => { const s = window.vhma; return [s.ticks, s.renders, s.shown, s.onTime, s.loopMs, performance.now()]; });
  const c0 = chromiumCpu(profile);
  const a = await sample();
  await page.waitForTimeout(ms);
  const b = await sample();
  const c1 = chromiumCpu(profile);
  const seconds = (b[5] - a[5]) / 1000, ticks = b[0] - a[0], renders = Math.max(1, b[1] - a[1]);
  const rate = (k) => +((b[k] - a[k]) / seconds).toFixed(1);
  return {
    display_loop_fps: rate(0), renders_per_s: rate(1), animation_frames_shown_per_s: rate(2),
    ticks_on_time: +((b[3] - a[3]) / Math.max(1, ticks)).toFixed(3), main_thread_js_ms_per_tick: +((b[4] - a[4]) / Math.max(1, ticks)).toFixed(2),
    cpu_ms_per_render: Object.fromEntries(Object.keys(c1).filter((k) => c1[k] - (c0[k] ?? 0) > 0).map((k) => [k, +((c1[k] - (c0[k] ?? 0)) / renders).toFixed(2)])),
    seconds: +seconds.toFixed(2),
    ...(await page.evaluate(() => ({ render_scale: window.vhma.renderScale, mode: window.vhma.mode, material: window.vhma.material, side: window.vhma.side }))),
  };
}

test('the example page plays a corpus file as the Python decoder decodes it', { skip: horseWhy ?? false, timeout: 600000 }, async () => {
  // the Python decoder's frames, the reference
  const tmp = mkdtempSync(join(tmpdir(), 'vhma-web-'));
  const ref = join(tmp, 'frames.npy');
  const py = spawnSync(python, ['-c', 'import sys, numpy as np, vhma; np.save(sys.argv[2], vhma.open(sys.argv[1]).frames())', horse, ref], { encoding: 'utf8' });
  assert.equal(py.status, 0, `the Python decoder failed: ${py.stderr}`);
  const expected = parseNpy(new Uint8Array(readFileSync(ref)));
  rmSync(tmp, { recursive: true, force: true });
  const server = await serve();
  const { context, close, profile } = await launch();
  try {
    const page = await context.newPage();
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    // three.js reports shader errors on the console (the empty WebGL page has no icon: its 404 is no error)
    page.on('console', (msg) => { if (msg.type() === 'error' && !msg.location().url.endsWith('/favicon.ico')) errors.push(`${msg.text()} (${msg.location().url})`); });
    const origin = `http://127.0.0.1:${server.address().port}`;
    await page.goto(`${origin}/baseline.html`);
    await page.waitForTimeout(500);
    const baseline = await tickRate(page, 3000);
    // CPU time of the page's main thread and renderer process (immune to other work on the machine)
    const cdp = await context.newCDPSession(page);
    await cdp.send('Performance.enable');
    const cpu = async () => Object.fromEntries((await cdp.send('Performance.getMetrics')).metrics.map((x) => [x.name, x.value]));
    const cpu0 = await cpu();
    await page.goto(`${origin}/index.html?file=animation.vhma`);
    const first = await page.evaluate(async () => { await window.vhma.firstFrame; return { ...window.vhma.timings, error: window.vhma.error }; });
    const cpu1 = await cpu();
    assert.equal(first.error, null);
    await page.waitForFunction(() => window.vhma.timings.ready, null, { timeout: 300000 });
    const allDecoded = await page.evaluate(() => window.vhma.timings.allDecoded - window.vhma.timings.firstByte);
    // playback once every frame is decoded: the display loop (requestAnimationFrame) over 4 s, after
    // 2.5 s for the dynamic resolution to settle
    await page.waitForTimeout(2500);
    const player = await displayLoop(page, profile, 4000);
    // every decoded frame, pulled from the page as float64 bytes
    const info = await page.evaluate(() => ({ frames: window.vhma.file.nFrames, points: window.vhma.file.nPoints, diagonal: window.vhma.file.header.diagonal }));
    let worst = 0;
    for (let i = 0; i < info.frames; i++) {
      const b64 = await page.evaluate(async (i) => {
        const a = await window.vhma.file.frame(i);
        let s = ''; const u = new Uint8Array(a.buffer);
        for (let k = 0; k < u.length; k += 8192) s += String.fromCharCode(...u.subarray(k, k + 8192));
        return btoa(s);
      }, i);
      const got = f64(b64);
      const off = i * info.points * 3;
      for (let k = 0; k < got.length; k++) worst = Math.max(worst, Math.abs(got[k] - expected.data[off + k]));
    }
    assert.deepEqual(expected.shape, [info.frames, info.points, 3]);
    await page.evaluate(async () => { window.vhma.player.pause(); await window.vhma.player.seek(12); });
    await page.waitForTimeout(200); // paused: back at full resolution
    const canvas = await page.evaluate(() => window.vhma.canvasStats());
    const playerGrey = await page.evaluate(() => window.vhma.canvasGrey(2));
    mkdirSync(outDir, { recursive: true });
    const shot = join(outDir, 'player.png');
    await page.screenshot({ path: shot });

    // the same file as an AnimationClip (morph targets) played by three.js's AnimationMixer
    await page.goto(`${origin}/index.html?file=animation.vhma&mode=mixer`);
    await page.waitForFunction(() => window.vhma.timings.ready || window.vhma.error, null, { timeout: 300000 });
    assert.equal(await page.evaluate(() => window.vhma.error), null);
    await page.waitForTimeout(2500);
    const mixer = await displayLoop(page, profile, 4000);
    // the mixer set to each frame's time: the mesh's vertices (the shader's blend, evaluated by
    // getVertexPosition) against the Python decoder's frame, float32 positions
    let mixerWorst = 0;
    for (let i = 0; i < info.frames; i++) {
      const b64 = await page.evaluate((i) => {
        const { mixer, mesh, player, action } = window.vhma;
        action.paused = true;
        action.time = i / player.fps;
        mixer.update(0);
        const v = mesh.position.clone();
        const a = new Float64Array(3 * player.file.nPoints);
        for (let k = 0; k < player.file.nPoints; k++) { mesh.getVertexPosition(k, v); a[3 * k] = v.x; a[3 * k + 1] = v.y; a[3 * k + 2] = v.z; }
        let s = ''; const u = new Uint8Array(a.buffer);
        for (let k = 0; k < u.length; k += 8192) s += String.fromCharCode(...u.subarray(k, k + 8192));
        return btoa(s);
      }, i);
      const got = f64(b64);
      const off = i * info.points * 3;
      for (let k = 0; k < got.length; k++) mixerWorst = Math.max(mixerWorst, Math.abs(got[k] - expected.data[off + k]));
    }
    // frame 12 again, as the player showed it: the same picture (the shader's positions and normals)
    await page.evaluate(() => { const { mixer, player, action } = window.vhma; action.time = 12 / player.fps; mixer.update(0); });
    await page.waitForTimeout(200);
    const mixerGrey = await page.evaluate(() => window.vhma.canvasGrey(2));
    assert.equal(mixerGrey.grey.length, playerGrey.grey.length);
    let greySum = 0, greyOff = 0;
    mixerGrey.grey.forEach((g, k) => { const d = Math.abs(g - playerGrey.grey[k]); greySum += d; if (d > 16) greyOff++; });
    const pictureDiff = { mean_grey_difference: +(greySum / mixerGrey.grey.length).toFixed(4), pixels_off_by_more_than_16: greyOff, pixels: mixerGrey.grey.length };
    const mixerCanvas = await page.evaluate(() => window.vhma.canvasStats());
    const mixerShot = join(outDir, 'player-mixer.png');
    await page.screenshot({ path: mixerShot });

    const result = {
      file: horse, bytes: statSync(horse).size, frames: info.frames, points: info.points,
      first_frame_ms_from_first_byte: +(first.firstFrame - first.firstByte).toFixed(1),
      first_frame_ms_from_navigation: +first.firstFrame.toFixed(1),
      first_frame_main_thread_cpu_ms_from_navigation: +((cpu1.ThreadTime - cpu0.ThreadTime) * 1000).toFixed(1),
      first_frame_renderer_process_cpu_ms_from_navigation: +((cpu1.ProcessTime - cpu0.ProcessTime) * 1000).toFixed(1),
      header_ms_from_first_byte: +(first.headerReady - first.firstByte).toFixed(1),
      all_decoded_ms_from_first_byte: +allDecoded.toFixed(1),
      animation_fps: await page.evaluate(() => window.vhma.file.fps),
      display_loop_fps: player.display_loop_fps,
      playback: player, mixer_playback: mixer,
      baseline_webgl_display_loop_fps: baseline,
      gl_renderer: await page.evaluate(() => window.vhma.glRenderer),
      load_average: loadavg().map((x) => +x.toFixed(2)),
      max_deviation_vs_python_in_diagonals: worst / info.diagonal,
      mixer_max_deviation_vs_python_in_diagonals: mixerWorst / info.diagonal,
      canvas, mixer_canvas: mixerCanvas, mixer_vs_player_frame_12: pictureDiff, screenshot: shot, mixer_screenshot: mixerShot,
    };
    console.log(`vhma-web-browser: ${JSON.stringify(result)}`);
    writeFileSync(join(outDir, 'browser-result.json'), JSON.stringify(result, null, 2));
    assert.deepEqual(errors, []);
    assert.ok(worst <= 1e-9 * info.diagonal, `decoded frames differ from Python's by ${worst / info.diagonal} of the diagonal`);
    assert.ok(mixerWorst <= 1e-6 * info.diagonal, `the mixer's frames differ from Python's by ${mixerWorst / info.diagonal} of the diagonal`);
    assert.ok(pictureDiff.mean_grey_difference < 0.5 && pictureDiff.pixels_off_by_more_than_16 < 0.001 * pictureDiff.pixels,
      `the mixer draws frame 12 unlike the player: ${JSON.stringify(pictureDiff)}`);
    for (const c of [canvas, mixerCanvas]) assert.ok(c.foreground > 0.01 && c.colours > 50, `the canvas looks blank: ${JSON.stringify(c)}`);
    for (const f of [shot, mixerShot]) assert.ok(statSync(f).size > 5000, `${f}: the screenshot is suspiciously small`);
  } finally {
    await close();
    server.close();
  }
});
