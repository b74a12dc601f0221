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

/**
 * Continue a CRC-32 over integers, each written as a signed 64-bit little-endian integer.
 * @param {ArrayLike<number>} values exact integers of magnitude below 2^53
 * @param {number} [crc=0] the CRC of the bytes before
 * @returns {number} unsigned 32-bit CRC
 */
export function crc32Int64(values, crc = 0) {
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
