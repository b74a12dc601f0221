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

const TWO32 = 4294967296;
const TWO20 = 1048576;

/**
 * `a * b` as two base-2^32 limbs, exactly (a < 2^40, b <= 2^24: the product is below 2^64).
 * @param {number} a
 * @param {number} b
 * @param {Float64Array} out receives [high, low]
 */
function mul(a, b, out) {
  const a1 = Math.floor(a / TWO20);
  const a0 = a - a1 * TWO20;
  const t1 = a1 * b; // < 2^44: value = t1 * 2^20 + t0
  const t0 = a0 * b; // < 2^44
  const t1h = Math.floor(t1 / 4096);
  const t0h = Math.floor(t0 / TWO32);
  let lo = (t1 - t1h * 4096) * TWO20 + (t0 - t0h * TWO32);
  let hi = t1h + t0h;
  if (lo >= TWO32) {
    lo -= TWO32;
    hi += 1;
  }
  out[0] = hi;
  out[1] = lo;
}

/**
 * Decoder of one queue range-coded word stream.
 *
 * The 64-bit state is kept as `range` and `diff = point - lower` (constriction's decoder keeps
 * `lower` and `point`, and uses them only through that difference), each as two exact base-2^32
 * limbs in float64: decoding only subtracts from `diff` what fits, and shifts both left by a word
 * when `range` is below 2^32, where `diff` is too, so nothing wraps.
 */
export class RangeDecoder {
  /**
   * @param {Uint32Array} words the compressed words, in order
   * @param {string} what for error messages
   */
  constructor(words, what) {
    this.words = words;
    this.what = what;
    this.pos = 0;
    // range = 2^64 - 1
    this.rh = TWO32 - 1;
    this.rl = TWO32 - 1;
    this.full = true;
    let dh = 0;
    let dl = 0;
    if (words.length >= 2) {
      dh = words[0];
      dl = words[1];
      this.pos = 2;
    } else if (words.length === 1) {
      dh = words[0];
      this.pos = 1;
    }
    this.dh = dh;
    this.dl = dl;
    this._t = new Float64Array(2);
  }

  /**
   * Decode one symbol under the model with boundaries `cdf` (see {@link quantizedCdf}).
   * @param {Uint32Array} cdf
   * @returns {number}
   */
  decode(cdf) {
    const t = this._t;
    const scale = this.rh * 256 + Math.floor(this.rl / 16777216); // range >> 24, below 2^40
    // quantile = floor(diff / scale): a float64 estimate, then corrected with the exact remainder
    let q = Math.floor((this.dh * TWO32 + this.dl) / scale);
    mul(scale, q, t);
    let rh = this.dh - t[0];
    let rl = this.dl - t[1];
    if (rl < 0) { rl += TWO32; rh -= 1; }
    // rem = diff - q * scale, as rh * 2^32 + rl (rh may be negative)
    while (rh < 0) {
      q -= 1;
      rl += scale % TWO32;
      rh += Math.floor(scale / TWO32);
      if (rl >= TWO32) { rl -= TWO32; rh += 1; }
    }
    while (rh * TWO32 + rl >= scale) {
      // rem >= scale (rh is small here: rem < a few scales, below 2^42)
      q += 1;
      rl -= scale % TWO32;
      rh -= Math.floor(scale / TWO32);
      if (rl < 0) { rl += TWO32; rh -= 1; }
    }
    if (q >= TOTAL) throw new CorruptDataError(`${this.what}: invalid range-coded data`);
    // the symbol s with cdf[s] <= q < cdf[s + 1]
    let lo = 0;
    let hi = cdf.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >>> 1;
      if (cdf[mid] <= q) lo = mid;
      else hi = mid;
    }
    // diff -= scale * cdf[s]  ==  rem + scale * (q - cdf[s])
    mul(scale, q - cdf[lo], t);
    let dl = t[1] + rl;
    let dh = t[0] + rh;
    if (dl >= TWO32) { dl -= TWO32; dh += 1; }
    // range = scale * (cdf[s + 1] - cdf[s])
    mul(scale, cdf[lo + 1] - cdf[lo], t);
    this.full = false;
    if (t[0] === 0) {
      // range below 2^32 (and diff below range): shift both left by one word
      this.rh = t[1];
      this.rl = 0;
      this.dh = dl;
      this.dl = this.pos < this.words.length ? this.words[this.pos++] : 0;
    } else {
      this.rh = t[0];
      this.rl = t[1];
      this.dh = dh;
      this.dl = dl;
    }
    return lo;
  }

  /**
   * Whether the stream ends where the last decoded symbol ends: every word read, and the point
   * within the final interval's sealing tolerance (`diff < 2^33 - 1`).
   * @returns {boolean}
   */
  maybeExhausted() {
    return this.pos === this.words.length && (this.full || this.dh === 0 || (this.dh === 1 && this.dl < TWO32 - 1));
  }
}
