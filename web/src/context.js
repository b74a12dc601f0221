/**
 * Context blocks (spec section 2.3): an integer array of `n` rows by `c` columns, row by row, each
 * value's magnitude class-coded with a range coder under a class chosen from the row's earlier
 * neighbours, signs and low mantissa bits in a raw bit stream.
 * @module context
 */
import { CorruptDataError } from './errors.js';
import { Reader } from './reader.js';
import { RangeDecoder, quantizedCdf } from './rangecoder.js';
import { decodeInts } from './intblock.js';

export const N_CLASSES = 32;
const DIRECT = 8;
const MAX_BITS = 52;
const MAX_ALPHABET = DIRECT + 2 * (MAX_BITS - 3);
const MAX_COUNT = 65535;
export const MAX_ROWS = 1 << 18;
/** rows a block decoded row by row may hold beyond those its code pays for (spec section 2.3) */
export const ROW_FLOOR = 4096;
/** rows per byte of range-coded words and raw bits (every row beyond the floor pays 2 bits) */
const ROWS_PER_BYTE = 4;
const EXACT = 2 ** 53;
const NEIGHBOUR_WEIGHT = 0.7;
const REST_WEIGHT = 1 - 0.7; // 0.30000000000000004, as the spec writes it
/** class thresholds T_q = 2^(q div 2 - 3), times sqrt(2) for odd q */
const THRESHOLDS = Float64Array.from({ length: N_CLASSES - 1 }, (_, q) => (q % 2 ? Math.SQRT2 : 1) * 2 ** (Math.floor(q / 2) - 3));

/**
 * The class of a scale estimate: how many thresholds are at most `x`.
 * @param {number} x
 * @returns {number}
 */
export function classOf(x) {
  let lo = 0;
  let hi = THRESHOLDS.length;
  while (lo < hi) {
    const mid = (lo + hi) >>> 1;
    if (THRESHOLDS[mid] <= x) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

/**
 * IEEE binary16 to float64.
 * @param {number} h the 16 bits
 * @returns {number}
 */
export function halfToFloat(h) {
  const sign = h & 0x8000 ? -1 : 1;
  const e = (h >> 10) & 0x1f;
  const f = h & 0x3ff;
  if (e === 0) return sign * f * 2 ** -24;
  if (e === 31) return f ? NaN : sign * Infinity;
  return sign * (1 + f / 1024) * 2 ** (e - 15);
}

/**
 * The exact integer sum of `values[idx[k] * c + j]` (or of their magnitudes) over `k` in `p0 .. p1 - 1`,
 * rounded once to float64: for sums beyond 2^53, where adding in float64 may round more than once.
 * @param {ArrayLike<number>} values exact integers
 * @param {ArrayLike<number>} idx
 * @param {number} p0
 * @param {number} p1
 * @param {number} c
 * @param {number} j
 * @param {boolean} magnitudes
 * @returns {number}
 */
export function exactSum(values, idx, p0, p1, c, j, magnitudes) {
  let s = 0n;
  for (let k = p0; k < p1; k++) {
    const v = values[idx[k] * c + j];
    s += BigInt(magnitudes ? Math.abs(v) : v);
  }
  return Number(s);
}

/**
 * Earlier-neighbour structure: row `i`'s earlier rows are `idx[ptr[i] .. ptr[i + 1] - 1]`.
 * @typedef {{ptr: Int32Array, idx: Int32Array}} Neighbours
 */

/**
 * The chain structure of a time series: row `t`'s single earlier neighbour is `t - 1`.
 * @param {number} n
 * @returns {Neighbours}
 */
export function chainNeighbours(n) {
  const ptr = new Int32Array(n + 1);
  const idx = new Int32Array(Math.max(n - 1, 0));
  for (let t = 1; t < n; t++) {
    idx[t - 1] = t - 1;
    ptr[t + 1] = t;
  }
  return { ptr, idx };
}

/**
 * Decode a context block of `n` x `c` values from the start of `bytes`.
 * @param {Uint8Array} bytes
 * @param {number} n rows
 * @param {number} c columns
 * @param {Neighbours|null} neighbours earlier rows of each row (null: none)
 * @param {string} what for error messages
 * @returns {{values: Float64Array, used: number}} values in row order
 */
export function decodeRows(bytes, n, c, neighbours, what) {
  if (n > MAX_ROWS && !(c === 1 && neighbours === null)) {
    throw new CorruptDataError(`${what}: ${n} rows, more than a context block may hold (${MAX_ROWS})`);
  }
  if (neighbours && neighbours.ptr.length !== n + 1) throw new RangeError('neighbour structure of the wrong size');
  const r = new Reader(bytes, what);
  const alphabet = r.u8();
  const classes = r.u8();
  if (classes !== N_CLASSES) throw new CorruptDataError(`${what}: ${classes} context classes, expected ${N_CLASSES}`);
  if (!(alphabet >= DIRECT && alphabet <= MAX_ALPHABET && alphabet % 2 === 0)) {
    throw new CorruptDataError(`${what}: invalid alphabet size ${alphabet}`);
  }
  const scaleBytes = r.take(2 * c);
  const scale = new Float64Array(c);
  for (let j = 0; j < c; j++) {
    scale[j] = halfToFloat(scaleBytes[2 * j] | (scaleBytes[2 * j + 1] << 8));
    if (!(Number.isFinite(scale[j]) && scale[j] >= 0)) throw new CorruptDataError(`${what}: invalid column scales`);
  }
  const { values: table, used } = decodeInts(r.rest(), N_CLASSES * alphabet, `${what} table`, true);
  r.take(used);
  for (let i = 0; i < table.length; i++) {
    if (table[i] < 0 || table[i] > MAX_COUNT) {
      throw new CorruptDataError(`${what}: probability table counts outside 0..${MAX_COUNT}`);
    }
  }
  const nWords = r.u32();
  const wordBytes = r.take(4 * nWords);
  const words = new Uint32Array(nWords);
  const wv = new DataView(wordBytes.buffer, wordBytes.byteOffset, wordBytes.byteLength);
  for (let i = 0; i < nWords; i++) words[i] = wv.getUint32(4 * i, true);
  const totalBits = r.u32();
  const raw = r.take(Math.ceil(totalBits / 8));
  // rows bounded by their code: a row of zeros under a skewed table costs almost no bits
  const maxRows = ROW_FLOOR + ROWS_PER_BYTE * (4 * nWords + Math.ceil(totalBits / 8));
  if (n > maxRows && !(c === 1 && neighbours === null)) {
    throw new CorruptDataError(`${what}: ${n} rows cannot be coded in ${4 * nWords + Math.ceil(totalBits / 8)} bytes ` +
      `(at most ${maxRows})`);
  }

  /** @type {(Uint32Array|undefined)[]} models by class, built when first used */
  const models = new Array(N_CLASSES);
  const model = (q) => {
    if (!models[q]) {
      const row = new Float64Array(alphabet);
      let any = false;
      for (let s = 0; s < alphabet; s++) {
        row[s] = table[q * alphabet + s];
        if (row[s]) any = true;
      }
      if (!any) row.fill(1); // a class no value uses
      models[q] = quantizedCdf(row);
    }
    return models[q];
  };

  const decoder = new RangeDecoder(words, what);
  const out = new Float64Array(n * c);
  let bit = 0;
  const readBit = () => {
    if (bit >= totalBits) throw new CorruptDataError(`${what}: raw bits overrun their stream`);
    const b = (raw[bit >> 3] >> (7 - (bit & 7))) & 1;
    bit++;
    return b;
  };
  const ptr = neighbours ? neighbours.ptr : null;
  const idx = neighbours ? neighbours.idx : null;
  const fixed = new Int32Array(c);
  for (let j = 0; j < c; j++) fixed[j] = classOf(scale[j]);
  for (let i = 0; i < n; i++) {
    const p0 = ptr ? ptr[i] : 0;
    const p1 = ptr ? ptr[i + 1] : 0;
    const count = p1 - p0;
    for (let j = 0; j < c; j++) {
      let q = fixed[j];
      if (count > 0) {
        let A = 0;
        for (let k = p0; k < p1; k++) A += Math.abs(out[idx[k] * c + j]);
        if (A >= EXACT) A = exactSum(out, idx, p0, p1, c, j, true);
        q = classOf(NEIGHBOUR_WEIGHT * (A / count) + REST_WEIGHT * scale[j]);
      }
      const s = decoder.decode(model(q));
      let v = s;
      if (s > 0) {
        const negative = readBit();
        if (s >= DIRECT) {
          const e = ((s - DIRECT) >> 1) + 4;
          let low = 0;
          for (let b = 0; b < e - 2; b++) low = low * 2 + readBit();
          v = 2 ** (e - 1) + ((s - DIRECT) & 1) * 2 ** (e - 2) + low;
        }
        if (negative) v = -v;
      }
      out[i * c + j] = v;
    }
  }
  if (bit !== totalBits) throw new CorruptDataError(`${what}: ${totalBits - bit} raw bits left over`);
  if (!decoder.maybeExhausted()) throw new CorruptDataError(`${what}: range-coded data does not end where it should`);
  return { values: out, used: r.pos };
}
