/**
 * Bounds-checked little-endian reader over one chunk payload.
 * @module reader
 */
import { CorruptDataError } from './errors.js';

export class Reader {
  /**
   * @param {Uint8Array} bytes the payload
   * @param {string} name what it is, for error messages
   */
  constructor(bytes, name) {
    this.bytes = bytes;
    this.view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    this.name = name;
    this.pos = 0;
  }

  /** @returns {number} bytes left */
  get remaining() {
    return this.bytes.length - this.pos;
  }

  /**
   * The next `size` bytes (a view, not a copy).
   * @param {number} size
   * @returns {Uint8Array}
   */
  take(size) {
    if (!(size >= 0) || size > this.remaining) {
      throw new CorruptDataError(`${this.name}: field of ${size} bytes at offset ${this.pos} overruns the payload ` +
        `(${this.remaining} bytes left)`);
    }
    const out = this.bytes.subarray(this.pos, this.pos + size);
    this.pos += size;
    return out;
  }

  /** @param {number} size */
  _need(size) {
    if (size > this.remaining) this.take(size);
  }

  /** @returns {number} */
  u8() { this._need(1); return this.view.getUint8(this.pos++); }
  /** @returns {number} */
  i8() { this._need(1); return this.view.getInt8(this.pos++); }
  /** @returns {number} */
  u16() { this._need(2); const v = this.view.getUint16(this.pos, true); this.pos += 2; return v; }
  /** @returns {number} */
  u32() { this._need(4); const v = this.view.getUint32(this.pos, true); this.pos += 4; return v; }
  /** @returns {number} */
  i32() { this._need(4); const v = this.view.getInt32(this.pos, true); this.pos += 4; return v; }
  /** @returns {number} a u64 (exact below 2^53; larger values are refused) */
  u64() {
    this._need(8);
    const lo = this.view.getUint32(this.pos, true);
    const hi = this.view.getUint32(this.pos + 4, true);
    this.pos += 8;
    if (hi >= 1 << 21) throw new CorruptDataError(`${this.name}: 64-bit field beyond 2^53`);
    return hi * 4294967296 + lo;
  }
  /** @returns {number} */
  f64() { this._need(8); const v = this.view.getFloat64(this.pos, true); this.pos += 8; return v; }

  /** @returns {Uint8Array} a u32 length, then that many bytes */
  blob() {
    return this.take(this.u32());
  }

  /** Refuse bytes left over. */
  done() {
    if (this.remaining) throw new CorruptDataError(`chunk ${this.name} has ${this.remaining} unexpected trailing bytes`);
  }

  /** @returns {Uint8Array} the rest of the payload (a view) */
  rest() {
    return this.bytes.subarray(this.pos);
  }
}
