// The range decoder written with BigInt, straight from the 64-bit arithmetic: the reference the
// float64 decoder in src/rangecoder.js is tested against.
import { CorruptDataError } from '../src/errors.js';

const MAX64 = (1n << 64n) - 1n;
const TOTAL_BIG = 1n << 24n;
const WORD_THRESHOLD = 1n << 32n;

export class BigIntRangeDecoder {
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

  decode(cdf) {
    const scale = this.range >> 24n;
    const quantile = this.diff / scale;
    if (quantile >= TOTAL_BIG) throw new CorruptDataError(`${this.what}: invalid range-coded data`);
    const q = Number(quantile);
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

  maybeExhausted() {
    return this.pos === this.words.length && (this.range === MAX64 || this.diff < (1n << 33n) - 1n);
  }
}
