/**
 * Node.js helpers: the Draco decoder module from npm `draco3d`, and opening a file by path.
 * @module node
 */
import { readFile } from 'node:fs/promises';
import { openVhma } from './decoder.js';

let dracoModule = null;

/**
 * The Draco decoder module (loaded once).
 * @returns {Promise<any>}
 */
export async function loadDracoDecoder() {
  if (!dracoModule) {
    const mod = await import('draco3d');
    const draco3d = mod.default ?? mod;
    dracoModule = await draco3d.createDecoderModule({});
  }
  return dracoModule;
}

/**
 * Open a .vhma file by path.
 * @param {string} path
 * @param {import('./decoder.js').OpenOptions} [options]
 */
export async function openFile(path, options = {}) {
  const bytes = new Uint8Array(await readFile(path));
  return openVhma(bytes, { draco: await loadDracoDecoder(), ...options });
}
