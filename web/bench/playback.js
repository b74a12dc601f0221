// The example page's display loop in headless chromium, once every frame is decoded: requestAnimationFrame
// callbacks per second, renders per second, animation frames shown per second and the main thread's
// milliseconds per tick, for each page query given (default: the page as it is).
//   node bench/playback.js FILE.vhma ['adaptive=0&scale=1' ...] [--seconds 4] [--repeat N] [--dist DIR ...] [--threads]
//
// --dist serves another build of the page (e.g. an older commit's web/dist), several --dist: each
// query on each build in turn, so that the builds see the same load.
// --threads: the CPU per render per chromium thread (the 8 busiest), not per process.
// Needs a build (npm run build) and chromium. Prints one JSON line per query, and the empty WebGL
// page's rate (the most the browser reaches here) first.
import { serve, launch, tickRate, chromiumCpu } from '../browser-test/harness.js';

const args = process.argv.slice(2);
const opt = (name, dflt) => { const k = args.indexOf(`--${name}`); if (k < 0) return dflt; const v = args[k + 1]; args.splice(k, 2); return v; };
const seconds = Number(opt('seconds', '4'));
const repeat = Number(opt('repeat', '1'));
const k0 = args.indexOf('--threads'), threads = k0 >= 0;
if (threads) args.splice(k0, 1);
const dists = [];
for (let d; (d = opt('dist', null));) dists.push(d);
const width = Number(opt('width', '960')), height = Number(opt('height', '640'));
const [file, ...queries] = args;
if (!file) {
  console.error('usage: node bench/playback.js FILE.vhma [QUERY ...] [--seconds S] [--repeat N] [--dist DIR ...] [--threads] [--width W --height H]');
  process.exit(2);
}
const servers = await Promise.all((dists.length ? dists : [undefined]).map((d) => serve(file, d)));
const { context, close, profile } = await launch({ width, height });
try {
  const page = await context.newPage();
  page.on('pageerror', (e) => console.error(`page error: ${e.message}`));
  await page.goto(`http://127.0.0.1:${servers[0].address().port}/baseline.html`);
  await page.waitForTimeout(500);
  {
    const c0 = chromiumCpu(profile), t0 = await page.evaluate(() => window.ticks);
    const rate = await tickRate(page, seconds * 1000);
    const c1 = chromiumCpu(profile), n = Math.max(1, (await page.evaluate(() => window.ticks)) - t0);
    const cpu = Object.fromEntries(Object.keys(c1).map((k) => [k, +((c1[k] - (c0[k] ?? 0)) / n).toFixed(2)]));
    console.log(JSON.stringify({ page: 'empty WebGL', display_loop_per_s: rate, cpu_ms_per_render: cpu }));
  }
  for (const q of Array(repeat).fill(queries.length ? queries : ['']).flat()) for (const [d, server] of servers.entries()) {
    await page.goto(`http://127.0.0.1:${server.address().port}/index.html?file=animation.vhma${q ? `&${q}` : ''}`);
    // (ready: once every frame is decoded and, with mode=mixer, the mixer set up; older pages: allDecoded)
    await page.waitForFunction(() => window.vhma.timings.ready || window.vhma.error || (window.vhma.timings.allDecoded && window.vhma.mode !== 'mixer'), null, { timeout: 300000 });
    await page.waitForTimeout(2500); // the dynamic resolution settles
    const sample = () => page.evaluate(() => { const s = window.vhma; return [s.ticks, s.renders, s.shown, s.loopMs, s.renderMs, performance.now()]; });
    const c0 = chromiumCpu(profile, threads);
    const a = await sample();
    await page.waitForTimeout(seconds * 1000);
    const b = await sample();
    const c1 = chromiumCpu(profile, threads);
    const renders = Math.max(1, b[1] - a[1]);
    const cpu = Object.fromEntries(Object.keys(c1).map((k) => [k, +((c1[k] - (c0[k] ?? 0)) / renders).toFixed(2)]).filter(([, v]) => v >= 0.05)
      .sort((x, y) => y[1] - x[1]).slice(0, threads ? 8 : undefined));
    const dt = (b[5] - a[5]) / 1000, n = b[0] - a[0];
    const s = await page.evaluate(() => ({ error: window.vhma.error, scale: window.vhma.renderScale, material: window.vhma.material, side: window.vhma.side, mode: window.vhma.mode }));
    console.log(JSON.stringify({
      ...(dists.length ? { dist: dists[d] } : {}), query: q, display_loop_per_s: +(n / dt).toFixed(1), renders_per_s: +((b[1] - a[1]) / dt).toFixed(1),
      animation_frames_shown_per_s: +((b[2] - a[2]) / dt).toFixed(1), loop_ms_per_tick: +((b[3] - a[3]) / n).toFixed(2),
      render_call_ms: +((b[4] - a[4]) / renders).toFixed(2), cpu_ms_per_render: cpu, ...s,
    }));
  }
} finally {
  await close();
  for (const server of servers) server.close();
}
