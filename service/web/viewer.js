// The 3D view: the uploaded model (orbit, zoom, click to pick a point) and the fractured pieces
// (explode, interior colour, highlight). Coordinates are the model's own (the engine's), so a
// picked point can be sent as it is.

import {
  AmbientLight, Box3, Box3Helper, BufferGeometry, Float32BufferAttribute, LineBasicMaterial, LineSegments, Color, DirectionalLight, Group, HemisphereLight, InstancedMesh, Matrix4, Mesh,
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
    const hits = this.raycaster.intersectObject(root, true).filter((h) => h.object.visible && !h.object.userData.helper);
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
    this.openEdges.visible = view === 'source';
    if (this._impact) this.setImpact(this._impact.point, this._impact.radius);
    else { this.marker.visible = false; this.radiusSphere.visible = false; }
    this.boxHelper.visible = view === 'pieces' && this.highlighted != null;
    this.canvas.classList.toggle('picking', !!this.pickMode && view === 'source');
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
  }

  /**
   * Show the pieces of scene.glb. `manifestPieces` gives the order of the table; each is matched to
   * a node by name (piece id / file name), else by position in the scene.
   * @returns {number} how many pieces were found in the scene
   */
  showPieces(sceneRoot, manifestPieces, { interiorMaterial = 'interior', interiorColor = INTERIOR_DEFAULT } = {}) {
    this.clearPieces();
    this.piecesRoot = sceneRoot;
    this.scene.add(sceneRoot);
    sceneRoot.updateMatrixWorld(true);

    // The level of the scene graph that holds one node per piece.
    let level = sceneRoot;
    while (level.children.length === 1 && !level.children[0].isMesh) level = level.children[0];
    let nodes = level.children.filter((c) => { let m = false; c.traverse((o) => { m ||= o.isMesh; }); return m; });
    if (nodes.length === 1 && nodes[0].isMesh) nodes = [level];
    const byName = new Map(nodes.map((n) => [n.name, n]));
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
    const rest = nodes.filter((n) => !used.has(n));
    for (let i = 0; i < order.length; i += 1) if (!order[i]) order[i] = rest.shift() || null;
    for (const n of rest) order.push(n); // pieces the manifest does not list: still shown

    this.piecesBox = new Box3().setFromObject(sceneRoot);
    const centre = this.piecesBox.getCenter(new Vector3());
    const ic = new Color().setRGB(interiorColor[0], interiorColor[1], interiorColor[2], SRGBColorSpace);
    this.pieces = order.map((node, index) => {
      if (!node) return null;
      node.userData.pieceIndex = index;
      const box = new Box3().setFromObject(node);
      const pc = box.getCenter(new Vector3());
      const worldDir = pc.clone().sub(centre);
      // The direction in the parent's frame, so moving node.position moves it along worldDir.
      const parent = node.parent;
      const a = parent.worldToLocal(centre.clone());
      const b = parent.worldToLocal(centre.clone().add(worldDir));
      const materials = [];
      node.traverse((o) => {
        if (!o.isMesh) return;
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
      });
      return { node, rest: node.position.clone(), dir: b.sub(a), materials, box };
    });
    this._applyMaterials();
    this.setExplode(this.explode);
    this.setView('pieces');
    this._scaleMarkers();
    this.fit(this.piecesBox, 1.55);
    return order.filter(Boolean).length;
  }

  setExplode(f) {
    this.explode = f;
    for (const p of this.pieces) {
      if (!p) continue;
      p.node.position.copy(p.rest).addScaledVector(p.dir, f * EXPLODE_SCALE);
    }
    this.piecesRoot?.updateMatrixWorld(true);
    this._updateBox();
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
    if (p) this.boxHelper.box.setFromObject(p.node);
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
