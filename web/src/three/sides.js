/**
 * Which faces of a mesh a material needs to draw (front, back or both).
 * @module three/sides
 */

/**
 * Which faces a single-sided material can draw: `'front'` for a closed surface whose triangles face
 * outward (positive enclosed volume), `'back'` for one whose triangles all face inward, `'double'`
 * for an open or inconsistently oriented surface (a back face could show through a hole).
 * "Closed": every edge is shared by exactly two triangles that traverse it in opposite directions,
 * save at most `tolerance` of the edges (small holes: eyes, a mouth).
 * @param {ArrayLike<number>} positions (3 per vertex)
 * @param {ArrayLike<number>} faces
 * @param {number} [tolerance]
 * @returns {'front'|'back'|'double'}
 */
export function visibleSide(positions, faces, tolerance = 0) {
  const nTri = Math.floor(faces.length / 3);
  let nVertices = 0;
  for (let k = 0; k < 3 * nTri; k++) nVertices = Math.max(nVertices, faces[k] + 1);
  // the directed edges u -> v out of each vertex (CSR)
  const start = new Uint32Array(nVertices + 1);
  for (let k = 0; k < 3 * nTri; k++) start[faces[k] + 1]++;
  for (let v = 0; v < nVertices; v++) start[v + 1] += start[v];
  const to = new Uint32Array(3 * nTri);
  const fill = start.slice(0, nVertices);
  for (let t = 0; t < nTri; t++) {
    for (let e = 0; e < 3; e++) to[fill[faces[3 * t + e]]++] = faces[3 * t + ((e + 1) % 3)];
  }
  const count = (u, v) => { let n = 0; for (let k = start[u]; k < start[u + 1]; k++) if (to[k] === v) n++; return n; };
  let unmatched = 0;
  for (let u = 0; u < nVertices; u++) {
    for (let k = start[u]; k < start[u + 1]; k++) if (count(u, to[k]) !== 1 || count(to[k], u) !== 1) unmatched++;
  }
  if (unmatched > tolerance * 3 * nTri) return 'double';
  let volume = 0;
  for (let t = 0; t < nTri; t++) {
    const a = 3 * faces[3 * t], b = 3 * faces[3 * t + 1], c = 3 * faces[3 * t + 2];
    const ax = positions[a], ay = positions[a + 1], az = positions[a + 2];
    const bx = positions[b], by = positions[b + 1], bz = positions[b + 2];
    const cx = positions[c], cy = positions[c + 1], cz = positions[c + 2];
    volume += ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx);
  }
  return volume > 0 ? 'front' : volume < 0 ? 'back' : 'double';
}
