// Turns an API problem (RFC 9457 body + HTTP status) into a message for a person, and says
// which part of the page caused it: the file, an option field, the submit (server busy), the
// API key, or the job itself.

const plural = (n, one, many = `${one}s`) => `${n} ${n === 1 ? one : many}`;
const num = (v) => (typeof v === 'number' ? v.toLocaleString('en-US') : v);

/** glTF extensions the engine cannot decode, by what exporters call them. */
const EXTENSIONS = {
  KHR_draco_mesh_compression: 'Draco mesh compression',
  EXT_meshopt_compression: 'meshopt compression',
  KHR_meshopt_compression: 'meshopt compression',
  KHR_texture_basisu: 'KTX2 (Basis Universal) textures',
};

const REPAIR_HINT = 'Turn on “Repair mesh” under Advanced options and submit again, or close the mesh in your modelling tool.';

const SITE_MODES = ['uniform', 'impact', 'explicit', 'pattern'];
/** Options whose fields the page makes from the schema, each under its own path (noise.amplitude). */
const NESTED = ['noise', 'collision', 'output', 'interior'];

/**
 * Option-field paths from the engine ("sites.impact.radius", "sites.pattern.params.rays",
 * "levels.1.pieces") → field keys of the form: the page's own names for the hand-made inputs
 * (sites.radius, sites.pattern-point), the option path itself for generated fields.
 */
export function fieldKey(path, mode) {
  const parts = String(path || '').split('.').filter((p) => p && p !== 'body' && p !== 'options');
  // pydantic puts the union tag into the location: sites.impact.radius, levels.0.sites.impact.radius
  for (let i = 0; i + 1 < parts.length; i += 1) if (parts[i] === 'sites' && SITE_MODES.includes(parts[i + 1])) parts.splice(i + 1, 1);
  if (parts[0] === 'levels' && /^\d+$/.test(parts[1] || '')) return parts.slice(0, 3).join('.');
  if (parts[0] === 'sites' && parts[1] === 'params') return parts.slice(0, 3).filter((p) => !/^\d+$/.test(p)).join('.');
  while (parts.length && /^\d+$/.test(parts[parts.length - 1])) parts.pop();
  if (parts[0] === 'simplify') return 'simplify';
  if (NESTED.includes(parts[0])) return parts.slice(0, 2).join('.');
  if (parts[0] === 'sites' && parts[1] === 'point' && mode === 'pattern') return 'sites.pattern-point';
  if (parts[0] === 'sites' && parts.length > 1) return `sites.${parts[1]}`;
  return parts[0] || '';
}

/**
 * @returns {{target: 'file'|'options'|'submit'|'auth'|'job', title: string, message: string,
 *            detail: string, fields: {field: string, message: string}[], retryAfter: number|null,
 *            action: 'repair'|null, code: string}}
 */
export function describeProblem(problem, { status = problem?.status, retryAfter = null, mode } = {}) {
  const p = problem || {};
  const d = { ...(p.details || {}), ...p };
  const code = p.code || codeFromType(p.type) || '';
  const out = {
    code, target: 'job', title: p.title || 'Request failed', message: '', detail: p.detail || '',
    fields: [], retryAfter: retryAfter ?? p.retry_after ?? null, action: null,
  };
  switch (code) {
    case 'mesh-not-closed': {
      out.target = 'file';
      const holes = d.holes ?? null;
      const edges = d.boundary_edges ?? null;
      out.title = 'The mesh is not closed';
      out.message = holes != null
        ? `The mesh is not closed: it has ${plural(holes, 'hole')}${edges != null ? ` (${plural(num(edges), 'open edge')})` : ''}. ${REPAIR_HINT}`
        : `The mesh is not closed (it has holes). ${REPAIR_HINT}`;
      out.action = 'repair';
      out.covered = holes != null;
      break;
    }
    case 'mesh-not-manifold':
      out.target = 'file';
      out.title = 'The mesh is not manifold';
      out.message = `The mesh is not manifold${d.nonmanifold_edges != null ? `: ${plural(num(d.nonmanifold_edges), 'edge')} ${d.nonmanifold_edges === 1 ? 'is' : 'are'} shared by more than two faces` : ''}. ${REPAIR_HINT}`;
      out.action = 'repair';
      out.covered = d.nonmanifold_edges != null;
      break;
    case 'mesh-inside-out':
      out.target = 'file';
      out.title = 'The mesh is inside out';
      out.message = `The mesh is inside out: its faces point inwards. ${REPAIR_HINT}`;
      out.action = 'repair';
      break;
    case 'zero-volume':
      out.target = 'file';
      out.title = 'The mesh has no volume';
      out.message = 'The mesh encloses no volume: it is flat or empty. Fracture needs a closed solid.';
      break;
    case 'mesh-self-intersecting': {
      out.target = 'file';
      const holes = d.crossing_holes ?? null;
      out.title = 'Repair could not make a solid';
      out.message = `Repair could not close the mesh: ${holes != null ? `${plural(num(holes), 'hole')} ${holes === 1 ? 'has' : 'have'}` : 'some holes have'} part of the mesh passing through ${holes === 1 ? 'it' : 'them'}, so filling ${holes === 1 ? 'it' : 'them'} would make the mesh intersect itself. Close ${holes === 1 ? 'that hole' : 'those holes'} in your modelling tool.`;
      out.covered = holes != null;
      break;
    }
    case 'non-finite-coordinates':
      out.target = 'file';
      out.title = 'Invalid coordinates';
      out.message = `The mesh has ${d.count != null ? plural(num(d.count), 'coordinate') : 'coordinates'} that are not finite numbers (NaN or infinity).`;
      out.covered = d.count != null;
      break;
    case 'too-large': {
      out.target = 'file';
      out.title = 'The mesh is too large';
      const tri = d.triangles ?? d.count;
      const limit = d.limit ?? d.max_triangles;
      out.message = `The mesh is too large${tri != null ? `: ${num(tri)} triangles` : ''}${limit != null ? `, the limit is ${num(limit)}` : ''}. Simplify it before uploading.`;
      out.covered = tri != null && limit != null;
      break;
    }
    case 'payload-too-large': {
      out.target = 'file';
      out.title = 'The file is too large';
      const limit = d.limit ?? d.max_bytes ?? d.limit_bytes;
      out.message = `The file is too large to upload${limit != null ? ` (the limit is ${formatBytes(limit)})` : ''}.`;
      out.covered = limit != null;
      break;
    }
    case 'unsupported-format':
      out.target = 'file';
      out.title = 'Unsupported file type';
      out.message = 'This file type is not supported. Use GLB, glTF, a zip with a .gltf, OBJ, STL or PLY.';
      break;
    case 'unreadable-file':
      out.target = 'file';
      out.title = 'The file cannot be read';
      out.message = 'The file cannot be read: it looks damaged or is not what its name says.';
      break;
    case 'unsupported-feature': {
      out.target = 'file';
      out.title = 'Unsupported feature';
      const ext = d.extension || Object.keys(EXTENSIONS).find((e) => String(p.detail || '').includes(e));
      if (ext) {
        out.message = `The file uses ${EXTENSIONS[ext] || 'a glTF extension'} (${ext}), which the service cannot decode. Export it without ${EXTENSIONS[ext] ? 'it' : 'that extension'}.`;
        out.covered = true;
      } else {
        out.message = 'The file uses a feature the service cannot decode (for example Draco or meshopt compression). Export it without compression.';
      }
      break;
    }
    case 'no-mesh':
      out.target = 'file';
      out.title = 'No mesh in the file';
      out.message = 'The file holds no triangle mesh.';
      break;
    case 'invalid-options': {
      out.target = 'options';
      out.title = 'Some options are invalid';
      // A list of {field, message}, or one field at the top level with the sentence in `detail`.
      let errors = Array.isArray(d.errors) ? d.errors : [];
      if (!errors.length && d.field) {
        const prefix = `${d.field}: `;
        const text = String(p.detail || 'invalid');
        errors = [{ field: d.field, message: text.startsWith(prefix) ? text.slice(prefix.length) : text }];
      }
      // pydantic starts a validator's own message with "Value error, ": the message is the rest
      const text = (e) => String(e.message || e.msg || 'invalid').replace(/^Value error, /, '');
      out.fields = errors.map((e) => ({ field: fieldKey(e.field || e.loc, mode), path: e.field || '', message: text(e) }));
      out.message = errors.length
        ? `Some options are invalid: ${errors.map((e) => `${e.field || 'options'}: ${e.message || e.msg}`).join('; ')}.`
        : `The options are invalid${p.detail ? `: ${p.detail}` : '.'}`;
      out.covered = true;
      break;
    }
    case 'queue-full':
      out.target = 'submit';
      out.title = 'The server is busy';
      out.message = 'The server’s queue is full.';
      out.covered = true; // "the queue is full (N jobs waiting); retry later" says no more
      break;
    case 'service-unavailable':
      out.target = 'submit';
      out.title = 'The service is unavailable';
      out.message = 'The service cannot take jobs right now.';
      break;
    case 'unauthorized':
      out.target = 'auth';
      out.title = 'API key needed';
      out.message = 'This server needs an API key. Enter it below; it is kept in this browser.';
      out.covered = true;
      break;
    case 'not-found':
      out.title = 'Not found';
      out.message = 'The job is not known to the server (it may have been removed). Submit again.';
      break;
    case 'not-ready':
      out.title = 'Not ready';
      out.message = 'The result is not ready yet.';
      break;
    case 'job-timeout':
      out.title = 'Timed out';
      out.message = 'The job took too long and was stopped. Try fewer pieces or a simpler mesh.';
      break;
    case 'worker-crashed':
      out.title = 'Worker crashed';
      out.message = 'The worker running this job stopped unexpectedly. Try again; if it happens again, try fewer pieces or a simpler mesh.';
      break;
    case 'out-of-memory': {
      out.title = 'Out of memory';
      const mb = d.memory_limit_mb;
      out.message = mb != null
        ? `The job needed more memory than the server lets one job use (${num(mb)} MiB) and was stopped. Try fewer pieces or a smaller (simplified) mesh, or ask the server’s operator to raise the limit (FRACTURE_WORKER_MAX_MEMORY_MB).`
        : 'The job ran out of memory on the server and was stopped. Try fewer pieces or a smaller (simplified) mesh, or ask the server’s operator to raise the memory limit.';
      out.covered = true; // the server's sentence says the same (with the limit, shown here too)
      break;
    }
    case 'engine-error':
      out.title = 'Fracture failed';
      out.message = 'The fracture engine failed on this mesh.';
      break;
    case 'cancelled':
      out.title = 'Cancelled';
      out.message = 'The job was cancelled.';
      break;
    case 'network':
      out.target = 'submit';
      out.title = 'No connection';
      out.message = 'The server cannot be reached. Check the connection and try again.';
      break;
    default:
      if (status === 401) return describeProblem({ ...p, code: 'unauthorized' }, { status, retryAfter, mode });
      if (status === 413) return describeProblem({ ...p, code: 'payload-too-large' }, { status, retryAfter, mode });
      if (status === 415) return describeProblem({ ...p, code: 'unsupported-format' }, { status, retryAfter, mode });
      if (status === 429 || (status === 503 && out.retryAfter != null)) {
        return describeProblem({ ...p, code: 'queue-full' }, { status, retryAfter, mode });
      }
      out.message = p.detail || p.title || `The server answered ${status || 'with an error'}.`;
      out.detail = '';
  }
  if (out.target === 'submit' && out.retryAfter != null) {
    out.message += ` Try again in ${plural(out.retryAfter, 'second')}.`;
  } else if (out.target === 'submit' && code !== 'network') {
    out.message += ' Try again in a moment.';
  }
  // The server's own sentence adds the specifics (what is wrong in the file); keep it, unless
  // our message already has them (`covered`: built from the same fields) or says the same.
  const flat = (t) => t.toLowerCase().replace(/[^a-z0-9]+/g, ' ').trim();
  if (out.covered || (out.detail && flat(out.message).includes(flat(out.detail)))) out.detail = '';
  delete out.covered;
  return out;
}

export function codeFromType(type) {
  if (!type || typeof type !== 'string') return '';
  const m = type.match(/\/problems\/([\w-]+)\/?$/);
  return m ? m[1] : '';
}

export function formatBytes(n) {
  if (typeof n !== 'number') return String(n);
  const units = ['bytes', 'KB', 'MB', 'GB'];
  let i = 0;
  while (n >= 1024 && i < units.length - 1) { n /= 1024; i += 1; }
  return `${i ? n.toFixed(1) : n} ${units[i]}`;
}
