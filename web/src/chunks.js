/**
 * The critical chunks' payloads: HEAD (section 3), REFS (4), CONN (5), CAGE (6), QPAR (7), CBAS
 * (7.1), RBAS (7.2, with the geometric prediction of format 1.5 and the harmonic weights of format
 * 1.6), GIDX (8).
 * @module chunks
 */
import { CorruptDataError, InvalidInputError } from './errors.js';
import { Reader } from './reader.js';
import { decodeInts, cumsum } from './intblock.js';
import { decompress } from './zstd.js';
import { decodeRows, chainNeighbours, exactSum } from './context.js';
import { checkHeader, decodeDraco, POINT_CLOUD, TRIANGULAR_MESH, SEQUENTIAL, EDGEBREAKER } from './draco.js';

export const FLAG_RESIDUALS = 1;
export const FLAG_EXTERNAL_REFERENCE = 2;
export const FLAG_BCC_RESIDUALS = 4;
/** HEAD flags bit 3 (format 1.4): the level-ordered layout of spec section 9.2 */
export const FLAG_LEVEL_ORDER = 8;
const KNOWN_FLAGS = 15;
/** the first format version that defines flags bit 3 (level order, spec section 9.2) */
export const LEVEL_ORDER_VERSION = [1, 4];
/** the first format version that defines RBAS coding bit 2 (geometric prediction, spec section 7.2) */
export const GEOMETRIC_VERSION = [1, 5];
/** the first format version that defines RBAS coding bit 3 (harmonic weights, spec section 7.2) */
export const HARMONIC_VERSION = [1, 6];
/** RBAS coding bit 3 (format 1.6, trajectory space only): harmonic weights follow the weights */
export const RBAS_HARMONIC = 8;
/** the ridge exponents `g` an RBAS geometric prediction may state (`lambda = t 2^-g`, spec section 7.2) */
export const MIN_RIDGE_EXPONENT = 1;
export const MAX_RIDGE_EXPONENT = 40;
export const MAX_MAGNITUDE = 1e30;
const WORK_FLOOR = 2 ** 20;
/** basis terms m a a file may demand per byte of its payload size (spec section 3) */
const BASIS_WORK_PER_BYTE = 1024;
/** frame-group values 3 n (m + a) (and low-rank models' 3 r (m + a)) per byte of payload size */
const GROUP_WORK_PER_BYTE = 4096;
/** covering radius per unit step of the cube and body-centred cubic lattices (spec section 3) */
const CUBE_RADIUS = Math.sqrt(3.0) / 2.0;
const BCC_RADIUS = Math.sqrt(5.0) / 4.0;
const STEP_TOLERANCE = 1e-12;
const MAX_RANK = 1024;
const TWO52 = 2 ** 52;
const TWO53 = 2 ** 53;
/**
 * RBAS coding byte bits (spec section 7.2): 0 prediction, 1 context, 2 geometric (format 1.5): the
 * values bits 0-2 may take; bit 3 (harmonic weights, format 1.6, {@link RBAS_HARMONIC}) may be set
 * beside any of them
 */
const RBAS_CODINGS = new Set([0, 1, 2, 3, 5, 7]);

/**
 * @typedef {object} Header
 * @property {number} nFrames
 * @property {number} nPoints
 * @property {number} framesPerGroup
 * @property {number} nGroups
 * @property {number} nCageVertices
 * @property {number} nCageFaces
 * @property {number} nFunctions
 * @property {number} fps
 * @property {number} maxError
 * @property {number} residualStep
 * @property {number} coefficientStep
 * @property {number} diagonal
 * @property {number} flags
 * @property {boolean} hasResiduals
 * @property {boolean} levelOrdered flags bit 3 (format 1.4): the level order of spec section 9.2
 */

/**
 * @param {Uint8Array} payload
 * @param {[number, number]} [version] the file header's version: flags bit 3 is corrupt below 1.4
 *   (default: a 1.4 file)
 * @returns {Header}
 */
export function parseHead(payload, version = LEVEL_ORDER_VERSION) {
  if (payload.length !== 72) throw new CorruptDataError(`HEAD chunk has ${payload.length} bytes, expected 72`);
  const r = new Reader(payload, 'HEAD');
  const [F, m, G, ng, nv, nf] = [r.u32(), r.u32(), r.u32(), r.u32(), r.u32(), r.u32()];
  const [fps, maxError, rstep, cstep, diag] = [r.f64(), r.f64(), r.f64(), r.f64(), r.f64()];
  const flags = r.u32();
  const reserved = r.u32();
  const bad = (msg) => { throw new CorruptDataError(`HEAD: ${msg}`); };
  if (reserved !== 0) bad('reserved field must be 0');
  if (flags & ~KNOWN_FLAGS) bad(`unknown flag bits ${flags & ~KNOWN_FLAGS}`);
  const levelOrdered = Boolean(flags & FLAG_LEVEL_ORDER);
  const [major, minor] = version;
  if (levelOrdered && major === LEVEL_ORDER_VERSION[0] && minor < LEVEL_ORDER_VERSION[1]) {
    bad(`flags bit 3 (level order) in a format ${major}.${minor} file (it needs format 1.4)`);
  }
  if (!(F >= 1 && F <= 2 ** 24)) bad(`frame count ${F} outside 1..${2 ** 24}`);
  if (!(m >= 1 && m <= 2 ** 26)) bad(`point count ${m} outside 1..${2 ** 26}`);
  if (!(G >= 1 && G <= 4096)) bad(`frames per group ${G} outside 1..4096`);
  if (ng !== Math.ceil(F / G)) bad(`${ng} groups cannot hold ${F} frames of ${G} per group`);
  if (!(nv >= 4 && nv <= 2 ** 17) || !(nf >= 4 && nf <= 200000)) bad(`cage size ${nv} vertices / ${nf} faces is impossible`);
  for (const [name, value] of [['fps', fps], ['coefficient step', cstep], ['diagonal', diag]]) {
    if (!(Number.isFinite(value) && value >= 1 / MAX_MAGNITUDE && value <= MAX_MAGNITUDE)) {
      bad(`${name} must be a positive number within 1e-30..1e30, got ${value}`);
    }
  }
  const hasResiduals = Boolean(flags & FLAG_RESIDUALS);
  for (const [name, value] of [['max error', maxError], ['residual step', rstep]]) {
    if (!Number.isFinite(value) || value < 0 || (value > 0) !== hasResiduals) bad(`${name} ${value} is inconsistent with the residual flag`);
    if (value && !(value >= 1 / MAX_MAGNITUDE && value <= MAX_MAGNITUDE)) bad(`${name} ${value} is outside 1e-30..1e30`);
  }
  if (hasResiduals) {
    // the lattice must be able to keep the bound: its covering radius times the step within it
    const radius = flags & FLAG_BCC_RESIDUALS ? BCC_RADIUS : CUBE_RADIUS;
    if (rstep * radius > maxError * (1 + STEP_TOLERANCE)) {
      bad(`residual step ${rstep} on the ${flags & FLAG_BCC_RESIDUALS ? 'body-centred cubic' : 'cube'} lattice ` +
        `cannot keep the stated bound ${maxError} (covering radius ${rstep * radius})`);
    }
  }
  return {
    nFrames: F, nPoints: m, framesPerGroup: G, nGroups: ng, nCageVertices: nv, nCageFaces: nf, nFunctions: nv + nf,
    fps, maxError, residualStep: rstep, coefficientStep: cstep, diagonal: diag, flags, hasResiduals, levelOrdered,
  };
}

/**
 * Refuse a file whose basis evaluation or group decoding is more work than its payload justifies
 * (spec section 3, "Work limits"): `m a <= 2^20 + 1024 P` and `3 min(G, F) (m + a) <= 2^20 + 4096 P`.
 * @param {Header} h
 * @param {number} payload the payload size `P` ({@link import('./container.js').payloadSize}):
 *   ancillary chunks not counted
 */
export function checkWork(h, payload) {
  const m = h.nPoints, a = h.nFunctions;
  if (m * a > WORK_FLOOR + BASIS_WORK_PER_BYTE * payload) {
    throw new CorruptDataError(`HEAD: evaluating ${a} basis functions at ${m} points is more work than a payload of ${payload} bytes can justify`);
  }
  const n = Math.min(h.framesPerGroup, h.nFrames);
  if (3 * n * (m + a) > WORK_FLOOR + GROUP_WORK_PER_BYTE * payload) {
    throw new CorruptDataError(`HEAD: a frame group of ${n} frames x ${m} points is more than a payload of ${payload} bytes can justify`);
  }
}

/**
 * The group work limit of spec section 3 for a low-rank model: `3 r (m + a) <= 2^20 + 4096 P`.
 * @param {Header} h
 * @param {number} rank
 * @param {number} payload the payload size `P`
 * @param {string} chunk
 */
export function checkLowRankWork(h, rank, payload, chunk) {
  if (3 * rank * (h.nPoints + h.nFunctions) > WORK_FLOOR + GROUP_WORK_PER_BYTE * payload) {
    throw new CorruptDataError(`${chunk}: a rank-${rank} model over ${h.nPoints} points is more than a payload of ${payload} bytes can justify`);
  }
}

/** @param {ArrayLike<number>} arr @param {number} n @returns {boolean} */
function isPermutation(arr, n) {
  if (arr.length !== n) return false;
  const seen = new Uint8Array(n);
  for (let i = 0; i < n; i++) {
    const v = arr[i];
    if (!(v >= 0 && v < n) || seen[v]) return false;
    seen[v] = 1;
  }
  return true;
}

/**
 * SHA-256 of bytes (WebCrypto).
 * @param {Uint8Array} bytes
 * @returns {Promise<Uint8Array>}
 */
async function sha256(bytes) {
  return new Uint8Array(await globalThis.crypto.subtle.digest('SHA-256', bytes));
}

export const METHOD_NAMES = ['raw', 'draco-mesh', 'draco-points', 'external', 'draco-mapped', 'draco-reordered'];

/**
 * Decode REFS to the reference points (and faces when the method carries them).
 * @param {Uint8Array} payload
 * @param {number} m
 * @param {{draco?: any, reference?: Float64Array}} options
 * @returns {Promise<{points: Float64Array, faces: Int32Array|null, method: string}>}
 */
export async function decodeReference(payload, m, options) {
  const r = new Reader(payload, 'REFS');
  const kind = r.u8();
  const count = r.u32();
  if (count !== m) throw new CorruptDataError(`REFS holds ${count} points but HEAD declares ${m}`);
  let points;
  let faces = null;
  if (kind === 3) {
    const digest = r.take(32);
    r.done();
    const ext = options.reference;
    if (!ext) throw new InvalidInputError('this file stores only a hash of its reference shape; pass the reference');
    if (ext.length !== 3 * m) throw new InvalidInputError(`the supplied reference has ${ext.length / 3} points; the file needs ${m}`);
    const bytes = new Uint8Array(Float64Array.from(ext).buffer); // little-endian on every platform this runs on
    const got = await sha256(bytes);
    if (!got.every((b, i) => b === digest[i])) throw new InvalidInputError('the supplied reference does not match the hash stored in the file');
    return { points: Float64Array.from(ext), faces: null, method: 'external' };
  }
  const data = r.blob();
  if (kind === 0) {
    r.done();
    if (24 * m > 1024 * Math.max(data.length, 1)) throw new CorruptDataError(`REFS declares ${m} points but holds only ${data.length} bytes`);
    const raw = decompress(data, 24 * m, 'REFS');
    points = new Float64Array(3 * m);
    const dv = new DataView(raw.buffer, raw.byteOffset, raw.byteLength);
    for (let i = 0; i < 3 * m; i++) points[i] = dv.getFloat64(8 * i, true);
  } else if (kind === 1 || kind === 2 || kind === 4 || kind === 5) {
    if (m > 64 * Math.max(data.length, 1)) throw new CorruptDataError(`REFS declares ${m} points but holds only ${data.length} bytes of Draco data`);
    const geometry = kind === 2 ? POINT_CLOUD : TRIANGULAR_MESH;
    const methods = kind === 4 || kind === 5 ? [SEQUENTIAL, EDGEBREAKER] : [SEQUENTIAL];
    checkHeader(data, geometry, methods, m, 'REFS');
    const d = decodeDraco(options.draco, data, kind !== 2, 'REFS');
    if (d.nPoints !== m) throw new CorruptDataError(`REFS Draco data holds ${d.nPoints} points, expected ${m}`);
    points = d.points;
    if (kind !== 2) {
      faces = d.faces;
      if (!faces || faces.length === 0) throw new CorruptDataError('REFS Draco mesh holds no faces');
      for (let i = 0; i < faces.length; i++) {
        if (faces[i] < 0 || faces[i] >= m) throw new CorruptDataError('REFS Draco mesh faces index points out of range');
      }
    }
    if (kind === 4) {
      const k = faces.length / 3;
      const vals = [];
      for (const [n, what] of [[m, 'vertex map'], [k, 'face map'], [k, 'corner rotations']]) {
        const { values, used } = decodeInts(r.rest(), n, `REFS ${what}`);
        r.take(used);
        vals.push(values);
      }
      r.done();
      const vmap = cumsum(vals[0], 'REFS vertex map');
      const fmap = cumsum(vals[1], 'REFS face map');
      const rot = vals[2];
      if (!isPermutation(vmap, m)) throw new CorruptDataError('REFS vertex map is not a permutation');
      if (!isPermutation(fmap, k)) throw new CorruptDataError('REFS face map is not a permutation');
      for (let i = 0; i < k; i++) if (!(rot[i] >= 0 && rot[i] <= 2)) throw new CorruptDataError('REFS corner rotations must be 0, 1 or 2');
      const inv = new Int32Array(m);
      for (let i = 0; i < m; i++) inv[vmap[i]] = i;
      const out = new Int32Array(3 * k);
      for (let j = 0; j < k; j++) {
        const t = fmap[j];
        for (let c = 0; c < 3; c++) out[3 * j + c] = inv[faces[3 * t + ((c - rot[j] + 3) % 3)]];
      }
      faces = out;
      const pts = new Float64Array(3 * m);
      for (let i = 0; i < m; i++) for (let c = 0; c < 3; c++) pts[3 * i + c] = points[3 * vmap[i] + c];
      points = pts;
    } else {
      r.done();
    }
  } else {
    throw new CorruptDataError(`REFS: unknown reference coding method ${kind}`);
  }
  for (let i = 0; i < points.length; i++) {
    if (!Number.isFinite(points[i])) throw new CorruptDataError('REFS: reference holds non-finite coordinates');
    if (Math.abs(points[i]) > 1e30) throw new CorruptDataError('REFS: reference coordinates beyond +-1e30');
  }
  return { points, faces, method: METHOD_NAMES[kind] };
}

/**
 * @typedef {object} Connectivity
 * @property {Int32Array|null} faces
 * @property {Int32Array|null} tets
 * @property {{indices: Int32Array, offsets: Int32Array}|null} polygons
 * @property {Int32Array|null} components offsets, m at the end
 */

/**
 * @param {Uint8Array} payload
 * @param {number} m
 * @returns {Connectivity}
 */
export function decodeConnectivity(payload, m) {
  const r = new Reader(payload, 'CONN');
  const count = r.u8();
  /** @type {Connectivity} */
  const conn = { faces: null, tets: null, polygons: null, components: null };
  const seen = new Set();
  let polyIdx = null;
  let polySizes = null;
  for (let b = 0; b < count; b++) {
    const tag = r.u8();
    const rows = r.u32();
    const width = r.u32();
    if (seen.has(tag)) throw new CorruptDataError(`CONN: block ${tag} repeated`);
    seen.add(tag);
    if (!(tag >= 1 && tag <= 5)) throw new CorruptDataError(`CONN: unknown block tag ${tag}`);
    const expectedWidth = tag === 1 ? 3 : tag === 2 ? 4 : 1;
    const limit = 64 * m * width + 2 ** 16;
    if (width !== expectedWidth || rows > 2 ** 28 || rows * width > limit) {
      throw new CorruptDataError(`CONN: block ${tag} declares an impossible size (${rows} x ${width})`);
    }
    const { values, used } = decodeInts(r.rest(), rows * width, `CONN block ${tag}`);
    r.take(used);
    if (tag <= 3) {
      const flat = cumsum(values, `CONN block ${tag}`);
      for (let i = 0; i < flat.length; i++) {
        if (flat[i] < 0 || flat[i] >= m) throw new CorruptDataError(`CONN: block ${tag} indexes points outside 0..${m - 1}`);
      }
      const ints = Int32Array.from(flat);
      if (tag === 1) conn.faces = ints;
      else if (tag === 2) conn.tets = ints;
      else polyIdx = ints;
    } else if (tag === 4) {
      for (let i = 0; i < values.length; i++) if (values[i] < 1) throw new CorruptDataError('CONN: polygon sizes must be positive');
      polySizes = values;
    } else {
      for (let i = 0; i < values.length; i++) if (values[i] < 0) throw new CorruptDataError('CONN: component sizes must not be negative');
      const offsets = new Int32Array(values.length + 1);
      let s = 0;
      for (let i = 0; i < values.length; i++) {
        s += values[i];
        if (s > m) throw new CorruptDataError('CONN: components do not cover the points');
        offsets[i + 1] = s;
      }
      if (s !== m) throw new CorruptDataError('CONN: components do not cover the points');
      conn.components = offsets;
    }
  }
  r.done();
  if ((polyIdx === null) !== (polySizes === null)) throw new CorruptDataError('CONN: polygon indices and sizes must come together');
  if (polyIdx) {
    const offsets = new Int32Array(polySizes.length + 1);
    let s = 0;
    for (let i = 0; i < polySizes.length; i++) {
      s += polySizes[i];
      if (s > polyIdx.length) throw new CorruptDataError('CONN: polygon sizes do not add up to the index count');
      offsets[i + 1] = s;
    }
    if (s !== polyIdx.length) throw new CorruptDataError('CONN: polygon sizes do not add up to the index count');
    conn.polygons = { indices: polyIdx, offsets };
  }
  return conn;
}

/**
 * @param {Uint8Array} payload
 * @param {Header} h
 * @param {any} draco
 * @returns {{vertices: Float64Array, faces: Int32Array}}
 */
export function unpackCage(payload, h, draco) {
  const r = new Reader(payload, 'CAGE');
  const nv = r.u32();
  const nf = r.u32();
  if (nv !== h.nCageVertices || nf !== h.nCageFaces) {
    throw new CorruptDataError(`CAGE holds ${nv}/${nf} vertices/faces; HEAD declares ${h.nCageVertices}/${h.nCageFaces}`);
  }
  const width = r.u8();
  let vertices;
  let faces;
  if (width === 0) {
    const data = r.blob();
    r.done();
    checkHeader(data, TRIANGULAR_MESH, [EDGEBREAKER], nv, 'CAGE');
    const d = decodeDraco(draco, data, true, 'CAGE');
    if (d.nPoints !== nv || !d.faces || d.nFaces !== nf) {
      throw new CorruptDataError(`CAGE: the Draco mesh does not hold ${nv} vertices and ${nf} faces`);
    }
    vertices = d.points;
    faces = d.faces;
  } else {
    if (width !== 4 && width !== 8) throw new CorruptDataError(`CAGE: vertex width ${width} must be 0 (Draco), 4 or 8 bytes`);
    const vblob = r.blob();
    if (3 * width * nv > 1024 * Math.max(vblob.length, 1)) throw new CorruptDataError('CAGE: vertex data too short for the declared size');
    if (nf > 64 * payload.length) throw new CorruptDataError(`CAGE: ${nf} faces cannot fit in ${payload.length} bytes`);
    const raw = decompress(vblob, 3 * width * nv, 'CAGE vertices');
    const dv = new DataView(raw.buffer, raw.byteOffset, raw.byteLength);
    vertices = new Float64Array(3 * nv);
    for (let i = 0; i < 3 * nv; i++) vertices[i] = width === 4 ? dv.getFloat32(4 * i, true) : dv.getFloat64(8 * i, true);
    const { values, used } = decodeInts(r.rest(), 3 * nf, 'CAGE faces');
    r.take(used);
    r.done();
    faces = Int32Array.from(cumsum(values, 'CAGE faces').map((v) => (v >= 0 && v < nv ? v : -1)));
  }
  for (let i = 0; i < faces.length; i++) if (faces[i] < 0 || faces[i] >= nv) throw new CorruptDataError('CAGE: face indices out of range');
  for (let i = 0; i < vertices.length; i++) {
    if (!Number.isFinite(vertices[i])) throw new CorruptDataError('CAGE: non-finite vertex coordinates');
    if (Math.abs(vertices[i]) > MAX_MAGNITUDE) throw new CorruptDataError('CAGE: vertex coordinates beyond +-1e30');
  }
  return { vertices, faces };
}

/**
 * Per-function step exponents.
 * @param {Uint8Array} payload
 * @param {Header} h
 * @returns {Float64Array}
 */
export function unpackQpar(payload, h) {
  const a = h.nFunctions;
  let e;
  if (payload.length === a) {
    e = Float64Array.from(new Int8Array(payload.buffer, payload.byteOffset, a));
  } else {
    const { values, used } = decodeInts(payload, a, 'QPAR');
    if (used !== payload.length) throw new CorruptDataError(`QPAR: ${payload.length - used} bytes after its integer block`);
    for (let i = 0; i < a; i++) if (Math.abs(values[i]) > 255) throw new CorruptDataError('QPAR: exponent steps outside -255..255');
    e = cumsum(values, 'QPAR');
    for (let i = 0; i < a; i++) if (Math.abs(e[i]) > 127) throw new CorruptDataError('QPAR: exponents outside -127..127');
  }
  for (let i = 0; i < a; i++) if (Math.abs(e[i]) > 100) throw new CorruptDataError('QPAR: step exponent out of range');
  return e;
}

/**
 * @typedef {object} LowRank
 * @property {number} rank
 * @property {number} weightStep
 * @property {Float64Array} mean a x 3
 * @property {Float64Array} basis rank x a x 3
 */

/**
 * @param {Uint8Array} payload
 * @param {number} a
 * @returns {LowRank}
 */
export function unpackLowRank(payload, a) {
  const r = new Reader(payload, 'CBAS');
  const rank = r.u32();
  const exponent = r.i32();
  if (!(rank >= 1 && rank <= MAX_RANK)) throw new CorruptDataError(`CBAS: rank ${rank} outside 1..${MAX_RANK}`);
  if (!(exponent >= -64 && exponent <= 64)) throw new CorruptDataError(`CBAS: weight exponent ${exponent} out of range`);
  if (rank * a * 3 > 16 * payload.length + 4096) throw new CorruptDataError(`CBAS: rank ${rank} impossible for ${payload.length} bytes`);
  const mean = decodeInts(r.rest(), 3 * a, 'CBAS mean');
  r.take(mean.used);
  const basis = decodeInts(r.rest(), rank * a * 3, 'CBAS basis');
  r.take(basis.used);
  r.done();
  return { rank, weightStep: 2 ** -exponent, mean: mean.values, basis: basis.values };
}

/**
 * Call `add(p, q)` for every edge of spec section 7.2, in order: (f0, f1), (f1, f2), (f2, f0) of every
 * triangle face, then the six pairs of every tetrahedron (pairs of equal points included: callers skip
 * them).
 * @param {Int32Array|null} faces
 * @param {Int32Array|null} tets
 * @param {(p: number, q: number) => void} add
 */
function forEachEdge(faces, tets, add) {
  const nf = faces ? faces.length / 3 : 0;
  const nt = tets ? tets.length / 4 : 0;
  for (let f = 0; f < 3 * nf; f += 3) {
    add(faces[f], faces[f + 1]); add(faces[f + 1], faces[f + 2]); add(faces[f + 2], faces[f]);
  }
  for (let t = 0; t < 4 * nt; t += 4) {
    add(tets[t], tets[t + 1]); add(tets[t], tets[t + 2]); add(tets[t], tets[t + 3]);
    add(tets[t + 1], tets[t + 2]); add(tets[t + 1], tets[t + 3]); add(tets[t + 2], tets[t + 3]);
  }
}

/**
 * For each point its mesh neighbours with lower indices, the highest first, at most 8 (null without
 * faces or tetrahedra).
 * @param {number} m
 * @param {Int32Array|null} faces
 * @param {Int32Array|null} tets
 * @returns {import('./context.js').Neighbours|null}
 */
export function earlierNeighbours(m, faces, tets) {
  const nf = faces ? faces.length / 3 : 0;
  const nt = tets ? tets.length / 4 : 0;
  if (!nf && !nt) return null;
  // every edge as the key hi * m + (m - 1 - lo): sorted, a point's neighbours come highest first
  const keys = new Float64Array(3 * nf + 6 * nt);
  let n = 0;
  const add = (p, q) => {
    if (p === q) return;
    const hi = p > q ? p : q, lo = p > q ? q : p;
    keys[n++] = hi * m + (m - 1 - lo);
  };
  forEachEdge(faces, tets, add);
  const sorted = keys.subarray(0, n).sort();
  const ptr = new Int32Array(m + 1);
  const idx = new Int32Array(Math.min(n, 8 * m));
  let count = 0;
  let k = 0;
  for (let i = 0; i < m; i++) {
    let taken = 0;
    let prev = -1;
    while (k < n && Math.floor(sorted[k] / m) === i) {
      const key = sorted[k++];
      if (key === prev) continue;
      prev = key;
      if (taken < 8) {
        idx[count++] = m - 1 - (key - i * m);
        taken++;
      }
    }
    ptr[i + 1] = count;
  }
  return { ptr, idx: idx.slice(0, count) };
}

/** the most points a geometric fit reads (spec section 7.2: the highest-numbered of `R(i)`) */
export const MAX_FIT_NEIGHBOURS = 12;

/**
 * For each point `i` the points its geometric fit reads, `R(i)` of spec section 7.2 (RBAS coding
 * bit 2, format 1.5): the points `j < i` paired with `i` by an edge of a triangle face or a
 * tetrahedron, and the points `l < i` paired with any such `j` (the two-ring through earlier
 * points), each once; of these the (at most) 12 with the highest indices, highest first. Every one
 * is below `i`. Null without faces or tetrahedra.
 *
 * Only the 12 highest points below `i` of each such `j`'s neighbours can be among the 12 highest of
 * the union, so each `j` contributes at most 12 (found by bisection in its sorted neighbour list):
 * the work is bounded by the edges times 12, however the degrees are spread.
 * @param {number} m
 * @param {Int32Array|null} faces
 * @param {Int32Array|null} tets
 * @returns {import('./context.js').Neighbours|null}
 */
export function fitNeighbours(m, faces, tets) {
  const nf = faces ? faces.length / 3 : 0;
  const nt = tets ? tets.length / 4 : 0;
  if (!nf && !nt) return null;
  // every edge in both directions as the key p * m + q: sorted, each point's neighbours in increasing order
  const keys = new Float64Array(2 * (3 * nf + 6 * nt));
  let n = 0;
  const add = (p, q) => {
    if (p === q) return;
    keys[n++] = p * m + q;
    keys[n++] = q * m + p;
  };
  forEachEdge(faces, tets, add);
  const sorted = keys.subarray(0, n).sort();
  // the adjacency, each unordered pair once: adj[start[p] .. start[p + 1]) increasing
  const start = new Int32Array(m + 1);
  const adj = new Int32Array(n);
  let count = 0;
  let prev = -1;
  for (let k = 0; k < n; k++) {
    const key = sorted[k];
    if (key === prev) continue;
    prev = key;
    const p = Math.floor(key / m);
    adj[count++] = key - p * m;
    start[p + 1]++;
  }
  for (let p = 0; p < m; p++) start[p + 1] += start[p];
  /** the position in adj[start[p] .. start[p + 1]) of the first neighbour of p not below i */
  const below = (p, i) => {
    let lo = start[p], hi = start[p + 1];
    while (lo < hi) {
      const mid = (lo + hi) >>> 1;
      if (adj[mid] < i) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  };
  const ptr = new Int32Array(m + 1);
  let out = new Int32Array(Math.min(MAX_FIT_NEIGHBOURS * m, n) + 16);
  let used = 0;
  const seen = new Int32Array(m).fill(-1); // seen[l] === i: l is already in R(i)
  let ring = new Int32Array(64);
  let r = 0;
  const put = (l, i) => {
    if (seen[l] === i) return;
    seen[l] = i;
    if (r === ring.length) {
      const grown = new Int32Array(2 * ring.length);
      grown.set(ring);
      ring = grown;
    }
    ring[r++] = l;
  };
  for (let i = 0; i < m; i++) {
    r = 0;
    const end = below(i, i);
    for (let a = start[i]; a < end; a++) {
      const j = adj[a];
      put(j, i);
      const stop = below(j, i);
      for (let b = stop - 1; b >= start[j] && b >= stop - MAX_FIT_NEIGHBOURS; b--) put(adj[b], i);
    }
    const kept = Math.min(r, MAX_FIT_NEIGHBOURS);
    const chosen = ring.subarray(0, r).sort().subarray(r - kept).reverse(); // the highest, highest first
    if (used + kept > out.length) {
      const grown = new Int32Array(2 * out.length + kept);
      grown.set(out.subarray(0, used));
      out = grown;
    }
    out.set(chosen, used);
    used += kept;
    ptr[i + 1] = used;
  }
  return { ptr, idx: out.slice(0, used) };
}

/**
 * @typedef {object} GeometricPredictor
 * @property {import('./context.js').Neighbours} fit the points each fit reads, `R(i)` ({@link fitNeighbours})
 * @property {Float64Array} weights the prediction weight `c_s` of each point the fit reads, aligned
 *   with `fit.idx` (zero where the point is not geometric)
 * @property {Uint8Array} geometric 1 where the point is geometric, 0 where it keeps the mean prediction
 */

/**
 * The geometric prediction's weights (RBAS coding bit 2, format 1.5, spec section 7.2): for each
 * point `i` whose fit reads `R(i) = j_0 .. j_(n-1)` (highest index first, {@link fitNeighbours}),
 * the weights `c_s` of the affine function of the reference position fitted to those points by
 * least squares with a ridge `lambda = t 2^-g` on the gradient, evaluated at `X[i]`. Every operation
 * is the spec's, in its order (float64, each rounded once, sums from their first term up); they
 * depend on the reference and `g` only, so they are worked out once per file. A point is geometric
 * when `n >= 2`, `t` and the determinant `delta` are finite and positive and every weight is finite.
 * @param {Float64Array} X the decoded reference points, m x 3
 * @param {import('./context.js').Neighbours} fit the lists `R(i)` ({@link fitNeighbours}; at most
 *   {@link MAX_FIT_NEIGHBOURS} a point, all below it)
 * @param {number} g the ridge exponent, 1..40
 * @returns {GeometricPredictor}
 */
export function geometricPredictor(X, fit, g) {
  if (!(Number.isInteger(g) && g >= MIN_RIDGE_EXPONENT && g <= MAX_RIDGE_EXPONENT)) {
    throw new RangeError(`ridge exponent ${g} outside ${MIN_RIDGE_EXPONENT}..${MAX_RIDGE_EXPONENT}`);
  }
  const { ptr, idx } = fit;
  const m = ptr.length - 1;
  const weights = new Float64Array(idx.length);
  const geometric = new Uint8Array(m);
  const ridge = 2 ** -g; // exact: lambda = t * ridge is t scaled by a power of two, as ldexp
  let most = 0;
  for (let i = 0; i < m; i++) most = Math.max(most, ptr[i + 1] - ptr[i]);
  const e = new Float64Array(3 * most);
  const c = new Float64Array(most);
  for (let i = 0; i < m; i++) {
    const a = ptr[i], n = ptr[i + 1] - a;
    if (n < 2) continue;
    const x0 = X[3 * i], x1 = X[3 * i + 1], x2 = X[3 * i + 2];
    // 1-3: d_s = X[j_s] - X[i], b = (sum_s d_s) / n, e_s = d_s - b
    for (let s = 0; s < n; s++) {
      const j = 3 * idx[a + s];
      e[3 * s] = X[j] - x0;
      e[3 * s + 1] = X[j + 1] - x1;
      e[3 * s + 2] = X[j + 2] - x2;
    }
    let b0 = e[0], b1 = e[1], b2 = e[2];
    for (let s = 1; s < n; s++) {
      b0 = b0 + e[3 * s];
      b1 = b1 + e[3 * s + 1];
      b2 = b2 + e[3 * s + 2];
    }
    b0 = b0 / n; b1 = b1 / n; b2 = b2 / n;
    for (let s = 0; s < n; s++) {
      e[3 * s] = e[3 * s] - b0;
      e[3 * s + 1] = e[3 * s + 1] - b1;
      e[3 * s + 2] = e[3 * s + 2] - b2;
    }
    // 4: S_ab = sum_s e_sa e_sb
    let s00 = e[0] * e[0], s01 = e[0] * e[1], s02 = e[0] * e[2];
    let s11 = e[1] * e[1], s12 = e[1] * e[2], s22 = e[2] * e[2];
    for (let s = 1; s < n; s++) {
      const e0 = e[3 * s], e1 = e[3 * s + 1], e2 = e[3 * s + 2];
      s00 = s00 + e0 * e0; s01 = s01 + e0 * e1; s02 = s02 + e0 * e2;
      s11 = s11 + e1 * e1; s12 = s12 + e1 * e2; s22 = s22 + e2 * e2;
    }
    // 5-6: t, lambda and M = S + lambda I
    const t = (s00 + s11) + s22;
    if (!(Number.isFinite(t) && t > 0)) continue;
    const lambda = t * ridge;
    const m00 = s00 + lambda, m11 = s11 + lambda, m22 = s22 + lambda;
    const m01 = s01, m02 = s02, m12 = s12;
    // 7: cofactors and determinant
    const a00 = m11 * m22 - m12 * m12;
    const a01 = m02 * m12 - m01 * m22;
    const a02 = m01 * m12 - m02 * m11;
    const a11 = m00 * m22 - m02 * m02;
    const a12 = m01 * m02 - m00 * m12;
    const a22 = m00 * m11 - m01 * m01;
    const delta = (m00 * a00 + m01 * a01) + m02 * a02;
    if (!(Number.isFinite(delta) && delta > 0)) continue;
    // 8: the gradient's weights gamma = M^-1 (-b)
    const r0 = -b0, r1 = -b1, r2 = -b2;
    const g0 = ((a00 * r0 + a01 * r1) + a02 * r2) / delta;
    const g1 = ((a01 * r0 + a11 * r1) + a12 * r2) / delta;
    const g2 = ((a02 * r0 + a12 * r1) + a22 * r2) / delta;
    // 9: c_s = 1 / n + gamma . e_s
    const inverse = 1 / n;
    let finite = true;
    for (let s = 0; s < n; s++) {
      c[s] = inverse + ((g0 * e[3 * s] + g1 * e[3 * s + 1]) + g2 * e[3 * s + 2]);
      if (!Number.isFinite(c[s])) finite = false;
    }
    if (!finite) continue;
    weights.set(c.subarray(0, n), a);
    geometric[i] = 1;
  }
  return { fit, weights, geometric };
}

/**
 * Undo mesh prediction in place: rows (n x c) restored point by point in increasing index. With a
 * geometric predictor (RBAS coding bit 2), its geometric points are predicted by
 * `floor(sum_s c_s v[j_s] + 0.5)` over the points their fit reads, `R(i)` (the sum in float64 from
 * its first term, highest index first), the others by the floor of the mean over their earlier
 * neighbours `E(i)`. Both lists hold points below `i` only, restored before `i`.
 * @param {Float64Array} values n x c
 * @param {number} c
 * @param {import('./context.js').Neighbours} nb the earlier neighbours `E(i)` ({@link earlierNeighbours})
 * @param {string} what
 * @param {GeometricPredictor|null} [predictor=null]
 */
export function unpredict(values, c, nb, what, predictor = null) {
  const { ptr, idx } = nb;
  const n = ptr.length - 1;
  for (let i = 0; i < n; i++) {
    if (predictor && predictor.geometric[i]) {
      const w = predictor.weights;
      const fidx = predictor.fit.idx;
      const a = predictor.fit.ptr[i], b = predictor.fit.ptr[i + 1];
      for (let j = 0; j < c; j++) {
        let q = w[a] * values[fidx[a] * c + j];
        for (let k = a + 1; k < b; k++) q = q + w[k] * values[fidx[k] * c + j];
        if (!(Math.abs(q) < TWO53)) throw new CorruptDataError(`${what}: a geometric prediction beyond 2^53`); // NaN too
        const v = values[i * c + j] + Math.floor(q + 0.5);
        if (Math.abs(v) >= TWO52) throw new CorruptDataError(`${what}: predicted values beyond 2^52`);
        values[i * c + j] = v;
      }
      continue;
    }
    const a = ptr[i], b = ptr[i + 1];
    if (b <= a) continue;
    for (let j = 0; j < c; j++) {
      let s = 0;
      let big = 0;
      for (let k = a; k < b; k++) {
        s += values[idx[k] * c + j];
        big = Math.max(big, Math.abs(s));
      }
      let p;
      if (big < 2 ** 53) p = Math.floor(s / (b - a)); // every partial sum exact
      else {
        // beyond 2^53 the float64 sum may have rounded: the exact sum and floor division
        let t = 0n;
        for (let k = a; k < b; k++) t += BigInt(values[idx[k] * c + j]);
        const d = BigInt(b - a);
        let q = t / d; // truncates toward zero
        if (q * d !== t && t < 0n) q -= 1n;
        p = Number(q);
      }
      const v = values[i * c + j] + p;
      if (Math.abs(v) >= TWO52) throw new CorruptDataError(`${what}: predicted values beyond 2^52`);
      values[i * c + j] = v;
    }
  }
}

/**
 * @typedef {object} Detail
 * @property {number} rank
 * @property {number} space 0 shape, 1 trajectory
 * @property {Float64Array} mean s * mean: space 0 (m x 3), space 1 (F x 3)
 * @property {Float64Array} comps s * tau_k * basis: space 0 (k x m x 3), space 1 (k x F x 3)
 * @property {Float64Array} weights space 0 (F x k), space 1 (m x k)
 * @property {boolean} prediction
 * @property {boolean} context
 * @property {number} geometry the geometric prediction's ridge exponent `g` (coding bit 2, format
 *   1.5), 0 for the mean prediction or none
 * @property {Harmonic|null} harmonic the harmonic weights (coding bit 3, format 1.6, trajectory
 *   space), null without them
 */

/**
 * The harmonic weights of a trajectory-space RBAS (coding bit 3, format 1.6, spec section 7.2): for
 * the first `r` components, the cage-basis coefficients `sigma_k H[j, k]` of their per-point weight
 * fields. With the detail's `mean` (`s Dbar`) and `comps` (`s tau_k D`) they give the harmonic
 * coefficients `W_h[t, j, c] = W[t, j, c] + V_j s Dbar[t, c] + sum_{k < r} (sigma_k H[j, k]) (s tau_k D[k, t, c])`
 * (section 10.2: the `harmonic` level and the coefficients a decoder reports).
 * @typedef {object} Harmonic
 * @property {number} rank `r`, 1..k
 * @property {Int8Array} exponents the `r` exponents `e'_k` (`sigma_k = 2^(-e'_k)`)
 * @property {Float64Array} weights `sigma_k H[j, k]` (a x r, C order: function `j`'s `r` values
 *   together), each product exact (a scaling by a power of two)
 */

/**
 * @param {Uint8Array} payload
 * @param {number} m
 * @param {number} F
 * @param {import('./context.js').Neighbours|null} nb
 * @param {Float64Array|null} [points=null] the decoded reference points (m x 3), which a geometric
 *   prediction (coding bit 2) needs
 * @param {[number, number]} [version] the file header's version: coding bit 2 is corrupt below 1.5,
 *   bit 3 below 1.6 (default: a 1.6 file)
 * @param {import('./context.js').Neighbours|(() => import('./context.js').Neighbours|null)|null} [fit=null]
 *   the lists `R(i)` a geometric prediction's fits read ({@link fitNeighbours}), or a function that
 *   works them out (called only when the RBAS uses coding bit 2)
 * @param {{nFunctions: number, levelOrdered: boolean}|null} [layout=null] the file's basis function
 *   count `a = nv + nf` and whether it is level-ordered (HEAD flags bit 3), which harmonic weights
 *   (coding bit 3, format 1.6) need: they hold `a * r` values, and are corrupt in a level-ordered file
 * @returns {Detail}
 */
export function unpackDetail(payload, m, F, nb, points = null, version = HARMONIC_VERSION, fit = null, layout = null) {
  const r = new Reader(payload, 'RBAS');
  const rank = r.u32();
  const space = r.u8();
  const coding = r.u8();
  const step = r.f64();
  if (space !== 0 && space !== 1) throw new CorruptDataError(`RBAS: unknown space ${space}`);
  const [major, minor] = version;
  const before15 = major === GEOMETRIC_VERSION[0] && minor < GEOMETRIC_VERSION[1];
  const before16 = major === HARMONIC_VERSION[0] && minor < HARMONIC_VERSION[1];
  const low = coding & ~RBAS_HARMONIC;
  if (!RBAS_CODINGS.has(low) || (coding & 4 && before15) || (coding & RBAS_HARMONIC && before16)) {
    const newer = coding & RBAS_HARMONIC && before16 ? `bit 3 is format ${HARMONIC_VERSION.join('.')}`
      : coding & 4 && coding & 1 && before15 ? `bit 2 is format ${GEOMETRIC_VERSION.join('.')}` : '';
    throw new CorruptDataError(`RBAS: unknown coding flags ${coding}` + (newer && RBAS_CODINGS.has(low) ? ` (${newer}, the file is ${major}.${minor})` : ''));
  }
  const prediction = Boolean(coding & 1);
  const context = Boolean(coding & 2);
  const geometric = Boolean(coding & 4);
  const harmonic = Boolean(coding & RBAS_HARMONIC);
  if (harmonic && space !== 1) throw new CorruptDataError('RBAS: harmonic weights (coding bit 3) in shape space (space 0)');
  if (harmonic && !layout) throw new InvalidInputError('RBAS: harmonic weights need the basis function count and the file layout');
  if (harmonic && layout.levelOrdered) {
    throw new CorruptDataError('RBAS: harmonic weights (coding bit 3) in a level-ordered file (HEAD flags bit 3: its harmonic level ends before RBAS)');
  }
  if (prediction && !nb) throw new CorruptDataError('RBAS: mesh-neighbour prediction in a file without faces or tetrahedra');
  const [along, across] = space === 0 ? [m, F] : [F, m];
  const limit = Math.min(MAX_RANK, across);
  if (rank > limit) throw new CorruptDataError(`RBAS: rank ${rank} outside 0..${limit}`);
  if (!(Number.isFinite(step) && step >= 1e-30 && step <= 1e30)) throw new CorruptDataError(`RBAS: step ${step} outside 1e-30..1e30`);
  const plausible = (n) => rank * n <= 1024 * payload.length + 4096;
  if (!(plausible(3 * along) && plausible(across))) throw new CorruptDataError(`RBAS: rank ${rank} impossible for ${payload.length} bytes`);
  const exps = new Int8Array(r.take(rank).slice().buffer);
  for (let k = 0; k < rank; k++) if (Math.abs(exps[k]) > 64) throw new CorruptDataError('RBAS: weight exponent out of -64..64');
  let geometry = 0;
  if (geometric) {
    geometry = r.u8();
    if (!(geometry >= MIN_RIDGE_EXPONENT && geometry <= MAX_RIDGE_EXPONENT)) {
      throw new CorruptDataError(`RBAS: ridge exponent ${geometry} outside ${MIN_RIDGE_EXPONENT}..${MAX_RIDGE_EXPONENT}`);
    }
    if (!points || points.length !== 3 * m) throw new InvalidInputError('RBAS: a geometric prediction needs the decoded reference points');
    if (typeof fit === 'function') fit = fit();
    if (!fit || fit.ptr.length !== m + 1) throw new InvalidInputError("RBAS: a geometric prediction needs the fits' lists R(i) of the mesh");
  }
  const meanBlock = decodeInts(r.rest(), 3 * along, 'RBAS mean');
  r.take(meanBlock.used);
  let mean = meanBlock.values;
  let basis;
  let w;
  /** space 0, context-coded: the basis as decoded, point by point ((m, rank x 3)), not transposed until scaled */
  let byPoint = null;
  if (context) {
    let rows;
    if (space === 0) {
      rows = decodeRows(r.rest(), m, 3 * rank, nb, 'RBAS basis');
      r.take(rows.used);
      const wr = decodeRows(r.rest(), F, rank, chainNeighbours(F), 'RBAS weights');
      r.take(wr.used);
      w = wr.values;
    } else {
      rows = decodeRows(r.rest(), F, 3 * rank, chainNeighbours(F), 'RBAS basis');
      r.take(rows.used);
      const wr = decodeRows(r.rest(), m, rank, nb, 'RBAS weights');
      r.take(wr.used);
      w = wr.values;
    }
    if (space === 0) byPoint = rows.values; // (the prediction is undone in this layout)
    else {
      // rows (along, rank x 3) back to (rank, along, 3)
      basis = new Float64Array(rank * along * 3);
      for (let i = 0; i < along; i++) {
        for (let k = 0; k < rank; k++) {
          for (let c = 0; c < 3; c++) basis[(k * along + i) * 3 + c] = rows.values[(i * rank + k) * 3 + c];
        }
      }
    }
  } else {
    const b = decodeInts(r.rest(), rank * along * 3, 'RBAS basis');
    r.take(b.used);
    basis = b.values;
    const wb = decodeInts(r.rest(), across * rank, 'RBAS weights');
    r.take(wb.used);
    w = wb.values;
  }
  const harmonicWeights = harmonic ? unpackHarmonic(r, rank, layout.nFunctions, payload.length) : null;
  r.done();
  const check = (arr, what) => {
    for (let i = 0; i < arr.length; i++) if (Math.abs(arr[i]) >= TWO52) throw new CorruptDataError(`RBAS: ${what} beyond 2^52`);
  };
  check(mean, 'mean'); check(basis ?? byPoint, 'basis'); check(w, 'weights');
  // the geometric prediction's weights: once per file, for every column it predicts
  const predictor = geometry ? geometricPredictor(points, fit, geometry) : null;
  if (space === 0) {
    // weights delta-coded over time, per component
    for (let k = 0; k < rank; k++) for (let t = 1; t < F; t++) w[t * rank + k] += w[(t - 1) * rank + k];
    if (prediction && byPoint) {
      unpredict(mean, 3, nb, 'RBAS mean', predictor);
      unpredict(byPoint, 3 * rank, nb, 'RBAS basis', predictor);
    } else if (prediction) {
      unpredict(mean, 3, nb, 'RBAS mean', predictor);
      // the basis as columns over the points: (m, 3 rank)
      const cols = new Float64Array(m * 3 * rank);
      for (let k = 0; k < rank; k++) for (let i = 0; i < m; i++) for (let c = 0; c < 3; c++) cols[(i * rank + k) * 3 + c] = basis[(k * m + i) * 3 + c];
      unpredict(cols, 3 * rank, nb, 'RBAS basis', predictor);
      for (let k = 0; k < rank; k++) for (let i = 0; i < m; i++) for (let c = 0; c < 3; c++) basis[(k * m + i) * 3 + c] = cols[(i * rank + k) * 3 + c];
    }
  } else {
    for (let t = 1; t < F; t++) for (let c = 0; c < 3; c++) mean[t * 3 + c] += mean[(t - 1) * 3 + c];
    for (let k = 0; k < rank; k++) {
      for (let t = 1; t < F; t++) for (let c = 0; c < 3; c++) basis[(k * F + t) * 3 + c] += basis[(k * F + t - 1) * 3 + c];
    }
    if (prediction) unpredict(w, rank, nb, 'RBAS weights', predictor);
  }
  check(mean, 'mean'); check(basis ?? byPoint, 'basis'); check(w, 'weights');
  const sMean = mean.map((v) => v * step);
  const comps = new Float64Array(rank * along * 3);
  const per = along * 3;
  if (byPoint) {
    // (m, rank, 3) to (rank, m, 3), scaled on the way
    const sk = Float64Array.from({ length: rank }, (_, k) => step * 2 ** -exps[k]);
    for (let i = 0; i < along; i++) {
      for (let k = 0; k < rank; k++) {
        const o = k * per + 3 * i, q = (i * rank + k) * 3;
        comps[o] = byPoint[q] * sk[k];
        comps[o + 1] = byPoint[q + 1] * sk[k];
        comps[o + 2] = byPoint[q + 2] * sk[k];
      }
    }
  } else {
    for (let k = 0; k < rank; k++) {
      const sk = step * 2 ** -exps[k];
      for (let i = 0; i < per; i++) comps[k * per + i] = basis[k * per + i] * sk;
    }
  }
  for (let i = 0; i < comps.length; i++) if (!Number.isFinite(comps[i])) throw new CorruptDataError("RBAS: the residual model's positions are not finite");
  for (let i = 0; i < sMean.length; i++) if (!Number.isFinite(sMean[i])) throw new CorruptDataError("RBAS: the residual model's positions are not finite");
  return { rank, space, mean: sMean, comps, weights: w, prediction, context, geometry, harmonic: harmonicWeights };
}

/**
 * The harmonic weights after an RBAS chunk's weights (coding bit 3, format 1.6, spec section 7.2):
 * u32 rank `r` (1..k), `r` i8 exponents `e'_k` (-64..64), an integer block of `a * r` values
 * `H[j, k]` (C order), each below 2^52 in magnitude; `a * r` at most `1024 L + 4096`.
 * @param {Reader} r the RBAS payload's reader, just past the weights
 * @param {number} rank the RBAS rank `k`
 * @param {number} a the basis function count `nv + nf`
 * @param {number} length the RBAS payload length `L`
 * @returns {Harmonic}
 */
function unpackHarmonic(r, rank, a, length) {
  const hr = r.u32();
  if (!(hr >= 1 && hr <= rank)) throw new CorruptDataError(`RBAS: harmonic rank ${hr} outside 1..${rank}`);
  if (a * hr > 1024 * length + 4096) throw new CorruptDataError(`RBAS: ${a} x ${hr} harmonic weights impossible for ${length} bytes`);
  const exponents = new Int8Array(r.take(hr).slice().buffer);
  for (let k = 0; k < hr; k++) if (Math.abs(exponents[k]) > 64) throw new CorruptDataError('RBAS: harmonic exponent out of -64..64');
  const block = decodeInts(r.rest(), a * hr, 'RBAS harmonic weights');
  r.take(block.used);
  const weights = block.values;
  for (let i = 0; i < weights.length; i++) if (Math.abs(weights[i]) >= TWO52) throw new CorruptDataError('RBAS: harmonic weights beyond 2^52');
  // sigma_k H[j, k]: exact (|H| < 2^52 and |e'_k| <= 64 stay far inside float64's range)
  const sigma = Float64Array.from(exponents, (e) => 2 ** -e);
  for (let j = 0; j < a; j++) for (let k = 0; k < hr; k++) weights[j * hr + k] *= sigma[k];
  return { rank: hr, exponents, weights };
}

/**
 * @typedef {object} GidxEntry
 * @property {number} first first frame of the group
 * @property {number} count its frame count
 * @property {number} offset file offset of its chunk (of the type field)
 * @property {number} length that chunk's payload length
 */

/**
 * The GIDX entries (spec section 8): one per group, for its FGRP chunk. In a level-ordered file
 * (flags bit 3, section 9.2) GIDX starts with the harmonic end and the model end (u64 each) and,
 * with residuals, ends with one entry per group for its FRES chunk; the array then carries them as
 * `harmonicEnd`, `modelEnd` and `residuals` (FRES entries, empty without residuals). The ends are
 * checked here against the FGRP entries as far as the index alone allows (the harmonic end just past
 * the last FGRP entry's chunk, the model end not before it, the FRES chunks after it), and against
 * the chunks by the caller.
 * @param {Uint8Array} payload
 * @param {Header} h
 * @returns {GidxEntry[] & {harmonicEnd?: number, modelEnd?: number, residuals?: GidxEntry[]}}
 */
export function unpackGidx(payload, h) {
  const ng = h.nGroups;
  const fres = h.levelOrdered && h.hasResiduals;
  const expected = h.levelOrdered ? 16 + (fres ? 40 : 20) * ng : 20 * ng;
  if (payload.length !== expected) throw new CorruptDataError(`GIDX has ${payload.length} bytes for ${ng} groups, expected ${expected}`);
  const r = new Reader(payload, 'GIDX');
  let harmonicEnd = 0, modelEnd = 0;
  if (h.levelOrdered) {
    harmonicEnd = r.u64();
    modelEnd = r.u64();
  }
  /** @param {string} what */
  const entries = (what) => {
    const out = [];
    for (let g = 0; g < ng; g++) {
      const first = r.u32(), count = r.u32(), offset = r.u64(), length = r.u32();
      const ef = g * h.framesPerGroup;
      const ec = Math.min(h.framesPerGroup, h.nFrames - ef);
      if (first !== ef || count !== ec) throw new CorruptDataError(`GIDX ${what}entry ${g} covers frames ${first}+${count}, expected ${ef}+${ec}`);
      out.push({ first, count, offset, length });
    }
    return out;
  };
  const out = entries('');
  if (!h.levelOrdered) return out;
  const residuals = fres ? entries('FRES ') : [];
  const last = out[ng - 1];
  if (harmonicEnd !== last.offset + 12 + last.length) {
    throw new CorruptDataError(`GIDX: harmonic end ${harmonicEnd} is not the end of the last FGRP chunk (${last.offset + 12 + last.length})`);
  }
  if (modelEnd < harmonicEnd) throw new CorruptDataError(`GIDX: model end ${modelEnd} before the harmonic end ${harmonicEnd}`);
  if (fres && residuals[0].offset < modelEnd) throw new CorruptDataError(`GIDX: FRES entry 0 points before the model end ${modelEnd}`);
  return Object.assign(out, { harmonicEnd, modelEnd, residuals });
}
