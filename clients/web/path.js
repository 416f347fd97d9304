// A drawn ground path turned into a trajectory: one xz point per frame (docs/protocol.md,
// POST /sessions/{id}/trajectory).

/**
 * Points every `step` units along the polyline `points` ([[x, z], ...]), from its first point,
 * ending on its last. At `speed` units per second and `fps` frames per second, step = speed / fps.
 */
export function resample(points, step) {
  if (points.length === 0 || !(step > 0)) return [];
  const out = [points[0].slice()];
  let carry = 0; // distance from the last sample to the start of the current segment
  for (let i = 1; i < points.length; i++) {
    const [ax, az] = points[i - 1];
    const [bx, bz] = points[i];
    const length = Math.hypot(bx - ax, bz - az);
    if (length === 0) continue;
    let d = step - carry; // where the next sample lies on this segment
    for (; d <= length; d += step) out.push([ax + ((bx - ax) * d) / length, az + ((bz - az) * d) / length]);
    carry = length - (d - step);
  }
  const last = points[points.length - 1];
  const end = out[out.length - 1];
  if (Math.hypot(last[0] - end[0], last[1] - end[1]) > step * 1e-3) out.push(last.slice());
  return out;
}
