// EHES rig dashboard: plain JS, plotly.js from the service, live over SSE.
"use strict";

// selected: the point shown in the point plots; it follows the newest finished
// point until the operator clicks one (pinned). The sweep resource is lean (state, progress,
// each point's figures); a point's curves are fetched only for the point shown (detail).
const state = { estopPort: null, sweepId: null, sweep: null, selected: null, pinned: false, refreshTimer: null, lastEventId: 0,
  detail: null, detailKey: null, detailLoading: null };
const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- token and API
function token() { return sessionStorage.getItem("rigToken") || ""; }
function showToken() { $("token-state").textContent = token() ? "token kept for this session" : "no token: read-only"; }
$("token-save").addEventListener("click", () => {
  sessionStorage.setItem("rigToken", $("token").value.trim());
  $("token").value = "";
  showToken();
  presenceConfig();
});

function message(text, ok = false) {  // ok: true (green), "warn" (amber: an e-stop is no success), false (red)
  const m = $("message");
  m.textContent = text;
  m.className = ok === true ? "ok" : ok || "";
  m.hidden = !text;
}

// Every request omits cookies: the API authenticates by bearer token alone, and any page on this
// host can set cookies for it (cookies ignore the port); enough of them made the service answer
// the e-stop and health with 400 (request head too large).
async function api(method, path, body) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (method !== "GET" && token()) headers["Authorization"] = "Bearer " + token();
  let resp;
  try {
    resp = await fetch(path, { method, headers, credentials: "omit", body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    throw new Error(`${method} ${path}: the service did not answer (${err})`);
  }
  let data = null;
  try { data = await resp.json(); } catch (_) { data = null; }
  if (!resp.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail)) : resp.statusText;
    const err = new Error(`${resp.status}: ${detail}`);
    err.status = resp.status;
    throw err;
  }
  return data;
}

async function act(fn, okText) {
  try {
    const r = await fn();
    if (okText) message(okText, true);
    return r;
  } catch (err) {
    message(err.message);
    return null;
  }
}

// ---------------------------------------------------------------- controls
function parseList(text, what) {
  const parts = text.split(/[,;\s]+/).filter((s) => s.length);
  const nums = parts.map(Number);
  const bad = parts.filter((s, i) => !Number.isFinite(nums[i]));
  if (bad.length) throw new Error(`${what}: ${bad.map((b) => JSON.stringify(b)).join(", ")} is not a number`);
  return nums;
}

$("start-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  let body;
  try {
    const targets = $("f-targets").value.trim();
    body = {
      frequencies_hz: parseList($("f-frequencies").value, "frequencies"),
      ...(targets ? { amplitudes_mm: parseList(targets, "targets") } : { commands_pct: parseList($("f-commands").value, "commands") }),
      periods: Number($("f-periods").value),
      label: $("f-label").value,
      unattended: $("f-unattended").checked,
    };
  } catch (err) { message(err.message); return; }
  const r = await act(() => api("POST", "/api/sweeps", body));
  if (r) { message(`sweep ${r.id} started`, true); state.startedMsg = r.id; openSweep(r.id); }
});

function sweepCall(verb) {
  return async () => {
    if (state.sweepId === null) { message("no sweep selected"); return; }
    const r = await act(() => api("POST", `/api/sweeps/${state.sweepId}/${verb}`), `${verb} requested`);
    if (r) scheduleRefresh();
  };
}
$("pause").addEventListener("click", sweepCall("pause"));
$("resume").addEventListener("click", sweepCall("resume"));
$("abort").addEventListener("click", sweepCall("abort"));
$("reset").addEventListener("click", async () => {
  state.estopMsg = null;
  await act(() => api("POST", "/api/reset"), "PLC reset");
  refreshHealth();
});

// The e-stop goes both ways at once: to the rig process's own listener (POST /estop on its own
// port, with the token; no queue of reads before it) and to /api/estop (no token needed). Whichever
// gets through stops the rig; a flood or a pinned connection on one path delays nothing on the
// other. Never blocked by the token, the form or anything else.
async function estopDirect() {
  const port = state.estopPort;
  if (!port || !token() || location.protocol !== "http:") return null;
  try {
    const r = await fetch(`http://${location.hostname}:${port}/estop`, {
      method: "POST", headers: { Authorization: "Bearer " + token() }, credentials: "omit", signal: AbortSignal.timeout(1000) });
    return r.ok ? await r.json() : null;
  } catch (err) { return null; }
}
async function estopViaApi() {
  try {
    const r = await fetch("/api/estop", { method: "POST", credentials: "omit", signal: AbortSignal.timeout(5000) });
    const data = await r.json();
    return r.ok ? data : { failed: data.detail || r.statusText };
  } catch (err) { return { failed: `the service did not answer (${err})` }; }
}
// A 200 alone proves nothing (a local user's server can answer one): the e-stop counts once the
// rig's health says the PLC's own e-stop is active. What the page says follows the PLC's state:
// "sent", then "latched" or "not confirmed", and an unconfirmed press turns to latched as soon as
// the PLC shows it (refreshHealth).
async function estopConfirmed(ms) {
  for (const end = Date.now() + ms; Date.now() < end; await new Promise(r => setTimeout(r, 100))) {
    try { if ((await api("GET", "/api/health")).plc?.estop_active) return true; } catch (err) { /* retry */ }
  }
  return false;
}
function estopMessage(kind, detail) {
  state.estopMsg = kind;
  message(kind === "sent" ? "E-STOP sent: waiting for the PLC to confirm…"
    : kind === "latched" ? `E-STOP latched: outputs at 0 V (the PLC's own state)${detail || ""}. Reset clears it.`
    : `E-STOP not confirmed by the PLC${detail ? ": " + detail : ""}. Use the hardware e-stop.`, "warn");  // never green
}
$("estop").addEventListener("click", async () => {
  estopMessage("sent");
  const answers = [estopDirect(), estopViaApi()];
  const ok = await estopConfirmed(3000);
  const [direct, viaApi] = await Promise.all(answers.map((p) => Promise.race([p, new Promise((r) => setTimeout(() => r(null), 100))])));
  const data = direct || (viaApi && !viaApi.failed ? viaApi : null);
  if (ok) estopMessage("latched", data && data.aborted_sweep ? `, sweep ${data.aborted_sweep} aborted` : "");
  else estopMessage("unconfirmed", viaApi && viaApi.failed ? viaApi.failed : "the PLC does not show it");
  refreshHealth();
  scheduleRefresh();
});

// ---------------------------------------------------------------- the operator's presence
// A black-channel heartbeat (docs/service.md, "The operator's presence"): while this page is
// visible and holds the token, a worker (presence.js) sends POST /presence to the rig process's
// e-stop listener every 250 ms. An attended sweep e-stops when the rig stops hearing every
// dashboard for its bound, so whatever blocks this path (the e-stop's own) stops the rig. A hidden
// tab is no operator: browsers throttle a hidden page (Chromium its timers down to once a minute),
// so on hiding the page ends its chain and goes silent; the rig then stops at the bound.
const presence = { worker: null, lastOk: 0, last: null, hidden: document.hidden };
function presenceConfig() {
  if (!presence.worker) return;
  const url = state.estopPort && location.protocol === "http:" ? `http://${location.hostname}:${state.estopPort}/presence` : null;
  presence.worker.postMessage({ config: { url, token: token() } });
}
function startPresence() {
  try { presence.worker = new Worker("/static/presence.js"); } catch (err) { presence.last = { detail: String(err) }; return; }
  presence.worker.onmessage = (ev) => {
    presence.last = ev.data.body;
    if (ev.data.ok) presence.lastOk = Date.now();
    showPresence();
  };
  presenceConfig();
  if (presence.hidden) presence.worker.postMessage({ leave: "hidden" });
}
document.addEventListener("visibilitychange", () => {
  presence.hidden = document.hidden;
  if (presence.worker) presence.worker.postMessage(presence.hidden ? { leave: "hidden" } : { resume: true });
  showPresence();
});
function showPresence(h) {
  const el = $("presence-state");
  if (h) state.presenceInfo = h.presence;
  const info = state.presenceInfo;
  const fresh = Date.now() - presence.lastOk < 1000;
  const why = presence.last && presence.last.detail ? ` (${presence.last.detail})` : "";
  const mine = presence.hidden ? "this tab is hidden: it is no operator"
    : !token() ? "this dashboard has no token: it cannot tell the rig an operator is here"
    : !state.estopPort ? "the e-stop listener is not serving: no presence can reach the rig"
    : fresh ? "this dashboard is telling the rig an operator is here" : `this dashboard's presence is not getting through${why}`;
  const sweep = info && info.armed_sweep ? `attended sweep ${info.armed_sweep} (stops after ${info.timeout_s} s without presence)`
    : state.sweep && state.sweep.state === "running" && state.sweep.request && state.sweep.request.unattended ? "unattended sweep" : "";
  el.textContent = sweep ? `${sweep} · ${mine}` : mine;
  el.className = presence.hidden || !fresh ? (info && info.armed_sweep ? "bad" : "") : "good";
}
setInterval(() => showPresence(), 500);
startPresence();

$("diagnose").addEventListener("click", async () => {
  if (state.sweepId === null) { message("no sweep selected"); return; }
  $("diagnosis-body").textContent = "diagnosing…";
  const r = await act(() => api("POST", `/api/sweeps/${state.sweepId}/diagnose`));
  renderDiagnosis(r);
});

// ---------------------------------------------------------------- health
async function refreshHealth() {
  let h;
  try { h = await api("GET", "/api/health"); } catch (err) { $("plc-mode").textContent = "service unreachable"; return; }
  state.estopPort = (h.estop_listener && !h.estop_listener.error) ? h.estop_listener.port : null;
  presenceConfig();
  showPresence(h);
  const p = h.plc || {};
  $("plc-address").textContent = p.address || "–";
  $("plc-cpu").textContent = p.cpu || "–";
  // A PLC that is not identified as the rig's program gets nothing written; the engineer must see why.
  const why = p.error || p.last_error;
  $("plc-mode").textContent = p.connected ? (p.mode || "?")
    : p.program_problem ? `not the rig's program, nothing written: ${p.program_problem}`
    : `not connected${why ? ": " + why : ""}`;
  // An e-stop or a fault stays until a person's Reset: a red banner, Start disabled, Mode not green.
  const latched = !!p.connected && (!!p.estop_active || p.state === "fault" || !!p.blocked);
  $("estop-banner").hidden = !latched;
  $("estop-banner").textContent = !latched ? "" : (p.estop_active || p.fault === "estop") ? "E-STOP ACTIVE — press Reset to clear"
    : `PLC FAULT (${p.fault || "?"}) — press Reset to clear`;
  $("estop-banner").title = p.blocked || "";
  // the e-stop's message follows the PLC: an unconfirmed press the PLC now shows is latched after all
  if (state.estopMsg === "unconfirmed" && p.connected && p.estop_active) estopMessage("latched");
  else if (state.estopMsg === "latched" && p.connected && !p.estop_active) { state.estopMsg = null; message(""); }
  $("start").disabled = latched || !p.connected;
  $("start").title = latched ? p.blocked || "the PLC is e-stopped or in fault: press Reset first" : p.connected ? "" : "the PLC is not connected";
  $("plc-mode").className = !p.connected || p.mode !== "RUN" ? "bad" : latched ? "" : "good";
  $("plc-state").textContent = plcStateText(p, h.active_sweep);
  $("plc-heartbeat").textContent = heartbeatText(p);
  $("plc-heartbeat").className = p.heartbeat === undefined ? "" : p.heartbeat_running ? "good" : "bad";
  // the hardwired e-stop chain (I0.2) and the valve enable (Q4.2), as the PLC reads and drives them
  $("plc-chain").textContent = p.estop_chain_open === undefined ? "–"
    : `${p.estop_chain_open ? "OPEN (close it, then reset)" : "closed"} · valve enable ${p.valve_enable ? "on" : "off"}`;
  $("plc-chain").className = p.estop_chain_open ? "bad" : "";
  const e = h.export_folder || {};
  $("export-folder").textContent = `${e.path || "–"}${e.exists === false ? " (missing)" : ""}${e.quarantined ? ` · ${e.quarantined} quarantined` : ""}`;
  $("export-last").textContent = e.last_file || "–";
  if (h.active_sweep && h.active_sweep !== state.sweepId) openSweep(h.active_sweep);
}

// The PLC's state word is its last run's: between the single and the dual run of a point, and
// while the exports arrive, it says "done" though the sweep's point is still being measured.
function plcStateText(p, activeSweep) {
  if (!p.state) return "–";
  const fault = p.fault && p.fault !== "none" ? ` (${p.fault})` : "";
  const cur = state.sweep && state.sweep.id === activeSweep && state.sweep.progress ? state.sweep.progress.current : null;
  if (cur && !fault && ["done", "idle"].includes(p.state)) return `between runs of point #${cur.index} (PLC ${p.state})`;
  return `${p.state}${fault}`;
}

// The heartbeat as its age: "OK" while its count moves, how long it has not, or "stopped".
function heartbeatText(p) {
  if (p.heartbeat === undefined) return "–";
  const now = Date.now(), hb = state.heartbeat || (state.heartbeat = { count: null, at: now });
  if (p.heartbeat !== hb.count) { hb.count = p.heartbeat; hb.at = now; }
  const age = (now - hb.at) / 1000;
  const word = p.heartbeat_running === false ? "stopped"
    : age < 5 ? "OK" : `no beat for ${Math.round(age)} s`;
  return `${word}${p.watchdog_tripped ? " · watchdog tripped" : ""}`;
}

// ---------------------------------------------------------------- sweep view
function scheduleRefresh() {
  if (state.refreshTimer) return;
  state.refreshTimer = setTimeout(async () => { state.refreshTimer = null; await refreshSweep(); }, 150);
}

async function openSweep(id) {
  state.sweepId = id;
  state.selected = null;
  state.pinned = false;
  state.detail = null;
  state.detailKey = null;
  await refreshSweep();
  refreshHistory();
}

async function refreshSweep() {
  if (state.sweepId === null) return;
  let s;
  try { s = await api("GET", `/api/sweeps/${state.sweepId}`); } catch (err) { message(err.message); return; }
  state.sweep = s;
  renderSweep(s);
}

// Time left: counted down from the service's expected end (the estimate is made when a point ends).
function etaText(pr) {
  if (pr.expected_end_at) return `${Math.max(0, Math.round((Date.parse(pr.expected_end_at) - Date.now()) / 1000))} s`;
  return pr.eta_s === null || pr.eta_s === undefined ? "–" : `${Math.round(pr.eta_s)} s`;
}

// The shown point's curves: fetched when the point shown or its stored state changes, never per poll.
async function showPoint(p) {
  if (!p) { state.detail = null; state.detailKey = null; renderPoint(null, null); return; }
  const key = `${state.sweepId}/${p.index}/${p.state}/${p.runs.length}/${!!p.measured}/${!!p.simulated}`;
  if (key === state.detailKey && state.detail) { renderPoint(p, state.detail); return; }
  if (state.detailLoading === key) return;
  state.detailLoading = key;
  let d = null;
  try { d = await api("GET", `/api/sweeps/${state.sweepId}/points/${p.index}`); } catch (err) { message(err.message); }
  if (state.detailLoading === key) state.detailLoading = null;
  if (!d || d.sweep_id !== state.sweepId || d.index !== state.selected) return;  // the operator moved on meanwhile
  state.detail = d;
  state.detailKey = key;
  renderPoint(p, d);
}

function fmt(x, d = 3) { return x === null || x === undefined ? "–" : Number(x).toFixed(d); }
function pct(x) { return x === null || x === undefined ? "–" : (100 * x).toFixed(1) + " %"; }

function renderSweep(s) {
  // the green "sweep N started" says what was true then: once that sweep has ended it goes
  if (state.startedMsg === s.id && !sweepLive(s.state)) {
    state.startedMsg = null;
    if ($("message").textContent === `sweep ${s.id} started`) message("");  // never another message
  }
  $("sweep-id").textContent = s.id;
  $("sweep-label").textContent = s.label ? `“${s.label}”` : "";
  $("sweep-state").textContent = s.state;
  $("sweep-state").className = sweepClass(s.state);
  $("sweep-reason").textContent = s.reason || "";
  const pr = s.progress || {};
  $("sweep-progress").max = pr.total || 1;
  $("sweep-progress").value = (pr.done || 0) + (pr.failed || 0);
  $("sweep-count").textContent = `${pr.done || 0} / ${pr.total || 0}${pr.failed ? ` (${pr.failed} failed)` : ""}`;
  syncHistoryRow(s);
  $("sweep-eta").textContent = etaText(pr);
  const cur = pr.current;
  $("sweep-current").textContent = cur ? `#${cur.index} ${cur.frequency_hz} Hz ${cur.command_pct} % ${cur.run || ""}` : "–";
  const done = s.points.filter((p) => p.measured && p.simulated);
  if (!state.pinned || !done.some((p) => p.index === state.selected)) {
    state.selected = done.length ? done[done.length - 1].index : null;
  }
  renderTable(s);
  showPoint(s.points.find((p) => p.index === state.selected) || null);
  renderSweepPlots(s);
  renderDiagnosis(s.diagnosis);
  if (window.rigModels) rigModels.onSweep(s);  // models.js: a confirmation's before/after table
}

// A target sweep's point: achieved / aimed [mm], the error and which run of its target it was.
function targetCell(t) {
  if (!t) return "–";
  const err = t.error_pct === null ? "" : ` (${t.error_pct >= 0 ? "+" : ""}${t.error_pct.toFixed(2)} %)`;
  return `${fmt(t.achieved_mm)} / ${fmt(t.amplitude_mm)}${err} · run ${t.attempt} of ≤${t.max_runs} · ${t.outcome}`;
}

function renderTable(s) {
  const tb = $("points-table").querySelector("tbody");
  tb.innerHTML = "";
  for (const p of s.points) {
    const m = p.measured || {}, q = p.simulated || {};
    const tr = document.createElement("tr");
    tr.dataset.index = p.index;
    if (p.index === state.selected) tr.className = "selected";
    const cells = [p.index, p.frequency_hz, p.command_pct, p.state + (p.reason ? ": " + p.reason : ""),
      `${fmt(m.amp_single_mm)} / ${fmt(q.amp_single_mm)}`, `${fmt(m.amp_dual_mm)} / ${fmt(q.amp_dual_mm)}`,
      `${pct(m.improvement)} / ${pct(q.improvement)}`, `${fmt(m.peak_bias_gain)} / ${fmt(q.peak_bias_gain)}`,
      targetCell(p.target)];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
    if (p.target && (p.target.outcome === "missed" || p.target.outcome === "failed")) tr.lastChild.className = "bad";
    else if (p.target && p.target.outcome === "reached") tr.lastChild.className = "good";
    tr.addEventListener("click", () => { state.selected = p.index; state.pinned = true; renderSweep(state.sweep); });
    tb.appendChild(tr);
  }
}

const layoutBase = (title, x, y) => ({
  title: { text: title, font: { size: 13 } }, margin: { l: 50, r: 10, t: 35, b: 40 },
  xaxis: { title: { text: x } }, yaxis: { title: { text: y } }, legend: { font: { size: 9 } }, uirevision: "keep",
});


function renderPoint(p, detail) {
  $("point-title").textContent = p ? `#${p.index}: ${p.frequency_hz} Hz, ${p.command_pct} %` : "–";
  const m = detail && detail.measured, q = detail && detail.simulated;
  const traces = { wave: [], bias: [], gains: [] };
  if (m && q) {
    const ph = (c) => c.t_s.map((t) => t * p.frequency_hz * 360);
    // measured: wide and translucent, underneath; simulated: dashed and narrow, on top, so that
    // both stay visible where they coincide
    const line = (dash) => (dash ? { dash: "dash", width: 2 } : { dash: "solid", width: 6 });
    for (const [src, name, dash] of [[m, "measured", false], [q, "simulated", true]]) {
      const x = ph(src);
      const o = dash ? 1 : 0.35;
      traces.wave.push({ x, y: src.x_single_mm, name: `${name} single`, opacity: o, line: { ...line(dash), color: "#2563eb" } });
      traces.wave.push({ x, y: src.x_dual_mm, name: `${name} dual`, opacity: o, line: { ...line(dash), color: "#dc2626" } });
      traces.bias.push({ x, y: src.bias_gain, name: `${name} bias gain`, opacity: o, line: { ...line(dash), color: "#16a34a" } });
      traces.gains.push({ x, y: src.gain_s, name: `${name} gain_s`, opacity: o, line: { ...line(dash), color: "#2563eb" } });
      traces.gains.push({ x, y: src.gain_d, name: `${name} gain_d`, opacity: o, line: { ...line(dash), color: "#f59e0b" } });
    }
    if (window.rigModels) rigModels.addPointTraces(p, traces);  // models.js: the baseline and the active version
  }
  Plotly.react("plot-waveforms", traces.wave, layoutBase("Displacement over one period", "phase [°]", "x̃ [mm]"));
  Plotly.react("plot-bias", traces.bias, layoutBase("Bias gain (Fig. 6)", "phase [°]", "gain_e [–]"));
  Plotly.react("plot-gains", traces.gains, layoutBase("gain_s and gain_d (Fig. 5)", "phase [°]", "gain [–]"));
}

const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#f59e0b", "#0891b2", "#be185d", "#4b5563"];

function seriesBy(points, groupKey, xKey, yKey) {
  const groups = new Map();
  for (const p of points) {
    if (!p.measured || !p.simulated) continue;
    const g = p[groupKey];
    if (!groups.has(g)) groups.set(g, []);
    groups.get(g).push(p);
  }
  const traces = [];
  let i = 0;
  for (const [g, ps] of [...groups.entries()].sort((a, b) => a[0] - b[0])) {
    ps.sort((a, b) => a[xKey] - b[xKey]);
    const color = PALETTE[i++ % PALETTE.length];
    const unit = groupKey === "command_pct" ? "%" : "Hz";
    const x = ps.map((p) => p[xKey]);
    // one legend entry per group (a click hides both of its lines): 10 for Fig. 10's frequencies, not 20;
    // measured wide and translucent underneath, simulated dashed on top (the legend's title says which)
    const group = `${groupKey}-${g}`;
    traces.push({ x, y: ps.map((p) => p.measured[yKey]), name: `measured ${g} ${unit}`, legendgroup: group, mode: "lines+markers",
      opacity: 0.45, line: { color, width: 6 }, marker: { size: 9 } });
    traces.push({ x, y: ps.map((p) => p.simulated[yKey]), name: `simulated ${g} ${unit}`, legendgroup: group, showlegend: false,
      mode: "lines+markers", line: { color, dash: "dash", width: 2 }, marker: { symbol: "circle-open" } });
  }
  return traces;
}

const SWEEP_LEGEND = { font: { size: 9 }, title: { text: "wide: measured · dashed: simulated", font: { size: 9 } } };
const sweepLayout = (title, x, y) => ({ ...layoutBase(title, x, y), legend: SWEEP_LEGEND });

function renderSweepPlots(s) {
  const peakF = seriesBy(s.points, "command_pct", "frequency_hz", "peak_bias_gain");
  if (window.rigModels) rigModels.addSweepTraces(s, peakF);  // models.js: the baseline and the active version
  Plotly.react("plot-peak-frequency", peakF,
    sweepLayout("Peak bias gain vs frequency (Fig. 8)", "frequency [Hz]", "peak bias gain [–]"));
  const peakC = seriesBy(s.points, "frequency_hz", "command_pct", "peak_bias_gain");
  if (window.rigModels) rigModels.addSweepTraces(s, peakC, "frequency_hz", "command_pct", "peak_bias_gain");
  Plotly.react("plot-peak-command", peakC,
    sweepLayout("Peak bias gain vs command (Fig. 10)", "command [%]", "peak bias gain [–]"));
  const gain = seriesBy(s.points, "command_pct", "frequency_hz", "improvement");
  if (window.rigModels) rigModels.addSweepTraces(s, gain, "command_pct", "frequency_hz", "improvement");
  Plotly.react("plot-improvement", gain,
    sweepLayout("Improvement added by valve 2", "frequency [Hz]", "a_dual / a_single − 1"));
}

function renderDiagnosis(d) {
  const el = $("diagnosis-body");
  if (!d) { el.textContent = "No diagnosis yet."; el.className = "muted"; return; }
  el.className = "";
  el.innerHTML = "";
  const line = (html, text) => {
    const div = document.createElement("div");
    if (html) div.innerHTML = html; else div.textContent = text;
    el.appendChild(div);
    return div;
  };
  const head = line(`<b>verdict:</b> <span id="diagnosis-verdict"></span> — <b>cause:</b> <span id="diagnosis-cause"></span>`);
  head.querySelector("#diagnosis-verdict").textContent = d.verdict || "–";
  head.querySelector("#diagnosis-cause").textContent = d.cause;
  const fmtParams = (c) => Object.entries(c.parameters || {}).map(([k, v]) => {
    const iv = (c.interval || {})[k];
    return `${k} = ${Number(v).toPrecision(3)}${iv ? ` (95 %: ${Number(iv[0]).toPrecision(3)} … ${Number(iv[1]).toPrecision(3)})` : ""}`;
  }).join(", ");
  const causes = d.causes || [];
  if (causes.length) {
    const ul = document.createElement("ul"); ul.id = "diagnosis-causes";
    for (const c of causes) { const li = document.createElement("li"); li.textContent = `${c.cause}: parameter ${fmtParams(c)}`; ul.appendChild(li); }
    el.appendChild(ul);
  }
  for (const a of d.ambiguous || []) line(null, `ambiguous with ${a.causes.map((c) => `${c.cause} (${fmtParams(c)})`).join(" + ")}: ${a.why}`);
  if (d.gain && d.gain.error_reduction_pct !== undefined && causes.length) line(null, `gain in agreement: ${Number(d.gain.error_reduction_pct).toFixed(1)} % less error`);
  if ((d.outliers || []).length) {
    const ul = document.createElement("ul"); ul.id = "diagnosis-outliers";
    for (const o of d.outliers) {
      const li = document.createElement("li");
      li.textContent = `outlier ${o.file} (${o.frequency_hz} Hz, ${o.command_pct} %, ${o.valves}): ${o.why}`;
      ul.appendChild(li);
    }
    el.appendChild(ul);
  }
  if (d.unexplained && (d.verdict === "partly_explained" || d.verdict === "unexplained")) line(null, `still unexplained: ${d.unexplained.text}`).id = "diagnosis-unexplained";
  const next = d.next_experiment || [];
  if (next.length) {
    line(null, "measure next: " + next.map((p) => `${p.frequency_hz} Hz, ${p.command_pct} %, ${p.valves}`).join("; ")).id = "diagnosis-next";
    const btn = document.createElement("button");
    btn.type = "button"; btn.id = "run-next"; btn.textContent = "Run the proposed points";
    btn.addEventListener("click", async () => {
      const uniq = (xs) => [...new Set(xs)];
      $("f-frequencies").value = uniq(next.map((p) => p.frequency_hz)).join(", ");
      $("f-commands").value = uniq(next.map((p) => p.command_pct)).join(", ");
      $("f-label").value = `next experiment for sweep ${state.sweepId}`;
      const body = { frequencies_hz: uniq(next.map((p) => p.frequency_hz)), commands_pct: uniq(next.map((p) => p.command_pct)),
        periods: Number($("f-periods").value), label: $("f-label").value };
      const r = await act(() => api("POST", "/api/sweeps", body));
      if (r) { message(`sweep ${r.id} started with the proposed points`, true); openSweep(r.id); }
    });
    el.appendChild(btn);
  }
  if (d.summary) line(null, d.summary);
  if (window.rigModels) rigModels.onDiagnosis(d, el);  // models.js: adopt it as the rig's model
}

// ---------------------------------------------------------------- history
async function refreshHistory() {
  let list;
  try { list = await api("GET", "/api/sweeps"); } catch (err) { return; }
  const tb = $("history-table").querySelector("tbody");
  tb.innerHTML = "";
  for (const s of list) {
    const tr = document.createElement("tr");
    tr.dataset.sweepId = s.id;
    for (const c of [s.id, s.label || "", s.state, `${s.progress.done}/${s.progress.total}`]) {
      const td = document.createElement("td"); td.textContent = c; tr.appendChild(td);
    }
    const td = document.createElement("td");
    const open = document.createElement("button");
    open.textContent = "open"; open.type = "button";
    open.addEventListener("click", (ev) => { ev.stopPropagation(); openSweep(s.id); });
    const exp = document.createElement("a");
    exp.textContent = " export"; exp.href = `/api/sweeps/${s.id}/export`;
    td.appendChild(open); td.appendChild(exp); tr.appendChild(td);
    tb.appendChild(tr);
  }
  if (state.sweepId === null && list.length) openSweep(list[0].id);
}

// The shown sweep's row follows the sweep card (it was fetched only when a sweep changed state,
// so it lagged: 4/50 beside 24/50).
function syncHistoryRow(s) {
  const tr = document.querySelector(`#history-table tr[data-sweep-id="${s.id}"]`);
  if (!tr || !s.progress) return;
  tr.children[2].textContent = s.state;
  tr.children[3].textContent = `${s.progress.done || 0}/${s.progress.total || 0}`;
}

// ---------------------------------------------------------------- live events
// The sweep and point states and the event kinds come from the service (GET /api/protocol:
// rig/protocol/states.py, rig/protocol/events.py), not from lists kept here. Until it has
// answered, every sweep counts as live (no model run is asked for) and none is coloured.
let protocol = null;
function sweepLive(st) { return !protocol || protocol.states.sweep.live.includes(st); }
function sweepClass(st) {
  if (!protocol) return "";
  const sw = protocol.states.sweep;
  return st === sw.success ? "good" : sw.terminal.includes(st) ? "bad" : "";
}

// Point events are applied to the shown sweep at once; the lean sweep resource is then
// revalidated (a 304 when nothing else changed).
function applyPointEvent(k, data) {
  const s = state.sweep;
  if (!s || data.sweep_id !== s.id) return;
  const p = s.points.find((x) => x.index === data.index);
  if (!p) return;
  const roles = protocol.events.roles;
  const announced = roles.point_state[k];  // the point state this kind announces
  if (announced !== undefined) {
    p.state = announced;
    p.reason = data.reason === undefined ? null : data.reason;
    if (data.measured !== undefined) { p.measured = data.measured; p.simulated = data.simulated; }
    if (protocol.states.point.live.includes(announced)) {
      s.progress.current = { index: p.index, frequency_hz: p.frequency_hz, command_pct: p.command_pct, run: "single" };
    }
    // The progress counts (done, failed) are named after the point states they count (rig/api/views.py).
    if (typeof s.progress[announced] === "number") s.progress[announced] = s.points.filter((x) => x.state === announced).length;
  }
  if (roles.run_started.includes(k) && s.progress.current) s.progress.current.run = data.valves;
  renderSweep(s);
}

async function connectEvents() {
  try { protocol = await api("GET", "/api/protocol"); } catch (err) { message(err.message); setTimeout(connectEvents, 2000); return; }
  if (state.sweep) renderSweep(state.sweep);  // drawn before the states were known
  const roles = protocol.events.roles;
  const es = new EventSource("/api/events");
  for (const k of protocol.events.kinds) {
    es.addEventListener(k, (ev) => {
      state.lastEventId = Number(ev.lastEventId) || state.lastEventId;
      const data = JSON.parse(ev.data);
      if (roles.new_sweep.includes(k)) { openSweep(data.sweep_id); return; }
      if (k in roles.point_state || roles.run_started.includes(k)) applyPointEvent(k, data);
      if (data.sweep_id === undefined || data.sweep_id === state.sweepId || data.sweep_id === null) scheduleRefresh();
      if (roles.sweep_list.includes(k)) { refreshHistory(); refreshHealth(); }
    });
  }
  // Sent by the stream itself: "dropped" (this page fell too far behind; the browser reconnects and
  // resumes), "resync" (what was replayed after a reconnect; refetch all if some events are lost).
  es.addEventListener("dropped", () => { $("plc-heartbeat").dataset.sse = "dropped"; });
  es.addEventListener("resync", (ev) => {
    const r = JSON.parse(ev.data);
    if (r.lost || r.note) { refreshHistory(); scheduleRefresh(); }
  });
  es.onerror = () => { $("plc-heartbeat").dataset.sse = "reconnecting"; };
  window.rigEvents = es;
}

showToken();
refreshHealth();
refreshHistory();
connectEvents();
setInterval(refreshHealth, 2000);
setInterval(() => { if (state.sweep && state.sweep.progress) $("sweep-eta").textContent = etaText(state.sweep.progress); }, 1000);
