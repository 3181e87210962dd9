// The page of `ptdamp monitor` (service/monitor/server.py). The monitor sends buckets of
// min/max/last on one grid of the bus clock; this page merges them into its own pixel columns
// for the window shown, so a peak narrower than a pixel still reaches the screen. Frozen and
// zoomed in, it asks the monitor for the kept samples themselves, reduced to its columns.
// window.monitor holds what is shown, for a person at the console and for the browser test.
"use strict";

const M = window.monitor = {
  hello: null, now: 0, receivedAt: 0, frozen: null, exact: null, cursors: [], changes: [],
  markers: [], figures: null, dropped: 0, drawn: {frames: 0, t0: 0, t1: 0}, health: null,
};
const store = {};  // series -> {s: first index in use, k, lo, hi, last}
const MM = 1e3;  // the plots show metres as millimetres
const SCALE = {x_b: MM, r: MM, error: MM};
const COLORS = {x_b: "#1f5fbf", r: "#d08000", error: "#b02040", command: "#222", u_k: "#1f9f5f",
                u_k1: "#8f3fbf", demand: "#d08000", applied: "#d03030"};
const LABEL = {x_b: "body position", r: "target", error: "x_B − r", command: "command sent", u_k: "u(k)",
               u_k1: "u(k+1)", demand: "demand", applied: "applied force"};
const LANE_COLORS = {
  mode: {0: "#999", 1: "#5b5", 2: "#f90"},
  supervisor: {0: "#e8f0e8", 1: "#ee5", 2: "#f90", 3: "#e33"},
};
const $ = id => document.getElementById(id);
const plots = {};
let downX = null;  // where the mouse went down: a click that moved is a zoom's drag, not a cursor

// --- the link -----------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { $("link").textContent = "connected"; $("link").className = "good"; };
  ws.onclose = () => {
    $("link").textContent = "not connected: retrying"; $("link").className = "bad";
    setTimeout(connect, 1000);
  };
  ws.onmessage = ev => {
    const m = JSON.parse(ev.data);
    ({hello, update, dropped})[m.kind](m);
  };
}

function hello(m) {
  M.hello = m;
  M.changes = m.changes.slice();
  for (const s of m.series) store[s.name] = {s: 0, k: [], lo: [], hi: [], last: []};
  if (!plots.position) build();
  figures(m);
}

function update(m) {
  for (const [name, c] of Object.entries(m.series)) {
    const st = store[name];
    for (let i = 0; i < c.k.length; i++) {
      st.k.push(c.k[i]); st.lo.push(c.lo[i]); st.hi.push(c.hi[i]); st.last.push(c.last[i]);
    }
  }
  for (const ch of m.changes) M.changes.push(ch);
  M.now = m.now; M.receivedAt = performance.now();
  trim();
  figures(m);
}

function dropped(m) { M.dropped = m.total; }

function trim() {  // keep what the monitor keeps, no more
  const oldest = (M.now - M.hello.keep_seconds) / M.hello.bucket;
  for (const st of Object.values(store)) {
    while (st.s < st.k.length && st.k[st.s] < oldest) st.s++;
    if (st.s > 4096) {
      for (const key of ["k", "lo", "hi", "last"]) st[key] = st[key].slice(st.s);
      st.s = 0;
    }
  }
  const t0 = M.now - M.hello.keep_seconds;
  let i = 0;
  while (i < M.changes.length - 1 && M.changes[i + 1][0] < t0) i++;  // the one before the window stays: its value
  if (i > 0) M.changes.splice(0, i);
}

// --- pixel columns ------------------------------------------------------------------------
function firstAtOrAfter(a, from, x) {
  let lo = from, hi = a.length;
  while (lo < hi) { const mid = (lo + hi) >> 1; if (a[mid] < x) lo = mid + 1; else hi = mid; }
  return lo;
}

function columnsOf(name, t0, t1, W) {
  const lo = new Array(W).fill(null), hi = new Array(W).fill(null), last = new Array(W).fill(null);
  const ex = M.exact;
  if (ex && ex.t0 === t0 && ex.t1 === t1 && ex.columns === W) {  // the monitor's own reduction
    const c = ex.series[name];
    if (c) for (let i = 0; i < c.k.length; i++) { lo[c.k[i]] = c.lo[i]; hi[c.k[i]] = c.hi[i]; last[c.k[i]] = c.last[i]; }
    return {lo, hi, last, before: beforeOf(name, t0)};
  }
  const st = store[name], b = M.hello.bucket, dt = (t1 - t0) / W;
  let i = firstAtOrAfter(st.k, st.s, Math.floor(t0 / b));
  for (; i < st.k.length; i++) {
    const c = Math.floor((st.k[i] * b - t0) / dt);
    if (c >= W) break;
    if (c < 0) continue;
    if (lo[c] === null || st.lo[i] < lo[c]) lo[c] = st.lo[i];
    if (hi[c] === null || st.hi[i] > hi[c]) hi[c] = st.hi[i];
    last[c] = st.last[i];
  }
  return {lo, hi, last, before: beforeOf(name, t0)};
}

function beforeOf(name, t0) {  // the value a step holds as it enters the window
  const st = store[name], i = firstAtOrAfter(st.k, st.s, Math.floor(t0 / M.hello.bucket)) - 1;
  return i >= st.s ? st.last[i] : null;
}

// --- plots --------------------------------------------------------------------------------
function plotOpts(el, label, series, height, extra = {}) {
  return Object.assign({
    width: el.clientWidth, height, scales: {x: {time: true}},
    series: [{}, ...series], axes: [{}, {label, size: 64}],
    cursor: {sync: {key: "t"}, drag: {x: true, y: false, setScale: false}},
    legend: {live: true},
    hooks: {draw: [drawMarks], setSelect: [zoomTo]},
  }, extra);
}

// the column's largest and smallest sample: drawn through every column, the two lines are the
// envelope (a fill between them cost the page a third of its frame time, rasterised on the CPU)
const band = name => [
  {label: LABEL[name] + " max", stroke: COLORS[name], width: 1},
  {label: LABEL[name] + " min", stroke: COLORS[name], width: 1},
];
const step = name => ({label: LABEL[name], stroke: COLORS[name], width: 1.5, spanGaps: true,
                       paths: uPlot.paths.stepped({align: 1})});

const LAYOUT = {
  position: {series: [["x_b", "band"], ["r", "step"]], label: "position [mm]", height: 200},
  error: {series: [["error", "band"]], label: "error [mm]", height: 130},
  force: {series: [["command", "step"], ["u_k", "step"], ["u_k1", "step"], ["demand", "step"], ["applied", "step"]],
          label: "force [N]", height: 200},
};

function build() {
  for (const [name, lay] of Object.entries(LAYOUT)) {
    const el = $("p-" + name), series = [];
    for (const [s, kind] of lay.series) series.push(...(kind === "band" ? band(s) : [step(s)]));
    const u = new uPlot(plotOpts(el, lay.label, series, lay.height), [[0], ...series.map(() => [null])], el);
    plots[name] = u;
    listen(u);
  }
  const lanes = laneRows();
  const el = $("p-lanes");
  plots.lanes = new uPlot(plotOpts(el, "", [{show: false}], 30 + 14 * lanes.length, {
    scales: {x: {time: true}, y: {range: [0, lanes.length]}},
    axes: [{}, {size: 140, font: "11px sans-serif", splits: () => lanes.map((_, i) => lanes.length - i - 0.5),
                values: () => lanes.map(r => r.name), gap: 2}],
    legend: {show: false},
    hooks: {draw: [drawLanes, drawMarks], setSelect: [zoomTo]},
  }), [[0, 1], [null, null]], el);
  listen(plots.lanes);
  const hel = $("p-latency");
  plots.latency = new uPlot({
    width: hel.clientWidth || 320, height: 140, scales: {x: {time: false}},
    series: [{label: "ms"}, {label: "answers", fill: "#79c", stroke: "#579", paths: uPlot.paths.bars({size: [1, 40]})}],
    axes: [{label: "trigger → command [ms]"}, {size: 40}], legend: {show: false}, cursor: {show: false},
  }, [[0], [0]], hel);
  window.addEventListener("resize", () => {
    for (const [name, u] of Object.entries(plots)) u.setSize({width: $("p-" + name).clientWidth, height: u.height});
  });
}

function laneRows() {
  const L = M.hello.lanes, rows = [{name: "mode", lane: "mode"}, {name: "supervisor", lane: "supervisor"}];
  for (const lane of ["faults", "rules"])
    for (const [bit, name] of Object.entries(L[lane].bits)) rows.push({name: `${lane === "rules" ? "rule" : "fault"} ${name.replace("_", " ")}`, lane, bit: +bit});
  return rows;
}

function segments(lane, t1) {  // [t from, t to, value] of one lane, from its changes
  const out = [];
  let cur = null;
  for (const [t, l, v] of M.changes) {
    if (l !== lane) continue;
    if (cur) out.push([cur[0], t, cur[1]]);
    cur = [t, v];
  }
  if (cur) out.push([cur[0], Math.max(t1, cur[0]), cur[1]]);
  return out;
}

function drawLanes(u) {
  const ctx = u.ctx, rows = laneRows(), {top, height} = u.bbox, rh = height / rows.length;
  const t1 = u.scales.x.max;
  ctx.save();
  rows.forEach((row, i) => {
    const y = top + i * rh;
    for (const [a, b, v] of segments(row.lane, t1)) {
      const x0 = u.valToPos(a, "x", true), x1 = u.valToPos(b, "x", true);
      if (x1 < u.bbox.left || x0 > u.bbox.left + u.bbox.width) continue;
      const on = row.bit === undefined ? true : (v & row.bit) !== 0;
      if (!on) continue;
      ctx.fillStyle = row.bit === undefined ? (LANE_COLORS[row.lane][v] || "#888") : (row.lane === "rules" ? "#a6c" : "#d44");
      ctx.fillRect(Math.max(x0, u.bbox.left), y + 2, Math.min(x1, u.bbox.left + u.bbox.width) - Math.max(x0, u.bbox.left), rh - 4);
    }
  });
  ctx.restore();
}

function markersIn(t0, t1) {  // a marker wherever a lane changes; the mode and supervisor ones named
  const L = M.hello.lanes, out = [], prev = {};
  for (const [t, lane, v] of M.changes) {
    const was = prev[lane];
    prev[lane] = v;
    if (t < t0 || t > t1 || was === undefined) continue;
    let label;
    if (L[lane].values) label = `${lane === "mode" ? "" : "supervisor: "}${L[lane].values[v] ?? v}`;
    else {
      const up = [], down = [];
      for (const [bit, name] of Object.entries(L[lane].bits)) {
        if ((v & bit) && !(was & bit)) up.push(name);
        if (!(v & bit) && (was & bit)) down.push(name);
      }
      label = [...up.map(n => "+" + n), ...down.map(n => "−" + n)].join(" ");
    }
    out.push({t, lane, value: v, label});
  }
  return out;
}

function drawMarks(u) {
  const ctx = u.ctx, {left, top, width, height} = u.bbox, isLanes = u === plots.lanes;
  ctx.save();
  for (const m of M.markers) {
    const major = m.lane === "mode" || m.lane === "supervisor";
    if (!major && !isLanes) continue;
    const x = u.valToPos(m.t, "x", true);
    ctx.strokeStyle = m.lane === "mode" ? (m.value === 2 ? "#e70" : "#444") : major ? "#a33" : "#0004";
    ctx.setLineDash(major ? [4, 3] : [1, 2]);
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
    if (major && isLanes) {
      ctx.fillStyle = "#000"; ctx.font = `${11 * devicePixelRatio}px sans-serif`;
      ctx.fillText(m.label, x + 3, top + 11 * devicePixelRatio * (m.lane === "mode" ? 1 : 2));
    }
  }
  ctx.setLineDash([]);
  M.cursors.forEach((t, i) => {
    const x = u.valToPos(t, "x", true);
    if (x < left || x > left + width) return;
    ctx.strokeStyle = i ? "#07c" : "#c07";
    ctx.lineWidth = 1.5 * devicePixelRatio;
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle; ctx.font = `bold ${12 * devicePixelRatio}px sans-serif`;
    ctx.fillText(i ? "B" : "A", x + 3, top + height - 4);
  });
  ctx.restore();
}

// --- freeze, zoom, cursors ------------------------------------------------------------------
function view() {
  if (M.frozen) return M.frozen;
  const t1 = M.now + Math.min((performance.now() - M.receivedAt) / 1000, 0.1) - 0.04;
  return {t0: t1 - M.hello.view_seconds, t1};
}

function freeze(t0, t1) {
  M.frozen = {t0, t1};
  M.exact = null;
  $("live").disabled = false;
  $("freeze").disabled = true;
  const W = Math.round(plots.position.bbox.width / devicePixelRatio);
  fetch(`/api/window?t0=${t0}&t1=${t1}&columns=${W}`).then(r => r.json()).then(w => {
    if (M.frozen && M.frozen.t0 === t0 && M.frozen.t1 === t1) M.exact = w;
  });
}

function zoomTo(u) {
  if (u.select.width < 3) return;
  const t0 = u.posToVal(u.select.left, "x"), t1 = u.posToVal(u.select.left + u.select.width, "x");
  u.setSelect({left: 0, width: 0, top: 0, height: 0}, false);
  freeze(t0, t1);
}

function listen(u) {
  u.over.addEventListener("mousedown", e => { downX = e.clientX; });
  u.over.addEventListener("click", e => placeCursor(u, e));
}

function placeCursor(u, e) {
  if (!M.frozen || downX === null || Math.abs(e.clientX - downX) > 3) return;
  const t = u.posToVal(e.offsetX, "x");
  M.cursors = M.cursors.length === 2 ? [t] : [...M.cursors, t];
  $("stretch").disabled = M.cursors.length !== 2;
  readout();
}

function valueAt(name, t) {  // the series' value at t as drawn: the last sample at or before it
  const {t0, t1} = M.frozen, W = 2000, c = columnsOf(name, t0, t1, W);
  const i = Math.min(W - 1, Math.floor((t - t0) / (t1 - t0) * W));
  for (let j = i; j >= 0; j--) if (c.last[j] !== null) return c.last[j] * (SCALE[name] || 1);
  return c.before === null ? null : c.before * (SCALE[name] || 1);
}

function readout() {
  const [a, b] = M.cursors;
  if (b === undefined) { $("cursors").textContent = `A ${clock(a)}; click again for B`; return; }
  const parts = [`A ${clock(a)}  B ${clock(b)}  Δt ${((b - a) * 1e3).toFixed(1)} ms`];
  for (const name of ["x_b", "r", "error", "command", "applied"]) {
    const va = valueAt(name, a), vb = valueAt(name, b);
    if (va !== null && vb !== null) parts.push(`Δ${LABEL[name]} ${(vb - va).toFixed(3)} ${SCALE[name] ? "mm" : "N"}`);
  }
  $("cursors").textContent = parts.join("   ");
}

const clock = t => new Date(t * 1000).toISOString().slice(11, 23);

$("freeze").onclick = () => { const v = view(); freeze(v.t0, v.t1); };
$("live").onclick = () => {
  M.frozen = null; M.exact = null; M.cursors = [];
  $("live").disabled = true; $("freeze").disabled = false; $("stretch").disabled = true;
  $("cursors").textContent = "Freeze, drag across a plot to zoom, click to place cursor A then B.";
};
$("record").onclick = () => {
  const what = M.health && M.health.recording ? "stop" : "start";
  fetch(`/api/record/${what}`, {method: "POST"}).then(r => r.json()).then(r => {
    if (r.written) $("recording").textContent = "written: " + r.written;
  });
};
$("stretch").onclick = () => {
  const [a, b] = [...M.cursors].sort((x, y) => x - y);
  fetch("/api/record/stretch", {method: "POST", body: JSON.stringify({t0: a, t1: b})}).then(r => r.json())
    .then(r => { $("recording").textContent = r.written ? `written: ${r.written} (${r.frames} frames)` : r.why; });
};

// --- drawing --------------------------------------------------------------------------------
let drawnKey = "";  // a frozen picture is drawn again only when something in it changed

function frame() {
  const key = M.frozen && JSON.stringify([M.frozen, M.exact !== null, M.cursors, M.changes.length]);
  if (M.hello && plots.position && (!key || key !== drawnKey)) {
    drawnKey = key || "";
    const began = performance.now();
    const {t0, t1} = view();
    M.markers = markersIn(t0, t1);
    for (const [name, lay] of Object.entries(LAYOUT)) {
      const u = plots[name], W = Math.max(1, Math.round(u.bbox.width / devicePixelRatio));
      const x = Array.from({length: W}, (_, i) => t0 + (t1 - t0) * i / W), data = [x];
      for (const [s, kind] of lay.series) {
        const c = columnsOf(s, t0, t1, W), k = SCALE[s] || 1, sc = v => v === null ? null : v * k;
        if (kind === "band") data.push(c.hi.map(sc), c.lo.map(sc));
        else { if (c.last[0] === null) c.last[0] = c.before; data.push(c.last.map(sc)); }
      }
      u.batch(() => { u.setData(data); u.setScale("x", {min: t0, max: t1}); });
    }
    plots.lanes.batch(() => { plots.lanes.setData([[t0, t1], [null, null]]); plots.lanes.setScale("x", {min: t0, max: t1}); });
    M.drawn = {frames: M.drawn.frames + 1, t0, t1, ms: performance.now() - began};
  }
  requestAnimationFrame(frame);
}

// --- counters -------------------------------------------------------------------------------
function rows(el, list) {
  el.innerHTML = list.map(([label, v, id, cls]) =>
    `<tr><td>${label}</td><td id="${id || ""}" class="${cls || ""}">${v}</td></tr>`).join("");
}

function figures(m) {
  M.figures = m;
  M.health = m.monitor || M.health;
  const c = m.counts, sv = c.service, su = c.supervisor;
  const rej = Object.entries(c.rejected), lost = Object.values(c.lost).reduce((a, b) => a + b, 0);
  rows($("counters"), [
    ["triggers (CrankTrigger)", c.triggers, "c-triggers"],
    ["commands (TorqueCommand)", c.commands, "c-commands"],
    ["… of them off (mode 0)", c.off_commands, "c-off"],
    ["updates latched (ActuatorFeedback)", c.latched, "c-latched"],
    ["… late", c.late, "c-late", c.late ? "bad" : ""],
    ["updates missed", c.missed, "c-missed", c.missed ? "bad" : ""],
    ["supervisor: missed / late / lost", su.missed === undefined ? "–" : `${su.missed} / ${su.late} / ${su.lost}`, "c-supervisor"],
    ["rejected by the monitor", rej.length ? rej.map(([r, n]) => `${r} ${n}`).join(", ") : 0, "c-rejected",
     rej.length ? "bad" : ""],
    ["rejected by the service: crc / counter / other", sv.rejected_crc === undefined ? "–" :
      `${sv.rejected_crc} / ${sv.rejected_counter} / ${sv.rejected_other}`, "c-service-rejected"],
    ["service: missed deadlines", sv.missed_deadlines ?? "–", "c-deadlines"],
    ["lost frames (counter gaps)", lost, "c-lost", lost ? "bad" : ""],
    ["frames of IDs not in the DBC", c.unknown, "c-unknown"],
  ]);
  const mux = new Set(M.hello.multiplexed);
  $("rates").tBodies[0].innerHTML = Object.entries(m.rates).map(([name, r]) => {
    const want = r.cycle ? 1 / r.cycle : null, off = want && !mux.has(name) && Math.abs(r.measured - want) > 0.1 * want;
    const dbc = r.cycle ? `${(r.cycle * 1e3).toFixed(0)} ms${mux.has(name) ? ", per page" : ""}` : "event";
    return `<tr><td>${name}</td><td id="fps-${name}">${r.measured.toFixed(1)}</td><td>${dbc}</td>` +
      `<td class="${off ? "bad" : "good"}">${want ? (off ? "off" : "ok") : ""}</td></tr>`;
  }).join("");
  const L = m.latency, bin = M.hello.latency_bin * 1e3;
  if (plots.latency) plots.latency.setData([L.counts.map((_, i) => i * bin), L.counts]);
  $("latency-text").textContent = L.n ? `${L.n} answers; p50 ${(L.p50 * 1e3).toFixed(2)} ms, p99 ${(L.p99 * 1e3).toFixed(2)} ms ` +
    `(last bar: ≥ ${(L.counts.length - 1) * bin} ms)` : "no answer traced yet";
  const h = M.health;
  if (h) {
    $("bus").textContent = h.bus + (h.up ? "" : " (down)");
    rows($("health"), [["frames received", h.received, "h-received"], ["sent (always 0: read-only)", h.sent, "h-sent"],
      ["kernel drops", h.kernel_dropped], ["pages connected", h.pages],
      ["updates dropped for this page", M.dropped, "h-dropped"], ["… for all pages", h.dropped_for_pages]]);
    $("recording").textContent = h.recording ? `● recording to ${h.recording.path}` : $("recording").textContent.startsWith("●") ? "" : $("recording").textContent;
    $("record").textContent = h.recording ? "■ Stop recording" : "● Record";
  }
}

connect();
requestAnimationFrame(frame);
