// A file still arriving: groups decode as their chunks arrive and match the whole file's decode.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync, readdirSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, openPartial, CorruptDataError } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';

const dir = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const names = readdirSync(dir).filter((f) => f.endsWith('.vhma')).sort();
const draco = await loadDracoDecoder();

test('groups become decodable as the bytes arrive, equal to the whole decode', async () => {
  for (const name of names) {
    const bytes = new Uint8Array(readFileSync(`${dir}${name}`));
    const whole = await openVhma(bytes, { draco });
    const expected = await whole.frames();
    let file = null;
    let seen = 0;
    for (let n = 16; n <= bytes.length; n += Math.max(1, Math.floor(bytes.length / 50))) {
      const prefix = bytes.subarray(0, n);
      if (!file) file = await openPartial(prefix, { draco });
      else file.extend(prefix);
      if (!file) continue;
      for (; seen < file.groupsAvailable; seen++) {
        const e = file.entries[seen];
        const got = await file.groupFrames(seen);
        const m3 = 3 * file.nPoints;
        assert.deepEqual(Array.from(got), Array.from(expected.subarray(e.first * m3, (e.first + e.count) * m3)), `${name} group ${seen}`);
      }
    }
    if (!file) file = await openPartial(bytes, { draco });
    assert.equal(file.extend(bytes), true);
    assert.equal(file.groupsAvailable, file.nGroups);
    assert.ok(file.complete);
  }
});

test('a file whose end is damaged fails when its last bytes arrive', async () => {
  const bytes = new Uint8Array(readFileSync(`${dir}${names[0]}`));
  const file = await openPartial(bytes.subarray(0, bytes.length - 12), { draco });
  const longer = new Uint8Array(bytes.length + 1);
  longer.set(bytes);
  assert.throws(() => file.extend(longer), CorruptDataError);
  assert.equal(file.complete, false);
});
