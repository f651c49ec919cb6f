// The 3D view: the uploaded model (orbit, zoom, click to pick a point) and the fractured pieces
// (explode, interior colour, highlight). Coordinates are the model's own (the engine's), so a
// picked point can be sent as it is.

import {
  AmbientLight, Box3, Box3Helper, BufferGeometry, Float32BufferAttribute, LineBasicMaterial, LineSegments, Color, DirectionalLight, DoubleSide, EdgesGeometry, Group, HemisphereLight, InstancedMesh, Matrix3, Matrix4, Mesh,
  MeshBasicMaterial, PerspectiveCamera, PropertyBinding, Raycaster, Scene, SphereGeometry,
  Sphere, SRGBColorSpace, Vector2, Vector3, WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

export const BACKGROUND = 0x1b1f27;
const HIGHLIGHT = new Color(0.05, 0.12, 0.32); // emissive added to the hovered piece
const HIGHLIGHT_UNLIT = new Color(0.3, 0.55, 1); // tint, for materials without emissive
const INTERIOR_DEFAULT = [0.8, 0.35, 0.25, 1];
const EXPLODE_SCALE = 1.2;
const CLICK_SLOP_PX = 5;
const PREVIEW_SITE = 0xffb020; // a pattern's previewed sites
const PREVIEW_PLANE = 0x5b9dff; // a pattern's previewed cut planes
const HULL = 0x7dffb0; // collision hulls, drawn as wireframe over the pieces

function disposeTree(root) {
  root?.traverse((o) => {
    o.geometry?.dispose?.();
    const mats = Array.isArray(o.material) ? o.material : o.material ? [o.material] : [];
    for (const m of mats) {
      for (const v of Object.values(m)) if (v && v.isTexture) v.dispose();
      m.dispose?.();
    }
  });
}

const sanitize = (name) => PropertyBinding.sanitizeNodeName(String(name ?? ''));

export class Viewer {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {{onPick?: (p: Vector3) => void, onHoverPiece?: (i: number|null) => void}} hooks
   */
  constructor(canvas, hooks = {}) {
    this.canvas = canvas;
    this.hooks = hooks;
    this.pickMode = null;
    this.view = 'source';
    this.source = null;
    this.sourceBox = new Box3();
    this.pieces = [];        // [{node, centre: Vector3, rest: Vector3, dir: Vector3, materials: []}]
    this.piecesRoot = null;
    this.piecesBox = new Box3();
    this.explode = 0;
    this.highlighted = null;
    this.interiorHighlight = true;
    this.interiorMeshes = 0;
    this._frame = 0;

    this.renderer = new WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.outputColorSpace = SRGBColorSpace;

    this.scene = new Scene();
    this.scene.background = new Color(BACKGROUND);
    this.camera = new PerspectiveCamera(40, 1, 0.01, 1000);
    this.camera.position.set(2, 1.5, 3);
    this.scene.add(this.camera);
    this.scene.add(new HemisphereLight(0xffffff, 0x3a3f4a, 1.6));
    this.scene.add(new AmbientLight(0xffffff, 0.25));
    const key = new DirectionalLight(0xffffff, 2.2);
    key.position.set(0.6, 1, 0.8);
    this.camera.add(key); // light follows the view, so the side you look at is lit

    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.listenToKeyEvents(canvas);
    this.controls.addEventListener('change', () => this.render());

    this.overlay = new Group(); // markers: drawn over the model
    this.scene.add(this.overlay);
    this.marker = this._makeMarker(0xff3b30);
    this.radiusSphere = new Mesh(
      new SphereGeometry(1, 32, 16),
      new MeshBasicMaterial({ color: 0xffc93c, wireframe: true, transparent: true, opacity: 0.35, depthTest: false }),
    );
    this.radiusSphere.renderOrder = 998;
    this.radiusSphere.visible = false;
    this.radiusSphere.userData.helper = true;
    this.overlay.add(this.marker, this.radiusSphere);
    this.pointMarkers = new Group();
    this.overlay.add(this.pointMarkers);
    this.previewGroup = new Group(); // a pattern's sites and cut planes before submitting
    this.overlay.add(this.previewGroup);
    this.preview = { sites: 0, planes: 0 };
    this.hulls = []; // LineSegments, one per collision hull found in scene.glb
    this.hullsVisible = false;
    this.levelFactors = [0, 0, 0, 0];
    this.shownLevel = null;
    this.openEdges = new LineSegments(new BufferGeometry(), new LineBasicMaterial({ color: 0xff2d55, depthTest: false }));
    this.openEdges.renderOrder = 997;
    this.openEdges.userData.helper = true;
    this.overlay.add(this.openEdges);
    this.boxHelper = new Box3Helper(new Box3(), 0x5b9dff);
    this.boxHelper.visible = false;
    this.scene.add(this.boxHelper);

    this.raycaster = new Raycaster();
    this._down = null;
    canvas.addEventListener('pointerdown', (e) => { this._down = { x: e.clientX, y: e.clientY, button: e.button }; });
    canvas.addEventListener('pointerup', (e) => this._onPointerUp(e));
    canvas.addEventListener('pointermove', (e) => this._onPointerMove(e));
    canvas.addEventListener('pointerleave', () => { if (this.view === 'pieces') this.hooks.onHoverPiece?.(null); });
    canvas.addEventListener('keydown', (e) => this._onKey(e));

    this._resize();
    new ResizeObserver(() => this._resize()).observe(canvas.parentElement);
  }

  /** Draw the mesh's open (boundary) edges, so holes can be found: `segments` as from meshcheck. */
  setOpenEdges(segments) {
    this.openEdges.geometry.dispose();
    const g = new BufferGeometry();
    if (segments?.length) g.setAttribute('position', new Float32BufferAttribute(segments, 3));
    this.openEdges.geometry = g;
    this.render();
  }

  _makeMarker(color) {
    const m = new Mesh(new SphereGeometry(1, 24, 12), new MeshBasicMaterial({ color, depthTest: false }));
    m.renderOrder = 999;
    m.visible = false;
    m.userData.helper = true;
    return m;
  }

  _resize() {
    const parent = this.canvas.parentElement;
    const w = Math.max(1, parent.clientWidth);
    const h = Math.max(1, parent.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render(true);
  }

  /** Render on the next frame (or now, when `now`). */
  render(now = false) {
    if (now) { this.renderer.render(this.scene, this.camera); return; }
    if (this._frame) return;
    this._frame = requestAnimationFrame(() => { this._frame = 0; this.renderer.render(this.scene, this.camera); });
  }

  get extent() {
    const box = this.view === 'pieces' && !this.piecesBox.isEmpty() ? this.piecesBox : this.sourceBox;
    if (box.isEmpty()) return 1;
    const s = box.getSize(new Vector3());
    return Math.max(s.x, s.y, s.z) || 1;
  }

  centre() {
    return this.sourceBox.isEmpty() ? new Vector3() : this.sourceBox.getCenter(new Vector3());
  }

  fit(box, margin = 1.2) {
    if (box.isEmpty()) return;
    const sphere = box.getBoundingSphere(new Sphere());
    const centre = box.getCenter(new Vector3());
    const radius = Math.max(sphere.radius, 1e-6);
    const fov = (this.camera.fov * Math.PI) / 180;
    const fit = Math.min(fov, 2 * Math.atan(Math.tan(fov / 2) * this.camera.aspect));
    const dist = (radius / Math.sin(fit / 2)) * margin;
    const dir = new Vector3(0.9, 0.55, 1.3).normalize();
    this.camera.position.copy(centre).addScaledVector(dir, dist);
    this.camera.near = dist / 100;
    this.camera.far = dist * 100;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(centre);
    this.controls.minDistance = radius * 0.05;
    this.controls.maxDistance = dist * 20;
    this.controls.update();
    this.render();
  }

  showSource(object) {
    if (this.source) { this.scene.remove(this.source); disposeTree(this.source); }
    this.clearPieces();
    this.source = object;
    this.scene.add(object);
    object.updateMatrixWorld(true);
    this.sourceBox = new Box3().setFromObject(object);
    this.setView('source');
    this._scaleMarkers();
    this.fit(this.sourceBox);
  }

  clearSource() {
    if (this.source) { this.scene.remove(this.source); disposeTree(this.source); }
    this.source = null;
    this.sourceBox = new Box3();
    this.clearPieces();
    this.setImpact(null);
    this.setPoints([]);
    this.setOpenEdges(null);
    this.render();
  }

  _scaleMarkers() {
    const s = this.extent * 0.022;
    this.marker.scale.setScalar(s);
    const mesh = this.pointMarkers.children[0];
    if (!mesh) return;
    const m = new Matrix4();
    this.points.forEach((p, i) => mesh.setMatrixAt(i, m.makeScale(s * 0.8, s * 0.8, s * 0.8).setPosition(...p)));
    mesh.instanceMatrix.needsUpdate = true;
    mesh.computeBoundingSphere();
  }

  setPickMode(mode) {
    this.pickMode = mode;
    this.canvas.classList.toggle('picking', !!mode && this.view === 'source');
  }

  /** Show the impact (or pattern) marker at `point` ([x,y,z] or null) with an optional radius sphere. */
  setImpact(point, radius = null) {
    const ok = Array.isArray(point) && point.every(Number.isFinite);
    this.marker.visible = ok && this.view === 'source';
    if (ok) this.marker.position.set(...point);
    const r = Number(radius);
    this.radiusSphere.visible = ok && Number.isFinite(r) && r > 0 && this.view === 'source';
    if (this.radiusSphere.visible) {
      this.radiusSphere.position.set(...point);
      this.radiusSphere.scale.setScalar(r);
    }
    this._impact = ok ? { point, radius } : null;
    this.render();
  }

  /** Explicit site points as markers: one instanced mesh (up to 1000 points stay one draw call). */
  setPoints(points) {
    for (const m of [...this.pointMarkers.children]) { this.pointMarkers.remove(m); m.dispose(); }
    this.points = points;
    if (points.length) {
      this.pointGeometry ||= new SphereGeometry(1, 16, 8);
      this.pointMaterial ||= new MeshBasicMaterial({ color: 0x34d1bf, depthTest: false });
      const mesh = new InstancedMesh(this.pointGeometry, this.pointMaterial, points.length);
      mesh.renderOrder = 999;
      mesh.userData.helper = true;
      this.pointMarkers.add(mesh);
    }
    this.pointMarkers.visible = this.view === 'source';
    this._scaleMarkers();
    this.render();
  }

  _ndc(e) {
    const r = this.canvas.getBoundingClientRect();
    return new Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
  }

  _hit(e, root) {
    if (!root) return null;
    this.raycaster.setFromCamera(this._ndc(e), this.camera);
    const shown = (o) => o.visible && !o.userData.helper && (Array.isArray(o.material) || o.material?.visible !== false);
    const hits = this.raycaster.intersectObject(root, true).filter((h) => shown(h.object));
    return hits[0] || null;
  }

  _onPointerUp(e) {
    const down = this._down;
    this._down = null;
    if (!down || down.button !== 0 || Math.hypot(e.clientX - down.x, e.clientY - down.y) > CLICK_SLOP_PX) return;
    if (this.view !== 'source' || !this.pickMode) return;
    const hit = this._hit(e, this.source);
    if (hit) this.hooks.onPick?.(hit.point.clone());
  }

  _onPointerMove(e) {
    if (this.view !== 'pieces' || !this.piecesRoot || e.buttons) return;
    if (this._moveQueued) return;
    this._moveQueued = true;
    requestAnimationFrame(() => {
      this._moveQueued = false;
      const hit = this._hit(e, this.piecesRoot);
      let o = hit?.object;
      while (o && o.userData.pieceIndex === undefined) o = o.parent;
      this.hooks.onHoverPiece?.(o ? o.userData.pieceIndex : null);
    });
  }

  _onKey(e) {
    if (e.key !== '+' && e.key !== '=' && e.key !== '-' && e.key !== '_') return;
    const t = this.controls.target;
    const offset = this.camera.position.clone().sub(t);
    offset.multiplyScalar(e.key === '-' || e.key === '_' ? 1.15 : 1 / 1.15);
    this.camera.position.copy(t).add(offset);
    this.controls.update();
    e.preventDefault();
  }

  setView(view) {
    this.view = view;
    if (this.source) this.source.visible = view === 'source';
    if (this.piecesRoot) this.piecesRoot.visible = view === 'pieces';
    this.pointMarkers.visible = view === 'source';
    this.previewGroup.visible = view === 'source';
    this.openEdges.visible = view === 'source';
    if (this._impact) this.setImpact(this._impact.point, this._impact.radius);
    else { this.marker.visible = false; this.radiusSphere.visible = false; }
    this.boxHelper.visible = view === 'pieces' && this.highlighted != null;
    this.canvas.classList.toggle('picking', !!this.pickMode && view === 'source');
    this.render();
  }

  /**
   * A pattern's sites and cut planes before submitting, in world coordinates: `sites` as
   * [x, y, z], `polygons` as lists of [x, y, z] (each a plane where it crosses the model's box).
   */
  setPreview({ sites = [], polygons = [] } = {}) {
    for (const o of [...this.previewGroup.children]) { this.previewGroup.remove(o); o.geometry?.dispose(); o.dispose?.(); }
    if (sites.length) {
      this.previewSiteGeometry ||= new SphereGeometry(1, 12, 6);
      this.previewSiteMaterial ||= new MeshBasicMaterial({ color: PREVIEW_SITE, depthTest: false });
      const mesh = new InstancedMesh(this.previewSiteGeometry, this.previewSiteMaterial, sites.length);
      const s = this.extent * 0.012;
      const m = new Matrix4();
      sites.forEach((p, i) => mesh.setMatrixAt(i, m.makeScale(s, s, s).setPosition(p[0], p[1], p[2])));
      mesh.instanceMatrix.needsUpdate = true;
      mesh.computeBoundingSphere();
      mesh.renderOrder = 999;
      mesh.userData.helper = true;
      this.previewGroup.add(mesh);
    }
    if (polygons.length) {
      const fill = [];
      const lines = [];
      for (const poly of polygons) {
        for (let i = 1; i + 1 < poly.length; i += 1) fill.push(...poly[0], ...poly[i], ...poly[i + 1]);
        poly.forEach((p, i) => lines.push(...p, ...poly[(i + 1) % poly.length]));
      }
      const fg = new BufferGeometry().setAttribute('position', new Float32BufferAttribute(fill, 3));
      const planes = new Mesh(fg, new MeshBasicMaterial({
        color: PREVIEW_PLANE, transparent: true, opacity: 0.22, side: DoubleSide, depthWrite: false,
      }));
      const lg = new BufferGeometry().setAttribute('position', new Float32BufferAttribute(lines, 3));
      const outline = new LineSegments(lg, new LineBasicMaterial({ color: PREVIEW_PLANE, depthTest: false }));
      for (const o of [planes, outline]) { o.renderOrder = 996; o.userData.helper = true; this.previewGroup.add(o); }
    }
    this.preview = { sites: sites.length, planes: polygons.length };
    this.previewGroup.visible = this.view === 'source';
    this.render();
  }

  clearPieces() {
    if (this.piecesRoot) { this.scene.remove(this.piecesRoot); disposeTree(this.piecesRoot); }
    this.piecesRoot = null;
    this.pieces = [];
    this.piecesBox = new Box3();
    this.highlighted = null;
    this.boxHelper.visible = false;
    this.interiorMeshes = 0;
    this.hulls = [];
    this.shownLevel = null;
  }

  /**
   * Show the pieces of scene.glb. `manifestPieces` gives the order of the table; each is matched to
   * a node by name (piece id / file name) anywhere in the scene, else by position among the
   * scene's top nodes. Pieces of later fracture levels (`level` 2.., with their `parent`) may be
   * nested under their parent's node (as scene.glb writes them) or not: each piece's "own" meshes
   * are those under its node but not under another piece's.
   * @returns {number} how many pieces were found in the scene
   */
  showPieces(sceneRoot, manifestPieces, { interiorMaterial = 'interior', interiorColor = INTERIOR_DEFAULT } = {}) {
    this.clearPieces();
    this.piecesRoot = sceneRoot;
    this.scene.add(sceneRoot);
    sceneRoot.updateMatrixWorld(true);

    const byName = new Map();
    sceneRoot.traverse((o) => { if (o !== sceneRoot && o.name && !byName.has(o.name)) byName.set(o.name, o); });
    // The level of the scene graph that holds one node per piece (unnamed or unmatched scenes).
    let top = sceneRoot;
    while (top.children.length === 1 && !top.children[0].isMesh) top = top.children[0];
    let topNodes = top.children.filter((c) => { let m = false; c.traverse((o) => { m ||= o.isMesh; }); return m; });
    if (topNodes.length === 1 && topNodes[0].isMesh) topNodes = [top];
    const used = new Set();
    const order = [];
    manifestPieces.forEach((p, i) => {
      const id = p.id ?? i;
      const file = typeof p.file === 'string' ? p.file : typeof p.path === 'string' ? p.path : typeof p.uri === 'string' ? p.uri : '';
      const names = [p.name, p.node, file.split('/').pop().replace(/\.glb$/i, ''),
        typeof id === 'number' ? `piece_${String(id).padStart(4, '0')}` : id, String(id)]
        .filter((n) => n != null && n !== '').map(sanitize);
      const node = names.map((n) => byName.get(n)).find((n) => n && !used.has(n));
      order[i] = node || null;
      if (node) used.add(node);
    });
    const rest = topNodes.filter((n) => !used.has(n));
    for (let i = 0; i < order.length; i += 1) if (!order[i]) { order[i] = rest.shift() || null; if (order[i]) used.add(order[i]); }
    for (const n of rest) { order.push(n); used.add(n); } // pieces the manifest does not list: still shown

    const pieceNodes = new Set(order.filter(Boolean));
    const ownMeshes = (node) => {
      const out = [];
      const walk = (o) => {
        if (o !== node && pieceNodes.has(o)) return;
        if (o.isMesh && !o.userData.helper) out.push(o);
        for (const c of o.children) walk(c);
      };
      walk(node);
      return out;
    };
    const idIndex = new Map(manifestPieces.map((p, i) => [String(p.id ?? i), i]));

    this.piecesBox = new Box3().setFromObject(sceneRoot);
    const whole = this.piecesBox.getCenter(new Vector3());
    const ic = new Color().setRGB(interiorColor[0], interiorColor[1], interiorColor[2], SRGBColorSpace);
    this.pieces = order.map((node, index) => {
      if (!node) return null;
      node.userData.pieceIndex = index;
      const meshes = ownMeshes(node);
      const box = new Box3();
      for (const m of meshes) box.expandByObject(m, true);
      if (box.isEmpty()) box.setFromObject(node);
      const materials = [];
      for (const o of meshes) {
        const list = Array.isArray(o.material) ? o.material : [o.material];
        const cloned = list.map((m) => {
          const c = m.clone();
          c.userData.baseColor = c.color ? c.color.clone() : null;
          c.userData.baseEmissive = c.emissive ? c.emissive.clone() : null;
          c.userData.base = { transparent: c.transparent, opacity: c.opacity, depthWrite: c.depthWrite };
          c.userData.interior = (m.name || '') === interiorMaterial;
          if (c.userData.interior) this.interiorMeshes += 1;
          c.userData.interiorColor = ic;
          return c;
        });
        o.material = Array.isArray(o.material) ? cloned : cloned[0];
        materials.push(...cloned);
      }
      const p = manifestPieces[index] || {};
      // the direction from a parent's frame to world, at rest (the parents' moves are translations)
      const toLocal = new Matrix3().setFromMatrix4(node.parent.matrixWorld).invert();
      return {
        node, rest: node.position.clone(), materials, box, meshes, toLocal,
        centre: box.getCenter(new Vector3()), level: Number(p.level) || 1,
        parent: p.parent != null ? idIndex.get(String(p.parent)) ?? null : null,
      };
    });
    // the nearest piece above each piece in the scene graph: its moves are inherited
    for (const piece of this.pieces) {
      if (!piece) continue;
      let o = piece.node.parent;
      while (o && !pieceNodes.has(o)) o = o.parent;
      piece.sceneParent = o ? o.userData.pieceIndex : null;
    }
    this.levels = Math.max(1, ...this.pieces.filter(Boolean).map((p) => p.level));
    this.whole = whole;
    this._applyMaterials();
    this.showLevel(this.levels);
    this.setExplode(this.explode);
    this.setView('pieces');
    this._scaleMarkers();
    this.fit(this.piecesBox, 1.55);
    return order.filter(Boolean).length;
  }

  /** Explode the first level by `f` (0..1): each piece moves away from the whole's centre. */
  setExplode(f) {
    this.explode = f;
    this.setLevelExplode(1, f);
  }

  /**
   * Explode level `level` by `f`: its pieces move away from their parent's centre (the whole's,
   * for level 1), carrying their own children with them.
   */
  setLevelExplode(level, f) {
    this.levelFactors[level - 1] = f;
    if (level === 1) this.explode = f;
    const moved = new Map(); // piece index -> world displacement
    const displacement = (i) => {
      if (moved.has(i)) return moved.get(i);
      const p = this.pieces[i];
      const parent = p.parent != null && this.pieces[p.parent] ? p.parent : null;
      const from = parent != null ? this.pieces[parent].centre : this.whole;
      const d = p.centre.clone().sub(from).multiplyScalar((this.levelFactors[p.level - 1] || 0) * EXPLODE_SCALE);
      if (parent != null) d.add(displacement(parent));
      moved.set(i, d);
      return d;
    };
    this.pieces.forEach((p, i) => {
      if (!p) return;
      const d = displacement(i).clone();
      if (p.sceneParent != null) d.sub(displacement(p.sceneParent)); // inherited through the scene graph
      p.node.position.copy(p.rest).add(d.applyMatrix3(p.toLocal));
    });
    this.piecesRoot?.updateMatrixWorld(true);
    this._updateBox();
    for (const h of this.hulls) h.updateMatrixWorld(true);
    this.render();
  }

  /** Draw the pieces of one fracture level (their own meshes), the others hidden. */
  showLevel(level) {
    const has = this.pieces.some((p) => p && p.level === level && p.meshes.length);
    this.shownLevel = has ? level : this.levels;
    for (const p of this.pieces) {
      if (!p) continue;
      p.hidden = p.level !== this.shownLevel;
      for (const m of p.materials) m.visible = !p.hidden;
    }
    for (const h of this.hulls) h.visible = this.hullsVisible && !this.pieces[h.userData.pieceIndex]?.hidden;
    this._updateBox();
    this.render();
  }

  /**
   * Wireframes of the collision hulls that scene.glb carries for its pieces: the meshes a
   * KHR_physics_rigid_bodies collider (`collider.geometry.node`, convex hull) or an
   * OMI_physics_body shape (`OMI_physics_shape` convex / trimesh) references. They are not drawn
   * as meshes (a hull node in the scene is hidden); the wireframe is added under the collider's
   * node, in whose frame the hull is given, so it follows the explode.
   * @returns {Promise<number>} how many hulls were found
   */
  async showHulls(gltf) {
    const parser = gltf.parser;
    const json = parser?.json || {};
    const nodes = json.nodes || [];
    const objectOf = new Map();
    for (const [object, ref] of parser?.associations || []) {
      if (object?.isObject3D && ref?.nodes !== undefined && !objectOf.has(ref.nodes)) objectOf.set(ref.nodes, object);
    }
    const omiShapes = json.extensions?.OMI_physics_shape?.shapes || [];
    const meshesOfNode = (g, seen = new Set()) => {
      if (seen.has(g) || !nodes[g]) return [];
      seen.add(g);
      const own = nodes[g].mesh !== undefined ? [nodes[g].mesh] : [];
      return own.concat(...(nodes[g].children || []).map((c) => meshesOfNode(c, seen)));
    };
    const colliders = [];
    nodes.forEach((n, i) => {
      const khr = n.extensions?.KHR_physics_rigid_bodies?.collider?.geometry;
      if (khr && khr.node !== undefined) colliders.push({ node: i, meshes: meshesOfNode(khr.node), geometryNode: khr.node });
      const omi = n.extensions?.OMI_physics_body?.collider ?? n.extensions?.OMI_physics_body?.shape;
      const shapeIndex = typeof omi === 'number' ? omi : omi?.shape;
      const shape = shapeIndex !== undefined ? omiShapes[shapeIndex] : null;
      const mesh = shape?.convex?.mesh ?? shape?.trimesh?.mesh;
      if (mesh !== undefined) colliders.push({ node: i, meshes: [mesh], geometryNode: null });
    });
    this.hullMaterial ||= new LineBasicMaterial({ color: HULL, depthTest: false, transparent: true, opacity: 0.9 });
    const found = [];
    for (const c of colliders) {
      const owner = objectOf.get(c.node);
      if (!owner) continue;
      let pieceOwner = owner;
      while (pieceOwner && pieceOwner.userData.pieceIndex === undefined) pieceOwner = pieceOwner.parent;
      const drawn = c.geometryNode !== null && c.geometryNode !== c.node ? objectOf.get(c.geometryNode) : null;
      if (drawn) drawn.traverse((o) => { if (o.isMesh) { o.visible = false; o.userData.helper = true; } });
      for (const meshIndex of c.meshes) {
        const loaded = await parser.getDependency('mesh', meshIndex);
        const geometries = [];
        loaded.traverse((o) => { if (o.isMesh) geometries.push(o.geometry); });
        for (const g of geometries) {
          const wire = new LineSegments(new EdgesGeometry(g, 1), this.hullMaterial);
          wire.renderOrder = 995;
          wire.userData.helper = true;
          wire.userData.pieceIndex = pieceOwner?.userData.pieceIndex;
          wire.userData.hullVertices = g.attributes.position.count;
          wire.visible = false;
          owner.add(wire);
          found.push(wire);
        }
      }
    }
    this.hulls = found;
    this.setHullsVisible(this.hullsVisible);
    return found.length;
  }

  setHullsVisible(on) {
    this.hullsVisible = on;
    for (const h of this.hulls) h.visible = on && !this.pieces[h.userData.pieceIndex]?.hidden;
    this.render();
  }

  setInteriorHighlight(on) {
    this.interiorHighlight = on;
    this._applyMaterials();
    this.render();
  }

  highlight(index) {
    this.highlighted = index;
    this._applyMaterials();
    this._updateBox();
    this.render();
  }

  _updateBox() {
    const p = this.highlighted != null ? this.pieces[this.highlighted] : null;
    this.boxHelper.visible = !!p && this.view === 'pieces';
    if (p) {
      const box = new Box3();
      for (const m of p.meshes) box.expandByObject(m, true);
      this.boxHelper.box.copy(box.isEmpty() ? new Box3().setFromObject(p.node) : box);
    }
  }

  _applyMaterials() {
    const any = this.highlighted != null && !!this.pieces[this.highlighted];
    this.pieces.forEach((p, i) => {
      if (!p) return;
      const lit = i === this.highlighted;
      // The highlighted piece stays solid and glows a little; the others fade to glass.
      const faded = any && !lit;
      for (const m of p.materials) {
        const base = m.userData.base;
        const transparent = faded || base.transparent;
        if (m.transparent !== transparent) m.needsUpdate = true;
        m.transparent = transparent;
        m.opacity = faded ? 0.18 : base.opacity;
        m.depthWrite = faded ? false : base.depthWrite;
        if (m.color && m.userData.baseColor) {
          m.color.copy(m.userData.interior && this.interiorHighlight ? m.userData.interiorColor : m.userData.baseColor);
        }
        if (m.emissive && m.userData.baseEmissive) {
          m.emissive.copy(lit ? HIGHLIGHT : m.userData.baseEmissive);
        } else if (m.color && lit) {
          m.color.lerp(HIGHLIGHT_UNLIT, 0.4);
        }
      }
    });
  }
}

/** Whether this browser can draw WebGL at all. */
export function webglAvailable() {
  try {
    const c = document.createElement('canvas');
    return !!(c.getContext('webgl2') || c.getContext('webgl'));
  } catch {
    return false;
  }
}
