/**
 * The range decoder of format 1.2's context blocks (spec section 2.3): a queue range coder with a
 * 64-bit state and 32-bit words, and categorical models quantized to 24-bit fixed point with every
 * symbol at least one unit wide. Both are defined by what the `constriction` library (0.5) does for
 * `stream.queue.RangeDecoder` and `stream.model.Categorical(perfect=False)`; this is an independent
 * implementation of that arithmetic.
 * @module rangecoder
 */
import { CorruptDataError } from './errors.js';

export const PRECISION = 24;
const TOTAL = 1 << PRECISION;
const MASK64 = (1n << 64n) - 1n;
const MAX64 = MASK64;
const WORD_THRESHOLD = 1n << 32n;
const P = BigInt(PRECISION);
const TOTAL_BIG = BigInt(TOTAL);

/**
 * Cumulative boundaries `C[0..S]` of the quantized model of non-negative weights: `C[k] =
 * floor(sum(w[0..k-1]) * scale) + k` with `scale = (2^24 - S) / sum(w)`, every sum accumulated left
 * to right in float64, and `C[S] = 2^24`.
 * @param {ArrayLike<number>} weights float64 weights, at least two, not all zero
 * @returns {Uint32Array}
 */
export function quantizedCdf(weights) {
  const S = weights.length;
  if (S < 2 || S >= TOTAL - 1) throw new RangeError('a categorical model needs 2 .. 2^24 - 2 symbols');
  let norm = 0;
  for (let k = 0; k < S; k++) norm += weights[k];
  if (!(norm > 0) || !Number.isFinite(norm) || norm < 2.2250738585072014e-308) {
    throw new RangeError('categorical weights are not normalizable');
  }
  const scale = (TOTAL - S) / norm;
  const cdf = new Uint32Array(S + 1);
  let cum = 0;
  for (let k = 0; k < S; k++) {
    cdf[k] = Math.floor(cum * scale) + k;
    cum += weights[k];
  }
  cdf[S] = TOTAL;
  return cdf;
}

/** Decoder of one queue range-coded word stream. */
export class RangeDecoder {
  /**
   * The state is kept as `range` and `diff = point - lower` (mod 2^64; constriction's decoder
   * keeps `lower` and `point`, whose every use is through that difference): decoding only ever
   * subtracts from `diff` what fits, and shifts it left when `range` is below 2^32, where `diff`
   * is too, so `diff` never wraps.
   * @param {Uint32Array} words the compressed words, in order
   * @param {string} what for error messages
   */
  constructor(words, what) {
    this.words = words;
    this.what = what;
    this.pos = 0;
    this.range = MAX64;
    let point = 0n;
    let read = 0;
    while (read < 2 && this.pos < words.length) {
      point = (point << 32n) | BigInt(words[this.pos++]);
      read++;
    }
    if (read === 1) point <<= 32n;
    this.diff = point;
  }

  /**
   * Decode one symbol under the model with boundaries `cdf` (see {@link quantizedCdf}).
   * @param {Uint32Array} cdf
   * @returns {number}
   */
  decode(cdf) {
    const scale = this.range >> P;
    const quantile = this.diff / scale;
    if (quantile >= TOTAL_BIG) throw new CorruptDataError(`${this.what}: invalid range-coded data`);
    const q = Number(quantile);
    // the symbol s with cdf[s] <= q < cdf[s + 1]
    let lo = 0;
    let hi = cdf.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >>> 1;
      if (cdf[mid] <= q) lo = mid;
      else hi = mid;
    }
    this.diff -= scale * BigInt(cdf[lo]);
    this.range = scale * BigInt(cdf[lo + 1] - cdf[lo]);
    if (this.range < WORD_THRESHOLD) {
      this.range <<= 32n;
      this.diff <<= 32n;
      if (this.pos < this.words.length) this.diff |= BigInt(this.words[this.pos++]);
    }
    return lo;
  }

  /**
   * Whether the stream ends where the last decoded symbol ends: every word read, and the point
   * within the final interval's sealing tolerance.
   * @returns {boolean}
   */
  maybeExhausted() {
    return this.pos === this.words.length && (this.range === MAX64 || this.diff < (1n << 33n) - 1n);
  }
}
