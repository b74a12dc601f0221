// Where the display loop's time goes: a chromium trace of the example page while it plays (every frame
// decoded), summed per process/thread and per top-level event name (milliseconds per second of trace).
//   node bench/trace.js FILE.vhma [QUERY] [--seconds 3] [--out trace.json]
import { writeFileSync } from 'node:fs';
import { serve, launch } from '../browser-test/harness.js';

const args = process.argv.slice(2);
const opt = (name, dflt) => { const k = args.indexOf(`--${name}`); if (k < 0) return dflt; const v = args[k + 1]; args.splice(k, 2); return v; };
const seconds = Number(opt('seconds', '3'));
const out = opt('out', '');
const [file, query = ''] = args;
const server = await serve(file);
const { context, close } = await launch();
try {
  const page = await context.newPage();
  await page.goto(`http://127.0.0.1:${server.address().port}/index.html?file=animation.vhma${query ? `&${query}` : ''}`);
  await page.waitForFunction(() => window.vhma.timings.ready || window.vhma.error, null, { timeout: 300000 });
  await page.waitForTimeout(2500);
  const cdp = await context.newCDPSession(page);
  const events = [];
  cdp.on('Tracing.dataCollected', (e) => events.push(...e.value));
  const done = new Promise((r) => cdp.once('Tracing.tracingComplete', r));
  await cdp.send('Tracing.start', { categories: process.env.TRACE_CATEGORIES || 'devtools.timeline,disabled-by-default-devtools.timeline,gpu,viz,cc,blink,v8,toplevel', transferMode: 'ReportEvents' });
  await page.waitForTimeout(seconds * 1000);
  await cdp.send('Tracing.end');
  await done;
  if (out) writeFileSync(out, JSON.stringify(events));
  const names = {};
  for (const e of events) if (e.ph === 'M' && e.name === 'thread_name') names[`${e.pid}/${e.tid}`] = e.args.name;
  for (const e of events) if (e.ph === 'M' && e.name === 'process_name') names[`${e.pid}`] = e.args.name;
  // complete events (X) nested per thread: count only those not inside another of the same thread
  const byThread = {};
  for (const e of events) if (e.ph === 'X' && e.dur) (byThread[`${e.pid}/${e.tid}`] ??= []).push(e);
  const report = {};
  for (const [key, list] of Object.entries(byThread)) {
    list.sort((a, b) => a.ts - b.ts || b.dur - a.dur);
    let end = -Infinity;
    const sums = {};
    let total = 0;
    for (const e of list) {
      if (e.ts >= end) { sums[e.name] = (sums[e.name] ?? 0) + e.dur; total += e.dur; end = e.ts + e.dur; }
    }
    const top = Object.entries(sums).sort((a, b) => b[1] - a[1]).slice(0, 6).map(([n, d]) => `${n} ${(d / 1000 / seconds).toFixed(1)}`);
    const [pid] = key.split('/');
    if (total / 1000 / seconds > 5) report[`${names[pid] ?? pid} / ${names[key] ?? key}`] = { busy_ms_per_s: +(total / 1000 / seconds).toFixed(1), top };
  }
  console.log(JSON.stringify(report, null, 1));
} finally {
  await close();
  server.close();
}
