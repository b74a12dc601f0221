/**
 * A pool of Web Workers evaluating the basis matrix (see ../pool.js).
 * @module browser/pool
 */
import { createBasisPool } from '../pool.js';

/**
 * @param {string|URL} workerUrl the bundled basis worker (dist/vhma-basis-worker.js)
 * @param {number} [size] default: navigator.hardwareConcurrency
 */
export function webBasisPool(workerUrl, size = (globalThis.navigator && navigator.hardwareConcurrency) || 2) {
  return createBasisPool(() => {
    const w = new Worker(workerUrl, { type: 'module' });
    return {
      post: (msg, transfer) => w.postMessage(msg, transfer),
      onMessage: (fn) => { w.onmessage = (e) => fn(e.data); },
      terminate: () => w.terminate(),
    };
  }, size);
}
