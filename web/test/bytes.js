// Building and taking apart .vhma files in tests: chunks, containers with fresh CRCs and GIDX,
// zstd frames of raw blocks and integer blocks of layout 0.
import { crc32 } from '../src/crc32.js';

/**
 * The chunks of a well-formed file, IEND included.
 * @param {Uint8Array} bytes
 * @returns {{type: string, payload: Uint8Array}[]}
 */
export function chunksOf(bytes) {
  const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const out = [];
  for (let pos = 16; pos < bytes.length;) {
    const len = dv.getUint32(pos + 4, true);
    out.push({ type: String.fromCharCode(...bytes.subarray(pos, pos + 4)), payload: bytes.slice(pos + 8, pos + 8 + len) });
    pos += 12 + len;
  }
  return out;
}

/** @param {Uint8Array[]} parts */
export function concat(parts) {
  const out = new Uint8Array(parts.reduce((s, p) => s + p.length, 0));
  let o = 0;
  for (const p of parts) { out.set(p, o); o += p.length; }
  return out;
}

/**
 * A container from the 16-byte header of `head` and `chunks`, every CRC recomputed; with
 * `fixGidx`, GIDX's offsets and lengths are rewritten to point at the FGRP chunks as they are.
 * @param {Uint8Array} head
 * @param {{type: string, payload: Uint8Array}[]} chunks
 * @param {boolean} [fixGidx=true]
 */
export function build(head, chunks, fixGidx = true) {
  if (fixGidx && chunks.some((c) => c.type === 'GIDX')) {
    chunks = chunks.map((c) => ({ ...c }));
    const gi = chunks.findIndex((c) => c.type === 'GIDX');
    const gidx = chunks[gi].payload.slice();
    const dv = new DataView(gidx.buffer);
    let pos = 16;
    let g = 0;
    for (const c of chunks) {
      if (c.type === 'FGRP' && 20 * g + 20 <= gidx.length) {
        dv.setBigUint64(20 * g + 8, BigInt(pos), true);
        dv.setUint32(20 * g + 16, c.payload.length, true);
        g++;
      }
      pos += 12 + c.payload.length;
    }
    chunks[gi].payload = gidx;
  }
  const parts = [head.slice(0, 16)];
  for (const { type, payload } of chunks) {
    const t = Uint8Array.from(type, (ch) => ch.charCodeAt(0));
    const b = new Uint8Array(12 + payload.length);
    const dv = new DataView(b.buffer);
    b.set(t, 0);
    dv.setUint32(4, payload.length, true);
    b.set(payload, 8);
    dv.setUint32(8 + payload.length, crc32(payload, crc32(t)), true);
    parts.push(b);
  }
  return concat(parts);
}

/**
 * One zstd frame (RFC 8878) of a single raw block holding `content` (below 128 KiB), its content
 * size declared in a single-segment header; `checksum` sets the content-checksum flag and appends
 * four bytes (zeros: the decoder does not verify them).
 * @param {Uint8Array} content
 * @param {boolean} [checksum=false]
 */
export function rawFrame(content, checksum = false) {
  const n = content.length;
  if (n >= 1 << 17) throw new RangeError('one raw block holds less than 128 KiB');
  const fcs = n < 256 ? [n] : n < 65536 + 256 ? [(n - 256) & 0xff, (n - 256) >> 8] : [n & 0xff, (n >> 8) & 0xff, n >> 16, 0];
  const fcsFlag = n < 256 ? 0 : n < 65536 + 256 ? 1 : 2;
  const fhd = (fcsFlag << 6) | 0x20 | (checksum ? 4 : 0);
  const block = (n << 3) | 1; // last block, raw
  return concat([Uint8Array.of(0x28, 0xb5, 0x2f, 0xfd, fhd, ...fcs, block & 0xff, (block >> 8) & 0xff, block >> 16), content,
    new Uint8Array(checksum ? 4 : 0)]);
}

/**
 * An integer block of layout 0 and `width` bytes per zigzag code, in one raw zstd frame.
 * @param {ArrayLike<number>} values exact integers
 * @param {number} [width=8]
 */
export function intBlock(values, width = 8) {
  const raw = new Uint8Array(width * values.length);
  const dv = new DataView(raw.buffer);
  for (let i = 0; i < values.length; i++) {
    const z = BigInt(values[i]) >= 0n ? 2n * BigInt(values[i]) : -2n * BigInt(values[i]) - 1n;
    if (width === 8) dv.setBigUint64(8 * i, z, true);
    else for (let b = 0; b < width; b++) raw[width * i + b] = Number((z >> BigInt(8 * b)) & 0xffn);
  }
  const frame = rawFrame(raw);
  const head = new Uint8Array(10);
  const hv = new DataView(head.buffer);
  head[0] = width;
  hv.setUint32(2, values.length, true);
  hv.setUint32(6, frame.length, true);
  return concat([head, frame]);
}
