// Building level-ordered files (format 1.4, spec section 9.2) in tests: a file in group order taken
// apart into its chunks and integer blocks, and laid out again by level, every check, GIDX entry,
// level end and CRC computed from the spec (with hooks to break one rule at a time).
import { decodeInts } from '../src/intblock.js';
import { extendCheck, groupCheck, modelCheck } from '../src/groupcheck.js';
import { parseHead, unpackGidx } from '../src/chunks.js';
import { build, chunksOf, concat } from './bytes.js';

/** @param {number} v @returns {Uint8Array} a u32's 4 bytes */
export const u32 = (v) => { const b = new Uint8Array(4); new DataView(b.buffer).setUint32(0, v, true); return b; };

/**
 * @typedef {object} Group
 * @property {number} coefMode
 * @property {number} resMode 0 without residuals
 * @property {Uint8Array} coef the coefficient integer block's bytes
 * @property {Float64Array} coefValues its values as decoded
 * @property {Uint8Array|null} res the residual integer block's bytes
 * @property {Float64Array|null} resValues
 */

/**
 * A file in group order (no flags bit 3) taken apart.
 * @param {Uint8Array} bytes
 * @returns {{header: Uint8Array, chunks: {type: string, payload: Uint8Array}[], groups: Group[]}} the
 *   16-byte file header, every chunk but GIDX, FGRP and IEND in file order, and the groups
 */
export function takeApart(bytes) {
  const all = chunksOf(bytes);
  const minor = new DataView(bytes.buffer, bytes.byteOffset).getUint16(10, true);
  const headChunk = all.find((c) => c.type === 'HEAD');
  const h = parseHead(headChunk.payload, [1, minor]);
  const entries = unpackGidx(all.find((c) => c.type === 'GIDX').payload, h);
  const cbas = all.find((c) => c.type === 'CBAS');
  const width = cbas ? new DataView(cbas.payload.buffer, cbas.payload.byteOffset).getUint32(0, true) : 3 * h.nFunctions;
  const groups = all.filter((c) => c.type === 'FGRP').map((c, g) => {
    const n = entries[g].count;
    const p = c.payload;
    const coef = decodeInts(p.subarray(8), n * width, 'coefficients');
    const group = { coefMode: p[4], resMode: p[5], coef: p.slice(8, 8 + coef.used), coefValues: coef.values, res: null, resValues: null };
    if (p[5] !== 0) {
      const res = decodeInts(p.subarray(8 + coef.used), n * h.nPoints * 3, 'residuals');
      group.res = p.slice(8 + coef.used, 8 + coef.used + res.used);
      group.resValues = res.values;
    }
    return group;
  });
  return { header: bytes.slice(0, 16), chunks: all.filter((c) => !['GIDX', 'FGRP', 'IEND'].includes(c.type)), groups };
}

/**
 * An 8-byte prefix: u32 group, then two bytes (FGRP: coefficient mode, residual mode; FRES:
 * residual mode, reserved) and a reserved u16.
 * @param {number} g
 * @param {number} byte4
 * @param {number} [byte5=0]
 * @returns {Uint8Array}
 */
export function prefix(g, byte4, byte5 = 0) {
  const b = new Uint8Array(8);
  new DataView(b.buffer).setUint32(0, g, true);
  b[4] = byte4;
  b[5] = byte5;
  return b;
}

/**
 * Hooks that break one rule of a level-ordered file (each applied after the checks are computed,
 * before GIDX and the CRCs, unless said otherwise).
 * @typedef {object} Tamper
 * @property {number} [minor=4] the file header's minor version
 * @property {(payload: Uint8Array, g: number) => Uint8Array} [fgrp] an FGRP payload (check included)
 * @property {(payload: Uint8Array, g: number) => Uint8Array} [fres] an FRES payload (check included)
 * @property {(chunks: {type: string, payload: Uint8Array}[]) => {type: string, payload: Uint8Array}[]} [chunks]
 *   the chunk list (IEND last, GIDX with a placeholder payload), before the offsets are computed
 * @property {(gidx: Uint8Array) => Uint8Array} [gidx] the computed GIDX payload
 * @property {(head: Uint8Array) => void} [head] the HEAD payload, before any check (changes M)
 */

/**
 * A level-ordered file (spec section 9.2) of the parts of {@link takeApart}: HEAD (flags bit 3)
 * .. CBAS and the ancillary chunks, GIDX (level ends, FGRP then FRES entries), every FGRP (residual
 * mode 0, its check from M), RBAS, every FRES (its residual check from M_R), IEND.
 * @param {ReturnType<typeof takeApart>} parts
 * @param {Tamper} [tamper]
 * @returns {Uint8Array}
 */
export function levelOrdered(parts, tamper = {}) {
  const header = parts.header.slice();
  new DataView(header.buffer).setUint16(10, tamper.minor ?? 4, true);
  const chunks = parts.chunks.map((c) => ({ type: c.type, payload: c.payload.slice() }));
  const head = chunks.find((c) => c.type === 'HEAD').payload;
  const hv = new DataView(head.buffer);
  hv.setUint32(64, hv.getUint32(64, true) | 8, true);
  tamper.head?.(head);
  const hasResiduals = Boolean(hv.getUint32(64, true) & 1);
  const rbas = chunks.find((c) => c.type === 'RBAS');
  const models = chunks.filter((c) => c !== rbas);
  const M = modelCheck(models);
  const MR = rbas ? extendCheck(M, rbas) : M;
  const ng = parts.groups.length;
  const fgrp = parts.groups.map((p, g) => {
    const pre = prefix(g, p.coefMode, 0);
    const payload = concat([pre, p.coef, u32(groupCheck(M, pre, [p.coefValues]))]);
    return { type: 'FGRP', payload: tamper.fgrp ? tamper.fgrp(payload, g) : payload };
  });
  const fres = hasResiduals ? parts.groups.map((p, g) => {
    const pre = prefix(g, p.resMode, 0);
    const payload = concat([pre, p.res, u32(groupCheck(MR, pre, [p.resValues]))]);
    return { type: 'FRES', payload: tamper.fres ? tamper.fres(payload, g) : payload };
  }) : [];
  const gidxSize = 16 + (hasResiduals ? 40 : 20) * ng;
  let list = [...models, { type: 'GIDX', payload: new Uint8Array(gidxSize) }, ...fgrp, ...(rbas ? [rbas] : []), ...fres,
    { type: 'IEND', payload: new Uint8Array(0) }];
  if (tamper.chunks) list = tamper.chunks(list);
  // the offsets, as laid out
  let pos = 16;
  const at = list.map((c) => { const o = pos; pos += 12 + c.payload.length; return o; });
  const gi = list.findIndex((c) => c.type === 'GIDX');
  const gidx = new Uint8Array(list[gi].payload.length);
  const gv = new DataView(gidx.buffer);
  const frames = parts.groups.map((p, g) => g);
  const hh = parseHead(list.find((c) => c.type === 'HEAD').payload);
  const entry = (base, g, k) => {
    if (base + 20 * g + 20 > gidx.length) return;
    const first = g * hh.framesPerGroup;
    gv.setUint32(base + 20 * g, first, true);
    gv.setUint32(base + 20 * g + 4, Math.min(hh.framesPerGroup, hh.nFrames - first), true);
    if (k >= 0) {
      gv.setBigUint64(base + 20 * g + 8, BigInt(at[k]), true);
      gv.setUint32(base + 20 * g + 16, list[k].payload.length, true);
    }
  };
  const indices = (type) => list.map((c, k) => (c.type === type ? k : -1)).filter((k) => k >= 0);
  const gk = indices('FGRP'), rk = indices('FRES');
  frames.forEach((g) => entry(16, g, gk[g] ?? -1));
  if (hasResiduals) frames.forEach((g) => entry(16 + 20 * ng, g, rk[g] ?? -1));
  const end = (k) => at[k] + 12 + list[k].payload.length;
  const harmonicEnd = gk.length ? end(gk.at(-1)) : 0;
  const ri = list.findIndex((c) => c.type === 'RBAS');
  if (gidx.length >= 16) {
    gv.setBigUint64(0, BigInt(harmonicEnd), true);
    gv.setBigUint64(8, BigInt(ri >= 0 ? end(ri) : harmonicEnd), true);
  }
  list[gi] = { type: 'GIDX', payload: tamper.gidx ? tamper.gidx(gidx) : gidx };
  return build(header, list, false);
}

/**
 * The level ends a level-ordered file's GIDX states.
 * @param {Uint8Array} bytes
 * @returns {{harmonic: number, model: number}}
 */
export function levelEnds(bytes) {
  const g = chunksOf(bytes).find((c) => c.type === 'GIDX').payload;
  const dv = new DataView(g.buffer, g.byteOffset);
  return { harmonic: Number(dv.getBigUint64(0, true)), model: Number(dv.getBigUint64(8, true)) };
}
