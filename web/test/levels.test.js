// Format 1.4 (spec sections 9.2, 9.3, 10.2, 13): decoding levels, level-ordered files (HEAD flags
// bit 3, the longer GIDX, FGRP of residual mode 0, FRES chunks with their residual checks), level
// prefixes, and streaming a level-ordered file level by level.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, openPartial, CorruptDataError, TruncatedError, InvalidInputError, LEVELS, FORMAT_MINOR } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { parseHead } from '../src/chunks.js';
import { VhmaPlayer } from '../src/three/VhmaLoader.js';
import { parseNpz } from './npz.js';
import { chunksOf, concat, intBlock } from './bytes.js';
import { levelEnds, levelOrdered, prefix, takeApart, u32 } from './levels.js';

const root = fileURLToPath(new URL('../../format_spec/', import.meta.url));
const fixtures = fileURLToPath(new URL('./fixtures/levels/', import.meta.url));
const read = (path) => new Uint8Array(readFileSync(path));
const draco = await loadDracoDecoder();
const VECTORS = ['tube-checked-delta', 'tube-checked-low-rank', 'tube-checked-no-residuals'];
const PROGRESSIVE = ['tube-progressive-delta', 'tube-progressive-low-rank', 'tube-progressive-no-residuals'];
const refused = (pattern, Class = CorruptDataError) => (e) => e instanceof Class && pattern.test(e.message);
/** the frame tolerance of the conformance suite (spec section 12.1): 1e-9 of HEAD.diagonal */
const TOLERANCE = 1e-9;

const maxDiff = (a, b) => a.reduce((m, v, i) => Math.max(m, Math.abs(v - b[i])), 0);

/** Every frame at every level the file holds within tolerance of `expected` (frames_<level>). */
async function assertLevels(file, expected, what) {
  for (const level of file.levels) {
    const frames = await file.frames({ level });
    const exp = expected[`frames_${level}`];
    assert.deepEqual(exp.shape, [file.nFrames, file.nPoints, 3], what);
    const err = maxDiff(exp.data, frames);
    assert.ok(err <= TOLERANCE * file.header.diagonal, `${what} ${level}: frames differ by ${err / file.header.diagonal} of the diagonal`);
  }
}

/** Decode every group (coefficients and frames at every level), the way a negative vector is decoded. */
async function decodeAll(bytes) {
  const f = await openVhma(bytes, { draco });
  f.coefficients();
  for (const level of f.levels) await f.frames({ level });
  return f;
}

test('the decoder is of format 1.6 (it reads 1.4 files) and names the three levels', () => {
  assert.equal(FORMAT_MINOR, 6);
  assert.deepEqual([...LEVELS], ['harmonic', 'model', 'full']);
});

test('files in group order (1.3) decode at every level as the Python decoder does', async () => {
  for (const name of VECTORS) {
    const file = await openVhma(read(`${root}vectors/${name}.vhma`), { draco });
    const expected = parseNpz(read(`${fixtures}${name}.levels.npz`));
    assert.deepEqual(file.levels, ['harmonic', 'model', 'full']);
    assert.equal(file.heldLevel, 'full');
    assert.equal(file.prefix, null);
    assert.equal(file.levelEnds, null);
    await assertLevels(file, expected, name);
    // the default is full; frame and groupFrames take the level too
    assert.deepEqual(Array.from(await file.frame(1)), Array.from(await file.frame(1, { level: 'full' })));
    const m3 = 3 * file.nPoints;
    const harmonic = await file.frames({ level: 'harmonic' });
    assert.deepEqual(Array.from(await file.frame(1, { level: 'harmonic' })), Array.from(harmonic.subarray(m3, 2 * m3)));
    assert.deepEqual(Array.from(await file.groupFrames(0, { level: 'harmonic' })), Array.from(harmonic.subarray(0, file.entries[0].count * m3)));
    assert.deepEqual(Array.from(await file.groupFrames(0, 1, 2, { level: 'harmonic' })), Array.from(harmonic.subarray(m3, 2 * m3)));
    await assert.rejects(file.frame(0, { level: 'coarse' }), InvalidInputError);
  }
  // the levels differ where the file has their parts (RBAS, residuals), and coincide where it lacks them
  const delta = await openVhma(read(`${root}vectors/tube-checked-delta.vhma`), { draco });
  const [h, m, f] = await Promise.all(LEVELS.map((level) => delta.frames({ level })));
  assert.ok(maxDiff(h, m) > 0 && maxDiff(m, f) > 0);
  const plain = await openVhma(read(`${root}vectors/tube-checked-no-residuals.vhma`), { draco });
  const levels = await Promise.all(LEVELS.map((level) => plain.frames({ level })));
  assert.deepEqual(Array.from(levels[0]), Array.from(levels[2]));
});

test('a harmonic decode of a 1.3 group still compares its group check (residuals included)', async () => {
  const bytes = read(`${root}vectors/tube-checked-delta.vhma`);
  const chunks = chunksOf(bytes);
  const parts = takeApart(bytes);
  const g = 1;
  const i = chunks.findIndex((c) => c.type === 'FGRP') + g;
  const res = Array.from(parts.groups[g].resValues);
  res[0] += 1;
  const p = parts.groups[g];
  const old = chunks[i].payload;
  chunks[i] = { type: 'FGRP', payload: concat([old.subarray(0, 8), p.coef, intBlock(res), old.subarray(old.length - 4)]) };
  const { build } = await import('./bytes.js');
  const damaged = await openVhma(build(bytes, chunks), { draco });
  await assert.rejects(damaged.frame(2, { level: 'harmonic' }), refused(/FGRP 1: group check/));
});

test('level-ordered files written by the Python encoder decode at every level, whole and as level prefixes', async () => {
  for (const name of PROGRESSIVE) {
    const bytes = read(`${fixtures}${name}.vhma`);
    const expected = parseNpz(read(`${fixtures}${name}.levels.npz`));
    const [harmonicEnd, modelEnd] = Array.from(expected.ends.data, Number);
    const file = await openVhma(bytes, { draco });
    assert.deepEqual(file.version, [1, 4]);
    assert.ok(file.header.levelOrdered);
    assert.deepEqual(file.levelEnds, { harmonic: harmonicEnd, model: modelEnd });
    assert.deepEqual(file.levels, ['harmonic', 'model', 'full']);
    assert.equal(file.info().layout, 'level-ordered');
    await assertLevels(file, expected, name);
    const coef = file.coefficients();
    assert.ok(maxDiff(expected.coefficients.data, coef) <= 1e-12 * expected.coefficients.data.reduce((s, v) => Math.max(s, Math.abs(v)), 0));
    // no RBAS: the two ends coincide
    assert.equal(modelEnd === harmonicEnd, !file.detail, name);

    for (const [end, held] of [[harmonicEnd, modelEnd > harmonicEnd ? 'harmonic' : 'model'], [modelEnd, 'model']]) {
      const cut = bytes.slice(0, end); // `head -c END`
      const p = await openVhma(cut, { draco });
      assert.equal(p.prefix, held, `${name} cut at ${end}`);
      assert.equal(p.heldLevel, held);
      assert.deepEqual(p.levels, LEVELS.slice(0, LEVELS.indexOf(held) + 1));
      assert.equal(p.complete, false);
      await assertLevels(p, expected, `${name} prefix ${end}`);
      for (const level of LEVELS.slice(LEVELS.indexOf(held) + 1)) {
        await assert.rejects(p.frame(0, { level }), refused(/level prefix .* holds the .* only; the \w+ level needs the rest/, TruncatedError));
        await assert.rejects(p.groupFrames(0, { level }), TruncatedError);
        await assert.rejects(p.frames(), TruncatedError); // (the default is full)
      }
      assert.deepEqual(Array.from(p.coefficients()), Array.from(coef)); // the harmonic coefficients are in every prefix
      // a prefix counts the critical chunks it holds in its payload size, and IEND's 12 bytes (spec section 3)
      const heldChunks = chunksOf(cut.length === bytes.length ? bytes : concat([cut, bytes.subarray(bytes.length - 12)]));
      assert.equal(p.payloadSize, heldChunks.filter((c) => c.type[0] < 'a').reduce((s, c) => s + 12 + c.payload.length, 16));
      // the rest of the file completes it
      assert.equal(p.extend(bytes), true);
      assert.deepEqual(p.levels, ['harmonic', 'model', 'full']);
      assert.deepEqual(Array.from(await p.frames()), Array.from(await file.frames()));
    }
    // bytes that end at any other chunk boundary, or inside a chunk, are truncated
    let pos = 16;
    for (const c of chunksOf(bytes).slice(0, -1)) {
      pos += 12 + c.payload.length;
      if (pos === harmonicEnd || pos === modelEnd) continue;
      await assert.rejects(openVhma(bytes.slice(0, pos), { draco }), TruncatedError, `${name} cut at ${pos}`);
    }
    for (const cut of [harmonicEnd - 1, harmonicEnd + 1, modelEnd + 3, bytes.length - 1]) {
      await assert.rejects(openVhma(bytes.slice(0, cut), { draco }), TruncatedError, `${name} cut at ${cut}`);
    }
  }
});

test('1.3 vectors laid out in level order (spec section 9.2) decode to the same frames at every level', async () => {
  for (const name of VECTORS) {
    const source = read(`${root}vectors/${name}.vhma`);
    const bytes = levelOrdered(takeApart(source));
    const whole = await openVhma(source, { draco });
    const file = await openVhma(bytes, { draco });
    assert.deepEqual(chunksOf(bytes).filter((c) => c.type[0] < 'a').map((c) => c.type).filter((t, k, a) => t !== a[k - 1]),
      whole.header.hasResiduals
        ? ['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', ...(whole.lowRank ? ['CBAS'] : []), 'GIDX', 'FGRP', 'RBAS', 'FRES', 'IEND']
        : ['HEAD', 'REFS', 'CONN', 'CAGE', 'QPAR', 'GIDX', 'FGRP', 'IEND']);
    for (const level of LEVELS) {
      assert.deepEqual(Array.from(await file.frames({ level })), Array.from(await whole.frames({ level })), `${name} ${level}`);
    }
    await assertLevels(file, parseNpz(read(`${fixtures}${name}.levels.npz`)), name);
    const ends = levelEnds(bytes);
    for (const end of new Set([ends.harmonic, ends.model])) {
      const p = await openVhma(bytes.slice(0, end), { draco });
      for (const level of p.levels) assert.deepEqual(Array.from(await p.frames({ level })), Array.from(await whole.frames({ level })));
    }
  }
});

test('flags bit 3 needs format 1.4: a level-ordered file labelled 1.3 is refused', async () => {
  const bytes = read(`${fixtures}tube-progressive-delta.vhma`);
  const relabelled = bytes.slice();
  relabelled[10] = 3;
  await assert.rejects(openVhma(relabelled, { draco }), refused(/flags bit 3 \(level order\) in a format 1\.3 file/));
  const head = chunksOf(bytes)[0].payload;
  assert.throws(() => parseHead(head, [1, 3]), refused(/flags bit 3/));
  assert.ok(parseHead(head, [1, 4]).levelOrdered);
  assert.ok(parseHead(head, [1, 5]).levelOrdered); // a newer minor that uses nothing newer decodes
  // the spec's own layout with the minor version 5 decodes; with 2 (no group checks) it is refused
  const parts = takeApart(read(`${root}vectors/tube-checked-delta.vhma`));
  await decodeAll(levelOrdered(parts, { minor: 5 }));
  await assert.rejects(decodeAll(levelOrdered(parts, { minor: 2 })), refused(/flags bit 3/));
  // and a 1.4 file in group order (bit 3 clear) is read as before
  const plain = read(`${root}vectors/tube-checked-delta.vhma`).slice();
  plain[10] = 4;
  await decodeAll(plain);
});

test('every rule of a level-ordered file is enforced (spec sections 8, 9.2)', async () => {
  const parts = takeApart(read(`${root}vectors/tube-checked-delta.vhma`));
  const plain = takeApart(read(`${root}vectors/tube-checked-no-residuals.vhma`));
  await decodeAll(levelOrdered(parts)); // (the unbroken file decodes)
  await decodeAll(levelOrdered(plain));
  const cases = [
    // FGRP
    ['an FGRP of residual mode 1', { fgrp: (p, g) => { if (g === 1) p[5] = 1; return p; } }, /FGRP 1: residual mode 1 not allowed here \(a level-ordered file keeps its residuals in FRES\)/],
    ['an FGRP holding its residual block too', { fgrp: (p, g) => (g === 0 ? concat([p.subarray(0, p.length - 4), parts.groups[0].res, p.subarray(p.length - 4)]) : p) }, /chunk FGRP 0 has \d+ unexpected trailing bytes/],
    ['an FGRP whose check is the 1.3 check (coefficients and residuals)', { fgrp: (p, g) => (g === 2 ? concat([p.subarray(0, p.length - 4), u32(0)]) : p) }, /FGRP 2: group check/],
    // FRES
    ['an FRES labelled as another group', { fres: (p, g) => { if (g === 1) p[0] = 2; return p; } }, /FRES 1 is labelled as group 2/],
    ['an FRES of residual mode 0', { fres: (p, g) => { if (g === 0) p[4] = 0; return p; } }, /FRES 0: residual mode 0 \(must be 1 or 2\)/],
    ['an FRES of residual mode 3', { fres: (p, g) => { if (g === 0) p[4] = 3; return p; } }, /FRES 0: residual mode 3/],
    ['an FRES with a reserved byte set', { fres: (p, g) => { if (g === 2) p[5] = 1; return p; } }, /FRES 2: reserved bits set/],
    ['an FRES with a reserved u16 set', { fres: (p, g) => { if (g === 2) p[7] = 1; return p; } }, /FRES 2: reserved bits set/],
    ['an FRES with a wrong residual check', { fres: (p, g) => { if (g === 1) p[p.length - 1] ^= 1; return p; } }, /FRES 1: residual check [0-9a-f]{8} does not match/],
    ['an FRES with a byte after its block', { fres: (p, g) => (g === 0 ? concat([p.subarray(0, p.length - 4), Uint8Array.of(0), p.subarray(p.length - 4)]) : p) }, /chunk FRES 0 has 1 unexpected trailing bytes/],
    ['an FRES without its check', { fres: (p, g) => (g === 2 ? p.subarray(0, p.length - 4) : p) }, /FRES 2 residuals: compressed data overruns its chunk/],
    ['an FRES too short for its prefix and check', { fres: (p, g) => (g === 2 ? p.subarray(0, 10) : p) }, /FRES 2: payload of 10 bytes too short/],
    ['a residual changed (the chunk CRC recomputed)', { fres: (p, g) => (g === 0 ? concat([p.subarray(0, 8), intBlock(Array.from(parts.groups[0].resValues, (v, k) => (k === 5 ? v + 1 : v))), p.subarray(p.length - 4)]) : p) }, /FRES 0: residual check/],
    // chunks
    ['an FRES missing', { chunks: (l) => l.filter((c, k) => !(c.type === 'FRES' && l.slice(0, k).some((d) => d.type === 'FRES'))) }, /file holds 1 FRES chunks; HEAD declares 3 groups/],
    ['FRES before RBAS', { chunks: (l) => { const r = l.findIndex((c) => c.type === 'RBAS'); const [rb] = l.splice(r, 1); l.splice(l.length - 1, 0, rb); return l; } }, /out of order/],
    ['RBAS before GIDX (the order of section 2.1)', { chunks: (l) => { const r = l.findIndex((c) => c.type === 'RBAS'); const [rb] = l.splice(r, 1); l.splice(l.findIndex((c) => c.type === 'GIDX'), 0, rb); return l; } }, /out of order/],
    ['FGRP after RBAS', { chunks: (l) => { const k = l.findIndex((c) => c.type === 'FGRP'); const [fg] = l.splice(k, 1); l.splice(l.findIndex((c) => c.type === 'RBAS') + 1, 0, fg); return l; } }, /out of order/],
    ['a model end past the first FRES chunk', { chunks: (l) => l.filter((c) => c.type !== 'RBAS'), gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(8, dv.getBigUint64(0, true) + 100n, true); return g; } }, /GIDX: FRES entry 0 points before the model end/],
    ['an FRES chunk in group order', null, /unknown critical chunk FRES .* \(FRES belongs to level-ordered files only\)/],
    // GIDX
    ['a GIDX of the 1.3 length', { gidx: (g) => g.slice(16, 16 + 60) }, /GIDX has 60 bytes for 3 groups, expected 136/],
    ['a GIDX without its FRES entries', { gidx: (g) => g.slice(0, 16 + 60) }, /GIDX has 76 bytes/],
    ['a harmonic end one byte off', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(0, dv.getBigUint64(0, true) + 1n, true); return g; } }, /harmonic end .* is not the end of the last FGRP chunk/],
    ['a model end one byte off', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(8, dv.getBigUint64(8, true) - 1n, true); return g; } }, /model level ends at .*, not after RBAS/],
    ['a model end before the harmonic end', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(8, dv.getBigUint64(0, true) - 1n, true); return g; } }, /model end .* before the harmonic end/],
    ['an FRES entry pointing elsewhere', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(16 + 60 + 20 + 8, dv.getBigUint64(16 + 60 + 40 + 8, true), true); return g; } }, /GIDX FRES entry 1 does not point at the residuals of group 1/],
    ['an FRES entry of another length', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setUint32(16 + 60 + 16, dv.getUint32(16 + 60 + 16, true) + 1, true); return g; } }, /GIDX FRES entry 0 does not point/],
    ['an FRES entry of other frames', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setUint32(16 + 60 + 20 + 4, 1, true); return g; } }, /GIDX FRES entry 1 covers frames 2\+1, expected 2\+2/],
    ['an FGRP entry pointing elsewhere', { gidx: (g) => { const dv = new DataView(g.buffer); dv.setBigUint64(16 + 8, 0n, true); return g; } }, /GIDX entry 0 does not point at frame group 0/],
  ];
  for (const [what, tamper, pattern] of cases) {
    let bytes;
    if (tamper) bytes = levelOrdered(parts, tamper);
    else {
      // group order with an FRES chunk before IEND
      const source = read(`${root}vectors/tube-checked-delta.vhma`);
      const chunks = chunksOf(source);
      chunks.splice(chunks.length - 1, 0, { type: 'FRES', payload: new Uint8Array(12) });
      bytes = (await import('./bytes.js')).build(source, chunks);
    }
    await assert.rejects(decodeAll(bytes), refused(pattern), what);
  }
  // without residuals: no FRES at all, and a GIDX of 16 + 20 n bytes
  const extra = { type: 'FRES', payload: concat([prefix(0, 1), intBlock([]), u32(0)]) };
  await assert.rejects(decodeAll(levelOrdered(plain, { chunks: (l) => [...l.slice(0, -1), extra, l.at(-1)] })), refused(/GIDX has|FRES chunks in a file without residuals/));
  await assert.rejects(decodeAll(levelOrdered(plain, { gidx: (g) => concat([g, new Uint8Array(40)]) })), refused(/GIDX has 96 bytes for 2 groups, expected 56/));
  await assert.rejects(decodeAll(levelOrdered(plain, { gidx: (g) => { new DataView(g.buffer).setBigUint64(8, 5000n, true); return g; } })), refused(/without RBAS it ends with the harmonic level/));
});

test('the residual checks start from the model check continued over RBAS; the group checks do not cover RBAS', async () => {
  const parts = takeApart(read(`${root}vectors/tube-checked-delta.vhma`));
  const good = levelOrdered(parts);
  const chunks = chunksOf(good);
  const ri = chunks.findIndex((c) => c.type === 'RBAS');
  const rbas = chunks[ri].payload.slice();
  rbas[8] ^= 1; // the f64 step's lowest mantissa bit: another residual model, still valid
  chunks[ri] = { type: 'RBAS', payload: rbas };
  const { build } = await import('./bytes.js');
  const changed = await openVhma(build(good, chunks, false), { draco });
  // the harmonic level (FGRP checks from M) decodes; the full level (FRES checks from M_R) is refused
  await changed.frames({ level: 'harmonic' });
  await changed.frames({ level: 'model' }); // (RBAS decodes: a different but valid model)
  await assert.rejects(changed.frames({ level: 'full' }), refused(/FRES 0: residual check/));
  // a model chunk before GIDX changed is refused by the group checks
  const qi = chunks.findIndex((c) => c.type === 'QPAR');
  const qpar = chunks[qi].payload.slice();
  qpar[0] = qpar[0] === 0 ? 1 : qpar[0] - 1;
  const again = chunksOf(good);
  again[qi] = { type: 'QPAR', payload: qpar };
  await assert.rejects((await openVhma(build(good, again, false), { draco })).frames({ level: 'harmonic' }), refused(/FGRP 0: group check/));
});

test('streaming a level-ordered file: every frame at harmonic once the harmonic end is here, then model, then full', async () => {
  const bytes = read(`${fixtures}tube-progressive-delta.vhma`);
  const whole = await openVhma(bytes, { draco });
  const frames = Object.fromEntries(await Promise.all(LEVELS.map(async (l) => [l, await whole.frames({ level: l })])));
  const ends = whole.levelEnds;
  const m3 = 3 * whole.nPoints;
  let file = null;
  const seen = [];
  for (let n = 16; n <= bytes.length; n += 7) {
    const view = bytes.subarray(0, n);
    if (!file) file = await openPartial(view, { draco });
    else file.extend(view);
    if (!file) continue;
    const at = LEVELS.map((l) => file.groupsAvailableAt(l));
    if (n >= ends.harmonic) assert.equal(at[0], file.nGroups, `every group at harmonic at ${n}`);
    else assert.ok(at[0] < file.nGroups);
    assert.equal(at[1], n >= ends.model ? file.nGroups : 0, `model at ${n}`);
    assert.ok(at[2] <= at[1] && at[1] <= at[0]);
    assert.equal(file.groupsAvailable, at[2]);
    assert.equal(file.heldLevel, at[0] < file.nGroups ? null : LEVELS[at.lastIndexOf(file.nGroups)]);
    for (let g = 0; g < file.nGroups; g++) {
      const level = file.groupLevel(g);
      if (level === null) {
        await assert.rejects(file.groupFrames(g, { level: 'harmonic' }), refused(/has not arrived yet/, InvalidInputError));
        continue;
      }
      const e = file.entries[g];
      assert.deepEqual(Array.from(await file.groupFrames(g, { level })), Array.from(frames[level].subarray(e.first * m3, (e.first + e.count) * m3)), `group ${g} at ${level}, ${n} bytes`);
      if (level !== 'full') await assert.rejects(file.groupFrames(g), refused(/not arrived yet at the full level/, InvalidInputError));
      if (seen.at(-1) !== `${g}:${level}`) seen.push(`${g}:${level}`);
    }
  }
  assert.ok(file.complete);
  assert.deepEqual(file.levels, LEVELS);
  for (const level of LEVELS) for (let g = 0; g < file.nGroups; g++) assert.ok(seen.includes(`${g}:${level}`), `${g} ${level}`);

  // a stream that stops at a level end is a level prefix once finished; anywhere else it is truncated
  for (const [end, held] of [[ends.harmonic, 'harmonic'], [ends.model, 'model']]) {
    const f = await openPartial(bytes.subarray(0, ends.harmonic - 1), { draco });
    f.finish(bytes.subarray(0, end));
    assert.equal(f.prefix, held);
    assert.deepEqual(f.levels, LEVELS.slice(0, LEVELS.indexOf(held) + 1));
    await assert.rejects(f.frame(0), TruncatedError);
    assert.deepEqual(Array.from(await f.frame(0, { level: held })), Array.from(frames[held].subarray(0, m3)));
  }
  const f = await openPartial(bytes.subarray(0, ends.harmonic - 1), { draco });
  assert.throws(() => f.finish(bytes.subarray(0, ends.model + 12 + 18 + 4 - 1)), TruncatedError);
  const g = await openPartial(bytes.subarray(0, ends.harmonic - 1), { draco });
  const last = bytes.length - 12; // (all but IEND)
  assert.throws(() => g.finish(bytes.subarray(0, last)), refused(/no IEND chunk .* not at a level end/, TruncatedError));
});

test('the player shows a level-ordered file at the harmonic level first and replaces frames as finer levels arrive', async () => {
  const bytes = read(`${fixtures}tube-progressive-delta.vhma`);
  const whole = await openVhma(bytes, { draco });
  const ends = whole.levelEnds;
  const file = await openPartial(bytes.subarray(0, ends.harmonic), { draco });
  const player = new VhmaPlayer(file);
  const last = file.nFrames - 1;
  await player.seek(last);
  assert.equal(player.frameLevels[last], 'harmonic');
  const harmonic = await whole.frame(last, { level: 'harmonic' });
  player.positions.forEach((v, k) => assert.ok(Math.abs(v - harmonic[k]) <= 1e-6 * whole.header.diagonal));
  // the whole animation waits for the residuals
  let done = false;
  const all = player.decodeAll().then(() => { done = true; });
  await new Promise((r) => setTimeout(r, 20));
  assert.equal(done, false);
  file.extend(bytes.subarray(0, ends.model));
  player._arrived();
  // the frame on screen is decoded again at the model level, and shown by the next update
  player.update(0);
  await player.ensure(last);
  assert.equal(player.frameLevels[last], 'model');
  assert.equal(player.update(0), true);
  file.finish(bytes);
  player._arrived();
  await all;
  assert.ok(player.frameLevels.every((l) => l === 'full'));
  player.update(0);
  const full = await whole.frame(last);
  player.positions.forEach((v, k) => assert.ok(Math.abs(v - full[k]) <= 1e-6 * whole.header.diagonal));
  assert.equal(player.decoded, file.nFrames); // (each frame counted once)

  // a level prefix plays at its level, and its animation is made of that level
  const prefix = new VhmaPlayer(await openVhma(bytes.subarray(0, ends.model), { draco }));
  await prefix.decodeAll();
  assert.ok(prefix.frameLevels.every((l) => l === 'model'));
});
