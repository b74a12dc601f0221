/**
 * Error types of the vhma decoder. Every refusal of a file is a {@link CorruptDataError} (or its
 * subclass {@link TruncatedError}); a newer major version is an {@link UnsupportedVersionError}.
 * @module errors
 */

/** Base class of every error this package throws on purpose. */
export class VhmaError extends Error {
  /** @param {string} message */
  constructor(message) {
    super(message);
    this.name = this.constructor.name;
  }
}

/** The file is not a valid .vhma file (the reference decoder's CorruptDataError). */
export class CorruptDataError extends VhmaError {}

/** The file ends early (a kind of corrupt file). */
export class TruncatedError extends CorruptDataError {}

/** The file's format version is newer than this decoder's or not a released one. */
export class UnsupportedVersionError extends CorruptDataError {}

/** A valid file used wrongly: a frame index out of range, a missing external reference. */
export class InvalidInputError extends VhmaError {}
