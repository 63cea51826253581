/* Roll-pitch-yaw readouts without flips. One orientation has two RPY triples (intrinsic X-Y-Z:
 * (r, p, y) and (r + pi, pi - p, y + pi)), and each angle is only defined up to 2 pi; the
 * station's pick of one flips the roll and yaw columns (90 -> -90, 0 -> 180) while the tool does
 * not turn. The page shows, of the equivalent triples, the one nearest the one it showed last,
 * each angle continued from its previous value (unwrapped). */

const TAU = 2 * Math.PI;

/** `a` moved by whole turns to lie within pi of `near`. */
const unwrap = (a, near) => a - TAU * Math.round((a - near) / TAU);

/** The triple equivalent to `rpy` nearest `previous` (null: `rpy` itself). */
export function steadyRpy(rpy, previous) {
  if (!previous) return rpy.slice();
  const [r, p, y] = rpy;
  let best = null;
  let bestDist = Infinity;
  for (const cand of [[r, p, y], [r + Math.PI, Math.PI - p, y + Math.PI]]) {
    const near = cand.map((a, i) => unwrap(a, previous[i]));
    const dist = near.reduce((sum, a, i) => sum + (a - previous[i]) ** 2, 0);
    if (dist < bestDist) [best, bestDist] = [near, dist];
  }
  return best;
}
