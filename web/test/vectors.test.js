// Every conformance vector in format_spec/vectors decodes to its expected frames and coefficients.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync, readdirSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { parseNpz } from './npz.js';

const dir = fileURLToPath(new URL('../../format_spec/vectors/', import.meta.url));
const names = readdirSync(dir).filter((f) => f.endsWith('.vhma')).map((f) => f.slice(0, -5)).sort();

/** bounding-box diagonal of frames (F x m x 3) */
function diagonal(frames) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < frames.length; i++) {
    lo[i % 3] = Math.min(lo[i % 3], frames[i]);
    hi[i % 3] = Math.max(hi[i % 3], frames[i]);
  }
  return Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
}

test('there are conformance vectors', () => assert.ok(names.length >= 13));

for (const name of names) {
  test(`vector ${name}`, async () => {
    const bytes = new Uint8Array(readFileSync(`${dir}${name}.vhma`));
    const expected = parseNpz(new Uint8Array(readFileSync(`${dir}${name}.expected.npz`)));
    const file = await openVhma(bytes, { draco: await loadDracoDecoder() });
    const coef = file.coefficients();
    const ec = expected.coefficients;
    assert.deepEqual(ec.shape, [file.nFrames, file.nFunctions, 3]);
    let scale = 0;
    for (let i = 0; i < ec.data.length; i++) scale = Math.max(scale, Math.abs(ec.data[i]));
    let cerr = 0;
    for (let i = 0; i < ec.data.length; i++) cerr = Math.max(cerr, Math.abs(coef[i] - ec.data[i]));
    assert.ok(cerr <= 1e-12 * scale, `coefficients differ by ${cerr} (scale ${scale})`);
    const frames = await file.frames();
    const ef = expected.frames;
    assert.deepEqual(ef.shape, [file.nFrames, file.nPoints, 3]);
    const diag = diagonal(expected.source.data);
    let ferr = 0;
    for (let i = 0; i < ef.data.length; i++) ferr = Math.max(ferr, Math.abs(frames[i] - ef.data[i]));
    assert.ok(ferr <= 1e-9 * diag, `frames differ by ${ferr / diag} of the diagonal`);
    if (file.header.hasResiduals) {
      const src = expected.source.data;
      let worst = 0;
      for (let p = 0; p < src.length; p += 3) {
        worst = Math.max(worst, Math.hypot(frames[p] - src[p], frames[p + 1] - src[p + 1], frames[p + 2] - src[p + 2]));
      }
      assert.ok(worst <= file.header.maxError, `error ${worst} beyond the bound ${file.header.maxError}`);
    }
    // random access: a frame alone equals the same frame of the full decode
    const i = file.nFrames - 1;
    const one = await file.frame(i);
    const m3 = 3 * file.nPoints;
    assert.deepEqual(Array.from(one), Array.from(frames.subarray(i * m3, (i + 1) * m3)));
  });
}

test('the basis evaluated by a pool of worker threads equals the one evaluated here', async () => {
  const { nodeBasisPool } = await import('../src/node.js');
  const pool = nodeBasisPool(2);
  try {
    for (const name of names.slice(0, 4)) {
      const bytes = new Uint8Array(readFileSync(`${dir}${name}.vhma`));
      const here = await openVhma(bytes, { draco: await loadDracoDecoder() });
      const there = await openVhma(bytes, { draco: await loadDracoDecoder(), basisEvaluator: pool.evaluate });
      assert.deepEqual(Array.from(await there.basisMatrix()), Array.from(await here.basisMatrix()));
    }
  } finally {
    pool.terminate();
  }
});

test('a frame decoded first (the basis evaluated for it) equals the same frame decoded with the rest', async () => {
  for (const name of names) {
    const bytes = new Uint8Array(readFileSync(`${dir}${name}.vhma`));
    const whole = await openVhma(bytes, { draco: await loadDracoDecoder() });
    const frames = await whole.frames();
    const m3 = 3 * whole.nPoints;
    for (const i of [0, whole.nFrames - 1]) {
      const fresh = await openVhma(bytes, { draco: await loadDracoDecoder() });
      const one = await fresh.frame(i);
      assert.deepEqual(Array.from(one), Array.from(frames.subarray(i * m3, (i + 1) * m3)), `${name} frame ${i}`);
      // and the basis made with it is the same
      assert.deepEqual(Array.from(await fresh.basisMatrix()), Array.from(await whole.basisMatrix()), `${name} basis`);
    }
  }
});
