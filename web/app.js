// The operator's panel. Plain JavaScript and a canvas: nothing to fetch from outside the lab.
// The server decimates every curve to about one point per pixel column, so drawing stays cheap
// whatever the number of frames behind a curve.
"use strict";

const $ = (id) => document.getElementById(id);
const state = {
  live: null,
  runId: null,
  protocols: [],
  rows: new Map(),
  curves: null,
  curvesPending: false,
  logLines: [],
};

const STEP_INDEX = { "1-steady": 1, "2-steady-gamma_w": 2, "3-relaxation": 3, "4-waiting-times": 4, "5-kovacs": 5 };
const LOG_LINES = 300;

// ---------------------------------------------------------------- HTTP

function token() {
  return $("token").value.trim();
}

async function api(method, path, body) {
  const headers = {};
  if (method !== "GET") {
    headers["Authorization"] = "Bearer " + token();
  }
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
  }
  const res = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await res.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch (_) {
    data = { message: text };
  }
  if (!res.ok) {
    const msg = (data && (data.message || data.error)) || res.statusText;
    throw new Error(`${res.status}: ${msg}`);
  }
  return data;
}

function say(text, isError) {
  const m = $("message");
  m.textContent = text;
  m.classList.toggle("error", !!isError);
}

// ---------------------------------------------------------------- formatting

function fmt(x, digits = 4) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (x === 0) return "0";
  const a = Math.abs(x);
  return a >= 1e-2 && a < 1e4 ? x.toPrecision(digits) : x.toExponential(digits - 1);
}

function fmtTime(s) {
  if (!s) return "–";
  const d = new Date(s);
  return Number.isNaN(d.getTime()) ? s : d.toLocaleString();
}

// ---------------------------------------------------------------- plotting

// Nice ticks covering [lo, hi], as a plotting library chooses them: whole multiples k * step
// of a step of 1, 2 or 5 times a power of ten, each computed from k and rounded to the
// step's decimals (a running sum would label 0 as -5.55e-17 and 0.3 as 0.30000000000000004).
function ticks(lo, hi, n) {
  if (!(hi > lo)) return { values: [lo], step: 0 };
  const raw = (hi - lo) / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((f) => f * mag).find((s) => s >= raw) || raw;
  const decimals = Math.min(20, Math.max(0, -Math.floor(Math.log10(step) + 1e-9)));
  const values = [];
  for (let k = Math.ceil(lo / step - 1e-9); k * step <= hi + step * 1e-9; k++) {
    values.push(Number((k * step).toFixed(decimals)));
  }
  return { values, step };
}

// A tick's label with as many digits as the axis's step needs, the same for every tick of
// the axis (`top`: its largest magnitude): 0.05 0.10 0.15, or 5.0e-7 1.0e-6 1.5e-6.
function tickLabel(v, step, top) {
  if (v === 0) return "0";
  if (!(step > 0)) return fmt(v, 3);
  const stepPow = Math.floor(Math.log10(step) + 1e-9);
  if (top >= 1e-3 && top < 1e5) return v.toFixed(Math.min(20, Math.max(0, -stepPow)));
  const digits = Math.floor(Math.log10(top) + 1e-9) - stepPow;
  return v.toExponential(Math.min(20, Math.max(0, digits)));
}

// Draws the ticks of one axis with `line` and `label` and returns their labels, which the
// canvas keeps in a data attribute for whoever checks what the axis reads.
function axis(lo, hi, n, draw) {
  const { values, step } = ticks(lo, hi, n);
  const top = Math.max(...values.map(Math.abs));
  const labels = values.map((v) => tickLabel(v, step, top));
  values.forEach((v, i) => draw(v, labels[i]));
  return labels;
}

function extent(arrays, pad) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const a of arrays) {
    for (const v of a) {
      if (Number.isFinite(v)) {
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
  }
  if (!Number.isFinite(lo)) return [0, 1];
  if (lo === hi) {
    const d = lo === 0 ? 1 : Math.abs(lo) * 0.1;
    return [lo - d, hi + d];
  }
  const d = (hi - lo) * pad;
  return [lo - d, hi + d];
}

// Draws series on a canvas. Each series: {x, y, color, width, axis: "left"|"right", step}.
// Vertical markers: {x, color, label}. Returns the number of points drawn.
function plot(canvas, { series, markers = [], xlabel = "", ylabel = "", y2label = "" }) {
  const dpr = window.devicePixelRatio || 1;
  const aspect = canvas._aspect || (canvas._aspect = canvas.height / canvas.width);
  const cssW = canvas.clientWidth || canvas.width;
  const backing = Math.round(cssW * dpr);
  if (canvas.width !== backing) {
    canvas.width = backing;
    canvas.height = Math.round(backing * aspect);
  }
  const ctx = canvas.getContext("2d");
  const W = canvas.width / dpr;
  const H = canvas.height / dpr;
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, W, H);
  const m = { l: 70, r: y2label ? 60 : 15, t: 10, b: 36 };
  const pw = W - m.l - m.r;
  const ph = H - m.t - m.b;
  const left = series.filter((s) => s.axis !== "right" && s.x.length);
  const right = series.filter((s) => s.axis === "right" && s.x.length);
  const [x0, x1] = extent(series.filter((s) => s.x.length).map((s) => s.x).concat([markers.map((k) => k.x)]), 0.02);
  const [y0, y1] = extent(left.map((s) => s.y), 0.05);
  const [r0, r1] = extent(right.map((s) => s.y).concat([[0]]), 0.08);
  const X = (v) => m.l + ((v - x0) / (x1 - x0)) * pw;
  const Y = (v) => m.t + ph - ((v - y0) / (y1 - y0)) * ph;
  const R = (v) => m.t + ph - ((v - r0) / (r1 - r0)) * ph;

  ctx.font = "11px system-ui, sans-serif";
  ctx.strokeStyle = "#d9dde3";
  ctx.fillStyle = "#6b7480";
  ctx.lineWidth = 1;
  ctx.textAlign = "center";
  const xticks = axis(x0, x1, 8, (v, label) => {
    ctx.beginPath();
    ctx.moveTo(X(v), m.t);
    ctx.lineTo(X(v), m.t + ph);
    ctx.stroke();
    ctx.fillText(label, X(v), m.t + ph + 14);
  });
  ctx.textAlign = "right";
  const yticks = axis(y0, y1, 5, (v, label) => {
    ctx.beginPath();
    ctx.moveTo(m.l, Y(v));
    ctx.lineTo(m.l + pw, Y(v));
    ctx.stroke();
    ctx.fillText(label, m.l - 5, Y(v) + 4);
  });
  if (right.length) {
    ctx.textAlign = "left";
    axis(r0, r1, 5, (v, label) => ctx.fillText(label, m.l + pw + 5, R(v) + 4));
  }
  canvas.dataset.xticks = xticks.join(" ");
  canvas.dataset.yticks = yticks.join(" ");
  ctx.textAlign = "center";
  ctx.fillText(xlabel, m.l + pw / 2, H - 4);
  ctx.save();
  ctx.translate(12, m.t + ph / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText(ylabel, 0, 0);
  ctx.restore();
  if (y2label) {
    ctx.save();
    ctx.translate(W - 8, m.t + ph / 2);
    ctx.rotate(Math.PI / 2);
    ctx.fillText(y2label, 0, 0);
    ctx.restore();
  }

  ctx.save();
  ctx.beginPath();
  ctx.rect(m.l, m.t, pw, ph);
  ctx.clip();
  let points = 0;
  for (const s of series) {
    if (!s.x.length) continue;
    const map = s.axis === "right" ? R : Y;
    ctx.strokeStyle = s.color;
    ctx.lineWidth = s.width || 1.5;
    ctx.beginPath();
    let prevY = null;
    for (let i = 0; i < s.x.length; i++) {
      const px = X(s.x[i]);
      const py = map(s.y[i]);
      if (!Number.isFinite(py)) {
        prevY = null;
        continue;
      }
      if (prevY === null) ctx.moveTo(px, py);
      else if (s.step) {
        ctx.lineTo(px, prevY);
        ctx.lineTo(px, py);
      } else ctx.lineTo(px, py);
      prevY = py;
      points++;
    }
    if (s.step && prevY !== null) ctx.lineTo(m.l + pw, prevY);
    ctx.stroke();
  }
  for (const k of markers) {
    ctx.strokeStyle = k.color;
    ctx.fillStyle = k.color;
    ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.moveTo(X(k.x), m.t);
    ctx.lineTo(X(k.x), m.t + ph);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.textAlign = "left";
    ctx.fillText(k.label, X(k.x) + 3, m.t + 10);
  }
  const labelled = series.filter((s) => s.label && s.x.length);
  ctx.textAlign = "left";
  labelled.forEach((s, i) => {
    const y = m.t + 14 + 14 * i;
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(m.l + pw - 90, y - 4);
    ctx.lineTo(m.l + pw - 70, y - 4);
    ctx.stroke();
    ctx.fillStyle = "#1d232b";
    ctx.fillText(s.label, m.l + pw - 65, y);
  });
  ctx.restore();
  ctx.strokeStyle = "#6b7480";
  ctx.strokeRect(m.l, m.t, pw, ph);
  canvas.dataset.points = String(points);
  return points;
}

const HUE = ["#1f6fd1", "#c0392b", "#1f8a4c", "#b7791f", "#7b3fb5", "#0e8a8a", "#d35400", "#555"];

function drawCurves() {
  const c = state.curves;
  const series = [];
  const markers = [];
  if (c) {
    const live = c.live || { t: [], T: [] };
    const t0 = live.t0 || 0;
    series.push({ x: live.t.map((t) => t - t0), y: live.T, color: "#1f6fd1", width: 1 });
    if (c.relaxation) series.push({ x: c.relaxation.t, y: c.relaxation.T, color: "#1d232b", width: 2 });
    for (const w of c.waiting_times || []) {
      markers.push({ x: w.t_w, color: "#c0392b", label: `Γw=${w.gamma_w}` });
    }
    if (c.setpoint && c.setpoint.length) {
      series.push({
        x: c.setpoint.map((p) => p[0] - t0),
        y: c.setpoint.map((p) => p[1]),
        color: "#b7791f",
        axis: "right",
        step: true,
        width: 1.5,
      });
    }
  }
  plot($("plot"), { series, markers, xlabel: "t (s)", ylabel: "T (J)", y2label: "Γ setpoint" });
  const hs = [];
  if (c) {
    (c.kovacs || []).forEach((k, i) => {
      hs.push({ x: k.t, y: k.H, color: HUE[i % HUE.length], width: 1.5, label: `Γw = ${k.gamma_w}` });
    });
  }
  plot($("humps"), { series: hs, xlabel: "t − t_w (s)", ylabel: "H" });
}

// ---------------------------------------------------------------- views

function renderLive(live) {
  state.live = live;
  const s = live.state || "idle";
  const pill = $("state");
  pill.textContent = s;
  pill.className = "pill " + s;
  const active = s !== "idle";
  if (live.run_id && live.run_id !== state.runId) {
    state.runId = live.run_id;
    state.rows.clear();
    renderTable();
    refreshCurves();
    refreshEstimate();
  }
  $("run-id").textContent = live.run_id || "";
  $("pause").disabled = s !== "running";
  $("resume").disabled = !(s === "paused" || s === "pausing");
  $("abort").disabled = !active || s === "aborting";
  const idx = live.step_index || STEP_INDEX[live.step] || 0;
  for (const li of $("steps").children) {
    const n = Number(li.dataset.step);
    li.className = !active ? "" : n < idx ? "done" : n === idx ? "current" : "";
  }
  // Realizations run in parallel on a simulated rig: the bar shows those done, the text the
  // latest one started too.
  const k = live.realization;
  const n = live.realizations;
  const done = live.realizations_done || 0;
  $("realization").textContent =
    k !== null && k !== undefined && n ? `${k} of ${n} started, ${done} done` : "–";
  $("bar-fill").style.width = n ? `${(100 * done) / n}%` : "0";
  $("gamma-set").textContent = fmt(live.gamma_setpoint);
  $("gamma-meas").textContent = fmt(live.gamma_measured);
  $("latest-t").textContent = live.latest_t === null || live.latest_t === undefined ? "–" : `${fmt(live.latest_t)} J`;
  renderEta(live.eta);
}

// The admission's estimate of the run (rig time at least / at most, the recording and the
// memory at most), from its record: what it was admitted on.
function bytes(b) {
  const units = ["B", "kB", "MB", "GB", "TB"];
  let i = 0;
  while (b >= 1000 && i < units.length - 1) {
    b /= 1000;
    i++;
  }
  return `${b.toFixed(b < 10 && i > 0 ? 1 : 0)} ${units[i]}`;
}

async function refreshEstimate() {
  const el = $("estimate");
  const id = state.runId;
  if (!id) return;
  try {
    const e = (await api("GET", `/api/runs/${encodeURIComponent(id)}`)).estimate;
    if (!e || id !== state.runId) return;
    el.dataset.rigMax = String(e.rig_seconds_max);
    el.textContent = `${duration(e.rig_seconds_min)} to ${duration(e.rig_seconds_max)} of rig time, ${
      e.realizations
    } realizations, recording ≤ ${bytes(e.recording_bytes)}, memory ≤ ${bytes(e.memory_bytes)}`;
  } catch (_) {
    /* a run removed: nothing to show */
  }
}

/// `1h02m`, `3m20s`, `12s`: as the command line writes it.
function duration(seconds) {
  const s = Math.round(seconds);
  if (s >= 3600) return `${Math.floor(s / 3600)}h${String(Math.floor((s % 3600) / 60)).padStart(2, "0")}m`;
  if (s >= 60) return `${Math.floor(s / 60)}m${String(s % 60).padStart(2, "0")}s`;
  return `${s}s`;
}

// The time left, from the run's cost estimate weighted by the realizations finished
// (kovacs_run::eta); "estimate" until a rate has been measured. Kept in data-remaining (s)
// for the browser test.
function renderEta(eta) {
  const el = $("eta");
  if (!eta || eta.remaining === null || eta.remaining === undefined) {
    el.textContent = eta ? `${(100 * eta.fraction).toFixed(1)} % done` : "–";
    delete el.dataset.remaining;
    return;
  }
  el.dataset.remaining = String(eta.remaining);
  el.textContent = `${duration(eta.remaining)} left · ${(100 * eta.fraction).toFixed(1)} % done${
    eta.measured ? "" : " (estimate)"
  }`;
}

function renderInstruments(rig) {
  $("rig-name").textContent = rig ? `${rig.name} (${rig.kind})` : "";
  const ul = $("instruments");
  ul.replaceChildren();
  for (const i of (rig && rig.instruments) || []) {
    const li = document.createElement("li");
    li.className = i.healthy ? "" : "unhealthy";
    li.textContent = `${i.name}${i.detail ? " — " + i.detail : ""}`;
    ul.appendChild(li);
  }
}

function renderTable() {
  const tbody = $("table").querySelector("tbody");
  tbody.replaceChildren();
  const rows = [...state.rows.values()].sort((a, b) => b.gamma_w - a.gamma_w);
  for (const r of rows) {
    const tr = document.createElement("tr");
    for (const v of [r.gamma_w, r.t_s_star, r.t_w, r.h_min, r.h_min_err, r.t_min, r.t_m]) {
      const td = document.createElement("td");
      td.textContent = fmt(v);
      tr.appendChild(td);
    }
    tbody.appendChild(tr);
  }
}

// A row per Gamma_w fills in as the protocol goes: T_s* after step 2, t_w after step 4, the
// hump after step 5. Later fields never erase earlier ones.
function mergeRow(r) {
  const key = String(r.gamma_w);
  const old = state.rows.get(key) || {};
  const merged = { ...old };
  for (const [k, v] of Object.entries(r)) if (v !== null && v !== undefined) merged[k] = v;
  state.rows.set(key, merged);
}

function addRow(r) {
  mergeRow(r);
  renderTable();
}

function renderHistory(runs) {
  const tbody = $("history").querySelector("tbody");
  tbody.replaceChildren();
  for (const r of runs) {
    const tr = document.createElement("tr");
    const id = document.createElement("td");
    id.textContent = r.id;
    if (r.kind && r.kind !== "kovacs") {
      const k = document.createElement("span");
      k.className = "kind";
      k.textContent = ` ${r.kind}`;
      id.appendChild(k);
    }
    const st = document.createElement("td");
    st.textContent = r.status + (r.error ? ` (${r.error})` : "");
    st.className = "status-" + r.status;
    const started = document.createElement("td");
    started.textContent = fmtTime(r.started || r.submitted);
    const links = document.createElement("td");
    if (r.status === "queued") {
      const b = document.createElement("button");
      b.textContent = "Cancel";
      b.onclick = () => act("DELETE", `/api/runs/${encodeURIComponent(r.id)}`, "cancelled");
      links.appendChild(b);
    }
    for (const [has, name, label] of [
      [r.has_results, "results.json", "results"],
      [r.has_recording, "recording.mcap", "MCAP"],
    ]) {
      if (!has) continue;
      const a = document.createElement("a");
      a.href = `/api/runs/${encodeURIComponent(r.id)}/${name}`;
      a.textContent = label;
      a.setAttribute("download", "");
      links.append(a, " ");
    }
    tr.append(id, st, started, links);
    tbody.appendChild(tr);
  }
}

function appendLog(line) {
  state.logLines.push(line);
  if (state.logLines.length > LOG_LINES) state.logLines.splice(0, state.logLines.length - LOG_LINES);
  const pre = $("log");
  const atBottom = pre.scrollTop + pre.clientHeight >= pre.scrollHeight - 4;
  const span = document.createElement("span");
  span.className = line.level || "";
  const time = line.time ? line.time.replace(/^.*T/, "").replace(/\..*$/, "") + " " : "";
  span.textContent = `${time}${line.level || ""} ${line.message}\n`;
  pre.appendChild(span);
  while (pre.childNodes.length > LOG_LINES) pre.removeChild(pre.firstChild);
  if (atBottom) pre.scrollTop = pre.scrollHeight;
}

// ---------------------------------------------------------------- data

async function refreshCurves() {
  if (!state.runId || state.curvesPending) return;
  state.curvesPending = true;
  try {
    const cols = Math.max(200, Math.min(4000, Math.round($("plot").clientWidth * (window.devicePixelRatio || 1))));
    state.curves = await api("GET", `/api/runs/${encodeURIComponent(state.runId)}/curves?points=${cols}`);
    for (const w of state.curves.waiting_times || []) mergeRow(w);
    renderTable();
    drawCurves();
  } catch (e) {
    // A run removed or not yet started: the next event brings it.
  } finally {
    state.curvesPending = false;
  }
}

async function refreshTable() {
  if (!state.runId) return;
  try {
    const rows = await api("GET", `/api/runs/${encodeURIComponent(state.runId)}/table`);
    for (const r of rows) mergeRow(r);
    renderTable();
  } catch (_) {
    /* not yet */
  }
}

async function refreshHistory() {
  try {
    const runs = await api("GET", "/api/runs");
    renderHistory(runs);
    if (!state.runId && runs.length) {
      state.runId = runs[0].id;
      refreshCurves();
      refreshTable();
    }
  } catch (e) {
    say(`cannot list runs: ${e.message}`, true);
  }
}

async function act(method, path, done, body) {
  try {
    await api(method, path, body);
    say(done);
  } catch (e) {
    say(e.message, true);
  }
}

async function start() {
  const file = $("protocol-file").files[0];
  let body;
  if (file) {
    body = { protocol_toml: await file.text() };
  } else {
    body = { protocol: $("protocol").value };
  }
  try {
    const run = await api("POST", "/api/runs", body);
    say(`run ${run.id} ${run.status}`);
    refreshHistory();
  } catch (e) {
    say(e.message, true);
  }
}

function current() {
  return state.live && state.live.run_id;
}

// The spheres of the latest frame with positions, drawn as discs at their true size in the
// view (m, the y axis down the image's rows). data-count holds how many are drawn.
const SVG = "http://www.w3.org/2000/svg";
function renderLayer(frame) {
  const svg = $("layer");
  if (!frame) return;
  const n = Math.min(frame.x.length, frame.y.length);
  svg.setAttribute("viewBox", `0 0 ${frame.width} ${frame.height}`);
  let view = svg.querySelector("rect.view");
  if (!view) {
    view = document.createElementNS(SVG, "rect");
    view.setAttribute("class", "view");
    svg.appendChild(view);
  }
  view.setAttribute("width", frame.width);
  view.setAttribute("height", frame.height);
  const circles = svg.getElementsByTagName("circle");
  while (circles.length < n) svg.appendChild(document.createElementNS(SVG, "circle"));
  while (circles.length > n) svg.removeChild(circles[circles.length - 1]);
  const r = String(frame.diameter / 2);
  const stroke = String(frame.diameter / 20);
  for (let i = 0; i < n; i++) {
    const c = circles[i];
    c.setAttribute("cx", frame.x[i]);
    c.setAttribute("cy", frame.y[i]);
    c.setAttribute("r", r);
    c.setAttribute("stroke-width", stroke);
  }
  svg.dataset.count = String(n);
  $("layer-caption").textContent = `${frame.step}, realization ${frame.realization + 1}, t = ${fmt(frame.t, 3)} s, ${n} spheres`;
}

async function refreshLayer() {
  const id = current();
  if (!id) return;
  try {
    renderLayer((await api("GET", `/api/runs/${encodeURIComponent(id)}/layer`)).frame);
  } catch (_) {
    /* shown by the connection state */
  }
}

function connect() {
  const es = new EventSource("/api/events");
  es.onopen = () => ($("connection").textContent = "live");
  es.onerror = () => ($("connection").textContent = "reconnecting…");
  es.addEventListener("live", (e) => renderLive(JSON.parse(e.data)));
  es.addEventListener("run", () => refreshHistory());
  es.addEventListener("row", (e) => addRow(JSON.parse(e.data)));
  es.addEventListener("curve", () => refreshCurves());
  es.addEventListener("log", (e) => appendLog(JSON.parse(e.data)));
}

async function init() {
  $("token").value = localStorage.getItem("kovacs-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("kovacs-token", token()));
  $("start").onclick = start;
  $("pause").onclick = () => current() && act("POST", `/api/runs/${encodeURIComponent(current())}/pause`, "pausing at the next step boundary");
  $("resume").onclick = () => current() && act("POST", `/api/runs/${encodeURIComponent(current())}/resume`, "resumed");
  $("abort").onclick = () => $("confirm-abort").showModal();
  $("confirm-abort").addEventListener("close", () => {
    if ($("confirm-abort").returnValue === "abort" && current()) {
      act("POST", `/api/runs/${encodeURIComponent(current())}/abort`, "aborting: shaker stopping, recording closing");
    }
  });
  window.addEventListener("resize", drawCurves);
  try {
    state.protocols = await api("GET", "/api/protocols");
    const sel = $("protocol");
    for (const p of state.protocols) {
      const o = document.createElement("option");
      o.value = p.name;
      o.textContent = p.kind && p.kind !== "kovacs" ? `${p.name} (${p.kind})` : p.name;
      o.title = p.description || "";
      sel.appendChild(o);
    }
    const status = await api("GET", "/api/status");
    renderInstruments(status.rig);
    renderLive(status.live);
    const logs = await api("GET", "/api/logs?n=100");
    for (const l of logs) appendLog(l);
  } catch (e) {
    say(`cannot reach the daemon: ${e.message}`, true);
  }
  await refreshHistory();
  drawCurves();
  connect();
  // The live curve grows with every frame; no event per frame, so poll while a run is active.
  setInterval(() => {
    if (state.live && state.live.state !== "idle") refreshCurves();
  }, 1000);
  // The layer changes with every clip: a few times a second.
  setInterval(() => {
    if (state.live && state.live.state !== "idle") refreshLayer();
  }, 300);
  setInterval(async () => {
    try {
      renderInstruments((await api("GET", "/api/status")).rig);
    } catch (_) {
      /* shown by the connection state */
    }
  }, 10000);
}

init();
