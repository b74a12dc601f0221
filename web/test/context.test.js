// Context blocks and range-coded integer blocks written by the reference encoder decode exactly.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { decodeRows } from '../src/context.js';
import { decodeInts } from '../src/intblock.js';
import { CorruptDataError } from '../src/errors.js';

const fixtures = JSON.parse(readFileSync(new URL('./fixtures/context-blocks.json', import.meta.url), 'utf8'));
const hex = (s) => Uint8Array.from(s.match(/../g) ?? [], (b) => parseInt(b, 16));

test('context blocks of the reference encoder decode to their values', () => {
  for (const [k, cs] of fixtures.rows.entries()) {
    const nb = cs.ptr ? { ptr: Int32Array.from(cs.ptr), idx: Int32Array.from(cs.idx) } : null;
    const bytes = hex(cs.block);
    const { values, used } = decodeRows(bytes, cs.n, cs.c, nb, `case ${k}`);
    assert.equal(used, bytes.length);
    assert.deepEqual(Array.from(values), cs.values, `case ${k}`);
  }
});

test('range-coded integer blocks (layout 2) decode to their values', () => {
  for (const cs of fixtures.ints) {
    const bytes = hex(cs.block);
    const { values, used } = decodeInts(bytes, cs.values.length, 'ints');
    assert.equal(used, bytes.length);
    assert.deepEqual(Array.from(values), cs.values);
  }
});

test('damaged context blocks are refused with a CorruptDataError, never a wrong answer', () => {
  let refused = 0;
  for (const [k, cs] of fixtures.rows.entries()) {
    const nb = cs.ptr ? { ptr: Int32Array.from(cs.ptr), idx: Int32Array.from(cs.idx) } : null;
    const bytes = hex(cs.block);
    for (const cut of [1, 3, 7, Math.floor(bytes.length / 2), bytes.length - 1]) {
      if (cut >= bytes.length || cut < 1) continue;
      assert.throws(() => decodeRows(bytes.subarray(0, cut), cs.n, cs.c, nb, `case ${k}`), CorruptDataError);
      refused++;
    }
  }
  assert.ok(refused > 50);
});

test('the float64 range decoder equals the BigInt one on random streams and models', async () => {
  const { RangeDecoder, quantizedCdf } = await import('../src/rangecoder.js');
  const { BigIntRangeDecoder } = await import('./bigint-rangecoder.js');
  let seed = 99;
  const rand = () => ((seed = (Math.imul(seed, 1664525) + 1013904223) >>> 0) / 2 ** 32);
  let symbols = 0;
  for (let trial = 0; trial < 400; trial++) {
    const S = 2 + Math.floor(rand() * 104);
    const models = Array.from({ length: 4 }, () => quantizedCdf(Float64Array.from({ length: S }, () => (rand() < 0.3 ? 0 : Math.floor(rand() ** 4 * 65536)) + (rand() < 0.05 ? 1 : 0) || 1)));
    const words = Uint32Array.from({ length: Math.floor(rand() * 12) }, () => (rand() < 0.1 ? 0 : rand() < 0.1 ? 0xffffffff : Math.floor(rand() * 2 ** 32)));
    const a = new RangeDecoder(words, 'a');
    const b = new BigIntRangeDecoder(words, 'b');
    for (let k = 0; k < 60; k++) {
      const cdf = models[k % 4];
      let x, y;
      try { x = a.decode(cdf); } catch (e) { x = e.name; }
      try { y = b.decode(cdf); } catch (e) { y = e.name; }
      assert.equal(x, y, `trial ${trial} symbol ${k}`);
      assert.equal(a.maybeExhausted(), b.maybeExhausted(), `trial ${trial} symbol ${k} exhausted`);
      if (typeof x !== 'number') break;
      symbols++;
    }
  }
  assert.ok(symbols > 5000);
});
