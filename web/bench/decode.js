// Decode a .vhma file in Node and print the CPU time of each stage (milliseconds of this process's
// user + system time, less sensitive than wall time to other work on the machine), as JSON.
//   node bench/decode.js FILE.vhma [repeats]
import { readFileSync } from 'node:fs';
import { openVhma } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';

const [path, repeats = '3'] = process.argv.slice(2);
if (!path) {
  console.error('usage: node bench/decode.js FILE.vhma [repeats]');
  process.exit(2);
}
const bytes = new Uint8Array(readFileSync(path));
const draco = await loadDracoDecoder();
const cpu = () => { const u = process.cpuUsage(); return (u.user + u.system) / 1000; };
const runs = [];
for (let r = 0; r < Number(repeats); r++) {
  const c0 = cpu(), w0 = performance.now();
  const file = await openVhma(bytes, { draco });
  const c1 = cpu();
  await file.frame(0); // the basis, then frame 0 (made with the basis rows)
  const c3 = cpu(), w3 = performance.now();
  await file.frames();
  const c4 = cpu();
  runs.push({ parse: c1 - c0, basisAndFrame0: c3 - c1, firstFrameCpu: c3 - c0, firstFrameWall: w3 - w0, allFramesAfter: c4 - c3 });
}
const best = Object.fromEntries(Object.keys(runs[0]).map((k) => [k, +Math.min(...runs.map((x) => x[k])).toFixed(1)]));
console.log(JSON.stringify({ file: path, bytes: bytes.length, cpu_ms_best_of: runs.length, ...best }));
