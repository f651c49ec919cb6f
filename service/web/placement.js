// Where a pattern's sites and cut planes land on the model: the engine's placement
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

/** A plane `normal · x = offset` of the pattern frame, placed like the sites. */
export function placePlane({ normal, offset }, point, scale, rotation) {
  const n = apply(rotationMatrix(rotation), normal);
  const len = Math.hypot(...n) || 1;
  const unit = n.map((v) => v / len);
  const onPlane = place([normal.map((v) => (v * offset) / (Math.hypot(...normal) ** 2 || 1))], point, scale, rotation)[0];
  return { normal: unit, offset: unit[0] * onPlane[0] + unit[1] * onPlane[1] + unit[2] * onPlane[2] };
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

/**
 * The polygon where a plane crosses a box ({min, max} as [x, y, z]), in order around it, or []
 * when it misses: what the page draws for a cut plane of `brick` or `slice`.
 */
export function planeInBox({ normal, offset }, box) {
  const corners = [];
  for (let i = 0; i < 8; i += 1) corners.push([0, 1, 2].map((k) => ((i >> k) & 1 ? box.max[k] : box.min[k])));
  const side = corners.map((c) => normal[0] * c[0] + normal[1] * c[1] + normal[2] * c[2] - offset);
  const out = [];
  for (let a = 0; a < 8; a += 1) {
    for (let k = 0; k < 3; k += 1) {
      const b = a | (1 << k);
      if (b === a) continue; // each edge once: from the corner with bit k clear
      const [sa, sb] = [side[a], side[b]];
      if ((sa < 0 && sb > 0) || (sa > 0 && sb < 0)) {
        const t = sa / (sa - sb);
        out.push(corners[a].map((v, j) => v + t * (corners[b][j] - v)));
      } else if (sa === 0) out.push(corners[a]);
    }
  }
  if (side[7] === 0) out.push(corners[7]);
  const unique = out.filter((p, i) => out.findIndex((q) => Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]) < 1e-12) === i);
  if (unique.length < 3) return [];
  const c = [0, 1, 2].map((k) => unique.reduce((s, p) => s + p[k], 0) / unique.length);
  // two axes in the plane, to order the corners by angle around the centre
  const helper = Math.abs(normal[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  const u = cross(normal, helper);
  const v = cross(normal, u);
  return unique
    .map((p) => { const d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]]; return [Math.atan2(dot(d, v), dot(d, u)), p]; })
    .sort((a, b) => a[0] - b[0])
    .map(([, p]) => p);
}

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
