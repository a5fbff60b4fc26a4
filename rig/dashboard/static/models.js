// Model versions on the dashboard: the active version, the list, adopt a diagnosis,
// the baseline's and the active version's traces beside the measurement, a confirmation's table.
// app.js calls the hooks of window.rigModels; every number shown comes from the API
// (/api/models, /api/sweeps/{id}/points/{i}?model=N, the sweep's "confirmation").
"use strict";

const models = { list: null, active: 0, resim: new Map(), loading: new Set() };

async function refreshModels() {
  let r;
  try { r = await api("GET", "/api/models"); } catch (err) { return; }
  const changed = !models.list || models.active !== r.active || models.list.length !== r.versions.length;
  models.list = r.versions;
  models.active = r.active;
  renderModels();
  if (changed && state.sweep) renderSweep(state.sweep);  // the plots' extra traces follow the active version
}

function paramsText(p) {
  return Object.entries(p || {}).map(([k, v]) => `${k} = ${Number(v).toPrecision(4)}`).join(", ") || "(the baseline config)";
}

function renderModels() {
  const cur = (models.list || []).find((v) => v.id === models.active);
  $("model-active").textContent = cur ? `v${cur.id}: ${cur.label}` : `v${models.active}`;
  $("model-active-params").textContent = cur ? paramsText(cur.parameters) : "";
  const tb = $("models-table").querySelector("tbody");
  tb.innerHTML = "";
  for (const v of models.list || []) {
    const tr = document.createElement("tr");
    tr.dataset.id = v.id;
    if (v.active) tr.className = "selected";
    const pv = v.provenance || {};
    const from = pv.sweep_id ? `sweep ${pv.sweep_id}, diagnosis ${pv.diagnosis_event_id}` : v.source;
    const cells = [v.id, v.label, paramsText(v.parameters), from, `${(pv.created_at || "").slice(0, 19)} ${pv.created_by || ""}`,
      v.active ? "active" : (v.valid ? "" : `invalid: ${v.problem}`)];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
    const td = document.createElement("td");
    if (!v.active && v.valid) {
      const b = document.createElement("button");
      b.type = "button"; b.textContent = "activate"; b.className = "model-activate";
      b.addEventListener("click", async (ev) => {
        ev.stopPropagation();
        const r = await act(() => api("POST", `/api/models/${v.id}/activate`), `model version ${v.id} is active`);
        if (r) refreshModels();
      });
      td.appendChild(b);
    }
    if (v.id !== 0) {
      const c = document.createElement("button");
      c.type = "button"; c.textContent = "confirm"; c.className = "model-confirm";
      c.title = "Run a fresh sweep (the grid of its diagnosis' sweep) and compare this version with the baseline on it";
      c.addEventListener("click", (ev) => { ev.stopPropagation(); confirmModel(v.id); });
      td.appendChild(c);
    }
    tr.appendChild(td);
    tb.appendChild(tr);
  }
}

async function adoptDiagnosis(d) {
  const v = await act(() => api("POST", "/api/models", { from_diagnosis: d.id }));
  if (!v) return;
  const r = await act(() => api("POST", `/api/models/${v.id}/activate`), `model version ${v.id} (${v.label}) adopted: the next sweep's live simulation runs it`);
  if (r) refreshModels();
}

async function confirmModel(id) {
  const r = await act(() => api("POST", "/api/sweeps", { confirms: id, label: `confirmation of model version ${id}` }));
  if (r) { message(`sweep ${r.id} started: it confirms model version ${id}`, true); openSweep(r.id); }
}

// The re-simulated point (its curves and figures) against version ``id``, cached per point and stored state.
// Not asked for while the sweep runs: the service runs no model beside a sweep (409).
function resimulated(p, id) {
  if (!state.sweep || sweepLive(state.sweep.state)) return null;  // app.js: the states the service serves
  const key = `${state.sweepId}/${p.index}/${id}/${p.runs.length}`;
  if (models.resim.has(key)) return models.resim.get(key);
  if (!models.loading.has(key)) {
    models.loading.add(key);
    resimQueue.push({ key, url: `/api/sweeps/${state.sweepId}/points/${p.index}?model=${id}` });
    pumpResim();
  }
  return null;
}

// One re-simulation request at a time: the service computes one at a time and refuses a crowd (409).
const resimQueue = [];
let resimBusy = false;
function pumpResim() {
  if (resimBusy || !resimQueue.length) return;
  const { key, url } = resimQueue.shift();
  resimBusy = true;
  api("GET", url).then((d) => {
    models.resim.set(key, d.model);
    if (state.sweep) renderSweep(state.sweep);
  }).catch((err) => message(err.message))
    .finally(() => { models.loading.delete(key); resimBusy = false; pumpResim(); });
}

// Which versions to draw beside what the sweep's live simulation ran: the baseline, the active one.
function extraVersions(s) {
  const ran = s.model_id === null || s.model_id === undefined ? 0 : s.model_id;
  const out = [];
  if (ran !== 0) out.push([0, "baseline", "#6b7280"]);
  if (models.active !== ran && models.active !== 0) out.push([models.active, `active v${models.active}`, "#9333ea"]);
  return out;
}

function addPointTraces(p, traces) {
  const s = state.sweep;
  if (!p || !s || !p.measured) return;
  for (const [id, name, color] of extraVersions(s)) {
    const m = resimulated(p, id);
    if (!m) continue;
    const x = m.curves.t_s.map((t) => t * p.frequency_hz * 360);
    const line = { dash: "dot", color };
    traces.wave.push({ x, y: m.curves.x_single_mm, name: `${name} single`, line });
    traces.wave.push({ x, y: m.curves.x_dual_mm, name: `${name} dual`, line });
    traces.bias.push({ x, y: m.curves.bias_gain, name: `${name} bias gain`, line });
    traces.gains.push({ x, y: m.curves.gain_d, name: `${name} gain_d`, line });
  }
}

// Across the sweep: a summary metric (peak bias gain, improvement) of the baseline and the active
// version, grouped as the measured traces are (finished sweeps only: a live sweep's CPU is the
// heartbeat's and the live simulation's). groupKey/xKey: "command_pct" or "frequency_hz".
function addSweepTraces(s, traces, groupKey = "command_pct", xKey = "frequency_hz", yKey = "peak_bias_gain") {
  if (!s || sweepLive(s.state) || s.points.length > 60) return;
  const done = s.points.filter((p) => p.measured && p.simulated);
  const unit = groupKey === "command_pct" ? "%" : "Hz";
  for (const [id, name, color] of extraVersions(s)) {
    const byG = new Map();
    for (const p of done) {
      const m = resimulated(p, id);
      if (!m || m.summary[yKey] === undefined) continue;
      if (!byG.has(p[groupKey])) byG.set(p[groupKey], []);
      byG.get(p[groupKey]).push([p[xKey], m.summary[yKey]]);
    }
    for (const [g, xy] of [...byG.entries()].sort((a, b) => a[0] - b[0])) {
      xy.sort((a, b) => a[0] - b[0]);
      traces.push({ x: xy.map((q) => q[0]), y: xy.map((q) => q[1]), name: `${name} ${g} ${unit}`, mode: "lines+markers",
        line: { color, dash: "dot" }, marker: { symbol: "x" } });
    }
  }
}

function addAdoptButton(d, el) {
  if (!d || d.id === undefined || !(d.causes || []).length || !["explained", "partly_explained"].includes(d.verdict)) return;
  const b = document.createElement("button");
  b.type = "button"; b.id = "adopt-diagnosis"; b.textContent = "Adopt as the rig's model";
  b.title = "Make a model version of this diagnosis' fitted parameters and activate it";
  b.addEventListener("click", () => adoptDiagnosis(d));
  el.appendChild(b);
}

function f3(x, d = 4) { return x === null || x === undefined ? "–" : Number(x).toFixed(d); }

function renderSweepModel(s) {
  const ran = s && s.model_id !== null && s.model_id !== undefined ? s.model_id : null;
  const v = (models.list || []).find((x) => x.id === ran);
  $("sweep-model").textContent = ran === null ? "(simulated: the config at the time; before model versions)"
    : `(simulated: model version ${ran}${v ? ` “${v.label}”` : ""}; dotted: ${extraVersions(s).map((e) => e[1]).join(", ") || "no other version"})`;
}

function renderConfirmation(s) {
  if (s) renderSweepModel(s);
  const el = $("confirmation-body");
  const c = s && s.confirmation;
  if (!c) { el.textContent = "This sweep confirms no model version."; el.className = "muted"; return; }
  el.className = "";
  el.innerHTML = "";
  const head = document.createElement("div");
  head.id = "confirmation-head";
  head.textContent = c.state === "done" ? `model version ${c.model_id} against the baseline on this sweep's ${c.points} fresh points`
    : `model version ${c.model_id}: ${c.state} (${c.why})`;
  el.appendChild(head);
  if (c.state !== "done") return;
  const t = document.createElement("table");
  t.id = "confirmation-table";
  t.innerHTML = "<thead><tr><th>error</th><th>baseline</th><th>version</th><th>less error</th></tr></thead><tbody></tbody>";
  const rows = [["amplitude_pct", "amplitude [%] worst", "max"], ["phase_deg", "phase [°] worst", "max"],
    ["peak_bias_gain", "peak bias gain worst", "max"], ["amplitude_pct", "amplitude [%] rms", "rms"],
    ["phase_deg", "phase [°] rms", "rms"], ["peak_bias_gain", "peak bias gain rms", "rms"]];
  for (const [k, label, kind] of rows) {
    const g = c.gain[k];
    const tr = document.createElement("tr");
    tr.dataset.metric = `${k}_${kind}`;
    const red = kind === "max" ? g.max_reduction_pct : g.reduction_pct;
    for (const v of [label, f3(g[`before_${kind}`]), f3(g[`after_${kind}`]), red === null ? "–" : `${red.toFixed(1)} %`]) {
      const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
    }
    t.querySelector("tbody").appendChild(tr);
  }
  el.appendChild(t);
}

window.rigModels = {
  onSweep: renderConfirmation,
  onDiagnosis: addAdoptButton,
  addPointTraces,
  addSweepTraces,
};
refreshModels();
setInterval(refreshModels, 5000);
