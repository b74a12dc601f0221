// The web player in a real browser: Debian's chromium driven by playwright-core (nothing downloaded).
//
// 1. Every conformance vector decodes in the page (the bundled decoder, three.js's Draco wasm) to its
//    expected frames and coefficients.
// 2. With VHMA_WEB_FILE (a .vhma file; web/ci.sh encodes horse-gallop at 0.05% from the corpus into
//    it), the example page plays it: decoded frames pulled from the page equal the Python decoder's to
//    1e-9 of the diagonal, the screenshot is not blank, and the time to first frame and the playback
//    rate are measured and printed (one JSON line, "vhma-web-browser: {...}").
//
// Skips, saying why, when chromium, the build (web/dist) or the file is absent.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { createServer } from 'node:http';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, readdirSync, rmSync, statSync, writeFileSync } from 'node:fs';
import { spawnSync } from 'node:child_process';
import { loadavg, tmpdir } from 'node:os';
import { extname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { parseNpy, parseNpz } from '../test/npz.js';

const web = fileURLToPath(new URL('..', import.meta.url));
const dist = join(web, 'dist');
const vectors = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
const horse = process.env.VHMA_WEB_FILE || '';
const outDir = join(web, 'test-output');
const python = process.env.VHMA_PYTHON || (existsSync(join(web, '../.venv/bin/python')) ? join(web, '../.venv/bin/python') : 'python3');

const why = !existsSync(chromiumPath) ? `no chromium at ${chromiumPath} (apt-get install chromium)`
  : !existsSync(join(dist, 'vhma-player.js')) ? 'web/dist is not built (npm run build)' : null;

const TYPES = { '.html': 'text/html', '.js': 'text/javascript', '.wasm': 'application/wasm', '.vhma': 'application/octet-stream', '.json': 'application/json' };

/** A static server on 127.0.0.1: dist at /, the vectors at /vectors/, the file at /animation.vhma. */
function serve() {
  const server = createServer((req, res) => {
    const path = decodeURIComponent(new URL(req.url, 'http://x').pathname);
    let file = null;
    if (path === '/animation.vhma' && horse) file = horse;
    else if (path === '/baseline.html') {
      // the display loop of an empty WebGL page of the same size: what the browser reaches at all
      const html = '<!doctype html><body style="margin:0"><canvas id=c style="width:100vw;height:100vh;display:block"></canvas><script>' +
        'const c=document.getElementById("c");c.width=innerWidth;c.height=innerHeight;const g=c.getContext("webgl2");window.ticks=0;' +
        'function f(){g.clearColor(Math.random(),.2,.3,1);g.clear(g.COLOR_BUFFER_BIT);window.ticks++;requestAnimationFrame(f)}requestAnimationFrame(f)</script>';
      res.writeHead(200, { 'Content-Type': 'text/html' }).end(html);
      return;
    } else if (path.startsWith('/vectors/')) file = join(vectors, path.slice(9));
    else file = join(dist, path === '/' ? 'index.html' : path.slice(1));
    if (!file || file.includes('..') || !existsSync(file) || !statSync(file).isFile()) {
      res.writeHead(404).end();
      return;
    }
    const body = readFileSync(file);
    res.writeHead(200, { 'Content-Type': TYPES[extname(file)] ?? 'application/octet-stream', 'Content-Length': body.length }).end(body);
  });
  return new Promise((resolve) => server.listen(0, '127.0.0.1', () => resolve(server)));
}

async function launch() {
  const { chromium } = await import('playwright-core');
  const profile = mkdtempSync(join(tmpdir(), 'vhma-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath,
    headless: true,
    viewport: { width: 960, height: 640 },
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
  return { context, close: async () => { await context.close(); rmSync(profile, { recursive: true, force: true }); } };
}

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

const horseWhy = why ?? (!horse ? 'VHMA_WEB_FILE is not set (web/ci.sh sets it when the corpus is present)'
  : !existsSync(horse) ? `${horse} does not exist` : null);

test('the example page plays a corpus file as the Python decoder decodes it', { skip: horseWhy ?? false, timeout: 600000 }, async () => {
  // the Python decoder's frames, the reference
  const tmp = mkdtempSync(join(tmpdir(), 'vhma-web-'));
  const ref = join(tmp, 'frames.npy');
  const py = spawnSync(python, ['-c', 'import sys, numpy as np, vhma; np.save(sys.argv[2], vhma.open(sys.argv[1]).frames())', horse, ref], { encoding: 'utf8' });
  assert.equal(py.status, 0, `the Python decoder failed: ${py.stderr}`);
  const expected = parseNpy(new Uint8Array(readFileSync(ref)));
  rmSync(tmp, { recursive: true, force: true });
  const server = await serve();
  const { context, close } = await launch();
  try {
    const page = await context.newPage();
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    const origin = `http://127.0.0.1:${server.address().port}`;
    await page.goto(`${origin}/baseline.html`);
    await page.waitForTimeout(500);
    const b0 = await page.evaluate(() => [window.ticks, performance.now()]);
    await page.waitForTimeout(3000);
    const b1 = await page.evaluate(() => [window.ticks, performance.now()]);
    const baseline = +((b1[0] - b0[0]) / ((b1[1] - b0[1]) / 1000)).toFixed(1);
    // CPU time of the page's main thread and renderer process (immune to other work on the machine)
    const cdp = await context.newCDPSession(page);
    await cdp.send('Performance.enable');
    const cpu = async () => Object.fromEntries((await cdp.send('Performance.getMetrics')).metrics.map((x) => [x.name, x.value]));
    const cpu0 = await cpu();
    await page.goto(`${origin}/index.html?file=animation.vhma`);
    const first = await page.evaluate(async () => { await window.vhma.firstFrame; return { ...window.vhma.timings, error: window.vhma.error }; });
    const cpu1 = await cpu();
    assert.equal(first.error, null);
    await page.waitForFunction(() => window.vhma.timings.allDecoded, null, { timeout: 300000 });
    // playback once every frame is decoded: display-loop ticks, renders and animation frames shown per second
    const sample = () => page.evaluate(() => [window.vhma.ticks, window.vhma.renders, window.vhma.shown, performance.now()]);
    await page.waitForTimeout(2500); // let the dynamic resolution settle
    const r0 = await sample();
    await page.waitForTimeout(4000);
    const r1 = await sample();
    const seconds = (r1[3] - r0[3]) / 1000;
    const rate = (k) => +((r1[k] - r0[k]) / seconds).toFixed(1);
    const renderScale = await page.evaluate(() => window.vhma.renderScale);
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
    mkdirSync(outDir, { recursive: true });
    const shot = join(outDir, 'player.png');
    await page.screenshot({ path: shot });
    const result = {
      file: horse, bytes: statSync(horse).size, frames: info.frames, points: info.points,
      first_frame_ms_from_first_byte: +(first.firstFrame - first.firstByte).toFixed(1),
      first_frame_ms_from_navigation: +first.firstFrame.toFixed(1),
      first_frame_main_thread_cpu_ms_from_navigation: +((cpu1.ThreadTime - cpu0.ThreadTime) * 1000).toFixed(1),
      first_frame_renderer_process_cpu_ms_from_navigation: +((cpu1.ProcessTime - cpu0.ProcessTime) * 1000).toFixed(1),
      header_ms_from_first_byte: +(first.headerReady - first.firstByte).toFixed(1),
      all_decoded_ms_from_first_byte: +(await page.evaluate(() => window.vhma.timings.allDecoded - window.vhma.timings.firstByte)).toFixed(1),
      display_loop_per_s: rate(0), renders_per_s: rate(1), animation_frames_shown_per_s: rate(2), animation_fps: await page.evaluate(() => window.vhma.file.fps),
      gl_renderer: await page.evaluate(() => window.vhma.glRenderer), material: await page.evaluate(() => window.vhma.material),
      baseline_webgl_display_loop_per_s: baseline, render_scale_while_playing: renderScale,
      load_average: loadavg().map((x) => +x.toFixed(2)),
      max_deviation_vs_python_in_diagonals: worst / info.diagonal, canvas, screenshot: shot,
    };
    console.log(`vhma-web-browser: ${JSON.stringify(result)}`);
    writeFileSync(join(outDir, 'browser-result.json'), JSON.stringify(result, null, 2));
    assert.deepEqual(errors, []);
    assert.ok(worst <= 1e-9 * info.diagonal, `decoded frames differ from Python's by ${worst / info.diagonal} of the diagonal`);
    assert.ok(canvas.foreground > 0.01 && canvas.colours > 50, `the canvas looks blank: ${JSON.stringify(canvas)}`);
    assert.ok(statSync(shot).size > 5000, 'the screenshot is suspiciously small');
  } finally {
    await close();
    server.close();
  }
});
