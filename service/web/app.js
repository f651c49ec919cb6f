// The upload page: pick a mesh, preview and check it, set options, submit, follow the job, show
// the pieces. State lives in `state` (also window.fracture, for debugging and the browser tests).

// Nothing here imports three.js: the 3D part (view3d.js) is loaded on its own, so that the page
// still uploads and fractures when it cannot be (state.three stays null, and the page says why).

import * as api from './api.js';
import { describeProblem, formatBytes } from './errors.js';
import { BUILTIN, applyBounds, bounds, checkNumber, el, loadOptionsDescription } from './options.js';
import { Controls } from './controls.js';
import { place, quaternionFromDegrees, toPatternFrame } from './placement.js';

const $ = (id) => document.getElementById(id);

const STAGES = {
  load: 'Loading the mesh', validate: 'Checking the mesh', sites: 'Placing sites',
  cells: 'Building Voronoi cells', cut: 'Cutting the pieces', interior: 'Making interior faces',
  cleanup: 'Cleaning up', metadata: 'Computing piece metadata', collision: 'Making collision shapes',
  export: 'Writing the files',
};

// Field keys (see errors.js fieldKey) → id prefix of the input and of its "-error" paragraph.
const FIELDS = {
  pieces: ['pieces', 'pieces'], seed: ['seed', 'seed'], sites: ['mode-uniform-radio', 'sites'],
  'sites.mode': ['mode-uniform-radio', 'sites'], 'sites.point': ['point-x', 'point'],
  'sites.radius': ['radius', 'radius'], 'sites.concentration': ['radius', 'radius'],
  'sites.points': ['points', 'points'], 'sites.name': ['pattern', 'pattern'],
  'sites.pattern-point': ['ppoint-x', 'pattern-point'], 'sites.scale': ['pattern-scale', 'pattern-scale'],
  'sites.rotation': ['prot-x', 'pattern-rotation'], gap: ['gap', 'gap'],
  min_piece_volume: ['min-volume', 'min-volume'], simplify: ['simplify', 'simplify'],
  density: ['density', 'density'], repair: ['repair', 'repair'],
};

const state = {
  file: null, format: '', analysis: null, job: null, manifest: null, pieces: [], options: null,
  sentOptions: null, patterns: [], viewer: null, busy: false, highlighted: null, transport: '',
  abort: null, retryTimer: null, progressLog: [], pendingAuthRetries: new Map(), objectUrls: [],
  three: null, threeError: null, desc: null, bounds: {}, controls: null, preview: null, previewCache: new Map(),
  saving: null, saved: null,
};
window.fracture = state;

const setState = (s) => { document.body.dataset.state = s; };
const mode = () => document.querySelector('input[name="mode"]:checked')?.value || 'uniform';
const round6 = (x) => Number(Number(x).toPrecision(6));
const round5 = (x) => Number(Number(x).toPrecision(5));
const fmt = (x, digits = 4) => {
  if (x == null || x === '') return '–';
  if (typeof x !== 'number') return String(x);
  if (Number.isInteger(x)) return x.toLocaleString('en-US');
  return Math.abs(x) >= 1e-3 && Math.abs(x) < 1e5 ? Number(x.toPrecision(digits)).toString() : x.toExponential(digits - 1);
};

function objectUrl(blob) {
  const url = URL.createObjectURL(blob);
  state.objectUrls.push(url);
  return url;
}

// ---------------------------------------------------------------- errors on the page

function clearErrors() {
  for (const id of ['file-error', 'submit-error']) { const e = $(id); e.hidden = true; e.replaceChildren(); delete e.dataset.code; }
  for (const p of document.querySelectorAll('.field-error')) { p.hidden = true; p.textContent = ''; }
  for (const i of document.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
  $('dropzone').classList.remove('invalid');
  clearInterval(state.retryTimer);
  state.retryTimer = null;
  if (!state.busy) $('submit').disabled = !state.file;
}

function renderError(box, info) {
  box.replaceChildren(
    el('p', { class: 'error-title' }, el('strong', {}, info.title)),
    el('p', { class: 'error-message' }, info.message),
  );
  if (info.detail) box.append(el('p', { class: 'error-detail' }, `Server: ${info.detail}`));
  if (info.action === 'repair') {
    box.append(el('button', {
      type: 'button', class: 'secondary small', id: 'enable-repair',
      onclick: () => {
        $('advanced').open = true;
        $('repair').checked = true;
        $('status').textContent = 'Repair is on. Submit again.';
        $('submit').focus();
      },
    }, 'Turn on repair'));
  }
  box.dataset.code = info.code || 'error';
  box.hidden = false;
}

const sentence = (t) => { const x = String(t).trim(); return x ? `${x[0].toUpperCase()}${x.slice(1)}${/[.!?]$/.test(x) ? '' : '.'}` : x; };

/** The name a person sees for a form control: its fieldset's legend (x/y/z boxes) or its label. */
function controlName(input) {
  const legend = input?.closest('fieldset.point')?.querySelector('legend');
  const label = legend || input?.labels?.[0];
  return (label?.textContent || input?.id || '').trim();
}

/**
 * Where a field key's message goes: [its input, its error paragraph]. The hand-made inputs are
 * listed in FIELDS; a generated field is found by its option path (data-field), or the nearest
 * field above it (levels.0.sites.radius → levels.0).
 */
function fieldTarget(field) {
  const [inputId, errId] = FIELDS[field] || [];
  if (errId && $(`${errId}-error`)) return [$(inputId), $(`${errId}-error`)];
  for (let key = field; key; key = key.includes('.') ? key.slice(0, key.lastIndexOf('.')) : '') {
    const box = document.querySelector(`[data-field="${CSS.escape(key)}"]`);
    const p = box?.querySelector('.field-error');
    if (p && !box.closest('[hidden]')) return [box.querySelector('input, select, textarea'), p];
  }
  return [null, null];
}

/** Put each message under its field; returns the names of the fields that got one. */
function showFieldErrors(fields, { focus = true } = {}) {
  let first = null;
  const names = [];
  for (const { field, message } of fields) {
    const [input, p] = fieldTarget(field);
    if (!p) continue;
    p.textContent = p.textContent ? `${p.textContent} ${sentence(message)}` : sentence(message);
    p.hidden = false;
    input?.setAttribute('aria-invalid', 'true');
    if (p.closest('details')) p.closest('details').open = true;
    first ||= input;
    const name = field.startsWith('sites') && !field.includes('.') ? 'Site placement' : controlName(input);
    if (name && !names.includes(name)) names.push(name);
  }
  if (focus) first?.focus();
  return names;
}

function startRetryCountdown(seconds, textNode) {
  const until = Date.now() + seconds * 1000;
  $('submit').disabled = true;
  const tick = () => {
    const left = Math.ceil((until - Date.now()) / 1000);
    if (left <= 0) {
      clearInterval(state.retryTimer);
      state.retryTimer = null;
      textNode.textContent = textNode.textContent.replace(/ Try again in .*$/, ' You can try again now.');
      $('submit').disabled = !state.file || state.busy;
      return;
    }
    textNode.textContent = textNode.textContent.replace(/ Try again in .*$/, ` Try again in ${left} second${left === 1 ? '' : 's'}.`);
  };
  clearInterval(state.retryTimer);
  state.retryTimer = setInterval(tick, 1000);
}

/** Show an API problem next to what caused it. `retry` re-runs the action after an API key is given. */
function showProblem(problem, { status, retryAfter, retry } = {}) {
  const info = describeProblem(problem, { status, retryAfter, mode: mode() });
  state.lastProblem = { ...info };
  switch (info.target) {
    case 'file':
      renderError($('file-error'), info);
      $('dropzone').classList.add('invalid');
      $('file').setAttribute('aria-invalid', 'true');
      if (problem?.code === 'mesh-not-closed' || problem?.holes != null || problem?.details?.holes != null) {
        const d = { ...(problem.details || {}), ...problem };
        if (d.holes != null) $('info-closed').textContent = `No: ${d.holes} hole${d.holes === 1 ? '' : 's'}${d.boundary_edges != null ? ` (${d.boundary_edges} open edges)` : ''}`;
      }
      break;
    case 'options': {
      const placed = showFieldErrors(info.fields);
      // Each message is at its field; the box by the button only says where to look.
      const all = placed.length && info.fields.every((f) => fieldTarget(f.field)[1]);
      const where = placed.map((n) => `“${n}”`).join(', ');
      renderError($('submit-error'), all
        ? { ...info, message: `The server did not accept ${placed.length === 1 ? 'an option' : 'some options'}: see ${where} above.` }
        : info);
      if (!placed.length) $('submit').focus();
      break;
    }
    case 'auth':
      $('auth').hidden = false;
      $('auth-message').textContent = api.getApiKey()
        ? 'The server did not accept the saved API key. Enter a valid one.'
        : info.message;
      // every action refused for the key runs again once it is given (the page asks for the
      // options and the patterns at once: both may be waiting, in either order); one of each
      // kind, keyed by its source text (two clicks on Fracture are one submit to retry)
      if (retry) state.pendingAuthRetries.set(String(retry), retry);
      if (api.getApiKey()) $('api-key').setAttribute('aria-invalid', 'true');
      $('api-key').focus();
      renderError($('submit-error'), { ...info, message: 'An API key is needed: enter it in the “API key” box above.' });
      break;
    default: {
      renderError($('submit-error'), info);
      if (info.target === 'submit' && info.retryAfter != null) {
        startRetryCountdown(info.retryAfter, $('submit-error').querySelector('.error-message'));
      }
    }
  }
  return info;
}

function showClientError(where, title, message) {
  renderError($(where), { title, message, code: 'client', detail: '' });
}

// ---------------------------------------------------------------- file and preview

async function selectFile(file) {
  if (!file || state.busy) return;
  state.file = file;
  state.analysis = null;
  state.format = '';
  clearErrors();
  hideResult();
  $('dropzone').classList.add('has-file');
  $('info-file').textContent = `${file.name} (${formatBytes(file.size)})`;
  $('info-triangles').textContent = 'reading…';
  $('info-closed').textContent = '…';
  $('info-closed').className = '';
  $('submit').disabled = false;
  document.body.dataset.preview = 'loading';
  setState('ready');
  const three = await state.threeReady;
  if (state.file !== file) return;
  if (!three) {
    $('info-triangles').textContent = '–';
    $('info-closed').textContent = 'checked on submit';
    document.body.dataset.preview = 'unavailable';
    return;
  }
  try {
    const { object, format } = await three.loadFile(file);
    if (state.file !== file) return;
    state.format = format;
    state.viewer?.showSource(object);
    const a = three.analyseObject(object);
    state.viewer?.setOpenEdges(a.openEdgeSegments);
    state.analysis = { triangles: a.triangles, closed: a.closed, holes: a.holes, boundaryEdges: a.boundaryEdges, nonManifoldEdges: a.nonManifoldEdges };
    $('info-triangles').textContent = a.triangles.toLocaleString('en-US');
    const closed = $('info-closed');
    if (a.closed) {
      closed.textContent = 'Yes';
      closed.className = 'ok';
    } else if (a.boundaryEdges) {
      closed.textContent = `No: ${a.holes} hole${a.holes === 1 ? '' : 's'} (${a.boundaryEdges} open edges, drawn in red). Turn on repair to fill them.`;
      closed.className = 'warn';
    } else {
      closed.textContent = `No: ${a.nonManifoldEdges} non-manifold edges. Turn on repair.`;
      closed.className = 'warn';
    }
    const extent = Math.max(a.box.max.x - a.box.min.x, a.box.max.y - a.box.min.y, a.box.max.z - a.box.min.z) || 1;
    $('radius').value = round6(extent * 0.2);
    if (!$('pattern-scale').dataset.edited) $('pattern-scale').value = round6(extent * 0.5);
    ['x', 'y', 'z'].forEach((c) => {
      const input = $(`ppoint-${c}`);
      if (!input.dataset.edited) input.value = round5((a.box.min[c] + a.box.max[c]) / 2);
    });
    $('viewer-empty').hidden = !!state.viewer;
    document.body.dataset.preview = 'shown';
    applyMode();
  } catch (err) {
    if (state.file !== file) return;
    state.viewer?.clearSource();
    $('info-triangles').textContent = '–';
    $('info-closed').textContent = 'checked on submit';
    $('viewer-empty').hidden = false;
    $('viewer-empty').textContent = `No preview: ${err.message || err}. The server checks the file when you submit.`;
    document.body.dataset.preview = 'unavailable';
  }
}

// ---------------------------------------------------------------- options

/**
 * The hand-made inputs that stand for one option each: input id → [model, property, error field].
 * Their bounds, defaults and the piece limit come from the service (GET /v1/options).
 */
const CORE_INPUTS = {
  pieces: ['FractureOptions', 'pieces', 'pieces'],
  seed: ['FractureOptions', 'seed', 'seed'],
  gap: ['FractureOptions', 'gap', 'gap'],
  'min-volume': ['FractureOptions', 'min_piece_volume', 'min_piece_volume'],
  density: ['FractureOptions', 'density', 'density'],
  simplify: ['SimplifyOptions', 'ratio', 'simplify'],
  radius: ['ImpactSites', 'radius', 'sites.radius'],
  'pattern-scale': ['PatternSites', 'scale', 'sites.scale'],
};
/** The same inputs' bounds where the service gives no schema (the engine model's, as BUILTIN). */
const BUILTIN_BOUNDS = {
  pieces: { integer: true, min: 2, max: BUILTIN.limits.max_pieces }, seed: { integer: true, min: 0 }, gap: { min: 0 },
  'min-volume': { min: 0, max: 1, maxExclusive: true }, density: { min: 0, minExclusive: true },
  simplify: { min: 0, minExclusive: true, max: 1 }, radius: { min: 0, minExclusive: true },
  'pattern-scale': { min: 0, minExclusive: true },
};

/** The inputs' values from the defaults: those a person has not typed in yet. */
function applyDefaults(defaults) {
  const set = (id, v) => { const i = $(id); if (!i.dataset.edited && v != null) i.value = String(v); };
  set('pieces', defaults.pieces);
  set('seed', defaults.seed);
  set('gap', defaults.gap);
  set('min-volume', defaults.min_piece_volume);
  set('density', defaults.density);
  set('simplify', defaults.simplify?.ratio ?? 1);
  if (!$('repair').dataset.edited) $('repair').checked = !!defaults.repair;
}

/** Bounds, defaults and limits from the service's description of its options (or BUILTIN). */
function applyDescription(desc) {
  state.desc = desc;
  const { schema, limits } = desc;
  for (const [id, [model, key]] of Object.entries(CORE_INPUTS)) {
    const b = schema?.prop(model, key) ? bounds(schema.prop(model, key)) : { ...BUILTIN_BOUNDS[id] };
    if (id === 'pieces' && limits.max_pieces != null) b.max = b.max != null ? Math.min(b.max, limits.max_pieces) : limits.max_pieces;
    state.bounds[id] = b;
    applyBounds($(id), b);
  }
  applyDefaults(desc.defaults);
  const pb = state.bounds.pieces;
  $('pieces-help').textContent = `${pb.min ?? 2} to ${pb.max}${desc.source === 'service' ? ' on this server' : ''}.`;
  $('options-note').textContent = desc.note;
  $('options-note').hidden = !desc.note;
  state.controls?.setDescription(desc);
  if (state.patterns.length) patternChanged();
  document.body.dataset.options = desc.source;
}

async function loadDescription() {
  try {
    applyDescription(await loadOptionsDescription());
  } catch (err) { // 401: the key prompt, then again
    if (err instanceof api.ApiError) showProblem(err.problem, { status: err.status, retry: loadDescription });
  }
}

function readNumber(id, field, errors, { required = true } = {}) {
  const raw = $(id).value.trim();
  if (raw === '') {
    if (required) errors.push({ field, message: 'Enter a number.' });
    return undefined;
  }
  const v = Number(raw);
  const problem = checkNumber(v, state.bounds[id] || BUILTIN_BOUNDS[id] || {});
  if (problem) { errors.push({ field, message: problem }); return undefined; }
  return v;
}

function readPoint(prefix, field, errors, message) {
  const xyz = ['x', 'y', 'z'].map((c) => $(`${prefix}-${c}`).value.trim());
  if (xyz.some((v) => v === '' || !Number.isFinite(Number(v)))) {
    errors.push({ field, message });
    return undefined;
  }
  return xyz.map(Number);
}

/** The pattern's rotation as a unit quaternion, from the degrees about x, y and z. */
function readRotation(errors) {
  const deg = ['x', 'y', 'z'].map((c) => $(`prot-${c}`).value.trim());
  if (deg.some((v) => v !== '' && !Number.isFinite(Number(v)))) {
    errors?.push({ field: 'sites.rotation', message: 'Enter the angles in degrees (empty: 0).' });
    return [0, 0, 0, 1];
  }
  return quaternionFromDegrees(deg.map((v) => Number(v || 0))).map(round6);
}

function parsePoints(text) {
  return text.split(/\r?\n/).map((l) => l.trim()).filter(Boolean).map((l) => l.split(/[\s,;]+/).map(Number));
}

/** The options JSON for the request, or the problems found in the form. */
function collectOptions() {
  const errors = [];
  const opts = {};
  opts.pieces = readNumber('pieces', 'pieces', errors);
  opts.seed = readNumber('seed', 'seed', errors);
  const m = mode();
  if (m === 'uniform') opts.sites = { mode: 'uniform' };
  if (m === 'impact') {
    const point = readPoint('point', 'sites.point', errors, 'Click the model to place the impact point, or type x, y and z.');
    const radius = readNumber('radius', 'sites.radius', errors);
    opts.sites = { mode: 'impact', point, radius };
  }
  if (m === 'explicit') {
    const points = parsePoints($('points').value);
    if (points.some((p) => p.length !== 3 || !p.every(Number.isFinite))) {
      errors.push({ field: 'sites.points', message: 'Each line needs three numbers: x y z.' });
    } else if (points.length < 2) {
      errors.push({ field: 'sites.points', message: 'Give at least two points (click the model to add them).' });
    } else if (points.length > state.bounds.pieces.max) {
      errors.push({
        field: 'sites.points',
        message: `At most ${state.bounds.pieces.max} points${state.desc?.source === 'service' ? ' on this server' : ''} (one piece each); this is ${points.length}.`,
      });
    } else {
      opts.pieces = points.length;
    }
    opts.sites = { mode: 'explicit', points };
  }
  if (m === 'pattern') {
    const name = $('pattern').value;
    if (!name) errors.push({ field: 'sites.name', message: 'Choose a pattern.' });
    const point = readPoint('ppoint', 'sites.pattern-point', errors, 'Click the model to place the pattern, or type x, y and z.');
    const scale = readNumber('pattern-scale', 'sites.scale', errors);
    const rotation = readRotation(errors);
    opts.sites = { mode: 'pattern', name, point, scale, rotation };
    const params = state.controls?.readParams(errors);
    if (params) opts.sites.params = params;
  }
  if (state.controls?.desc) Object.assign(opts, state.controls.read(errors));
  opts.gap = readNumber('gap', 'gap', errors);
  opts.min_piece_volume = readNumber('min-volume', 'min_piece_volume', errors);
  const ratio = readNumber('simplify', 'simplify', errors);
  opts.simplify = ratio === undefined || ratio >= 1 ? null : { ratio };
  opts.density = readNumber('density', 'density', errors);
  opts.repair = $('repair').checked;
  return { options: opts, errors };
}

function applyMode() {
  const m = mode();
  for (const k of ['uniform', 'impact', 'explicit', 'pattern']) $(`mode-${k}`).hidden = k !== m;
  const v = state.viewer;
  const hints = {
    uniform: 'Drag to orbit, scroll to zoom.',
    impact: 'Click the model to place the impact point.',
    explicit: 'Click the model to add a site point.',
    pattern: 'Click the model to place the pattern origin.',
  };
  $('viewer-hint').textContent = hints[m];
  if (!v) return;
  v.setPickMode(m === 'uniform' ? null : m);
  updateMarkers();
}

function updateMarkers() {
  const v = state.viewer;
  if (!v) return;
  const m = mode();
  const point = (prefix) => {
    const xyz = ['x', 'y', 'z'].map((c) => $(`${prefix}-${c}`).value.trim());
    return xyz.every((s) => s !== '' && Number.isFinite(Number(s))) ? xyz.map(Number) : null;
  };
  if (m === 'impact') v.setImpact(point('point'), Number($('radius').value));
  else if (m === 'pattern') v.setImpact(point('ppoint'), null);
  else v.setImpact(null);
  const pts = m === 'explicit' ? parsePoints($('points').value).filter((p) => p.length === 3 && p.every(Number.isFinite)) : [];
  v.setPoints(pts);
  schedulePreview();
}

function onPick(p) {
  const xyz = [p.x, p.y, p.z].map(round5);
  state.lastPick = xyz;
  const m = mode();
  if (m === 'impact' || m === 'pattern') {
    const prefix = m === 'impact' ? 'point' : 'ppoint';
    ['x', 'y', 'z'].forEach((c, i) => { $(`${prefix}-${c}`).value = xyz[i]; });
    $('status').textContent = `${m === 'impact' ? 'Impact point' : 'Pattern origin'} set to ${xyz.join(', ')}.`;
    for (const id of [`${m === 'impact' ? 'point' : 'pattern-point'}-error`]) { $(id).hidden = true; }
  } else if (m === 'explicit') {
    const ta = $('points');
    ta.value = `${ta.value.replace(/\s+$/, '')}${ta.value.trim() ? '\n' : ''}${xyz.join(' ')}`;
    $('status').textContent = `Point ${parsePoints(ta.value).length} added at ${xyz.join(', ')}.`;
  }
  updateMarkers();
}

// ---------------------------------------------------------------- patterns

/** The listed pattern an option value stands for (a built-in's name, a saved one's id). */
const patternOf = (value) => state.patterns.find((p) => (p.kind === 'saved' ? p.id : p.name) === value) || null;
const patternLabel = (p) => {
  const title = p.kind === 'saved' ? p.name || `Saved ${String(p.id).slice(0, 10)}…` : p.title || p.name;
  const n = p.sites ?? p.count ?? p.points?.length ?? p.pieces;
  return [title, p.description, n != null ? `${Array.isArray(n) ? n.length : n} sites` : null].filter(Boolean).join(' · ');
};

async function loadPatterns(select = null) {
  const box = $('pattern');
  const keep = select ?? box.value;
  try {
    state.patterns = await api.listPatterns();
    const builtin = state.patterns.filter((p) => p.kind !== 'saved');
    const saved = state.patterns.filter((p) => p.kind === 'saved');
    const option = (p) => el('option', { value: p.kind === 'saved' ? p.id : p.name }, patternLabel(p));
    const groups = [];
    if (builtin.length) groups.push(saved.length ? el('optgroup', { label: 'Built-in' }, ...builtin.map(option)) : builtin.map(option));
    if (saved.length) groups.push(el('optgroup', { label: 'Saved' }, ...saved.map(option)));
    box.replaceChildren(...(state.patterns.length ? groups.flat() : [el('option', { value: '' }, 'No patterns on this server')]));
    if (keep && patternOf(keep)) box.value = keep;
    $('pattern-error').hidden = true;
  } catch (err) {
    box.replaceChildren(el('option', { value: '' }, 'Patterns could not be loaded'));
    if (err instanceof api.ApiError && err.status === 401) showProblem(err.problem, { status: 401, retry: () => loadPatterns(select) });
    else { $('pattern-error').textContent = `Patterns could not be loaded: ${err.message}`; $('pattern-error').hidden = false; }
  }
  patternChanged();
}

function patternChanged() {
  const p = patternOf($('pattern').value);
  state.controls?.setPattern(p && p.kind !== 'saved' ? p.name : null);
  schedulePreview();
}

/** A built-in pattern whose cells the engine builds directly (slice, brick): no sites to place. */
const directCells = (p) => p.kind !== 'saved' && p.cells === 'direct';

/**
 * The selected pattern's geometry: a saved pattern's sites (unit frame) from GET /v1/patterns/{id};
 * a built-in's from the page's preview route, made by the engine from the params and the job's
 * seed: sites in the unit frame, or for directly built cells the faces between them (world units,
 * placed, over the model's box). Cached per request.
 */
async function patternGeometry(p, params, seed, placement, box) {
  const direct = directCells(p);
  const key = JSON.stringify([p.kind === 'saved' ? p.id : p.name, params, seed, direct ? [placement, box] : null]);
  if (!state.previewCache.has(key)) {
    const load = p.kind === 'saved'
      ? api.getPattern(p.id).then((r) => ({ sites: r.sites || [], polygons: [] }))
      : api.patternPreview(p.name, params, seed, direct ? placement : null, direct ? box : null);
    state.previewCache.set(key, load);
    load.catch(() => state.previewCache.delete(key));
  }
  return state.previewCache.get(key);
}

/** The original model (where the pattern preview and picking are) or the pieces. */
function showSourceView(showSource) {
  const v = state.viewer;
  if (!v || !v.piecesRoot) return;
  v.setView(showSource ? 'source' : 'pieces');
  $('toggle-source').setAttribute('aria-pressed', String(showSource));
  $('toggle-source').textContent = showSource ? 'Show pieces' : 'Show original';
  $('explode').disabled = showSource;
}

let previewTimer = 0;
/** Preview again; `shown`: a person changed the pattern, so show it on the model (not the pieces). */
function schedulePreview(shown = false) {
  clearTimeout(previewTimer);
  if (shown === true && mode() === 'pattern' && state.viewer?.view === 'pieces') showSourceView(true);
  previewTimer = setTimeout(updatePreview, 120);
}

/** Draw the pattern where it will cut: its sites placed as the engine places them, its planes. */
async function updatePreview() {
  const v = state.viewer;
  const status = $('pattern-preview-status');
  const p = mode() === 'pattern' ? patternOf($('pattern').value) : null;
  if (!p) { v?.setPreview(); state.preview = null; status.textContent = ''; return; }
  const errors = [];
  const point = readPoint('ppoint', 'sites.pattern-point', errors, '');
  const scale = readNumber('pattern-scale', 'sites.scale', errors);
  const rotation = readRotation(errors);
  const params = state.controls?.readParams(errors) ?? null;
  const seed = Number($('seed').value) || 0;
  if (errors.length) { status.textContent = 'Preview: waiting for a valid origin, scale and rotation.'; return; }
  const sourceBox = state.viewer?.sourceBox;
  const box = sourceBox && !sourceBox.isEmpty() ? { min: sourceBox.min.toArray(), max: sourceBox.max.toArray() } : null;
  if (directCells(p) && !box) { status.textContent = 'Preview: choose a mesh to see where the cuts go.'; return; }
  let geometry;
  try {
    geometry = await patternGeometry(p, params, seed, { point, scale, rotation }, box);
  } catch (err) {
    v?.setPreview();
    state.preview = null;
    if (err instanceof api.ApiError && err.code === 'invalid-options') {
      // the engine's own check of these params (brick: too many bricks over this mesh): at the field
      const { fields } = describeProblem(err.problem, { status: err.status, mode: 'pattern' });
      state.previewErrors = fields.map((f) => f.field);
      showFieldErrors(fields, { focus: false });
      status.textContent = 'No preview: the pattern’s parameters need fixing.';
    } else status.textContent = `No preview for this pattern (${err.message}).`;
    return;
  }
  for (const field of state.previewErrors || []) {
    const [input, p] = fieldTarget(field);
    input?.removeAttribute('aria-invalid');
    if (p) { p.hidden = true; p.textContent = ''; }
  }
  state.previewErrors = [];
  if (patternOf($('pattern').value) !== p || mode() !== 'pattern') return;
  if (geometry.params) state.controls?.fillParams(geometry.params);
  const sites = directCells(p) ? [] : place(geometry.sites || [], point, scale, rotation);
  const polygons = geometry.polygons || [];
  state.preview = { pattern: p.kind === 'saved' ? p.id : p.name, sites, polygons, cells: geometry.cells ?? null };
  v?.setPreview({ sites, polygons });
  const total = geometry.polygons_total ?? polygons.length;
  status.textContent = sites.length
    ? `Preview: ${sites.length} sites, where they will cut.`
    : polygons.length
      ? `Preview: ${geometry.cells} cells, ${total} cut faces${total > polygons.length ? ` (the first ${polygons.length} drawn)` : ''}.`
      : 'This pattern has nothing to preview.';
}

// ---------------------------------------------------------------- save as pattern

/** Open the save box for `points` (world units), framed around `origin` (default: their centroid). */
function openSave(points, origin, what) {
  const limit = state.desc?.limits?.max_saved_pattern_sites;
  $('save-done').hidden = true;
  for (const id of ['save-name-error', 'save-description-error', 'save-noise-error', 'save-sites-error']) { $(id).hidden = true; $(id).textContent = ''; }
  for (const id of ['save-name', 'save-description', 'save-noise']) $(id).removeAttribute('aria-invalid');
  if (points.length < 2) {
    $('save-pattern').hidden = false;
    $('save-pattern-what').textContent = '';
    $('save-sites-error').textContent = 'A pattern needs at least two sites.';
    $('save-sites-error').hidden = false;
    $('save-confirm').disabled = true;
    return;
  }
  const frame = toPatternFrame(points, origin);
  const noise = state.controls?.desc ? state.controls.read([]).noise : null;
  state.saving = { ...frame, points, noise };
  $('save-noise-field').hidden = !noise;
  $('save-confirm').disabled = false;
  $('save-pattern-what').textContent = `${points.length} sites ${what}, framed around ${frame.origin.map(round5).join(', ')} `
    + `with scale ${round5(frame.scale)} (the pattern's unit frame spans about ±1).`
    + (limit != null && points.length > limit ? ` This server keeps at most ${limit} sites per pattern.` : '');
  $('save-pattern').hidden = false;
  $('save-name').focus();
}

function closeSave() {
  $('save-pattern').hidden = true;
  state.saving = null;
}

async function confirmSave() {
  const s = state.saving;
  if (!s) return;
  for (const id of ['save-name-error', 'save-description-error', 'save-noise-error', 'save-sites-error']) { $(id).hidden = true; $(id).textContent = ''; }
  const body = { sites: s.sites.map((p) => p.map((x) => Number(x.toPrecision(12)))) };
  const name = $('save-name').value.trim();
  const description = $('save-description').value.trim();
  if (name) body.name = name;
  if (description) body.description = description;
  if (s.noise && $('save-noise').checked) body.noise = s.noise;
  $('save-confirm').disabled = true;
  try {
    const saved = await api.savePattern(body);
    state.saved = { ...saved, origin: s.origin, scale: s.scale };
    closeSave();
    await loadPatterns();
    $('save-done-text').textContent = `Saved as pattern “${saved.name || saved.id}” (id ${String(saved.id).slice(0, 12)}…). `
      + `Placed at ${s.origin.map(round5).join(', ')} with scale ${round5(s.scale)} it cuts at these same sites.`;
    $('save-done').hidden = false;
    $('save-use').focus();
  } catch (err) {
    const problem = err instanceof api.ApiError ? err.problem : { detail: String(err.message || err) };
    if (err instanceof api.ApiError && err.status === 401) { showProblem(problem, { status: 401, retry: confirmSave }); return; }
    const errors = Array.isArray(problem.errors) && problem.errors.length ? problem.errors : [{ field: problem.field || 'sites', message: problem.detail || problem.title }];
    for (const e of errors) {
      const key = String(e.field || '').split('.')[0];
      const target = { name: 'save-name', description: 'save-description', noise: 'save-noise' }[key] || null;
      const p = $(target ? `${target}-error` : 'save-sites-error');
      p.textContent = `${p.textContent ? `${p.textContent} ` : ''}${sentence(target ? e.message : `${e.field || 'sites'}: ${e.message}`)}`;
      p.hidden = false;
      if (target) { $(target).setAttribute('aria-invalid', 'true'); $(target).focus(); }
    }
  } finally {
    $('save-confirm').disabled = false;
  }
}

/** Switch to the pattern just saved, placed where its sites came from. */
function useSaved() {
  const s = state.saved;
  if (!s) return;
  document.querySelector('input[name="mode"][value="pattern"]').checked = true;
  applyMode();
  $('pattern').value = s.id;
  ['x', 'y', 'z'].forEach((c, i) => { $(`ppoint-${c}`).value = String(s.origin[i]); });
  $('pattern-scale').value = String(s.scale);
  $('pattern-scale').dataset.edited = '1';
  for (const c of ['x', 'y', 'z']) $(`prot-${c}`).value = '0';
  $('save-done').hidden = true;
  patternChanged();
  $('pattern').focus();
}

// ---------------------------------------------------------------- submit, progress, cancel

function setBusy(busy) {
  state.busy = busy;
  $('submit').disabled = busy || !state.file || !!state.retryTimer;
  $('file').disabled = busy;
  $('cancel').hidden = !busy;
  $('cancel').disabled = false;
  $('progress-box').hidden = !busy;
  $('options-form').setAttribute('aria-busy', busy ? 'true' : 'false');
}

function updateProgress(job) {
  state.job = job;
  state.progressLog.push([job.status, job.stage ?? null, job.progress ?? null]);
  const p = Math.max(0, Math.min(1, Number(job.progress) || 0));
  const bar = $('progress');
  let label;
  if (job.status === 'queued') label = 'Waiting in the queue';
  else if (job.status === 'running') label = STAGES[job.stage] || (job.stage ? `Working: ${job.stage}` : 'Working');
  else if (job.status === 'succeeded') label = 'Done';
  else label = job.status;
  bar.value = job.status === 'succeeded' ? 1 : p;
  bar.setAttribute('aria-valuetext', `${label}, ${Math.round(p * 100)}%`);
  $('progress-label').textContent = label;
  $('progress-text').textContent = `${Math.round(bar.value * 100)}%`;
  if (state.lastStatusLabel !== label) {
    state.lastStatusLabel = label;
    $('status').textContent = `${label}…`;
  }
  // 'succeeded' once the result is shown (showResult): until then the page is still fetching it
  setState(job.status === 'succeeded' ? 'loading-result' : job.status);
}

async function submit(event) {
  event?.preventDefault();
  if (state.busy) return;
  if (!state.file) {
    showClientError('file-error', 'No mesh yet', 'Choose or drop a mesh file first.');
    $('file').focus();
    return;
  }
  clearErrors();
  const { options, errors } = collectOptions();
  if (errors.length) {
    showFieldErrors(errors);
    $('status').textContent = 'Some options need fixing.';
    return;
  }
  state.sentOptions = options;
  hideResult();
  setBusy(true);
  setState('submitting');
  state.job = null;
  state.lastStatusLabel = null;
  state.progressLog = [];
  state.transport = '';
  $('progress').removeAttribute('value');
  $('progress-label').textContent = 'Uploading';
  $('progress-text').textContent = '';
  $('status').textContent = 'Uploading…';
  const abort = new AbortController();
  state.abort = abort;
  try {
    let job = await api.submitJob(state.file, options, { signal: abort.signal });
    updateProgress(job);
    job = await api.watchJob(job, updateProgress, { signal: abort.signal, onTransport: (t) => { state.transport = t; } });
    state.job = job;
    if (job.status === 'succeeded') {
      updateProgress(job);
      await showResult(job);
    } else if (job.status === 'failed') {
      setState('failed');
      $('status').textContent = 'The job failed.';
      showProblem(job.error || { title: 'The job failed' }, { status: job.error?.status });
    } else if (job.status === 'cancelled') {
      markCancelled();
    }
  } catch (err) {
    if (err.name === 'AbortError') return;
    setState('failed');
    if (err instanceof api.ApiError) {
      $('status').textContent = err.problem.title || 'The request failed.';
      showProblem(err.problem, { status: err.status, retryAfter: err.retryAfter, retry: () => submit() });
    } else {
      console.error(err);
      $('status').textContent = 'Something went wrong.';
      showClientError('submit-error', 'Something went wrong', String(err.message || err));
    }
  } finally {
    if (state.abort === abort) {
      state.abort = null;
      setBusy(false);
    }
  }
}

function markCancelled() {
  setState('cancelled');
  $('status').textContent = 'Cancelled.';
}

async function cancel() {
  $('cancel').disabled = true;
  $('status').textContent = 'Cancelling…';
  const job = state.job;
  const abort = state.abort;
  if (!job) { // still uploading: just stop
    abort?.abort();
    state.abort = null;
    setBusy(false);
    markCancelled();
    return;
  }
  try {
    const res = await api.cancelJob(job);
    if (res && (res.status === 'succeeded' || res.status === 'failed')) return; // too late: the watch shows it
    if (!res || res.status === 'cancelled') {
      abort?.abort();
      state.abort = null;
      setBusy(false);
      markCancelled();
    }
    // else: cancellation requested; the event stream brings the final state
  } catch (err) {
    $('cancel').disabled = false;
    if (err instanceof api.ApiError && err.status === 409) return; // already finished
    if (err instanceof api.ApiError) showProblem(err.problem, { status: err.status, retryAfter: err.retryAfter, retry: cancel });
  }
}

// ---------------------------------------------------------------- result

const first = (o, ...keys) => { for (const k of keys) if (o && o[k] != null) return o[k]; return undefined; };

function pieceRowData(p, i, density) {
  const id = first(p, 'id', 'index') ?? i;
  let tri = first(p, 'triangles', 'triangle_count', 'n_triangles', 'faces');
  if (tri && typeof tri === 'object') tri = tri.total ?? Object.values(tri).reduce((a, b) => a + (Number(b) || 0), 0);
  const volume = first(p, 'volume');
  const mass = first(p, 'mass') ?? (volume != null && density != null ? volume * density : undefined);
  const raw = first(p, 'neighbours', 'neighbors', 'adjacent') || [];
  const neighbours = (Array.isArray(raw) ? raw : Object.entries(raw).map(([k, v]) => ({ id: k, area: v })))
    .map((n) => (typeof n === 'object' ? { id: first(n, 'id', 'piece', 'index'), area: first(n, 'area', 'contact_area') } : { id: n }));
  const name = first(p, 'name') || (typeof id === 'number' ? `piece_${String(id).padStart(4, '0')}` : String(id));
  return { id, name, volume, mass, triangles: tri, neighbours, level: Number(p.level) || 1, parent: p.parent ?? null };
}

function renderTable(pieces, density) {
  const body = $('pieces-table').tBodies[0];
  body.replaceChildren(...pieces.map((p, i) => {
    const d = pieceRowData(p, i, density);
    const nb = d.neighbours;
    const nbText = nb.length ? `${nb.length}: ${nb.map((n) => n.id).join(', ')}` : 'none';
    const nbTitle = nb.map((n) => `${n.id}${n.area != null ? ` (contact ${fmt(n.area)})` : ''}`).join(', ');
    const where = d.level > 1 ? `, level ${d.level}, part of piece ${d.parent}` : '';
    const row = el('tr', {
      role: 'row', tabindex: '0', dataset: { index: String(i), id: String(d.id), level: String(d.level) },
      'aria-label': `${d.name}${where}: volume ${fmt(d.volume)}, mass ${fmt(d.mass)}, ${fmt(d.triangles)} triangles, ${nb.length} neighbours`,
    },
    // data-label: the column name, shown in each cell when rows stack at phone width (style.css).
    el('th', { scope: 'row', role: 'rowheader', title: d.name + where, dataset: { label: 'Piece' } }, String(d.id),
      d.level > 1 ? el('span', { class: 'level-tag', 'aria-hidden': 'true' }, `L${d.level}`) : null),
    el('td', { class: 'num', role: 'cell', dataset: { label: 'Volume' } }, fmt(d.volume)),
    el('td', { class: 'num', role: 'cell', dataset: { label: 'Mass' } }, fmt(d.mass)),
    el('td', { class: 'num', role: 'cell', dataset: { label: 'Triangles' } }, fmt(d.triangles)),
    el('td', { role: 'cell', title: nbTitle || null, dataset: { label: 'Neighbours' } }, nbText));
    row.addEventListener('mouseenter', () => highlightPiece(i));
    row.addEventListener('mouseleave', () => highlightPiece(null));
    row.addEventListener('focus', () => highlightPiece(i));
    row.addEventListener('blur', () => highlightPiece(null));
    return row;
  }));
}

function highlightPiece(i) {
  if (state.highlighted === i) return;
  state.highlighted = i;
  for (const row of $('pieces-table').tBodies[0].rows) row.classList.toggle('highlight', Number(row.dataset.index) === i);
  state.viewer?.highlight(i);
}

function hideResult() {
  $('result').hidden = true;
  $('result-controls').hidden = true;
  state.viewer?.clearPieces();
  state.viewer?.setView('source');
  state.manifest = null;
  state.pieces = [];
  state.highlighted = null;
  $('preview').hidden = true;
  $('preview').removeAttribute('src');
  for (const u of state.objectUrls) URL.revokeObjectURL(u);
  state.objectUrls = [];
  $('toggle-source').setAttribute('aria-pressed', 'false');
  $('toggle-source').textContent = 'Show original';
  $('explode').disabled = false;
  $('level-controls').hidden = true;
  $('explode-levels').replaceChildren();
  $('show-hulls').checked = false;
  $('show-hulls').disabled = true;
  $('hulls-note').textContent = '';
  delete document.body.dataset.scene;
}

/** One explode slider per fracture level below the first, and the choice of level to draw. */
function setUpLevels(levels) {
  $('level-controls').hidden = levels < 2;
  $('explode-levels').replaceChildren();
  $('show-level').replaceChildren(...Array.from({ length: levels }, (_, i) => el('option', { value: String(i + 1) }, `Level ${i + 1}`)));
  $('show-level').value = String(levels);
  $('explode').setAttribute('aria-label', levels > 1 ? 'Explode level 1' : 'Explode');
  for (let level = 2; level <= levels; level += 1) {
    const id = `explode-${level}`;
    const input = el('input', { id, type: 'range', min: '0', max: '100', step: '1', value: '0', 'aria-describedby': `${id}-value` });
    const out = el('output', { id: `${id}-value`, for: id }, '0%');
    input.addEventListener('input', () => {
      out.textContent = `${input.value}%`;
      state.viewer?.setLevelExplode(level, Number(input.value) / 100);
    });
    $('explode-levels').append(el('div', { class: 'slider' }, el('label', { for: id }, `Explode level ${level}`), input, out));
  }
}

/** The collision hulls scene.glb carries: the checkbox draws them as wireframe. */
async function setUpHulls(gltf) {
  const n = await state.viewer.showHulls(gltf);
  state.hullCount = n;
  const mode = state.sentOptions?.collision?.mode;
  $('show-hulls').disabled = !n;
  $('hulls-note').textContent = n
    ? `${n} collision hull${n === 1 ? '' : 's'} in scene.glb.`
    : mode === 'none' ? 'No collision shapes: the collision option is “none”.' : 'scene.glb carries no collision shapes.';
  if (n && $('show-hulls').checked) state.viewer.setHullsVisible(true);
}

async function showResult(job) {
  const opts = state.sentOptions || {};
  const manifest = await api.getJson(api.jobLink(job, 'manifest'));
  state.manifest = manifest;
  const pieces = Array.isArray(manifest) ? manifest : (manifest.pieces || manifest.items || []);
  state.pieces = pieces;
  const density = first(manifest, 'density') ?? first(manifest.options || {}, 'density') ?? opts.density ?? 1;
  renderTable(pieces, density);

  const stem = (state.file?.name || 'mesh').replace(/\.[^.]+$/, '');
  const dl = $('download');
  dl.setAttribute('download', `${stem}-fracture.zip`);
  dl.href = api.jobLink(job, 'result');
  dl.onclick = null;
  if (api.getApiKey()) {
    // A plain link cannot send the Authorization header: fetch the zip, then save it.
    dl.onclick = async (e) => {
      e.preventDefault();
      try {
        const blob = await api.getBlob(api.jobLink(job, 'result'));
        const a = el('a', { href: objectUrl(blob), download: `${stem}-fracture.zip` });
        document.body.append(a); a.click(); a.remove();
      } catch (err) {
        if (err instanceof api.ApiError) showProblem(err.problem, { status: err.status });
      }
    };
  }
  $('manifest-link').href = objectUrl(new Blob([JSON.stringify(manifest, null, 2)], { type: 'application/json' }));
  $('manifest-link').setAttribute('download', `${stem}-manifest.json`);

  const r = job.result || {};
  const total = pieces.length || r.pieces;
  const parts = [`${total} pieces`];
  if (r.triangles != null) parts.push(`${fmt(r.triangles)} triangles`);
  if (r.volume != null) parts.push(`volume ${fmt(r.volume)}`);
  if (r.bytes != null) parts.push(`zip ${formatBytes(r.bytes)}`);
  $('result-summary').textContent = parts.join(' · ');

  $('result').hidden = false;
  setState('succeeded');
  $('status').textContent = `Done: ${total} pieces.`;

  const tasks = [];
  if (opts.output?.preview !== false) {
    tasks.push(api.getBlob(api.jobLink(job, 'preview')).then((blob) => {
      $('preview').src = objectUrl(blob);
      $('preview').hidden = false;
      $('preview-caption').textContent = 'Exploded preview rendered by the server';
    }).catch((err) => { $('preview-caption').textContent = `No preview image (${err.message}).`; }));
  }
  if (!state.viewer) document.body.dataset.scene = 'unavailable';
  else {
    tasks.push(api.getArrayBuffer(api.jobLink(job, 'scene'))
      .then((buf) => new state.three.GLTFLoader().parseAsync(buf, ''))
      .then((gltf) => {
        const interior = opts.interior || {};
        const found = state.viewer.showPieces(gltf.scene, pieces, {
          interiorMaterial: interior.material || 'interior', interiorColor: interior.color || undefined,
        });
        state.scenePieces = found;
        setUpLevels(state.viewer.levels);
        state.viewer.setExplode(Number($('explode').value) / 100);
        state.viewer.setInteriorHighlight($('show-interior').checked);
        $('result-controls').hidden = false;
        $('viewer-empty').hidden = true;
        return setUpHulls(gltf)
          .catch((err) => { $('hulls-note').textContent = `The collision shapes could not be read (${err.message}).`; })
          .then(() => { document.body.dataset.scene = 'shown'; });
      })
      .catch((err) => {
        document.body.dataset.scene = 'unavailable';
        $('viewer-hint').textContent = `The pieces cannot be shown in 3D (${err.message}); the zip has them.`;
      }));
  }
  await Promise.all(tasks);
}

// ---------------------------------------------------------------- wiring

/** The 3D part (three.js): the module, or null when it cannot be loaded (the page says why). */
async function load3d() {
  let three;
  try {
    three = await import('./view3d.js');
  } catch (err) {
    state.threeError = String(err?.message || err);
    document.body.dataset.three = 'missing';
    $('view').hidden = true;
    $('viewer-empty').textContent = 'No 3D view: the page’s three.js modules (/static/vendor/) could not be loaded. '
      + 'You can still upload and fracture; the server checks the file.';
    $('viewer-hint').textContent = 'The 3D view is off because three.js could not be loaded.';
    return null;
  }
  state.three = three;
  document.body.dataset.three = 'loaded';
  if (three.webglAvailable()) {
    try {
      state.viewer = new three.Viewer($('view'), { onPick, onHoverPiece: (i) => highlightPiece(i) });
    } catch (err) {
      console.error(err);
    }
  }
  if (!state.viewer) {
    $('view').hidden = true;
    $('viewer-empty').textContent = 'This browser cannot show 3D (WebGL is off). You can still upload and fracture.';
  }
  applyMode();
  return three;
}

function init() {
  setState('empty');
  document.body.dataset.preview = 'none';
  state.threeReady = load3d();
  state.controls = new Controls({ onChange: () => schedulePreview(true) });
  applyDescription({ schema: null, defaults: BUILTIN.defaults, limits: BUILTIN.limits, source: 'loading', note: '' });
  for (const input of document.querySelectorAll('#options-form input')) {
    input.addEventListener('input', () => { input.dataset.edited = '1'; });
  }

  const input = $('file');
  input.addEventListener('change', () => selectFile(input.files[0]));
  const dz = $('dropzone');
  let depth = 0;
  window.addEventListener('dragenter', (e) => { e.preventDefault(); depth += 1; dz.classList.add('dragging'); });
  window.addEventListener('dragleave', () => { depth = Math.max(0, depth - 1); if (!depth) dz.classList.remove('dragging'); });
  window.addEventListener('dragover', (e) => { e.preventDefault(); if (e.dataTransfer) e.dataTransfer.dropEffect = state.busy ? 'none' : 'copy'; });
  window.addEventListener('drop', (e) => {
    e.preventDefault();
    depth = 0;
    dz.classList.remove('dragging');
    const file = e.dataTransfer?.files?.[0];
    if (file && !state.busy) {
      try { input.files = e.dataTransfer.files; } catch { /* read-only in some browsers */ }
      selectFile(file);
    }
  });

  for (const r of document.querySelectorAll('input[name="mode"]')) r.addEventListener('change', applyMode);
  document.querySelector('input[name="mode"][value="uniform"]').id = 'mode-uniform-radio';
  for (const id of ['point-x', 'point-y', 'point-z', 'radius', 'ppoint-x', 'ppoint-y', 'ppoint-z', 'points']) {
    $(id).addEventListener('input', updateMarkers);
  }
  $('point-centre').addEventListener('click', () => {
    const c = state.viewer?.centre() || { x: 0, y: 0, z: 0 };
    ['x', 'y', 'z'].forEach((k) => { $(`point-${k}`).value = round5(c[k]); });
    updateMarkers();
  });
  $('points-clear').addEventListener('click', () => { $('points').value = ''; updateMarkers(); });
  for (const id of ['pattern-scale', 'prot-x', 'prot-y', 'prot-z', 'ppoint-x', 'ppoint-y', 'ppoint-z']) {
    $(id).addEventListener('input', () => schedulePreview(true));
  }
  $('seed').addEventListener('input', () => schedulePreview());
  $('pattern').addEventListener('change', () => { patternChanged(); schedulePreview(true); });
  $('points-save').addEventListener('click', () => {
    const pts = parsePoints($('points').value);
    const ok = pts.filter((q) => q.length === 3 && q.every(Number.isFinite));
    if (ok.length !== pts.length) {
      showFieldErrors([{ field: 'sites.points', message: 'Each line needs three numbers: x y z.' }]);
      return;
    }
    openSave(ok, null, 'typed or clicked here');
  });
  $('result-save').addEventListener('click', () => {
    const sent = state.sentOptions?.sites || {};
    const sites = state.pieces.filter((q) => (Number(q.level) || 1) === 1 && Array.isArray(q.site)).map((q) => q.site);
    // one site per Voronoi cell: a cell cut into several islands lists its site once
    const unique = sites.filter((q, i) => sites.findIndex((o) => o.every((x, k) => x === q[k])) === i);
    const origin = sent.mode === 'impact' && Array.isArray(sent.point) ? sent.point : null;
    openSave(unique, origin, `of this result (${sent.mode || 'uniform'} placement)`);
  });
  $('save-confirm').addEventListener('click', confirmSave);
  $('save-cancel').addEventListener('click', () => { closeSave(); $('status').textContent = 'Not saved.'; });
  $('save-use').addEventListener('click', useSaved);
  for (const id of ['save-name', 'save-description']) {
    // Enter saves the pattern (inside the options form it would otherwise submit a fracture)
    $(id).addEventListener('keydown', (e) => { if (e.key === 'Enter') { e.preventDefault(); confirmSave(); } });
  }
  $('show-level').addEventListener('change', () => state.viewer?.showLevel(Number($('show-level').value)));
  $('show-hulls').addEventListener('change', () => state.viewer?.setHullsVisible($('show-hulls').checked));

  $('options-form').addEventListener('submit', submit);
  $('cancel').addEventListener('click', cancel);

  $('explode').addEventListener('input', () => {
    const v = Number($('explode').value);
    $('explode-value').textContent = `${v}%`;
    state.viewer?.setExplode(v / 100);
  });
  $('show-interior').addEventListener('change', () => state.viewer?.setInteriorHighlight($('show-interior').checked));
  $('toggle-source').addEventListener('click', () => showSourceView(state.viewer?.view === 'pieces'));

  const key = api.getApiKey();
  if (key) {
    $('auth').hidden = false;
    $('auth-message').textContent = 'Using the API key saved in this browser.';
    $('api-key').value = key;
  }
  $('auth-form').addEventListener('submit', (e) => {
    e.preventDefault();
    const value = $('api-key').value.trim();
    api.setApiKey(value);
    $('api-key').removeAttribute('aria-invalid');
    $('auth-message').textContent = value ? 'API key saved in this browser.' : 'No API key set.';
    const retries = [...state.pendingAuthRetries.values()];
    state.pendingAuthRetries.clear();
    if (retries.length && value) { clearErrors(); for (const retry of retries) retry(); }
  });
  $('api-key-clear').addEventListener('click', () => {
    api.setApiKey('');
    $('api-key').value = '';
    $('auth-message').textContent = 'API key removed from this browser.';
  });

  applyMode();
  state.descReady = loadDescription();
  loadPatterns();
}

try {
  init();
} catch (err) {
  console.error(err);
  $('boot-error').textContent = `The page failed to start: ${err.message}`;
  $('boot-error').hidden = false;
}
