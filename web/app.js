// expectd's page: the overview of streams, one stream's view and the models, from the public API
// and its Server-Sent Events. The token (when the server asks for one) is kept in this tab's
// sessionStorage and sent as a header: events are read with fetch() streaming, not EventSource,
// which cannot send headers, so the token never goes into a URL.
'use strict';

// The server's alarm threshold on the fault score (FAULT_ALARM_SCORE).
const ALARM = 0.99;
const PAGE_SIZE = 50;
const SPARK_POINTS = 40;
const CHART_POINTS = 300;
// Images are fetched at most this often, and never before the last ones were shown.
const MAX_FPS = 15;
const SVG = 'http://www.w3.org/2000/svg';
const TOKEN_KEY = 'expectd.token';

const main = document.getElementById('main');
const live = document.getElementById('live');
let token = sessionStorage.getItem(TOKEN_KEY);
let asking = null;
let view = null;  // the current view; has stop()
let models = null;

function el(tag, attrs = {}, ...children) {
  const e = tag.startsWith('svg:') ? document.createElementNS(SVG, tag.slice(4)) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') e.textContent = v; else if (k === 'class') e.setAttribute('class', v); else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function sleep(ms) { return new Promise(r => setTimeout(r, ms)); }

function askToken() {
  if (!asking) {
    asking = new Promise(resolve => {
      const dialog = document.getElementById('token-dialog');
      const input = document.getElementById('token-input');
      document.getElementById('token-form').onsubmit = () => {
        token = input.value.trim();
        sessionStorage.setItem(TOKEN_KEY, token);
        input.value = '';
        asking = null;
        resolve();
      };
      dialog.showModal();
    });
  }
  return asking;
}

// fetch() with the token; a 401 asks for a token and tries again.
async function api(path, options = {}) {
  for (;;) {
    const headers = Object.assign({}, options.headers || {});
    if (token) headers.Authorization = 'Bearer ' + token;
    const r = await fetch(path, Object.assign({}, options, { headers }));
    if (r.status !== 401) return r;
    await askToken();
  }
}

async function json(path) {
  const r = await api(path);
  if (!r.ok) throw new Error(path + ': ' + r.status);
  return r.json();
}

// Reads a Server-Sent Events stream with fetch(), reconnecting with Last-Event-ID; calls
// onEvent(name, data, id) for each event. Returns a function that stops it.
function subscribe(path, onEvent, lastId = null, onOpen = () => {}) {
  const abort = new AbortController();
  (async () => {
    while (!abort.signal.aborted) {
      try {
        const headers = { Accept: 'text/event-stream' };
        if (lastId !== null) headers['Last-Event-ID'] = String(lastId);
        const r = await api(path, { headers, signal: abort.signal });
        if (r.status === 404) { onEvent('missing', null, null); return; }
        if (!r.ok || !r.body) throw new Error(String(r.status));
        live.textContent = 'live'; live.classList.add('on');
        onOpen();
        const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
        let buffer = '';
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer += value;
          let end;
          while ((end = buffer.indexOf('\n\n')) >= 0) {
            const block = buffer.slice(0, end);
            buffer = buffer.slice(end + 2);
            let name = 'message', data = '', id = null;
            for (const line of block.split('\n')) {
              if (line.startsWith('id:')) id = line.slice(3).trim();
              else if (line.startsWith('event:')) name = line.slice(6).trim();
              else if (line.startsWith('data:')) data += line.slice(5).trimStart();
            }
            if (id !== null) lastId = id;
            if (data) onEvent(name, JSON.parse(data), id);
          }
        }
      } catch (e) {
        if (abort.signal.aborted) return;
      }
      live.textContent = 'reconnecting'; live.classList.remove('on');
      await sleep(1000);
    }
  })();
  return () => abort.abort();
}

function since(ms) {
  const s = Math.max(0, (Date.now() - ms) / 1000);
  if (s < 1) return 'now';
  if (s < 60) return Math.round(s) + ' s ago';
  if (s < 3600) return Math.round(s / 60) + ' min ago';
  return Math.round(s / 3600) + ' h ago';
}

function points(values, width, height, max = 1) {
  const n = values.length;
  return values.map((v, i) => {
    const x = n > 1 ? (i / (n - 1)) * width : 0;
    return x.toFixed(1) + ',' + (height - (Math.min(v, max) / max) * height).toFixed(1);
  }).join(' ');
}

async function catalogue() {
  if (!models) models = (await json('/v1/models')).models;
  return models;
}

// ---- overview ----

// Recent fault scores of every stream the overview has heard of (for the sparklines).
const history = new Map();

function remember(name, score) {
  let h = history.get(name);
  if (!h) { h = []; history.set(name, h); }
  h.push(score);
  if (h.length > SPARK_POINTS) h.shift();
}

function overview(params) {
  const prefix = params.get('prefix') || '';
  const after = params.get('after') || '';
  const rows = new Map();
  const dirty = new Set();
  let stopped = false, refetch = null, frame = null;
  const filter = el('input', { type: 'search', id: 'prefix', placeholder: 'name prefix', value: prefix });
  const prev = el('button', { id: 'prev', text: '‹ first' });
  const next = el('button', { id: 'next', text: 'next ›' });
  const count = el('span', { class: 'count', id: 'count' });
  const body = el('tbody', { id: 'streams' });
  main.replaceChildren(
    el('h1', { text: 'Streams' }),
    el('div', { class: 'toolbar' }, filter, prev, next, count),
    el('table', {}, el('thead', {}, el('tr', {}, ...['stream', 'model', 'frames', 'last seq', 'last seen', 'fault score', 'recent', 'alarm'].map(t => el('th', { text: t })))), body));
  const go = (p, a) => { location.hash = '#/?' + new URLSearchParams(Object.entries({ prefix: p, after: a }).filter(([, v]) => v)); };
  let typing = null;
  filter.oninput = () => { clearTimeout(typing); typing = setTimeout(() => go(filter.value.trim(), ''), 250); };
  prev.onclick = () => go(prefix, '');
  prev.disabled = !after;

  function row(s) {
    const cells = {
      stream: el('td', {}, el('a', { href: '#/stream/' + encodeURIComponent(s.stream), text: s.stream })),
      model: el('td'), frames: el('td', { class: 'num' }), seq: el('td', { class: 'num' }), seen: el('td'),
      score: el('td', { class: 'num score' }), spark: el('td'), alarm: el('td'),
    };
    const line = el('svg:polyline');
    cells.spark.append(el('svg:svg', { class: 'spark', viewBox: '0 0 120 22', preserveAspectRatio: 'none' }, line));
    const tr = el('tr', { 'data-stream': s.stream }, ...Object.values(cells));
    const r = { tr, cells, line, s };
    rows.set(s.stream, r);
    draw(r);
    return tr;
  }

  function draw(r) {
    const { s, cells } = r;
    const alarm = s.alarm ?? s.last_fault_score >= ALARM;
    cells.model.textContent = s.model;
    cells.frames.textContent = s.frames_seen;
    cells.seq.textContent = s.last_seq;
    cells.seen.textContent = since(s.last_seen_unix_ms);
    cells.score.textContent = s.last_fault_score.toFixed(3);
    cells.score.dataset.score = String(s.last_fault_score);
    cells.alarm.replaceChildren(el('span', { class: 'badge', text: alarm ? 'ALARM' : 'ok' }));
    r.tr.classList.toggle('alarm', alarm);
    r.tr.dataset.alarm = alarm ? 'on' : 'off';
    r.line.setAttribute('points', points(history.get(s.stream) || [s.last_fault_score], 120, 22));
  }

  async function load() {
    const q = new URLSearchParams({ limit: String(PAGE_SIZE) });
    if (prefix) q.set('prefix', prefix);
    if (after) q.set('after', after);
    const page = await json('/v1/streams?' + q);
    if (stopped) return;
    rows.clear();
    for (const s of page.streams) if (!history.has(s.stream)) remember(s.stream, s.last_fault_score);
    body.replaceChildren(...page.streams.map(row));
    next.disabled = !page.next;
    next.onclick = () => go(prefix, page.next);
    count.textContent = page.streams.length ? `${page.streams[0].stream} … ${page.streams[page.streams.length - 1].stream}` : 'no streams';
    // For the tests: when the first page was on screen, in ms since navigation.
    if (!main.dataset.renderedAt) main.dataset.renderedAt = String(Math.round(performance.now()));
  }

  // New or removed streams may move the page's boundaries: read it again, at most once a second.
  function reload() { if (!refetch) refetch = setTimeout(() => { refetch = null; load(); }, 1000); }

  function paint() {
    frame = null;
    for (const name of dirty) { const r = rows.get(name); if (r) draw(r); }
    dirty.clear();
  }

  const unsubscribe = subscribe('/v1/events', (name, data) => {
    if (!data || !data.stream) return;
    if (name === 'stepped' || name === 'created') {
      remember(data.stream, data.last_fault_score);
      const r = rows.get(data.stream);
      if (r) { r.s = data; dirty.add(data.stream); if (!frame) frame = requestAnimationFrame(paint); }
      else if (name === 'created' && data.stream.startsWith(prefix) && data.stream > after) reload();
    } else if (name === 'deleted' || name === 'evicted') {
      history.delete(data.stream);
      if (rows.has(data.stream)) reload();
    }
  });
  const ticker = setInterval(() => { for (const r of rows.values()) r.cells.seen.textContent = since(r.s.last_seen_unix_ms); }, 1000);
  load();
  return { stop() { stopped = true; unsubscribe(); clearInterval(ticker); clearTimeout(refetch); } };
}

// ---- one stream ----

const LAYERS = ['input', 'expectation', 'difference', 'filtered'];

function card(m) {
  const dl = el('dl', { class: 'card', id: 'model-card' });
  const add = (k, v) => dl.append(el('dt', { text: k }), el('dd', { text: v, 'data-field': k }));
  add('model', m.name); add('kind', m.kind); add('input', `${m.input.rows} × ${m.input.cols}`);
  add('range', `${m.input.range[0]} … ${m.input.range[1]}`); add('role', m.role);
  add('expectation', m.expectation); add('output', m.output.type); add('version', m.version);
  return dl;
}

function streamView(name) {
  let stopped = false;
  const status = el('div', { class: 'status', id: 'status', text: 'waiting for a frame…' });
  const scores = [];
  const chartLine = el('svg:polyline', { class: 'scores', id: 'chart-line', points: '' });
  const chart = el('svg:svg', { class: 'chart', id: 'chart', viewBox: '0 0 640 140', preserveAspectRatio: 'none' },
    el('svg:line', { class: 'threshold', x1: 0, x2: 640, y1: (140 * (1 - ALARM)).toFixed(2), y2: (140 * (1 - ALARM)).toFixed(2) }),
    el('svg:text', { x: 4, y: 12, text: `alarm ≥ ${ALARM}` }), chartLine);
  const views = el('div', { class: 'cols' });
  main.replaceChildren(el('h1', { text: name }), status, views, el('h2', { text: 'Fault score' }), chart);
  let model = null, latest = null, shown = -1, fetching = false, lastFetch = 0, raf = null;
  const urls = {};
  const imgs = {};
  let overlay = null, plot = null;
  // Steps that came before the model card did.
  const early = [];
  const plotReady = () => overlay !== null || plot !== null;

  function build(m) {
    const image = m.input.rows > 1;
    const parts = [];
    if (image) {
      const layers = el('div', { class: 'layers' });
      for (const layer of LAYERS) {
        const img = el('img', { alt: layer, id: 'layer-' + layer, 'data-layer': layer });
        imgs[layer] = img;
        const frame = el('div', { class: 'frame' }, img);
        if (layer === 'input') {
          overlay = el('svg:svg', { class: 'overlay', id: 'overlay', viewBox: `0 0 ${m.input.cols} ${m.input.rows}`, preserveAspectRatio: 'none' });
          frame.append(overlay);
        }
        layers.append(el('figure', {}, el('figcaption', { text: layer }), frame));
      }
      parts.push(layers);
    } else {
      plot = el('svg:svg', { class: 'plot', id: 'trace-plot', viewBox: '0 0 640 220', preserveAspectRatio: 'none' });
      parts.push(el('figure', {}, el('figcaption', { text: 'actual (solid), expected (dashed), difference (shaded)' }), plot));
    }
    views.replaceChildren(...parts, card(m));
  }

  function drawOverlay(o) {
    if (!overlay || !o) return;
    const shapes = [];
    const hand = (out, partner) => {
      const cls = partner ? ' partner' : '';
      if (out.track) shapes.push(el('svg:circle', { class: 'region' + cls, cx: out.track.x, cy: out.track.y, r: out.track.radius }));
      if (typeof out.y === 'number') shapes.push(el('svg:circle', { class: 'hand' + cls, cx: out.x, cy: out.y, r: 1.2, 'data-x': out.x, 'data-y': out.y }));
    };
    if (typeof o.x === 'number' && typeof o.y !== 'number') {
      // A lane marking: its position across the road.
      shapes.push(el('svg:line', { class: 'marker', id: 'marker', x1: o.x, x2: o.x, y1: 0, y2: model.input.rows, 'data-x': o.x }));
    } else if (typeof o.x === 'number') {
      hand(o, false);
      if (o.partner) hand(o.partner, true);
    }
    overlay.replaceChildren(...shapes);
  }

  function drawTrace(e) {
    const t = e.trace;
    if (!plot || !t) return;
    const [low, high] = model.input.range;
    const all = t.input.concat(t.expectation || []);
    const lo = Math.min(low, ...all), hi = Math.max(high === low ? low + 1 : Math.min(high, Math.max(...all) * 1.1), ...all);
    const xy = (v, i) => [((i / Math.max(1, t.input.length - 1)) * 640).toFixed(1), (210 - ((v - lo) / (hi - lo || 1)) * 200).toFixed(1)];
    const line = vs => vs.map((v, i) => xy(v, i).join(',')).join(' ');
    const shapes = [];
    if (t.expectation) {
      const band = t.input.map((v, i) => xy(v, i).join(',')).concat(t.expectation.map((v, i) => xy(v, i).join(',')).reverse());
      shapes.push(el('svg:polygon', { class: 'diff', points: band.join(' ') }));
      shapes.push(el('svg:polyline', { class: 'expected', id: 'expected', points: line(t.expectation) }));
    }
    shapes.push(el('svg:polyline', { class: 'actual', id: 'actual', points: line(t.input), 'data-points': t.input.length }));
    const fault = e.output && e.output.fault_type;
    shapes.push(el('svg:text', { x: 8, y: 16, id: 'fault-type', text: fault ? 'fault: ' + fault : (e.output && 'fault' in e.output ? 'normal' : '') }));
    plot.replaceChildren(...shapes);
  }

  // The images of the last frame; `latest` (if any) is the step they show.
  async function fetchImages() {
    const e = latest;
    fetching = true;
    lastFetch = performance.now();
    const got = await Promise.all(LAYERS.map(async layer => {
      try {
        const r = await api(`/v1/streams/${encodeURIComponent(name)}/view.png?layer=${layer}&scale=1`);
        return r.ok ? URL.createObjectURL(await r.blob()) : null;
      } catch (_) { return null; }
    }));
    if (stopped) { got.forEach(u => u && URL.revokeObjectURL(u)); return; }
    await Promise.all(LAYERS.map((layer, i) => new Promise(resolve => {
      const img = imgs[layer];
      if (!got[i]) { resolve(); return; }
      img.onload = img.onerror = () => resolve();
      img.src = got[i];
      if (urls[layer]) URL.revokeObjectURL(urls[layer]);
      urls[layer] = got[i];
    })));
    fetching = false;
    if (e) {
      drawOverlay(e.output);
      shown = e.seq;
      main.dataset.shownSeq = String(e.seq);
    }
    // A step may have come while these were fetched.
    if (!raf) raf = requestAnimationFrame(tick);
  }

  // Images: at the stream's rate up to MAX_FPS, and only once the last ones are on screen.
  function tick(now) {
    raf = null;
    if (stopped || !latest || latest.seq === shown || fetching) return;
    if (now - lastFetch < 1000 / MAX_FPS) { raf = requestAnimationFrame(tick); return; }
    if (model.input.rows > 1) fetchImages();
    else { drawTrace(latest); shown = latest.seq; main.dataset.shownSeq = String(latest.seq); }
  }

  function show(e) {
    latest = e;
    scores.push(e.fault_score);
    if (scores.length > CHART_POINTS) scores.shift();
    chartLine.setAttribute('points', points(scores, 640, 140));
    chart.dataset.points = String(scores.length);
    const label = e.output && (e.output.label ?? e.output.fault_type);
    status.replaceChildren('seq ', el('b', { text: e.seq, id: 'seq' }), e.gap ? ' (after a gap)' : '',
      ' · fault score ', el('b', { text: e.fault_score.toFixed(4), id: 'score', 'data-score': e.fault_score }),
      ' · statistic ', el('b', { text: e.statistic === null ? '–' : e.statistic.toFixed(4) }),
      label ? ' · ' : '', label ? el('b', { text: label }) : '',
      ' · ', el('span', { class: 'badge' + (e.alarm ? ' alarm' : ''), text: e.alarm ? 'ALARM' : 'ok', id: 'alarm' }));
    if (!raf) raf = requestAnimationFrame(tick);
  }

  (async () => {
    const summary = await api('/v1/streams/' + encodeURIComponent(name));
    if (!summary.ok) { status.replaceChildren(el('span', { class: 'gone', text: 'no such stream' })); return; }
    const s = await summary.json();
    model = (await catalogue()).find(m => m.name === s.model);
    if (stopped || !model) return;
    build(model);
    if (model.input.rows > 1 && !latest) fetchImages();
    early.splice(0).forEach(show);
  })();
  // From id 0: whatever the server still holds of this stream's recent steps, then live.
  const unsubscribe = subscribe('/v1/streams/' + encodeURIComponent(name) + '/events', (event, data) => {
    if (event === 'step') { if (model && plotReady()) show(data); else early.push(data); }
    else if (event === 'deleted' || event === 'evicted' || event === 'missing') {
      status.append(' · ', el('span', { class: 'gone', text: event === 'missing' ? 'no such stream' : 'stream ' + event }));
      unsubscribe();
    }
  }, 0, () => { main.dataset.subscribed = 'yes'; });
  return { stop() { stopped = true; unsubscribe(); Object.values(urls).forEach(u => URL.revokeObjectURL(u)); } };
}

// ---- models ----

function modelsView() {
  const body = el('tbody', { id: 'models' });
  main.replaceChildren(el('h1', { text: 'Models' }),
    el('table', {}, el('thead', {}, el('tr', {}, ...['name', 'kind', 'input', 'range', 'role', 'expectation', 'output', 'version'].map(t => el('th', { text: t })))), body));
  catalogue().then(list => body.replaceChildren(...list.map(m => el('tr', { 'data-model': m.name },
    ...[m.name, m.kind, `${m.input.rows} × ${m.input.cols}`, `${m.input.range[0]} … ${m.input.range[1]}`, m.role, m.expectation,
      m.output.type + (m.output.labels ? ': ' + m.output.labels.join(', ') : m.output.axes ? ': ' + m.output.axes.join(', ') : m.output.fault_types ? ': ' + m.output.fault_types.join(', ') : ''),
      m.version].map(t => el('td', { text: t }))))));
  return { stop() {} };
}

function route() {
  if (view) view.stop();
  for (const k of Object.keys(main.dataset)) delete main.dataset[k];
  const hash = location.hash.replace(/^#/, '') || '/';
  const [path, query] = hash.split('?');
  document.getElementById('nav-streams').classList.toggle('current', path === '/' || path.startsWith('/stream/'));
  document.getElementById('nav-models').classList.toggle('current', path === '/models');
  if (path.startsWith('/stream/')) view = streamView(decodeURIComponent(path.slice('/stream/'.length)));
  else if (path === '/models') view = modelsView();
  else view = overview(new URLSearchParams(query || ''));
}

window.addEventListener('hashchange', route);
route();
