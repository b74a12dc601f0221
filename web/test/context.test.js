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
