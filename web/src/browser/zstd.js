/**
 * The reference zstd decoder in WebAssembly (three.js's zstddec, its wasm inlined) for this page:
 * compiled once, in the background, while the file is fetched.
 * @module browser/zstd
 */
import { ZSTDDecoder } from 'three/examples/jsm/libs/zstddec.module.js';
import { useZstdDecoder } from '../zstd.js';
import { measure, now } from '../marks.js';

let ready = null;

/**
 * Inflate zstd frames with it from now on.
 * @returns {Promise<void>}
 */
export function loadZstdDecoder() {
  ready ??= (async () => {
    const t = now();
    const decoder = new ZSTDDecoder();
    await decoder.init();
    useZstdDecoder(decoder);
    measure('zstd wasm (compile)', t);
  })();
  return ready;
}
