// Format 1.5 (spec section 7.2): the geometric prediction of RBAS's per-point values (coding bit 2).
// Each point's fit reads R(i), its earlier one- and two-ring (the 12 highest, highest first); the
// weights reproduce an affine function of the reference position, points whose fit reads fewer than
// two points (or a degenerate neighbourhood) keep the mean prediction over E(i), the prediction
// undoes exactly, and the RBAS fields of format 1.5 are refused as the manifest says.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { openVhma, CorruptDataError } from '../src/index.js';
import { loadDracoDecoder } from '../src/node.js';
import {
  earlierNeighbours, fitNeighbours, geometricPredictor, unpredict, GEOMETRIC_VERSION, MIN_RIDGE_EXPONENT,
  MAX_RIDGE_EXPONENT, MAX_FIT_NEIGHBOURS,
} from '../src/chunks.js';
import { random } from './random.js';

const root = fileURLToPath(new URL('../../format_spec/', import.meta.url));

/**
 * A slightly perturbed n x n x n grid of points cut into Kuhn tetrahedra (6 per cube).
 * @param {number} n
 * @returns {{X: Float64Array, tets: Int32Array}}
 */
function grid(n) {
  const id = (x, y, z) => (z * n + y) * n + x;
  const X = new Float64Array(3 * n ** 3);
  for (let z = 0; z < n; z++) {
    for (let y = 0; y < n; y++) {
      for (let x = 0; x < n; x++) {
        const i = id(x, y, z);
        // a deterministic wobble, so that no neighbourhood is exactly symmetric
        X[3 * i] = 0.5 * x + 0.07 * Math.sin(1.3 * i);
        X[3 * i + 1] = 0.5 * y + 0.07 * Math.cos(2.1 * i);
        X[3 * i + 2] = 0.5 * z + 0.07 * Math.sin(0.7 * i + 1);
      }
    }
  }
  const paths = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
  const tets = [];
  for (let z = 0; z + 1 < n; z++) {
    for (let y = 0; y + 1 < n; y++) {
      for (let x = 0; x + 1 < n; x++) {
        for (const path of paths) {
          const p = [x, y, z];
          const tet = [id(...p)];
          for (const axis of path) {
            p[axis]++;
            tet.push(id(...p));
          }
          tets.push(...tet);
        }
      }
    }
  }
  return { X, tets: Int32Array.from(tets) };
}

/** An affine function of position. */
const affine = (X, i) => 1000.25 + 3000 * X[3 * i] - 1700 * X[3 * i + 1] + 450 * X[3 * i + 2];

/**
 * The stored values of an integer column under a predictor (the encoder's side, spec section 7.2):
 * `r[i] = v[i] - P`, `P` from the values `v` themselves (the decoder restores them first): over
 * `R(i)` (the predictor's fit lists) where the point is geometric, else the mean over `E(i)` (`nb`).
 */
function predictColumn(v, nb, predictor) {
  const r = Float64Array.from(v);
  const { ptr, idx } = predictor.fit;
  for (let i = 0; i < v.length; i++) {
    let P;
    if (predictor.geometric[i]) {
      const a = ptr[i], b = ptr[i + 1];
      let q = predictor.weights[a] * v[idx[a]];
      for (let k = a + 1; k < b; k++) q = q + predictor.weights[k] * v[idx[k]];
      P = Math.floor(q + 0.5);
    } else {
      const a = nb.ptr[i], b = nb.ptr[i + 1];
      if (b <= a) continue;
      let s = 0;
      for (let k = a; k < b; k++) s += v[nb.idx[k]];
      P = Math.floor(s / (b - a));
    }
    r[i] = v[i] - P;
  }
  return r;
}

/**
 * `R(i)` from the words of spec section 7.2, by sets: the points `j < i` paired with `i`, and the
 * points `l < i` paired with such a `j`, the (at most) 12 highest, in decreasing order.
 */
function fitLists(m, faces, tets) {
  const adjacent = Array.from({ length: m }, () => new Set());
  const pair = (p, q) => {
    if (p === q) return;
    adjacent[p].add(q);
    adjacent[q].add(p);
  };
  for (let f = 0; faces && f < faces.length; f += 3) {
    pair(faces[f], faces[f + 1]); pair(faces[f + 1], faces[f + 2]); pair(faces[f + 2], faces[f]);
  }
  for (let t = 0; tets && t < tets.length; t += 4) {
    for (let a = 0; a < 4; a++) for (let b = a + 1; b < 4; b++) pair(tets[t + a], tets[t + b]);
  }
  return adjacent.map((near, i) => {
    const ring = new Set([...near].filter((j) => j < i));
    for (const j of [...ring]) for (const l of adjacent[j]) if (l < i) ring.add(l);
    return [...ring].sort((x, y) => y - x).slice(0, 12);
  });
}

/** The lists of {@link fitNeighbours} as arrays, one per point. */
function lists(nb) {
  return Array.from({ length: nb.ptr.length - 1 }, (_, i) => Array.from(nb.idx.subarray(nb.ptr[i], nb.ptr[i + 1])));
}

test('format 1.5 defines the geometric prediction, ridge exponents 1..40, fits of at most 12 points', () => {
  assert.deepEqual(GEOMETRIC_VERSION, [1, 5]);
  assert.equal(MIN_RIDGE_EXPONENT, 1);
  assert.equal(MAX_RIDGE_EXPONENT, 40);
  assert.equal(MAX_FIT_NEIGHBOURS, 12);
  const { X, tets } = grid(3);
  const fit = fitNeighbours(X.length / 3, null, tets);
  for (const g of [0, 41, 2.5]) assert.throws(() => geometricPredictor(X, fit, g), RangeError);
  assert.equal(fitNeighbours(4, null, null), null);
  assert.equal(fitNeighbours(4, new Int32Array(0), new Int32Array(0)), null);
});

test('a fit reads R(i): the earlier one-ring and the two-ring through it, the 12 highest, highest first', () => {
  // a chain 0 - 1 - 2 - 3 (degenerate faces (p, q, q) give the one edge p-q), a triangle 4 5 6 and
  // point 7 joined to 6 alone: a two-ring point (j -> l with l < i) is read, one above i is not
  const faces = Int32Array.from([0, 1, 1, 1, 2, 2, 3, 2, 2, 4, 5, 6, 7, 6, 6, 5, 9, 9, 8, 3, 3]);
  const fit = fitNeighbours(10, faces, null);
  const nb = earlierNeighbours(10, faces, null);
  // point 2 reads 1 and, through it, 0; point 5 not 6 (above it); point 8 reads 3 and 3's 2 (not
  // 8's own neighbour); point 9 reads 5 and 5's 6 and 4, in index order (the two-ring 6 first)
  assert.deepEqual(lists(fit), [[], [0], [1, 0], [2, 1], [], [4], [5, 4], [6, 5, 4], [3, 2], [6, 5, 4]]);
  assert.deepEqual(lists(fit), fitLists(10, faces, null));
  // E(i) holds the earlier one-ring alone
  assert.deepEqual(lists(nb), [[], [0], [1], [2], [], [4], [5, 4], [6], [3], [5]]);
});

test('R(i) keeps the 12 highest of a large ring, and may leave out points of E(i)', () => {
  // point 20 is joined to 0..7 (so E(20) = 7..0) and to 19; 19 is joined to 8..18: the two-ring
  // through 19 supplies 18..8, which outrank 7..0
  const faces = [];
  for (let j = 0; j < 8; j++) faces.push(20, j, j);
  faces.push(20, 19, 19);
  for (let l = 8; l < 19; l++) faces.push(19, l, l);
  const F = Int32Array.from(faces);
  const fit = lists(fitNeighbours(21, F, null));
  const E = lists(earlierNeighbours(21, F, null));
  assert.deepEqual(E[20], [19, 7, 6, 5, 4, 3, 2, 1]);
  assert.deepEqual(fit[20], [19, 18, 17, 16, 15, 14, 13, 12, 11, 10, 9, 8]);
  assert.deepEqual(fit, fitLists(21, F, null));
});

test('R(i) equals the spec\'s sets on grids and random meshes (hubs of high degree among them)', () => {
  const { X, tets } = grid(5);
  const m = X.length / 3;
  const fit = fitNeighbours(m, null, tets);
  assert.deepEqual(lists(fit), fitLists(m, null, tets));
  // on the grid most fits read the full 12, and more points than the earlier neighbours
  const E = earlierNeighbours(m, null, tets);
  let full = 0, wider = 0;
  for (let i = 0; i < m; i++) {
    const n = fit.ptr[i + 1] - fit.ptr[i];
    if (n === 12) full++;
    if (n > E.ptr[i + 1] - E.ptr[i]) wider++;
  }
  assert.ok(full > m / 2 && wider > m / 2, `${full} full fits, ${wider} wider than E(i) of ${m}`);
  for (let seed = 1; seed <= 20; seed++) {
    const rand = random(seed);
    const n = 5 + Math.floor(rand() * 80);
    const hub = Math.floor(rand() * n);
    const pick = () => (rand() < 0.2 ? hub : Math.floor(rand() * n)); // repeats give degenerate faces
    const faces = Int32Array.from({ length: 3 * Math.floor(rand() * 3 * n) }, pick);
    const t = Int32Array.from({ length: 4 * Math.floor(rand() * n) }, pick);
    const f = seed % 3 === 0 ? null : faces, tt = seed % 3 === 1 ? null : t;
    if (!(f && f.length) && !(tt && tt.length)) continue;
    assert.deepEqual(lists(fitNeighbours(n, f, tt)), fitLists(n, f, tt), `seed ${seed}`);
  }
});

/**
 * How evenly the points that point `i`'s fit reads (`nb`: R(i)) spread around their centroid: det(S) / (trace(S) / 3)^3
 * (1 for an isotropic spread, 0 for neighbours on a plane or a line, which leave the gradient across
 * it to the ridge).
 */
function spread(X, nb, i) {
  const a = nb.ptr[i], n = nb.ptr[i + 1] - a;
  const e = [];
  for (let s = 0; s < n; s++) e.push([0, 1, 2].map((c) => X[3 * nb.idx[a + s] + c] - X[3 * i + c]));
  const b = [0, 1, 2].map((c) => e.reduce((t, d) => t + d[c], 0) / n);
  const S = [0, 1, 2].map((p) => [0, 1, 2].map((q) => e.reduce((t, d) => t + (d[p] - b[p]) * (d[q] - b[q]), 0)));
  const det = S[0][0] * (S[1][1] * S[2][2] - S[1][2] * S[2][1]) - S[0][1] * (S[1][0] * S[2][2] - S[1][2] * S[2][0]) +
    S[0][2] * (S[1][0] * S[2][1] - S[1][1] * S[2][0]);
  return det / ((S[0][0] + S[1][1] + S[2][2]) / 3) ** 3;
}

test('the geometric weights sum to one and predict an affine function of position (to the ridge bias 2^-g)', () => {
  const { X, tets } = grid(5);
  const m = X.length / 3;
  const nb = fitNeighbours(m, null, tets);
  // the ridge shrinks the gradient by about 2^-g (relative to the neighbourhood's spread): the
  // error of an affine field (values up to about 5000) falls as 2^-g, down to rounding
  for (const g of [40, 30, 20, 10, 4]) {
    const tol = 2e4 * 2 ** -g + 1e-9;
    const p = geometricPredictor(X, nb, g);
    let geometric = 0, spreadOut = 0, worst = 0;
    for (let i = 0; i < m; i++) {
      const a = nb.ptr[i], b = nb.ptr[i + 1];
      if (b - a < 2) {
        assert.equal(p.geometric[i], 0, `point ${i}'s fit reads ${b - a} points`);
        continue;
      }
      // every point of this grid whose fit reads three or more points is geometric; one that reads
      // two (S of rank one, M invertible by the ridge alone: delta about lambda^2 t) too while lambda^2
      // stays above the cofactors' rounding of t^2 2^-53 (at g = 40 it may round to delta <= 0)
      if (b - a >= 3 || g <= 30) assert.equal(p.geometric[i], 1, `point ${i}, g = ${g}`);
      if (!p.geometric[i]) continue;
      geometric++;
      if (b - a < 4 || spread(X, nb, i) < 0.05) continue;
      spreadOut++;
      let sum = p.weights[a], q = p.weights[a] * affine(X, nb.idx[a]);
      for (let k = a + 1; k < b; k++) {
        sum += p.weights[k];
        q += p.weights[k] * affine(X, nb.idx[k]);
      }
      assert.ok(Math.abs(sum - 1) < 1e-12, `point ${i}: weights sum to ${sum}`);
      worst = Math.max(worst, Math.abs(q - affine(X, i)));
    }
    assert.ok(geometric > 100 && spreadOut > 50, `${geometric} geometric points, ${spreadOut} spread out`);
    assert.ok(worst < tol, `g = ${g}: an affine field predicted to ${worst}`);
  }
});

test('points whose fit reads fewer than two points, or a degenerate neighbourhood, keep the mean prediction', () => {
  // 0, 1, 2 a triangle; 3 and 4 at the same place, 5 joined to both (t = 0); 6 joined to 5 alone,
  // but its fit reads 4 and 3 through 5 (on a line: the ridge alone makes M invertible); 7, 8, 9 a
  // triangle 1e160 across (t overflows); 10, 11, 12 one 1e100 across (t finite, the cofactors not)
  const X = Float64Array.from([
    0, 0, 0, 1, 0, 0, 0, 1, 0, 2, 2, 2, 2, 2, 2, 3, 2, 2, 0, 0, 5,
    1e160, 0, 0, -1e160, 0, 0, 0, 0, 0, 1e100, 0, 0, 0, 1e100, 0, 0, 0, 1e100,
  ]);
  const faces = Int32Array.from([0, 1, 2, 3, 4, 5, 5, 6, 6, 7, 8, 9, 10, 11, 12]);
  const nb = earlierNeighbours(13, faces, null);
  const fit = fitNeighbours(13, faces, null);
  assert.deepEqual(lists(nb), [[], [0], [1, 0], [], [3], [4, 3], [5], [], [7], [8, 7], [], [10], [11, 10]]);
  assert.deepEqual(lists(fit), [[], [0], [1, 0], [], [3], [4, 3], [5, 4, 3], [], [7], [8, 7], [], [10], [11, 10]]);
  const p = geometricPredictor(X, fit, 4);
  assert.deepEqual(Array.from(p.geometric), [0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]);
  // the weights of a non-geometric point are zero
  for (let i = 0; i < 13; i++) {
    if (p.geometric[i]) continue;
    for (let k = fit.ptr[i]; k < fit.ptr[i + 1]; k++) assert.equal(p.weights[k], 0, `point ${i}`);
  }
  // points 2 and 6 predicted geometrically over R(i), the others from the floor of the mean over
  // E(i) (point 5: floor((4 - 7) / 2) = -2; point 9: floor((5 + 8) / 2) = 6)
  const v = [10, 21, 40, -7, 4, -2, 1, 8, 5, 3, 1000, -1000, 77];
  const r = predictColumn(v, nb, p);
  assert.equal(r[1], 21 - 10);
  assert.equal(r[4], 4 - -7);
  assert.equal(r[5], 0);
  assert.equal(r[9], 3 - 6);
  assert.equal(r[12], 77 - 0);
  const at = (i, s) => p.weights[fit.ptr[i] + s];
  assert.equal(r[2], 40 - Math.floor((at(2, 0) * 21 + at(2, 1) * 10) + 0.5));
  // point 6 reads the two-ring points 4 and 3 (its mean prediction would be v[5] = -2 alone)
  const q6 = (at(6, 0) * -2 + at(6, 1) * 4) + at(6, 2) * -7;
  assert.equal(r[6], 1 - Math.floor(q6 + 0.5));
  assert.notEqual(r[6], 1 - -2);
  const back = Float64Array.from(r);
  unpredict(back, 1, nb, 'test', p);
  assert.deepEqual(Array.from(back), v);
  // the decoder's mean prediction alone restores the same values at every point but the geometric ones
  const mean = Float64Array.from(r);
  unpredict(mean, 1, nb, 'test');
  for (let i = 0; i < 13; i++) {
    if (p.geometric[i]) assert.notEqual(mean[i], v[i], `point ${i}`);
    else assert.equal(mean[i], v[i], `point ${i}`);
  }
});

test('an affine integer column leaves small residuals under the geometric prediction and restores exactly', () => {
  const { X, tets } = grid(5);
  const m = X.length / 3;
  const nb = earlierNeighbours(m, null, tets);
  const fit = fitNeighbours(m, null, tets);
  const p = geometricPredictor(X, fit, 30);
  // three columns: the affine field, its negation plus a constant, and a large-valued one
  const c = 3;
  const v = new Float64Array(m * c);
  for (let i = 0; i < m; i++) {
    v[i * c] = Math.round(affine(X, i));
    v[i * c + 1] = Math.round(-affine(X, i) + 12345);
    v[i * c + 2] = Math.round(2 ** 40 + 1e6 * affine(X, i));
  }
  const stored = new Float64Array(m * c);
  for (let j = 0; j < c; j++) {
    const column = Float64Array.from({ length: m }, (_, i) => v[i * c + j]);
    const r = predictColumn(column, nb, p);
    for (let i = 0; i < m; i++) stored[i * c + j] = r[i];
  }
  let geometricWorst = 0, meanWorst = 0;
  for (let i = 0; i < m; i++) {
    if (!p.geometric[i] || fit.ptr[i + 1] - fit.ptr[i] < 4 || spread(X, fit, i) < 0.05) continue;
    geometricWorst = Math.max(geometricWorst, Math.abs(stored[i * c]));
    // what the mean prediction (over E(i)) would have left
    let s = 0;
    for (let k = nb.ptr[i]; k < nb.ptr[i + 1]; k++) s += v[nb.idx[k] * c];
    meanWorst = Math.max(meanWorst, Math.abs(v[i * c] - Math.floor(s / (nb.ptr[i + 1] - nb.ptr[i]))));
  }
  assert.ok(geometricWorst <= 3, `geometric residuals up to ${geometricWorst}`);
  assert.ok(meanWorst > 100 * geometricWorst, `mean residuals up to ${meanWorst}`);
  const back = Float64Array.from(stored);
  unpredict(back, c, nb, 'test', p);
  assert.deepEqual(Array.from(back), Array.from(v));
  // without the predictor the same stored values restore to something else
  const other = Float64Array.from(stored);
  unpredict(other, c, nb, 'test');
  assert.notDeepEqual(Array.from(other), Array.from(v));
});

test('a geometric prediction beyond 2^53 or a restored value beyond 2^52 is corrupt', () => {
  // the chain 0 - 1 - 2, point 2 ten units along the line of 1 and (through 1) 0: an extrapolation,
  // q near 17.9 V for the values V (point 1) and -V (point 0)
  const X = Float64Array.from([0, 0, 0, 1, 0, 0, 10, 0, 0]);
  const faces = Int32Array.from([0, 1, 1, 1, 2, 2]);
  const nb = earlierNeighbours(3, faces, null);
  const fit = fitNeighbours(3, faces, null);
  assert.deepEqual(lists(nb), [[], [0], [1]]);
  assert.deepEqual(lists(fit), [[], [0], [1, 0]]);
  const p = geometricPredictor(X, fit, 4);
  assert.equal(p.geometric[2], 1);
  const gain = p.weights[1] - p.weights[2];
  assert.ok(gain > 17 && gain < 19, `extrapolation gain ${gain}`);
  const stored = (V) => Float64Array.from([-V, 2 * V, 0]);
  const ok = stored(2 ** 40);
  unpredict(ok, 1, nb, 'test', p);
  assert.equal(ok[2], Math.floor(p.weights[1] * 2 ** 40 + p.weights[2] * -(2 ** 40) + 0.5));
  assert.throws(() => unpredict(stored(2 ** 49), 1, nb, 'test', p), (e) => e instanceof CorruptDataError && /2\^53/.test(e.message));
  assert.throws(() => unpredict(stored(2 ** 48), 1, nb, 'test', p), (e) => e instanceof CorruptDataError && /2\^52/.test(e.message));
});

test('the negative vectors of format 1.5 are refused with the manifest\'s messages', async () => {
  const manifest = JSON.parse(readFileSync(`${root}conformance.json`, 'utf8'));
  const draco = await loadDracoDecoder();
  const entries = manifest.negative.filter((e) => /rbas-geometric|rbas-ridge/.test(e.file));
  assert.equal(entries.length, 4);
  for (const entry of entries) {
    await assert.rejects(async () => {
      const file = await openVhma(new Uint8Array(readFileSync(`${root}${entry.file}`)), { draco });
      await file.frames();
    }, (e) => {
      assert.equal(e.name, entry.error, `${entry.file}: ${e.message}`);
      assert.ok(e.message.includes(entry.message), `${entry.file}: "${e.message}" lacks "${entry.message}"`);
      return true;
    });
  }
});
