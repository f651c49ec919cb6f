// The options as the service describes them, and form fields made from that description.
//
// GET /v1/options answers the engine's JSON schema of FractureOptions, its defaults and this
// server's limits: the page takes its inputs' bounds, defaults and help from there, and builds the
// fields of the nested option models (noise, collision, a pattern's params) from the schema, so a
// new or changed option needs no page change. When the route is missing (an older service) the
// page keeps working on BUILTIN and says so; the schema then comes from /openapi.json, which the
// service generates from the same model. tests/web/test_page_modules.py holds BUILTIN to
// fracture.options, so that the fallback cannot drift from the engine.

import * as api from './api.js';

/** What the page assumes without GET /v1/options: the engine's defaults and its model's bounds. */
export const BUILTIN = {
  defaults: {
    pieces: 16, seed: 0, gap: 0, min_piece_volume: 1e-6, simplify: null, density: 1000, repair: false,
    levels: [], noise: null, collision: { mode: 'hull', max_vertices: 64, max_hulls: 8 },
  },
  limits: { max_pieces: 1000, max_levels: 3, max_saved_pattern_sites: 1000, max_triangles: null, max_upload_bytes: null },
};

/** Read-only access to a JSON schema with its definitions ($defs, or OpenAPI's components). */
export class OptionSchema {
  constructor(root, defs) {
    this.root = root;
    this.defs = defs || root?.$defs || {};
  }

  deref(node) {
    let n = node;
    for (let i = 0; n && n.$ref && i < 16; i += 1) n = this.defs[n.$ref.split('/').pop()];
    return n || null;
  }

  /** A model by name ('FractureOptions', 'NoiseOptions', …), or null. */
  model(name) {
    if (name === 'FractureOptions' && this.root?.properties) return this.root;
    return this.defs[name] || null;
  }

  /**
   * A property of a model as one flat object: a reference followed, `X | None` unwrapped
   * (`nullable: true`), the property's own title, description and default kept.
   */
  prop(modelName, key) {
    const raw = this.model(modelName)?.properties?.[key];
    if (!raw) return null;
    let inner = raw;
    let nullable = false;
    const alts = raw.anyOf || raw.oneOf;
    if (alts) {
      const real = alts.filter((a) => a.type !== 'null');
      nullable = real.length < alts.length;
      if (real.length === 1) inner = real[0];
    }
    const target = this.deref(inner) || inner;
    const ref = (inner.$ref || '').split('/').pop() || null;
    const { anyOf, oneOf, $ref, ...own } = raw;
    return { ...target, ...own, nullable, ref };
  }

  /** The model name a property refers to (FractureOptions.noise → 'NoiseOptions'). */
  refOf(modelName, key) {
    return this.prop(modelName, key)?.ref || null;
  }
}

/** {min, max, minExclusive, maxExclusive, integer} of a number property (or an array's items). */
export function bounds(p) {
  if (!p) return {};
  const src = p.type === 'array' && p.items ? { ...p.items } : p;
  const b = { integer: src.type === 'integer' };
  if (src.exclusiveMinimum != null) { b.min = src.exclusiveMinimum; b.minExclusive = true; } else if (src.minimum != null) b.min = src.minimum;
  if (src.exclusiveMaximum != null) { b.max = src.exclusiveMaximum; b.maxExclusive = true; } else if (src.maximum != null) b.max = src.maximum;
  return b;
}

/** Check one number against bounds: the message for a person, or '' when it is fine. */
export function checkNumber(v, b = {}) {
  if (!Number.isFinite(v)) return 'Enter a number.';
  if (b.integer && !Number.isInteger(v)) return 'Enter a whole number.';
  if (b.min != null && (b.minExclusive ? v <= b.min : v < b.min)) return `Must be ${b.minExclusive ? 'greater than' : 'at least'} ${b.min}.`;
  if (b.max != null && (b.maxExclusive ? v >= b.max : v > b.max)) return `Must be ${b.maxExclusive ? 'less than' : 'at most'} ${b.max}.`;
  return '';
}

/** Put bounds on an <input type=number> (what the browser's own stepper and validity use). */
export function applyBounds(input, b) {
  input.step = b.integer ? '1' : 'any';
  if (b.min != null) input.min = String(b.min); else input.removeAttribute('min');
  if (b.max != null) input.max = String(b.max); else input.removeAttribute('max');
}

/**
 * The service's description of its options: {schema, defaults, limits, source, note}. `source` is
 * 'service' (GET /v1/options), or 'builtin' when the route is missing; then `note` says so.
 */
export async function loadOptionsDescription() {
  try {
    const d = await api.getJson('/v1/options');
    if (!d || typeof d !== 'object' || !d.schema) throw new Error('GET /v1/options answered no schema');
    return {
      schema: new OptionSchema(d.schema),
      defaults: { ...BUILTIN.defaults, ...(d.defaults || {}) },
      limits: { ...BUILTIN.limits, ...(d.limits || {}) },
      source: 'service',
      note: '',
    };
  } catch (err) {
    if (err instanceof api.ApiError && err.status === 401) throw err;
    let schema = null;
    try {
      const doc = await api.getJson('/openapi.json');
      const defs = doc?.components?.schemas;
      if (defs?.FractureOptions) schema = new OptionSchema(defs.FractureOptions, defs);
    } catch { /* no schema either: the generated fields stay hidden */ }
    const why = err instanceof api.ApiError ? `answered ${err.status || 'no response'}` : String(err.message || err);
    return {
      schema,
      defaults: { ...BUILTIN.defaults },
      limits: { ...BUILTIN.limits },
      source: 'builtin',
      note: `This server does not describe its options (GET /v1/options ${why}): the page uses its own defaults and `
        + 'limits, and the server checks the options when you submit.',
    };
  }
}

// ---------------------------------------------------------------- generated fields

const idOf = (path) => `f-${path.replace(/[^a-zA-Z0-9]+/g, '-')}`;
const AXES = ['x', 'y', 'z', 'w'];
const sentenceCase = (t) => (t ? t[0].toUpperCase() + t.slice(1) : t);

/** An element with attributes (`class`, `dataset`, `on…` listeners, the rest as attributes) and children. */
export function el(tag, props = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === 'class') e.className = v;
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children) if (c != null) e.append(c);
  return e;
}

/** What kind of control a property gets, or null for one the page leaves to the engine's default. */
export function fieldKind(p) {
  if (!p) return null;
  if (p.enum || p.const !== undefined) return 'choice';
  if (p.type === 'boolean') return 'check';
  if (p.type === 'integer' || p.type === 'number') return 'number';
  if (p.type === 'array' && ['number', 'integer'].includes(p.items?.type) && p.minItems === p.maxItems && p.minItems <= 4) return 'vector';
  return null;
}

/**
 * Fields for the properties of `modelName` under option path `path` (e.g. 'noise'), appended to
 * `container`. `values` fills them (else the schema's defaults; a property whose default the
 * schema does not give stays empty, which means "the engine's default"). `labels` overrides titles.
 */
export function renderFields(container, schema, modelName, path, { values = {}, skip = [], labels = {} } = {}) {
  const model = schema?.model(modelName);
  if (!model) return [];
  const made = [];
  for (const key of Object.keys(model.properties || {})) {
    if (skip.includes(key)) continue;
    const p = schema.prop(modelName, key);
    const kind = fieldKind(p);
    if (!kind) continue;
    const full = `${path}.${key}`;
    const id = idOf(full);
    const title = labels[key] || p.title || key;
    const help = p.description ? el('p', { class: 'help', id: `${id}-help` }, sentenceCase(p.description)) : null;
    const error = el('p', { class: 'field-error', id: `${id}-error`, hidden: true });
    const describedBy = [help && `${id}-help`, `${id}-error`].filter(Boolean).join(' ');
    const value = values[key] !== undefined ? values[key] : p.default;
    let box;
    if (kind === 'number') {
      const input = el('input', { id, type: 'number', inputmode: p.type === 'integer' ? 'numeric' : 'decimal', 'aria-describedby': describedBy, dataset: { key } });
      applyBounds(input, bounds(p));
      if (value != null) input.value = String(value);
      box = el('div', { class: 'field', dataset: { field: full } }, el('label', { for: id }, title), input, help, error);
    } else if (kind === 'check') {
      const input = el('input', { id, type: 'checkbox', 'aria-describedby': describedBy, dataset: { key } });
      input.checked = !!value;
      box = el('div', { class: 'field', dataset: { field: full } }, el('label', { class: 'check' }, input, ` ${title}`), help, error);
    } else if (kind === 'choice') {
      const choices = p.enum || [p.const];
      const select = el('select', { id, 'aria-describedby': describedBy, dataset: { key } },
        ...choices.map((c) => el('option', { value: String(c) }, String(c))));
      if (value != null) select.value = String(value);
      box = el('div', { class: 'field', dataset: { field: full } }, el('label', { for: id }, title), select, help, error);
    } else {
      const n = p.minItems;
      const b = bounds(p);
      const inputs = Array.from({ length: n }, (_, i) => {
        const input = el('input', { id: i ? `${id}-${i}` : id, type: 'number', inputmode: 'decimal', dataset: { key, index: String(i) } });
        applyBounds(input, b);
        if (Array.isArray(value) && value[i] != null) input.value = String(value[i]);
        return el('label', {}, `${AXES[i]} `, input);
      });
      box = el('fieldset', { class: 'field point', dataset: { field: full }, 'aria-describedby': describedBy },
        el('legend', {}, title), el('div', { class: n === 4 ? 'xyz xyzw' : 'xyz' }, ...inputs), help, error);
    }
    container.append(box);
    made.push(box);
  }
  return made;
}

/**
 * The values of fields made by renderFields: an object of the filled ones (empty ones are left out,
 * so the engine's defaults apply), with {field, message} problems pushed to `errors`.
 */
export function readFields(container, schema, modelName, path, errors) {
  const out = {};
  for (const box of container.querySelectorAll(':scope > [data-field]')) {
    const full = box.dataset.field;
    const key = full.slice(path.length + 1);
    const p = schema.prop(modelName, key);
    const kind = fieldKind(p);
    if (kind === 'check') { out[key] = box.querySelector('input').checked; continue; }
    if (kind === 'choice') { out[key] = box.querySelector('select').value; continue; }
    const b = bounds(p);
    const inputs = [...box.querySelectorAll('input')];
    const raw = inputs.map((i) => i.value.trim());
    if (raw.every((r) => r === '')) continue;
    if (raw.some((r) => r === '')) { errors.push({ field: full, message: `Give all ${raw.length} values, or none for the default.` }); continue; }
    const nums = raw.map(Number);
    const bad = nums.map((v) => checkNumber(v, b)).find(Boolean);
    if (bad) { errors.push({ field: full, message: bad }); continue; }
    out[key] = kind === 'vector' ? nums : nums[0];
  }
  return out;
}

/** Fill fields made by renderFields from `values` (e.g. the engine's effective params). */
export function fillFields(container, values) {
  for (const box of container.querySelectorAll(':scope > [data-field]')) {
    const key = box.dataset.field.split('.').pop();
    const v = values?.[key];
    if (v === undefined || v === null) continue;
    const inputs = [...box.querySelectorAll('input, select')];
    if (inputs[0]?.type === 'checkbox') inputs[0].checked = !!v;
    else if (Array.isArray(v)) inputs.forEach((input, i) => { if (v[i] != null && input.value.trim() === '') input.value = String(v[i]); });
    else if (inputs[0] && inputs[0].value.trim() === '') inputs[0].value = String(v);
  }
}
