/**
 * Values of the Variational Harmonic Maps basis of a triangle cage (spec section 10, the project's
 * basis note): `nv` linear-density double layers (vertex functions), then `nf` constant-density
 * single layers (face functions), with `G(x, xi) = -1 / (4 pi |x - xi|)` and outward faces, from
 * their closed forms in float64.
 * @module basis
 */

const FOUR_PI = 4 * Math.PI;

/**
 * Per-cage constants of the closed forms.
 * @typedef {object} CageGeometry
 * @property {number} nv
 * @property {number} nf
 * @property {number} ne
 * @property {Float64Array} vertices nv x 3
 * @property {Int32Array} faces nf x 3
 * @property {Int32Array} edges ne x 2, lower index first
 * @property {Float64Array} edgeLength ne
 * @property {Int32Array} faceEdges nf x 3: undirected edge of face edge k (corner k to k + 1)
 * @property {Float64Array} normal nf x 3 outward unit normals
 * @property {Float64Array} edgeNormal nf x 3 x 3: in-plane outward normal m_e of face edge e
 * @property {Float64Array} baryGradient nf x 3 x 3: gradient g_k of corner k's barycentric coordinate
 * @property {Float64Array} cornerEdge nf x 3 x 3: c[k, e] = g_k . m_e
 */

/**
 * @param {Float64Array} V
 * @param {Int32Array} F
 * @returns {CageGeometry}
 */
export function cageGeometry(V, F) {
  const nv = V.length / 3;
  const nf = F.length / 3;
  /** @type {Map<number, number>} */
  const edgeOf = new Map();
  const keys = [];
  for (let c = 0; c < 3 * nf; c++) {
    const f = Math.floor(c / 3), k = c % 3;
    const a = F[c], b = F[3 * f + ((k + 1) % 3)];
    const key = Math.min(a, b) * nv + Math.max(a, b);
    if (!edgeOf.has(key)) { edgeOf.set(key, -1); keys.push(key); }
  }
  keys.sort((x, y) => x - y);
  keys.forEach((key, i) => edgeOf.set(key, i));
  const ne = keys.length;
  const edges = new Int32Array(2 * ne);
  const edgeLength = new Float64Array(ne);
  keys.forEach((key, i) => {
    const a = Math.floor(key / nv), b = key % nv;
    edges[2 * i] = a;
    edges[2 * i + 1] = b;
    const dx = V[3 * b] - V[3 * a], dy = V[3 * b + 1] - V[3 * a + 1], dz = V[3 * b + 2] - V[3 * a + 2];
    edgeLength[i] = Math.sqrt(dx * dx + dy * dy + dz * dz);
  });
  const faceEdges = new Int32Array(3 * nf);
  const normal = new Float64Array(3 * nf);
  const edgeNormal = new Float64Array(9 * nf);
  const baryGradient = new Float64Array(9 * nf);
  const cornerEdge = new Float64Array(9 * nf);
  const cross = (u, w) => [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
  for (let f = 0; f < nf; f++) {
    const p = [0, 1, 2].map((k) => [V[3 * F[3 * f + k]], V[3 * F[3 * f + k] + 1], V[3 * F[3 * f + k] + 2]]);
    for (let k = 0; k < 3; k++) {
      const a = F[3 * f + k], b = F[3 * f + ((k + 1) % 3)];
      faceEdges[3 * f + k] = edgeOf.get(Math.min(a, b) * nv + Math.max(a, b));
    }
    const l = [0, 1, 2].map((k) => [0, 1, 2].map((d) => p[(k + 1) % 3][d] - p[k][d]));
    const cr = cross(l[0], l[2].map((x) => -x));
    const area2 = Math.sqrt(cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]);
    const n = cr.map((x) => x / area2);
    normal.set(n, 3 * f);
    const m = [];
    const g = [];
    for (let k = 0; k < 3; k++) {
      const len = Math.sqrt(l[k][0] ** 2 + l[k][1] ** 2 + l[k][2] ** 2);
      const t = l[k].map((x) => x / len);
      m.push(cross(t, n));
      g.push(cross(n, l[(k + 1) % 3]).map((x) => x / area2));
    }
    for (let k = 0; k < 3; k++) {
      for (let d = 0; d < 3; d++) {
        edgeNormal[9 * f + 3 * k + d] = m[k][d];
        baryGradient[9 * f + 3 * k + d] = g[k][d];
      }
      for (let e = 0; e < 3; e++) {
        cornerEdge[9 * f + 3 * k + e] = g[k][0] * m[e][0] + g[k][1] * m[e][1] + g[k][2] * m[e][2];
      }
    }
  }
  return { nv, nf, ne, vertices: V, faces: F, edges, edgeLength, faceEdges, normal, edgeNormal, baryGradient, cornerEdge };
}

/**
 * Basis values at points `X[start..stop)`, written to rows of `out` (row-major, `nv + nf` columns,
 * row 0 of `out` is point `start`).
 *
 * With `W` (a x 3 coefficients), the positions `Phi W` of those points are written to `pos`
 * ((stop - start) x 3) as each row is made, while it is in cache: the sums of the decoder's frame
 * product, in the same order, so the same float64 values.
 * @param {CageGeometry} geom
 * @param {Float64Array} X points (n x 3)
 * @param {number} start
 * @param {number} stop
 * @param {Float64Array} out (stop - start) x (nv + nf)
 * @param {Float64Array} [W] a x 3
 * @param {Float64Array} [pos] (stop - start) x 3
 * @returns {boolean} whether every value written to `out` is finite
 */
export function basisValues(geom, X, start, stop, out, W = undefined, pos = undefined) {
  const { nv, nf, ne, vertices: V, faces: F, edges, edgeLength, faceEdges, normal, edgeNormal, baryGradient, cornerEdge } = geom;
  const a = nv + nf;
  const A = new Float64Array(3 * nv);
  const R = new Float64Array(nv);
  const I = new Float64Array(ne);
  let finite = true;
  for (let p = start; p < stop; p++) {
    const x = X[3 * p], y = X[3 * p + 1], z = X[3 * p + 2];
    for (let v = 0; v < nv; v++) {
      const ax = V[3 * v] - x, ay = V[3 * v + 1] - y, az = V[3 * v + 2] - z;
      A[3 * v] = ax; A[3 * v + 1] = ay; A[3 * v + 2] = az;
      R[v] = Math.sqrt(ax * ax + ay * ay + az * az);
    }
    for (let e = 0; e < ne; e++) {
      const i = edges[2 * e], j = edges[2 * e + 1];
      const ax = A[3 * i], ay = A[3 * i + 1], az = A[3 * i + 2];
      const bx = A[3 * j], by = A[3 * j + 1], bz = A[3 * j + 2];
      const Ra = R[i], Rb = R[j];
      const ab = ax * bx + ay * by + az * bz;
      const P = Ra * Rb;
      let E;
      if (ab >= 0) E = P + ab;
      else {
        const cx = ay * bz - az * by, cy = az * bx - ax * bz, cz = ax * by - ay * bx;
        E = (cx * cx + cy * cy + cz * cz) / (P - ab);
      }
      const s = Ra + Rb;
      const L = edgeLength[e];
      I[e] = Math.log1p((L * (s + L)) / E);
    }
    const row = (p - start) * a;
    for (let k = 0; k < nv; k++) out[row + k] = 0;
    for (let f = 0; f < nf; f++) {
      const c0 = F[3 * f], c1 = F[3 * f + 1], c2 = F[3 * f + 2];
      const a1x = A[3 * c0], a1y = A[3 * c0 + 1], a1z = A[3 * c0 + 2];
      const a2x = A[3 * c1], a2y = A[3 * c1 + 1], a2z = A[3 * c1 + 2];
      const a3x = A[3 * c2], a3y = A[3 * c2 + 1], a3z = A[3 * c2 + 2];
      const R1 = R[c0], R2 = R[c1], R3 = R[c2];
      const num = a1x * (a2y * a3z - a2z * a3y) + a1y * (a2z * a3x - a2x * a3z) + a1z * (a2x * a3y - a2y * a3x);
      const den = R1 * R2 * R3 + (a1x * a2x + a1y * a2y + a1z * a2z) * R3 +
        (a2x * a3x + a2y * a3y + a2z * a3z) * R1 + (a3x * a1x + a3y * a1y + a3z * a1z) * R2;
      const omega = 2 * Math.atan2(num, den);
      const n0 = normal[3 * f], n1 = normal[3 * f + 1], n2 = normal[3 * f + 2];
      const h = -(a1x * n0 + a1y * n1 + a1z * n2);
      const I0 = I[faceEdges[3 * f]], I1 = I[faceEdges[3 * f + 1]], I2 = I[faceEdges[3 * f + 2]];
      const m = 9 * f;
      const d0 = edgeNormal[m] * a1x + edgeNormal[m + 1] * a1y + edgeNormal[m + 2] * a1z;
      const d1 = edgeNormal[m + 3] * a2x + edgeNormal[m + 4] * a2y + edgeNormal[m + 5] * a2z;
      const d2 = edgeNormal[m + 6] * a3x + edgeNormal[m + 7] * a3y + edgeNormal[m + 8] * a3z;
      const S = d0 * I0 + d1 * I1 + d2 * I2 + h * omega;
      out[row + nv + f] = -S / FOUR_PI;
      const g = baryGradient, ce = cornerEdge;
      const phi0 = 1 - (g[m] * a1x + g[m + 1] * a1y + g[m + 2] * a1z);
      const phi1 = 1 - (g[m + 3] * a2x + g[m + 4] * a2y + g[m + 5] * a2z);
      const phi2 = 1 - (g[m + 6] * a3x + g[m + 7] * a3y + g[m + 8] * a3z);
      const cI0 = ce[m] * I0 + ce[m + 1] * I1 + ce[m + 2] * I2;
      const cI1 = ce[m + 3] * I0 + ce[m + 4] * I1 + ce[m + 5] * I2;
      const cI2 = ce[m + 6] * I0 + ce[m + 7] * I1 + ce[m + 8] * I2;
      out[row + c0] += phi0 * omega + h * cI0;
      out[row + c1] += phi1 * omega + h * cI1;
      out[row + c2] += phi2 * omega + h * cI2;
    }
    for (let k = 0; k < nv; k++) out[row + k] /= FOUR_PI;
    // a sum over the row is finite when every value is (a non-finite value times anything, plus
    // anything, is not); where it is not, the values are looked at one by one
    let sum = 0;
    if (W) {
      let px = 0, py = 0, pz = 0;
      for (let j = 0; j < a; j++) {
        const v = out[row + j];
        px += v * W[3 * j];
        py += v * W[3 * j + 1];
        pz += v * W[3 * j + 2];
      }
      const o = 3 * (p - start);
      pos[o] = px;
      pos[o + 1] = py;
      pos[o + 2] = pz;
      sum = px;
    } else {
      for (let k = 0; k < a; k++) sum += out[row + k];
    }
    if (!Number.isFinite(sum)) {
      for (let k = 0; k < a; k++) if (!Number.isFinite(out[row + k])) finite = false;
    }
  }
  return finite;
}
