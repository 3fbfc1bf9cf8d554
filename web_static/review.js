// The trial review page: list, player (frames from the .rrd), annotation form, unblinded plots, results.
// Everything it shows comes from /api/review; while blinded the API withholds what would name the variant.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { config: null, reviewer: null, trial: null, idx: 0, timer: null, telemetry: null };

async function api(path, options = {}) {
  const r = await fetch(path, options);
  const body = (r.headers.get("content-type") || "").includes("json") ? await r.json() : null;
  if (!r.ok) {
    const err = new Error((body && body.detail) || `${r.status} ${r.statusText}`);
    err.status = r.status;
    throw err;
  }
  return body;
}

function showError(err) {
  $("error").textContent = err ? String(err.message || err) : "";
  $("error").hidden = !err;
}

function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== null && v !== undefined && v !== "") q.set(k, v);
  const s = q.toString();
  return s ? `?${s}` : "";
}

function el(tag, props = {}, ...children) {
  const node = Object.assign(document.createElement(tag), props);
  node.append(...children);
  return node;
}

const yesNo = (v) => (v === null || v === undefined ? "n/d" : v ? "yes" : "no");

// -- reviewer, filters, list ------------------------------------------------------------------

async function init() {
  state.config = await api("/api/review/config");
  $("mode").textContent = state.config.blinded ? "blinded" : "unblinded";
  $("mode").classList.toggle("open", !state.config.blinded);
  $("note").maxLength = state.config.note_max;
  for (const c of state.config.categories) $("category").append(el("option", { value: c, textContent: c.replaceAll("_", " ") }));
  const runs = await api("/api/review/runs");
  for (const r of runs) $("filter-run").append(el("option", { value: r.id, textContent: `${r.label} (${r.trials})` }));
  if (!state.config.blinded) initResults(runs.filter((r) => r.kind === "eval"));
  const saved = localStorage.getItem("tract.reviewer");
  if (saved) {
    $("reviewer").value = saved;
    await useReviewer(saved);
  }
}

async function useReviewer(name) {
  if (!new RegExp(state.config.reviewer_pattern).test(name)) {
    throw new Error(`reviewer id must match ${state.config.reviewer_pattern}`);
  }
  state.reviewer = name;
  localStorage.setItem("tract.reviewer", name);
  await loadList();
  const m = location.hash.match(/trial=([0-9a-f]+)/);
  if (m) await openTrial(m[1]);
}

async function loadList() {
  const trials = await api(`/api/review/trials${query({
    reviewer: state.reviewer,
    run: $("filter-run").value,
    friction: $("filter-friction").value,
    reviewed: $("filter-reviewed").value,
    all: $("filter-all").checked ? "true" : "",
  })}`);
  const conditions = $("filter-friction");
  for (const f of new Set(trials.map((t) => t.friction))) {
    if (![...conditions.options].some((o) => o.value === f)) conditions.append(el("option", { value: f, textContent: f }));
  }
  $("trials").replaceChildren(...trials.map((t) => {
    const b = el("button", { type: "button", textContent: `${t.label} · ${t.run_label} · ${t.friction}` });
    b.dataset.id = t.id;
    if (t.reviewed) b.append(el("span", { className: "done", textContent: " ✓" }));
    if (t.unreadable) b.append(el("span", { className: "unreadable", textContent: " (unreadable)", title: t.unreadable }));
    b.addEventListener("click", () => openTrial(t.id).catch(showError));
    const li = el("li", {}, b);
    li.classList.toggle("current", state.trial && state.trial.id === t.id);
    return li;
  }));
}

// -- player -----------------------------------------------------------------------------------

async function openTrial(id) {
  stop();
  const t = await api(`/api/review/trials/${id}${query({ reviewer: state.reviewer })}`);
  const sameTrial = state.trial && state.trial.id === t.id;
  state.trial = t;
  history.replaceState(null, "", `#trial=${t.id}`);
  $("player").hidden = $("annotate").hidden = false;
  $("trial-title").textContent = `Trial ${t.label} · ${t.run_label} · ${t.friction} · ${t.duration_s.toFixed(1)} s`;
  $("views").replaceChildren(...t.views.map((v) => el("figure", {},
    el("img", { id: `view-${v.name}`, alt: v.name, width: 256 }), el("figcaption", { textContent: v.name }))));
  $("scrub").max = t.ticks.length - 1;
  if (!sameTrial) state.idx = 0;
  fillForm(t.annotation);
  $("automated-success").textContent = t.automated_success === null
    ? "No automated verdict for this trial: judge it."
    : `Automated judge: ${t.automated_success ? "success" : "failure"}. Confirm or override.`;
  await Promise.all([loadHistory(), loadUnblinded(), loadList()]);
  seek(state.idx);
}

function latestAtOrBefore(ticks, tick) {
  let lo = 0, hi = ticks.length - 1, best = ticks[0];
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (ticks[mid] <= tick) { best = ticks[mid]; lo = mid + 1; } else hi = mid - 1;
  }
  return best;
}

function seek(idx) {
  const t = state.trial;
  state.idx = Math.max(0, Math.min(idx, t.ticks.length - 1));
  const tick = t.ticks[state.idx];
  $("scrub").value = state.idx;
  $("clock").textContent = `tick ${tick} · ${t.times[state.idx].toFixed(2)} s`;
  for (const v of t.views) {
    const src = `/api/review/trials/${t.id}/frames/${v.name}?tick=${latestAtOrBefore(v.ticks, tick)}`;
    const img = $(`view-${v.name}`);
    if (img.getAttribute("src") !== src) img.src = src;
  }
  drawPlots();
}

function stop() {
  clearInterval(state.timer);
  state.timer = null;
  $("play").textContent = "▶";
}

function togglePlay() {
  if (state.timer) return stop();
  const dt = state.trial.times.length > 1 ? (state.trial.times[1] - state.trial.times[0]) * 1000 : 33;
  $("play").textContent = "❚❚";
  state.timer = setInterval(() => {
    if (state.idx >= state.trial.ticks.length - 1) return stop();
    seek(state.idx + 1);
  }, dt);
}

// -- annotation -------------------------------------------------------------------------------

// null until the reviewer chose one: no verdict is preselected
function radio(name) {
  const checked = document.querySelector(`#annotation input[name=${name}]:checked`);
  return checked ? checked.value : null;
}

const VERDICT_QUESTIONS = { ambiguity: "phase ambiguity", stall: "stall", success: "full-sequence success" };

// Submit stays disabled, and says what is missing, until every verdict field is chosen.
function formComplete() {
  const missing = Object.keys(VERDICT_QUESTIONS).filter((n) => radio(n) === null).map((n) => VERDICT_QUESTIONS[n]);
  $("submit").disabled = missing.length > 0;
  $("form-missing").textContent = missing.length ? `choose: ${missing.join(", ")}` : "";
  return missing;
}

function setRadio(name, value) {
  document.querySelector(`#annotation input[name=${name}][value=${value}]`).checked = true;
}

function fillForm(a) {
  const f = $("annotation");
  f.reset();
  if (a) {
    setRadio("success", a.success ? "yes" : "no");
    setRadio("ambiguity", a.ambiguity === null ? "nd" : a.ambiguity ? "yes" : "no");
    setRadio("stall", a.stall ? "yes" : "no");
    $("category").value = a.category || state.config.categories[0];
    $("start_s").value = a.start_s ?? "";
    $("end_s").value = a.end_s ?? "";
    $("note").value = a.note;
  }
  $("submit").textContent = a ? `Submit version ${a.version + 1}` : "Submit";
  $("form-status").textContent = a ? `your version ${a.version} is kept` : "";
  episodeShown();
  formComplete();
}

function episodeShown() {
  $("episode").hidden = radio("ambiguity") !== "yes";
}

function formBody() {
  const missing = formComplete();
  if (missing.length) throw new Error(`choose a verdict for: ${missing.join(", ")}`);
  const amb = radio("ambiguity");
  const episode = amb === "yes"
    ? { category: $("category").value, start_s: parseFloat($("start_s").value), end_s: parseFloat($("end_s").value) }
    : { category: null, start_s: null, end_s: null };
  if (amb === "yes" && (isNaN(episode.start_s) || isNaN(episode.end_s))) {
    throw new Error("an observed ambiguity needs its time range (use the 'now' buttons)");
  }
  return {
    reviewer: state.reviewer,
    base_version: state.trial.annotation ? state.trial.annotation.version : null,
    ambiguity: amb === "nd" ? null : amb === "yes",
    ...episode,
    stall: radio("stall") === "yes",
    success: radio("success") === "yes",
    note: $("note").value,
  };
}

async function submitAnnotation(ev) {
  ev.preventDefault();
  const id = state.trial.id;
  try {
    const saved = await api(`/api/review/trials/${id}/annotations`, {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify(formBody()),
    });
    showError(null);
    await openTrial(id);
    $("form-status").textContent = `saved as version ${saved.version}`;
  } catch (err) {
    if (err.status === 409) await openTrial(id);  // someone (another tab) saved first: show theirs
    showError(err);
  }
}

async function loadHistory() {
  const t = state.trial;
  const anns = await api(`/api/review/trials/${t.id}/annotations${query({ reviewer: state.reviewer })}`);
  $("history").replaceChildren(...anns.map((a) => el("li", {
    textContent: `${a.reviewer} v${a.version} · ${new Date(a.created_at * 1000).toLocaleString()} · ambiguity `
      + `${yesNo(a.ambiguity)}${a.category ? ` (${a.category}, ${a.start_s}–${a.end_s} s)` : ""} · stall `
      + `${yesNo(a.stall)} · success ${yesNo(a.success)}${a.blind ? " · blind" : ""}${a.note ? ` · “${a.note}”` : ""}`,
  })));
}

// -- unblinded: facts and plots in sync with the player ---------------------------------------

async function loadUnblinded() {
  const facts = state.trial.unblinded;
  $("unblinded").hidden = !facts;
  state.telemetry = null;
  if (!facts) return;
  const shown = ["variant", "seed", "trial_id", "end_reason", "failure_reason", "ambiguity", "stall", "success",
    "wipe_completion", "stall_detail", "recording"];
  $("facts").replaceChildren(el("dl", {}, ...shown.filter((k) => k in facts && facts[k] !== null)
    .flatMap((k) => [el("dt", { textContent: k.replaceAll("_", " ") }), el("dd", { textContent: String(facts[k]) })])));
  for (const h of facts.rule_hits || []) {
    $("facts").append(el("p", { className: "hit", textContent: `${h.rule} ${h.start_s.toFixed(2)}–${h.end_s.toFixed(2)} s: ${h.detail}` }));
  }
  state.telemetry = await api(`/api/review/trials/${state.trial.id}/telemetry${query({ reviewer: state.reviewer })}`);
}

function plotFrame(canvas, yMin, yMax) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = 4;
  ctx.clearRect(0, 0, w, h);
  const ticks = state.trial.ticks;
  const x0 = ticks[0], x1 = Math.max(ticks[ticks.length - 1], x0 + 1);
  const x = (t) => pad + ((t - x0) / (x1 - x0)) * (w - 2 * pad);
  const y = (v) => h - pad - ((v - yMin) / (yMax - yMin || 1)) * (h - 2 * pad);
  return { ctx, w, h, x, y };
}

function line(p, series, color, width = 1.5) {
  if (!series) return;
  p.ctx.strokeStyle = color;
  p.ctx.lineWidth = width;
  p.ctx.beginPath();
  let open = false;
  series.tick.forEach((t, i) => {
    const v = series.value[i];
    if (v === null) { open = false; return; }
    if (open) p.ctx.lineTo(p.x(t), p.y(v)); else p.ctx.moveTo(p.x(t), p.y(v));
    open = true;
  });
  p.ctx.stroke();
}

function cursor(p) {
  const x = p.x(state.trial.ticks[state.idx]);
  p.ctx.strokeStyle = "#c00";
  p.ctx.lineWidth = 1;
  p.ctx.beginPath();
  p.ctx.moveTo(x, 0);
  p.ctx.lineTo(x, p.h);
  p.ctx.stroke();
}

function note(p, text) {
  p.ctx.fillStyle = "#666";
  p.ctx.fillText(text, 8, 14);
}

function drawPlots() {
  const tel = state.telemetry;
  if (!tel) return;
  const phase = plotFrame($("plot-phase"), -0.3, 5.3);
  line(phase, tel.oracle_phase, "#aaa", 3);
  line(phase, tel.raw_phase, "#e67820", 1.5);
  line(phase, tel.accepted_phase, "#1e6ee6", 2);
  if (!tel.raw_phase && !tel.accepted_phase) note(phase, "this policy has no phase");
  cursor(phase);

  const values = tel.s ? tel.s.value.filter((v) => v !== null) : [];
  const s = plotFrame($("plot-s"), 0, Math.max(1e-6, ...values));
  line(s, tel.s, "#2a9d55", 1.5);
  if (!tel.s) note(s, "integrator off: no s_t");
  cursor(s);

  const g = $("plot-gamma"), ctx = g.getContext("2d");
  ctx.clearRect(0, 0, g.width, g.height);
  if (!tel.gamma) return note({ ctx }, "unrouted policy: no γ");
  const tick = state.trial.ticks[state.idx];
  const row = latestAtOrBefore(tel.gamma.tick, tick);
  const gamma = tel.gamma.value[tel.gamma.tick.indexOf(row)];
  const bw = g.width / gamma.length;
  ctx.fillStyle = "#7a4cc2";
  gamma.forEach((v, j) => { if (v !== null) ctx.fillRect(j * bw + 1, g.height * (1 - v), bw - 2, g.height * v); });
  if (tel.k_t) {
    const k = tel.k_t.value[tel.k_t.tick.indexOf(latestAtOrBefore(tel.k_t.tick, tick))];
    ctx.fillStyle = "#c00";
    ctx.fillRect(k * bw - 1, 0, 2, g.height);
  }
}

function seekFromPlot(ev) {
  const ticks = state.trial.ticks, rect = ev.target.getBoundingClientRect();
  const frac = (ev.clientX - rect.left) / rect.width;
  const tick = ticks[0] + frac * (ticks[ticks.length - 1] - ticks[0]);
  seek(ticks.findIndex((t) => t >= tick));
}

async function fullRecording() {
  const r = await api(`/api/review/trials/${state.trial.id}/viewer${query({ reviewer: state.reviewer })}`, { method: "POST" });
  window.open(r.url, "_blank", "noopener");
}

// -- results (unblinded servers only) ---------------------------------------------------------

function initResults(runs) {
  if (!runs.length) return;
  $("results").hidden = false;
  for (const r of runs) $("results-run").append(el("option", { value: r.id, textContent: r.label }));
  $("results-run").addEventListener("change", () => loadResults().catch(showError));
  loadResults().catch(showError);
}

async function loadResults() {
  const res = await api(`/api/review/results${query({ run: $("results-run").value })}`);
  $("results-table").textContent = res.markdown;
  $("results-trials").tBodies[0].replaceChildren(...res.trials.map((t) => el("tr", {},
    ...[t.trial_id, t.friction, yesNo(t.success), yesNo(t.ambiguity), yesNo(t.stall), t.source,
      t.reviewer_ids.join(", ")].map((c) => el("td", { textContent: c })))));
}

// -- wiring -----------------------------------------------------------------------------------

$("who").addEventListener("submit", (ev) => {
  ev.preventDefault();
  useReviewer($("reviewer").value.trim()).then(() => showError(null)).catch(showError);
});
for (const id of ["filter-run", "filter-friction", "filter-reviewed", "filter-all"]) {
  $(id).addEventListener("change", () => loadList().catch(showError));
}
$("scrub").addEventListener("input", () => seek(parseInt($("scrub").value, 10)));
$("prev").addEventListener("click", () => { stop(); seek(state.idx - 1); });
$("next").addEventListener("click", () => { stop(); seek(state.idx + 1); });
$("play").addEventListener("click", togglePlay);
$("annotation").addEventListener("submit", submitAnnotation);
$("annotation").addEventListener("change", () => { episodeShown(); formComplete(); });
for (const b of document.querySelectorAll("[data-now]")) {
  b.addEventListener("click", () => { $(b.dataset.now).value = state.trial.times[state.idx].toFixed(2); });
}
$("full-recording").addEventListener("click", () => fullRecording().catch(showError));
for (const id of ["plot-phase", "plot-s"]) $(id).addEventListener("click", seekFromPlot);
document.addEventListener("keydown", (ev) => {
  if (!state.trial || ev.target.closest("input, textarea, select")) return;
  if (ev.key === "ArrowLeft") { stop(); seek(state.idx - 1); ev.preventDefault(); }
  if (ev.key === "ArrowRight") { stop(); seek(state.idx + 1); ev.preventDefault(); }
  if (ev.key === " ") { togglePlay(); ev.preventDefault(); }
});
init().catch(showError);
