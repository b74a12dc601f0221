/**
 * CRC-32 (ISO-HDLC, the polynomial of zlib and PNG).
 * @module crc32
 */

const TABLE = (() => {
  const t = new Uint32Array(256);
  for (let n = 0; n < 256; n++) {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
    t[n] = c >>> 0;
  }
  return t;
})();

/**
 * Continue a CRC-32 over `bytes`.
 * @param {Uint8Array} bytes
 * @param {number} [crc=0] the CRC of the bytes before
 * @returns {number} unsigned 32-bit CRC
 */
export function crc32(bytes, crc = 0) {
  let c = ~crc >>> 0;
  for (let i = 0; i < bytes.length; i++) c = TABLE[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return ~c >>> 0;
}

const TWO32 = 4294967296;

/** Slicing-by-4 tables: T[k][n] is the CRC register after byte n followed by k zero bytes. */
const T1 = new Uint32Array(256), T2 = new Uint32Array(256), T3 = new Uint32Array(256);
for (let n = 0; n < 256; n++) {
  T1[n] = (TABLE[n] >>> 8) ^ TABLE[TABLE[n] & 0xff];
  T2[n] = (T1[n] >>> 8) ^ TABLE[T1[n] & 0xff];
  T3[n] = (T2[n] >>> 8) ^ TABLE[T2[n] & 0xff];
}

/**
 * The register after four more bytes, the little-endian 32-bit word `w` (slicing by 4).
 * @param {number} c
 * @param {number} w
 */
function word(c, w) {
  c = (c ^ w) >>> 0;
  return (T3[c & 0xff] ^ T2[(c >>> 8) & 0xff] ^ T1[(c >>> 16) & 0xff] ^ TABLE[c >>> 24]) >>> 0;
}

/**
 * Continue a CRC-32 over integers, each written as a signed 64-bit little-endian integer (four
 * bytes at a time; {@link crc32Int64Bytewise} byte by byte).
 * @param {ArrayLike<number>} values exact integers of magnitude below 2^53
 * @param {number} [crc=0] the CRC of the bytes before
 * @returns {number} unsigned 32-bit CRC
 */
export function crc32Int64(values, crc = 0) {
  let c = ~crc >>> 0;
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    let lo, hi;
    if (v === (v | 0)) {
      // the common case: a 32-bit value, its high word all sign bits
      lo = v >>> 0;
      hi = v < 0 ? 0xffffffff : 0;
    } else {
      hi = Math.floor(v / TWO32); // negative values: two's complement through the floor
      lo = (v - hi * TWO32) >>> 0;
      hi >>>= 0;
    }
    c = word(word(c, lo), hi);
  }
  return ~c >>> 0;
}

/**
 * Continue a CRC-32 over integers, each written as a signed 64-bit little-endian integer.
 * @param {ArrayLike<number>} values exact integers of magnitude below 2^53
 * @param {number} [crc=0] the CRC of the bytes before
 * @returns {number} unsigned 32-bit CRC
 */
export function crc32Int64Bytewise(values, crc = 0) {
  let c = ~crc >>> 0;
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    const hi = Math.floor(v / TWO32); // negative values: two's complement through the floor
    let lo = (v - hi * TWO32) >>> 0;
    for (let k = 0; k < 4; k++, lo >>>= 8) c = TABLE[(c ^ lo) & 0xff] ^ (c >>> 8);
    let h = hi >>> 0;
    for (let k = 0; k < 4; k++, h >>>= 8) c = TABLE[(c ^ h) & 0xff] ^ (c >>> 8);
  }
  return ~c >>> 0;
}
