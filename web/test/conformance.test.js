// The conformance suite as its manifest lists it (format_spec/conformance.json, spec section 12):
// every positive vector reproduces its expected values within the manifest's tolerances, every
// negative vector is refused with the error class the manifest names.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import { parseNpz } from './npz.js';

const root = fileURLToPath(new URL('../../format_spec/', import.meta.url));
const manifest = JSON.parse(readFileSync(`${root}conformance.json`, 'utf8'));
const load = (path) => new Uint8Array(readFileSync(`${root}${path}`));
const draco = await loadDracoDecoder();
const { tolerances } = manifest;

/** The expected arrays of a positive entry: the union of its .npz files. */
function expectedOf(entry) {
  const out = {};
  for (const path of entry.expected) Object.assign(out, parseNpz(load(path)));
  return out;
}

const maxAbs = (a) => a.reduce((m, v) => Math.max(m, Math.abs(v)), 0);
const maxDiff = (a, b) => a.reduce((m, v, i) => Math.max(m, Math.abs(v - b[i])), 0);
const ints = (a) => Array.from(a, Number);

test('the manifest lists positive vectors of formats 1.0 to 1.6 and negative vectors', () => {
  // 31 and 47 when format 1.3 was released; the suite only grows
  assert.ok(manifest.positive.length >= 31, `${manifest.positive.length} positive vectors`);
  assert.ok(manifest.negative.length >= 47, `${manifest.negative.length} negative vectors`);
  const formats = [...new Set(manifest.positive.map((e) => e.format))].sort();
  for (const f of ['1.0', '1.1', '1.2', '1.3']) assert.ok(formats.includes(f), f);
  for (const f of formats) assert.ok(['1.0', '1.1', '1.2', '1.3', '1.4', '1.5', '1.6'].includes(f), `a vector of format ${f}`);
});

/** The minor version of a manifest format `1.x`. */
const minorOf = (format) => Number(format.split('.')[1]);

/**
 * The expected frames of each decoding level an entry's expected values hold (`frames_harmonic`,
 * `frames_model`, `frames_full` or `<level>_frames`; `frames` is `full`, or the level a level
 * prefix holds).
 */
function levelFrames(exp, file) {
  const out = {};
  for (const level of ['harmonic', 'model', 'full']) {
    const e = exp[`frames_${level}`] ?? exp[`${level}_frames`];
    if (e) out[level] = e;
  }
  if (exp.frames) out[file.heldLevel] ??= exp.frames;
  return out;
}

for (const entry of manifest.positive) {
  test(`positive ${entry.file} (format ${entry.format})`, async () => {
    const exp = expectedOf(entry);
    const options = { draco };
    if (entry.reference === 'expected:reference') options.reference = Float64Array.from(exp.reference.data);
    const file = await openVhma(load(entry.file), options);
    assert.equal(`${file.version[0]}.${file.version[1]}`, entry.format);
    assert.equal(file.groupChecks, minorOf(entry.format) >= 3);
    // a level prefix (format 1.4): the levels it holds, and the first bytes of its file
    assert.deepEqual(file.levels, entry.levels ?? ['harmonic', 'model', 'full']);
    if (entry.prefix_of) {
      const bytes = load(entry.file), whole = load(entry.prefix_of);
      assert.ok(bytes.length < whole.length && bytes.every((b, i) => b === whole[i]), `${entry.file} is a prefix of ${entry.prefix_of}`);
      assert.ok(file.prefix);
    }
    const a = file.nFunctions, m = file.nPoints;

    const coef = file.coefficients();
    assert.deepEqual(exp.coefficients.shape, [file.nFrames, a, 3]);
    const cerr = maxDiff(exp.coefficients.data, coef);
    assert.ok(cerr <= tolerances.coefficients * maxAbs(exp.coefficients.data), `coefficients differ by ${cerr}`);

    // every level the expected values hold (a level prefix: the levels it holds)
    for (const [level, e] of Object.entries(levelFrames(exp, file))) {
      const frames = await file.frames({ level });
      assert.deepEqual(e.shape, [file.nFrames, m, 3]);
      const ferr = maxDiff(e.data, frames);
      assert.ok(ferr <= tolerances.frames * file.header.diagonal, `${level} frames differ by ${ferr / file.header.diagonal} of the diagonal`);
    }

    if (exp.basis) {
      const phi = await file.basisMatrix();
      const points = ints(exp.basis_points.data);
      assert.deepEqual(exp.basis.shape, [points.length, a]);
      const rows = new Float64Array(points.length * a);
      points.forEach((p, k) => rows.set(phi.subarray(p * a, (p + 1) * a), k * a));
      const berr = maxDiff(exp.basis.data, rows);
      assert.ok(berr <= tolerances.basis * maxAbs(exp.basis.data), `basis differs by ${berr}`);
    }
    if (exp.reference) assert.deepEqual(Array.from(file.reference), Array.from(exp.reference.data), 'reference');
    if (exp.cage_vertices) assert.deepEqual(Array.from(file.cage.vertices), Array.from(exp.cage_vertices.data), 'cage vertices');
    if (exp.cage_faces) assert.deepEqual(Array.from(file.cage.faces), ints(exp.cage_faces.data), 'cage faces');
    if (exp.reference) {
      // connectivity: present exactly when the file has it
      assert.deepEqual(file.faces ? Array.from(file.faces) : null, exp.faces ? ints(exp.faces.data) : null, 'faces');
      assert.deepEqual(file.tets ? Array.from(file.tets) : null, exp.tets ? ints(exp.tets.data) : null, 'tetrahedra');
      assert.deepEqual(file.polygons ? Array.from(file.polygons.indices) : null,
        exp.polygon_indices ? ints(exp.polygon_indices.data) : null, 'polygon indices');
      assert.deepEqual(file.polygons ? Array.from(file.polygons.offsets) : null,
        exp.polygon_offsets ? ints(exp.polygon_offsets.data) : null, 'polygon offsets');
      assert.deepEqual(file.components ? Array.from(file.components) : null,
        exp.components ? ints(exp.components.data) : null, 'components');
    }
  });
}

for (const entry of manifest.negative) {
  test(`negative ${entry.file}: ${entry.error} (${entry.what})`, async () => {
    await assert.rejects(async () => {
      const file = await openVhma(load(entry.file), { draco });
      file.coefficients();
      for (const level of file.levels) await file.frames({ level });
      await file.frames(); // (the full level: a level prefix refuses it)
    }, (e) => {
      assert.equal(e.name, entry.error, `${entry.file}: ${e.name}: ${e.message}`);
      return true;
    });
  });
}

test('with a worker pool (basisPool: the basis evaluated, kept and multiplied in workers) every positive vector decodes to the same float64 frames and every negative one is refused alike', async () => {
  const { nodeBasisPool } = await import('../src/node.js');
  const pool = nodeBasisPool(2);
  try {
    for (const entry of manifest.positive) {
      const options = { draco };
      if (entry.reference === 'expected:reference') options.reference = Float64Array.from(expectedOf(entry).reference.data);
      const here = await openVhma(load(entry.file), options);
      const there = await openVhma(load(entry.file), { ...options, basisPool: pool });
      const level = here.heldLevel;
      const a = await here.frames({ level }), b = await there.frames({ level });
      assert.equal(b.length, a.length, entry.file);
      for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) assert.fail(`${entry.file}: value ${i} is ${b[i]}, ${a[i]} on one thread`);
      const one = await there.frame(there.nFrames - 1, { level });
      assert.deepEqual(Array.from(one), Array.from(a.subarray(a.length - one.length)), `${entry.file}: the last frame alone`);
      await there.basisReady();
      assert.deepEqual(Array.from(await there.basisMatrix()), Array.from(await here.basisMatrix()), `${entry.file}: basis`);
    }
    for (const entry of manifest.negative) {
      await assert.rejects(async () => {
        const file = await openVhma(load(entry.file), { draco, basisPool: pool });
        file.coefficients();
        for (const level of file.levels) await file.frames({ level });
        await file.frames();
      }, (e) => {
        assert.equal(e.name, entry.error, `${entry.file}: ${e.name}: ${e.message}`);
        return true;
      });
    }
  } finally {
    pool.terminate();
  }
});

test('with the WebAssembly zstd decoder (three.js zstddec) every positive vector decodes to the same values and every negative one is refused alike', async () => {
  const { loadZstdDecoder } = await import('../src/node.js');
  const { useZstdDecoder } = await import('../src/zstd.js');
  const plain = [];
  for (const entry of manifest.positive) {
    const options = { draco };
    if (entry.reference === 'expected:reference') options.reference = Float64Array.from(expectedOf(entry).reference.data);
    const file = await openVhma(load(entry.file), options);
    plain.push({ options, frames: await file.frames({ level: file.heldLevel }), coef: file.coefficients() });
  }
  const refused = [];
  for (const entry of manifest.negative) {
    try {
      const file = await openVhma(load(entry.file), { draco });
      file.coefficients();
      for (const level of file.levels) await file.frames({ level });
      await file.frames();
      refused.push(null);
    } catch (e) {
      refused.push(`${e.name}: ${e.message}`);
    }
  }
  await loadZstdDecoder();
  try {
    for (const [k, entry] of manifest.positive.entries()) {
      const file = await openVhma(load(entry.file), plain[k].options);
      assert.deepEqual(Array.from(await file.frames({ level: file.heldLevel })), Array.from(plain[k].frames), entry.file);
      assert.deepEqual(Array.from(file.coefficients()), Array.from(plain[k].coef), entry.file);
    }
    for (const [k, entry] of manifest.negative.entries()) {
      let got = null;
      try {
        const file = await openVhma(load(entry.file), { draco });
        file.coefficients();
        for (const level of file.levels) await file.frames({ level });
        await file.frames();
      } catch (e) {
        got = `${e.name}: ${e.message}`;
      }
      assert.equal(got, refused[k], entry.file); // the same error, message included
    }
  } finally {
    useZstdDecoder(null);
  }
});
