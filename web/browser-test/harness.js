// What the browser test and the playback benchmark share: a static server on 127.0.0.1 and Debian's
// chromium launched headless by playwright-core (nothing downloaded).
import { createServer } from 'node:http';
import { existsSync, mkdtempSync, readFileSync, readdirSync, rmSync, statSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { extname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

export const web = fileURLToPath(new URL('..', import.meta.url));
export const dist = join(web, 'dist');
export const vectors = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
export const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';

const TYPES = { '.html': 'text/html', '.js': 'text/javascript', '.wasm': 'application/wasm', '.vhma': 'application/octet-stream', '.json': 'application/json' };

/** The display loop of an empty WebGL page of the same size: what the browser reaches at all. */
const BASELINE = '<!doctype html><body style="margin:0"><canvas id=c style="width:100vw;height:100vh;display:block"></canvas><script>' +
  'const c=document.getElementById("c");c.width=innerWidth;c.height=innerHeight;const g=c.getContext("webgl2");window.ticks=0;' +
  'function f(){g.clearColor(Math.random(),.2,.3,1);g.clear(g.COLOR_BUFFER_BIT);window.ticks++;requestAnimationFrame(f)}requestAnimationFrame(f)</script>';

/**
 * A static server on 127.0.0.1: dist at /, the vectors at /vectors/, `animation` (a file path) at
 * /animation.vhma, an empty WebGL page at /baseline.html.
 * @param {string} [animation]
 * @param {string} [root] the folder served at / (default web/dist)
 * @returns {Promise<import('node:http').Server>}
 */
export function serve(animation = '', root = dist) {
  const server = createServer((req, res) => {
    const path = decodeURIComponent(new URL(req.url, 'http://x').pathname);
    let file = null;
    if (path === '/animation.vhma' && animation) file = animation;
    else if (path === '/baseline.html') {
      res.writeHead(200, { 'Content-Type': 'text/html' }).end(BASELINE);
      return;
    } else if (path.startsWith('/vectors/')) file = join(vectors, path.slice(9));
    else file = join(root, path === '/' ? 'index.html' : path.slice(1));
    if (!file || file.includes('..') || !existsSync(file) || !statSync(file).isFile()) {
      res.writeHead(404).end();
      return;
    }
    const body = readFileSync(file);
    res.writeHead(200, { 'Content-Type': TYPES[extname(file)] ?? 'application/octet-stream', 'Content-Length': body.length }).end(body);
  });
  return new Promise((resolve) => server.listen(0, '127.0.0.1', () => resolve(server)));
}

/**
 * Headless chromium with a fresh profile. `--disable-gpu` (WebGL on SwiftShader, software
 * compositing) unless VHMA_CHROMIUM_ARGS gives other flags (space-separated; '' for none).
 * @param {{width?: number, height?: number}} [size] the viewport (default 960 x 640)
 */
export async function launch({ width = 960, height = 640 } = {}) {
  const { chromium } = await import('playwright-core');
  const profile = mkdtempSync(join(tmpdir(), 'vhma-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath,
    headless: true,
    viewport: { width, height },
    args: ['--headless', '--no-sandbox', ...(process.env.VHMA_CHROMIUM_ARGS ?? '--disable-gpu').split(' ').filter(Boolean), '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
  return { context, profile, close: async () => { await context.close(); rmSync(profile, { recursive: true, force: true }); } };
}

/**
 * The display loop's rate of a page: requestAnimationFrame callbacks per second over `ms`, counted
 * by `window[counter]`.
 * @param {import('playwright-core').Page} page
 * @param {number} ms
 * @param {string} [expr] an expression giving the tick count
 */
export async function tickRate(page, ms, expr = 'window.ticks') {
  const sample = () => page.evaluate((e) => [eval(e), performance.now()], expr);
  const a = await sample();
  await page.waitForTimeout(ms);
  const b = await sample();
  return +((b[0] - a[0]) / ((b[1] - a[1]) / 1000)).toFixed(1);
}

/**
 * CPU milliseconds (user + system) used so far by the chromium launched with `profile`, per process
 * type (browser, renderer, gpu-process, utility...), from /proc (Linux; {} elsewhere). Less
 * sensitive than frame rates to other work on the machine.
 * With `threads`, per process type and thread name (`gpu-process:Thread<00>`: SwiftShader's workers).
 * @param {string} profile
 * @param {boolean} [threads]
 * @returns {Record<string, number>}
 */
export function chromiumCpu(profile, threads = false) {
  const out = {};
  let pids;
  try { pids = readdirSync('/proc').filter((d) => /^\d+$/.test(d)); } catch { return out; }
  const tick = 1000 / 100; // USER_HZ
  const info = new Map();
  for (const pid of pids) {
    try {
      const stat = readFileSync(`/proc/${pid}/stat`, 'utf8');
      const f = stat.slice(stat.lastIndexOf(')') + 2).split(' ');
      const cmd = readFileSync(`/proc/${pid}/cmdline`, 'utf8').split(/[\0 ]/);
      info.set(pid, { ppid: f[1], cpu: (Number(f[11]) + Number(f[12])) * tick, cmd });
    } catch { /* gone */ }
  }
  const root = [...info].find(([, v]) => v.cmd.some((a) => a.includes(profile)) && !v.cmd.some((a) => a.startsWith('--type=')));
  if (!root) return out;
  const ours = new Set([root[0]]);
  for (let grew = true; grew;) {
    grew = false;
    for (const [pid, v] of info) if (!ours.has(pid) && ours.has(v.ppid)) { ours.add(pid); grew = true; }
  }
  for (const pid of ours) {
    const v = info.get(pid);
    const type = (v.cmd.find((a) => a.startsWith('--type=')) ?? '--type=browser').slice(7);
    if (!threads) {
      out[type] = (out[type] ?? 0) + v.cpu;
      continue;
    }
    let tids = [];
    try { tids = readdirSync(`/proc/${pid}/task`); } catch { /* gone */ }
    for (const tid of tids) {
      try {
        const stat = readFileSync(`/proc/${pid}/task/${tid}/stat`, 'utf8');
        const name = `${type}:${stat.slice(stat.indexOf('(') + 1, stat.lastIndexOf(')'))}`;
        const f = stat.slice(stat.lastIndexOf(')') + 2).split(' ');
        out[name] = (out[name] ?? 0) + (Number(f[11]) + Number(f[12])) * tick;
      } catch { /* gone */ }
    }
  }
  return out;
}
