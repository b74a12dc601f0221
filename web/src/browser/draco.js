/**
 * The Draco decoder module in a browser: three.js's `draco_wasm_wrapper.js` and
 * `draco_decoder.wasm` (copied next to the bundle by the build), loaded once.
 * @module browser/draco
 */

import { measure, now } from '../marks.js';

const cache = new Map();

/**
 * @param {string} path folder (URL) holding draco_wasm_wrapper.js and draco_decoder.wasm, ending in '/'
 * @returns {Promise<any>} the Draco decoder module
 */
export function loadDracoDecoderFrom(path) {
  if (!cache.has(path)) {
    cache.set(path, (async () => {
      const t = now();
      const [js, wasm] = await Promise.all([
        fetch(`${path}draco_wasm_wrapper.js`).then((r) => { if (!r.ok) throw new Error(`cannot load ${r.url}`); return r.text(); }),
        fetch(`${path}draco_decoder.wasm`).then((r) => { if (!r.ok) throw new Error(`cannot load ${r.url}`); return r.arrayBuffer(); }),
      ]);
      // the wrapper declares the global factory DracoDecoderModule
      const factory = new Function(`${js}; return DracoDecoderModule;`)();
      return new Promise((resolve) => {
        factory({ wasmBinary: wasm, onModuleLoaded: (draco) => { measure('Draco module (fetch, compile)', t); resolve(draco); } });
      });
    })());
  }
  return cache.get(path);
}
