/**
 * The .vhma decoder: strict parsing of the whole container up front, the basis matrix on first
 * use, and every frame group decoded on demand (random access through GIDX), at one of three
 * decoding levels (spec section 10.2): `harmonic` (the harmonic map `Phi W`), `model` (plus the
 * RBAS residual model) and `full` (plus the lattice residuals: the file's error bound; the
 * default). Level-ordered files (format 1.4, spec section 9.2) and their level prefixes (9.3) too,
 * RBAS's geometric prediction (format 1.5, spec section 7.2) and its harmonic weights (format 1.6,
 * section 7.2: the harmonic level is then `Phi W_h`, and the coefficients reported are `W_h`).
 * @module decoder
 */
import { CorruptDataError, InvalidInputError, TruncatedError } from './errors.js';
import { hasGroupChecks, payloadSize, readContainer, truncatedBeforeIend } from './container.js';
import { CHECK_SIZE, extendCheck, groupCheck, modelCheck, verifyGroupCheck } from './groupcheck.js';
import { Reader } from './reader.js';
import { decodeInts, MAX_INTEGER } from './intblock.js';
import { checkCage } from './cage.js';
import { cageGeometry, basisValues } from './basis.js';
import { measure, now } from './marks.js';
import { multiplyRows } from './pool.js';
import {
  FLAG_BCC_RESIDUALS, FLAG_EXTERNAL_REFERENCE, FLAG_LEVEL_ORDER, MAX_MAGNITUDE, checkLowRankWork, checkWork,
  decodeConnectivity, decodeReference, earlierNeighbours, fitNeighbours, parseHead, unpackCage, unpackDetail, unpackGidx,
  unpackLowRank, unpackQpar,
} from './chunks.js';

const CRITICAL_ORDER = ['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', 'CBAS', 'RBAS', 'GIDX', 'FGRP'];
/** the critical chunks of a level-ordered file (format 1.4, spec section 9.2), in order */
const LEVEL_ORDER = ['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', 'CBAS', 'GIDX', 'FGRP', 'RBAS', 'FRES'];
const OPTIONAL = new Set(['CONN', 'CBAS', 'RBAS']);
/** chunks that repeat, once per frame group (their counts are checked against GIDX) */
const REPEATED = new Set(['FGRP', 'FRES']);
/** the largest framed size of one chunk: 12 bytes and a payload below 2^31 */
const MAX_FRAMED_CHUNK = 12 + 2 ** 31 - 1;

/**
 * The decoding levels of spec section 10.2, coarsest first: `harmonic` (`Phi W`), `model` (plus the
 * residual model E of RBAS), `full` (plus the lattice residuals; the only level the error bound
 * holds for). A level whose part the file lacks decodes equal to the level before it.
 * @typedef {'harmonic'|'model'|'full'} Level
 */
/** @type {readonly Level[]} */
export const LEVELS = Object.freeze(['harmonic', 'model', 'full']);
/** @type {Level} */
export const DEFAULT_LEVEL = 'full';

/**
 * Options of {@link VhmaFile#frame}, {@link VhmaFile#groupFrames} and {@link VhmaFile#frames}.
 * @typedef {object} FrameOptions
 * @property {Level} [level='full'] the decoding level
 */

/**
 * `level` checked against {@link LEVELS}.
 * @param {unknown} level
 * @returns {Level}
 */
function checkLevel(level) {
  if (level === undefined) return DEFAULT_LEVEL;
  if (!LEVELS.includes(/** @type {any} */ (level))) throw new InvalidInputError(`unknown decoding level ${JSON.stringify(level)} (one of ${LEVELS.join(', ')})`);
  return /** @type {Level} */ (level);
}

/**
 * The level ends of a level-ordered file whose HEAD and GIDX are among `critical` (read from the
 * bytes alone, unchecked), or null for any other file.
 * @param {import('./container.js').Chunk[]} critical
 * @returns {{harmonic: number, model: number}|null}
 */
function rawLevelEnds(critical) {
  const head = critical[0];
  if (!head || head.type !== 'HEAD' || head.payload.length !== 72) return null;
  const hv = new DataView(head.payload.buffer, head.payload.byteOffset, 72);
  if (!(hv.getUint32(64, true) & FLAG_LEVEL_ORDER)) return null;
  const gidx = critical.find((c) => c.type === 'GIDX');
  if (!gidx || gidx.payload.length < 16) return null;
  const gv = new DataView(gidx.payload.buffer, gidx.payload.byteOffset, 16);
  return { harmonic: Number(gv.getBigUint64(0, true)), model: Number(gv.getBigUint64(8, true)) };
}

/**
 * The level a level prefix holds (spec section 9.3) when bytes that end at a chunk boundary before
 * IEND end exactly at one of the level ends its GIDX states; a TruncatedError otherwise.
 * @param {import('./container.js').Chunk[]} chunks every chunk of the bytes
 * @param {import('./container.js').Chunk[]} critical the critical ones
 * @param {number} n the byte count
 * @returns {'harmonic'|'model'}
 */
function prefixLevel(chunks, critical, n) {
  const ends = rawLevelEnds(critical);
  if (ends && n === ends.model) return 'model'; // (also where the two ends coincide: no RBAS)
  if (ends && n === ends.harmonic) return 'harmonic';
  throw truncatedBeforeIend(chunks.length, ends
    ? `, and not at a level end (the harmonic level ends at byte ${ends.harmonic}, the model level at ${ends.model})` : '');
}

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
 * Parse and check a whole .vhma file, or a level prefix of a level-ordered one (format 1.4, spec
 * section 9.3: the file's first bytes up to the harmonic end or the model end that its GIDX
 * states, without IEND), which decodes at the levels it holds ({@link VhmaFile#levels}; a finer
 * level is a TruncatedError). Bytes that end anywhere else before IEND are a TruncatedError.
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
 *
 * A group of a file in group order (no flags bit 3) decodes at every level once its FGRP chunk has
 * arrived. A level-ordered file (format 1.4) arrives level by level: group g decodes at `harmonic`
 * once its FGRP chunk has arrived (so every frame does once the bytes reach the harmonic end), at
 * `model` once RBAS has too (the model end), and at `full` once its FRES chunk has
 * ({@link VhmaFile#groupLevel}, {@link VhmaFile#groupsAvailableAt}). Until the file is complete, the
 * work limits take the payload size from what GIDX declares: the FGRP and FRES entries' lengths,
 * and for RBAS the span between the two level ends (at most one chunk's size).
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
    const n = this.bytes.length;
    const { version, chunks, complete } = readContainer(this.bytes, { partial, boundary: !partial });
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
    /**
     * For a level prefix of a level-ordered file (spec section 9.3, format 1.4), the level end its
     * bytes stop at: `'harmonic'` or `'model'` (the finest level it holds, {@link VhmaFile#heldLevel});
     * null for a whole file and for a file still arriving ({@link openPartial}).
     * @type {'harmonic'|'model'|null}
     */
    this.prefix = !complete && !partial ? prefixLevel(chunks, critical, n) : null;
    if (!critical.length || critical[0].type !== 'HEAD') throw new CorruptDataError('the first chunk must be HEAD');
    const h = parseHead(critical[0].payload, version);
    this.header = h;
    checkOrder(critical, !complete, h.levelOrdered);
    /** @type {Record<string, import('./container.js').Chunk[]>} */
    const by = {};
    for (const c of critical) (by[c.type] ??= []).push(c);
    const gidx = unpackGidx(by.GIDX[0].payload, h);
    /** GIDX's entries, one per group, for its FGRP chunk */
    this.entries = gidx;
    /** a level-ordered file's FRES entries (one per group with residuals), else empty */
    this.residualEntries = gidx.residuals ?? [];
    /**
     * A level-ordered file's level ends from GIDX (byte offsets: the bytes up to each are a level
     * prefix, spec section 9.3), else null.
     * @type {{harmonic: number, model: number}|null}
     */
    this.levelEnds = h.levelOrdered ? { harmonic: gidx.harmonicEnd, model: gidx.modelEnd } : null;
    // the payload size P of the work limits: while the file arrives, GIDX declares the length of
    // every group chunk still to come (each is checked against its entry when it arrives); a level
    // prefix counts the critical chunks it holds (spec section 3)
    let P;
    if (complete || this.prefix) P = payloadSize(chunks);
    else P = declaredPayloadSize(critical, h, this.entries, this.residualEntries, this.levelEnds);
    /** the payload size of spec section 3 (ancillary chunks not counted) */
    this.payloadSize = P;
    checkWork(h, P);
    /** whether every group ends with a group check (format 1.3 on, spec section 9.1) */
    this.groupChecks = hasGroupChecks(version);
    this._model = this.groupChecks ? modelCheck(critical) : 0;
    /** the residual checks' seed M_R of a level-ordered file: M, continued over RBAS once it is here */
    this._modelR = this._model;
    /** @type {Set<number>} groups whose check has been compared */
    this._verified = new Set();
    /** @type {Set<number>} groups whose FRES residual check has been compared */
    this._verifiedResiduals = new Set();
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
      await this._parseModel(by, h, P, critical);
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
   * @param {import('./container.js').Chunk[]} critical
   */
  async _parseModel(by, h, P, critical) {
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
    this._setChunks(critical, complete);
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
   * The RBAS chunk: the residual model decoded (its work checked against the payload size), and a
   * level-ordered file's residual-check seed `M_R` continued over it (spec section 9.2).
   * @param {import('./container.js').Chunk} chunk
   */
  _setDetail(chunk) {
    const h = this.header;
    const t = now();
    const nb = earlierNeighbours(h.nPoints, this.faces, this.tets);
    // a geometric prediction (format 1.5) predicts from the decoded reference points, each point's
    // fit reading R(i), its earlier one- and two-ring (worked out only for a file that needs it)
    const fit = () => fitNeighbours(h.nPoints, this.faces, this.tets);
    // harmonic weights (format 1.6) hold a * r values, and are corrupt in a level-ordered file
    const layout = { nFunctions: h.nFunctions, levelOrdered: h.levelOrdered };
    this.detail = unpackDetail(chunk.payload, h.nPoints, h.nFrames, nb, this.reference, this.version, fit, layout);
    checkLowRankWork(h, this.detail.rank, this.payloadSize, 'RBAS');
    if (h.levelOrdered && this.groupChecks) this._modelR = extendCheck(this._model, chunk);
    measure('RBAS', t);
  }

  /**
   * The chunks after GIDX as far as they have arrived (RBAS too, wherever the layout puts it):
   * each FGRP (and FRES) chunk checked against its GIDX entry, their counts and a level-ordered
   * file's level ends against the chunks.
   * @param {import('./container.js').Chunk[]} critical
   * @param {boolean} complete
   */
  _setChunks(critical, complete) {
    const h = this.header;
    const groups = critical.filter((c) => c.type === 'FGRP');
    const fres = critical.filter((c) => c.type === 'FRES');
    const rbas = critical.find((c) => c.type === 'RBAS');
    const whole = complete || this.prefix !== null; // no more chunks will come
    const end = (c) => c.offset + 12 + c.payload.length;
    if (rbas && this.levelEnds && end(rbas) !== this.levelEnds.model) {
      throw new CorruptDataError(`GIDX: the model level ends at ${this.levelEnds.model}, not after RBAS (${end(rbas)})`);
    }
    if (rbas && !this.detail) this._setDetail(rbas);
    if (groups.length > h.nGroups || (whole && groups.length !== h.nGroups)) {
      throw new CorruptDataError(`file holds ${groups.length} frame groups; HEAD declares ${h.nGroups}`);
    }
    groups.forEach((c, g) => {
      const e = this.entries[g];
      if (e.offset !== c.offset || e.length !== c.payload.length) throw new CorruptDataError(`GIDX entry ${g} does not point at frame group ${g}`);
    });
    this._groups = groups.map((c) => c.payload);
    /** @type {Uint8Array[]} the FRES payloads of a level-ordered file, as far as they have arrived */
    this._residualChunks = [];
    /** whether the residual model (model level) is here: always in group order */
    this._modelReady = true;
    if (!this.levelEnds) return;
    if (fres.length && !h.hasResiduals) throw new CorruptDataError('FRES chunks in a file without residuals (HEAD flags bit 0 clear)');
    if (fres.length > h.nGroups || (complete && h.hasResiduals && fres.length !== h.nGroups)) {
      throw new CorruptDataError(`file holds ${fres.length} FRES chunks; HEAD declares ${h.nGroups} groups`);
    }
    fres.forEach((c, g) => {
      const e = this.residualEntries[g];
      if (e.offset !== c.offset || e.length !== c.payload.length) throw new CorruptDataError(`GIDX FRES entry ${g} does not point at the residuals of group ${g}`);
    });
    this._residualChunks = fres.map((c) => c.payload);
    const { harmonic, model } = this.levelEnds;
    // without RBAS the model level ends with the harmonic level
    const last = critical.at(-1);
    const reached = complete || this.prefix === 'model' || (last !== undefined && end(last) >= model);
    if (!rbas && model !== harmonic && reached) {
      throw new CorruptDataError(`GIDX: the model level ends at ${model}; without RBAS it ends with the harmonic level (${harmonic})`);
    }
    this._modelReady = Boolean(rbas) || (model === harmonic && groups.length === h.nGroups);
  }

  /**
   * The finest level group g decodes at with the bytes here, or null before its FGRP chunk has
   * arrived. Group order (no flags bit 3): `'full'` as soon as its chunk has arrived. Level order
   * (1.4): `'harmonic'` with its FGRP chunk, `'model'` once RBAS has arrived (or the file has
   * none), `'full'` once its FRES chunk has (or the file has no residuals); a level prefix holds
   * no more than its level ({@link VhmaFile#prefix}).
   * @param {number} g
   * @returns {Level|null}
   */
  groupLevel(g) {
    if (!(Number.isInteger(g) && g >= 0 && g < this.nGroups)) throw new InvalidInputError(`group ${g} outside 0..${this.nGroups - 1}`);
    if (g >= this._groups.length) return null;
    if (!this.levelEnds) return 'full';
    if (!this._modelReady) return 'harmonic';
    if (this.prefix) return 'model';
    return !this.header.hasResiduals || g < this._residualChunks.length ? 'full' : 'model';
  }

  /**
   * The finest level every frame decodes at with the bytes here: `'full'` for a whole file, the
   * level of a level prefix ({@link VhmaFile#prefix}); for a file still arriving, the coarsest of
   * its groups' levels (null while a group has not arrived).
   * @returns {Level|null}
   */
  get heldLevel() {
    let worst = 2;
    for (let g = 0; g < this.nGroups; g++) {
      const level = this.groupLevel(g);
      if (level === null) return null;
      worst = Math.min(worst, LEVELS.indexOf(level));
    }
    return LEVELS[worst];
  }

  /**
   * The levels at which every frame decodes with the bytes here, coarsest first: all three for a
   * whole file, `['harmonic']` or `['harmonic', 'model']` for a level prefix (a finer level is a
   * TruncatedError), fewer (or none) for a file still arriving.
   * @returns {Level[]}
   */
  get levels() {
    const held = this.heldLevel;
    return held === null ? [] : LEVELS.slice(0, LEVELS.indexOf(held) + 1);
  }

  /** How many groups have arrived (all of them once the file is complete). */
  get groupsAvailable() {
    return this.groupsAvailableAt('full');
  }

  /**
   * How many groups (the first ones: they arrive in order) decode at `level` with the bytes here.
   * @param {Level} [level='full']
   * @returns {number}
   */
  groupsAvailableAt(level = DEFAULT_LEVEL) {
    const want = LEVELS.indexOf(checkLevel(level));
    let g = 0;
    while (g < this.nGroups && LEVELS.indexOf(this.groupLevel(g) ?? 'none') >= want) g++;
    return g;
  }

  /**
   * More bytes of a file opened with {@link openPartial}: the groups (and, in a level-ordered file,
   * the levels) they complete become decodable. A level prefix opened with {@link openVhma} may be
   * extended so too, with the rest of the file: it is then a file arriving until it is complete.
   * @param {Uint8Array} bytes all bytes so far (the earlier ones unchanged)
   * @returns {boolean} whether the file is now complete (and passed every check)
   */
  extend(bytes) {
    if (this.complete) return true;
    if (this.prefix) {
      if (bytes.length <= this.size) return false;
      this.prefix = null; // more than the prefix: the rest of the file is arriving
    }
    const { chunks, complete } = readContainer(bytes, { partial: true });
    const critical = [];
    const ancillary = {};
    for (const c of chunks) {
      if (c.type[0] >= 'a') {
        if (c.type in ancillary) throw new CorruptDataError(`ancillary chunk ${c.type} repeated`);
        ancillary[c.type] = c.payload;
      } else critical.push(c);
    }
    checkOrder(critical, !complete, this.header.levelOrdered);
    this._setChunks(critical, complete);
    this.bytes = bytes;
    this.size = bytes.length;
    if (complete) {
      readContainer(bytes); // the strict whole-file check
      const P = payloadSize(chunks); // equal to the declared one in group order: every group matched its GIDX entry
      this.payloadSize = P;
      this._checkAllWork();
      this.ancillary = ancillary;
      this.meta = this._json('meta');
      this.provenance = this._json('prov');
      this.complete = true;
    }
    return complete;
  }

  /** The work limits (spec section 3) with the payload size as it is now. */
  _checkAllWork() {
    const h = this.header, P = this.payloadSize;
    checkWork(h, P);
    if (this.lowRank) checkLowRankWork(h, this.lowRank.rank, P, 'CBAS');
    if (this.detail) checkLowRankWork(h, this.detail.rank, P, 'RBAS');
  }

  /**
   * The last bytes of a file opened with {@link openPartial}: every check of a whole file runs. In
   * a level-ordered file, bytes that end exactly at a level end (a level prefix, spec section 9.3)
   * are accepted as one, with the checks of a prefix ({@link VhmaFile#prefix} is then set and the
   * file decodes at the levels it holds); bytes that end anywhere else are a TruncatedError.
   * @param {Uint8Array} bytes the whole file (or a level prefix)
   */
  finish(bytes) {
    if (this.extend(bytes)) return;
    if (this.prefix) return; // (a level prefix, and no more bytes)
    const { chunks } = readContainer(bytes, { boundary: true }); // throws: the file ends inside a chunk
    const critical = chunks.filter((c) => c.type[0] < 'a');
    this.prefix = prefixLevel(chunks, critical, bytes.length); // throws: not at a level end
    try {
      this._setChunks(critical, false); // every group's chunk is here; RBAS for the model level
      this.payloadSize = payloadSize(chunks);
      this._checkAllWork();
      this.ancillary = Object.fromEntries(chunks.filter((c) => c.type[0] >= 'a').map((c) => [c.type, c.payload]));
      this.meta = this._json('meta');
      this.provenance = this._json('prov');
    } catch (e) {
      this.prefix = null;
      throw e;
    }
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
    // (in level order the residuals are in the group's FRES chunk: spec section 9.2)
    const allowed = h.hasResiduals && !h.levelOrdered ? [1, 2] : [0];
    if (!allowed.includes(resMode)) {
      throw new CorruptDataError(`FGRP ${g}: residual mode ${resMode} not allowed here${h.levelOrdered ? ' (a level-ordered file keeps its residuals in FRES)' : ''}`);
    }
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
        // (decoded for the check: kept, so that the full level need not decode them again)
        res = rv.values;
        if (resMode === 2) runningSum(res, n, 3 * m, `FGRP ${g} residuals`);
      } else {
        r.pos = r.bytes.length;
      }
    }
    r.done();
    if (check) {
      verifyGroupCheck(stored, crc, g);
      this._verified.add(g);
    }
    if (wantResiduals && h.levelOrdered && h.hasResiduals) res = this._residualInts(g);
    return { n, k, res };
  }

  /**
   * The residual lattice triples (n x m x 3, running sums undone) of group g of a level-ordered
   * file, from its FRES chunk (spec section 9.2), whose residual check is compared the first time.
   * @param {number} g
   * @returns {Float64Array}
   */
  _residualInts(g) {
    const n = this.entries[g].count, m = this.nPoints;
    let payload = this._residualChunks[g];
    if (payload.length < 8 + CHECK_SIZE) throw new CorruptDataError(`FRES ${g}: payload of ${payload.length} bytes too short`);
    const end = payload.length - CHECK_SIZE;
    const stored = new DataView(payload.buffer, payload.byteOffset + end, CHECK_SIZE).getUint32(0, true);
    payload = payload.subarray(0, end);
    const r = new Reader(payload, `FRES ${g}`);
    const index = r.u32(), mode = r.u8(), reserved = r.u8(), reserved2 = r.u16();
    if (index !== g) throw new CorruptDataError(`FRES ${g} is labelled as group ${index}`);
    if (mode !== 1 && mode !== 2) throw new CorruptDataError(`FRES ${g}: residual mode ${mode} (must be 1 or 2)`);
    if (reserved !== 0 || reserved2 !== 0) throw new CorruptDataError(`FRES ${g}: reserved bits set`);
    const { values, used } = decodeInts(r.rest(), n * m * 3, `FRES ${g} residuals`);
    r.take(used);
    r.done();
    if (!this._verifiedResiduals.has(g)) {
      verifyGroupCheck(stored, groupCheck(this._modelR, payload.subarray(0, 8), [values]), g, 'FRES');
      this._verifiedResiduals.add(g);
    }
    if (mode === 2) runningSum(values, n, 3 * m, `FRES ${g} residuals`);
    return values;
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
   * The harmonic coefficients `W_h` (n x a x 3) of frames f0 .. f0 + n - 1 from their coefficients
   * `W`, in a file whose RBAS has harmonic weights (coding bit 3, format 1.6, spec section 7.2):
   * `W_h[t, j, c] = W[t, j, c] + V_j s Dbar[t, c] + sum_{k < r} (sigma_k H[j, k]) (s tau_k D[k, t, c])`,
   * `V_j` 1 for a vertex function (`j < nv`) and 0 for a face function. Without harmonic weights,
   * `W` itself.
   * @param {Float64Array} W
   * @param {number} f0 the first frame's index in the file
   * @param {number} n
   * @returns {Float64Array}
   */
  _harmonicOf(W, f0, n) {
    const hw = this.detail?.harmonic;
    if (!hw) return W;
    const a = this.nFunctions, nv = this.header.nCageVertices, F = this.nFrames;
    const { mean, comps } = this.detail;
    const { rank: r, weights } = hw;
    const Wh = new Float64Array(n * a * 3);
    for (let t = 0; t < n; t++) {
      const f = f0 + t;
      for (let j = 0; j < a; j++) {
        for (let c = 0; c < 3; c++) {
          // the components' sum first, then the mean on the vertex functions, then W (the Python
          // decoder's order; the spec's tolerance of section 12.1 allows any)
          let e = 0;
          for (let k = 0; k < r; k++) e += weights[j * r + k] * comps[(k * F + f) * 3 + c];
          if (j < nv) e += mean[f * 3 + c];
          const i = (t * a + j) * 3 + c;
          Wh[i] = W[i] + e;
        }
      }
    }
    for (let i = 0; i < Wh.length; i++) {
      if (!(Math.abs(Wh[i]) <= MAX_MAGNITUDE)) throw new CorruptDataError('RBAS: harmonic coefficients beyond +-1e30 (or not finite)');
    }
    return Wh;
  }

  /**
   * The coefficients of group g that a decoder reports, (n x a x 3): the harmonic coefficients `W`
   * (spec section 10, step 3), or `W_h` in a file whose RBAS has harmonic weights (format 1.6,
   * section 10.2).
   * @param {number} g
   * @returns {Float64Array}
   */
  groupCoefficients(g) {
    this._checkGroup(g, 'harmonic');
    const { n, k } = this._groupInts(g, false);
    return this._harmonicOf(this._coefficientsOf(k, n), this.entries[g].first, n);
  }

  /**
   * Harmonic coefficients of every frame (F x a x 3): `W`, or `W_h` with harmonic weights (format
   * 1.6, {@link VhmaFile#groupCoefficients}).
   * @returns {Float64Array}
   */
  coefficients() {
    const a = this.nFunctions;
    const out = new Float64Array(this.nFrames * a * 3);
    for (let g = 0; g < this.nGroups; g++) out.set(this.groupCoefficients(g), this.entries[g].first * a * 3);
    return out;
  }

  /**
   * Group g's coefficients and (for the full level) residual integers, decoded once (the two
   * latest groups are kept), and the coefficients `Wh` the harmonic level maps: `W_h` in a file
   * with harmonic weights (format 1.6; made, and so checked, at every level: a harmonic
   * coefficient beyond 1e30 is corrupt whichever level is decoded), else `W` itself.
   * @param {number} g
   * @param {Level} [level='full']
   * @returns {{n: number, W: Float64Array, Wh: Float64Array, res: Float64Array|null}}
   */
  _groupData(g, level = DEFAULT_LEVEL) {
    this._cache ??= new Map();
    const full = level === 'full';
    let d = this._cache.get(g);
    if (!d) {
      const t = now();
      const { n, k, res } = this._groupInts(g, full);
      const W = this._coefficientsOf(k, n);
      d = { n, W, Wh: this._harmonicOf(W, this.entries[g].first, n), res };
      measure(`FGRP ${g}`, t);
      this._cache.set(g, d);
      if (this._cache.size > 2) this._cache.delete(this._cache.keys().next().value);
    }
    if (full && this.header.hasResiduals && !d.res) {
      const t = now();
      d.res = this.header.levelOrdered ? this._residualInts(g) : this._groupInts(g, true).res;
      measure(`residuals of group ${g}`, t);
    }
    return d;
  }

  /**
   * Decoded frames t0 .. t1 - 1 of group g (local indices), ((t1 - t0) x m x 3) float64, at decoding
   * `level` (spec section 10.2): `groupFrames(g)`, `groupFrames(g, {level: 'harmonic'})`,
   * `groupFrames(g, 0, 4, {level: 'model'})`. A level the bytes do not hold is a TruncatedError for
   * a level prefix, an InvalidInputError for a file still arriving (not yet; see
   * {@link VhmaFile#groupLevel}).
   * @param {number} g
   * @param {number|FrameOptions} [t0=0] (or the options)
   * @param {number} [t1] default: the group's frame count
   * @param {FrameOptions} [options]
   * @returns {Promise<Float64Array>}
   */
  async groupFrames(g, t0 = 0, t1 = undefined, options = {}) {
    if (typeof t0 === 'object' && t0 !== null) {
      options = t0;
      t0 = 0;
    }
    const level = this._checkGroup(g, options.level);
    const h = this.header;
    const m = h.nPoints, a = h.nFunctions;
    const n = this.entries[g].count;
    t1 ??= n;
    if (!(Number.isInteger(t0) && Number.isInteger(t1) && t0 >= 0 && t0 <= t1 && t1 <= n)) {
      throw new InvalidInputError(`frames ${t0}:${t1} outside group ${g}'s 0:${n}`);
    }
    const count = t1 - t0;
    // the group's integers first: with a pool, the workers evaluate the basis meanwhile
    // the harmonic level maps W_h where the file has harmonic weights (format 1.6, spec section
    // 10.2); model and full map W and add E, which keeps the weights w
    const data = this._groupData(g, level);
    const W = level === 'harmonic' ? data.Wh : data.W;
    const res = level === 'full' ? data.res : null;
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
    if (this.detail && level !== 'harmonic') this._addDetail(out, this.entries[g].first + t0, count);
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
   * Decoded frame i (m x 3) at decoding `level` (`frame(i, {level: 'harmonic'})`; default `'full'`);
   * decodes only its group.
   * @param {number} i
   * @param {FrameOptions} [options]
   * @returns {Promise<Float64Array>}
   */
  async frame(i, options = {}) {
    if (!Number.isInteger(i)) throw new InvalidInputError(`frame index must be an integer, got ${i}`);
    if (i < 0) i += this.nFrames;
    if (!(i >= 0 && i < this.nFrames)) throw new InvalidInputError(`frame ${i} outside 0..${this.nFrames - 1}`);
    const G = this.framesPerGroup;
    const g = Math.floor(i / G);
    return this.groupFrames(g, i - g * G, i - g * G + 1, options);
  }

  /**
   * Every frame (F x m x 3) at decoding `level` (default `'full'`).
   * @param {FrameOptions} [options]
   * @returns {Promise<Float64Array>}
   */
  async frames(options = {}) {
    const m3 = 3 * this.nPoints;
    const out = new Float64Array(this.nFrames * m3);
    for (let g = 0; g < this.nGroups; g++) out.set(await this.groupFrames(g, options), this.entries[g].first * m3);
    return out;
  }

  /**
   * Refuse a group index outside the file, an unknown level, and a level group g does not hold.
   * @param {number} g
   * @param {unknown} [level='full']
   * @returns {Level}
   */
  _checkGroup(g, level = DEFAULT_LEVEL) {
    const want = checkLevel(level);
    const held = this.groupLevel(g);
    if (held !== null && LEVELS.indexOf(held) >= LEVELS.indexOf(want)) return want;
    if (this.prefix) {
      throw new TruncatedError(`a level prefix (the first ${this.size} bytes, up to the ${this.prefix} level's end) holds ` +
        `the ${this.levels.join(' and ')} level${this.levels.length > 1 ? 's' : ''} only; the ${want} level needs the rest of the file`);
    }
    if (held === null) throw new InvalidInputError(`group ${g} has not arrived yet`);
    throw new InvalidInputError(`group ${g} has not arrived yet at the ${want} level (it decodes at ${held})`);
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
      layout: h.levelOrdered ? 'level-ordered' : 'group-ordered', levelEnds: this.levelEnds,
      heldLevel: this.heldLevel, prefix: this.prefix,
      // the RBAS residual model (spec section 7.2); harmonicWeights: the rank r of its harmonic
      // weights (format 1.6), 0 without them
      residualModel: this.detail ? {
        space: this.detail.space === 0 ? 'shape' : 'trajectory', rank: this.detail.rank,
        meshPrediction: this.detail.prediction, contextCoded: this.detail.context,
        geometricPrediction: this.detail.geometry > 0, harmonicWeights: this.detail.harmonic?.rank ?? 0,
      } : null,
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
 * The payload size P of the work limits (spec section 3) of a file still arriving, from what GIDX
 * declares: the chunks here up to GIDX, the FGRP (and FRES) entries' lengths and, in a
 * level-ordered file, the span between the harmonic end and the model end for RBAS (the bytes of
 * RBAS and of any ancillary chunk beside it, at most one chunk's size: an upper bound of RBAS's
 * share). The real size is checked again once the file is complete.
 * @param {import('./container.js').Chunk[]} critical
 * @param {import('./chunks.js').Header} h
 * @param {import('./chunks.js').GidxEntry[]} entries
 * @param {import('./chunks.js').GidxEntry[]} residualEntries
 * @param {{harmonic: number, model: number}|null} levelEnds
 * @returns {number}
 */
function declaredPayloadSize(critical, h, entries, residualEntries, levelEnds) {
  const later = h.levelOrdered ? new Set(['FGRP', 'RBAS', 'FRES']) : new Set(['FGRP']);
  let P = payloadSize(critical.filter((c) => !later.has(c.type)));
  for (const e of [...entries, ...residualEntries]) P += 12 + e.length;
  if (levelEnds) P += Math.min(levelEnds.model - levelEnds.harmonic, MAX_FRAMED_CHUNK);
  return P;
}

/**
 * @param {import('./container.js').Chunk[]} critical
 * @param {boolean} [partial=false] a file still arriving (or a level prefix): its later chunks may be missing
 * @param {boolean} [levelOrdered=false] the order of a level-ordered file (format 1.4, spec section 9.2)
 */
function checkOrder(critical, partial = false, levelOrdered = false) {
  const order = levelOrdered ? LEVEL_ORDER : CRITICAL_ORDER;
  const kinds = critical.map((c) => c.type);
  if (!kinds.length || kinds[0] !== 'HEAD') throw new CorruptDataError('the first chunk must be HEAD');
  let last = -1;
  for (const c of critical) {
    const r = order.indexOf(c.type);
    if (r < 0) {
      throw new CorruptDataError(`unknown critical chunk ${c.type} at offset ${c.offset}` +
        (c.type === 'FRES' ? ' (FRES belongs to level-ordered files only)' : ''));
    }
    if (r < last || (r === last && !REPEATED.has(c.type))) throw new CorruptDataError(`chunk ${c.type} at offset ${c.offset} is out of order or repeated`);
    last = r;
  }
  for (const req of order) {
    if (partial && order.indexOf(req) > last) continue;
    if (!OPTIONAL.has(req) && !REPEATED.has(req) && !kinds.includes(req)) throw new CorruptDataError(`required chunk ${req} is missing`);
  }
}
