// The platformd console page: live rows by Server-Sent Events, canvas plots, the platform drawing, scope and log modes.
"use strict";

const params = new URLSearchParams(location.search);
const TOKEN = params.get("token") || sessionStorage.getItem("platformd-token") || "";
if (TOKEN) sessionStorage.setItem("platformd-token", TOKEN);
const COLORS = ["#ff7b72", "#ffa657", "#e3b341", "#3fb950", "#58a6ff", "#d2a8ff"];
const RING_S = 60;
const INFO_FAULTS = 128 | 256; // SOFT_LIMIT, VELOCITY_LIMIT: informational bits, not a fault to trigger on
const $ = (id) => document.getElementById(id);

// --- the data: one column-wise ring of rows (live) or the whole of a finished log --------------------------

class Store {
  constructor(columns, capacity) {
    this.columns = columns;
    this.index = Object.fromEntries(columns.map((c, i) => [c, i]));
    this.cap = capacity;
    this.data = columns.map(() => new Float64Array(capacity));
    this.n = 0; // rows ever appended
  }
  push(row) {
    const k = this.n % this.cap;
    for (let j = 0; j < row.length; j++) this.data[j][k] = row[j] === null ? NaN : row[j];
    this.n++;
  }
  get size() { return Math.min(this.n, this.cap); }
  first() { return this.n - this.size; }
  at(col, i) { const j = this.index[col]; return j === undefined ? NaN : this.data[j][i % this.cap]; }
  // the newest row index whose t <= t (binary search over the ring)
  indexAt(t) {
    let lo = this.first(), hi = this.n - 1;
    if (hi < lo) return -1;
    if (this.at("t", lo) > t) return lo;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (this.at("t", mid) <= t) lo = mid; else hi = mid - 1; }
    return lo;
  }
  tRange() { return this.size ? [this.at("t", this.first()), this.at("t", this.n - 1)] : [0, 0]; }
}

const ui = {
  store: null, meta: null, tables: {}, status: null, drawing: null, geometry: null,
  frozen: false, cursorT: null, logMode: null, dirty: true, lastFaultFlags: 0, lastState: null,
  scopeSignals: new Set(["pos_1", "ref_1"]),
};

function tableValues(t) { return t && typeof t.values === "object" ? t.values : (t || {}); }
function stateName(code) { const v = tableValues(ui.tables.state)[String(code)]; return v || (Number.isFinite(code) ? String(code) : "–"); }
function segmentName(code) {
  const v = tableValues(ui.tables.segment);
  const name = v[String(code)] || Object.keys(v).find((k) => v[k] === code);
  return name !== undefined ? name : (code ? String(code) : "none");
}

// --- the server: SSE stream, status, commands -------------------------------------------------------------

function api(path) { return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN); }

async function connect() {
  const probe = await fetch(api("/api/status")).catch(() => null);
  if (probe && probe.status === 401) { // off loopback every read needs the token: say so instead of retrying forever
    setBadge("NO_JOB", "wrong or missing token: open the URL the console printed");
    return;
  }
  const source = new EventSource(api("/api/stream"));
  source.addEventListener("meta", (e) => takeMeta(JSON.parse(e.data)));
  source.addEventListener("rows", (e) => takeRows(JSON.parse(e.data)));
  source.addEventListener("status", (e) => takeStatus(JSON.parse(e.data)));
  source.onerror = () => { $("state-sub").textContent = "console unreachable, retrying…"; };
}

function takeMeta(meta) {
  ui.meta = meta;
  ui.geometry = meta.geometry;
  $("config-line").textContent = meta.config;
  if (ui.logMode) return;
  ui.tables = meta.value_tables || {};
  if (meta.attached) {
    ui.store = new Store(meta.columns, Math.round(RING_S / (meta.dt_s || 0.01)));
    buildPicker(meta.columns);
  }
  ui.dirty = true;
}

function takeRows(batch) {
  if (ui.logMode || !ui.store) return;
  for (const row of batch.rows) {
    ui.store.push(row);
    checkTrigger(row);
  }
  if (batch.drawing) ui.drawing = batch.drawing;
  ui.dirty = true;
}

function checkTrigger(row) {
  const s = ui.store;
  const flags = row[s.index.fault_flags] & ~INFO_FAULTS;
  const state = stateName(row[s.index.state]);
  const fired = (flags && !ui.lastFaultFlags) || (state === "FAULT" && ui.lastState !== "FAULT");
  ui.lastFaultFlags = flags; ui.lastState = state;
  if (fired && $("trig-fault").checked && !ui.frozen) {
    const w = windowS();
    setFrozen(true, row[s.index.t] + w / 3);
    toast(`triggered: fault at t = ${row[s.index.t].toFixed(2)} s`, true);
  }
}

function takeStatus(status) {
  ui.status = status;
  renderStatus(status);
}

async function post(path, body) {
  const response = await fetch(path, {
    method: "POST", headers: { "Authorization": "Bearer " + TOKEN, "Content-Type": "application/json" },
    body: JSON.stringify(body || {}),
  });
  const answer = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(answer.error || response.statusText);
  return answer;
}

function command(path, label) {
  post(path).then(() => toast(`${label} sent`)).catch((e) => toast(`${label}: ${e.message}`, true));
}

let startArmed = null;
function startClicked() {
  const button = $("btn-start");
  if (!startArmed) { // the first click arms; a second one within 5 s starts motion
    button.classList.add("armed");
    button.textContent = "Confirm: start motion";
    startArmed = setTimeout(disarmStart, 5000);
    return;
  }
  disarmStart();
  post("/api/start", { confirm: "start" }).then((a) => toast(`job started (pid ${a.pid})`)).catch((e) => toast(`start: ${e.message}`, true));
}
function disarmStart() {
  clearTimeout(startArmed); startArmed = null;
  $("btn-start").classList.remove("armed"); $("btn-start").textContent = "Start job…";
}

let toastTimer = null;
function toast(text, bad) {
  const t = $("toast");
  t.textContent = text; t.className = bad ? "bad" : ""; t.hidden = false;
  clearTimeout(toastTimer); toastTimer = setTimeout(() => { t.hidden = true; }, 4000);
}

// --- status panels ----------------------------------------------------------------------------------------

function renderStatus(s) {
  const running = s.state !== "NO_JOB";
  const last = s.last_job;
  const runner = s.runner;
  const runnerEnded = runner && runner.exit_code !== null && runner.exit_code !== undefined;
  const runnerWasLast = runner && last && last.job && runner.pid === last.job.pid;
  let shown = s.state, sub = running ? `tick ${s.tick ?? "–"}` : "no job running";
  if (!running && runnerEnded && !runnerWasLast) { // started here, ended before it published any telemetry
    const tail = (runner.output_tail || "").trim().split("\n").slice(-1)[0] || "";
    $("job-exit").textContent = `the job started here (pid ${runner.pid}) exited ${runner.exit_code} before it ran: ${tail}`;
    $("job-exit").dataset.exit = String(runner.exit_code);
    sub = `start failed · exit ${runner.exit_code}`;
  } else if (!running && last) {
    shown = last.final_state;
    const exit = runnerWasLast && runnerEnded ? runner.exit_code : null;
    const unknown = runnerWasLast ? "exiting…" : "exit code not known (started elsewhere)";
    sub = `job ended · ${exit === null ? unknown : "exit " + exit}`;
    $("job-exit").textContent = `last job pid ${last.job ? last.job.pid : "?"} ended ${last.final_state}` +
      (exit === null ? "" : `, exit ${exit}`) + (runnerWasLast && runner.log_path ? ` · log ${runner.log_path}` : "");
    $("job-exit").dataset.exit = exit === null ? "" : String(exit);
    if (runnerWasLast && runner.log_path && !$("log-path").value) $("log-path").value = runner.log_path;
  } else {
    $("job-exit").textContent = !running && runner && runner.running ? "job starting…" : "";
  }
  if (!ui.logMode) setBadge(shown, sub);
  $("job-line").textContent = running && s.job ? `job pid ${s.job.pid} · started ${s.job.started_utc || "?"} · rows ${s.rows_received}` +
    (s.dropped_rows ? ` · dropped ${s.dropped_rows}` : "") : (running ? "" : "NO_JOB: start one here, or run platformd --config … beside");
  $("btn-start").hidden = running || (runner && runner.running);
  $("btn-stop").disabled = !running; $("btn-stop-now").disabled = !running;
  if (ui.logMode) return; // the right-hand panels describe the open log
  renderTransitions(s.transitions || [], s.faults || []);
  const facts = running || !last ? s : last; // after a job: its last link and timing figures
  renderLinks(facts.link || {});
  renderTiming(facts);
}

function setBadge(state, sub) {
  const badge = $("state-badge");
  badge.dataset.state = state;
  $("state-name").textContent = state === "NO_JOB" ? "NO JOB" : state;
  $("state-sub").textContent = sub;
}

function renderTransitions(transitions, faults) {
  const list = $("transitions");
  const html = transitions.slice(-40).map((t) =>
    `<li>tick ${t.tick} ${esc(t.from)} → <span class="to">${esc(t.to)}</span><br><span class="dim">${esc(t.cause || "")}</span></li>`).join("");
  if (list.dataset.html !== html) { list.innerHTML = html || '<li class="dim">no transitions yet</li>'; list.dataset.html = html; list.scrollTop = 1e6; }
  $("faults").innerHTML = faults.map((f) => `<div class="fault"><b>${esc(f.fault || "FAULT")}</b> at tick ${f.tick}: ${esc(f.cause || "")}</div>`).join("");
}

// one column per board, one row per counter (nested figures such as rtt_us {p50, p99} become "rtt_us p50")
function renderLinks(link) {
  const boards = Object.keys(link);
  if (!boards.length) { $("links").innerHTML = '<tr><td class="dim">no link data yet</td></tr>'; return; }
  const flat = Object.fromEntries(boards.map((b) => [b, flatten(link[b] || {})]));
  const keys = [...new Set(boards.flatMap((b) => Object.keys(flat[b])))].filter((k) => !k.endsWith(" samples"));
  let html = "<tr><th></th>" + boards.map((b) => `<th>${esc(b.replace("board", "board "))}</th>`).join("") + "</tr>";
  for (const k of keys) {
    html += `<tr><th>${esc(k.replace(/_/g, " "))}</th>` + boards.map((b) => {
      const v = flat[b][k];
      const cls = /miss|crc|late|error|stale|fault|disconnect|garbage|foreign/.test(k) && v > 0 ? (v > 10 ? "bad" : "warn") : "";
      return `<td class="${cls}">${fmt(v)}</td>`;
    }).join("") + "</tr>";
  }
  $("links").innerHTML = html;
}

function flatten(stats) {
  const out = {};
  for (const [k, v] of Object.entries(stats)) {
    if (v && typeof v === "object") for (const [sub, w] of Object.entries(v)) out[`${k} ${sub}`] = w;
    else out[k] = v;
  }
  return out;
}

function renderTiming(s) {
  const rows = [["wake lateness µs", s.wake_lateness_us], ["compute µs", s.compute_us], ["exchange µs", s.exchange_us], ["control µs", s.control_us]];
  let html = "<tr><th></th><th>p50</th><th>p99</th><th>max</th></tr>";
  for (const [name, v] of rows) {
    if (v === undefined || v === null) continue;
    if (typeof v === "object") html += `<tr><th>${name}</th><td>${fmt(v.p50)}</td><td>${fmt(v.p99)}</td><td>${fmt(v.max)}</td></tr>`;
    else html += `<tr><th>${name}</th><td colspan="3">${fmt(v)}</td></tr>`;
  }
  html += `<tr><th>overruns</th><td colspan="3" class="${s.overruns ? "warn" : ""}">${fmt(s.overruns)}</td></tr>`;
  html += `<tr><th>dropped rows</th><td colspan="3" class="${s.dropped_rows ? "warn" : ""}">${fmt(s.dropped_rows)}</td></tr>`;
  $("timing").innerHTML = html;
}

function esc(text) { return String(text).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }
function fmt(v) {
  if (v === undefined || v === null) return "–";
  if (typeof v !== "number") return esc(v);
  return Math.abs(v) >= 1000 || Number.isInteger(v) ? String(Math.round(v)) : v.toFixed(1);
}

// --- plots ------------------------------------------------------------------------------------------------

function windowS() { return Number($("window-s").value); }

// [from, to] drawn, the cursor (readouts, drawing: the newest row, or the frozen/scrubbed time), the data's [t0, t1]
function viewRange() {
  const s = ui.store;
  const [t0, t1] = s.tRange();
  const w = windowS();
  const cursor = ui.frozen && ui.cursorT !== null ? Math.min(Math.max(ui.cursorT, t0), t1) : t1;
  if (t1 - t0 < w) return [t0, t0 + w, cursor, t0, t1]; // a short record fills the window from the left
  const end = Math.max(cursor, t0 + w);
  return [end - w, end, cursor, t0, t1];
}

// series: [{col, scale, color, dash}] drawn over [from, to]; returns the values at the window's end
function drawPlot(canvas, series, from, to, opts) {
  fitCanvas(canvas);
  const g = canvas.getContext("2d"), W = canvas.width, H = canvas.height, s = ui.store;
  g.clearRect(0, 0, W, H);
  if (!s || !s.size) { noData(g, W, H); return []; }
  const i0 = Math.max(s.first(), s.indexAt(from)), i1 = s.indexAt(to), ic = s.indexAt(ui.cursor);
  const step = Math.max(1, Math.floor((i1 - i0) / W));
  let lo = Infinity, hi = -Infinity;
  for (const ser of series) for (let i = i0; i <= i1; i += step) {
    const v = s.at(ser.col, i) * ser.scale; if (Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  }
  if (!Number.isFinite(lo)) { noData(g, W, H); return []; }
  const pad = Math.max((hi - lo) * 0.08, opts.minSpan || 1e-6);
  lo -= pad; hi += pad;
  const L = 44, R = W - 4, T = 4, B = H - 16;
  const x = (t) => L + (t - from) / (to - from) * (R - L), y = (v) => B - (v - lo) / (hi - lo) * (B - T);
  grid(g, lo, hi, from, to, x, y, L, R, T, B);
  for (const ser of series) {
    g.strokeStyle = ser.color; g.lineWidth = ser.width || 1.6; g.setLineDash(ser.dash ? [5, 4] : []);
    g.beginPath(); let pen = false;
    for (let i = i0; i <= i1; i += step) {
      const v = s.at(ser.col, i) * ser.scale, t = s.at("t", i);
      if (!Number.isFinite(v)) { pen = false; continue; }
      if (pen) g.lineTo(x(t), y(v)); else { g.moveTo(x(t), y(v)); pen = true; }
    }
    g.stroke();
  }
  g.setLineDash([]);
  if (ui.frozen) { g.strokeStyle = "#f0f6fc"; g.lineWidth = 1; g.beginPath(); g.moveTo(x(ui.cursor), T); g.lineTo(x(ui.cursor), B); g.stroke(); }
  const values = series.map((ser) => s.at(ser.col, ic) * ser.scale);
  canvas.dataset.last = JSON.stringify(values.map((v) => (Number.isFinite(v) ? +v.toFixed(4) : null)));
  canvas.dataset.t = String(s.at("t", ic));
  return values;
}

function fitCanvas(canvas) {
  const w = Math.round(canvas.clientWidth * (window.devicePixelRatio || 1));
  if (w > 0 && Math.abs(canvas.width - w) > 1) { canvas.height = Math.round(canvas.height * w / canvas.width); canvas.width = w; }
}

function noData(g, W, H) { g.fillStyle = "#8b98a5"; g.font = "12px sans-serif"; g.fillText("no data", W / 2 - 20, H / 2); }

function grid(g, lo, hi, from, to, x, y, L, R, T, B) {
  g.strokeStyle = "#26303a"; g.fillStyle = "#8b98a5"; g.font = "10px DejaVu Sans Mono, monospace"; g.lineWidth = 1;
  const dv = niceStep((hi - lo) / 4);
  for (let v = Math.ceil(lo / dv) * dv; v <= hi; v += dv) {
    g.beginPath(); g.moveTo(L, y(v)); g.lineTo(R, y(v)); g.stroke();
    g.fillText(Math.abs(v) < 1e-9 ? "0" : +v.toPrecision(3), 2, y(v) + 3);
  }
  const dt = niceStep((to - from) / 5);
  for (let t = Math.ceil(from / dt) * dt; t <= to; t += dt) {
    g.beginPath(); g.moveTo(x(t), T); g.lineTo(x(t), B); g.stroke();
    if (x(t) < R - 24) g.fillText(t.toFixed(dt < 1 ? 1 : 0) + "s", x(t) - 10, B + 12);
  }
}
function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw || 1))), m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}

const perCyl = (prefix, scale, extra) => [1, 2, 3, 4, 5, 6].map((i) => ({ col: `${prefix}_${i}`, scale, color: COLORS[i - 1], ...extra }));

function renderPlots() {
  const s = ui.store;
  if (!s) return;
  const [from, to, cursor, t0, t1] = viewRange();
  ui.cursor = cursor;
  let maxErr = 0;
  for (let i = 1; i <= 6; i++) {
    const [pos, ref] = drawPlot($(`plot-stroke-${i}`), [
      { col: `ref_${i}`, scale: 1000, color: "#8b98a5", dash: true },
      { col: `pos_${i}`, scale: 1000, color: COLORS[i - 1], width: 2 }], from, to, { minSpan: 0.5 });
    const err = pos - ref;
    if (Number.isFinite(err)) maxErr = Math.max(maxErr, Math.abs(err));
    const ro = $(`ro-cyl-${i}`);
    ro.innerHTML = `<span class="cn">c${i}</span> pos <b>${num(pos, 2)}</b> ref ${num(ref, 2)} err <b class="${Math.abs(err) > 2 ? "bad" : ""}">${num(err, 2)}</b>`;
    ro.dataset.pos = Number.isFinite(pos) ? pos.toFixed(4) : "";
  }
  drawErrors(from, to);
  drawPlot($("plot-u"), perCyl("u", 1), from, to, { minSpan: 0.05 });
  drawPlot($("plot-s"), perCyl("s", 1000), from, to, { minSpan: 0.5 });
  drawPlot($("plot-lateness"), [{ col: "wake_lateness_us", scale: 1, color: "#e3b341" }, { col: "compute_us", scale: 1, color: "#58a6ff" }], from, to, { minSpan: 10 });
  drawPlot($("plot-scope"), [...ui.scopeSignals].map((c, k) => ({ col: c, scale: 1, color: COLORS[k % 6] })), from, to, {});
  const i1 = s.indexAt(cursor);
  $("ro-tick").textContent = fmt(s.at("tick", i1));
  $("ro-time").textContent = num(s.at("t", i1), 2) + " s";
  $("ro-segment").textContent = segmentName(s.at("segment", i1));
  $("ro-maxerr").textContent = num(maxErr, 2) + " mm";
  $("ro-maxerr").dataset.value = maxErr.toFixed(4);
  const range = t1 - t0;
  $("cursor-time").textContent = ui.frozen ? `t = ${cursor.toFixed(2)} s (${ui.logMode ? "log" : "frozen"})` : "live";
  if (!ui.frozen) $("scroll").value = 1000;
  else if (range > 0) $("scroll").value = Math.round((cursor - t0) / range * 1000);
  if (ui.logMode) setBadge(stateName(s.at("state", i1)), `log · tick ${fmt(s.at("tick", i1))}`);
}

// tracking error = measured - reference, per cylinder (a derived column: drawn from the two columns)
function drawErrors(from, to) {
  const s = ui.store;
  if (!s.index.err_1 && s.index.err_1 !== 0) addErrorColumns(s);
  drawPlot($("plot-error"), perCyl("err", 1000), from, to, { minSpan: 0.2 });
}
function addErrorColumns(s) {
  for (let i = 1; i <= 6; i++) {
    s.index[`err_${i}`] = s.data.length;
    s.data.push(new Float64Array(s.cap));
    s.columns.push(`err_${i}`);
  }
  const push = s.push.bind(s);
  s.push = (row) => { // keep err_i filled as rows arrive
    const k = s.n % s.cap;
    push(row);
    for (let i = 1; i <= 6; i++) s.data[s.index[`err_${i}`]][k] = s.data[s.index[`pos_${i}`]][k] - s.data[s.index[`ref_${i}`]][k];
  };
  for (let r = s.first(); r < s.n; r++) {
    const k = r % s.cap;
    for (let i = 1; i <= 6; i++) s.data[s.index[`err_${i}`]][k] = s.data[s.index[`pos_${i}`]][k] - s.data[s.index[`ref_${i}`]][k];
  }
}

function num(v, digits) { return Number.isFinite(v) ? v.toFixed(digits) : "–"; }

// --- the platform drawing (joints sent by the console, computed with rig.kinematics) ------------------------

function renderPlatform() {
  const d = currentDrawing(), geo = ui.geometry;
  drawView($("platform-top"), geo, d, 0, 1);
  drawView($("platform-side"), geo, d, 0, 2);
  for (let k = 0; k < 6; k++) {
    const f = k < 3 ? 1000 : 180 / Math.PI;
    $(`pm-${k}`).textContent = d && d.pose_measured ? (d.pose_measured[k] * f).toFixed(k < 3 ? 1 : 2) : "–";
    $(`pd-${k}`).textContent = d && d.pose_desired ? (d.pose_desired[k] * f).toFixed(k < 3 ? 1 : 2) : "–";
  }
  $("platform-top").dataset.pose = d && d.pose_measured ? JSON.stringify(d.pose_measured.map((v) => +v.toFixed(5))) : "";
}

function currentDrawing() {
  if (!ui.logMode) return ui.drawing;
  const s = ui.store, lm = ui.logMode;
  const i = s.indexAt(ui.cursor);
  const k = Math.min(lm.drawings.length - 1, Math.floor(i * lm.stride / lm.drawing_stride));
  return k >= 0 ? lm.drawings[k] : null;
}

function drawView(canvas, geo, d, ax, ay) {
  fitCanvas(canvas);
  const g = canvas.getContext("2d"), W = canvas.width, H = canvas.height;
  g.clearRect(0, 0, W, H);
  if (!geo) return;
  const base = geo.base_joints;
  const reach = Math.max(...base.map((p) => Math.hypot(p[0], p[1]))) * 1.15;
  const zTop = geo.home_height_m * 1.35;
  const scale = ay === 2 ? Math.min(W / (2 * reach), H / (zTop * 1.1)) : Math.min(W, H) / (2 * reach);
  const cx = W / 2, cy = ay === 2 ? H - 10 : H / 2;
  const P = (p) => [cx + p[ax] * scale, cy - p[ay] * scale];
  g.lineWidth = 2;
  poly(g, base.map(P), "#57606a", false, "#1c2128");
  if (ay === 2) { g.strokeStyle = "#30363d"; g.beginPath(); g.moveTo(0, cy); g.lineTo(W, cy); g.stroke(); }
  if (!d) { g.fillStyle = "#8b98a5"; g.font = "12px sans-serif"; g.fillText(ui.logMode ? "no pose at this tick" : "waiting for a job", 10, 16); return; }
  if (d.top_desired) poly(g, d.top_desired.map(P), "#8b98a5", true);
  const top = d.top_measured || d.top_desired;
  for (let i = 0; i < 6; i++) {
    const [x0, y0] = P(base[i]), [x1, y1] = P(top[i]);
    g.strokeStyle = COLORS[i]; g.lineWidth = 3; g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
  }
  if (d.top_measured) poly(g, d.top_measured.map(P), "#e6edf3", false, "rgba(88,166,255,0.18)");
  g.fillStyle = "#e6edf3"; g.font = "11px sans-serif";
  top.forEach((p, i) => { const [x, y] = P(p); g.fillText(String(i + 1), x + 4, y - 4); });
}

function poly(g, pts, stroke, dash, fill) {
  g.beginPath(); pts.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y))); g.closePath();
  if (fill) { g.fillStyle = fill; g.fill(); }
  g.setLineDash(dash ? [5, 4] : []); g.strokeStyle = stroke; g.lineWidth = 2; g.stroke(); g.setLineDash([]);
}

// --- scope controls: signal picker, freeze, scroll back, trigger --------------------------------------------

function buildPicker(columns) {
  const box = $("signal-picker"), filter = $("signal-filter").value.toLowerCase();
  box.innerHTML = columns.filter((c) => c.toLowerCase().includes(filter)).map((c) =>
    `<label><input type="checkbox" value="${esc(c)}" ${ui.scopeSignals.has(c) ? "checked" : ""}> ${esc(c)}</label>`).join("");
}

function setFrozen(frozen, cursorT) {
  ui.frozen = frozen || !!ui.logMode;
  ui.cursorT = ui.frozen ? (cursorT ?? ui.store.tRange()[1]) : null;
  $("btn-freeze").classList.toggle("active", ui.frozen && !ui.logMode);
  $("btn-freeze").textContent = ui.frozen && !ui.logMode ? "Frozen (resume)" : "Freeze";
  $("mode-tag").textContent = ui.logMode ? "LOG" : ui.frozen ? "FROZEN" : "LIVE";
  $("mode-tag").className = "tag" + (ui.logMode ? " log" : ui.frozen ? " frozen" : "");
  ui.dirty = true;
}

function scrolled() {
  if (!ui.store) return;
  const [t0, t1] = ui.store.tRange();
  const v = Number($("scroll").value) / 1000;
  if (v >= 0.999 && !ui.logMode) { setFrozen(false); return; }
  setFrozen(true, t0 + v * (t1 - t0));
}

// --- finished run logs --------------------------------------------------------------------------------------

async function openLog(path) {
  const response = await fetch(api("/api/log?path=" + encodeURIComponent(path)));
  const payload = await response.json();
  if (!response.ok) { toast(payload.error || "cannot open the log", true); return; }
  const s = new Store(payload.columns, Math.max(1, payload.rows.length));
  payload.rows.forEach((r) => s.push(r));
  ui.store = s;
  ui.tables = payload.value_tables || {};
  ui.logMode = { path: payload.path, drawings: payload.drawings, stride: payload.stride, drawing_stride: payload.drawing_stride };
  buildPicker(payload.columns);
  $("btn-live").hidden = false;
  $("config-line").textContent = `log ${payload.path} · ${payload.n_ticks} ticks${payload.truncated ? " (cut short)" : ""}`;
  setFrozen(true, s.tRange()[0] + Math.min(windowS(), s.tRange()[1] - s.tRange()[0]));
  renderLogEvents(s);
}

// a log's transitions and raised fault bits, read from its state and fault_flags columns; a click moves the cursor there
function renderLogEvents(s) {
  const events = [];
  const bits = tableValues(ui.tables.fault_flags);
  let state = null, flags = 0;
  for (let i = s.first(); i < s.n; i++) {
    const code = s.at("state", i), f = s.at("fault_flags", i) || 0, t = s.at("t", i), tick = s.at("tick", i);
    if (code !== state) { if (state !== null) events.push({ t, tick, text: `${stateName(state)} → <span class="to">${esc(stateName(code))}</span>` }); state = code; }
    const raised = f & ~flags;
    if (raised) {
      const names = Object.keys(bits).filter((b) => raised & Number(b)).map((b) => bits[b]);
      events.push({ t, tick, text: `<b class="${raised & ~INFO_FAULTS ? "badtext" : ""}">${esc(names.join(", ") || "fault bits " + raised)}</b> raised` });
    }
    flags = f;
  }
  $("transitions").innerHTML = events.map((e, k) => `<li data-k="${k}" class="jump">tick ${fmt(e.tick)} · ${e.t.toFixed(2)} s: ${e.text}</li>`).join("")
    || '<li class="dim">no transitions in this log</li>';
  $("transitions").dataset.html = "";
  $("transitions").onclick = (ev) => {
    const li = ev.target.closest("li.jump");
    if (li) setFrozen(true, events[Number(li.dataset.k)].t);
  };
  $("faults").innerHTML = "";
  $("links").innerHTML = '<tr><td class="dim">a run log keeps each tick\'s link code (link_1..3 in the scope); the per-board counters are in the run\'s summary</td></tr>';
  $("timing").innerHTML = '<tr><td class="dim">per-tick wake lateness and compute time: the plot below</td></tr>';
}

function backToLive() {
  ui.logMode = null; ui.store = null; $("btn-live").hidden = true;
  $("transitions").onclick = null; $("transitions").dataset.html = "";
  history.replaceState(null, "", "/?token=" + encodeURIComponent(TOKEN));
  if (ui.meta) takeMeta(ui.meta);
  setFrozen(false);
  if (ui.status) renderStatus(ui.status);
}

async function listLogs() {
  const response = await fetch(api("/api/logs"));
  if (!response.ok) return;
  const { logs } = await response.json();
  $("log-list").innerHTML = logs.map((l) => `<option value="${esc(l.path)}">${esc(l.name)}</option>`).join("");
}

// --- wiring -------------------------------------------------------------------------------------------------

function frame() {
  if (ui.dirty) { ui.dirty = false; renderPlots(); renderPlatform(); }
  requestAnimationFrame(frame);
}

function wire() {
  $("btn-stop").onclick = () => command("/api/stop", "Stop");
  $("btn-stop-now").onclick = () => command("/api/stop-now", "Stop now");
  $("btn-start").onclick = startClicked;
  $("btn-freeze").onclick = () => setFrozen(!ui.frozen);
  $("scroll").oninput = scrolled;
  $("window-s").onchange = () => { ui.dirty = true; };
  $("btn-open-log").onclick = () => openLog($("log-path").value.trim());
  $("btn-live").onclick = backToLive;
  $("signal-filter").oninput = () => ui.store && buildPicker(ui.store.columns);
  $("signal-picker").onchange = (e) => {
    if (e.target.checked) ui.scopeSignals.add(e.target.value); else ui.scopeSignals.delete(e.target.value);
    ui.dirty = true;
  };
  COLORS.forEach((c, i) => { // built as elements: the page's CSP allows no inline style attributes
    const item = document.createElement("span"), swatch = document.createElement("i");
    swatch.style.background = c;
    item.append(swatch, `cyl ${i + 1}`);
    $("cyl-legend").append(item);
  });
  window.onresize = () => { ui.dirty = true; };
}

wire();
connect();
listLogs();
if (params.get("log")) openLog(params.get("log"));
requestAnimationFrame(frame);
