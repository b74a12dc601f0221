// Time to first frame of the example page in headless chromium: a fresh browser (cold caches, as in
// the browser test) per run, the page's timings from the file's first byte, the page's `vhma:` timing
// measures (performance.measure: where the time went, per stage), the CPU the chromium processes used
// from navigation to the first frame (from /proc: renderer = the page's main thread and its workers)
// and the load average.
//   node bench/firstframe.js FILE.vhma [QUERY ...] [--repeat N] [--dist DIR ...] [--trace OUT.json] [--threads]
//
// Several --dist (builds, e.g. an older commit's web/dist): each run goes through every build in
// turn, so that they see the same load. --trace: a chromium trace (the first run of the first build)
// written to OUT.json, and its busy time per thread up to the first frame printed. --threads: the CPU
// per chromium thread (DedicatedWorker threads: the basis workers).
import { writeFileSync } from 'node:fs';
import { loadavg } from 'node:os';
import { serve, launch, chromiumCpu } from '../browser-test/harness.js';

const args = process.argv.slice(2);
const opt = (name, dflt) => { const k = args.indexOf(`--${name}`); if (k < 0) return dflt; const v = args[k + 1]; args.splice(k, 2); return v; };
const repeat = Number(opt('repeat', '3'));
const traceOut = opt('trace', '');
const k0 = args.indexOf('--threads'), threads = k0 >= 0;
if (threads) args.splice(k0, 1);
const dists = [];
for (let d; (d = opt('dist', null));) dists.push(d);
const [file, ...queries] = args;
if (!file) {
  console.error('usage: node bench/firstframe.js FILE.vhma [QUERY ...] [--repeat N] [--dist DIR ...] [--trace OUT.json]');
  process.exit(2);
}
const servers = await Promise.all((dists.length ? dists : [undefined]).map((d) => serve(file, d)));
const results = [];
try {
  for (let r = 0; r < repeat; r++) {
    for (const q of queries.length ? queries : ['']) {
      for (const [d, server] of servers.entries()) {
        const { context, close, profile } = await launch();
        try {
          const page = await context.newPage();
          page.on('pageerror', (e) => console.error(`page error: ${e.message}`));
          const trace = traceOut && r === 0 && d === 0 && q === (queries[0] ?? '');
          let cdp = null;
          const events = [];
          if (trace) {
            cdp = await context.newCDPSession(page);
            cdp.on('Tracing.dataCollected', (e) => events.push(...e.value));
            await cdp.send('Tracing.start', {
              categories: 'devtools.timeline,disabled-by-default-devtools.timeline,blink.user_timing,v8,v8.execute,toplevel,loading,disabled-by-default-v8.compile',
              transferMode: 'ReportEvents',
            });
          }
          const load0 = loadavg()[0];
          const c0 = chromiumCpu(profile, threads);
          await page.goto(`http://127.0.0.1:${server.address().port}/index.html?file=animation.vhma${q ? `&${q}` : ''}`);
          const t = await page.evaluate(async () => {
            await window.vhma.firstFrame;
            const s = window.vhma;
            const measures = {};
            for (const e of performance.getEntriesByType('measure')) if (e.name.startsWith('vhma:')) measures[e.name.slice(5)] = +(e.startTime - s.timings.firstByte).toFixed(1) + '+' + e.duration.toFixed(1);
            return { ...s.timings, error: s.error, measures, workers: s.file?._shardsReady ? (await s.file._shardsReady).ms.map((x) => +x.toFixed(1)) : null };
          });
          const c1 = chromiumCpu(profile, threads);
          const row = {
            ...(dists.length ? { dist: dists[d] } : {}), query: q, error: t.error,
            first_frame_ms_from_first_byte: +(t.firstFrame - t.firstByte).toFixed(1),
            header_ms_from_first_byte: +(t.headerReady - t.firstByte).toFixed(1),
            first_byte_ms_from_navigation: +t.firstByte.toFixed(1),
            cpu_ms_navigation_to_first_frame: Object.fromEntries(Object.keys(c1).map((k) => [k, Math.round(c1[k] - (c0[k] ?? 0))]).filter(([, v]) => v > 0)),
            load_average: [+load0.toFixed(2), +loadavg()[0].toFixed(2)],
            measures_ms_from_first_byte: t.measures,
            ...(t.workers ? { basis_ms_in_each_worker: t.workers } : {}),
          };
          if (trace) {
            const done = new Promise((res) => cdp.once('Tracing.tracingComplete', res));
            await cdp.send('Tracing.end');
            await done;
            writeFileSync(traceOut, JSON.stringify(events));
            row.trace = { file: traceOut, busy_ms_per_thread: busy(events) };
          }
          console.log(JSON.stringify(row));
          results.push(row);
        } finally {
          await close();
        }
      }
    }
  }
} finally {
  for (const server of servers) server.close();
}
const groups = {};
for (const r of results) (groups[`${r.dist ?? ''} ${r.query}`] ??= []).push(r.first_frame_ms_from_first_byte);
for (const [k, v] of Object.entries(groups)) console.log(JSON.stringify({ build_query: k.trim(), first_frame_ms: v, max: Math.max(...v) }));

/** Busy milliseconds per thread (top-level complete events, not nested) and the top events of each. */
function busy(events) {
  const names = {};
  for (const e of events) if (e.ph === 'M' && e.name === 'thread_name') names[`${e.pid}/${e.tid}`] = e.args.name;
  const byThread = {};
  for (const e of events) if (e.ph === 'X' && e.dur) (byThread[`${e.pid}/${e.tid}`] ??= []).push(e);
  const out = {};
  for (const [key, list] of Object.entries(byThread)) {
    list.sort((a, b) => a.ts - b.ts || b.dur - a.dur);
    let end = -Infinity, total = 0;
    const sums = {};
    for (const e of list) if (e.ts >= end) { sums[e.name] = (sums[e.name] ?? 0) + e.dur; total += e.dur; end = e.ts + e.dur; }
    if (total > 20000) out[names[key] ?? key] = { ms: Math.round(total / 1000), top: Object.entries(sums).sort((a, b) => b[1] - a[1]).slice(0, 4).map(([n, v]) => `${n} ${Math.round(v / 1000)}`) };
  }
  return out;
}
