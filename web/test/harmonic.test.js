// Format 1.6 (spec section 7.2): the harmonic weights of a trajectory-space RBAS (coding bit 3). The
// first r components' per-point weight fields are also given in the cage basis, sigma_k H[j, k];
// they define the harmonic coefficients
//   W_h[t, j, c] = W[t, j, c] + V_j s Dbar[t, c] + sum_{k < r} (sigma_k H[j, k]) (s tau_k D[k, t, c]),
// which coefficients() reports and the harmonic level maps (section 10.2); the model and full
// levels keep W. The files here are conformance vectors of formats 1.2-1.5 with harmonic weights
// appended to their RBAS by hand (checks and CRCs recomputed), and the corrupt cases of section 7.2.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, openPartial, CorruptDataError, InvalidInputError, FORMAT_MINOR } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { HARMONIC_VERSION, RBAS_HARMONIC, unpackDetail } from '../src/chunks.js';
import { decodeInts } from '../src/intblock.js';
import { groupCheck, modelCheck } from '../src/groupcheck.js';
import { build, chunksOf, concat, intBlock } from './bytes.js';
import { parseNpz } from './npz.js';
import { levelOrdered, takeApart, u32 } from './levels.js';
import { random } from './random.js';

const root = fileURLToPath(new URL('../../format_spec/', import.meta.url));

/** The largest difference between the frames `Phi W` (the basis `phi` (m x a) times coefficients `W`
 * (F x a x 3)) and decoded frames (F x m x 3) of `file`. */
function mapError(phi, W, frames, file) {
  const m = file.nPoints, a = file.nFunctions;
  let worst = 0;
  for (let t = 0; t < file.nFrames; t++) {
    for (let i = 0; i < m; i++) {
      for (let c = 0; c < 3; c++) {
        let p = 0;
        for (let j = 0; j < a; j++) p += phi[i * a + j] * W[(t * a + j) * 3 + c];
        worst = Math.max(worst, Math.abs(p - frames[(t * m + i) * 3 + c]));
      }
    }
  }
  return worst;
}
const load = (path) => new Uint8Array(readFileSync(`${root}${path}`));
const draco = await loadDracoDecoder();
const refused = (pattern) => (e) => e instanceof CorruptDataError && pattern.test(e.message);

/**
 * @typedef {object} HarmonicPart
 * @property {number} r the harmonic rank (u32)
 * @property {number[]} exponents the `r` exponents `e'_k` (stored as i8)
 * @property {ArrayLike<number>} H the `a * r` harmonic weights, C order (`H[j * r + k]`)
 * @property {number} [coding] the coding byte (default: the payload's with bit 3 set)
 * @property {Uint8Array} [trailing] bytes after the block (nothing may follow)
 */

/**
 * An RBAS payload with harmonic weights after its weights (spec section 7.2's table): coding bit 3
 * set, u32 rank, i8 exponents, an integer block of `H`.
 * @param {Uint8Array} payload an RBAS payload without harmonic weights
 * @param {HarmonicPart} part
 * @returns {Uint8Array}
 */
function withHarmonic(payload, { r, exponents, H, coding, trailing }) {
  const p = payload.slice();
  p[5] = coding ?? (p[5] | RBAS_HARMONIC);
  return concat([p, u32(r), Uint8Array.from(exponents, (e) => e & 0xff), intBlock(H), trailing ?? new Uint8Array(0)]);
}

/**
 * A group payload's body (its prefix and integer blocks, without a check) and the decoded values of
 * its blocks, in stored order.
 * @param {import('../src/decoder.js').VhmaFile} file the file it is from
 * @param {Uint8Array} payload
 * @param {number} g
 */
function groupBody(file, payload, g) {
  const n = file.entries[g].count;
  const width = file.lowRank ? file.lowRank.rank : 3 * file.nFunctions;
  const coef = decodeInts(payload.subarray(8), n * width, 'coefficients');
  const blocks = [coef.values];
  let pos = 8 + coef.used;
  if (payload[5] !== 0) {
    const res = decodeInts(payload.subarray(pos), n * file.nPoints * 3, 'residuals');
    blocks.push(res.values);
    pos += res.used;
  }
  return { body: payload.subarray(0, pos), blocks };
}

/**
 * `bytes` (a file in group order) as a file of format `1.minor` whose RBAS payload is
 * `rbas(payload)`: every group check computed anew from the new model check (added where the file
 * had none), GIDX and the CRCs rewritten.
 * @param {Uint8Array} bytes
 * @param {(payload: Uint8Array) => Uint8Array} rbas
 * @param {number} [minor=6]
 * @returns {Promise<Uint8Array>}
 */
async function rewrite(bytes, rbas, minor = HARMONIC_VERSION[1]) {
  const original = await openVhma(bytes, { draco });
  const chunks = chunksOf(bytes).map((c) => (c.type === 'RBAS' ? { type: 'RBAS', payload: rbas(c.payload) } : c));
  const header = bytes.slice(0, 16);
  new DataView(header.buffer).setUint16(10, minor, true);
  const M = modelCheck(chunks);
  let g = 0;
  for (const c of chunks) {
    if (c.type !== 'FGRP') continue;
    const { body, blocks } = groupBody(original, c.payload, g);
    c.payload = minor >= 3 ? concat([body, u32(groupCheck(M, body.subarray(0, 8), blocks))]) : body.slice();
    g++;
  }
  return build(header, chunks);
}

/**
 * The harmonic coefficients of section 7.2 worked out here from a file's coefficients `W` and its
 * residual model (`mean` = s Dbar, `comps` = s tau_k D), in the order the formula is written.
 * @param {import('../src/decoder.js').VhmaFile} file the file without harmonic weights
 * @param {Float64Array} W its coefficients (F x a x 3)
 * @param {HarmonicPart} part
 */
function expectedCoefficients(file, W, { r, exponents, H }) {
  const a = file.nFunctions, F = file.nFrames, nv = file.header.nCageVertices;
  const { mean, comps } = file.detail;
  const out = new Float64Array(W.length);
  for (let t = 0; t < F; t++) {
    for (let j = 0; j < a; j++) {
      for (let c = 0; c < 3; c++) {
        let v = W[(t * a + j) * 3 + c] + (j < nv ? mean[t * 3 + c] : 0);
        for (let k = 0; k < r; k++) v += (2 ** -exponents[k] * H[j * r + k]) * comps[(k * F + t) * 3 + c];
        out[(t * a + j) * 3 + c] = v;
      }
    }
  }
  return out;
}

const maxAbs = (a) => a.reduce((m, v) => Math.max(m, Math.abs(v)), 0);
const maxDiff = (a, b) => a.reduce((m, v, i) => Math.max(m, Math.abs(v - b[i])), 0);

/** Random harmonic weights of rank r for a file: values in -1000..1000, exponents in -4..12. */
function randomPart(file, r, seed) {
  const rand = random(seed);
  const a = file.nFunctions;
  return {
    r,
    exponents: Array.from({ length: r }, () => Math.floor(rand() * 17) - 4),
    H: Array.from({ length: a * r }, () => Math.floor(rand() * 2001) - 1000),
  };
}

/** trajectory-space RBAS vectors of every coding format 1.5 allows there but 5, and both coefficient modes */
const BASES = [
  ['vectors/tube-checked-delta.vhma', 0],
  ['vectors/tube-checked-low-rank.vhma', 0],
  ['vectors/sphere-checked-context.vhma', 1],
  ['conformance/rbas-space1-coding2.vhma', 2],
  ['vectors/sphere-residual-context.vhma', 3],
  ['conformance/rbas-geometric-space1.vhma', 7],
];

test('format 1.6 defines coding bit 3, and the decoder reads 1.6', () => {
  assert.deepEqual(HARMONIC_VERSION, [1, 6]);
  assert.equal(RBAS_HARMONIC, 8);
  assert.equal(FORMAT_MINOR, 6);
});

test('harmonic weights beside every coding: coefficients() and the harmonic level are W_h, model and full are unchanged', async () => {
  for (const [path, coding] of BASES) {
    const bytes = load(path);
    const plain = await openVhma(bytes, { draco });
    assert.equal(plain.detail.space, 1, path);
    const W = plain.coefficients();
    const k = plain.detail.rank;
    for (const r of new Set([1, k])) {
      const part = randomPart(plain, r, 7 * r + coding);
      const file = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, part)), { draco });
      assert.deepEqual(file.version, [1, 6]);
      assert.equal(file.detail.harmonic.rank, r);
      assert.deepEqual(Array.from(file.detail.harmonic.exponents), part.exponents);
      assert.equal(file.detail.prediction, plain.detail.prediction);
      assert.equal(file.detail.context, plain.detail.context);
      assert.equal(file.detail.geometry, plain.detail.geometry);
      assert.equal(file.info().residualModel.harmonicWeights, r);
      assert.equal(plain.info().residualModel.harmonicWeights, 0);
      assert.equal(file.info().formatVersion, '1.6');
      // coefficients: W_h of section 7.2, within the conformance tolerance of section 12.1
      const expected = expectedCoefficients(plain, W, part);
      const coef = file.coefficients();
      const err = maxDiff(coef, expected);
      assert.ok(err <= 1e-12 * maxAbs(expected), `${path} r = ${r}: coefficients differ by ${err}`);
      assert.ok(maxDiff(coef, W) > 1e-6 * maxAbs(W), `${path} r = ${r}: the harmonic weights change the coefficients`);
      // group by group, the same
      for (let g = 0; g < file.nGroups; g++) {
        const a3 = 3 * file.nFunctions;
        const e = file.entries[g];
        assert.deepEqual(Array.from(file.groupCoefficients(g)), Array.from(coef.subarray(e.first * a3, (e.first + e.count) * a3)));
      }
      // the harmonic level is Phi W_h (the basis as the file without harmonic weights has it)
      const phi = await plain.basisMatrix();
      const m = file.nPoints;
      const harmonic = await file.frames({ level: 'harmonic' });
      const worst = mapError(phi, expected, harmonic, file);
      assert.ok(worst <= 1e-9 * file.header.diagonal, `${path} r = ${r}: harmonic frames differ by ${worst / file.header.diagonal} of the diagonal`);
      // the model and full levels use W: bit for bit those of the file without harmonic weights
      for (const level of ['model', 'full']) {
        assert.deepEqual(Array.from(await file.frames({ level })), Array.from(await plain.frames({ level })), `${path} r = ${r} ${level}`);
      }
      // a frame alone equals the same frame of the whole decode, at the harmonic level too
      const last = file.nFrames - 1, m3 = 3 * m;
      const fresh = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, part)), { draco });
      assert.deepEqual(Array.from(await fresh.frame(last, { level: 'harmonic' })), Array.from(harmonic.subarray(last * m3)), `${path} r = ${r} frame ${last}`);
    }
  }
});

test('with zero harmonic weights the harmonic level moves every point by the mean s Dbar[t] (the vertex functions sum to one)', async () => {
  const bytes = load('vectors/sphere-checked-context.vhma');
  const plain = await openVhma(bytes, { draco });
  const a = plain.nFunctions, m = plain.nPoints;
  const file = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, { r: 1, exponents: [0], H: new Array(a).fill(0) })), { draco });
  const before = await plain.frames({ level: 'harmonic' });
  const after = await file.frames({ level: 'harmonic' });
  const { mean } = plain.detail;
  assert.ok(maxAbs(mean) > 1e-6 * plain.header.diagonal, 'the mean moves');
  let worst = 0;
  for (let t = 0; t < plain.nFrames; t++) {
    for (let i = 0; i < m; i++) {
      for (let c = 0; c < 3; c++) {
        const o = (t * m + i) * 3 + c;
        worst = Math.max(worst, Math.abs(after[o] - (before[o] + mean[t * 3 + c])));
      }
    }
  }
  assert.ok(worst <= 1e-9 * plain.header.diagonal, `off by ${worst / plain.header.diagonal} of the diagonal`);
});

test('harmonic weights that hold a linear field move the points as that field times the component does', async () => {
  // sigma H[:, 0] = the identity coefficients' x column (to 2^-31): Phi sigma H reproduces the
  // reference points' x coordinate, so the harmonic level gains s Dbar[t] + X[i, 0] (s tau_0 D[0, t])
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const a = plain.nFunctions, m = plain.nPoints, F = plain.nFrames;
  const wid = plain.identity();
  const e = 30;
  const H = Array.from({ length: a }, (_, j) => Math.round(wid[3 * j] * 2 ** e));
  const file = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, { r: 1, exponents: [e], H })), { draco });
  const before = await plain.frames({ level: 'harmonic' });
  const after = await file.frames({ level: 'harmonic' });
  const { mean, comps } = plain.detail;
  const X = plain.reference;
  assert.ok(maxAbs(comps.subarray(0, 3 * F)) > 1e-6 * plain.header.diagonal, 'component 0 moves');
  let worst = 0;
  for (let t = 0; t < F; t++) {
    for (let i = 0; i < m; i++) {
      for (let c = 0; c < 3; c++) {
        const o = (t * m + i) * 3 + c;
        const want = before[o] + mean[t * 3 + c] + X[3 * i] * comps[t * 3 + c];
        worst = Math.max(worst, Math.abs(after[o] - want));
      }
    }
  }
  assert.ok(worst <= 1e-9 * plain.header.diagonal, `off by ${worst / plain.header.diagonal} of the diagonal`);
});

test('harmonic weights decode alike with a worker pool and while the file arrives', async () => {
  const { nodeBasisPool } = await import('../src/node.js');
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const part = randomPart(plain, 2, 99);
  const file = await rewrite(bytes, (p) => withHarmonic(p, part));
  const here = await openVhma(file, { draco });
  const harmonic = await here.frames({ level: 'harmonic' });
  const pool = nodeBasisPool(2);
  try {
    const there = await openVhma(file, { draco, basisPool: pool });
    assert.deepEqual(Array.from(await there.frames({ level: 'harmonic' })), Array.from(harmonic));
    assert.deepEqual(Array.from(await there.frames()), Array.from(await here.frames()));
    assert.deepEqual(Array.from(there.coefficients()), Array.from(here.coefficients()));
  } finally {
    pool.terminate();
  }
  // streaming: the first group (RBAS comes before GIDX in group order) decodes at the harmonic level
  const chunks = chunksOf(file);
  let end = 16;
  for (const c of chunks) {
    end += 12 + c.payload.length;
    if (c.type === 'FGRP') break;
  }
  const partial = await openPartial(file.subarray(0, end), { draco });
  assert.equal(partial.groupsAvailable, 1);
  const n = here.entries[0].count, m3 = 3 * here.nPoints;
  assert.deepEqual(Array.from(await partial.groupFrames(0, { level: 'harmonic' })), Array.from(harmonic.subarray(0, n * m3)));
  assert.deepEqual(Array.from(partial.groupCoefficients(0)), Array.from(here.groupCoefficients(0)));
});

test('a file of a newer minor version with harmonic weights decodes; one of minor 5 or below is an unknown coding', async () => {
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const part = randomPart(plain, 1, 5);
  const six = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, part)), { draco });
  const seven = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, part), 7), { draco });
  assert.deepEqual(Array.from(seven.coefficients()), Array.from(six.coefficients()));
  for (const minor of [5, 4, 3]) {
    await assert.rejects(openVhma(await rewrite(bytes, (p) => withHarmonic(p, part), minor), { draco }),
      refused(/unknown coding flags 8 \(bit 3 is format 1\.6, the file is 1\.\d\)/), `minor ${minor}`);
  }
  // bit 3 beside the geometric bit, in a file of 1.5
  const geo = load('conformance/rbas-geometric-space1.vhma');
  const gp = randomPart(await openVhma(geo, { draco }), 1, 3);
  await assert.rejects(openVhma(await rewrite(geo, (p) => withHarmonic(p, gp), 5), { draco }), refused(/unknown coding flags 15/));
  await openVhma(await rewrite(geo, (p) => withHarmonic(p, gp), 6), { draco });
});

test('coding values with bit 3 whose low bits are not an allowed coding, or with higher bits, are unknown codings', async () => {
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const part = randomPart(plain, 1, 11);
  for (const coding of [12, 14, 16, 24, 40, 136]) {
    await assert.rejects(openVhma(await rewrite(bytes, (p) => withHarmonic(p, { ...part, coding })), { draco }),
      refused(/RBAS: unknown coding flags/), `coding ${coding}`);
  }
});

test('harmonic weights in shape space (space 0) are corrupt', async () => {
  // a 1.2 vector of space 0, coding 0, made a 1.6 file (group checks added)
  const bytes = load('conformance/rbas-space0-coding0.vhma');
  const plain = await openVhma(bytes, { draco });
  assert.equal(plain.detail.space, 0);
  await openVhma(await rewrite(bytes, (p) => p), { draco }); // (the rewrite alone decodes)
  const part = randomPart(plain, 1, 2);
  await assert.rejects(openVhma(await rewrite(bytes, (p) => withHarmonic(p, part)), { draco }), refused(/harmonic weights .*shape space/));
});

test('harmonic weights in a level-ordered file (HEAD flags bit 3) are corrupt', async () => {
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const parts = takeApart(bytes);
  // the same file level-ordered decodes as a 1.6 file without harmonic weights
  await openVhma(levelOrdered(parts, { minor: 6 }), { draco });
  const part = randomPart(plain, 1, 4);
  const rbas = parts.chunks.find((c) => c.type === 'RBAS');
  rbas.payload = withHarmonic(rbas.payload, part);
  const file = levelOrdered(parts, { minor: 6 });
  await assert.rejects(openVhma(file, { draco }), refused(/harmonic weights .*level-ordered/));
  // (and a stream of it, once RBAS arrives)
  await assert.rejects((async () => {
    const f = await openPartial(file.subarray(0, file.length - 12), { draco });
    f.finish(file);
  })(), refused(/harmonic weights .*level-ordered/));
});

test('a harmonic rank of 0 or above k, an exponent outside -64..64, a weight of 2^52 are corrupt; the limits themselves decode', async () => {
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const a = plain.nFunctions, k = plain.detail.rank;
  const zeros = (r) => new Array(a * r).fill(0);
  const open = async (part) => {
    const f = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, part)), { draco });
    f.coefficients();
    await f.frames({ level: 'harmonic' });
    return f;
  };
  await assert.rejects(open({ r: 0, exponents: [], H: [] }), refused(/harmonic rank 0 outside 1\.\.4/));
  await assert.rejects(open({ r: k + 1, exponents: new Array(k + 1).fill(0), H: zeros(k + 1) }), refused(/harmonic rank 5 outside 1\.\.4/));
  for (const e of [65, -65, 127, -128]) {
    await assert.rejects(open({ r: 1, exponents: [e], H: zeros(1) }), refused(/harmonic exponent out of -64\.\.64/), `exponent ${e}`);
  }
  const f = await open({ r: 2, exponents: [64, -64], H: zeros(2) });
  assert.deepEqual(Array.from(f.detail.harmonic.exponents), [64, -64]);
  for (const v of [2 ** 52, -(2 ** 52)]) {
    const H = zeros(1);
    H[3] = v;
    await assert.rejects(open({ r: 1, exponents: [0], H }), refused(/2\^52/), `weight ${v}`);
  }
  const H = zeros(1);
  H[3] = 2 ** 52 - 1;
  await open({ r: 1, exponents: [64], H });
  // a short block, and bytes after the block
  await assert.rejects(openVhma(await rewrite(bytes, (p) => withHarmonic(p, { r: 1, exponents: [0], H: zeros(1) }).subarray(0, -3)), { draco }),
    (e) => e instanceof CorruptDataError);
  await assert.rejects(open({ r: 1, exponents: [0], H: zeros(1), trailing: Uint8Array.of(0) }), refused(/RBAS has 1 unexpected trailing bytes/));
  // the harmonic weights missing altogether (bit 3 set, nothing after the weights)
  await assert.rejects(openVhma(await rewrite(bytes, (p) => { const q = p.slice(); q[5] |= 8; return q; }), { draco }),
    (e) => e instanceof CorruptDataError);
});

test('a harmonic coefficient beyond 1e30 is corrupt, at every level', async () => {
  const bytes = load('vectors/tube-checked-delta.vhma');
  const plain = await openVhma(bytes, { draco });
  const a = plain.nFunctions;
  // sigma H = (2^51) 2^64, about 4e34, times components of the order of the diagonal
  const H = new Array(a).fill(0);
  H[a - 1] = 2 ** 51;
  const file = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, { r: 1, exponents: [-64], H })), { draco });
  assert.throws(() => file.coefficients(), refused(/harmonic coefficients beyond/));
  for (const level of ['harmonic', 'model', 'full']) {
    const f = await openVhma(await rewrite(bytes, (p) => withHarmonic(p, { r: 1, exponents: [-64], H })), { draco });
    await assert.rejects(f.frames({ level }), refused(/harmonic coefficients beyond/), level);
  }
});

/**
 * A trajectory-space RBAS payload of rank 1 over `F` frames and `m` points, every stored value 1,
 * with `tail` after its weights.
 */
function smallPayload(F, m, coding, tail, space = 1) {
  const head = new Uint8Array(14);
  const dv = new DataView(head.buffer);
  dv.setUint32(0, 1, true);
  head[4] = space;
  head[5] = coding;
  dv.setFloat64(6, 0.5, true);
  const [along, across] = space === 1 ? [F, m] : [m, F];
  return concat([head, Uint8Array.of(0), intBlock(new Array(3 * along).fill(1)), intBlock(new Array(3 * along).fill(1)),
    intBlock(new Array(across).fill(1)), tail]);
}

test('unpackDetail reads the harmonic weights after the weights: sigma_k H exact, a x r bounded by the payload', () => {
  const F = 2, m = 3, a = 5;
  const H = [3, -5, 7, 0, 2 ** 51];
  const tail = concat([u32(1), Uint8Array.of(2), intBlock(H)]);
  const d = unpackDetail(smallPayload(F, m, 8, tail), m, F, null, null, [1, 6], null, { nFunctions: a, levelOrdered: false });
  assert.equal(d.harmonic.rank, 1);
  assert.deepEqual(Array.from(d.harmonic.weights), H.map((v) => v / 4));
  // s Dbar and s tau D as for any trajectory-space model (running sums over time)
  assert.deepEqual(Array.from(d.mean), [0.5, 0.5, 0.5, 1, 1, 1]);
  // without bit 3, no harmonic weights, and nothing may follow the weights
  assert.equal(unpackDetail(smallPayload(F, m, 0, new Uint8Array(0)), m, F, null).harmonic, null);
  assert.throws(() => unpackDetail(smallPayload(F, m, 0, tail), m, F, null), refused(/trailing/));
  // a * r above 1024 L + 4096 (L the payload length), refused before the block is read
  const p = smallPayload(F, m, 8, concat([u32(1), Uint8Array.of(0)]));
  const big = 1024 * p.length + 4097;
  assert.throws(() => unpackDetail(p, m, F, null, null, [1, 6], null, { nFunctions: big, levelOrdered: false }), refused(/harmonic weights impossible/));
  assert.throws(() => unpackDetail(p, m, F, null, null, [1, 6], null, { nFunctions: big - 1, levelOrdered: false }), refused(/RBAS harmonic weights/));
  // the caller must say how many basis functions the file has
  assert.throws(() => unpackDetail(smallPayload(F, m, 8, tail), m, F, null, null, [1, 6]), InvalidInputError);
  // space 0, minor 5, a level-ordered file
  assert.throws(() => unpackDetail(smallPayload(F, m, 8, tail, 0), m, F, null, null, [1, 6], null, { nFunctions: a, levelOrdered: false }), refused(/shape space/));
  assert.throws(() => unpackDetail(smallPayload(F, m, 8, tail), m, F, null, null, [1, 5], null, { nFunctions: a, levelOrdered: false }), refused(/unknown coding/));
  assert.throws(() => unpackDetail(smallPayload(F, m, 8, tail), m, F, null, null, [1, 6], null, { nFunctions: a, levelOrdered: true }), refused(/level-ordered/));
});

test('the negative vectors of format 1.6 are refused with the manifest\'s messages', async () => {
  const manifest = JSON.parse(readFileSync(`${root}conformance.json`, 'utf8'));
  const entries = manifest.negative.filter((e) => /rbas-harmonic/.test(e.file));
  assert.equal(entries.length, 6);
  for (const entry of entries) {
    await assert.rejects(async () => {
      const file = await openVhma(load(entry.file), { draco });
      file.coefficients();
      await file.frames({ level: 'harmonic' });
      await file.frames();
    }, (e) => {
      assert.equal(e.name, entry.error, `${entry.file}: ${e.message}`);
      assert.ok(e.message.includes(entry.message), `${entry.file}: "${e.message}" lacks "${entry.message}"`);
      return true;
    });
  }
});

test('the positive vectors of format 1.6: coefficients W_h as expected, and the harmonic level is Phi W_h of them', async () => {
  const manifest = JSON.parse(readFileSync(`${root}conformance.json`, 'utf8'));
  const entries = manifest.positive.filter((e) => e.format === '1.6');
  assert.ok(entries.length >= 2, `${entries.length} vectors of format 1.6`);
  for (const entry of entries) {
    const exp = Object.assign({}, ...entry.expected.map((p) => parseNpz(load(p))));
    const file = await openVhma(load(entry.file), { draco });
    assert.ok(file.detail.harmonic, `${entry.file} has harmonic weights`);
    const coef = file.coefficients();
    const err = maxDiff(coef, exp.coefficients.data);
    assert.ok(err <= manifest.tolerances.coefficients * maxAbs(exp.coefficients.data), `${entry.file}: coefficients differ by ${err}`);
    const phi = await file.basisMatrix();
    const worst = mapError(phi, exp.coefficients.data, await file.frames({ level: 'harmonic' }), file);
    assert.ok(worst <= manifest.tolerances.frames * file.header.diagonal, `${entry.file}: harmonic frames differ by ${worst / file.header.diagonal} of the diagonal`);
    // the full level is the expected frames (the model level's E keeps the weights w)
    const ferr = maxDiff(await file.frames(), exp.frames.data);
    assert.ok(ferr <= manifest.tolerances.frames * file.header.diagonal, `${entry.file}: frames differ by ${ferr / file.header.diagonal}`);
  }
});
