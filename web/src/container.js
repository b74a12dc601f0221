/**
 * The container (spec section 2): signature, version, and chunks with lengths and CRC-32.
 * @module container
 */
import { CorruptDataError, TruncatedError, UnsupportedVersionError } from './errors.js';
import { crc32 } from './crc32.js';

export const SIGNATURE = Uint8Array.from([0x89, 0x56, 0x48, 0x4d, 0x41, 0x0d, 0x0a, 0x1a]);
export const FORMAT_MAJOR = 1;
/**
 * the newest minor version this decoder reads (format 1.6: RBAS's harmonic weights, spec section
 * 7.2; 1.5: RBAS's geometric prediction, section 7.2; 1.4: level order, section 9.2)
 */
export const FORMAT_MINOR = 6;
/** the first format version whose frame groups end with a group check (spec section 9.1) */
export const GROUP_CHECK_VERSION = [1, 3];
const HEADER_SIZE = 16;
const CHUNK_OVERHEAD = 12;
const MAX_CHUNK_BYTES = 2 ** 31;
const MAX_CHUNKS = 1 << 20;

/**
 * @typedef {object} Chunk
 * @property {string} type four ASCII letters
 * @property {Uint8Array} payload a view into the file
 * @property {number} offset file offset of the chunk's type field
 */

/**
 * Whether files of `version` end every FGRP payload with a group check (format 1.3 on).
 * @param {[number, number]} version
 * @returns {boolean}
 */
export function hasGroupChecks(version) {
  const [major, minor] = version;
  return major > GROUP_CHECK_VERSION[0] || (major === GROUP_CHECK_VERSION[0] && minor >= GROUP_CHECK_VERSION[1]);
}

/**
 * The payload size `P` of the work limits (spec section 3): the 16-byte file header, the IEND chunk
 * and every critical chunk with its 12 bytes of framing; ancillary chunks are not counted.
 * @param {{type: string, payload: {length: number}}[]} chunks the chunks (IEND among them or not)
 * @returns {number}
 */
export function payloadSize(chunks) {
  let total = HEADER_SIZE + CHUNK_OVERHEAD;
  for (const c of chunks) {
    const ch = c.type.charCodeAt(0);
    if (ch >= 0x41 && ch <= 0x5a && c.type !== 'IEND') total += CHUNK_OVERHEAD + c.payload.length;
  }
  return total;
}

/**
 * The error of a file that ends at a chunk boundary before IEND (and is not a level prefix).
 * @param {number} count the chunks it holds
 * @param {string} [why] what else the message should say
 * @returns {TruncatedError}
 */
export function truncatedBeforeIend(count, why = '') {
  return new TruncatedError(`file is truncated: no IEND chunk after ${count} chunks${why}`);
}

const isLetter = (b) => (b >= 0x41 && b <= 0x5a) || (b >= 0x61 && b <= 0x7a);

/**
 * Parse the container strictly.
 *
 * With `partial` (a file still arriving), the bytes may end anywhere after the 16-byte header: the
 * chunks complete so far come back (each CRC-checked) and `complete` tells whether IEND was reached.
 * With `boundary` (bytes that may be a level prefix, spec section 9.3), bytes that end exactly at a
 * chunk boundary before IEND come back with `complete` false instead of a TruncatedError (see
 * {@link truncatedBeforeIend}: whether they are a level prefix is the caller's to decide); bytes
 * that end anywhere else are refused as without it.
 * @param {Uint8Array} data the whole file (or, with `partial`, its first bytes)
 * @param {{partial?: boolean, boundary?: boolean}} [options]
 * @returns {{version: [number, number], chunks: Chunk[], complete: boolean}} chunks without IEND
 */
export function readContainer(data, options = {}) {
  const partial = Boolean(options.partial);
  const boundary = Boolean(options.boundary);
  const n = data.length;
  if (n < SIGNATURE.length) {
    if (SIGNATURE.subarray(0, n).every((b, i) => data[i] === b)) {
      throw new TruncatedError(`file is truncated: ${n} bytes, shorter than the vhma signature`);
    }
    throw new CorruptDataError('not a vhma file (bad signature)');
  }
  if (!SIGNATURE.every((b, i) => data[i] === b)) {
    if (data[1] === 0x56 && data[2] === 0x48 && data[3] === 0x4d && data[4] === 0x41) {
      throw new CorruptDataError('vhma signature damaged (line endings converted or high bit stripped: ' +
        'was the file transferred in text mode?)');
    }
    throw new CorruptDataError('not a vhma file (bad signature)');
  }
  if (n < HEADER_SIZE && partial) throw new RangeError('a partial file needs its first 16 bytes');
  if (n < HEADER_SIZE) throw new TruncatedError(`file is truncated inside the header (${n} of ${HEADER_SIZE} bytes)`);
  const dv = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const major = dv.getUint16(8, true);
  const minor = dv.getUint16(10, true);
  const reserved = dv.getUint32(12, true);
  if (major > FORMAT_MAJOR) {
    throw new UnsupportedVersionError(`file format version ${major}.${minor} is newer than this decoder's ` +
      `${FORMAT_MAJOR}.${FORMAT_MINOR}`);
  }
  if (major < 1) throw new UnsupportedVersionError(`file format version ${major}.${minor} is not a released version`);
  if (reserved !== 0) throw new CorruptDataError(`reserved header field is ${reserved}, must be 0`);
  /** @type {Chunk[]} */
  const chunks = [];
  let pos = HEADER_SIZE;
  for (;;) {
    if (partial && (n - pos < CHUNK_OVERHEAD || pos + 12 + dv.getUint32(pos + 4, true) > n)) {
      return { version: [major, minor], chunks, complete: false };
    }
    if (pos === n) {
      if (boundary) return { version: [major, minor], chunks, complete: false };
      throw truncatedBeforeIend(chunks.length);
    }
    if (n - pos < CHUNK_OVERHEAD) throw new TruncatedError(`file is truncated inside a chunk header at offset ${pos}`);
    const typeBytes = data.subarray(pos, pos + 4);
    const length = dv.getUint32(pos + 4, true);
    if (!typeBytes.every(isLetter)) throw new CorruptDataError(`invalid chunk type at offset ${pos}`);
    const type = String.fromCharCode(...typeBytes);
    if (length >= MAX_CHUNK_BYTES) throw new CorruptDataError(`chunk ${type} at offset ${pos} declares an impossible length ${length}`);
    const end = pos + 8 + length;
    if (end + 4 > n) {
      throw new TruncatedError(`file is truncated inside chunk ${type} at offset ${pos} ` +
        `(declares ${length} bytes, ${Math.max(0, n - pos - 8)} present)`);
    }
    const payload = data.subarray(pos + 8, end);
    const crc = dv.getUint32(end, true);
    if (crc32(payload, crc32(typeBytes)) !== crc) throw new CorruptDataError(`CRC mismatch in chunk ${type} at offset ${pos}`);
    if (type === 'IEND') {
      if (length !== 0) throw new CorruptDataError('IEND chunk must be empty');
      if (end + 4 !== n) throw new CorruptDataError(`${n - end - 4} unexpected trailing bytes after IEND`);
      return { version: [major, minor], chunks, complete: true };
    }
    chunks.push({ type, payload, offset: pos });
    if (chunks.length > MAX_CHUNKS) throw new CorruptDataError('file holds more chunks than the format allows');
    pos = end + 4;
  }
}
