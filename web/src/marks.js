/**
 * Timing marks: `performance.measure('vhma:NAME', ...)` spans of the decoding stages, seen in a
 * browser's performance timeline and traces (blink.user_timing) and in Node's perf_hooks.
 * @module marks
 */
const perf = globalThis.performance;

/** @returns {number} milliseconds (performance.now) */
export const now = () => (perf ? perf.now() : Date.now());

/**
 * Record the span from `start` (a {@link now} value) to now as `vhma:NAME`.
 * @param {string} name
 * @param {number} start
 */
export function measure(name, start) {
  if (!perf || typeof perf.measure !== 'function') return;
  try {
    perf.measure(`vhma:${name}`, { start, end: perf.now() });
  } catch { /* an environment without measure options */ }
}
