// The HTTP API as the page uses it: fetch with the API key, problem+json turned into ApiError,
// job progress from the SSE stream (read with fetch so the Authorization header goes along),
// falling back to polling the job resource.

const KEY_STORAGE = 'fracture.apiKey';
const TERMINAL = new Set(['succeeded', 'failed', 'cancelled']);
const POLL_MS = 500;

export function getApiKey() {
  try { return localStorage.getItem(KEY_STORAGE) || ''; } catch { return ''; }
}

export function setApiKey(key) {
  try {
    if (key) localStorage.setItem(KEY_STORAGE, key);
    else localStorage.removeItem(KEY_STORAGE);
  } catch { /* storage disabled: the key lives for this page only */ }
  sessionKey = key;
}

let sessionKey = getApiKey();

export const isTerminal = (job) => TERMINAL.has(job?.status);

/** An API failure: `problem` is the problem+json body (or one made up for a network error). */
export class ApiError extends Error {
  constructor(problem, response = null) {
    super(problem.detail || problem.title || `HTTP ${problem.status}`);
    this.name = 'ApiError';
    this.problem = problem;
    this.status = problem.status ?? response?.status ?? 0;
    this.code = problem.code || codeFromType(problem.type) || '';
    this.retryAfter = parseRetryAfter(response?.headers.get('Retry-After')) ?? problem.retry_after ?? null;
  }
}

export function codeFromType(type) {
  if (!type || typeof type !== 'string') return '';
  const m = type.match(/\/problems\/([\w-]+)\/?$/);
  return m ? m[1] : '';
}

/** Seconds to wait, from a Retry-After header (delta-seconds or an HTTP date). */
export function parseRetryAfter(value) {
  if (value == null || value === '') return null;
  if (/^\d+$/.test(value.trim())) return Number(value.trim());
  const when = Date.parse(value);
  return Number.isNaN(when) ? null : Math.max(0, Math.round((when - Date.now()) / 1000));
}

function authHeaders(extra = {}) {
  const headers = new Headers(extra);
  if (sessionKey) headers.set('Authorization', `Bearer ${sessionKey}`);
  return headers;
}

async function problemFrom(response) {
  let body = null;
  const type = response.headers.get('Content-Type') || '';
  try {
    if (type.includes('json')) body = await response.json();
    else {
      const text = await response.text();
      body = { title: response.statusText || `HTTP ${response.status}`, detail: text.slice(0, 300) };
    }
  } catch {
    body = { title: response.statusText || `HTTP ${response.status}` };
  }
  if (!body || typeof body !== 'object') body = { detail: String(body) };
  // FastAPI's own errors come as {"detail": ...}; keep them readable.
  if (body.detail && typeof body.detail !== 'string') body.detail = JSON.stringify(body.detail);
  body.status = body.status ?? response.status;
  return new ApiError(body, response);
}

/** fetch() with the API key; non-2xx (except 304) becomes an ApiError. */
export async function request(url, { method = 'GET', body, headers, signal } = {}) {
  let response;
  try {
    response = await fetch(url, { method, body, headers: authHeaders(headers), signal, cache: 'no-store' });
  } catch (err) {
    if (err.name === 'AbortError') throw err;
    throw new ApiError({ code: 'network', title: 'The server cannot be reached', detail: String(err.message || err), status: 0 });
  }
  if (!response.ok && response.status !== 304) throw await problemFrom(response);
  return response;
}

export async function getJson(url, opts) {
  return (await request(url, { ...opts, headers: { Accept: 'application/json' } })).json();
}

export async function getArrayBuffer(url, opts) {
  return (await request(url, opts)).arrayBuffer();
}

export async function getBlob(url, opts) {
  return (await request(url, opts)).blob();
}

/** Built-in and saved patterns (`GET /v1/patterns`); a saved one is used by its `id`. */
export async function listPatterns() {
  const data = await getJson('/v1/patterns');
  const list = Array.isArray(data) ? data : (data.patterns || data.items || data.data || []);
  return list.map((p) => (typeof p === 'string' ? { name: p } : p)).filter((p) => p && (p.name || p.id));
}

/** A saved pattern with its sites (unit frame). */
export async function getPattern(id) {
  return getJson(`/v1/patterns/${encodeURIComponent(id)}`);
}

/** Save a pattern (`POST /v1/patterns`, a SavedPattern): resolves to the stored pattern with its id. */
export async function savePattern(pattern) {
  const response = await request('/v1/patterns', {
    method: 'POST', body: JSON.stringify(pattern), headers: { Accept: 'application/json', 'Content-Type': 'application/json' },
  });
  return response.json();
}

/**
 * What the page previews of a built-in pattern (its own route, the engine's generators): a site
 * pattern's sites in its unit frame, or a directly built one's faces between cells (world units)
 * placed by `placement` {point, scale, rotation} over `box` {min, max}.
 */
export async function patternPreview(name, params, seed, placement, box) {
  const q = new URLSearchParams({ name, seed: String(seed) });
  if (params) q.set('params', JSON.stringify(params));
  if (placement) {
    q.set('point', placement.point.join(','));
    q.set('scale', String(placement.scale));
    q.set('rotation', placement.rotation.join(','));
  }
  if (box) q.set('box', [...box.min, ...box.max].join(','));
  return getJson(`/web/pattern-preview?${q}`);
}

/**
 * multipart/form-data with the `options` JSON and the `mesh` file. Built by hand instead of with
 * FormData so that the body is plain bytes: browsers hide file parts of a FormData body from
 * DevTools, and the browser tests read the options from the request itself.
 */
export async function multipartBody(file, options) {
  const rnd = crypto.getRandomValues(new Uint8Array(12));
  const boundary = `----fracture${Array.from(rnd, (b) => b.toString(16).padStart(2, '0')).join('')}`;
  const name = (file.name || 'mesh').replace(/[\r\n]/g, ' ').replace(/"/g, '%22');
  const enc = new TextEncoder();
  const head = enc.encode(
    `--${boundary}\r\nContent-Disposition: form-data; name="options"\r\nContent-Type: application/json\r\n\r\n`
    + `${JSON.stringify(options)}\r\n`
    + `--${boundary}\r\nContent-Disposition: form-data; name="mesh"; filename="${name}"\r\n`
    + `Content-Type: ${file.type || 'application/octet-stream'}\r\n\r\n`,
  );
  const data = new Uint8Array(await file.arrayBuffer());
  const tail = enc.encode(`\r\n--${boundary}--\r\n`);
  const body = new Uint8Array(head.length + data.length + tail.length);
  body.set(head, 0);
  body.set(data, head.length);
  body.set(tail, head.length + data.length);
  return { body, contentType: `multipart/form-data; boundary=${boundary}` };
}

/** POST the mesh and options; resolves to the job resource (202 queued/running, 200 cached). */
export async function submitJob(file, options, { signal } = {}) {
  const { body, contentType } = await multipartBody(file, options);
  const response = await request('/v1/fractures', {
    method: 'POST', body, signal, headers: { Accept: 'application/json', 'Content-Type': contentType },
  });
  const job = await response.json();
  job.links = job.links || {};
  if (!job.links.self) job.links.self = response.headers.get('Location') || `/v1/fractures/${job.id}`;
  return job;
}

export async function cancelJob(job) {
  const response = await request(job.links.self, { method: 'DELETE', headers: { Accept: 'application/json' } });
  if (response.status === 204) return null;
  try { return await response.json(); } catch { return null; }
}

export const jobLink = (job, name) => job.links?.[name] || `/v1/fractures/${job.id}/${{
  result: 'result', manifest: 'manifest', preview: 'preview.png', scene: 'scene.glb', events: 'events',
}[name]}`;

function sleep(ms, signal) {
  return new Promise((resolve, reject) => {
    const t = setTimeout(resolve, ms);
    signal?.addEventListener('abort', () => { clearTimeout(t); reject(new DOMException('aborted', 'AbortError')); }, { once: true });
  });
}

/** Parse a text/event-stream body, calling onEvent(name, data) for each event. */
async function readEventStream(response, onEvent, signal) {
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = '';
  const abort = () => reader.cancel().catch(() => {});
  signal?.addEventListener('abort', abort, { once: true });
  try {
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      buffer += decoder.decode(value, { stream: true });
      let cut;
      while ((cut = buffer.search(/\r?\n\r?\n/)) >= 0) {
        const block = buffer.slice(0, cut);
        buffer = buffer.slice(cut).replace(/^\r?\n\r?\n/, '');
        let name = 'message';
        const data = [];
        for (const line of block.split(/\r?\n/)) {
          if (!line || line.startsWith(':')) continue;
          const i = line.indexOf(':');
          const field = i < 0 ? line : line.slice(0, i);
          const val = i < 0 ? '' : line.slice(i + 1).replace(/^ /, '');
          if (field === 'event') name = val;
          else if (field === 'data') data.push(val);
        }
        if (data.length && onEvent(name, data.join('\n')) === false) return;
      }
    }
  } finally {
    signal?.removeEventListener('abort', abort);
  }
}

/**
 * Follow a job until it is terminal, calling onUpdate(job) on each change. Uses the SSE stream;
 * when that is unavailable or ends early, polls the job resource. Resolves to the final job.
 */
export async function watchJob(job, onUpdate, { signal, onTransport } = {}) {
  if (isTerminal(job)) return job;
  let last = job;
  try {
    const response = await request(jobLink(job, 'events'), { signal, headers: { Accept: 'text/event-stream' } });
    if (response.body && (response.headers.get('Content-Type') || '').includes('text/event-stream')) {
      onTransport?.('sse');
      await readEventStream(response, (name, data) => {
        let parsed;
        try { parsed = JSON.parse(data); } catch { return true; }
        if (parsed && parsed.id && parsed.status) {
          last = { ...last, ...parsed };
          onUpdate(last);
        }
        return !(name === 'done' || isTerminal(last));
      }, signal);
    }
  } catch (err) {
    if (err.name === 'AbortError') throw err;
    // A 401 must reach the user; anything else (404 for the stream, a proxy cutting it) is
    // survivable by polling.
    if (err instanceof ApiError && err.status === 401) throw err;
  }
  if (isTerminal(last)) return last;
  // The stream is unavailable or ended early: poll the job resource.
  onTransport?.('poll');
  for (;;) {
    const fresh = await getJson(last.links?.self || `/v1/fractures/${last.id}`, { signal });
    fresh.links = { ...last.links, ...fresh.links };
    if (fresh.status !== last.status || fresh.progress !== last.progress || fresh.stage !== last.stage) onUpdate(fresh);
    last = fresh;
    if (isTerminal(fresh)) return fresh;
    await sleep(POLL_MS, signal);
  }
}
