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
    ["μ under the pad", fmt(s.pad_mu, 2)],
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

// Teleop: the same requests as the viser panel, through /api/teleop. A request that a viser tab's
// ownership (or the recorder, or the task graph) refuses shows its one-line reason.
const teleopInputs = {  // what each endpoint takes from this page's fields
  mode: () => ({ seed: Number($("seed").value), friction: $("friction").value }),
  record: () => ({ seed: Number($("seed").value), friction: $("friction").value }),
  save: () => ({ dataset: $("teleop-dataset").value }),
  nudge: () => ({ step: Number($("teleop-step").value) }),
};
const teleopKeys = new Map();  // KeyboardEvent.key upper-cased -> shortcut row of /api/teleop/controls

async function teleop(endpoint, body = {}, method = "POST") {
  const box = $("teleop-error");
  try {
    const t = await api(method, `/api/teleop/${endpoint}`, { ...(teleopInputs[endpoint]?.() ?? {}), ...body });
    box.hidden = true;
    if (t && "active" in t) renderTeleop(t);
  } catch (err) {
    box.hidden = false;
    box.textContent = `refused: ${err.message}`;
  }
}

function renderTeleop(t) {
  const box = $("teleop-status");
  box.dataset.recording = t ? t.recording : "";
  box.dataset.sim = t ? t.sim_state : "";
  if (!t) return;
  box.dataset.frames = t.frames;
  const who = t.owner === null ? "nobody" : `viser client ${t.owner}`;
  const lines = [`teleop ${t.active ? "on" : "off"} · driven by ${who}`];
  if (t.active) {
    lines.push(`sim ${t.sim_state}${t.sim_state === "running" ? ` at ${t.rate}x` : ""} · t = ${t.sim_time.toFixed(1)} s`);
    lines.push(`gripper ${t.gripper > 0.5 ? "closed" : "open"} · target z ${t.target[2].toFixed(3)} m`);
  }
  if (t.recording === "recording") {
    const legal = t.suggestion_legal ? " (Take suggestion applies it)" : "";
    lines.push(`● recording · ${t.frames} frames · label ${phase(t.label)} · oracle ${phase(t.oracle)}${legal}`);
  } else if (t.recording === "stopped") {
    lines.push(`episode ready: ${t.frames} frames · ${t.phase_sequence.map(phase).join(" ")} · save, discard or re-record`);
  }
  box.textContent = lines.join("\n");
  const rate = $("teleop-rate");
  if (document.activeElement !== rate && [...rate.options].some((o) => Number(o.value) === t.rate)) rate.value = String(t.rate);
}

async function initTeleop() {
  const c = await api("GET", "/api/teleop/controls");
  $("teleop-rate").replaceChildren(...c.rates.map((r) => new Option(`${r}x`, String(r))));
  $("teleop-rate").value = String(c.rates[c.rates.length - 1]);
  $("teleop-step").replaceChildren(...c.steps.map((s) => new Option(`${s * 1000} mm`, String(s))));
  $("teleop-step").value = String(c.default_step);
  $("teleop-keys").replaceChildren(...c.shortcuts.map((s) => {
    teleopKeys.set(s.key, s);
    const li = document.createElement("li");
    const key = document.createElement("b");
    key.textContent = s.key;
    li.append(key, s.label);
    return li;
  }));
  for (const b of document.querySelectorAll("[data-teleop]")) {
    b.onclick = () => teleop(b.dataset.teleop, JSON.parse(b.dataset.body || "{}"));
  }
  $("teleop-form").onsubmit = (e) => e.preventDefault();
  $("teleop-rate").onchange = () => teleop("rate", { rate: Number($("teleop-rate").value) }, "PUT");
  // the viser iframe has its own hotkeys (the same table); these are for the page around it
  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey || e.target.closest("input, select, textarea, [contenteditable]")) return;
    const s = teleopKeys.get(e.key.toUpperCase());
    if (!s || (e.repeat && s.endpoint !== "nudge")) return;  // a held move key repeats, nothing else does
    e.preventDefault();
    teleop(s.endpoint, s.body);
  });
}

async function poll() {
  try {
    const [st, t, tel] = await Promise.all([
      api("GET", "/api/session"), api("GET", "/api/telemetry/latest"), api("GET", "/api/teleop"),
    ]);
    renderStatus(st);
    renderTick(t);
    renderTeleop(tel);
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
  await initTeleop();

  setInterval(poll, 500);
  setInterval(refreshRecordings, 5000);
  setInterval(refreshResults, 15000);
  poll();
  refreshRecordings();
  refreshResults();
}

init().catch((err) => showError(err));
