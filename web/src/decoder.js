/**
 * The .vhma decoder: strict parsing of the whole container up front, the basis matrix on first
 * use, and every frame group decoded on demand (random access through GIDX).
 * @module decoder
 */
import { CorruptDataError, InvalidInputError } from './errors.js';
import { hasGroupChecks, payloadSize, readContainer } from './container.js';
import { CHECK_SIZE, groupCheck, modelCheck, verifyGroupCheck } from './groupcheck.js';
import { Reader } from './reader.js';
import { decodeInts, MAX_INTEGER } from './intblock.js';
import { checkCage } from './cage.js';
import { cageGeometry, basisValues } from './basis.js';
import { measure, now } from './marks.js';
import { multiplyRows } from './pool.js';
import {
  FLAG_BCC_RESIDUALS, FLAG_EXTERNAL_REFERENCE, MAX_MAGNITUDE, checkLowRankWork, checkWork, decodeConnectivity,
  decodeReference, earlierNeighbours, parseHead, unpackCage, unpackDetail, unpackGidx, unpackLowRank, unpackQpar,
} from './chunks.js';

const CRITICAL_ORDER = ['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', 'CBAS', 'RBAS', 'GIDX', 'FGRP'];
const OPTIONAL = new Set(['CONN', 'CBAS', 'RBAS']);

/**
 * Options of {@link openVhma}.
 * @typedef {object} OpenOptions
 * @property {any} [draco] a Draco decoder module, needed by files whose reference or cage is Draco-coded
 * @property {Float64Array} [reference] the reference shape (m x 3), for files with an external reference
 * @property {(V: Float64Array, F: Int32Array, X: Float64Array) => Promise<Float64Array>} [basisEvaluator]
 *   evaluates the basis matrix elsewhere (a worker pool's `evaluate`); default: in this thread
 * @property {{prepare: (V: Float64Array, F: Int32Array, X: Float64Array) => import('./pool.js').BasisShards}} [basisPool]
 *   a worker pool (`nodeBasisPool()`, `webBasisPool(url)`) that evaluates the basis as soon as the
 *   cage and reference are decoded, while this thread decodes the rest of the file, keeps its rows
 *   in the workers and multiplies frames there; the frames are the same float64 sums as on one
 *   thread. Takes precedence over `basisEvaluator`.
 */

/**
 * Parse and check a whole .vhma file.
 * @param {Uint8Array} bytes
 * @param {OpenOptions} [options]
 * @returns {Promise<VhmaFile>}
 */
export async function openVhma(bytes, options = {}) {
  const file = new VhmaFile(bytes);
  await file._parse(options);
  return file;
}

/**
 * Start decoding a file that is still arriving: null until the bytes hold every chunk up to and
 * including GIDX; then a file whose groups become decodable as {@link VhmaFile#extend} brings them.
 * Frames decoded before the whole file has arrived come from chunks whose CRCs and structure were
 * checked; the checks that need the end of the file (IEND, nothing after it, the group count) run
 * when the last bytes arrive, and {@link VhmaFile#extend} throws if they fail.
 * @param {Uint8Array} bytes the bytes so far (at least 16)
 * @param {OpenOptions} [options]
 * @returns {Promise<VhmaFile|null>}
 */
export async function openPartial(bytes, options = {}) {
  const { chunks, complete } = readContainer(bytes, { partial: true });
  if (complete) return openVhma(bytes, options);
  if (!chunks.some((c) => c.type === 'GIDX')) return null;
  const file = new VhmaFile(bytes);
  await file._parse(options, true);
  return file;
}

export class VhmaFile {
  /** @param {Uint8Array} bytes */
  constructor(bytes) {
    this.bytes = bytes;
    this.size = bytes.length;
  }

  /**
   * @param {OpenOptions} options
   * @param {boolean} [partial=false]
   */
  async _parse(options, partial = false) {
    const { version, chunks, complete } = readContainer(this.bytes, { partial });
    /** whether the whole file has arrived and passed every check */
    this.complete = complete;
    this.version = version;
    /** @type {Record<string, Uint8Array>} */
    this.ancillary = {};
    const critical = [];
    for (const c of chunks) {
      if (c.type[0] >= 'a') {
        if (!critical.length) throw new CorruptDataError(`ancillary chunk ${c.type} before HEAD`);
        if (c.type in this.ancillary) throw new CorruptDataError(`ancillary chunk ${c.type} repeated`);
        this.ancillary[c.type] = c.payload;
      } else {
        critical.push(c);
      }
    }
    checkOrder(critical, !complete);
    /** @type {Record<string, import('./container.js').Chunk[]>} */
    const by = {};
    for (const c of critical) (by[c.type] ??= []).push(c);
    const h = parseHead(by.HEAD[0].payload);
    this.header = h;
    // the payload size P of the work limits: while the file arrives, GIDX declares the length of
    // every group chunk still to come (each is checked against its entry when it arrives)
    let P;
    if (complete) P = payloadSize(chunks);
    else {
      this.entries = unpackGidx(by.GIDX[0].payload, h);
      P = payloadSize(critical.filter((c) => c.type !== 'FGRP')) + this.entries.reduce((sum, e) => sum + 12 + e.length, 0);
    }
    /** the payload size of spec section 3 (ancillary chunks not counted) */
    this.payloadSize = P;
    checkWork(h, P);
    this.entries ??= unpackGidx(by.GIDX[0].payload, h);
    /** whether every group ends with a group check (format 1.3 on, spec section 9.1) */
    this.groupChecks = hasGroupChecks(version);
    this._model = this.groupChecks ? modelCheck(critical) : 0;
    /** @type {Set<number>} groups whose check has been compared */
    this._verified = new Set();
    let t = now();
    const ref = await decodeReference(by.REFS[0].payload, h.nPoints, options);
    measure('REFS', t);
    if ((ref.method === 'external') !== Boolean(h.flags & FLAG_EXTERNAL_REFERENCE)) {
      throw new CorruptDataError('REFS coding method disagrees with the HEAD external-reference flag');
    }
    this.reference = ref.points;
    this.referenceMethod = ref.method;
    const conn = by.CONN ? decodeConnectivity(by.CONN[0].payload, h.nPoints) : { faces: null, tets: null, polygons: null, components: null };
    if (ref.faces && conn.faces) throw new CorruptDataError('faces stored twice (REFS Draco mesh and CONN)');
    /** @type {Int32Array|null} triangle faces, flat */
    this.faces = ref.faces ?? conn.faces;
    this.tets = conn.tets;
    this.polygons = conn.polygons;
    this.components = conn.components;
    t = now();
    const cage = unpackCage(by.CAGE[0].payload, h, options.draco);
    checkCage(cage.vertices, cage.faces);
    this.cage = cage;
    measure('CAGE', t);
    this._basisEvaluator = options.basisEvaluator ?? null;
    this._geometry = null;
    /** @type {Float64Array|null} */
    this._phi = null;
    /** @type {import('./pool.js').BasisShards|null} the basis rows in a pool's workers */
    this._shards = null;
    if (options.basisPool) {
      // the workers evaluate the basis while this thread decodes the rest (and the first group)
      this._shards = options.basisPool.prepare(cage.vertices, cage.faces, Float64Array.from(this.reference));
      const t0 = now();
      this._shardsReady = this._shards.ready.then((r) => {
        measure('basis (workers)', t0);
        if (!r.finite) throw new CorruptDataError('the basis is not finite at the reference points (reference points on the cage?)');
        return r;
      });
      this._shardsReady.catch(() => {}); // (reported to whoever decodes a frame)
      // this thread's share: rows no worker has taken yet, once a frame is wanted
      this._shardsDone = () => this._shards.done().then(() => this._shardsReady);
    }
    try {
      await this._parseModel(by, h, P);
    } catch (e) {
      this._shards?.free();
      throw e;
    }
  }

  /**
   * The chunks after CAGE.
   * @param {Record<string, import('./container.js').Chunk[]>} by
   * @param {import('./chunks.js').Header} h
   * @param {number} P
   */
  async _parseModel(by, h, P) {
    const complete = this.complete;
    const exps = unpackQpar(by.QPAR[0].payload, h);
    /** per-function coefficient steps q_j */
    this.steps = exps.map((e) => h.coefficientStep * 2 ** -e);
    this.lowRank = null;
    if (by.CBAS) {
      this.lowRank = unpackLowRank(by.CBAS[0].payload, h.nFunctions);
      checkLowRankWork(h, this.lowRank.rank, P, 'CBAS');
    }
    this.detail = null;
    if (by.RBAS) {
      const t = now();
      const nb = earlierNeighbours(h.nPoints, this.faces, this.tets);
      this.detail = unpackDetail(by.RBAS[0].payload, h.nPoints, h.nFrames, nb);
      checkLowRankWork(h, this.detail.rank, P, 'RBAS');
      measure('RBAS', t);
    }
    this._setGroups(by.FGRP ?? [], complete);
    this.meta = this._json('meta');
    this.provenance = this._json('prov');
    const meta = this.meta ?? {};
    if (meta.encoder != null && typeof meta.encoder !== 'string') throw new CorruptDataError("meta: 'encoder' must be a string");
    const jac = meta.jacobian_error;
    if (jac != null && !(typeof jac === 'number' && Number.isFinite(jac))) throw new CorruptDataError("meta: 'jacobian_error' must be a finite number");
    if ('metadata' in meta && (typeof meta.metadata !== 'object' || meta.metadata === null || Array.isArray(meta.metadata))) {
      throw new CorruptDataError("meta: 'metadata' must be an object");
    }
  }

  /**
   * @param {import('./container.js').Chunk[]} groups
   * @param {boolean} complete
   */
  _setGroups(groups, complete) {
    const h = this.header;
    if (groups.length > h.nGroups || (complete && groups.length !== h.nGroups)) {
      throw new CorruptDataError(`file holds ${groups.length} frame groups; HEAD declares ${h.nGroups}`);
    }
    groups.forEach((c, g) => {
      const e = this.entries[g];
      if (e.offset !== c.offset || e.length !== c.payload.length) throw new CorruptDataError(`GIDX entry ${g} does not point at frame group ${g}`);
    });
    this._groups = groups.map((c) => c.payload);
  }

  /** How many groups have arrived (all of them once the file is complete). */
  get groupsAvailable() {
    return this._groups.length;
  }

  /**
   * More bytes of a file opened with {@link openPartial}: the groups they complete become decodable.
   * @param {Uint8Array} bytes all bytes so far (the earlier ones unchanged)
   * @returns {boolean} whether the file is now complete (and passed every check)
   */
  extend(bytes) {
    if (this.complete) return true;
    const { chunks, complete } = readContainer(bytes, { partial: true });
    const critical = [];
    const ancillary = {};
    for (const c of chunks) {
      if (c.type[0] >= 'a') {
        if (c.type in ancillary) throw new CorruptDataError(`ancillary chunk ${c.type} repeated`);
        ancillary[c.type] = c.payload;
      } else critical.push(c);
    }
    checkOrder(critical, !complete);
    this._setGroups(critical.filter((c) => c.type === 'FGRP'), complete);
    this.bytes = bytes;
    this.size = bytes.length;
    if (complete) {
      readContainer(bytes); // the strict whole-file check
      const P = payloadSize(chunks); // equal to the declared one: every group matched its GIDX entry
      checkWork(this.header, P);
      this.payloadSize = P;
      this.ancillary = ancillary;
      this.meta = this._json('meta');
      this.provenance = this._json('prov');
      this.complete = true;
    }
    return complete;
  }

  /**
   * The last bytes of a file opened with {@link openPartial}: every check of a whole file runs.
   * @param {Uint8Array} bytes the whole file
   */
  finish(bytes) {
    if (!this.extend(bytes)) readContainer(bytes); // throws: the file ends early
  }

  /** @param {string} kind */
  _json(kind) {
    const raw = this.ancillary[kind];
    if (raw === undefined) return null;
    let value;
    try {
      value = JSON.parse(new TextDecoder('utf-8', { fatal: true }).decode(raw));
    } catch {
      throw new CorruptDataError(`ancillary chunk ${kind} is not valid JSON`);
    }
    if (typeof value !== 'object' || value === null || Array.isArray(value)) throw new CorruptDataError(`ancillary chunk ${kind} must hold a JSON object`);
    return value;
  }

  get nFrames() { return this.header.nFrames; }
  get nPoints() { return this.header.nPoints; }
  get nFunctions() { return this.header.nFunctions; }
  get fps() { return this.header.fps; }
  get nGroups() { return this.header.nGroups; }
  get framesPerGroup() { return this.header.framesPerGroup; }

  /** Per-cage constants of the basis. */
  get geometry() {
    if (!this._geometry) this._geometry = cageGeometry(this.cage.vertices, this.cage.faces);
    return this._geometry;
  }

  /**
   * The basis matrix `Phi` (m x a, row-major) at the reference points, evaluated once.
   * @returns {Promise<Float64Array>}
   */
  basisMatrix(fused = undefined) {
    this._phiPromise ??= this._evaluateBasis(fused).catch((e) => {
      this._phiPromise = null;
      throw e;
    });
    return this._phiPromise;
  }

  /**
   * Settles once the basis is evaluated (in a pool's workers, or here), without gathering it here.
   * @returns {Promise<void>}
   */
  async basisReady() {
    if (this._shards) await this._shardsDone();
    else await this.basisMatrix();
  }

  /**
   * @param {{W: Float64Array, pos: Float64Array, done: boolean}} [fused] one frame's coefficients
   *   (a x 3): its positions are made with the basis rows, into `pos` (on this thread only)
   * @returns {Promise<Float64Array>}
   */
  async _evaluateBasis(fused = undefined) {
    const m = this.nPoints, a = this.nFunctions;
    let phi;
    const t = now();
    if (this._shards) {
      await this._shardsDone();
      phi = await this._shards.matrix();
    } else if (this._basisEvaluator) phi = await this._basisEvaluator(this.cage.vertices, this.cage.faces, Float64Array.from(this.reference));
    else {
      phi = new Float64Array(m * a);
      // (the rows' finiteness is checked as they are made)
      if (!basisValues(this.geometry, this.reference, 0, m, phi, fused?.W, fused?.pos)) {
        throw new CorruptDataError('the basis is not finite at the reference points (reference points on the cage?)');
      }
      if (fused) fused.done = true;
    }
    if (phi.length !== m * a) throw new CorruptDataError('the basis evaluator returned a matrix of the wrong size');
    if (this._shards || this._basisEvaluator) {
      for (let i = 0; i < phi.length; i++) {
        if (!Number.isFinite(phi[i])) throw new CorruptDataError('the basis is not finite at the reference points (reference points on the cage?)');
      }
    }
    this._phi = phi;
    measure('basis', t);
    return phi;
  }

  /** Identity coefficients W_id (a x 3): cage vertices, then minus the outward face normals. */
  identity() {
    if (!this._wid) {
      const { nv, nf, vertices, normal } = this.geometry;
      const w = new Float64Array(3 * (nv + nf));
      w.set(vertices, 0);
      for (let i = 0; i < 3 * nf; i++) w[3 * nv + i] = -normal[i];
      this._wid = w;
    }
    return this._wid;
  }

  /**
   * Integers of group g: coefficient running sums and residual lattice triples (or null). In a file
   * with group checks the residuals are decoded (for the check) until the group has been verified.
   * @param {number} g
   * @param {boolean} [wantResiduals=true]
   */
  _groupInts(g, wantResiduals = true) {
    const h = this.header;
    const n = this.entries[g].count;
    const a = h.nFunctions, m = h.nPoints;
    let payload = this._groups[g];
    let stored = 0;
    if (this.groupChecks) {
      if (payload.length < 8 + CHECK_SIZE) throw new CorruptDataError(`FGRP ${g}: payload of ${payload.length} bytes too short`);
      const end = payload.length - CHECK_SIZE;
      stored = new DataView(payload.buffer, payload.byteOffset + end, CHECK_SIZE).getUint32(0, true);
      payload = payload.subarray(0, end);
    }
    const check = this.groupChecks && !this._verified.has(g);
    const r = new Reader(payload, `FGRP ${g}`);
    const index = r.u32(), coefMode = r.u8(), resMode = r.u8(), reserved = r.u16();
    if (index !== g) throw new CorruptDataError(`FGRP ${g} is labelled as group ${index}`);
    const expected = this.lowRank ? 1 : 0;
    if (coefMode !== expected || reserved !== 0) throw new CorruptDataError(`FGRP ${g}: coefficient mode ${coefMode} (expected ${expected}) or reserved bits set`);
    const allowed = h.hasResiduals ? [1, 2] : [0];
    if (!allowed.includes(resMode)) throw new CorruptDataError(`FGRP ${g}: residual mode ${resMode} not allowed here`);
    const width = this.lowRank ? this.lowRank.rank : 3 * a;
    const { values: k, used } = decodeInts(r.rest(), n * width, `FGRP ${g} coefficients`);
    r.take(used);
    // the check runs over the values as stored, before the running sums
    let crc = check ? groupCheck(this._model, payload.subarray(0, 8), [k]) : 0;
    runningSum(k, n, width, `FGRP ${g} coefficients`);
    let res = null;
    if (resMode !== 0) {
      if (wantResiduals || check) {
        const rv = decodeInts(r.rest(), n * m * 3, `FGRP ${g} residuals`);
        r.take(rv.used);
        if (check) crc = groupCheck(crc, new Uint8Array(0), [rv.values]);
        if (wantResiduals) {
          res = rv.values;
          if (resMode === 2) runningSum(res, n, 3 * m, `FGRP ${g} residuals`);
        }
      } else {
        r.pos = r.bytes.length;
      }
    }
    r.done();
    if (check) {
      verifyGroupCheck(stored, crc, g);
      this._verified.add(g);
    }
    return { n, k, res };
  }

  /**
   * Harmonic coefficients W (n x a x 3) of a group from its integers.
   * @param {Float64Array} k
   * @param {number} n
   */
  _coefficientsOf(k, n) {
    const a = this.nFunctions;
    const wid = this.identity();
    const q = this.steps;
    const W = new Float64Array(n * a * 3);
    if (this.lowRank) {
      const { rank, weightStep, mean, basis } = this.lowRank;
      const row = new Float64Array(3 * a);
      for (let t = 0; t < n; t++) {
        row.set(mean);
        for (let c = 0; c < rank; c++) {
          const w = k[t * rank + c] * weightStep;
          if (w === 0) continue;
          const off = c * 3 * a;
          for (let i = 0; i < 3 * a; i++) row[i] += w * basis[off + i];
        }
        for (let j = 0; j < a; j++) for (let c = 0; c < 3; c++) W[(t * a + j) * 3 + c] = wid[3 * j + c] + row[3 * j + c] * q[j];
      }
    } else {
      for (let t = 0; t < n; t++) {
        for (let j = 0; j < a; j++) {
          for (let c = 0; c < 3; c++) W[(t * a + j) * 3 + c] = wid[3 * j + c] + k[(t * a + j) * 3 + c] * q[j];
        }
      }
    }
    for (let i = 0; i < W.length; i++) {
      if (!(Math.abs(W[i]) <= MAX_MAGNITUDE)) throw new CorruptDataError('coefficients beyond +-1e30 (or not finite)');
    }
    return W;
  }

  /**
   * The harmonic coefficients of group g, (n x a x 3).
   * @param {number} g
   * @returns {Float64Array}
   */
  groupCoefficients(g) {
    this._checkGroup(g);
    const { n, k } = this._groupInts(g, false);
    return this._coefficientsOf(k, n);
  }

  /**
   * Harmonic coefficients of every frame (F x a x 3).
   * @returns {Float64Array}
   */
  coefficients() {
    const a = this.nFunctions;
    const out = new Float64Array(this.nFrames * a * 3);
    for (let g = 0; g < this.nGroups; g++) out.set(this.groupCoefficients(g), this.entries[g].first * a * 3);
    return out;
  }

  /**
   * Group g's coefficients and residual integers, decoded once (the two latest groups are kept).
   * @param {number} g
   * @returns {{n: number, W: Float64Array, res: Float64Array|null}}
   */
  _groupData(g) {
    this._cache ??= new Map();
    let d = this._cache.get(g);
    if (!d) {
      const t = now();
      const { n, k, res } = this._groupInts(g, true);
      d = { n, W: this._coefficientsOf(k, n), res };
      measure(`FGRP ${g}`, t);
      this._cache.set(g, d);
      if (this._cache.size > 2) this._cache.delete(this._cache.keys().next().value);
    }
    return d;
  }

  /**
   * Decoded frames t0 .. t1 - 1 of group g (local indices), ((t1 - t0) x m x 3) float64.
   * @param {number} g
   * @param {number} [t0=0]
   * @param {number} [t1] default: the group's frame count
   * @returns {Promise<Float64Array>}
   */
  async groupFrames(g, t0 = 0, t1 = undefined) {
    this._checkGroup(g);
    const h = this.header;
    const m = h.nPoints, a = h.nFunctions;
    const n = this.entries[g].count;
    t1 ??= n;
    if (!(Number.isInteger(t0) && Number.isInteger(t1) && t0 >= 0 && t0 <= t1 && t1 <= n)) {
      throw new InvalidInputError(`frames ${t0}:${t1} outside group ${g}'s 0:${n}`);
    }
    const count = t1 - t0;
    // the group's integers first: with a pool, the workers evaluate the basis meanwhile
    const { W, res } = this._groupData(g);
    let out, t;
    if (this._shards) {
      await this._shardsDone();
      t = now();
      out = await this._shards.apply(W.slice(t0 * a * 3, t1 * a * 3), count);
      measure(`frames ${t0}:${t1} of group ${g} (workers)`, t);
    } else {
      // the first frame asked for is made with the basis rows, while each is in cache
      const fused = !this._phiPromise && !this._basisEvaluator && count === 1
        ? { W: W.slice(t0 * a * 3, t1 * a * 3), pos: new Float64Array(3 * m), done: false } : undefined;
      const phi = await this.basisMatrix(fused);
      t = now();
      out = fused?.done ? fused.pos : this._multiply(phi, W, t0, t1);
      measure(`frames ${t0}:${t1} of group ${g}`, t);
    }
    t = now();
    if (this.detail) this._addDetail(out, this.entries[g].first + t0, count);
    if (res) {
      const step = h.residualStep;
      const r0 = t0 * m * 3;
      if (h.flags & FLAG_BCC_RESIDUALS) {
        const half = 0.5 * step;
        for (let p = 0; p < count * m; p++) {
          const r1 = res[r0 + 3 * p], r2 = res[r0 + 3 * p + 1], r3 = res[r0 + 3 * p + 2];
          out[3 * p] += (-r1 + r2 + r3) * half;
          out[3 * p + 1] += (r1 - r2 + r3) * half;
          out[3 * p + 2] += (r1 + r2 - r3) * half;
        }
      } else {
        for (let i = 0; i < out.length; i++) out[i] += res[r0 + i] * step;
      }
    }
    for (let i = 0; i < out.length; i++) if (!Number.isFinite(out[i])) throw new CorruptDataError(`FGRP ${g}: decoded positions are not finite`);
    measure(`detail and residuals, frames ${t0}:${t1} of group ${g}`, t);
    return out;
  }

  /**
   * `Phi W_t` for frames t0 .. t1 - 1 of a group's coefficients W.
   * @param {Float64Array} phi
   * @param {Float64Array} W
   * @param {number} t0
   * @param {number} t1
   */
  _multiply(phi, W, t0, t1) {
    const a = this.nFunctions;
    return multiplyRows(phi, this.nPoints, a, W.subarray(t0 * a * 3, t1 * a * 3), t1 - t0);
  }

  /**
   * Add the residual model's detail of frames f0 .. f0 + n - 1 to `out` (n x m x 3).
   * @param {Float64Array} out
   * @param {number} f0
   * @param {number} n
   */
  _addDetail(out, f0, n) {
    const { rank, space, mean, comps, weights } = this.detail;
    const m = this.nPoints, F = this.nFrames;
    if (space === 0) {
      for (let t = 0; t < n; t++) {
        const base = t * m * 3;
        for (let i = 0; i < 3 * m; i++) out[base + i] += mean[i];
        for (let k = 0; k < rank; k++) {
          const w = weights[(f0 + t) * rank + k];
          if (w === 0) continue;
          const off = k * m * 3;
          for (let i = 0; i < 3 * m; i++) out[base + i] += w * comps[off + i];
        }
      }
    } else {
      for (let t = 0; t < n; t++) {
        const f = f0 + t;
        for (let i = 0; i < m; i++) {
          for (let c = 0; c < 3; c++) {
            let e = mean[f * 3 + c];
            for (let k = 0; k < rank; k++) e += weights[i * rank + k] * comps[(k * F + f) * 3 + c];
            out[(t * m + i) * 3 + c] += e;
          }
        }
      }
    }
  }

  /**
   * Decoded frame i (m x 3); decodes only its group.
   * @param {number} i
   * @returns {Promise<Float64Array>}
   */
  async frame(i) {
    if (!Number.isInteger(i)) throw new InvalidInputError(`frame index must be an integer, got ${i}`);
    if (i < 0) i += this.nFrames;
    if (!(i >= 0 && i < this.nFrames)) throw new InvalidInputError(`frame ${i} outside 0..${this.nFrames - 1}`);
    const G = this.framesPerGroup;
    const g = Math.floor(i / G);
    return this.groupFrames(g, i - g * G, i - g * G + 1);
  }

  /**
   * Every frame (F x m x 3).
   * @returns {Promise<Float64Array>}
   */
  async frames() {
    const m3 = 3 * this.nPoints;
    const out = new Float64Array(this.nFrames * m3);
    for (let g = 0; g < this.nGroups; g++) out.set(await this.groupFrames(g), this.entries[g].first * m3);
    return out;
  }

  /** @param {number} g */
  _checkGroup(g) {
    if (!(Number.isInteger(g) && g >= 0 && g < this.nGroups)) throw new InvalidInputError(`group ${g} outside 0..${this.nGroups - 1}`);
    if (g >= this._groups.length) throw new InvalidInputError(`group ${g} has not arrived yet`);
  }

  /** Let a pool's workers drop this file's basis rows (decoding frames afterwards fails). */
  dispose() {
    this._shards?.free();
  }

  /** A summary of the file (counts, sizes, bound). */
  info() {
    const h = this.header;
    return {
      formatVersion: `${this.version[0]}.${this.version[1]}`,
      frames: h.nFrames, points: h.nPoints, fps: h.fps, groups: h.nGroups, framesPerGroup: h.framesPerGroup,
      cageVertices: h.nCageVertices, cageFaces: h.nCageFaces, basisFunctions: h.nFunctions,
      diagonal: h.diagonal, residuals: h.hasResiduals, maxError: h.hasResiduals ? h.maxError : null,
      maxErrorPercent: h.hasResiduals ? (100 * h.maxError) / h.diagonal : null,
      coefficientModel: this.lowRank ? 'low-rank' : 'direct', referenceCoding: this.referenceMethod,
      faces: this.faces ? this.faces.length / 3 : null, bytes: this.size,
      bpvf: (8 * this.size) / (h.nFrames * h.nPoints),
    };
  }
}

/**
 * Running sums along time (rows of `width` values, `n` rows), in place.
 * @param {Float64Array} v
 * @param {number} n
 * @param {number} width
 * @param {string} what
 */
function runningSum(v, n, width, what) {
  for (let t = 1; t < n; t++) {
    const o = t * width, p = o - width;
    for (let i = 0; i < width; i++) v[o + i] += v[p + i];
  }
  // every row is one partial sum of its column: all of them must lie in the integer range (spec
  // section 1); the values and the sums of two in range are exact in float64
  for (let i = 0; i < n * width; i++) {
    if (!(Math.abs(v[i]) < MAX_INTEGER)) throw new CorruptDataError(`${what}: running sum of magnitude 2^52 or more`);
  }
}

/**
 * @param {import('./container.js').Chunk[]} critical
 * @param {boolean} [partial=false] a file still arriving: its later chunks may be missing
 */
function checkOrder(critical, partial = false) {
  const kinds = critical.map((c) => c.type);
  if (!kinds.length || kinds[0] !== 'HEAD') throw new CorruptDataError('the first chunk must be HEAD');
  let last = -1;
  for (const c of critical) {
    const r = CRITICAL_ORDER.indexOf(c.type);
    if (r < 0) throw new CorruptDataError(`unknown critical chunk ${c.type} at offset ${c.offset}`);
    if (r < last || (r === last && c.type !== 'FGRP')) throw new CorruptDataError(`chunk ${c.type} at offset ${c.offset} is out of order or repeated`);
    last = r;
  }
  for (const req of CRITICAL_ORDER) {
    if (partial && CRITICAL_ORDER.indexOf(req) > last) continue;
    if (!OPTIONAL.has(req) && req !== 'FGRP' && !kinds.includes(req)) throw new CorruptDataError(`required chunk ${req} is missing`);
  }
}
