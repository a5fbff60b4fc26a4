// The operator's presence, in a worker of its own: the page's main thread can be busy for
// hundreds of milliseconds (plotly redrawing four plots on a loaded machine) and its timers wait
// for it; a worker's do not. It sends POST /presence to the rig process's e-stop listener every
// PRESENCE_MS, each message carrying the nonce of the last answer (docs/service.md, "The operator's
// presence"), and tells the page what happened. The page says when to pause (its tab is hidden:
// a hidden tab is no operator) and what the listener and the token are.
"use strict";
const PRESENCE_MS = 250;
let cfg = { url: null, token: "" }, nonce = null, paused = false, timer = null;

async function beat() {
  timer = null;
  if (paused) return;
  if (cfg.url && cfg.token) {
    try {
      const r = await fetch(cfg.url + (nonce ? "?nonce=" + encodeURIComponent(nonce) : ""), {
        method: "POST", credentials: "omit", headers: { Authorization: "Bearer " + cfg.token },
        signal: AbortSignal.timeout(800) });
      const body = await r.json();
      nonce = body.next || null;
      postMessage({ ok: r.ok && !!body.counted, status: r.status, body });
    } catch (err) {
      nonce = null;  // a lost answer: the next message starts a new chain
      postMessage({ ok: false, status: 0, body: { detail: String(err) } });
    }
  }
  if (!paused && timer === null) timer = setTimeout(beat, PRESENCE_MS);
}

onmessage = async (ev) => {
  const m = ev.data;
  if (m.config) {
    const changed = m.config.url !== cfg.url || m.config.token !== cfg.token;
    cfg = m.config;
    if (changed) nonce = null;
  }
  if (m.leave) {  // the tab is hidden: end the chain on purpose, then stay silent
    paused = true;
    if (timer !== null) { clearTimeout(timer); timer = null; }
    if (nonce && cfg.url && cfg.token) {
      const n = nonce;
      nonce = null;
      try {
        await fetch(cfg.url + "?nonce=" + encodeURIComponent(n) + "&leave=" + encodeURIComponent(m.leave), {
          method: "POST", credentials: "omit", headers: { Authorization: "Bearer " + cfg.token } });
      } catch (err) { /* the bound stops the rig all the same */ }
    }
    postMessage({ ok: false, status: 0, left: m.leave, body: {} });
  }
  if (m.resume) { paused = false; if (timer === null) timer = setTimeout(beat, 0); }
};
timer = setTimeout(beat, 0);
