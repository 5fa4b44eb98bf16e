// causalnav dashboard: plain ES2020, no dependencies. Served at /ui/app.js.
'use strict';
(() => {
const TOKEN_KEY = 'causalnav.token';
const SVGNS = 'http://www.w3.org/2000/svg';
const TERMINAL = new Set(['succeeded', 'failed', 'cancelled']);
const ESTIMATORS = ['regression', 'ipw', 'dr'];
// Okabe–Ito without black (kept for the "unknown" mask), then three Tol colours.
const ACTION_COLOURS = ['#0072B2', '#E69F00', '#009E73', '#CC79A7', '#56B4E9', '#D55E00',
  '#F0E442', '#882255', '#44AA99', '#999933'];
const VIRIDIS = ['#440154', '#482878', '#3e4989', '#31688e', '#26828e', '#1f9e89', '#35b779',
  '#6ece58', '#b5de2b', '#fde725'];
const UNKNOWN_FILL = '#3a3a3a';
const CHANGED_FILL = '#D55E00';
const SAME_FILL = '#e4e4e4';
const errors = (window.causalnavErrors = window.causalnavErrors || []);
let mapMarked = false;
let routeCtl = null;
let uid = 0;
let navigated = false;

// --- errors
function pageError(msg) {
  errors.push(msg);
  const box = document.getElementById('page-error');
  if (!box) return;
  box.hidden = false;
  box.append(h('p', { text: msg }));
}
window.addEventListener('error', (e) => {
  pageError(`Error: ${e.message || (e.error && e.error.message) || 'unknown'}`);
});
window.addEventListener('unhandledrejection', (e) => {
  const r = e.reason;
  pageError(`Unhandled rejection: ${r && r.message ? r.message : String(r)}`);
});
const isAbort = (e) => e && e.name === 'AbortError';

// --- DOM helpers
function h(tag, attrs, ...kids) {
  const el = document.createElement(tag);
  if (attrs) {
    for (const [k, v] of Object.entries(attrs)) {
      if (v == null || v === false) continue;
      if (k === 'class') el.className = v;
      else if (k === 'text') el.textContent = v;
      else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
      else el.setAttribute(k, v === true ? '' : String(v));
    }
  }
  for (const kid of kids.flat()) {
    if (kid == null || kid === false) continue;
    el.append(kid instanceof Node ? kid : String(kid));
  }
  return el;
}
function sv(tag, attrs, parent) {
  const el = document.createElementNS(SVGNS, tag);
  if (attrs) for (const k in attrs) if (attrs[k] != null) el.setAttribute(k, String(attrs[k]));
  if (parent) parent.append(el);
  return el;
}
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' })[c]);
const enc = encodeURIComponent;
function selectEl(id, opts, selected) {
  const s = h('select', { id });
  for (const [v, l] of opts) s.append(h('option', { value: String(v), text: l }));
  if (selected != null) s.value = String(selected);
  return s;
}
function field(label, control, hint) {
  return h('div', { class: 'field' }, h('label', { for: control.id, text: label }), control,
    hint ? h('span', { class: 'hint', text: hint }) : null);
}
function numberInput(id, value, extra) {
  return h('input', Object.assign({ id, type: 'number', step: 'any', value: String(value), inputmode: 'decimal' }, extra));
}
function debounce(fn, ms) {
  let t = 0;
  return (...a) => { clearTimeout(t); t = setTimeout(() => fn(...a), ms); };
}
function sleep(ms, signal) {
  return new Promise((res) => {
    const t = setTimeout(res, ms);
    if (signal) signal.addEventListener('abort', () => { clearTimeout(t); res(); }, { once: true });
  });
}
const thead = (cols) => h('thead', null, h('tr', null, cols.map((x) => h('th', { scope: 'col', text: x }))));
const idLink = (kind, id) => h('a', { href: `#/${kind}/${enc(id)}`, class: 'mono', title: id, text: shortId(id) });
const panel = (title, ...kids) => h('section', { class: 'panel' }, h('h2', { text: title }), ...kids);
const swatch = (i) => h('span', { class: 'sw', style: `background:${actionColour(i)}`, 'aria-hidden': 'true' });
const fieldset = (title, kid) => h('fieldset', { class: 'at' }, h('legend', { text: title }), kid);
const td = (text, cls) => h('td', { class: cls, text });
function msg(text, cls) { return h('p', { class: `msg ${cls || ''}`.trim(), text }); }

// --- formatting
function fmt(v, sig = 4) {
  if (v === null || v === undefined) return '—';
  if (typeof v === 'boolean') return v ? 'yes' : 'no';
  if (typeof v !== 'number') return String(v);
  if (!Number.isFinite(v)) return '—';
  if (Number.isInteger(v) && Math.abs(v) < 1e7) return String(v);
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e7)) return v.toExponential(sig - 2).replace(/\.?0+e/, 'e').replace('e+', 'e');
  return String(Number(v.toPrecision(sig)));
}
const fmtList = (arr) => (Array.isArray(arr) ? arr.map((x) => fmt(x)).join(', ') : fmt(arr));
const pct = (p) => `${Math.round(Math.max(0, Math.min(1, Number(p) || 0)) * 100)}%`;
function fmtTime(s) {
  if (!s) return '—';
  const m = /^(\d{4}-\d\d-\d\d)T(\d\d:\d\d:\d\d)/.exec(s);
  return m ? `${m[1]} ${m[2]}` : String(s);
}
function fmtBytes(b) {
  if (b == null) return '—';
  const u = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
  let i = 0; let x = Number(b);
  while (x >= 1024 && i < u.length - 1) { x /= 1024; i++; }
  return `${i ? x.toPrecision(3) : x} ${u[i]}`;
}
function fmtDur(s) {
  if (s == null || !Number.isFinite(s)) return '—';
  if (s < 120) return `${fmt(s, 3)} s`;
  const m = Math.floor(s / 60);
  return `${m} min ${Math.round(s - m * 60)} s`;
}
function compact(v, max = 90) {
  if (v == null) return '—';
  const s = typeof v === 'string' ? v : JSON.stringify(v);
  return s.length > max ? `${s.slice(0, max - 1)}…` : s;
}
const shortId = (id) => (id && id.length > 12 ? id.slice(0, 8) : id || '—');
function cellText(v) {
  if (v == null || typeof v !== 'object') return fmt(v);
  if (Array.isArray(v) && v.every((x) => x == null || typeof x !== 'object')) return fmtList(v);
  return compact(v, 160);
}
const round6 = (v) => (Number.isFinite(v) ? Number(v.toPrecision(6)) : v);

// --- colour
function hexRgb(c) { const n = parseInt(c.slice(1), 16); return [n >> 16, (n >> 8) & 255, n & 255]; }
const VIR_RGB = VIRIDIS.map(hexRgb);
function viridis(t) {
  if (!Number.isFinite(t)) return UNKNOWN_FILL;
  t = Math.max(0, Math.min(1, t)) * (VIR_RGB.length - 1);
  const i = Math.min(Math.floor(t), VIR_RGB.length - 2); const f = t - i;
  const a = VIR_RGB[i]; const b = VIR_RGB[i + 1];
  const c = (k) => Math.round(a[k] + (b[k] - a[k]) * f).toString(16).padStart(2, '0');
  return `#${c(0)}${c(1)}${c(2)}`;
}
const actionColour = (i) => ACTION_COLOURS[((i % ACTION_COLOURS.length) + ACTION_COLOURS.length) % ACTION_COLOURS.length];
function seqScale(lo, hi) {
  const span = hi - lo;
  return (v) => (v == null || !Number.isFinite(v) ? UNKNOWN_FILL : viridis(span > 0 ? (v - lo) / span : 0.5));
}

// --- ticks
function niceTicks(lo, hi, n = 5) {
  if (!(Number.isFinite(lo) && Number.isFinite(hi))) return [];
  if (hi < lo) [lo, hi] = [hi, lo];
  if (hi === lo) return [lo];
  const raw = (hi - lo) / n; const mag = 10 ** Math.floor(Math.log10(raw)); const r = raw / mag;
  const step = (r < 1.5 ? 1 : r < 3 ? 2 : r < 7 ? 5 : 10) * mag;
  const out = [];
  for (let v = Math.ceil(lo / step - 1e-9) * step; v <= hi + step * 1e-9; v += step) out.push(Number(v.toPrecision(12)));
  return out;
}

// --- API
class ApiError extends Error {
  constructor(status, message, code) { super(message); this.status = status; this.code = code; }
}
function getToken() { try { return sessionStorage.getItem(TOKEN_KEY) || ''; } catch (_) { return ''; } }
function setToken(t) { try { if (t) sessionStorage.setItem(TOKEN_KEY, t); else sessionStorage.removeItem(TOKEN_KEY); } catch (_) { /* storage unavailable */ } }
function authHeaders(extra) {
  const hd = Object.assign({}, extra);
  const t = getToken();
  if (t) hd.Authorization = `Bearer ${t}`;
  return hd;
}
async function api(path, opts = {}) {
  const { method = 'GET', body, signal } = opts;
  const headers = authHeaders({ Accept: 'application/json' });
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  let res;
  try {
    res = await fetch(path, { method, headers, signal, cache: 'no-store',
      body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    if (isAbort(e)) throw e;
    throw new ApiError(0, `Could not reach the server (${e.message || e}).`);
  }
  let text = '';
  try { text = await res.text(); } catch (e) { if (isAbort(e)) throw e; throw new ApiError(0, 'The connection broke while reading the answer.'); }
  let data = null;
  if (text) { try { data = JSON.parse(text); } catch (_) { data = null; } }
  if (!res.ok) {
    const m = data && data.error && data.error.message ? data.error.message : (text.slice(0, 300) || res.statusText || `HTTP ${res.status}`);
    if (res.status === 401 || res.status === 403) authFailed(res.status, m);
    throw new ApiError(res.status, m, data && data.error && data.error.code);
  }
  return data;
}
function errText(e) {
  if (e instanceof ApiError) {
    if (e.status === 401 || e.status === 403) return `The server refused the token (${e.status}).`;
    return e.status ? `${e.message} (HTTP ${e.status})` : e.message;
  }
  return String(e && e.message ? e.message : e);
}

// Server-sent events over fetch(): the Bearer header cannot be sent by EventSource.
async function sseLoop(path, signal, onEvent, stop, onState) {
  const state = (s) => { if (onState) onState(s); };
  while (!signal.aborted) {
    try {
      const res = await fetch(path, { headers: authHeaders({ Accept: 'text/event-stream' }), signal, cache: 'no-store' });
      if (res.status === 401 || res.status === 403) {
        let m = '';
        try { const d = await res.json(); m = (d && d.error && d.error.message) || ''; } catch (_) { /* no body */ }
        authFailed(res.status, m);
        state('refused');
        return;
      }
      if (!res.ok || !res.body) throw new Error(`HTTP ${res.status}`);
      state('live');
      const reader = res.body.getReader();
      const dec = new TextDecoder();
      let buf = ''; let name = ''; let data = [];
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += dec.decode(value, { stream: true });
        let nl;
        while ((nl = buf.indexOf('\n')) >= 0) {
          let line = buf.slice(0, nl);
          buf = buf.slice(nl + 1);
          if (line.endsWith('\r')) line = line.slice(0, -1);
          if (line === '') {
            if (data.length) {
              try { onEvent({ event: name || 'message', data: data.join('\n') }); } catch (e) { pageError(`Event handler: ${e.message}`); }
            }
            name = ''; data = [];
            continue;
          }
          if (line[0] === ':') continue;
          const c = line.indexOf(':');
          const key = c < 0 ? line : line.slice(0, c);
          let val = c < 0 ? '' : line.slice(c + 1);
          if (val[0] === ' ') val = val.slice(1);
          if (key === 'event') name = val;
          else if (key === 'data') data.push(val);
        }
        if (signal.aborted) break;
      }
    } catch (e) {
      if (signal.aborted) return;
    }
    if (signal.aborted || (stop && stop())) { state('ended'); return; }
    state('reconnecting');
    await sleep(1000, signal);
  }
}

// --- auth UI
function refreshTokenUi() {
  const has = !!getToken();
  document.getElementById('token-forget').hidden = !has;
  document.getElementById('token-state-text').textContent = has ? 'Token set' : 'No token';
  if (!has) document.getElementById('token-panel').hidden = false;
}
function authFailed(status, message) {
  const box = document.getElementById('auth-error');
  const why = status === 401 ? 'the token is missing or unknown' : 'the token lacks the admin scope';
  box.replaceChildren(h('strong', { text: `The server refused the token (${status}): ${why}.` }),
    message ? h('span', { text: ` ${message}` }) : null);
  box.hidden = false;
  document.getElementById('token-panel').hidden = false;
}
function setupAuth() {
  const form = document.getElementById('token-form');
  form.addEventListener('submit', (e) => {
    e.preventDefault();
    const input = document.getElementById('token');
    const t = input.value.trim();
    if (!t) return;
    setToken(t);
    input.value = '';
    document.getElementById('auth-error').hidden = true;
    document.getElementById('token-panel').hidden = true;
    refreshTokenUi();
    render();
  });
  document.getElementById('token-forget').addEventListener('click', () => {
    setToken('');
    document.getElementById('auth-error').hidden = true;
    refreshTokenUi();
    render();
    document.getElementById('token').focus();
  });
  document.getElementById('token-panel').hidden = !!getToken();
  refreshTokenUi();
}

// --- figures
// A figure: caption, svg (role=img), legend, and a "show numbers" button with a lazy table.
function figure(parent, { id, cls, title, numbersIn }) {
  const svg = sv('svg', { class: cls, role: 'img', 'aria-label': `${title}: loading` });
  if (id) svg.id = id;
  const legend = h('div', { class: 'legend' });
  const wrapId = `numbers-${++uid}`;
  const btn = h('button', { type: 'button', class: 'show-numbers', 'aria-expanded': 'false', 'aria-controls': wrapId, text: 'Show numbers' });
  const wrap = h('div', { class: 'numbers-wrap', id: wrapId, hidden: true });
  let builder = null; let built = false;
  const build = () => { wrap.replaceChildren(builder ? builder() : msg('No data yet.')); built = !!builder; };
  btn.addEventListener('click', () => {
    const open = btn.getAttribute('aria-expanded') !== 'true';
    if (open && !built) build();
    wrap.hidden = !open;
    btn.setAttribute('aria-expanded', String(open));
    btn.textContent = open ? 'Hide numbers' : 'Show numbers';
  });
  const fig = h('figure', { class: 'fig' }, h('figcaption', { text: title }), svg, legend, h('div', { class: 'fig-tools' }, btn));
  parent.append(fig);
  (numbersIn || fig).append(wrap);
  return {
    fig, svg, legend,
    setNumbers(fn) { builder = fn; built = false; if (btn.getAttribute('aria-expanded') === 'true') build(); else wrap.replaceChildren(); },
    label(text) { svg.setAttribute('aria-label', text); },
  };
}
function numbersTable(caption, head, rows) {
  const t = document.createElement('table');
  t.className = 'numbers';
  let s = `<caption>${esc(caption)}</caption><thead><tr>${head.map((x) => `<th scope="col">${esc(x)}</th>`).join('')}</tr></thead><tbody>`;
  const parts = [];
  for (const r of rows) parts.push(`<tr>${r.map((x) => `<td>${esc(x)}</td>`).join('')}</tr>`);
  s += `${parts.join('')}</tbody>`;
  t.innerHTML = s;
  return t;
}
function colourBar(parent, { lo, hi, label }) {
  const W = 300; const gid = `grad-${++uid}`;
  const svg = sv('svg', { class: 'colour-bar', viewBox: `0 0 ${W} 40`, width: W, height: 40, role: 'img',
    'aria-label': `Colour scale for ${label}: ${fmt(lo)} (dark purple) to ${fmt(hi)} (yellow)` });
  const grad = sv('linearGradient', { id: gid, x1: 0, x2: 1, y1: 0, y2: 0 }, sv('defs', null, svg));
  for (let i = 0; i <= 10; i++) sv('stop', { offset: i / 10, 'stop-color': viridis(i / 10) }, grad);
  sv('rect', { x: 8, y: 4, width: W - 16, height: 12, fill: `url(#${gid})`, stroke: '#666', 'stroke-width': 0.5 }, svg);
  const span = hi - lo;
  for (const v of span > 0 ? niceTicks(lo, hi, 5) : [lo]) {
    const x = 8 + (span > 0 ? (v - lo) / span : 0.5) * (W - 16);
    sv('line', { x1: x, x2: x, y1: 16, y2: 20, stroke: '#444' }, svg);
    sv('text', { x, y: 32, 'text-anchor': 'middle', class: 'tick' }, svg).textContent = fmt(v, 3);
  }
  parent.append(h('div', { class: 'legend-row' }, h('span', { class: 'legend-title', text: label }), svg));
}
function swatchList(items) {
  return h('ul', { class: 'swatches' }, items.map(([cls, colour, name]) =>
    h('li', null, h('span', { class: `sw ${cls}`, style: colour ? `background:${colour}` : null, 'aria-hidden': 'true' }), name)));
}

// Grid map: cell (i, j), k = j*grid + i, i along x, j bottom→top.
const MAP = { W: 480, H: 476, L: 54, R: 6, T: 6, B: 50 };
function drawGridMap(svg, o) {
  const { W, H, L, T } = MAP; const PW = W - MAP.L - MAP.R; const PH = H - MAP.T - MAP.B;
  const G = o.grid; const cw = PW / G; const ch = PH / G;
  svg.replaceChildren();
  svg.setAttribute('viewBox', `0 0 ${W} ${H}`);
  svg.setAttribute('width', W);
  svg.setAttribute('height', H);
  // Cells live in a group scaled to one unit per cell (the plot is square): integer x, y and a
  // CSS width/height of 1 keep 4096 rects cheap to create. The hatch is sized in cell units.
  const hid = `hatch-${svg.id || ++uid}`; const u = 1 / cw;
  const pat = sv('pattern', { id: hid, patternUnits: 'userSpaceOnUse', width: 6 * u, height: 6 * u, patternTransform: 'rotate(45)' }, sv('defs', null, svg));
  sv('rect', { width: 6 * u, height: 6 * u, fill: '#f0f0f0' }, pat);
  sv('line', { x1: u, y1: 0, x2: u, y2: 6 * u, stroke: '#a6a6a6', 'stroke-width': 1.6 * u }, pat);
  const g = sv('g', { class: 'cells', 'shape-rendering': 'crispEdges', transform: `translate(${L} ${T}) scale(${cw} ${ch})` });
  const frag = document.createDocumentFragment();
  for (let j = 0; j < G; j++) {
    for (let i = 0; i < G; i++) {
      const c = o.cell(j * G + i);
      const r = document.createElementNS(SVGNS, 'rect');
      r.setAttribute('x', i);
      r.setAttribute('y', G - 1 - j);
      r.setAttribute('class', c.cls ? `cell ${c.cls}` : 'cell');
      r.setAttribute('fill', c.cls === 'masked-out' ? `url(#${hid})` : c.fill);
      frag.append(r);
    }
  }
  g.append(frag);
  svg.append(g);
  const xs = (v) => L + ((v - o.x.min) / (o.x.max - o.x.min || 1)) * PW;
  const ys = (v) => T + PH - ((v - o.y.min) / (o.y.max - o.y.min || 1)) * PH;
  if (o.points && o.points.length) {
    const cid = `clip-${svg.id || uid}`;
    sv('rect', { x: L, y: T, width: PW, height: PH }, sv('clipPath', { id: cid }, svg.firstChild));
    const pg = sv('g', { class: o.pointsClass || 'points', 'clip-path': `url(#${cid})` }, svg);
    const pf = document.createDocumentFragment();
    for (const p of o.points) {
      const x = xs(p[0]); const y = ys(p[1]);
      if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
      const c = document.createElementNS(SVGNS, 'circle');
      c.setAttribute('cx', x.toFixed(1)); c.setAttribute('cy', y.toFixed(1));
      c.setAttribute('r', o.pointR || 2);
      c.setAttribute('class', o.pointClass);
      if (p.fill) c.setAttribute('fill', p.fill);
      pf.append(c);
    }
    pg.append(pf);
  }
  axes(svg, { L, T, PW, PH, H, xs, ys, xr: [o.x.min, o.x.max], yr: [o.y.min, o.y.max], xLabel: o.x.name, yLabel: o.y.name, xTicks: 6, yTicks: 6 });
}
function axes(svg, a) {
  const g = sv('g', { class: 'axes' }, svg);
  sv('rect', { x: a.L, y: a.T, width: a.PW, height: a.PH, fill: 'none', class: 'frame' }, g);
  const xt = a.xTickValues || niceTicks(a.xr[0], a.xr[1], a.xTicks || 6);
  for (const v of xt) {
    const x = a.xs(v);
    if (x < a.L - 0.5 || x > a.L + a.PW + 0.5) continue;
    sv('line', { x1: x, x2: x, y1: a.T + a.PH, y2: a.T + a.PH + 5, class: 'tickmark' }, g);
    sv('text', { x, y: a.T + a.PH + 17, 'text-anchor': 'middle', class: 'tick' }, g).textContent = a.xFmt ? a.xFmt(v) : fmt(v, 3);
  }
  const yt = a.yTickValues || niceTicks(a.yr[0], a.yr[1], a.yTicks || 5);
  for (const v of yt) {
    const y = a.ys(v);
    if (y < a.T - 0.5 || y > a.T + a.PH + 0.5) continue;
    sv('line', { x1: a.L - 5, x2: a.L, y1: y, y2: y, class: 'tickmark' }, g);
    sv('text', { x: a.L - 8, y: y + 4, 'text-anchor': 'end', class: 'tick' }, g).textContent = a.yFmt ? a.yFmt(v) : fmt(v, 3);
  }
  sv('text', { x: a.L + a.PW / 2, y: a.T + a.PH + 36, 'text-anchor': 'middle', class: 'axis-label' }, g).textContent = a.xLabel || '';
  const yl = sv('text', { x: 0, y: 0, 'text-anchor': 'middle', class: 'axis-label', transform: `translate(13 ${a.T + a.PH / 2}) rotate(-90)` }, g);
  yl.textContent = a.yLabel || '';
}
// Line plot of series [{name, colour, pts: [[x, y|null]]}] against iteration.
function drawLinePlot(svg, o) {
  const W = 540; const H = 230; const L = 64; const R = 12; const T = 10; const B = 46;
  const PW = W - L - R; const PH = H - T - B;
  svg.replaceChildren();
  svg.setAttribute('viewBox', `0 0 ${W} ${H}`);
  svg.setAttribute('width', W);
  svg.setAttribute('height', H);
  const all = o.series.flatMap((s) => s.pts);
  const xsv = all.map((p) => p[0]);
  let ysv = all.map((p) => p[1]).filter((v) => v != null && Number.isFinite(v));
  if (o.log) ysv = ysv.filter((v) => v > 0);
  let x0 = Math.min(...xsv); let x1 = Math.max(...xsv);
  if (!Number.isFinite(x0)) { x0 = 0; x1 = 1; }
  if (x1 === x0) { x0 -= 0.5; x1 += 0.5; }
  let y0; let y1; let ys; let yTickValues = null; let yFmt = null;
  if (o.log) {
    const lo = ysv.length ? Math.floor(Math.log10(Math.min(...ysv))) : 0;
    let hi = ysv.length ? Math.ceil(Math.log10(Math.max(...ysv))) : 1;
    if (hi === lo) hi = lo + 1;
    y0 = 10 ** lo; y1 = 10 ** hi;
    ys = (v) => T + PH - ((Math.log10(v) - lo) / (hi - lo)) * PH;
    const stepDec = Math.max(1, Math.ceil((hi - lo) / 6));
    yTickValues = [];
    for (let e = lo; e <= hi; e += stepDec) yTickValues.push(10 ** e);
    yFmt = (v) => `1e${Math.round(Math.log10(v))}`;
  } else {
    y0 = ysv.length ? Math.min(...ysv) : 0; y1 = ysv.length ? Math.max(...ysv) : 1;
    if (o.zero) y0 = Math.min(0, y0);
    if (y1 === y0) { y0 -= Math.abs(y0) * 0.1 || 1; y1 += Math.abs(y1) * 0.1 || 1; }
    const pad = (y1 - y0) * 0.05; y1 += pad; if (!o.zero || y0 < 0) y0 -= pad;
    ys = (v) => T + PH - ((v - y0) / (y1 - y0)) * PH;
  }
  const xs = (v) => L + ((v - x0) / (x1 - x0)) * PW;
  const grid = sv('g', { class: 'gridlines' }, svg);
  for (const v of yTickValues || niceTicks(y0, y1, 5)) {
    const y = ys(v);
    if (y >= T && y <= T + PH) sv('line', { x1: L, x2: L + PW, y1: y, y2: y }, grid);
  }
  const xTickValues = niceTicks(x0, x1, 8).filter((v) => Number.isInteger(v));
  for (const s of o.series) {
    let d = ''; let pen = false;
    for (const [x, y] of s.pts) {
      const ok = y != null && Number.isFinite(y) && (!o.log || y > 0);
      if (!ok) { pen = false; continue; }
      d += `${pen ? 'L' : 'M'}${xs(x).toFixed(1)},${ys(y).toFixed(1)}`;
      pen = true;
    }
    if (d) sv('path', { d, fill: 'none', stroke: s.colour, 'stroke-width': 1.8, 'stroke-dasharray': s.dash || null }, svg);
    const pg = sv('g', { fill: s.colour }, svg);
    for (const [x, y] of s.pts) {
      if (y != null && Number.isFinite(y) && (!o.log || y > 0)) sv('circle', { cx: xs(x), cy: ys(y), r: 2.6 }, pg);
    }
  }
  axes(svg, { L, T, PW, PH, H, xs, ys, xr: [x0, x1], yr: [y0, y1], xLabel: 'iteration', yLabel: o.yLabel, xTickValues, yTickValues, yFmt, xFmt: (v) => String(v) });
  if (!ysv.length) sv('text', { x: L + PW / 2, y: T + PH / 2, 'text-anchor': 'middle', class: 'empty-note' }, svg).textContent = o.log ? 'no positive values' : 'no values';
}
function markMapDrawn() {
  if (mapMarked) return;
  mapMarked = true;
  try { performance.mark('map-drawn'); } catch (_) { /* old browser */ }
}
const cellCentre = (ax, G, i) => ax.min + ((ax.max - ax.min) * (i + 0.5)) / G;

// "at" inputs: one labelled number input per dimension not on an axis.
function atInputs(wrap, { cls, prefix, names, kinds, hints, onChange }) {
  let vec = null;
  return {
    get vec() { return vec; },
    build(newVec, exclude) {
      vec = newVec.slice();
      wrap.replaceChildren();
      names.forEach((name, k) => {
        if (exclude.includes(k)) return;
        const inp = numberInput(`${prefix}-${k}`, vec[k], { class: cls, 'data-dim': k });
        inp.addEventListener('input', () => {
          const v = parseFloat(inp.value);
          if (Number.isFinite(v)) { vec[k] = v; onChange(); }
        });
        wrap.append(field(`${name} (${kinds[k]})`, inp, hints && hints[k]));
      });
      if (!wrap.children.length) wrap.append(h('p', { class: 'hint', text: 'No other dimensions.' }));
    },
  };
}
function pairSelects(sx, sy, onChange) {
  let px = sx.value; let py = sy.value;
  const sync = () => { px = sx.value; py = sy.value; onChange(); };
  sx.addEventListener('change', () => { if (sx.value === sy.value) sy.value = px; sync(); });
  sy.addEventListener('change', () => { if (sy.value === sx.value) sx.value = py; sync(); });
}
// The (s, c) dimensions of a dataset: name, state/feature, kind, data bounds and a hint.
function dimsOf(d) {
  const sch = d.schema; const sb = d.state_bounds || {}; const fb = d.feature_bounds || {};
  return [...sch.state.map((s) => ({ name: s.name, kind: 'state', sk: s.kind, b: sb[s.name] })),
    ...(sch.features || []).map((f) => ({ name: f.name, kind: 'feature', b: fb[f.name] }))]
    .map((x) => Object.assign(x, { hint: x.b ? `data ${fmt(x.b[0])} … ${fmt(x.b[1])}` : null }));
}

// --- routing
function parseHash() {
  let raw = location.hash.replace(/^#\/?/, '');
  let query = '';
  const q = raw.indexOf('?');
  if (q >= 0) { query = raw.slice(q + 1); raw = raw.slice(0, q); }
  const parts = raw.split('/').filter(Boolean).map((p) => { try { return decodeURIComponent(p); } catch (_) { return p; } });
  return { section: parts[0] || 'datasets', arg: parts.slice(1).join('/') || null, query: new URLSearchParams(query) };
}
function startView(view, title) {
  document.title = `${title} — causalnav`;
  const h1 = h('h1', { text: title });
  view.append(h1);
  return (t) => { h1.textContent = t; document.title = `${t} — causalnav`; };
}
async function render() {
  if (routeCtl) routeCtl.abort();
  const ctl = new AbortController();
  routeCtl = ctl;
  const route = parseHash();
  for (const a of document.querySelectorAll('[data-nav]')) {
    if (a.dataset.nav === route.section) a.setAttribute('aria-current', 'page'); else a.removeAttribute('aria-current');
  }
  const view = document.getElementById('view');
  view.replaceChildren();
  delete document.body.dataset.jobStatusAt;
  if (navigated) view.focus({ preventScroll: true });
  if (!getToken()) {
    startView(view, 'Admin token required');
    view.append(msg('Enter the admin token above to use the dashboard.'));
    document.getElementById('token-panel').hidden = false;
    return;
  }
  const fn = ROUTES[route.section];
  if (!fn) { startView(view, 'Not found'); view.append(msg(`No page "${route.section}".`, 'error')); return; }
  try {
    await fn(view, route, ctl.signal);
  } catch (e) {
    if (ctl.signal.aborted || isAbort(e)) return;
    if (!(e instanceof ApiError)) pageError(`View failed: ${e && e.message ? e.message : e}`);
    view.append(msg(errText(e), 'error'));
  }
}

// --- datasets
async function viewDatasets(view, route, signal) {
  startView(view, 'Datasets');
  const loading = msg('Loading…', 'muted'); view.append(loading);
  const list = await api('/v1/datasets', { signal });
  loading.remove();
  const tbody = h('tbody');
  const table = h('table', { id: 'datasets-table', class: 'data' },
    h('thead', null, h('tr', null, ['Name', 'Id', 'Created', 'Transitions', 'Actions', 'State', 'Features', 'Propensities', 'Size']
      .map((x) => h('th', { scope: 'col', text: x })))), tbody);
  for (const d of list) {
    const sch = d.schema || {};
    tbody.append(h('tr', { class: 'dataset-row', 'data-dataset': d.id },
      h('td', null, h('a', { href: `#/datasets/${enc(d.id)}`, text: d.name || d.id })),
      h('td', { class: 'mono', title: d.id, text: shortId(d.id) }),
      td(fmtTime(d.created_at)),
      td(fmt(d.count), 'num'),
      td((sch.actions || []).map((a) => a.name).join(', ')),
      td((sch.state || []).map((s) => s.name).join(', ')),
      td((sch.features || []).map((s) => s.name).join(', ') || '—'),
      td(fmt(d.propensity_rows), 'num'),
      td(fmtBytes(d.size_bytes), 'num')));
  }
  view.append(h('div', { class: 'table-scroll' }, table));
  if (!list.length) view.append(msg('No datasets yet. Create one with POST /v1/datasets.', 'muted'));
}

async function viewDataset(view, route, signal) {
  const title = startView(view, 'Dataset');
  const d = await api(`/v1/datasets/${enc(route.arg)}`, { signal });
  title(`Dataset ${d.name || d.id}`);
  const sch = d.schema;
  view.append(h('dl', { class: 'facts' },
    ...[['Id', d.id], ['Created', fmtTime(d.created_at)], ['Transitions', fmt(d.count)],
      ['With propensity', fmt(d.propensity_rows)], ['With reward', fmt(d.reward_rows)], ['Size', fmtBytes(d.size_bytes)]]
      .map(([k, v]) => h('div', null, h('dt', { text: k }), h('dd', { text: v })))),
    h('p', null, h('a', { href: `#/moments/${enc(d.id)}`, text: 'Open the moments explorer for this dataset' })));
  const total = d.count || 0;
  const params = sch.action_params || [];
  const counts = new Map((d.counts_per_action || []).map((c) => [c.action, c.count]));
  const actRows = sch.actions.map((a, i) => {
    const n = counts.get(a.name);
    return h('tr', null, h('td', null, swatch(i), a.name),
      td(a.params.map((p, j) => `${params[j] || `p${j}`}=${fmt(p)}`).join(', ') || '—'),
      td(fmt(n), 'num'), h('td', { class: 'num', text: total && n != null ? `${fmt((100 * n) / total, 3)}%` : '—' }));
  });
  const boundRows = dimsOf(d).map((x) => [x.kind, x.name, x.sk, x.b]);
  coverageSection(view, d, signal);
  view.append(h('div', { class: 'cols' },
    panel('Actions', h('table', { id: 'action-counts', class: 'data' },
      thead(['Action', 'Parameters', 'Transitions', 'Share']),
      h('tbody', null, actRows))),
    panel('Bounds', h('table', { id: 'bounds', class: 'data' },
      thead(['Dimension', 'Name', 'Kind', 'Min', 'Max']),
      h('tbody', null, boundRows.map(([t, n, k, b]) => h('tr', null, td(t), td(n), td(k || '—'),
        td(fmt(b ? b[0] : null), 'num'), td(fmt(b ? b[1] : null), 'num'))))))));
}

function coverageSection(view, d, signal) {
  const sch = d.schema;
  const dims = dimsOf(d);
  const names = dims.map((x) => x.name);
  const kinds = dims.map((x) => x.kind);
  const actions = sch.actions.map((a) => a.name);
  const sec = panel('Coverage',
    h('p', { class: 'hint', text: 'Heat: effective sample size of the IPW weights at each cell centre, or the share of actions without an estimate. Dots: sampled logged states by action.' }));
  view.append(sec);
  if (sch.state.length < 2) { sec.append(msg('A coverage map needs two state dimensions.', 'muted')); return; }
  const stateOpts = sch.state.map((s, i) => [i, s.name]);
  const sx = selectEl('coverage-x', stateOpts, 0);
  const sy = selectEl('coverage-y', stateOpts, 1);
  const heat = selectEl('coverage-heat', [['min-ess', 'min ESS over actions'], ...actions.map((a, k) => [`ess-${k}`, `ESS of ${a}`]),
    ['undefined-share', 'share of actions undefined or unknown']], 'min-ess');
  const gridIn = numberInput('coverage-grid', 24, { min: 2, max: 64, step: 1 });
  const estSel = selectEl('coverage-estimator', [['ipw', 'IPW'], ['regression', 'regression'], ['dr', 'DR']], 'ipw');
  const pointsChk = h('input', { type: 'checkbox', id: 'coverage-points', checked: true });
  const atWrap = h('div', { class: 'at-inputs' });
  const status = h('p', { class: 'msg muted', 'aria-live': 'polite' });
  const link = h('a', { href: `#/moments/${enc(d.id)}`, text: 'Moments explorer at the centre of this slice' });
  let data = null; let seq = 0;
  const load = async () => {
    const my = ++seq;
    const g = Math.max(2, Math.min(64, parseInt(gridIn.value, 10) || 24));
    let qs = `x=${sx.value}&y=${sy.value}&grid=${g}&points=2000&estimator=${estSel.value}`;
    if (at.vec) qs += `&at=${at.vec.join(',')}`;
    status.textContent = 'Loading coverage…';
    try {
      const r = await api(`/v1/datasets/${enc(d.id)}/coverage?${qs}`, { signal });
      if (my !== seq) return;
      const first = !at.vec;
      data = r;
      if (first) at.build(r.at, [r.x.dim, r.y.dim]);
      status.textContent = `${fmt(r.total)} logged rows; ${fmt((r.points || []).length)} shown.`;
      draw();
    } catch (e) {
      if (isAbort(e) || my !== seq) return;
      status.textContent = `Coverage failed: ${errText(e)}`;
      status.className = 'msg error';
      return;
    }
    status.className = 'msg muted';
  };
  const loadSoon = debounce(load, 150);
  const at = atInputs(atWrap, { cls: 'coverage-at', prefix: 'coverage-at', names, kinds, hints: dims.map((x) => x.hint), onChange: loadSoon });
  pairSelects(sx, sy, () => { if (at.vec) at.build(at.vec, [+sx.value, +sy.value]); load(); });
  heat.addEventListener('change', () => draw());
  estSel.addEventListener('change', () => load());
  pointsChk.addEventListener('change', () => draw());
  gridIn.addEventListener('input', loadSoon);
  const left = h('div');
  sec.append(h('div', { class: 'map-layout' }, left, h('div', { class: 'side' },
    h('div', { class: 'controls' }, field('X axis', sx), field('Y axis', sy)),
    h('div', { class: 'controls' }, field('Heat', heat), field('Defined/unknown by', estSel)),
    h('div', { class: 'controls' }, field('Grid cells per side', gridIn),
      h('div', { class: 'field check' }, pointsChk, h('label', { for: 'coverage-points', text: 'Show logged states' }))),
    fieldset('Values of the other dimensions', atWrap), status,
    h('p', { class: 'hint' }, link))));
  const fig = figure(left, { id: 'coverage-map', cls: 'map', title: 'Coverage map', numbersIn: sec });

  function heatValues(r, mode) {
    const { ess, defined, unknown } = r.cells; const nA = r.actions.length; const out = new Array(r.grid * r.grid);
    for (let k = 0; k < out.length; k++) {
      if (mode === 'undefined-share') {
        let bad = 0;
        for (let a = 0; a < nA; a++) if (!(defined[k] && defined[k][a]) || (unknown[k] && unknown[k][a])) bad++;
        out[k] = nA ? bad / nA : null;
      } else if (mode.startsWith('ess-')) {
        const v = ess[k] ? ess[k][+mode.slice(4)] : null; out[k] = Number.isFinite(v) ? v : null;
      } else {
        let m = null;
        for (let a = 0; a < nA; a++) { const v = ess[k] ? ess[k][a] : null; if (Number.isFinite(v) && (m === null || v < m)) m = v; }
        out[k] = m;
      }
    }
    return out;
  }
  function draw() {
    const r = data; if (!r) return;
    const G = r.grid; const mode = heat.value; const vals = heatValues(r, mode);
    const heatName = heat.options[heat.selectedIndex].text;
    let hi = 0; let lo = Infinity; let nNull = 0;
    for (const v of vals) { if (v == null) nNull++; else { hi = Math.max(hi, v); lo = Math.min(lo, v); } }
    const dom = mode === 'undefined-share' ? [0, 1] : [0, hi > 0 ? hi : 1];
    const sc = seqScale(dom[0], dom[1]);
    const pts = pointsChk.checked ? (r.points || []).map((p) => Object.assign([p[0], p[1]], { fill: actionColour(p[2]) })) : [];
    drawGridMap(fig.svg, { grid: G, x: r.x, y: r.y,
      cell: (k) => (vals[k] == null ? { fill: UNKNOWN_FILL, cls: 'masked-unknown' } : { fill: sc(vals[k]) }),
      points: pts, pointClass: 'point', pointsClass: 'points', pointR: 2 });
    const perAction = r.actions.map((a, i) => `${a}: ${fmt((r.points || []).filter((p) => p[2] === i).length)}`).join(', ');
    fig.label(`Coverage of ${r.x.name} (${fmt(r.x.min)} to ${fmt(r.x.max)}) by ${r.y.name} (${fmt(r.y.min)} to ${fmt(r.y.max)}), ${G} by ${G} cells. `
      + `Heat: ${heatName}, from ${fmt(lo === Infinity ? null : lo)} to ${fmt(lo === Infinity ? null : hi)}${nNull ? `, ${nNull} cells without a value` : ''}. `
      + `${fmt(pts.length)} logged states shown (${perAction}).`);
    fig.legend.replaceChildren();
    colourBar(fig.legend, { lo: dom[0], hi: dom[1], label: heatName });
    fig.legend.append(swatchList([...r.actions.map((a, i) => ['dot', actionColour(i), a]), ...(nNull ? [['unknown', null, 'no value']] : [])]));
    const at2 = r.at.slice();
    at2[r.x.dim] = (r.x.min + r.x.max) / 2; at2[r.y.dim] = (r.y.min + r.y.max) / 2;
    link.href = `#/moments/${enc(d.id)}?at=${at2.map(round6).join(',')}`;
    fig.setNumbers(() => {
      const head = ['i', 'j', r.x.name, r.y.name, heatName];
      for (const a of r.actions) head.push(`ESS ${a}`, `n ${a}`, `${a} estimate`);
      const rows = [];
      for (let k = 0; k < G * G; k++) {
        const i = k % G; const j = Math.floor(k / G);
        const row = [i, j, fmt(cellCentre(r.x, G, i)), fmt(cellCentre(r.y, G, j)), fmt(vals[k])];
        r.actions.forEach((_, a) => {
          const ok = r.cells.defined[k] && r.cells.defined[k][a]; const unk = r.cells.unknown[k] && r.cells.unknown[k][a];
          row.push(fmt(r.cells.ess[k] && r.cells.ess[k][a]), fmt(r.cells.n[k] && r.cells.n[k][a]), !ok ? 'undefined' : unk ? 'unknown' : 'ok');
        });
        rows.push(row);
      }
      return numbersTable(`Coverage per cell (cell centres; ${G}×${G})`, head, rows);
    });
    markMapDrawn();
  }
  load();
}

// --- jobs
function jobCells(tr, j) {
  const q = (c) => tr.querySelector(c);
  const st = q('.status');
  if (st.textContent !== j.status) { st.textContent = j.status; st.className = `status status-${j.status}`; }
  q('.stage').textContent = j.stage || '—';
  const p = q('progress'); p.value = Math.max(0, Math.min(1, Number(j.progress) || 0));
  q('.pct').textContent = pct(j.progress);
  q('.elapsed').textContent = fmtDur(j.elapsed_seconds);
  q('.cancel-flag').textContent = j.cancel_requested && !TERMINAL.has(j.status) ? ' (cancel requested)' : '';
}
async function viewJobs(view, route, signal) {
  startView(view, 'Jobs');
  const live = h('span', { id: 'jobs-live', class: 'live', 'aria-live': 'polite', text: 'connecting…' });
  const tbody = h('tbody');
  const empty = h('tr', { class: 'empty' }, h('td', { colspan: 8, class: 'muted', text: 'No jobs yet.' }));
  view.append(h('p', null, h('span', { class: 'label', text: 'Updates ' }), live),
    h('div', { class: 'table-scroll' }, h('table', { id: 'jobs-table', class: 'data' },
      thead(['Job', 'Kind', 'Dataset', 'Status', 'Stage', 'Progress', 'Created', 'Elapsed']), tbody)));
  const rows = new Map();
  function upsert(j) {
    if (!j || !j.id) return;
    let tr = rows.get(j.id);
    if (!tr) {
      tr = h('tr', { class: 'job-row', 'data-job': j.id, 'data-created': j.created_at || '' },
        h('td', { class: 'mono' }, h('a', { href: `#/jobs/${enc(j.id)}`, title: j.id, text: shortId(j.id) })),
        td(j.kind), h('td', { class: 'mono', title: j.dataset, text: shortId(j.dataset) }),
        h('td', null, h('span', { class: 'status' }), h('span', { class: 'cancel-flag muted' })), h('td', { class: 'stage' }),
        h('td', { class: 'prog' }, h('progress', { max: 1, value: 0, 'aria-label': `Progress of job ${shortId(j.id)}` }), ' ', h('span', { class: 'pct' })),
        td(fmtTime(j.created_at)), h('td', { class: 'num elapsed' }));
      rows.set(j.id, tr);
      let before = null;
      for (const other of tbody.children) if (other.dataset.created != null && other.dataset.created < (j.created_at || '')) { before = other; break; }
      tbody.insertBefore(tr, before);
      empty.remove();
    }
    jobCells(tr, j);
  }
  const list = await api('/v1/jobs?limit=100', { signal });
  (list || []).forEach(upsert);
  if (!rows.size) tbody.append(empty);
  sseLoop('/v1/jobs/events', signal, (ev) => { if (ev.event === 'job') upsert(JSON.parse(ev.data)); }, null, (s) => {
    live.textContent = { live: 'live', reconnecting: 'reconnecting…', refused: 'refused (token)', ended: 'stopped' }[s] || s;
    live.className = `live live-${s}`;
  });
}

function kvTable(id, pairs) {
  return h('table', { id, class: 'data kv' }, h('tbody', null, pairs.map(([k, v]) =>
    h('tr', null, h('th', { scope: 'row', text: k }), h('td', null, v instanceof Node ? v : String(v))))));
}
function objTable(arr, cap) {
  const keys = [...new Set(arr.flatMap((o) => Object.keys(o || {})))];
  return h('table', { class: 'data' }, cap ? h('caption', { text: cap }) : null,
    thead(keys),
    h('tbody', null, arr.map((o) => h('tr', null, keys.map((k) => td(cellText(o ? o[k] : null)))))));
}

const jobLine = (label, ...kids) => h('div', { class: 'job-line' }, h('span', { class: 'label', text: label }), ...kids);
async function viewJob(view, route, signal) {
  const id = route.arg;
  startView(view, `Job ${shortId(id)}`);
  let job = await api(`/v1/jobs/${enc(id)}`, { signal });
  const statusEl = h('span', { id: 'job-status', class: 'status' });
  const stageEl = h('span', { id: 'job-stage' });
  const prog = h('progress', { id: 'job-progress', max: 1, value: 0, 'aria-labelledby': 'job-progress-label' });
  const progText = h('span', { id: 'job-progress-text' });
  const cancelBtn = h('button', { type: 'button', id: 'cancel-job', text: 'Cancel job' });
  const cancelOut = h('span', { id: 'cancel-result', 'aria-live': 'polite' });
  const flag = h('span', { class: 'muted' });
  const live = h('span', { class: 'live', 'aria-live': 'polite' });
  const elapsed = h('span');
  const details = h('div', { class: 'job-details' });
  view.append(h('section', { class: 'panel job-head' },
    jobLine('Status', statusEl, flag),
    jobLine('Stage', stageEl),
    h('div', { class: 'job-line' }, h('span', { class: 'label', id: 'job-progress-label', text: 'Progress' }), prog, progText),
    jobLine('Elapsed', elapsed, live),
    h('div', { class: 'job-line' }, cancelBtn, cancelOut)), details);
  let lastStatus = null; let refetched = false;
  const streamCtl = new AbortController();
  signal.addEventListener('abort', () => streamCtl.abort(), { once: true });
  function showLive(j) {
    if (j.status !== lastStatus) {
      statusEl.textContent = j.status;
      statusEl.className = `status status-${j.status}`;
      lastStatus = j.status;
      document.body.dataset.jobStatusAt = String(Date.now());
    }
    stageEl.textContent = j.stage || '—';
    const p = j.status === 'succeeded' ? 1 : j.progress;
    prog.value = Math.max(0, Math.min(1, Number(p) || 0));
    progText.textContent = pct(p);
    elapsed.textContent = fmtDur(j.elapsed_seconds);
    cancelBtn.disabled = !(j.status === 'queued' || j.status === 'running');
    flag.textContent = j.cancel_requested && !TERMINAL.has(j.status) ? 'cancel requested' : '';
  }
  async function refetch() {
    try {
      job = await api(`/v1/jobs/${enc(id)}`, { signal });
      showLive(job);
      renderDetails(job);
    } catch (e) { if (!isAbort(e)) details.prepend(msg(`Could not reload the job: ${errText(e)}`, 'error')); }
  }
  function onJob(j) {
    if (!j || j.id !== id) return;
    job = Object.assign({}, job, j);
    showLive(job);
    if (TERMINAL.has(job.status) && !refetched) { refetched = true; streamCtl.abort(); live.textContent = ''; refetch(); }
  }
  cancelBtn.addEventListener('click', async () => {
    cancelBtn.disabled = true;
    cancelOut.className = 'muted';
    cancelOut.textContent = 'Requesting cancel…';
    try {
      const j = await api(`/v1/jobs/${enc(id)}/cancel`, { method: 'POST', signal });
      cancelOut.textContent = `Server answered: status ${j.status}${j.cancel_requested ? ', cancel requested' : ''}.`;
      onJob(j);
    } catch (e) {
      if (isAbort(e)) return;
      cancelOut.className = 'error-text';
      cancelOut.textContent = `Cancel failed: ${errText(e)}`;
      showLive(job);
    }
  });
  showLive(job);
  renderDetails(job);
  if (!TERMINAL.has(job.status)) {
    sseLoop(`/v1/jobs/events?job=${enc(id)}`, streamCtl.signal, (ev) => { if (ev.event === 'job') onJob(JSON.parse(ev.data)); },
      () => TERMINAL.has(job.status), (s) => { live.textContent = s === 'live' ? '· live' : s === 'reconnecting' ? '· reconnecting…' : ''; });
  } else refetched = true;

  function renderDetails(j) {
    const res = j.result && typeof j.result === 'object' ? j.result : null;
    const out = [];
    out.push(panel('Job', kvTable('job-overview', [['Id', j.id], ['Kind', j.kind],
      ['Dataset', j.dataset ? h('a', { href: `#/datasets/${enc(j.dataset)}`, text: j.dataset }) : '—'],
      ['Attempts', fmt(j.attempts)], ['Cancel requested', fmt(!!j.cancel_requested)]])));
    const term = res && res.termination != null ? `${cellText(res.termination).replace(/_/g, ' ')}${res.converged === true ? ' (converged)' : res.converged === false ? ' (not converged)' : ''}` : TERMINAL.has(j.status) ? j.status : '—';
    const detail = j.detail || (res && res.detail);
    const outcome = panel('Outcome',
      h('p', null, h('span', { class: 'label', text: 'Termination' }), h('span', { id: 'job-termination', text: term })),
      detail ? h('p', { class: 'detail', text: String(detail) }) : null);
    if (j.error || j.status === 'failed') outcome.append(h('p', { id: 'job-error', class: 'error-text', text: j.error || 'The job failed without an error message.' }));
    if (res) {
      const skip = new Set(['history', 'termination', 'detail']);
      const pairs = []; const tables = [];
      for (const [k, v] of Object.entries(res)) {
        if (skip.has(k)) continue;
        if (Array.isArray(v) && v.length && v.every((x) => x && typeof x === 'object' && !Array.isArray(x))) tables.push(objTable(v, k));
        else pairs.push([k, cellText(v)]);
      }
      outcome.append(h('h3', { text: 'Result' }), kvTable('job-result', pairs), ...tables);
    }
    if (j.artifact != null) {
      const pol = j.artifact.policy;
      outcome.append(h('h3', { text: 'Artifact' }),
        pol && pol.name ? h('p', null, h('a', { href: `#/policies/${enc(pol.name)}`, text: `Policy ${pol.name}${pol.version != null ? ` v${pol.version}` : ''}` })) : null,
        h('pre', { id: 'job-artifact', text: JSON.stringify(j.artifact, null, 2) }));
    }
    out.push(outcome);
    const hist = res && Array.isArray(res.history) ? res.history : [];
    out.push(historySection(hist));
    out.push(timingsSection(j, hist));
    let spec = JSON.stringify(j.spec, null, 2) || '—';
    if (spec.length > 20000) spec = `${spec.slice(0, 20000)}\n… (truncated)`;
    out.push(panel('Settings', h('pre', { id: 'job-spec', text: spec })));
    details.replaceChildren(...out);
  }
}
function historySection(hist) {
  const sec = h('section', { class: 'panel', id: 'job-history' }, h('h2', { text: 'Policy iteration history' }));
  if (!hist.length) { sec.append(msg('No iteration history (yet).', 'muted')); return sec; }
  const it = hist.map((e, i) => (e && Number.isFinite(e.iteration) ? e.iteration : i + 1));
  const num = (v) => (v == null || !Number.isFinite(Number(v)) ? null : Number(v));
  const get = (f) => hist.map((e, i) => [it[i], num(f(e || {}))]);
  const specs = [
    { title: 'Actions changed', yLabel: 'states changed', series: [{ name: 'changed', colour: ACTION_COLOURS[0], pts: get((e) => e.changed) }], zero: true },
    { title: 'Value range', yLabel: 'value', series: [
      { name: 'lo', colour: ACTION_COLOURS[0], pts: get((e) => (e.value_range ? e.value_range[0] : null)) },
      { name: 'hi', colour: ACTION_COLOURS[5], pts: get((e) => (e.value_range ? e.value_range[1] : null)), dash: '5 3' }] },
    { title: 'Residual (log scale)', yLabel: 'residual', log: true, series: [{ name: 'residual', colour: ACTION_COLOURS[2], pts: get((e) => e.residual) }] },
    { title: 'Step', yLabel: 'step', series: [{ name: 'step', colour: ACTION_COLOURS[3], pts: get((e) => e.step) }] },
  ];
  const grid = h('div', { class: 'plots' });
  sec.append(grid);
  for (const s of specs) {
    const f = figure(grid, { cls: 'history-plot', title: s.title });
    drawLinePlot(f.svg, s);
    const summary = s.series.map((se) => {
      const vals = se.pts.map((p) => p[1]).filter((v) => v != null);
      return vals.length ? `${se.name} from ${fmt(vals[0])} at the first iteration to ${fmt(vals[vals.length - 1])} at the last` : `${se.name}: no values`;
    }).join('; ');
    f.label(`${s.title} against iteration, ${hist.length} iterations: ${summary}.`);
    if (s.series.length > 1) f.legend.append(swatchList(s.series.map((se) => ['line', se.colour, se.name])));
    f.setNumbers(() => numbersTable(`${s.title} per iteration`, ['iteration', ...s.series.map((se) => se.name)],
      it.map((x, i) => [x, ...s.series.map((se) => fmt(se.pts[i][1]))])));
  }
  return sec;
}
function timingsSection(j, hist) {
  const sums = new Map();
  for (const e of hist) for (const [k, v] of Object.entries((e && e.times) || {})) if (Number.isFinite(v)) sums.set(k, (sums.get(k) || 0) + v);
  const rows = [['Created', fmtTime(j.created_at)], ['Started', fmtTime(j.started_at)], ['Finished', fmtTime(j.finished_at)], ['Elapsed', fmtDur(j.elapsed_seconds)]];
  for (const [k, v] of sums) rows.push([`Σ ${k.replace(/_s$/, '')} (${hist.length} iterations)`, fmtDur(v)]);
  const sec = panel('Timings', kvTable('job-timings', rows));
  if (hist.length && sums.size) {
    const keys = [...sums.keys()];
    sec.append(h('details', null, h('summary', { text: 'Per-iteration times and solver statistics' }),
      numbersTable('Per iteration', ['iteration', ...keys.map((k) => `${k}`), 'solver iterations', 'nonzeros/row', 'halted', 'in bounds'],
        hist.map((e, i) => [e.iteration != null ? e.iteration : i + 1, ...keys.map((k) => fmt(e.times ? e.times[k] : null)),
          fmt(e.solver_iterations), fmt(e.nonzeros_per_row), fmt(e.halted), fmt(e.in_bounds)]))));
  }
  return sec;
}

// --- policies
function settingsSummary(s) {
  s = s || {};
  const est = s.estimator; const pl = s.planner || {};
  let e = 'default';
  if (typeof est === 'string') e = est;
  else if (est && typeof est === 'object') e = [est.estimator || 'dr', est.k != null ? `k=${est.k}` : null].filter(Boolean).join(', ');
  const p = [pl.evaluation || 'chain', pl.gamma != null ? `γ=${fmt(pl.gamma)}` : null, pl.support != null ? `support ${compact(pl.support, 60)}` : null].filter(Boolean).join(', ');
  const f = s.feature == null ? '—' : typeof s.feature === 'object' && s.feature.kind
    ? `${s.feature.kind}${s.feature.value ? ` [${fmtList(s.feature.value)}]` : ''}` : compact(s.feature, 60);
  return { e, p, f };
}
async function viewPolicies(view, route, signal) {
  startView(view, 'Policies');
  const list = await api('/v1/policies', { signal });
  const tbody = h('tbody');
  for (const p of list || []) {
    const s = settingsSummary(p.settings);
    tbody.append(h('tr', { class: 'policy-row', 'data-policy': p.name },
      h('td', null, h('a', { href: `#/policies/${enc(p.name)}`, text: p.name })), h('td', { class: 'num', text: `v${p.version}` }),
      td(p.current ? 'current' : ''), td(fmtTime(p.created_at)),
      h('td', null, idLink('datasets', p.dataset)),
      h('td', null, p.job ? idLink('jobs', p.job) : '—'),
      td(s.e), td(s.p), td(fmtBytes(p.size_bytes), 'num')));
  }
  view.append(h('div', { class: 'table-scroll' }, h('table', { id: 'policies-table', class: 'data' },
    thead(['Name', 'Version', '', 'Created', 'Dataset', 'Job', 'Estimator', 'Planner', 'Size']), tbody)));
  if (!(list || []).length) view.append(msg('No policies yet. A plan job publishes one.', 'muted'));
}

async function viewPolicy(view, route, signal) {
  const name = route.arg;
  startView(view, `Policy ${name}`);
  // The current version's slice is asked for alongside the policy: no second round trip before the first map.
  const early = api(`/v1/policies/${enc(name)}/slice?grid=64`, { signal }).catch(() => null);
  const pol = await api(`/v1/policies/${enc(name)}`, { signal });
  const versions = (pol.versions || []).slice().sort((a, b) => b.version - a.version);
  if (!versions.length && pol.current) versions.push(pol.current);
  const cur = pol.current || versions[0];
  view.append(panel('Versions', h('div', { class: 'table-scroll' }, h('table', { id: 'versions', class: 'data' },
    thead(['Version', '', 'Created', 'Dataset', 'Job', 'Estimator', 'Planner (evaluation, γ, support)', 'Feature', 'Size']),
    h('tbody', null, versions.map((v) => {
      const s = settingsSummary(v.settings);
      return h('tr', { class: 'version-row', 'data-version': v.version }, h('td', { class: 'num', text: `v${v.version}` }), td(v.current ? 'current' : ''),
        td(fmtTime(v.created_at)),
        h('td', null, idLink('datasets', v.dataset)),
        h('td', null, v.job ? idLink('jobs', v.job) : '—'),
        td(s.e), td(s.p), td(s.f), td(fmtBytes(v.size_bytes), 'num'));
    }))))));
  if (!cur) { view.append(msg('This policy has no versions.', 'muted')); return; }
  sliceSection(view, name, versions, cur, signal, early);
}

function sliceSection(view, name, versions, cur, signal, early) {
  const sec = panel('Slice',
    h('p', { class: 'hint', text: 'Value and chosen action over two state dimensions; the others held at the values below.' }));
  view.append(sec);
  const status = h('p', { class: 'msg muted', 'aria-live': 'polite', text: 'Loading slice…' });
  sec.append(status);
  const verSel = selectEl('slice-version', versions.map((v) => [v.version, `v${v.version}${v.current ? ' (current)' : ''}`]), cur.version);
  const gridIn = numberInput('slice-grid', 64, { min: 2, max: 64, step: 1 });
  const atWrap = h('div', { class: 'at-inputs' });
  let sx = null; let sy = null; let at = null; let sliceA = null; let seq = 0; let dseq = 0;
  const maps = h('div', { class: 'maps' });
  const diffSec = panel('Version diff');
  const diffSel = h('select', { id: 'diff-version' });
  const diffCount = h('p', { id: 'diff-count', 'aria-live': 'polite', text: '—' });
  let vfig = null; let pfig = null; let dfig = null;
  const grid = () => Math.max(2, Math.min(64, parseInt(gridIn.value, 10) || 64));
  const sliceUrl = (version, a) => `/v1/policies/${enc(name)}/slice?version=${enc(version)}&x=${sx ? sx.value : 0}&y=${sy ? sy.value : 1}&grid=${grid()}${a ? `&at=${a.join(',')}` : ''}`;
  function fillDiffOptions() {
    const v = +verSel.value; const keep = diffSel.value;
    const others = versions.filter((x) => x.version !== v);
    diffSel.replaceChildren(...others.map((x) => h('option', { value: String(x.version), text: `v${x.version}${x.current ? ' (current)' : ''}` })));
    if (!others.length) { diffSel.append(h('option', { value: '', text: 'no other version' })); diffSel.disabled = true; return; }
    diffSel.disabled = false;
    const prev = others.find((x) => x.version < v) || others[others.length - 1];
    diffSel.value = others.some((x) => String(x.version) === keep) ? keep : String(prev.version);
  }
  async function load() {
    const my = ++seq;
    status.className = 'msg muted';
    status.textContent = 'Loading slice…';
    try {
      let a = early ? await early : null;
      early = null;
      if (!a || String(a.version) !== verSel.value) a = await api(sliceUrl(verSel.value, at && at.vec), { signal });
      if (my !== seq) return;
      sliceA = a;
      if (!sx) setup(a);
      drawSlice(a);
      status.textContent = `v${a.version}: ${a.grid}×${a.grid} cells, ${fmt((a.support || []).length)} supporting states projected.`;
      loadDiff();
    } catch (e) {
      if (isAbort(e) || my !== seq) return;
      status.className = 'msg error';
      status.textContent = `Slice failed: ${errText(e)}`;
    }
  }
  async function loadDiff() {
    const a = sliceA; const my = ++dseq;
    if (!a || !diffSel.value) { diffCount.textContent = 'Only one version: nothing to compare.'; if (dfig) { dfig.svg.replaceChildren(); dfig.label('Version diff: no other version'); } return; }
    diffCount.textContent = 'Loading…';
    try {
      const b = await api(`/v1/policies/${enc(name)}/slice?version=${enc(diffSel.value)}&x=${a.x.dim}&y=${a.y.dim}&grid=${a.grid}&at=${a.at.join(',')}`, { signal });
      if (my !== dseq || a !== sliceA) return;
      drawDiff(a, b);
    } catch (e) {
      if (isAbort(e) || my !== dseq) return;
      diffCount.textContent = `Diff failed: ${errText(e)}`;
    }
  }
  function setup(a) {
    const names = [...a.state_names, ...(a.feature_names || [])];
    const kinds = [...a.state_names.map(() => 'state'), ...(a.feature_names || []).map(() => 'feature')];
    const opts = a.state_names.map((n, i) => [i, n]);
    sx = selectEl('slice-x', opts, a.x.dim);
    sy = selectEl('slice-y', opts, a.y.dim);
    const loadSoon = debounce(load, 150);
    at = atInputs(atWrap, { cls: 'slice-at', prefix: 'slice-at', names, kinds, onChange: loadSoon });
    at.build(a.at, [a.x.dim, a.y.dim]);
    pairSelects(sx, sy, () => { at.build(at.vec, [+sx.value, +sy.value]); load(); });
    gridIn.addEventListener('input', loadSoon);
    verSel.addEventListener('change', () => { fillDiffOptions(); load(); });
    diffSel.addEventListener('change', loadDiff);
    status.before(h('div', { class: 'controls' }, field('Version', verSel), field('X axis', sx), field('Y axis', sy), field('Grid cells per side', gridIn)),
      fieldset('Values of the other dimensions', atWrap));
    sec.append(maps);
    vfig = figure(maps, { id: 'value-map', cls: 'map', title: 'Value' });
    pfig = figure(maps, { id: 'policy-map', cls: 'map', title: 'Chosen action' });
    fillDiffOptions();
    diffSec.append(h('div', { class: 'controls' }, field('Compare with version', diffSel)), diffCount);
    view.append(diffSec);
    dfig = figure(diffSec, { id: 'diff-map', cls: 'map', title: 'Cells where the chosen action differs' });
  }
  const maskLegend = (a) => {
    const nOut = a.out_of_support.filter(Boolean).length; const nUnk = a.action.filter((x, k) => x == null && !a.out_of_support[k]).length;
    return [['hatch', null, `out of support or unknown under pessimism (${nOut})`], ['unknown', null, `no finite answer (${nUnk})`], ['support', null, 'supporting state']];
  };
  const partialLegend = (a) => {
    const n = (a.partial || []).filter(Boolean).length;
    return n ? [['partial', null, `paler: some action has no score (${n})`]] : [];
  };
  function drawSlice(a) {
    const G = a.grid; const n = G * G;
    const acts = a.actions || [];
    const actName = (i) => (i == null ? null : acts[i] ? acts[i].name : `#${i}`);
    let lo = Infinity; let hi = -Infinity;
    for (let k = 0; k < n; k++) { const v = a.value[k]; if (!a.out_of_support[k] && v != null && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
    if (lo === Infinity) { lo = 0; hi = 1; }
    const sc = seqScale(lo, hi);
    const support = a.support || [];
    const nOut = a.out_of_support.filter(Boolean).length;
    const nPartial = (a.partial || []).filter(Boolean).length;
    drawGridMap(vfig.svg, { grid: G, x: a.x, y: a.y, points: support, pointClass: 'support', pointsClass: 'supports', pointR: 1.6,
      cell: (k) => (a.out_of_support[k] ? { cls: 'masked-out' } : a.value[k] == null ? { fill: UNKNOWN_FILL, cls: 'masked-unknown' } : { fill: sc(a.value[k]) }) });
    drawGridMap(pfig.svg, { grid: G, x: a.x, y: a.y, points: support, pointClass: 'support', pointsClass: 'supports', pointR: 1.6,
      cell: (k) => (a.out_of_support[k] ? { cls: 'masked-out' } : a.action[k] == null ? { fill: UNKNOWN_FILL, cls: 'masked-unknown' }
        : { fill: actionColour(a.action[k]), cls: a.partial && a.partial[k] ? 'partial' : null }) });
    markMapDrawn();
    const nUnkV = a.value.filter((v, k) => v == null && !a.out_of_support[k]).length;
  const nUnkA = a.action.filter((x, k) => x == null && !a.out_of_support[k]).length;
    const axisText = `${a.x.name} (${fmt(a.x.min)} to ${fmt(a.x.max)}) by ${a.y.name} (${fmt(a.y.min)} to ${fmt(a.y.max)}), ${G} by ${G} cells`;
    vfig.label(`Value of policy ${a.name} v${a.version} over ${axisText}: from ${fmt(lo)} to ${fmt(hi)}; ${nOut} cells out of support or unknown under pessimism, ${nUnkV} without a finite value; ${support.length} supporting states.`);
    const counts = acts.map(() => 0);
    for (const x of a.action) if (x != null && counts[x] != null) counts[x]++;
    pfig.label(`Action chosen by policy ${a.name} v${a.version} over ${axisText}: ${acts.map((x, i) => `${x.name} ${counts[i]} cells`).join(', ')}; ${nOut} out of support or unknown under pessimism, ${nUnkA} without a finite answer, ${nPartial} where some action has no score.`);
    vfig.legend.replaceChildren();
    colourBar(vfig.legend, { lo, hi, label: 'value' });
    vfig.legend.append(swatchList(maskLegend(a)));
    pfig.legend.replaceChildren(swatchList([...acts.map((x, i) => ['', actionColour(i), `${x.name}${x.params && x.params.length ? ` (${fmtList(x.params)})` : ''} — ${counts[i]}`]), ...maskLegend(a), ...partialLegend(a)]));
    const base = (k) => { const i = k % G; const j = Math.floor(k / G); return [i, j, fmt(cellCentre(a.x, G, i)), fmt(cellCentre(a.y, G, j))]; };
    vfig.setNumbers(() => {
      const rows = []; for (let k = 0; k < n; k++) rows.push([...base(k), fmt(a.value[k]), fmt(!!a.out_of_support[k])]);
      return numbersTable(`Value per cell (v${a.version})`, ['i', 'j', a.x.name, a.y.name, 'value', 'out of support'], rows);
    });
    pfig.setNumbers(() => {
      const rows = []; for (let k = 0; k < n; k++) rows.push([...base(k), actName(a.action[k]) || '—', fmt(!!(a.partial && a.partial[k])), fmt(!!a.out_of_support[k])]);
      return numbersTable(`Chosen action per cell (v${a.version})`, ['i', 'j', a.x.name, a.y.name, 'action', 'some action unscored', 'out of support'], rows);
    });
    if (dfig) { dfig.svg.replaceChildren(); diffCount.textContent = 'Loading…'; }
  }
  function drawDiff(a, b) {
    const G = a.grid; const n = G * G;
    const nameOf = (s, i) => (i == null ? null : s.actions && s.actions[i] ? s.actions[i].name : `#${i}`);
    const changed = new Array(n); let c = 0;
    for (let k = 0; k < n; k++) { changed[k] = nameOf(a, a.action[k]) !== nameOf(b, b.action[k]); if (changed[k]) c++; }
    drawGridMap(dfig.svg, { grid: G, x: a.x, y: a.y, cell: (k) => (changed[k] ? { fill: CHANGED_FILL, cls: 'changed' } : { fill: SAME_FILL }) });
    const share = `${fmt((100 * c) / n, 3)}%`;
    diffCount.textContent = `${c} of ${n} cells (${share}) choose a different action in v${b.version} than in v${a.version}.`;
    dfig.label(`Diff of the chosen action, v${a.version} against v${b.version}, over ${a.x.name} by ${a.y.name}, ${G} by ${G} cells: ${c} cells differ (${share}).`);
    dfig.legend.replaceChildren(swatchList([['', CHANGED_FILL, `action differs (${c})`], ['', SAME_FILL, `same action (${n - c})`]]));
    dfig.setNumbers(() => {
      const rows = [];
      for (let k = 0; k < n; k++) {
        const i = k % G; const j = Math.floor(k / G);
        rows.push([i, j, fmt(cellCentre(a.x, G, i)), fmt(cellCentre(a.y, G, j)), nameOf(a, a.action[k]) || '—', nameOf(b, b.action[k]) || '—', changed[k] ? 'changed' : '']);
      }
      return numbersTable(`Chosen action per cell, v${a.version} and v${b.version}`, ['i', 'j', a.x.name, a.y.name, `v${a.version}`, `v${b.version}`, 'changed'], rows);
    });
  }
  load();
}

// --- moments
async function viewMoments(view, route, signal) {
  startView(view, 'Moments explorer');
  view.append(h('p', { class: 'hint', text: 'Estimate the first moment μ of the state shift per action at one point (s, c), with each of the three estimators.' }));
  const list = await api('/v1/datasets', { signal });
  if (!list || !list.length) { view.append(msg('No datasets yet.', 'muted')); return; }
  const initial = list.find((d) => d.id === route.arg) || list[0];
  const dsSel = selectEl('moments-dataset', list.map((d) => [d.id, `${d.name} (${shortId(d.id)})`]), initial.id);
  const coords = h('div', { class: 'at-inputs' });
  const run = h('button', { type: 'button', id: 'moments-run', class: 'primary', text: 'Estimate' });
  const status = h('p', { class: 'msg muted', 'aria-live': 'polite' });
  const out = h('div', { class: 'moments-out' });
  view.append(h('div', { class: 'controls' }, field('Dataset', dsSel)),
    fieldset('Point (state, then features)', coords), h('div', { class: 'controls' }, run), status, out);
  let ds = initial;
  function buildCoords(d, preset) {
    ds = d;
    const dims = dimsOf(d);
    coords.replaceChildren(...dims.map(({ name: n, kind, b, hint }, k) => {
      const def = preset && preset.length === dims.length && Number.isFinite(preset[k]) ? preset[k] : b ? (b[0] + b[1]) / 2 : 0;
      return field(`${n} (${kind})`, numberInput(`moments-coord-${k}`, round6(def), { class: 'moments-coord', 'data-dim': k }), hint);
    }));
  }
  const preset = (route.query.get('at') || '').split(',').filter((x) => x !== '').map(Number);
  buildCoords(initial, route.arg === initial.id ? preset : null);
  dsSel.addEventListener('change', () => {
    const d = list.find((x) => x.id === dsSel.value);
    if (!d) return;
    buildCoords(d, null);
    out.replaceChildren();
    history.replaceState(null, '', `#/moments/${enc(d.id)}`);
  });
  let seq = 0;
  run.addEventListener('click', async () => {
    const point = [...coords.querySelectorAll('input.moments-coord')].sort((p, q) => p.dataset.dim - q.dataset.dim).map((i) => parseFloat(i.value));
    if (point.some((v) => !Number.isFinite(v))) { status.className = 'msg error'; status.textContent = 'Every coordinate needs a number.'; return; }
    const my = ++seq; const d = ds;
    run.disabled = true;
    status.className = 'msg muted';
    status.textContent = 'Estimating with regression, IPW and DR…';
    const answers = await Promise.allSettled(ESTIMATORS.map((e) => api(`/v1/datasets/${enc(d.id)}/moments`,
      { method: 'POST', signal, body: { estimator: { estimator: e }, points: [point] } })));
    if (signal.aborted) return;
    run.disabled = false;
    if (my !== seq) return;
    const failed = answers.filter((a) => a.status === 'rejected').length;
    status.textContent = failed ? `${failed} of 3 estimators failed; see the table.` : `Estimated at (${point.map((v) => fmt(v)).join(', ')}).`;
    renderMoments(out, d, answers);
  });
}
function renderMoments(out, d, answers) {
  const sch = d.schema;
  const sn = sch.state.map((s) => s.name);
  const tbody = h('tbody'); const diagRows = [];
  let frame = null;
  sch.actions.forEach((act, ai) => {
    ESTIMATORS.forEach((est, ei) => {
      const ans = answers[ei];
      const tr = h('tr', { 'data-action': act.name, 'data-estimator': est });
      if (ei === 0) tr.className = 'group-start';
      const first = h('th', { scope: 'row' }, swatch(ai), act.name);
      if (ans.status === 'rejected') {
        tr.append(...[first, td(est), h('td', { colspan: 7, class: 'error-text', text: errText(ans.reason) })]);
      } else {
        const r = ans.value; if (frame == null && r) frame = r.frame;
        const pt = r && r.points && r.points[0];
        const am = pt && pt.actions ? pt.actions.find((x) => x.action === act.name) || pt.actions[ai] : null;
        if (!am) tr.append(...[first, td(est), h('td', { colspan: 7, class: 'muted', text: 'no answer for this action' })]);
        else {
          const g = am.diagnostics || {};
          const flags = [g.overlap ? `overlap ${g.overlap}` : null, g.fallback ? 'DR fallback' : null, g.psd_projected ? 'σ projected' : null].filter(Boolean).join(', ') || '—';
          tr.append(...[first, td(est), td(fmtList(am.mu), 'num'), td(fmtList(am.mu_se), 'num'),
            td(fmt(g.ess), 'num'), td(fmt(g.n_a), 'num'),
            td(fmt(g.defined)), td(fmt(g.unknown)), td(flags)]);
          if (g.defined === false || g.unknown) tr.classList.add('flagged');
          diagRows.push([act.name, est, fmt(g.e_min), fmt(g.e_max), fmt(g.n_clipped), fmt(g.weight_ratio), fmt(g.radius), fmt(g.psd_projected), fmtList(am.sigma)]);
        }
      }
      tbody.append(tr);
    });
  });
  const dl = sn.map((n) => `Δ${n}`).join(', ');
  out.replaceChildren(
    frame != null ? h('p', { class: 'hint', text: `Frame of μ: ${cellText(frame)}` }) : null,
    h('div', { class: 'table-scroll' }, h('table', { id: 'moments-table', class: 'data' },
      h('caption', { text: `μ per action and estimator (components ${dl})` }),
      thead(['Action', 'Estimator', `μ (${dl})`, 'SE of μ', 'ESS', 'n_a', 'Defined', 'Unknown', 'Overlap / DR fallback']),
      tbody)),
    diagRows.length ? h('details', null, h('summary', { text: 'More diagnostics (ê range, clipping, radius, σ)' }),
      numbersTable('Diagnostics', ['action', 'estimator', 'ê min', 'ê max', 'clipped', 'Σw/|N|', 'radius', 'σ projected', 'σ (row-major)'], diagRows)) : null);
}

const ROUTES = {
  datasets: (v, r, s) => (r.arg ? viewDataset(v, r, s) : viewDatasets(v, r, s)),
  jobs: (v, r, s) => (r.arg ? viewJob(v, r, s) : viewJobs(v, r, s)),
  policies: (v, r, s) => (r.arg ? viewPolicy(v, r, s) : viewPolicies(v, r, s)),
  moments: viewMoments,
};

function start() {
  setupAuth();
  window.addEventListener('hashchange', () => { navigated = true; render(); });
  render();
}
if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', start);
else start();
})();
