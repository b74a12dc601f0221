/**
 * Integer blocks (spec section 2.2): zigzagged values of 0, 1, 2, 4 or 8 bytes, in order or as byte
 * planes, in one bounded zstd frame, or (layout 2) range-coded as a one-column context block.
 *
 * Values come back as a Float64Array of exact integers. Every stored value and every running sum
 * that restores a delta-coded stream must be below 2^52 in magnitude (spec section 1, "Integer
 * range"): float64 holds such values, and sums of two of them, exactly.
 * @module intblock
 */
import { CorruptDataError } from './errors.js';
import { decompress } from './zstd.js';
import { decodeRows } from './context.js';

const WIDTHS = new Set([0, 1, 2, 4, 8]);
const TWO32 = 4294967296;
/** the integer range of spec section 1: every stored value and running sum v has |v| < 2^52 */
export const MAX_INTEGER = 2 ** 52;
/** the largest zigzag code of a value in range: zigzag(2^52 - 1) = 2^53 - 2 */
const MAX_ZIGZAG = 2 ** 53 - 2;

/**
 * Signed value of a zigzag code `u` (an exact integer below 2^53).
 * @param {number} u
 * @returns {number}
 */
export function unzigzag(u) {
  return u % 2 === 0 ? u / 2 : -(u + 1) / 2;
}

/**
 * Zigzag code of a signed integer `v` (|v| < 2^52).
 * @param {number} v
 * @returns {number}
 */
export function zigzag(v) {
  return v >= 0 ? 2 * v : -2 * v - 1;
}

/**
 * Decode one integer block from the start of `bytes`.
 * @param {Uint8Array} bytes the block and whatever follows it
 * @param {number} expected the value count the context expects
 * @param {string} what for error messages
 * @param {boolean} [table=false] a context block's count table, which must be of layout 0 or 1
 *   (spec section 2.3: a range-coded table would nest without bound)
 * @returns {{values: Float64Array, used: number}}
 */
export function decodeInts(bytes, expected, what, table = false) {
  if (bytes.length < 6) throw new CorruptDataError(`${what}: integer block header truncated`);
  const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const width = bytes[0];
  const layout = bytes[1];
  const count = dv.getUint32(2, true);
  if (count !== expected) throw new CorruptDataError(`${what}: holds ${count} values, expected ${expected}`);
  if (!WIDTHS.has(width)) throw new CorruptDataError(`${what}: invalid value width ${width}`);
  if (width === 0) {
    if (layout !== 0) throw new CorruptDataError(`${what}: invalid layout ${layout}`);
    return { values: new Float64Array(count), used: 6 };
  }
  if (layout > 2 || (layout === 1 && width === 1)) throw new CorruptDataError(`${what}: invalid layout ${layout}`);
  if (bytes.length < 10) throw new CorruptDataError(`${what}: integer block header truncated`);
  const zlen = dv.getUint32(6, true);
  if (10 + zlen > bytes.length) {
    throw new CorruptDataError(`${what}: compressed data overruns its chunk (${zlen} bytes declared)`);
  }
  const data = bytes.subarray(10, 10 + zlen);
  if (layout === 2) {
    if (table) throw new CorruptDataError(`${what}: invalid layout 2 for a context block's count table (layout 0 or 1 only)`);
    const { values, used } = decodeRows(data, count, 1, null, what);
    if (used !== zlen) throw new CorruptDataError(`${what}: range-coded block ends ${zlen - used} bytes early`);
    if (width < 8) {
      const limit = 2 ** (8 * width);
      for (let i = 0; i < values.length; i++) {
        if (zigzag(values[i]) >= limit) throw new CorruptDataError(`${what}: value wider than the declared ${width} bytes`);
      }
    }
    return { values, used: 10 + zlen };
  }
  if (width * count > 2 ** 32) throw new CorruptDataError(`${what}: impossible size`);
  const raw = decompress(data, width * count, what);
  const out = new Float64Array(count);
  if (layout === 0) {
    const rv = new DataView(raw.buffer, raw.byteOffset, raw.byteLength);
    if (width === 1) for (let i = 0; i < count; i++) out[i] = unzigzag(raw[i]);
    else if (width === 2) for (let i = 0; i < count; i++) out[i] = unzigzag(rv.getUint16(2 * i, true));
    else if (width === 4) for (let i = 0; i < count; i++) out[i] = unzigzag(rv.getUint32(4 * i, true));
    else {
      for (let i = 0; i < count; i++) {
        const u = rv.getUint32(8 * i + 4, true) * TWO32 + rv.getUint32(8 * i, true);
        if (u > MAX_ZIGZAG) throw new CorruptDataError(`${what}: value of magnitude 2^52 or more`);
        out[i] = unzigzag(u);
      }
    }
  } else {
    // byte planes: all least significant bytes first
    for (let i = 0; i < count; i++) {
      let u = 0;
      for (let b = width - 1; b >= 0; b--) u = u * 256 + raw[b * count + i];
      if (u > MAX_ZIGZAG) throw new CorruptDataError(`${what}: value of magnitude 2^52 or more`);
      out[i] = unzigzag(u);
    }
  }
  return { values: out, used: 10 + zlen };
}

/**
 * Running sum of `values` in place (delta coding), refusing any partial sum of magnitude 2^52 or
 * more (spec section 1: every partial sum, not only the last).
 * @param {Float64Array} values
 * @param {string} what
 * @returns {Float64Array} the same array
 */
export function cumsum(values, what) {
  let s = 0;
  for (let i = 0; i < values.length; i++) {
    s += values[i];
    if (!(s < MAX_INTEGER && s > -MAX_INTEGER)) throw new CorruptDataError(`${what}: running sum of magnitude 2^52 or more`);
    values[i] = s;
  }
  return values;
}
