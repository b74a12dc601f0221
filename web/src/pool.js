/**
 * The basis matrix evaluated across cores: its rows (points) split among workers (Web Workers in a
 * browser, worker_threads in Node), each running {@link basisValues} on its share.
 *
 * Two ways to use a pool:
 * - `evaluate(V, F, X)` gives the whole matrix (m x a, float64) on the calling thread;
 * - `prepare(V, F, X)` leaves each worker's rows where they were evaluated (a `BasisShards`): frames
 *   are then multiplied there (`apply`), and only positions cross between threads (a basis of
 *   8,431 x 1,265 values is 85 MB; one frame's positions 0.2 MB). `prepare` posts the work at once:
 *   the workers evaluate while the calling thread goes on (decoding the entropy-coded chunks).
 * @module pool
 */

/**
 * A worker as this pool uses it: `post(message, transfer)` and `onMessage(handler)`.
 * @typedef {{post: (msg: any, transfer?: Transferable[]) => void, onMessage: (fn: (msg: any) => void) => void, terminate: () => void}} PoolWorker
 */

/**
 * The basis rows held by a pool's workers (from {@link createBasisPool}'s `prepare`).
 * @typedef {object} BasisShards
 * @property {Promise<{finite: boolean, ms: number[]}>} ready settles once every worker has evaluated
 *   its rows: whether every value is finite, and each worker's milliseconds
 * @property {(W: Float64Array, n: number) => Promise<Float64Array>} apply positions (n x m x 3) of
 *   coefficients W (n x a x 3): `Phi W_t` for each t, each row summed over j in increasing order
 *   (the same float64 sums as on one thread)
 * @property {() => Promise<Float64Array>} matrix the whole matrix (m x a), copied from the workers
 * @property {() => void} free the workers drop their rows
 */

/**
 * @param {() => PoolWorker} spawn makes one worker running the basis worker script
 * @param {number} size how many workers
 * @param {typeof import('./basis.js')} [local] evaluate a share of `evaluate` on the calling thread
 *   too (with this module), while the workers compute theirs
 * @returns {{evaluate: (V: Float64Array, F: Int32Array, X: Float64Array) => Promise<Float64Array>,
 *   prepare: (V: Float64Array, F: Int32Array, X: Float64Array) => BasisShards, size: number, terminate: () => void}}
 */
export function createBasisPool(spawn, size, local = undefined) {
  const workers = Array.from({ length: Math.max(1, size) }, spawn);
  let nextId = 0;
  let nextKey = 0;
  const pending = new Map();
  for (const w of workers) {
    w.onMessage((msg) => {
      const p = pending.get(msg.id);
      pending.delete(msg.id);
      if (msg.error) p.reject(new Error(msg.error));
      else p.resolve(msg);
    });
  }
  const run = (w, msg, transfer = []) => new Promise((resolve, reject) => {
    const id = nextId++;
    pending.set(id, { resolve, reject });
    w.post({ id, ...msg }, transfer);
  });
  return {
    size: workers.length,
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
        jobs.push(run(workers[k], { op: 'values', V, F, X: Xk }, [Xk.buffer]).then((r) => out.set(new Float64Array(r.out), start * a)));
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
    prepare(V, F, X) {
      const m = X.length / 3;
      const a = V.length / 3 + F.length / 3;
      const key = nextKey++;
      const parts = Math.max(1, Math.min(m, workers.length));
      const bounds = Array.from({ length: parts + 1 }, (_, k) => Math.floor((k * m) / parts));
      const ready = Promise.all(bounds.slice(0, -1).map((start, k) => {
        const Xk = X.slice(3 * start, 3 * bounds[k + 1]);
        return run(workers[k], { op: 'keep', key, V, F, X: Xk }, [Xk.buffer]);
      })).then((rs) => ({ finite: rs.every((r) => r.finite), ms: rs.map((r) => r.ms) }));
      return {
        ready,
        async apply(W, n) {
          await ready;
          // (a view of a larger buffer would be cloned whole)
          if (W.byteOffset !== 0 || W.byteLength !== W.buffer.byteLength) W = W.slice();
          const out = new Float64Array(n * m * 3);
          await Promise.all(bounds.slice(0, -1).map((start, k) => run(workers[k], { op: 'apply', key, W, n }).then((r) => {
            const rows = bounds[k + 1] - start;
            const part = new Float64Array(r.out);
            for (let t = 0; t < n; t++) out.set(part.subarray(t * rows * 3, (t + 1) * rows * 3), (t * m + start) * 3);
          })));
          return out;
        },
        async matrix() {
          await ready;
          const out = new Float64Array(m * a);
          await Promise.all(bounds.slice(0, -1).map((start, k) => run(workers[k], { op: 'rows', key }).then((r) => out.set(new Float64Array(r.out), start * a))));
          return out;
        },
        free() {
          for (let k = 0; k < parts; k++) workers[k].post({ id: -1, op: 'free', key });
        },
      };
    },
    terminate() {
      for (const w of workers) w.terminate();
    },
  };
}

/** @type {Map<number, {rows: Float64Array, n: number, a: number}>} rows kept by this worker, by key */
const kept = new Map();

/**
 * Positions of n frames at `rows` basis rows: out[t][i] = sum_j rows[i][j] W[t][j] (j increasing).
 * @param {Float64Array} phi n_rows x a
 * @param {number} count rows
 * @param {number} a
 * @param {Float64Array} W n x a x 3
 * @param {number} n
 * @returns {Float64Array} n x count x 3
 */
export function multiplyRows(phi, count, a, W, n) {
  const out = new Float64Array(n * count * 3);
  for (let t = 0; t < n; t++) {
    const w = W.subarray(t * a * 3, (t + 1) * a * 3);
    const base = t * count * 3;
    for (let i = 0; i < count; i++) {
      let x = 0, y = 0, z = 0;
      const row = i * a;
      for (let j = 0; j < a; j++) {
        const p = phi[row + j];
        x += p * w[3 * j];
        y += p * w[3 * j + 1];
        z += p * w[3 * j + 2];
      }
      out[base + 3 * i] = x;
      out[base + 3 * i + 1] = y;
      out[base + 3 * i + 2] = z;
    }
  }
  return out;
}

/**
 * The work of one basis worker: `values` (the rows of the points it was sent, sent back), `keep`
 * (evaluate and keep them), `apply` (kept rows times coefficients), `rows` (a copy of the kept rows),
 * `free`.
 * @param {{id: number, op?: string, key?: number, V?: Float64Array, F?: Int32Array, X?: Float64Array, W?: Float64Array, n?: number}} msg
 * @param {(reply: any, transfer: Transferable[]) => void} reply
 * @param {typeof import('./basis.js')} basis
 */
export function serveBasis(msg, reply, basis) {
  try {
    const op = msg.op ?? 'values';
    if (op === 'free') {
      kept.delete(msg.key);
      return;
    }
    if (op === 'values' || op === 'keep') {
      const t0 = performance.now();
      const geom = basis.cageGeometry(msg.V, msg.F);
      const n = msg.X.length / 3;
      const a = geom.nv + geom.nf;
      const out = new Float64Array(n * a);
      basis.basisValues(geom, msg.X, 0, n, out);
      if (op === 'values') {
        reply({ id: msg.id, out: out.buffer }, [out.buffer]);
        return;
      }
      let finite = true;
      for (let i = 0; i < out.length; i++) if (!Number.isFinite(out[i])) { finite = false; break; }
      kept.set(msg.key, { rows: out, n, a });
      reply({ id: msg.id, finite, ms: performance.now() - t0 }, []);
      return;
    }
    const k = kept.get(msg.key);
    if (!k) throw new Error(`no basis rows kept under key ${msg.key}`);
    if (op === 'apply') {
      const out = multiplyRows(k.rows, k.n, k.a, msg.W, msg.n);
      reply({ id: msg.id, out: out.buffer }, [out.buffer]);
    } else if (op === 'rows') {
      const out = k.rows.slice();
      reply({ id: msg.id, out: out.buffer }, [out.buffer]);
    } else throw new Error(`unknown basis worker request ${op}`);
  } catch (exc) {
    reply({ id: msg.id, error: String(exc && exc.message) }, []);
  }
}
