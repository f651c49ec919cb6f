// Where a pattern's sites land on the model: the engine's placement
// (fracture/sites.py: place — rotate by a unit quaternion x, y, z, w, scale, translate) and its
// inverse for "save as pattern". Plain arrays, no three.js: the page previews with it before it
// submits, and tests/web/test_page_modules.py holds it to the engine's own function.

/** The unit quaternion [x, y, z, w] of turns about x, then y, then z (degrees, each about the
 * rotated frame's axis: three.js's Euler order 'XYZ'). */
export function quaternionFromDegrees([ax, ay, az]) {
  const h = Math.PI / 360; // half a degree, in radians: each half-angle
  const [sx, cx] = [Math.sin(ax * h), Math.cos(ax * h)];
  const [sy, cy] = [Math.sin(ay * h), Math.cos(ay * h)];
  const [sz, cz] = [Math.sin(az * h), Math.cos(az * h)];
  return [
    sx * cy * cz + cx * sy * sz,
    cx * sy * cz - sx * cy * sz,
    cx * cy * sz + sx * sy * cz,
    cx * cy * cz - sx * sy * sz,
  ];
}

/** The rotation matrix (rows) of a quaternion, normalised first as the engine does. */
export function rotationMatrix(q) {
  const n = Math.hypot(...q) || 1;
  const [x, y, z, w] = q.map((v) => v / n);
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
  ];
}

const apply = (r, v) => r.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);

/** Pattern frame → world: `point + R(rotation) · (p · scale)` for each p (fracture.sites.place). */
export function place(points, point, scale, rotation) {
  const r = rotationMatrix(rotation);
  return points.map((p) => {
    const v = apply(r, [p[0] * scale, p[1] * scale, p[2] * scale]);
    return [point[0] + v[0], point[1] + v[1], point[2] + v[2]];
  });
}

/**
 * World sites → a saved pattern's unit frame: centred on `origin` (default: their centroid) and
 * divided by their largest distance from it, so they lie within the unit ball ("about ±1").
 * Placing the pattern at `origin` with `scale` (identity rotation) gives the sites back.
 * @returns {{sites: number[][], origin: number[], scale: number}}
 */
export function toPatternFrame(points, origin = null) {
  const o = origin || [0, 1, 2].map((k) => points.reduce((s, p) => s + p[k], 0) / points.length);
  const scale = Math.max(...points.map((p) => Math.hypot(p[0] - o[0], p[1] - o[1], p[2] - o[2]))) || 1;
  return { sites: points.map((p) => [0, 1, 2].map((k) => (p[k] - o[k]) / scale)), origin: o, scale };
}
