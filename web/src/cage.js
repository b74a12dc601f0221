/**
 * The cage checks of spec section 6: a closed, 2-manifold, consistently and outward oriented
 * triangle mesh without degenerate faces or unreferenced vertices.
 * @module cage
 */
import { CorruptDataError } from './errors.js';

const AREA_TOLERANCE = 1e-12;

/**
 * Refuse a cage that the harmonic basis cannot use, or whose stored orientation is inward.
 * @param {Float64Array} V vertices (nv x 3)
 * @param {Int32Array} F faces (nf x 3)
 */
export function checkCage(V, F) {
  const nv = V.length / 3;
  const nf = F.length / 3;
  const fail = (msg) => { throw new CorruptDataError(`CAGE: ${msg}`); };
  for (let i = 0; i < V.length; i++) if (!Number.isFinite(V[i])) fail(`cage vertex ${Math.floor(i / 3)} has a non-finite coordinate`);
  const used = new Uint8Array(nv);
  for (let f = 0; f < nf; f++) {
    const a = F[3 * f], b = F[3 * f + 1], c = F[3 * f + 2];
    if (a < 0 || b < 0 || c < 0 || a >= nv || b >= nv || c >= nv) fail(`cage face ${f} indexes a vertex outside 0..${nv - 1}`);
    if (a === b || b === c || a === c) fail(`cage face ${f} repeats a vertex`);
    used[a] = used[b] = used[c] = 1;
  }
  for (let v = 0; v < nv; v++) if (!used[v]) fail(`cage vertex ${v} is not used by any face`);
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let v = 0; v < nv; v++) {
    for (let d = 0; d < 3; d++) {
      lo[d] = Math.min(lo[d], V[3 * v + d]);
      hi[d] = Math.max(hi[d], V[3 * v + d]);
    }
  }
  const diag = Math.sqrt((hi[0] - lo[0]) ** 2 + (hi[1] - lo[1]) ** 2 + (hi[2] - lo[2]) ** 2);
  if (diag === 0) fail('cage vertices all coincide');
  let volume = 0;
  for (let f = 0; f < nf; f++) {
    const p0 = 3 * F[3 * f], p1 = 3 * F[3 * f + 1], p2 = 3 * F[3 * f + 2];
    const ux = V[p1] - V[p0], uy = V[p1 + 1] - V[p0 + 1], uz = V[p1 + 2] - V[p0 + 2];
    const wx = V[p2] - V[p0], wy = V[p2 + 1] - V[p0 + 1], wz = V[p2 + 2] - V[p0 + 2];
    const cx = uy * wz - uz * wy, cy = uz * wx - ux * wz, cz = ux * wy - uy * wx;
    if (Math.sqrt(cx * cx + cy * cy + cz * cz) <= 2 * AREA_TOLERANCE * diag * diag) fail(`degenerate (zero-area) face ${f}`);
    // p0 . (p1 x p2)
    const qx = V[p1 + 1] * V[p2 + 2] - V[p1 + 2] * V[p2 + 1];
    const qy = V[p1 + 2] * V[p2] - V[p1] * V[p2 + 2];
    const qz = V[p1] * V[p2 + 1] - V[p1 + 1] * V[p2];
    volume += V[p0] * qx + V[p0 + 1] * qy + V[p0 + 2] * qz;
  }
  volume /= 6;
  // every directed half-edge once, and its reverse present: closed, 2-manifold at edges, consistent
  /** @type {Map<number, number>} half-edge key -> corner */
  const half = new Map();
  for (let c = 0; c < 3 * nf; c++) {
    const f = Math.floor(c / 3), k = c % 3;
    const head = F[c], tail = F[3 * f + ((k + 1) % 3)];
    const key = head * nv + tail;
    if (half.has(key)) fail(`cage is not consistently oriented or not 2-manifold at edge (${head}, ${tail})`);
    half.set(key, c);
  }
  for (const key of half.keys()) {
    const head = Math.floor(key / nv), tail = key % nv;
    if (!half.has(tail * nv + head)) fail(`cage is not closed: edge (${Math.min(head, tail)}, ${Math.max(head, tail)}) belongs to one face only`);
  }
  // each vertex's corners form a single fan
  const parent = new Int32Array(3 * nf);
  for (let c = 0; c < parent.length; c++) parent[c] = c;
  const find = (x) => {
    while (parent[x] !== x) { parent[x] = parent[parent[x]]; x = parent[x]; }
    return x;
  };
  for (let c = 0; c < 3 * nf; c++) {
    const f = Math.floor(c / 3), k = c % 3;
    const head = F[c], prev = F[3 * f + ((k + 2) % 3)];
    const other = half.get(head * nv + prev);
    const ra = find(c), rb = find(other);
    if (ra !== rb) parent[ra] = rb;
  }
  const fan = new Int32Array(nv).fill(-1);
  for (let c = 0; c < 3 * nf; c++) {
    const root = find(c), v = F[c];
    if (fan[v] === -1) fan[v] = root;
    else if (fan[v] !== root) fail(`cage is not 2-manifold at vertex ${v}: separate face fans meet there`);
  }
  if (Math.abs(volume) <= 1e-12 * diag ** 3) fail('cage encloses zero volume');
  if (volume < 0) fail('stored faces are not outward-oriented');
}
