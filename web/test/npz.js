// A small reader of NumPy .npz archives (a zip of .npy files) for the tests.
import { unzipSync } from 'fflate';

/**
 * @param {Uint8Array} bytes one .npy file
 * @returns {{shape: number[], data: Float64Array|Int32Array|Float32Array|BigInt64Array}}
 */
export function parseNpy(bytes) {
  const magic = [0x93, 0x4e, 0x55, 0x4d, 0x50, 0x59];
  if (!magic.every((b, i) => bytes[i] === b)) throw new Error('not a .npy file');
  const major = bytes[6];
  const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const headerLen = major === 1 ? dv.getUint16(8, true) : dv.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder().decode(bytes.subarray(start, start + headerLen));
  const descr = /'descr':\s*'([^']+)'/.exec(header)[1];
  if (/'fortran_order':\s*True/.test(header)) throw new Error('Fortran-ordered arrays are not supported');
  const shape = /'shape':\s*\(([^)]*)\)/.exec(header)[1].split(',').map((s) => s.trim()).filter(Boolean).map(Number);
  const body = bytes.slice(start + headerLen);
  const types = { '<f8': Float64Array, '<f4': Float32Array, '<i4': Int32Array, '<i8': BigInt64Array };
  const T = types[descr];
  if (!T) throw new Error(`unsupported dtype ${descr}`);
  return { shape, data: new T(body.buffer, body.byteOffset, body.byteLength / T.BYTES_PER_ELEMENT) };
}

/**
 * @param {Uint8Array} bytes a .npz archive
 * @returns {Record<string, {shape: number[], data: any}>}
 */
export function parseNpz(bytes) {
  const files = unzipSync(bytes);
  const out = {};
  for (const [name, data] of Object.entries(files)) out[name.replace(/\.npy$/, '')] = parseNpy(data);
  return out;
}
