// The round-2 option controls: fracture levels, noisy cracks, collision shapes and a parametric
// pattern's params. Their fields are made from the service's option schema (options.js), so
// their labels, help, bounds and defaults are the engine's; each field carries the option path
// the service names in its errors (`levels.0.pieces`, `noise.amplitude`, `sites.params.rays`),
// where the page puts the message.

import { applyBounds, bounds, checkNumber, el, fillFields, readFields, renderFields } from './options.js';

const $ = (id) => document.getElementById(id);

/** The built-in pattern names that take params, with their model: 'brick' → 'BrickParams'. */
export function parametricPatterns(schema) {
  const p = schema?.prop('PatternSites', 'params');
  const refs = (schema?.model('PatternSites')?.properties?.params?.anyOf || [])
    .map((a) => (a.$ref || '').split('/').pop()).filter(Boolean);
  const out = {};
  for (const ref of refs) {
    const name = ref.replace(/Params$/, '').toLowerCase();
    if (p && name) out[name] = ref;
  }
  return out;
}

export class Controls {
  /** @param {{onChange?: () => void}} hooks */
  constructor(hooks = {}) {
    this.hooks = hooks;
    this.desc = null;
    this.levelCount = 0;
    this.paramsModel = null;
    $('level-add').addEventListener('click', () => { this.addLevel(); this._changed(); });
    $('noise-on').addEventListener('change', () => {
      $('noise-fields').hidden = !$('noise-on').checked;
      if ($('noise-on').checked) $('noise-fields').querySelector('input')?.focus();
      this._changed();
    });
  }

  _changed() { this.hooks.onChange?.(); }

  /** (Re)build the generated fields from the service's description of its options. */
  setDescription(desc) {
    const keep = this.desc ? this.read([]) : null;
    this.desc = desc;
    const { schema, defaults, limits } = desc;
    const noiseModel = schema?.refOf('FractureOptions', 'noise');
    const collisionModel = schema?.refOf('FractureOptions', 'collision');
    $('noise-fields').replaceChildren();
    $('collision-fields').replaceChildren();
    $('noise').hidden = !noiseModel;
    $('collision').hidden = !collisionModel;
    if (noiseModel) {
      renderFields($('noise-fields'), schema, noiseModel, 'noise', { values: keep?.noise || defaults.noise || {} });
      if (keep) $('noise-on').checked = !!keep.noise;
      else $('noise-on').checked = !!defaults.noise;
      $('noise-fields').hidden = !$('noise-on').checked;
    }
    if (collisionModel) {
      renderFields($('collision-fields'), schema, collisionModel, 'collision', {
        values: keep?.collision || defaults.collision || {}, labels: { mode: 'Shape' },
      });
      const modeSelect = $('collision-fields').querySelector('[data-field="collision.mode"] select');
      modeSelect?.addEventListener('change', () => this._collisionMode());
      this._collisionMode();
    }
    this.maxLevels = limits.max_levels ?? 0;
    this.maxLevelPieces = limits.max_pieces;
    const levels = keep?.levels || defaults.levels || [];
    $('levels-list').replaceChildren();
    this.levelCount = 0;
    for (const level of levels.slice(0, this.maxLevels)) this.addLevel(level.pieces);
    $('levels').hidden = !this.maxLevels;
    $('levels-help').textContent = `Each piece is fractured again into smaller ones: up to ${this.maxLevels} more level${this.maxLevels === 1 ? '' : 's'}.`;
    this._levelButtons();
  }

  _collisionMode() {
    const box = $('collision-fields');
    const mode = box.querySelector('[data-field="collision.mode"] select')?.value;
    const vertices = box.querySelector('[data-field="collision.max_vertices"]');
    const hulls = box.querySelector('[data-field="collision.max_hulls"]');
    if (vertices) vertices.hidden = mode === 'none';
    if (hulls) hulls.hidden = mode !== 'decompose';
    this._changed();
  }

  // ------------------------------------------------------------ levels

  _levelBounds() {
    const p = this.desc?.schema?.prop('LevelOptions', 'pieces');
    const b = p ? bounds(p) : { integer: true, min: 2 };
    if (this.maxLevelPieces != null) b.max = b.max != null ? Math.min(b.max, this.maxLevelPieces) : this.maxLevelPieces;
    return b;
  }

  addLevel(pieces) {
    if (this.levelCount >= this.maxLevels) return;
    const i = this.levelCount;
    this.levelCount += 1;
    const id = `level-${i}-pieces`;
    const input = el('input', { id, type: 'number', inputmode: 'numeric', 'aria-describedby': `${id}-error` });
    applyBounds(input, this._levelBounds());
    const dflt = this.desc?.schema?.prop('LevelOptions', 'pieces')?.default ?? 8;
    input.value = String(pieces ?? dflt);
    input.addEventListener('input', () => this._changed());
    const remove = el('button', {
      type: 'button', class: 'secondary small', 'aria-label': `Remove level ${i + 2}`,
      onclick: () => this.removeLevel(i),
    }, 'Remove');
    const row = el('li', { class: 'level-row', dataset: { field: `levels.${i}` } },
      el('div', { class: 'field', dataset: { field: `levels.${i}.pieces` } },
        el('label', { for: id }, `Level ${i + 2}: pieces in each piece`), input,
        el('p', { id: `${id}-error`, class: 'field-error', hidden: true })),
      remove);
    $('levels-list').append(row);
    this._levelButtons();
    return input;
  }

  removeLevel(i) {
    const values = this._levelValues().filter((_, j) => j !== i);
    $('levels-list').replaceChildren();
    this.levelCount = 0;
    for (const v of values) this.addLevel(v);
    this._levelButtons();
    (i < this.levelCount ? $(`level-${i}-pieces`) : $('level-add')).focus();
    this._changed();
  }

  _levelValues() {
    return Array.from({ length: this.levelCount }, (_, i) => $(`level-${i}-pieces`).value);
  }

  _levelButtons() {
    const full = this.levelCount >= this.maxLevels;
    $('level-add').disabled = full;
    $('level-add').textContent = full ? `At most ${this.maxLevels} more level${this.maxLevels === 1 ? '' : 's'}` : 'Add a level';
  }

  // ------------------------------------------------------------ a pattern's params

  /** Fields for the params of built-in pattern `name`, or none when it takes none. */
  setPattern(name) {
    const schema = this.desc?.schema;
    const model = parametricPatterns(schema)[name] || null;
    if (model === this.paramsModel && model) return;
    this.paramsModel = model;
    const box = $('pattern-params');
    box.replaceChildren();
    box.hidden = !model;
    if (model) {
      box.append(el('p', { class: 'help params-title' }, `Parameters of “${name}” (empty: the engine’s default)`));
      renderFields(box, schema, model, 'sites.params');
      for (const input of box.querySelectorAll('input, select')) input.addEventListener('input', () => this._changed());
    }
  }

  /** Fill the params' empty fields with the engine's effective values (the preview answers them). */
  fillParams(values) {
    fillFields($('pattern-params'), values);
  }

  readParams(errors) {
    if (!this.paramsModel) return null;
    return readFields($('pattern-params'), this.desc.schema, this.paramsModel, 'sites.params', errors);
  }

  // ------------------------------------------------------------ reading

  /** {levels, noise, collision} for the request; problems pushed to `errors` as {field, message}. */
  read(errors) {
    const out = {};
    const schema = this.desc?.schema;
    const b = this._levelBounds();
    out.levels = this._levelValues().map((raw, i) => {
      const v = Number(String(raw).trim() === '' ? NaN : raw);
      const problem = checkNumber(v, b);
      if (problem) errors.push({ field: `levels.${i}.pieces`, message: problem });
      return { pieces: v };
    });
    const noiseModel = schema?.refOf('FractureOptions', 'noise');
    out.noise = noiseModel && $('noise-on').checked ? readFields($('noise-fields'), schema, noiseModel, 'noise', errors) : null;
    if (out.noise && !(out.noise.amplitude > 0) && !errors.some((e) => e.field === 'noise.amplitude')) {
      // the engine's amplitude 0 is flat cracks: "noisy" needs one above it
      errors.push({ field: 'noise.amplitude', message: 'At 0 the cracks stay flat: give an amplitude above 0, or turn noisy cracks off.' });
    }
    const collisionModel = schema?.refOf('FractureOptions', 'collision');
    if (collisionModel) out.collision = readFields($('collision-fields'), schema, collisionModel, 'collision', errors);
    return out;
  }
}
