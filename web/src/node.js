/**
 * Node.js helpers: the Draco decoder module from npm `draco3d`, and opening a file by path.
 * @module node
 */
import { readFile } from 'node:fs/promises';
import { availableParallelism } from 'node:os';
import { Worker } from 'node:worker_threads';
import { openVhma } from './decoder.js';
import { useZstdDecoder } from './zstd.js';
import { createBasisPool } from './pool.js';
import * as basis from './basis.js';

let dracoModule = null;

/**
 * The Draco decoder module (loaded once).
 * @returns {Promise<any>}
 */
export async function loadDracoDecoder() {
  if (!dracoModule) {
    const mod = await import('draco3d');
    const draco3d = mod.default ?? mod;
    dracoModule = await draco3d.createDecoderModule({});
  }
  return dracoModule;
}

/**
 * Open a .vhma file by path.
 * @param {string} path
 * @param {import('./decoder.js').OpenOptions} [options]
 */
export async function openFile(path, options = {}) {
  const bytes = new Uint8Array(await readFile(path));
  return openVhma(bytes, { draco: await loadDracoDecoder(), ...options });
}

/**
 * A pool of worker threads evaluating the basis matrix (pass its `evaluate` as the
 * `basisEvaluator` option; call `terminate` when done).
 * @param {number} [size] default: the available cores less one
 * @param {boolean} [shareHere=true] evaluate a share on the calling thread too
 */
export function nodeBasisPool(size = Math.max(1, availableParallelism() - 1), shareHere = true) {
  return createBasisPool(() => {
    const w = new Worker(new URL('./node-basis-worker.js', import.meta.url));
    return {
      post: (msg, transfer) => w.postMessage(msg, transfer),
      onMessage: (fn) => w.on('message', fn),
      terminate: () => w.terminate(),
    };
  }, size, shareHere ? basis : undefined);
}

let zstdReady = null;

/**
 * Inflate zstd frames with the reference zstd library in WebAssembly (three.js's zstddec) from now
 * on, in this thread (see {@link import('./zstd.js').useZstdDecoder}).
 * @returns {Promise<void>}
 */
export function loadZstdDecoder() {
  zstdReady ??= (async () => {
    const { ZSTDDecoder } = await import('three/examples/jsm/libs/zstddec.module.js');
    const decoder = new ZSTDDecoder();
    await decoder.init();
    useZstdDecoder(decoder);
  })();
  return zstdReady;
}
