// The rules of format 1.3 (spec section 13): group checks (9.1), the integer range and checked
// running sums (1), zstd frames filling their declared length (1), the residual step against the
// bound and the lattice (3), the work limits over the payload size (3), context blocks' rows
// bounded by their code (2.3).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, openPartial, CorruptDataError } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { crc32, crc32Int64, crc32Int64Bytewise } from '../src/crc32.js';
import { modelCheck, groupCheck } from '../src/groupcheck.js';
import { decodeInts, cumsum } from '../src/intblock.js';
import { decompress, frameLength } from '../src/zstd.js';
import { decodeRows, chainNeighbours } from '../src/context.js';
import { checkWork, checkLowRankWork, parseHead } from '../src/chunks.js';
import { payloadSize } from '../src/container.js';
import { build, chunksOf, concat, intBlock, rawFrame } from './bytes.js';

const dir = fileURLToPath(new URL('../../format_spec/', import.meta.url));
const load = (path) => new Uint8Array(readFileSync(`${dir}${path}`));
const draco = await loadDracoDecoder();
const CHECKED = ['tube-checked-delta', 'tube-checked-low-rank', 'tube-checked-no-residuals'].map((n) => `vectors/${n}.vhma`);
const refused = (pattern) => (e) => e instanceof CorruptDataError && pattern.test(e.message);

/** Decode every group's coefficients and frames. */
async function decodeAll(bytes) {
  const f = await openVhma(bytes, { draco });
  const coefficients = f.coefficients();
  return { file: f, coefficients, frames: await f.frames() };
}

/**
 * The parts of group g's payload: prefix, the decoded values and bytes of its blocks, the check.
 * @param {import('../src/decoder.js').VhmaFile} file
 * @param {Uint8Array} payload
 * @param {number} g
 */
function splitGroup(file, payload, g) {
  const n = file.entries[g].count;
  const width = file.lowRank ? file.lowRank.rank : 3 * file.nFunctions;
  const coef = decodeInts(payload.subarray(8), n * width, 'coefficients');
  const out = { prefix: payload.slice(0, 8), coef: Array.from(coef.values), res: null, check: null };
  let pos = 8 + coef.used;
  if (payload[5] !== 0) {
    const res = decodeInts(payload.subarray(pos), n * file.nPoints * 3, 'residuals');
    out.res = Array.from(res.values);
    pos += res.used;
  }
  out.check = payload.slice(pos);
  return out;
}

/** A group payload from its parts, each block written anew (width 8, layout 0, one raw zstd block). */
function joinGroup({ prefix, coef, res, check }) {
  return concat([prefix, intBlock(coef), ...(res ? [intBlock(res)] : []), check]);
}

/** The group check as a u32's 4 bytes. */
const u32 = (v) => { const b = new Uint8Array(4); new DataView(b.buffer).setUint32(0, v, true); return b; };

test('CRC-32 parameters and the model-check example of section 9.1', () => {
  assert.equal(crc32(new TextEncoder().encode('123456789')), 0xcbf43926);
  assert.equal(modelCheck([{ type: 'HEAD', payload: new Uint8Array(72) }]), 0x420b9d00);
  // the model check skips chunks from GIDX on and ancillary ones
  const head = { type: 'HEAD', payload: new Uint8Array(72) };
  assert.equal(modelCheck([head, { type: 'meta', payload: new Uint8Array(5) }, { type: 'GIDX', payload: new Uint8Array(20) }]), 0x420b9d00);
});

test('the CRC of int64 values four bytes at a time equals the CRC of their little-endian bytes', () => {
  const edges = [0, -1, 1, 2 ** 31 - 1, -(2 ** 31), 2 ** 31, -(2 ** 31) - 1, 2 ** 32 - 1, 2 ** 32, -(2 ** 32), 2 ** 52 - 1, -(2 ** 52) + 1, 12345678901, -98765432109];
  const values = new Float64Array(4000);
  let x = 7;
  for (let i = 0; i < values.length; i++) {
    x = (x * 1103515245 + 12345) % 2147483648;
    values[i] = i < edges.length ? edges[i] : (x % 3 === 0 ? (x % 41) - 20 : x % 3 === 1 ? (x - 2 ** 30) * 4099 : -(x * 2 ** 21 + (x % 1000)));
  }
  const bytes = new Uint8Array(new BigInt64Array(Array.from(values, (v) => BigInt(v))).buffer);
  for (const seed of [0, 0xdeadbeef]) {
    assert.equal(crc32Int64(values, seed), crc32(bytes, seed));
    assert.equal(crc32Int64Bytewise(values, seed), crc32(bytes, seed));
  }
});

test('1.3 vectors carry group checks; their checks are the CRC of the prefix and the int64 values', async () => {
  for (const path of CHECKED) {
    const bytes = load(path);
    const chunks = chunksOf(bytes);
    const { file } = await decodeAll(bytes);
    assert.equal(file.groupChecks, true);
    const model = modelCheck(chunks);
    chunks.filter((c) => c.type === 'FGRP').forEach((c, g) => {
      const p = splitGroup(file, c.payload, g);
      const check = new DataView(p.check.buffer).getUint32(0, true);
      assert.equal(p.check.length, 4);
      assert.equal(groupCheck(model, p.prefix, p.res ? [p.coef, p.res] : [p.coef]), check, `${path} group ${g}`);
    });
  }
});

test('a coded integer changed (chunk CRC and GIDX recomputed) is refused by the group check', async () => {
  for (const path of CHECKED) {
    const bytes = load(path);
    const chunks = chunksOf(bytes);
    const file = await openVhma(bytes, { draco });
    const groups = chunks.map((c, i) => [c, i]).filter(([c]) => c.type === 'FGRP');
    for (const [g, [c, i]] of groups.entries()) {
      const parts = splitGroup(file, c.payload, g);
      // the same integers in other bytes (width 8 blocks) keep the check: it covers what was decoded
      const same = chunks.slice();
      same[i] = { type: 'FGRP', payload: joinGroup(parts) };
      const reference = await decodeAll(bytes);
      const again = await decodeAll(build(bytes, same));
      assert.deepEqual(Array.from(again.frames), Array.from(reference.frames), `${path} group ${g} re-coded`);

      for (const block of parts.res ? ['coef', 'res'] : ['coef']) {
        const changed = { ...parts, [block]: parts[block].slice() };
        changed[block][0] += 1;
        const mutated = chunks.slice();
        mutated[i] = { type: 'FGRP', payload: joinGroup(changed) };
        const damaged = build(bytes, mutated);
        const f = await openVhma(damaged, { draco }); // the check is compared when the group is decoded
        assert.throws(() => f.groupCoefficients(g), refused(/FGRP \d+: group check [0-9a-f]{8} does not match/), `${path} group ${g} ${block}`);
        await assert.rejects((await openVhma(damaged, { draco })).groupFrames(g), refused(/group check/));
        // the other groups still decode
        if (groups.length > 1) assert.ok(f.groupCoefficients((g + 1) % groups.length).length > 0);
        // with the check recomputed the file decodes: the check, and nothing else, refused it
        const model = modelCheck(chunks);
        const resealed = { ...changed, check: u32(groupCheck(model, changed.prefix, changed.res ? [changed.coef, changed.res] : [changed.coef])) };
        mutated[i] = { type: 'FGRP', payload: joinGroup(resealed) };
        await decodeAll(build(bytes, mutated));
      }
    }
  }
});

test('a model chunk changed (chunk CRC recomputed) is refused by the group check, in 1.3 files only', async () => {
  for (const path of [...CHECKED, 'vectors/tube-cube-lattice.vhma']) {
    const bytes = load(path);
    const chunks = chunksOf(bytes);
    const qi = chunks.findIndex((c) => c.type === 'QPAR');
    const qpar = chunks[qi].payload.slice();
    qpar[0] = qpar[0] === 0 ? 1 : qpar[0] - 1; // a raw exponent one step off
    const mutated = chunks.slice();
    mutated[qi] = { type: 'QPAR', payload: qpar };
    const damaged = build(bytes, mutated);
    if (path.includes('checked')) await assert.rejects(decodeAll(damaged), refused(/group check/), path);
    else await decodeAll(damaged); // format 1.0: no check, other coefficients
  }
});

test('a 1.3 file labelled 1.2 is refused (the checks are trailing bytes), a 1.2 file with four more bytes too', async () => {
  const relabelled = load(CHECKED[0]);
  relabelled[10] = 2;
  await assert.rejects(decodeAll(relabelled), refused(/4 unexpected trailing bytes/));
  const bytes = load('vectors/sphere-residual-context.vhma');
  const chunks = chunksOf(bytes).map((c) => (c.type === 'FGRP' ? { type: c.type, payload: concat([c.payload, new Uint8Array(4)]) } : c));
  await assert.rejects(decodeAll(build(bytes, chunks)), refused(/trailing bytes/));
});

test('a group payload too short to hold its check is refused', async () => {
  const bytes = load(CHECKED[2]);
  const chunks = chunksOf(bytes);
  const i = chunks.findIndex((c) => c.type === 'FGRP');
  const mutated = chunks.slice();
  mutated[i] = { type: 'FGRP', payload: chunks[i].payload.slice(0, 10) };
  await assert.rejects(decodeAll(build(bytes, mutated)), CorruptDataError);
});

/** HEAD with its residual step replaced. */
function withStep(bytes, step) {
  const chunks = chunksOf(bytes);
  const head = chunks[0].payload.slice();
  new DataView(head.buffer).setFloat64(40, step, true);
  chunks[0] = { type: 'HEAD', payload: head };
  return build(bytes, chunks);
}

test('a residual step that the lattice cannot keep within the bound is refused (section 3)', async () => {
  const cube = Math.sqrt(3) / 2, bcc = Math.sqrt(5) / 4;
  for (const [path, rho] of [['vectors/tube-cube-lattice.vhma', cube], ['vectors/tube-residuals-delta.vhma', bcc], [CHECKED[0], bcc]]) {
    const bytes = load(path);
    const h = parseHead(chunksOf(bytes)[0].payload);
    const eps = h.maxError;
    assert.ok(h.residualStep * rho <= eps * (1 + 1e-12), path);
    await assert.rejects(openVhma(withStep(bytes, h.residualStep * 1000), { draco }), refused(/residual step .* cannot keep the stated bound/), path);
    await assert.rejects(openVhma(withStep(bytes, (eps * 1.000001) / rho), { draco }), refused(/residual step/), path);
    // the largest step the bound allows opens (1.0 files decode it; 1.3 files' model check then differs)
    await openVhma(withStep(bytes, eps / rho), { draco });
  }
  // the body-centred cubic lattice's largest step is too large for the cube lattice (flags bit 2 picks the radius)
  const bytes = load('vectors/tube-residuals-delta.vhma');
  const eps = parseHead(chunksOf(bytes)[0].payload).maxError;
  await openVhma(withStep(bytes, eps / bcc), { draco });
  await assert.rejects(openVhma(withStep(bytes, (eps / bcc) * 1.000001), { draco }), refused(/on the body-centred cubic lattice cannot keep/));
  const cubeBytes = load('vectors/tube-cube-lattice.vhma');
  const epsCube = parseHead(chunksOf(cubeBytes)[0].payload).maxError;
  await assert.rejects(openVhma(withStep(cubeBytes, epsCube / bcc), { draco }), refused(/on the cube lattice cannot keep/));
});

test('zstd frames fill their declared length exactly (section 1)', () => {
  const content = Uint8Array.from({ length: 300 }, (_, i) => i & 0xff);
  const frame = rawFrame(content);
  assert.deepEqual(Array.from(decompress(frame, 300, 't')), Array.from(content));
  assert.equal(frameLength(frame, 't'), frame.length);
  assert.equal(frameLength(rawFrame(content, true), 't'), frame.length + 4); // the content checksum counts
  assert.throws(() => decompress(concat([frame, Uint8Array.of(0)]), 300, 't'), refused(/1 bytes after the compressed frame/));
  assert.throws(() => decompress(concat([frame, rawFrame(new Uint8Array(0))]), 300, 't'), refused(/after the compressed frame/));
  const skippable = Uint8Array.of(0x50, 0x2a, 0x4d, 0x18, 0, 0, 0, 0);
  assert.throws(() => decompress(concat([frame, skippable]), 300, 't'), refused(/after the compressed frame/));
  assert.throws(() => decompress(frame.subarray(0, frame.length - 1), 300, 't'), refused(/overruns/));
  // an RLE block's one byte of content
  const rle = Uint8Array.of(0x28, 0xb5, 0x2f, 0xfd, 0x20, 10, (10 << 3) | 0b011, 0, 0, 7);
  assert.deepEqual(Array.from(decompress(rle, 10, 't')), Array(10).fill(7));
  assert.throws(() => decompress(concat([rle, Uint8Array.of(7)]), 10, 't'), refused(/after the compressed frame/));
});

test('a zstd frame followed by a byte inside its declared length is refused in a file', async () => {
  const bytes = load('vectors/tube-cube-lattice.vhma');
  const chunks = chunksOf(bytes);
  const ci = chunks.findIndex((c) => c.type === 'CAGE');
  const cage = chunks[ci].payload;
  const dv = new DataView(cage.buffer, cage.byteOffset);
  assert.notEqual(cage[8], 0); // vertex width 4 or 8: a u32 length and a zstd frame
  const len = dv.getUint32(9, true);
  const padded = concat([cage.subarray(0, 9), u32(len + 1), cage.subarray(13, 13 + len), Uint8Array.of(0), cage.subarray(13 + len)]);
  const mutated = chunks.slice();
  mutated[ci] = { type: 'CAGE', payload: padded };
  await assert.rejects(openVhma(build(bytes, mutated), { draco }), refused(/CAGE vertices: 1 bytes after the compressed frame/));
  // and an integer block whose zlen covers one byte more than its frame
  const fi = chunks.findIndex((c) => c.type === 'FGRP');
  const file = await openVhma(bytes, { draco });
  const parts = splitGroup(file, chunks[fi].payload, 0);
  const block = intBlock(parts.coef);
  new DataView(block.buffer).setUint32(6, block.length - 10 + 1, true);
  mutated[ci] = chunks[ci];
  mutated[fi] = { type: 'FGRP', payload: concat([parts.prefix, block, Uint8Array.of(0), intBlock(parts.res), parts.check]) };
  await assert.rejects(decodeAll(build(bytes, mutated)), refused(/coefficients: 1 bytes after the compressed frame/));
});

test('integer range: stored values and every partial running sum below 2^52 (section 1)', () => {
  const top = 2 ** 52 - 1;
  assert.deepEqual(Array.from(decodeInts(intBlock([top, -top, 0]), 3, 't').values), [top, -top, 0]);
  for (const v of [2 ** 52, -(2 ** 52), 2 ** 53, -(2 ** 60)]) {
    assert.throws(() => decodeInts(intBlock([0, v]), 2, 't'), refused(/magnitude 2\^52 or more/), String(v));
  }
  // byte planes (layout 1) too
  const planes = intBlock([2 ** 52]);
  planes[1] = 1;
  assert.throws(() => decodeInts(planes, 1, 't'), refused(/magnitude 2\^52 or more/));
  // a partial sum out of range is refused although the last is in range
  assert.throws(() => cumsum(Float64Array.of(2 ** 51, 2 ** 51, -(2 ** 51)), 't'), refused(/running sum/));
  assert.deepEqual(Array.from(cumsum(Float64Array.of(2 ** 51, 2 ** 51 - 1, -(2 ** 51)), 't')), [2 ** 51, top, 2 ** 51 - 1]);
});

test('a coefficient running sum along time that leaves the range is refused, though its end is in range', async () => {
  const bytes = load('vectors/tube-cube-lattice.vhma');
  const chunks = chunksOf(bytes);
  const file = await openVhma(bytes, { draco });
  const fi = chunks.findIndex((c) => c.type === 'FGRP');
  const parts = splitGroup(file, chunks[fi].payload, 0);
  const width = 3 * file.nFunctions;
  assert.ok(file.entries[0].count >= 3);
  const coef = parts.coef.map(() => 0);
  const mutated = chunks.slice();
  const withCoef = (k0, k1, k2) => {
    coef[0] = k0; coef[width] = k1; coef[2 * width] = k2;
    mutated[fi] = { type: 'FGRP', payload: joinGroup({ ...parts, coef }) };
    return build(bytes, mutated);
  };
  await assert.rejects(decodeAll(withCoef(2 ** 51, 2 ** 51, -(2 ** 51))), refused(/FGRP 0 coefficients: running sum of magnitude 2\^52/));
  // the largest partial sum in range decodes
  await decodeAll(withCoef(2 ** 51, 2 ** 51 - 1, -(2 ** 51)));
});

/** A context block of n rows x c columns with no code at all: every count zero, no words, no bits. */
function emptyContextBlock(c, words = 0) {
  const table = Uint8Array.of(0, 0, 0, 1, 0, 0); // width 0: 32 x 8 zero counts
  const w = new Uint8Array(4 + 4 * words);
  new DataView(w.buffer).setUint32(0, words, true);
  return concat([Uint8Array.of(8, 32), new Uint8Array(2 * c), table, w, new Uint8Array(4)]);
}

test('context blocks decoded row by row hold at most 4096 + 4 (4 w + ceil(b / 8)) rows (section 2.3)', () => {
  const zeros = decodeRows(emptyContextBlock(2), 4096, 2, null, 't');
  assert.equal(zeros.values.length, 8192);
  assert.ok(zeros.values.every((v) => v === 0));
  assert.throws(() => decodeRows(emptyContextBlock(2), 4097, 2, null, 't'), refused(/4097 rows cannot be coded in 0 bytes \(at most 4096\)/));
  // earlier neighbours make a one-column block row by row too
  decodeRows(emptyContextBlock(1), 4096, 1, chainNeighbours(4096), 't');
  assert.throws(() => decodeRows(emptyContextBlock(1), 4097, 1, chainNeighbours(4097), 't'), refused(/rows cannot be coded/));
  // one word of code pays for 16 rows more
  decodeRows(emptyContextBlock(2, 1), 4112, 2, null, 't');
  assert.throws(() => decodeRows(emptyContextBlock(2, 1), 4113, 2, null, 't'), refused(/at most 4112/));
  // one column without neighbours (integer-block layout 2) is not bounded so
  assert.equal(decodeRows(emptyContextBlock(1), 5000, 1, null, 't').values.length, 5000);
});

test('work limits over the payload size: ancillary chunks buy no work (section 3)', async () => {
  const P = 1000;
  const h = { nPoints: 0, nFunctions: 1024, framesPerGroup: 1, nFrames: 1 };
  const basisLimit = 2 ** 20 + 1024 * P; // = 1024 * 2024
  checkWork({ ...h, nPoints: basisLimit / 1024 }, P);
  assert.throws(() => checkWork({ ...h, nPoints: basisLimit / 1024 + 1 }, P), refused(/more work than a payload of 1000 bytes/));
  const groupLimit = 2 ** 20 + 4096 * P; // 3 n (m + a), m + a = 1024
  const g = { nPoints: 512, nFunctions: 512, nFrames: 4096 };
  checkWork({ ...g, framesPerGroup: Math.floor(groupLimit / 3072) }, P);
  assert.throws(() => checkWork({ ...g, framesPerGroup: Math.floor(groupLimit / 3072) + 1 }, P), refused(/frame group/));
  checkLowRankWork(g, Math.floor(groupLimit / 3072), P, 'CBAS');
  assert.throws(() => checkLowRankWork(g, Math.floor(groupLimit / 3072) + 1, P, 'CBAS'), refused(/rank-/));

  // the payload size: header, IEND and the critical chunks with their framing
  const bytes = load(CHECKED[0]);
  const chunks = chunksOf(bytes);
  const ancillary = chunks.filter((c) => c.type[0] >= 'a').reduce((s, c) => s + 12 + c.payload.length, 0);
  assert.ok(ancillary > 0);
  assert.equal(payloadSize(chunks), bytes.length - ancillary);
  const file = await openVhma(bytes, { draco });
  assert.equal(file.payloadSize, bytes.length - ancillary);
  // while the file arrives, GIDX's lengths give the same payload size
  const gidxEnd = 16 + chunks.slice(0, chunks.findIndex((c) => c.type === 'GIDX') + 1).reduce((s, c) => s + 12 + c.payload.length, 0);
  const partial = await openPartial(bytes.subarray(0, gidxEnd), { draco });
  assert.equal(partial.payloadSize, file.payloadSize);

  // a file asking too much work stays refused when padded with an ancillary chunk
  const oversized = load('conformance/oversized-work.vhma');
  const parts = chunksOf(oversized);
  const padded = build(oversized, [...parts.slice(0, -1), { type: 'pads', payload: new Uint8Array(4 << 20) }, parts.at(-1)]);
  await assert.rejects(openVhma(padded, { draco }), refused(/more work than a payload of/));
});
