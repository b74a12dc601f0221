// Builds the browser assets into dist/: the example player page (three.js + VhmaLoader), the basis
// worker, the decoder alone (for its size), and three.js's Draco decoder next to them.
import { build } from 'esbuild';
import { copyFileSync, mkdirSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { gzipSync } from 'node:zlib';
import { fileURLToPath } from 'node:url';

const root = fileURLToPath(new URL('..', import.meta.url));
const dist = `${root}dist/`;
rmSync(dist, { recursive: true, force: true });
mkdirSync(`${dist}draco`, { recursive: true });
const common = { bundle: true, minify: true, format: 'esm', platform: 'browser', target: 'es2020', legalComments: 'none', logLevel: 'warning' };
await build({ ...common, entryPoints: [`${root}example/main.js`], outfile: `${dist}vhma-player.js` });
await build({ ...common, entryPoints: [`${root}src/basis-worker.js`], outfile: `${dist}vhma-basis-worker.js` });
await build({ ...common, entryPoints: [`${root}src/browser/index.js`], outfile: `${dist}vhma.min.js` });
await build({ ...common, entryPoints: [`${root}src/three/VhmaLoader.js`], outfile: `${dist}vhma-three-loader.min.js`, external: ['three'] });
copyFileSync(`${root}example/index.html`, `${dist}index.html`);
for (const f of ['draco_wasm_wrapper.js', 'draco_decoder.wasm']) {
  copyFileSync(`${root}node_modules/three/examples/jsm/libs/draco/${f}`, `${dist}draco/${f}`);
}
const sizes = {};
for (const f of ['vhma.min.js', 'vhma-three-loader.min.js', 'vhma-basis-worker.js', 'vhma-player.js', 'draco/draco_wasm_wrapper.js', 'draco/draco_decoder.wasm']) {
  const b = readFileSync(`${dist}${f}`);
  sizes[f] = { bytes: b.length, gzip: gzipSync(b, { level: 9 }).length };
}
writeFileSync(`${dist}sizes.json`, JSON.stringify(sizes, null, 2));
for (const [f, s] of Object.entries(sizes)) console.log(`${f.padEnd(28)} ${String(s.bytes).padStart(8)} bytes, ${String(s.gzip).padStart(7)} gzipped`);
