/**
 * One bounded Zstandard frame (RFC 8878), inflated with `fzstd`, or, once {@link useZstdDecoder} was
 * given one, with the reference zstd library compiled to WebAssembly (three.js ships it as
 * `examples/jsm/libs/zstddec.module.js`): no JIT warm-up for a cold page, several times faster.
 * The frame's checks below are the same either way, and any frame the WebAssembly decoder does not
 * inflate to exactly the expected size goes to `fzstd`, whose verdict (and error) stands.
 * @module zstd
 */
import { Decompress } from 'fzstd';
import { CorruptDataError } from './errors.js';

/** @type {{decode: (frame: Uint8Array, size: number) => Uint8Array}|null} */
let fast = null;

/**
 * Inflate zstd frames with `decoder` from now on (a `ZSTDDecoder` of three.js's zstddec whose
 * `init()` has settled, or anything with its `decode(frame, size)`); null: `fzstd` alone.
 * @param {{decode: (frame: Uint8Array, size: number) => Uint8Array}|null} decoder
 */
export function useZstdDecoder(decoder) {
  fast = decoder;
}

const MAGIC = 0xfd2fb528;

/**
 * The content size a zstd frame header declares, or -1 when it declares none.
 * @param {Uint8Array} frame
 * @param {string} what
 * @returns {number}
 */
export function frameContentSize(frame, what) {
  if (frame.length < 5) throw new CorruptDataError(`${what}: invalid zstd frame (too short)`);
  const dv = new DataView(frame.buffer, frame.byteOffset, frame.byteLength);
  if (dv.getUint32(0, true) !== MAGIC) throw new CorruptDataError(`${what}: invalid zstd frame (bad magic number)`);
  const fhd = frame[4];
  const fcsFlag = fhd >> 6;
  const single = (fhd >> 5) & 1;
  if (fhd & 0x08) throw new CorruptDataError(`${what}: invalid zstd frame (reserved bit set)`);
  const didFlag = fhd & 3;
  let pos = 5 + (single ? 0 : 1) + [0, 1, 2, 4][didFlag];
  const fcsSize = [single ? 1 : 0, 2, 4, 8][fcsFlag];
  if (frame.length < pos + fcsSize) throw new CorruptDataError(`${what}: invalid zstd frame (header truncated)`);
  if (fcsSize === 0) return -1;
  if (fcsSize === 1) return frame[pos];
  if (fcsSize === 2) return dv.getUint16(pos, true) + 256;
  if (fcsSize === 4) return dv.getUint32(pos, true);
  const lo = dv.getUint32(pos, true);
  const hi = dv.getUint32(pos + 4, true);
  return hi * 4294967296 + lo;
}

/**
 * The length of the zstd frame at the start of `bytes`: frame header, every block up to the last,
 * and the content checksum when the header says one follows (RFC 8878, section 3.1.1).
 * @param {Uint8Array} bytes
 * @param {string} what
 * @returns {number} bytes of the frame; more than `bytes.length` when the frame is cut short
 */
export function frameLength(bytes, what) {
  frameContentSize(bytes, what); // magic number, reserved bit, header present
  const fhd = bytes[4];
  const single = (fhd >> 5) & 1;
  let pos = 5 + (single ? 0 : 1) + [0, 1, 2, 4][fhd & 3] + [single ? 1 : 0, 2, 4, 8][fhd >> 6];
  for (;;) {
    if (pos + 3 > bytes.length) return pos + 3;
    const header = bytes[pos] | (bytes[pos + 1] << 8) | (bytes[pos + 2] << 16);
    const type = (header >> 1) & 3;
    if (type === 3) throw new CorruptDataError(`${what}: invalid zstd frame (reserved block type)`);
    pos += 3 + (type === 1 ? 1 : header >>> 3);
    if (header & 1) break;
  }
  return pos + ((fhd >> 2) & 1 ? 4 : 0);
}

/**
 * The window size a frame header declares (its content size for single-segment frames).
 * @param {Uint8Array} frame
 * @returns {number}
 */
function windowSize(frame) {
  const fhd = frame[4];
  if ((fhd >> 5) & 1) return Math.max(frameContentSize(frame, 'zstd'), 0);
  const wd = frame[5];
  const base = 2 ** (10 + (wd >> 3));
  return base + (base / 8) * (wd & 7);
}

/**
 * Inflate one zstd frame that must produce exactly `expected` bytes and fill `frame` exactly
 * (spec section 1: nothing after the frame in its declared length, no second or skippable frame).
 * @param {Uint8Array} frame the field of declared length that holds the frame
 * @param {number} expected
 * @param {string} what
 * @returns {Uint8Array}
 */
export function decompress(frame, expected, what) {
  const declared = frameContentSize(frame, what);
  const length = frameLength(frame, what);
  if (length > frame.length) {
    throw new CorruptDataError(`${what}: compressed frame overruns its declared ${frame.length} bytes`);
  }
  if (length < frame.length) {
    throw new CorruptDataError(`${what}: ${frame.length - length} bytes after the compressed frame in its declared ${frame.length} bytes`);
  }
  if (declared !== -1 && declared !== expected) {
    throw new CorruptDataError(`${what}: compressed frame declares ${declared} bytes, expected ${expected}`);
  }
  if (windowSize(frame) > 4 * expected + (1 << 20)) {
    throw new CorruptDataError(`${what}: zstd window larger than its content can need`);
  }
  if (fast && expected > 0) {
    let got = null;
    try {
      got = fast.decode(frame, expected);
    } catch { /* fzstd decides */ }
    if (got && got.length === expected) return got;
  }
  const out = new Uint8Array(expected);
  let total = 0;
  try {
    // streamed block by block: output beyond the expected size is refused before it is kept
    const stream = new Decompress((chunk) => {
      if (total + chunk.length > expected) throw new CorruptDataError(`${what}: decompresses beyond ${expected} bytes`);
      out.set(chunk, total);
      total += chunk.length;
    });
    stream.push(frame, true);
  } catch (exc) {
    if (exc instanceof CorruptDataError) throw exc;
    throw new CorruptDataError(`${what}: corrupt compressed data (${exc && exc.message})`);
  }
  if (total !== expected) {
    throw new CorruptDataError(`${what}: decompressed to ${total} bytes, expected ${expected}`);
  }
  return out;
}
