/**
 * The basis matrix evaluated across cores: its rows (points) split among workers (Web Workers in a
 * browser, worker_threads in Node), each running {@link basisValues} on its share.
 * @module pool
 */

/**
 * A worker as this pool uses it: `post(message, transfer)` and `onMessage(handler)`.
 * @typedef {{post: (msg: any, transfer?: Transferable[]) => void, onMessage: (fn: (msg: any) => void) => void, terminate: () => void}} PoolWorker
 */

/**
 * @param {() => PoolWorker} spawn makes one worker running the basis worker script
 * @param {number} size how many workers
 * @param {typeof import('./basis.js')} [local] evaluate a share on the calling thread too (with
 *   this module), while the workers compute theirs
 * @returns {{evaluate: (V: Float64Array, F: Int32Array, X: Float64Array) => Promise<Float64Array>, terminate: () => void}}
 */
export function createBasisPool(spawn, size, local = undefined) {
  const workers = Array.from({ length: Math.max(1, size) }, spawn);
  let nextId = 0;
  const pending = new Map();
  for (const w of workers) {
    w.onMessage((msg) => {
      const p = pending.get(msg.id);
      pending.delete(msg.id);
      if (msg.error) p.reject(new Error(msg.error));
      else p.resolve(msg.out);
    });
  }
  const run = (w, msg) => new Promise((resolve, reject) => {
    const id = nextId++;
    pending.set(id, { resolve, reject });
    w.post({ id, ...msg }, [msg.X.buffer]);
  });
  return {
    async evaluate(V, F, X) {
      const m = X.length / 3;
      const a = V.length / 3 + F.length / 3;
      const out = new Float64Array(m * a);
      const parts = Math.min(m, workers.length + (local ? 1 : 0));
      const bound = (k) => Math.floor((k * m) / parts);
      const jobs = [];
      for (let k = 0; k < parts - (local ? 1 : 0); k++) {
        const start = bound(k), stop = bound(k + 1);
        const Xk = X.slice(3 * start, 3 * stop);
        jobs.push(run(workers[k], { V, F, X: Xk }).then((rows) => out.set(new Float64Array(rows), start * a)));
      }
      if (local) {
        // the last share here, written straight into the result
        const start = bound(parts - 1);
        const geom = local.cageGeometry(V, F);
        local.basisValues(geom, X, start, m, out.subarray(start * a));
      }
      await Promise.all(jobs);
      return out;
    },
    terminate() {
      for (const w of workers) w.terminate();
    },
  };
}

/**
 * The work of one basis worker: the rows of the points it was sent.
 * @param {{id: number, V: Float64Array, F: Int32Array, X: Float64Array}} msg
 * @param {(reply: any, transfer: Transferable[]) => void} reply
 * @param {typeof import('./basis.js')} basis
 */
export function serveBasis(msg, reply, basis) {
  try {
    const geom = basis.cageGeometry(msg.V, msg.F);
    const n = msg.X.length / 3;
    const out = new Float64Array(n * (geom.nv + geom.nf));
    basis.basisValues(geom, msg.X, 0, n, out);
    reply({ id: msg.id, out: out.buffer }, [out.buffer]);
  } catch (exc) {
    reply({ id: msg.id, error: String(exc && exc.message) }, []);
  }
}
