// Damaged files are refused with the decoder's typed errors: never a wrong answer, another kind of
// exception or a hang.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync, readdirSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, CorruptDataError, TruncatedError, UnsupportedVersionError, VhmaError } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { build as buildFixed, chunksOf } from './bytes.js';

const dir = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const names = readdirSync(dir).filter((f) => f.endsWith('.vhma')).sort();
const load = (name) => new Uint8Array(readFileSync(`${dir}${name}`));
const draco = await loadDracoDecoder();

/** Decode everything a file holds (every group's frames). */
async function decodeAll(bytes) {
  const f = await openVhma(bytes, { draco });
  await f.frames();
  return f;
}

/** A container from chunks (CRC recomputed; GIDX kept as it is). */
const build = (head, chunks) => buildFixed(head, chunks, false);

test('truncation at many offsets is refused as corrupt (TruncatedError inside the container)', async () => {
  for (const name of names) {
    const bytes = load(name);
    const cuts = new Set([0, 1, 7, 8, 15, 16, 20, 27, bytes.length - 1, bytes.length - 4, bytes.length - 12]);
    for (let k = 1; k < 40; k++) cuts.add(Math.floor((k * bytes.length) / 40));
    for (const cut of cuts) {
      await assert.rejects(decodeAll(bytes.subarray(0, cut)), (e) => e instanceof TruncatedError || (cut < 8 && e instanceof CorruptDataError),
        `${name} cut at ${cut}`);
    }
  }
});

test('a flipped CRC is refused', async () => {
  for (const name of names) {
    const bytes = load(name).slice();
    bytes[bytes.length - 13] ^= 0x01; // last CRC byte before IEND
    await assert.rejects(decodeAll(bytes), (e) => e instanceof CorruptDataError && /CRC/.test(e.message), name);
  }
});

test('an unknown critical chunk is refused, an unknown ancillary chunk skipped', async () => {
  const bytes = load(names[0]);
  const chunks = chunksOf(bytes);
  const withCritical = [...chunks.slice(0, -1), { type: 'ABCD', payload: new Uint8Array(3) }, chunks.at(-1)];
  await assert.rejects(decodeAll(build(bytes, withCritical)), (e) => e instanceof CorruptDataError && /unknown critical chunk ABCD/.test(e.message));
  const withAncillary = [...chunks.slice(0, -1), { type: 'abcd', payload: new Uint8Array(3) }, chunks.at(-1)];
  const f = await decodeAll(build(bytes, withAncillary));
  assert.equal(f.nFrames, (await decodeAll(bytes)).nFrames);
});

test('signature, version, order and trailing bytes', async () => {
  const bytes = load(names[0]);
  const b1 = bytes.slice(); b1[4] = 0x0d; // a damaged signature
  await assert.rejects(decodeAll(b1), CorruptDataError);
  const b2 = bytes.slice(); b2[8] = 2; // major version 2
  await assert.rejects(decodeAll(b2), UnsupportedVersionError);
  const b3 = bytes.slice(); b3[8] = 0; // major version 0
  await assert.rejects(decodeAll(b3), UnsupportedVersionError);
  const b4 = new Uint8Array(bytes.length + 1); b4.set(bytes);
  await assert.rejects(decodeAll(b4), (e) => e instanceof CorruptDataError && /trailing/.test(e.message));
  const chunks = chunksOf(bytes);
  const swapped = [chunks[1], chunks[0], ...chunks.slice(2)];
  await assert.rejects(decodeAll(build(bytes, swapped)), CorruptDataError);
  const noQpar = chunks.filter((c) => c.type !== 'QPAR');
  await assert.rejects(decodeAll(build(bytes, noQpar)), (e) => e instanceof CorruptDataError && /QPAR/.test(e.message));
});

test('damaged payloads with valid CRCs: a typed error or a decode, nothing else', async () => {
  let refused = 0;
  let runs = 0;
  let seed = 12345;
  const rand = () => ((seed = (seed * 1103515245 + 12345) >>> 0) / 2 ** 32);
  for (const name of names) {
    const bytes = load(name);
    const chunks = chunksOf(bytes);
    for (let trial = 0; trial < 40; trial++) {
      const ci = Math.floor(rand() * (chunks.length - 1));
      const c = chunks[ci];
      if (!c.payload.length) continue;
      const payload = c.payload.slice();
      const flips = 1 + Math.floor(rand() * 3);
      for (let k = 0; k < flips; k++) payload[Math.floor(rand() * payload.length)] ^= 1 << Math.floor(rand() * 8);
      const mutated = chunks.slice();
      mutated[ci] = { type: c.type, payload };
      runs++;
      try {
        await decodeAll(build(bytes, mutated));
      } catch (e) {
        assert.ok(e instanceof VhmaError, `${name} ${c.type}: ${e && e.stack}`);
        refused++;
      }
    }
  }
  assert.ok(refused > runs / 3, `${refused} of ${runs} refused`);
});
