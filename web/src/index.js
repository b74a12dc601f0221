/**
 * vhma-web: a decoder for .vhma harmonic-cage animation files (format 1.0 to 1.6).
 * @module vhma-web
 */
export { openVhma, openPartial, VhmaFile, LEVELS, DEFAULT_LEVEL } from './decoder.js';
export { VhmaError, CorruptDataError, TruncatedError, UnsupportedVersionError, InvalidInputError } from './errors.js';
export { FORMAT_MAJOR, FORMAT_MINOR } from './container.js';
export { basisValues, cageGeometry } from './basis.js';
export { useZstdDecoder } from './zstd.js';
