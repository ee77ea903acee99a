/**
 * The min / median / max across UAVs at one instant (the charts' envelope above 16 UAVs).
 * NaN values (a UAV without a value) are left out; no value at all gives NaN for all three.
 * The median of an even count is the mean of the two middle values.
 */
export function envelopeInto(values: ArrayLike<number>, count: number, scratch: Float64Array): [number, number, number] {
  let m = 0;
  for (let i = 0; i < count; i++) {
    const v = values[i];
    if (Number.isFinite(v)) scratch[m++] = v;
  }
  if (m === 0) return [NaN, NaN, NaN];
  const s = scratch.subarray(0, m);
  s.sort();
  const med = m % 2 === 1 ? s[(m - 1) >> 1] : (s[m / 2 - 1] + s[m / 2]) / 2;
  return [s[0], med, s[m - 1]];
}

export function envelope(values: ArrayLike<number>): [number, number, number] {
  return envelopeInto(values, values.length, new Float64Array(values.length));
}
