/**
 * A pool of Web Workers evaluating the basis matrix (see ../pool.js).
 * @module browser/pool
 */
import { createBasisPool } from '../pool.js';
import * as basis from '../basis.js';

/**
 * @param {string|URL} workerUrl the bundled basis worker (dist/vhma-basis-worker.js)
 * @param {number} [size] default: navigator.hardwareConcurrency - 1
 * @param {boolean} [shareHere=true] evaluate a share on the page's thread too
 */
export function webBasisPool(workerUrl, size = Math.max(1, ((globalThis.navigator && navigator.hardwareConcurrency) || 2) - 1), shareHere = true) {
  return createBasisPool(() => {
    const w = new Worker(workerUrl, { type: 'module' });
    return {
      post: (msg, transfer) => w.postMessage(msg, transfer),
      onMessage: (fn) => { w.onmessage = (e) => fn(e.data); },
      terminate: () => w.terminate(),
    };
  }, size, shareHere ? basis : undefined);
}
