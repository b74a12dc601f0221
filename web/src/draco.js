/**
 * Draco bitstreams (REFS methods 1, 2, 4, 5 and CAGE vertex width 0): the header checks of spec
 * section 4, then decoding with the Draco library's decoder module (`draco3d`), which the caller
 * supplies (see {@link loadDracoDecoder}).
 * @module draco
 */
import { CorruptDataError } from './errors.js';

export const POINT_CLOUD = 0;
export const TRIANGULAR_MESH = 1;
export const SEQUENTIAL = 0;
export const EDGEBREAKER = 1;
const KNOWN_VERSIONS = new Set(['2.0', '2.1', '2.2', '2.3']);
const MAX_FACES_PER_BYTE = 1024;

/**
 * @param {Uint8Array} data
 * @param {number} pos
 * @param {string} what
 * @returns {[number, number]} value and the position after it
 */
function varint(data, pos, what) {
  let value = 0;
  let shift = 0;
  for (;;) {
    if (pos >= data.length || shift > 35) throw new CorruptDataError(`${what}: Draco header is truncated or holds an invalid count`);
    const byte = data[pos++];
    value += (byte & 0x7f) * 2 ** shift;
    shift += 7;
    if (!(byte & 0x80)) return [value, pos];
  }
}

/**
 * Check a Draco bitstream's header against what the file declares.
 * @param {Uint8Array} data
 * @param {number} geometry POINT_CLOUD or TRIANGULAR_MESH
 * @param {number[]} methods accepted encoding methods
 * @param {number} nPoints the point count the file declares
 * @param {string} what
 */
export function checkHeader(data, geometry, methods, nPoints, what) {
  const sig = [0x44, 0x52, 0x41, 0x43, 0x4f];
  if (data.length < 11 || sig.some((b, i) => data[i] !== b)) throw new CorruptDataError(`${what}: not a Draco bitstream (bad signature)`);
  const major = data[5];
  const minor = data[6];
  if (!KNOWN_VERSIONS.has(`${major}.${minor}`)) throw new CorruptDataError(`${what}: unsupported Draco bitstream version ${major}.${minor}`);
  const gotGeometry = data[7];
  const method = data[8];
  if (gotGeometry !== geometry || !methods.includes(method)) {
    throw new CorruptDataError(`${what}: Draco geometry type ${gotGeometry} / method ${method} does not match the file`);
  }
  const flags = data[9] | (data[10] << 8);
  if (flags) throw new CorruptDataError(`${what}: unexpected Draco header flags (metadata is not used)`);
  const dv = new DataView(data.buffer, data.byteOffset, data.byteLength);
  let points = null;
  let pos = 11;
  if (method === SEQUENTIAL && geometry === POINT_CLOUD) {
    if (data.length < pos + 4) throw new CorruptDataError(`${what}: Draco header is truncated`);
    points = dv.getInt32(pos, true);
  } else if (method === SEQUENTIAL) {
    let faces;
    if (major > 2 || minor >= 2) {
      [faces, pos] = varint(data, pos, what);
      [points, pos] = varint(data, pos, what);
    } else {
      if (data.length < pos + 8) throw new CorruptDataError(`${what}: Draco header is truncated`);
      faces = dv.getUint32(pos, true);
      points = dv.getUint32(pos + 4, true);
    }
    if (faces < 1 || faces > MAX_FACES_PER_BYTE * data.length + 8 * nPoints) {
      throw new CorruptDataError(`${what}: Draco mesh declares ${faces} faces in ${data.length} bytes`);
    }
  }
  if (points !== null && points !== nPoints) {
    throw new CorruptDataError(`${what}: Draco data declares ${points} points, the file declares ${nPoints}`);
  }
}

/**
 * Decode a checked Draco bitstream to float64 points and (for meshes) triangle faces.
 * @param {any} M a Draco decoder module (`draco3d.createDecoderModule()` or three.js's wasm wrapper)
 * @param {Uint8Array} data
 * @param {boolean} wantFaces
 * @param {string} what
 * @returns {{points: Float64Array, nPoints: number, faces: Int32Array|null, nFaces: number}}
 */
export function decodeDraco(M, data, wantFaces, what) {
  if (!M) throw new CorruptDataError(`${what}: this file needs a Draco decoder module, none was given`);
  const decoder = new M.Decoder();
  const buffer = new M.DecoderBuffer();
  let geom = null;
  try {
    buffer.Init(new Int8Array(data.buffer, data.byteOffset, data.byteLength), data.byteLength);
    const type = decoder.GetEncodedGeometryType(buffer);
    let status;
    if (type === M.TRIANGULAR_MESH) {
      geom = new M.Mesh();
      status = decoder.DecodeBufferToMesh(buffer, geom);
    } else if (type === M.POINT_CLOUD) {
      geom = new M.PointCloud();
      status = decoder.DecodeBufferToPointCloud(buffer, geom);
    } else {
      throw new CorruptDataError(`${what}: invalid Draco data (unknown geometry)`);
    }
    if (!status.ok() || geom.ptr === 0) throw new CorruptDataError(`${what}: invalid Draco data (${status.error_msg()})`);
    const nPoints = geom.num_points();
    const attrId = decoder.GetAttributeId(geom, M.POSITION);
    if (attrId < 0) throw new CorruptDataError(`${what}: Draco data holds no positions`);
    const attr = decoder.GetAttribute(geom, attrId);
    if (attr.num_components() !== 3) throw new CorruptDataError(`${what}: Draco data does not hold 3D points`);
    const bytes = nPoints * 3 * 4;
    const ptr = M._malloc(bytes);
    let points;
    try {
      decoder.GetAttributeDataArrayForAllPoints(geom, attr, M.DT_FLOAT32, bytes, ptr);
      points = Float64Array.from(new Float32Array(M.HEAPF32.buffer, ptr, nPoints * 3));
    } finally {
      M._free(ptr);
    }
    let faces = null;
    let nFaces = 0;
    if (wantFaces && type === M.TRIANGULAR_MESH) {
      nFaces = geom.num_faces();
      const fbytes = nFaces * 3 * 4;
      const fptr = M._malloc(fbytes);
      try {
        decoder.GetTrianglesUInt32Array(geom, fbytes, fptr);
        faces = Int32Array.from(new Uint32Array(M.HEAPU32.buffer, fptr, nFaces * 3));
      } finally {
        M._free(fptr);
      }
    }
    return { points, nPoints, faces, nFaces };
  } catch (exc) {
    if (exc instanceof CorruptDataError) throw exc;
    throw new CorruptDataError(`${what}: invalid Draco data (${exc && exc.message})`);
  } finally {
    if (geom) M.destroy(geom);
    M.destroy(buffer);
    M.destroy(decoder);
  }
}
