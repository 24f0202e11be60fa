// The server sends null for non-finite numbers, and keys may be missing: both read as NaN here
// (plain Number(null) would be 0).
export const num = (v) => (v == null ? NaN : Number(v));

// num(v), or the fallback when v is missing or not finite.
export const numOr = (v, fallback) => {
  const n = num(v);
  return Number.isFinite(n) ? n : fallback;
};
