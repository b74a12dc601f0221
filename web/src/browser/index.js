/**
 * The decoder for browsers: everything of the package's main entry, the Draco module loader and
 * the Web Worker pool of the basis.
 * @module browser
 */
export * from '../index.js';
export { loadDracoDecoderFrom } from './draco.js';
export { webBasisPool } from './pool.js';
export { loadZstdDecoder } from './zstd.js';
