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
 * @property {Promise<{finite: boolean, ms: number[]}>} ready settles once every row is evaluated:
 *   whether every value is finite, and each worker's milliseconds
 * @property {() => Promise<{finite: boolean, ms: number[]}>} done `ready`, the calling thread
 *   evaluating rows no worker has taken yet meanwhile (with a pool that shares work here)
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
      // the rows in chunks: first one large chunk per worker (half the rows between them: work for
      // while the calling thread decodes the file), then small ones handed out as chunks finish,
      // to the workers and, once it waits for the basis, to the calling thread (`help`)
      const nw = workers.length;
      const big = Math.floor(m / (2 * nw));
      const chunks = [];
      for (let k = 0; k < nw && big > 0; k++) chunks.push([k * big, (k + 1) * big]);
      const small = Math.max(16, Math.min(64, Math.ceil((m - nw * big) / (8 * (nw + 1)))));
      for (let r = nw * big; r < m; r += small) chunks.push([r, Math.min(m, r + small)]);
      /** @type {number[][]} chunk indices held by each worker */
      const held = workers.map(() => []);
      /** @type {{start: number, count: number, rows: Float64Array}[]} chunks evaluated here */
      const here = [];
      let next = 0, done = 0, finite = true, failed = null;
      const ms = workers.map(() => 0);
      let settle;
      const ready = new Promise((resolve, reject) => { settle = { resolve, reject }; });
      const finish = () => {
        if (failed) settle.reject(failed);
        else if (done === chunks.length) settle.resolve({ finite, ms });
      };
      const sent = new Set();
      const give = (k) => {
        if (next >= chunks.length || failed) return;
        const c = next++;
        const [r0, r1] = chunks[c];
        const Xc = X.slice(3 * r0, 3 * r1);
        const first = !sent.has(k);
        sent.add(k);
        held[k].push(c);
        run(workers[k], { op: 'chunk', key, start: r0, ...(first ? { V, F } : {}), X: Xc }, [Xc.buffer]).then((r) => {
          done++;
          finite &&= r.finite;
          ms[k] += r.ms;
          give(k);
          finish();
        }, (e) => { failed ??= e; finish(); });
      };
      // two chunks queued per worker: the next is there when one finishes
      for (let k = 0; k < nw; k++) give(k);
      for (let k = 0; k < nw; k++) give(k);
      let geom = null;
      const yieldNow = () => new Promise((resolve) => {
        const ch = new MessageChannel();
        ch.port1.onmessage = () => { ch.port1.close(); resolve(); };
        ch.port2.postMessage(0);
      });
      let helping = null;
      /** Evaluate chunks still unassigned here, between the workers' messages. */
      const help = () => helping ??= (async () => {
        if (!local) return;
        while (next < chunks.length && !failed) {
          const [r0, r1] = chunks[next++];
          geom ??= local.cageGeometry(V, F);
          const rows = new Float64Array((r1 - r0) * a);
          if (!local.basisValues(geom, X, r0, r1, rows)) finite = false;
          here.push({ start: r0, count: r1 - r0, rows });
          done++;
          finish();
          await yieldNow(); // let the workers' replies in (they take the next chunks)
        }
      })();
      const wait = async () => {
        await help();
        return ready;
      };
      return {
        ready,
        done: wait,
        async apply(W, n) {
          await wait();
          // (a view of a larger buffer would be cloned whole)
          if (W.byteOffset !== 0 || W.byteLength !== W.buffer.byteLength) W = W.slice();
          const out = new Float64Array(n * m * 3);
          const place = (part, list) => {
            // part: n x (rows of list's chunks, in order) x 3
            const total = list.reduce((s, c) => s + c[1], 0);
            let off = 0;
            for (const [start, count] of list) {
              for (let t = 0; t < n; t++) out.set(part.subarray((t * total + off) * 3, (t * total + off + count) * 3), (t * m + start) * 3);
              off += count;
            }
          };
          const jobs = workers.map((w, k) => held[k].length ? run(w, { op: 'apply', key, W, n }).then((r) => {
            place(new Float64Array(r.out), held[k].map((c) => [chunks[c][0], chunks[c][1] - chunks[c][0]]));
          }) : null).filter(Boolean);
          for (const c of here) place(multiplyRows(c.rows, c.count, a, W, n), [[c.start, c.count]]);
          await Promise.all(jobs);
          return out;
        },
        async matrix() {
          await wait();
          const out = new Float64Array(m * a);
          await Promise.all(workers.map((w, k) => held[k].length ? run(w, { op: 'rows', key }).then((r) => {
            const part = new Float64Array(r.out);
            let off = 0;
            for (const c of held[k]) {
              const [r0, r1] = chunks[c];
              out.set(part.subarray(off, off + (r1 - r0) * a), r0 * a);
              off += (r1 - r0) * a;
            }
          }) : null).filter(Boolean));
          for (const c of here) out.set(c.rows, c.start * a);
          return out;
        },
        free() {
          here.length = 0;
          for (let k = 0; k < nw; k++) if (held[k].length) workers[k].post({ id: -1, op: 'free', key });
        },
      };
    },
    terminate() {
      for (const w of workers) w.terminate();
    },
  };
}

/** @type {Map<number, {geom: any, chunks: {start: number, count: number, rows: Float64Array}[]}>} rows kept by this worker, by key */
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
 * The work of one basis worker: `values` (the rows of the points it was sent, sent back), `chunk`
 * (evaluate rows and keep them), `apply` (kept rows times coefficients), `rows` (a copy of the kept
 * rows), `free`.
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
    if (op === 'values') {
      const geom = basis.cageGeometry(msg.V, msg.F);
      const n = msg.X.length / 3;
      const out = new Float64Array(n * (geom.nv + geom.nf));
      basis.basisValues(geom, msg.X, 0, n, out);
      reply({ id: msg.id, out: out.buffer }, [out.buffer]);
      return;
    }
    if (op === 'chunk') {
      // rows start .. start + n - 1 of the basis under `key`, evaluated and kept
      const t0 = performance.now();
      let k = kept.get(msg.key);
      if (!k) {
        if (!msg.V) throw new Error(`no cage sent for basis ${msg.key}`);
        k = { geom: basis.cageGeometry(msg.V, msg.F), chunks: [] };
        kept.set(msg.key, k);
      }
      const n = msg.X.length / 3;
      const out = new Float64Array(n * (k.geom.nv + k.geom.nf));
      const finite = basis.basisValues(k.geom, msg.X, 0, n, out);
      k.chunks.push({ start: msg.start, count: n, rows: out });
      reply({ id: msg.id, finite, ms: performance.now() - t0 }, []);
      return;
    }
    const k = kept.get(msg.key);
    if (!k) throw new Error(`no basis rows kept under key ${msg.key}`);
    const a = k.geom.nv + k.geom.nf;
    if (op === 'apply') {
      // every kept chunk, in the order they came (the order the pool recorded)
      const total = k.chunks.reduce((s, c) => s + c.count, 0);
      const out = new Float64Array(msg.n * total * 3);
      let off = 0;
      for (const c of k.chunks) {
        const part = multiplyRows(c.rows, c.count, a, msg.W, msg.n);
        for (let t = 0; t < msg.n; t++) out.set(part.subarray(t * c.count * 3, (t + 1) * c.count * 3), (t * total + off) * 3);
        off += c.count;
      }
      reply({ id: msg.id, out: out.buffer }, [out.buffer]);
    } else if (op === 'rows') {
      const total = k.chunks.reduce((s, c) => s + c.count, 0);
      const out = new Float64Array(total * a);
      let off = 0;
      for (const c of k.chunks) { out.set(c.rows, off); off += c.rows.length; }
      reply({ id: msg.id, out: out.buffer }, [out.buffer]);
    } else throw new Error(`unknown basis worker request ${op}`);
  } catch (exc) {
    reply({ id: msg.id, error: String(exc && exc.message) }, []);
  }
}
