// tract dashboard page: drives the JSON API (/docs) and embeds the viser view. No telemetry maths here.
"use strict";

const $ = (id) => document.getElementById(id);

async function api(method, path, body) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const res = await fetch(path, init);
  const data = res.headers.get("content-type")?.includes("json") ? await res.json() : null;
  if (!res.ok) throw new Error((data && data.detail) || `${res.status} ${res.statusText}`);
  return data;
}

function showError(err) {
  const box = $("error");
  box.hidden = !err;
  box.textContent = err ? String(err.message || err) : "";
}

async function request(method, path, body) {
  try {
    const st = await api(method, path, body);
    showError(null);
    if (st && st.state) renderStatus(st);
    return st;
  } catch (err) {
    showError(err);
  }
}

function runBody() {
  const body = {
    variant: $("variant").value,
    seed: Number($("seed").value),
    friction: $("friction").value,
    scene: $("scene").value,
  };
  if ($("checkpoint").value) body.checkpoint = $("checkpoint").value;
  return body;
}

function renderStatus(st) {
  const box = $("status");
  box.classList.toggle("failed", st.state === "failed");
  box.dataset.state = st.state;
  box.dataset.tick = st.tick;
  const lines = [
    `${st.state} · ${st.variant} · seed ${st.seed} · ${st.friction} · ${st.scene} scene · ${st.speed}`,
    `tick ${Math.max(st.tick, 0)} · t = ${st.sim_time.toFixed(1)} s · ${st.tick_rate.toFixed(0)} ticks/s`,
  ];
  if (st.recording) lines.push(`recording ${st.recording}`);
  if (st.reason && !st.verdict) lines.push(`reason: ${st.reason}`);
  box.textContent = lines.join("\n");
  renderVerdict(st.verdict);
}

// The evaluation's judgement of the run that ended (tract_core.eval.judge), null while it runs.
function renderVerdict(v) {
  const box = $("verdict");
  box.hidden = !v;
  box.dataset.success = v ? String(v.success) : "";
  if (!v) return;
  const wiped = v.wipe_completion === null ? "–" : `${v.wipe_completion.toFixed(1)} %`;
  const rows = [
    ["verdict", v.success ? "success" : "failure"],
    ["reason", v.summary.split(" · ")[1]],
    ["wiped", wiped],
    ["phases", v.phases.join(" → ") || "–"],
    ["tool", v.tool_seated ? "in its holder" : `not seated (${v.tool_xy_error_mm.toFixed(0)} mm off)`],
  ];
  box.replaceChildren(...rows.map(([k, val]) => {
    const row = document.createElement("div");
    const key = document.createElement("b");
    key.textContent = `${k} `;
    row.append(key, val);
    return row;
  }));
}

const fmt = (v, digits = 3) => (v === null || v === undefined ? "–" : Number(v).toFixed(digits));
const PHASES = ["P0", "P1", "P2", "P3", "P4", "P5"];
const phase = (v) => (v === null || v === undefined ? "–" : PHASES[v] ?? v);

function renderTick(t) {
  const body = $("tick-table").tBodies[0];
  if (!t) { body.replaceChildren(); return; }
  const s = t.scalars;
  const rows = [
    ["raw c̃ / accepted c", `${phase(s.raw_phase)} / ${phase(s.accepted_phase)}`],
    ["oracle phase", phase(s.oracle_phase)],
    ["p_adv", fmt(s.p_adv)],
    ["k_t", fmt(s.k_t, 0)],
    ["s_t · ρ_t · ẽ_t", `${fmt(s.s)} · ${fmt(s.rho)} · ${fmt(s.e_tilde)}`],
    ["wiped", s.dirt_remaining === null ? "–" : `${(100 * (1 - s.dirt_remaining)).toFixed(1)} %`],
    ["contact force", `${fmt(s.contact_force, 1)} N`],
    ["q_t · epoch", `${t.transition_seq} · ${t.epoch}`],
  ];
  while (body.rows.length < rows.length) body.insertRow().append(document.createElement("td"), document.createElement("td"));
  rows.forEach(([k, v], i) => {
    const [key, val] = body.rows[i].cells;
    if (key.textContent !== k) key.textContent = k;
    if (val.textContent !== v) val.textContent = v;
  });
}

// Rows are kept by recording name and only added, moved or removed, so a button under the
// pointer stays the same element while the list refreshes.
const recordingRows = new Map();

async function refreshRecordings() {
  let list;
  try { list = await api("GET", "/api/recordings"); } catch { return; }
  const ul = $("recording-list");
  const shown = list.slice(0, 30);
  const names = new Set(shown.map((r) => r.name));
  for (const [name, li] of recordingRows) {
    if (!names.has(name)) { li.remove(); recordingRows.delete(name); }
  }
  let before = ul.firstChild;
  for (const r of shown) {
    let li = recordingRows.get(r.name);
    if (!li) { li = recordingRow(r); recordingRows.set(r.name, li); }
    li.querySelector(".name").title = `${r.name} · ${(r.size_bytes / 1e6).toFixed(1)} MB`;
    if (li !== before) ul.insertBefore(li, before);
    before = li.nextSibling;
  }
}

function recordingRow(r) {
  const li = document.createElement("li");
  li.dataset.name = r.name;
  const name = document.createElement("span");
  name.className = "name";
  name.textContent = r.name;
  const dl = document.createElement("a");
  dl.href = `/api/recordings/${encodeURIComponent(r.name)}`;
  dl.textContent = "download";
  const open = document.createElement("button");
  open.textContent = "rerun";
  open.onclick = async () => {
    open.disabled = true;
    try {
      const v = await api("POST", `/api/recordings/${encodeURIComponent(r.name)}/viewer`);
      window.open(v.url, "_blank", "noopener");
      showError(null);
    } catch (err) { showError(err); }
    open.disabled = false;
  };
  li.append(name, dl, open);
  return li;
}

async function refreshResults() {
  let r;
  try { r = await api("GET", "/api/results/latest"); } catch { return; }
  $("result").textContent = r ? `${r.name}\n${JSON.stringify(r.content, null, 1)}` : "none yet (run `tract eval`)";
}

async function poll() {
  try {
    const [st, t] = await Promise.all([api("GET", "/api/session"), api("GET", "/api/telemetry/latest")]);
    renderStatus(st);
    renderTick(t);
  } catch (err) {
    $("status").textContent = `server unreachable: ${err.message}`;
  }
}

async function init() {
  const cfg = await api("GET", "/api/config");
  $("viser").src = `${location.protocol}//${location.hostname}:${cfg.viser_port}/`;
  $("variant").replaceChildren(...cfg.variants.map((v) => new Option(v, v)));
  const ckpts = await api("GET", "/api/checkpoints");
  for (const c of ckpts) $("checkpoint").append(new Option(`${c.name} (${c.arch})`, c.name));
  const st = await api("GET", "/api/session");
  $("variant").value = st.variant;
  $("seed").value = st.seed;
  $("friction").value = st.friction;
  $("scene").value = st.scene;
  $("speed").value = st.speed;
  renderStatus(st);

  $("run-form").onsubmit = (e) => { e.preventDefault(); request("POST", "/api/session/start", runBody()); };
  $("pause").onclick = () => request("POST", "/api/session/pause");
  $("resume").onclick = () => request("POST", "/api/session/resume");
  $("step").onclick = () => request("POST", "/api/session/step", { n: 1 });
  $("reset").onclick = () => request("POST", "/api/session/reset", runBody());
  $("speed").onchange = () => request("PUT", "/api/session/speed", { speed: $("speed").value });

  setInterval(poll, 500);
  setInterval(refreshRecordings, 5000);
  setInterval(refreshResults, 15000);
  poll();
  refreshRecordings();
  refreshResults();
}

init().catch((err) => showError(err));
