/**
 * Format 1.3 group checks (spec section 9.1): a CRC-32 of each frame group's decoded integers,
 * continuing from a CRC-32 of the model chunks. Chunk CRCs protect the bytes; the group check
 * protects what they decode to. Format 1.4's level-ordered files (section 9.2) add the residual
 * check of each FRES chunk, continuing from the model check extended over RBAS.
 * @module groupcheck
 */
import { CorruptDataError } from './errors.js';
import { crc32, crc32Int64 } from './crc32.js';

/** bytes of the check at the end of a format 1.3 FGRP payload */
export const CHECK_SIZE = 4;
/** the critical chunks before GIDX, which the model check covers */
const MODEL_CHUNKS = new Set(['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', 'CBAS', 'RBAS']);

/**
 * The model check `M`: CRC-32 from 0 over every critical chunk before GIDX, in file order, each as
 * its 4 type bytes, its length as a u32 (little-endian) and its payload. Other chunks are skipped,
 * and nothing from GIDX on counts (in a level-ordered file RBAS follows GIDX: see
 * {@link extendCheck}).
 * @param {{type: string, payload: Uint8Array}[]} chunks in file order
 * @returns {number} unsigned 32-bit CRC
 */
export function modelCheck(chunks) {
  let crc = 0;
  for (const c of chunks) {
    if (c.type === 'GIDX') break;
    if (MODEL_CHUNKS.has(c.type)) crc = extendCheck(crc, c);
  }
  return crc;
}

/**
 * A check continued over one chunk: its 4 type bytes, its length as a u32 and its payload. The
 * residual checks of a level-ordered file start from `M_R = extendCheck(M, RBAS)` where the file
 * has RBAS (spec section 9.2), else from `M`.
 * @param {number} crc
 * @param {{type: string, payload: Uint8Array}} chunk
 * @returns {number}
 */
export function extendCheck(crc, chunk) {
  const frame = new Uint8Array(8);
  for (let i = 0; i < 4; i++) frame[i] = chunk.type.charCodeAt(i);
  new DataView(frame.buffer).setUint32(4, chunk.payload.length, true);
  return crc32(chunk.payload, crc32(frame, crc));
}

/**
 * The group check of one group: CRC-32 continuing from `model` over the group's 8-byte prefix (as
 * stored), then over every value of its integer blocks (coefficients, then residuals when present)
 * as decoded (after zigzag decoding, before any running sum), each as a signed 64-bit
 * little-endian integer, in stored order.
 * @param {number} model the model check
 * @param {Uint8Array} prefix the 8 bytes of the FGRP prefix
 * @param {ArrayLike<number>[]} blocks the decoded values of each block, in order
 * @returns {number} unsigned 32-bit CRC
 */
export function groupCheck(model, prefix, blocks) {
  let crc = crc32(prefix, model);
  for (const values of blocks) crc = crc32Int64(values, crc);
  return crc;
}

/**
 * Refuse a group whose stored check differs from the check of what was decoded.
 * @param {number} stored the u32 after the group's last block
 * @param {number} actual {@link groupCheck} of the decoded group
 * @param {number} g the group index
 * @param {'FGRP'|'FRES'} [chunk='FGRP'] the chunk: FRES holds a residual check (spec section 9.2)
 */
export function verifyGroupCheck(stored, actual, g, chunk = 'FGRP') {
  if (stored !== actual) {
    const hex = (v) => v.toString(16).padStart(8, '0');
    const what = chunk === 'FRES' ? 'residual check' : 'group check';
    throw new CorruptDataError(`${chunk} ${g}: ${what} ${hex(actual)} does not match the stored ${hex(stored)} ` +
      `(the decoded integers or the model chunks${chunk === 'FRES' ? ' and RBAS' : ''} differ from what was written)`);
  }
}
