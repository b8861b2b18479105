// Job screen: start from a plan (and a layer), live progress over the event stream, the brush
// as a dot on the layer's contour with the completed part drawn, the side view with the Z depth
// and the finished layers; hold, resume, abort (confirmed), and the steps an interrupted job
// needs. The live channel is an EventSource (the session cookie authenticates it); the browser
// resumes it with Last-Event-ID after a drop, and a snapshot re-syncs after a service restart.
import { $, ACTIVE, SETTLED, api, dur, flash, h, num, refusal, said, state, stateWord, t } from "./core.js";
import { updateControls } from "./controls.js";
import { sideView, topView } from "./views.js";

export const stats = { events: 0, progress: 0, frames: 0, lastEventAt: 0, reconnects: 0 };
window.__console = { stats, get job() { return job; } };

let job = null;          // last known status of the job on screen
let plan = null;         // its plan record
let pathData = null;     // {rows: [[cycle, layer, x, y, z]…]}
let top = null;          // topView handle of the layer on screen
let topLayer = null;
let es = null;
let dirty = false;
let lastProgress = null;  // {cycle, rate, at}: the dot moves between events at display rate
let chosen = null;        // the plan the operator chose for the next job (Plan screen, selector)
const STALE_S = 2;        // no event (the stream sends a heartbeat every second) for this long: stale
const EXTRAPOLATE_S = 0.2; // at most two event periods ahead of the last acknowledged cycle

export function initJob() {
  $("#job-start").addEventListener("click", start);
  $("#job-home").addEventListener("click", () => command("POST", "/drives/home", {}));
  $("#job-reset").addEventListener("click", () => command("POST", "/drives/reset"));
  $("#job-hold").addEventListener("click", () => command("POST", `/jobs/${job.id}/hold`));
  $("#job-resume").addEventListener("click", () => command("POST", `/jobs/${job.id}/resume`));
  $("#job-abort").addEventListener("click", () => $("#abort-dialog").showModal());
  // the feed override in 10 % steps, 0 (a hold) to 150 %, and back to 100 %
  const override = (p) => command("POST", `/jobs/${job.id}/override`,
    { percent: Math.min(150, Math.max(0, p)) });
  $("#job-ovr-minus").addEventListener("click", () => override(overridePercent() - 10));
  $("#job-ovr-plus").addEventListener("click", () => override(overridePercent() + 10));
  $("#job-ovr-reset").addEventListener("click", () => override(100));
  $("#abort-yes").addEventListener("click", () => {
    $("#abort-dialog").close();
    command("POST", `/jobs/${job.id}/abort`);
  });
  $("#abort-no").addEventListener("click", () => $("#abort-dialog").close());
  $("#job-plan").addEventListener("change", (e) => { chosen = e.target.value || null; updateControls(); });
  document.addEventListener("positions", (e) => {
    // while a job streams, its progress events (10 Hz) carry the positions; the drives' 1-Hz
    // answer fills in otherwise
    if (e.detail.source === "drives" && job?.state === "running" && lastProgress
        && performance.now() - lastProgress.at < 1000) return;
    showPositions(e.detail.position);
  });
  document.addEventListener("language-changed", () => { if (state.role) refreshPlans().catch(() => {}); render(); });
  setInterval(tickClock, 250);
}

const AXES = [["x", "mm", 1], ["y", "mm", 1], ["z", "mm", 1], ["c", "°", 1]];
function showPositions(pos) {
  AXES.forEach(([a, unit], i) => {
    $(`#pos-${a}`).textContent = pos?.[i] === null || pos?.[i] === undefined ? "—" : num(pos[i], 1, unit);
  });
  stats.positions = (stats.positions || 0) + 1;
}

// the override asked for, rounded to its 10 % step
export function overridePercent() { return Math.round((job?.override?.percent ?? 100) / 10) * 10; }

export function currentJobId() { return job?.id ?? null; }
export function currentJobSettled() { return !!job && SETTLED.has(job.state); }

// The selector offers every plan but preselects none by itself: it holds the plan the operator
// chose (Start a job with this plan, or the selector) or else the plan of the job on screen.
export async function refreshPlans(selected) {
  if (selected) chosen = selected;
  const sel = $("#job-plan");
  const { items } = await api("GET", "/plans?limit=100");
  sel.replaceChildren(h("option", { value: "" }, t("job.choose_plan")), ...items.map((p) => h("option", { value: p.id },
    `${p.id} · ${p.recipe ? `${p.recipe.name} v${p.recipe.version}` : t(`shape.${p.shape}`)} · ` +
    `${t("job.n_layers", { n: p.summary.n_layers })} · ` +
    `${num(p.summary.duration_s, 0, "s")} · ${t(`method.${p.summary.interpolation}`)}`)));
  const want = chosen || job?.plan_id || "";
  sel.value = items.some((p) => p.id === want) ? want : "";
  updateControls();
}

export async function attachLatest() {
  const health = await fetch("/healthz").then((r) => r.json()).catch(() => null);
  let id = health?.active_job?.id;
  if (!id) {
    const { items } = await api("GET", "/jobs?limit=1");
    id = items[0]?.id;
  }
  if (id) await attach(id);
  else render();
}

async function command(method, path, body) {
  try {
    const out = await api(method, path, body);
    if (out && out.id && out.plan_id) await attach(out.id, out);
    flash("");
    return out;
  } catch (e) {
    flash(refusal(e), "alarm");
  } finally {
    refreshDrives();
  }
}

async function start() {
  const plan_id = $("#job-plan").value;
  if (!plan_id) { flash(t("job.noplan"), "warn"); return; }
  // layers are counted from 1 on every screen; the API counts from 0
  const layer = $("#job-layer-start").value.trim();
  const body = { plan_id };
  if (layer !== "") {
    const n = Number(layer);
    if (!Number.isInteger(n) || n < 1) { flash(t("job.bad_layer"), "warn"); return; }
    body.start_layer = n - 1;
  }
  const out = await command("POST", "/jobs", body);
  if (out) chosen = null; // the next job's plan is chosen again
}

export async function attach(id, status) {
  const other = job?.id !== id;
  job = status || await api("GET", `/jobs/${id}`);
  state.job = job;
  if (other && !chosen) { const sel = $("#job-plan"); if ([...sel.options].some((o) => o.value === job.plan_id)) sel.value = job.plan_id; }
  if (!plan || plan.id !== job.plan_id) {
    plan = await api("GET", `/plans/${job.plan_id}`);
    pathData = await api("GET", `/plans/${job.plan_id}/path`);
    topLayer = null;
  }
  listen();
  render();
}

function listen() {
  if (es && es.jobId === job.id && es.readyState !== EventSource.CLOSED) return;
  if (es) es.close();
  if (SETTLED.has(job.state)) { es = null; return; }
  // from the status just read: only what came after it (a new EventSource sends no
  // Last-Event-ID; the browser's own reconnects do)
  const from = job.last_event_id ?? 0;
  es = new EventSource(`/api/v1/jobs/${encodeURIComponent(job.id)}/events?last_event_id=${from}`);
  es.jobId = job.id;
  const on = (type, fn) => es.addEventListener(type, (m) => {
    stats.events++; stats.lastEventAt = Date.now(); state.lastContact = Date.now();
    fn(JSON.parse(m.data));
    dirty = true;
    requestAnimationFrame(paint);
  });
  on("snapshot", (d) => { job = d; state.job = job; });
  on("heartbeat", () => {});
  on("progress", (d) => {
    stats.progress++;
    lastProgress = { cycle: d.cycle, rate: d.rate ?? 0, at: performance.now() };
    Object.assign(job, { state: d.state, cycle: d.cycle, percent: d.percent, eta_s: d.eta_s,
      layer: d.layer, timing: d.timing });
    if (d.override_percent !== undefined)
      job.override = { ...(job.override || {}), percent: d.override_percent, effective_percent: d.effective_percent };
    if (d.position) showPositions(d.position);
  });
  on("state", (d) => {
    const change = { state: d.state, reason: d.reason, reason_code: d.reason_code,
      reason_args: d.reason_args };
    Object.assign(job, change);
    (job.history ||= []).push({ at: d.at, ...change });
    if (SETTLED.has(d.state)) { es.close(); refreshStatus(); }
  });
  on("override", (d) => { job.override = { ...(job.override || {}), percent: d.percent, effective_percent: d.effective_percent }; });
  on("layer_done", (d) => { job.last_completed_layer = Math.max(job.last_completed_layer ?? -1, d.layer); });
  on("fault", (d) => { job.fault = d; flash(`${t("job.fault")} ${said(d, "message")}`, "alarm"); });
  on("gap", () => refreshStatus());
  es.addEventListener("open", () => { stats.reconnects++; stats.lastEventAt = Date.now(); });
  es.addEventListener("error", () => {
    // CONNECTING: the browser retries by itself with Last-Event-ID. CLOSED: it gave up (an
    // HTTP error, e.g. during a restart): re-sync from a fresh status and open a new stream.
    if (es.readyState === EventSource.CLOSED) setTimeout(() => refreshStatus(), 1000);
  });
}

async function refreshStatus() {
  if (!job) return;
  try { job = await api("GET", `/jobs/${job.id}`); state.job = job; } catch { setTimeout(refreshStatus, 1000); return; }
  listen();
  render();
}

function paint() {
  if (!dirty) return;
  dirty = false;
  render();
}

// Between two progress events (10 Hz) the dot advances with the stream's rate (1 running,
// → 0 while holding) for at most EXTRAPOLATE_S, every animation frame.
function animate() {
  requestAnimationFrame(animate);
  if (!job || job.state !== "running" || !lastProgress || !pathData || !top || topLayer === null) return;
  const ahead = Math.min((performance.now() - lastProgress.at) / 1000, EXTRAPOLATE_S);
  const cycle = lastProgress.cycle + Math.floor((ahead * lastProgress.rate) / pathData.cycle_s);
  const row = rowAt(Math.max(cycle, 0));
  if (!row || row[1] !== topLayer) return;
  top.update(layerPoints(topLayer, cycle), [row[2], row[3]]);
  stats.frames++;
}
requestAnimationFrame(animate);

function rowAt(cycle) {
  const rows = pathData?.rows;
  if (!rows?.length) return null;
  let lo = 0, hi = rows.length - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (rows[mid][0] <= cycle) lo = mid; else hi = mid - 1; }
  return rows[lo];
}

function layerPoints(layer, upTo = Infinity) {
  return pathData.rows.filter((r) => r[1] === layer && r[0] <= upTo).map((r) => [r[2], r[3]]);
}

function render() {
  state.job = job;
  updateControls();
  const has = !!job;
  $("#job-none").hidden = has;
  $("#job-live").hidden = !has;
  const st = job?.state;
  if (!has) return;
  const stateEl = $("#job-state");
  stateEl.textContent = stateWord(st);
  stateEl.dataset.state = st;
  $("#job-id").textContent = job.id;
  const nL = job.n_layers || plan?.summary?.n_layers || 0;
  const row = pathData ? rowAt(Math.max(job.cycle ?? 0, 0)) : null;
  const layer = job.layer ?? (row ? row[1] : -1);
  $("#job-layer").textContent = t("job.layer", { n: layer >= 0 ? layer + 1 : "—", total: nL });
  $("#job-percent").textContent = num(job.percent, 1, "%");
  $("#job-bar").value = job.percent || 0;
  $("#job-eta").textContent = ACTIVE.has(st) ? dur(job.eta_s) : "—";
  $("#job-reason").textContent = said(job);
  $("#job-plan-id").textContent = job.plan_id || "—";
  const ovr = job.override;
  $("#job-override").textContent = !ovr ? "—" : ovr.effective_percent === null || ovr.effective_percent === undefined
    || Math.abs(ovr.effective_percent - ovr.percent) < 0.05 || !ACTIVE.has(st)
    ? num(ovr.percent, 0, "%") : t("job.override_effective", { p: num(ovr.percent, 0, "%"), e: num(ovr.effective_percent, 0, "%") });
  const steps = $("#job-steps");
  steps.hidden = !(st === "interrupted" || st === "faulted");
  if (!steps.hidden) {
    const need = [];
    if (st === "faulted" || job.fault) need.push(t("job.step_reset"));
    need.push(t("job.step_home"), t("job.step_resume"));
    steps.textContent = t("job.resume_steps", { steps: need.join(" → ") });
  }
  if (!plan || !pathData) return;
  const showLayer = layer >= 0 ? layer : Math.min(Math.max(job.last_completed_layer + 1, 0), nL - 1);
  const lrec = plan.summary.layers[showLayer];
  if (topLayer !== showLayer && lrec) {
    top = topView(plan.request.mold, lrec.depth_mm, layerPoints(showLayer));
    $("#job-top").replaceChildren(top.svg);
    topLayer = showLayer;
  }
  if (top && row) top.update(layer >= 0 ? layerPoints(showLayer, job.cycle) : [], [row[2], row[3]]);
  $("#job-depth").textContent = row ? num(row[4] - plan.request.mold.rim_z_mm, 1, "mm") : "—";
  $("#job-side").replaceChildren(sideView(plan.request.mold, plan.summary.layers,
    job.last_completed_layer ?? -1, row ? row[4] : null));
}

function tickClock() {
  if (!job) return;
  const runs = job.runs || [];
  const started = runs.length ? runs[0].started_at : job.created_at;
  const end = SETTLED.has(job.state) ? (job.updated_at || Date.now() / 1000) : Date.now() / 1000;
  $("#job-elapsed").textContent = started ? dur(end - started) : "—";
  // an open stream carries an event at least every second; longer silence: the data are stale
  const stale = $("#job-stale");
  const age = (Date.now() - stats.lastEventAt) / 1000;
  const isStale = !!(es && ACTIVE.has(job.state) && stats.lastEventAt && age > STALE_S);
  stale.hidden = !isStale;
  stale.textContent = t("conn.stale", { age: Math.round(age) });
  if (isStale !== !!state.stale) { state.stale = isStale; updateControls(); }
}

async function refreshDrives() {
  document.dispatchEvent(new Event("drives-changed"));
}
