// Triangle count and closedness of a loaded three.js object, judged like the engine does:
// vertices welded by position (glTF splits them along UV and normal seams), then every edge must
// be shared by exactly two triangles. Boundary edges (used once) are grouped into holes.

import { Box3, Vector3 } from 'three';

/** Grid cells per mesh extent: positions closer than extent / 2^17 weld (float32 seam copies are identical). */
const WELD_CELLS = 2 ** 17;
/** Open edges drawn in the view at most (a mesh full of holes would otherwise flood it). */
const MAX_DRAWN_EDGES = 200_000;

/**
 * @param {import('three').Object3D} root
 * @returns {{triangles: number, vertices: number, boundaryEdges: number, holes: number,
 *            nonManifoldEdges: number, closed: boolean, meshes: number, box: Box3,
 *            openEdgeSegments: Float32Array}}  open edges as line-segment end points (world)
 */
export function analyseObject(root) {
  root.updateMatrixWorld(true);
  const meshes = [];
  root.traverse((o) => {
    if (o.isMesh && !o.isPoints && !o.isLine && o.geometry?.attributes?.position && !o.userData.helper) meshes.push(o);
  });

  const box = new Box3();
  const v = new Vector3();
  let nVerts = 0;
  for (const m of meshes) nVerts += m.geometry.attributes.position.count;
  const world = new Float64Array(nVerts * 3);
  let off = 0;
  for (const m of meshes) {
    const pos = m.geometry.attributes.position;
    for (let i = 0; i < pos.count; i += 1) {
      v.fromBufferAttribute(pos, i).applyMatrix4(m.matrixWorld);
      world[off++] = v.x; world[off++] = v.y; world[off++] = v.z;
      box.expandByPoint(v);
    }
  }
  const size = box.isEmpty() ? new Vector3(1, 1, 1) : box.getSize(new Vector3());
  const extent = Math.max(size.x, size.y, size.z) || 1;
  const cell = extent / WELD_CELLS;
  const K = WELD_CELLS + 8;

  // Weld: one id per grid cell (numeric key stays below 2^53 since K^3 < 2^53).
  const weld = new Map();
  const ids = new Int32Array(nVerts);
  const firstVertex = []; // welded id -> one original vertex, for drawing open edges
  const min = box.isEmpty() ? new Vector3() : box.min;
  for (let i = 0; i < nVerts; i += 1) {
    const qx = Math.round((world[3 * i] - min.x) / cell) + 2;
    const qy = Math.round((world[3 * i + 1] - min.y) / cell) + 2;
    const qz = Math.round((world[3 * i + 2] - min.z) / cell) + 2;
    const key = (qx * K + qy) * K + qz;
    let id = weld.get(key);
    if (id === undefined) { id = weld.size; weld.set(key, id); firstVertex.push(i); }
    ids[i] = id;
  }
  const nWelded = weld.size;

  // Edge use counts, keyed by (low id, high id).
  const edges = new Map();
  let triangles = 0;
  let base = 0;
  const addEdge = (a, b) => {
    const key = a < b ? a * nWelded + b : b * nWelded + a;
    edges.set(key, (edges.get(key) || 0) + 1);
  };
  for (const m of meshes) {
    const g = m.geometry;
    const count = g.attributes.position.count;
    const index = g.index;
    const start = Math.max(0, g.drawRange?.start || 0);
    const total = index ? index.count : count;
    const end = Math.min(total, start + (Number.isFinite(g.drawRange?.count) ? g.drawRange.count : total));
    for (let t = start; t + 2 < end; t += 3) {
      const i0 = index ? index.getX(t) : t;
      const i1 = index ? index.getX(t + 1) : t + 1;
      const i2 = index ? index.getX(t + 2) : t + 2;
      triangles += 1;
      const a = ids[base + i0]; const b = ids[base + i1]; const c = ids[base + i2];
      if (a === b || b === c || a === c) continue; // degenerate: no edges
      addEdge(a, b); addEdge(b, c); addEdge(c, a);
    }
    base += count;
  }

  // Boundary edges, and holes as connected groups of them (union-find over their vertices).
  const parent = new Map();
  const find = (x) => {
    let r = x;
    while (parent.get(r) !== r) r = parent.get(r);
    while (parent.get(x) !== r) { const n = parent.get(x); parent.set(x, r); x = n; }
    return r;
  };
  const union = (a, b) => {
    if (!parent.has(a)) parent.set(a, a);
    if (!parent.has(b)) parent.set(b, b);
    const ra = find(a); const rb = find(b);
    if (ra !== rb) parent.set(ra, rb);
  };
  let boundaryEdges = 0;
  let nonManifoldEdges = 0;
  const open = [];
  for (const [key, n] of edges) {
    if (n === 1) {
      boundaryEdges += 1;
      const a = Math.floor(key / nWelded); const b = key % nWelded;
      union(a, b);
      if (open.length < MAX_DRAWN_EDGES * 6) {
        for (const w of [a, b]) {
          const j = firstVertex[w];
          open.push(world[3 * j], world[3 * j + 1], world[3 * j + 2]);
        }
      }
    } else if (n > 2) {
      nonManifoldEdges += 1;
    }
  }
  let holes = 0;
  for (const [x] of parent) if (find(x) === x) holes += 1;

  return {
    triangles, vertices: nWelded, boundaryEdges, holes, nonManifoldEdges, meshes: meshes.length,
    closed: triangles > 0 && boundaryEdges === 0 && nonManifoldEdges === 0, box,
    openEdgeSegments: new Float32Array(open),
  };
}
