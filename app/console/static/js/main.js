// Bootstrap: the session (sign-in, reload, sign-out), navigation, language, the connection
// indicator, the quick-stop button and the periodic refresh of the visible screen.
import { $, $$, api, applyLabels, flash, onConnection, refusal, said, setOnline, state, t } from "./core.js";
import { updateControls } from "./controls.js";
import { fillFromPlan, initPlan, refreshRecipes, showResult } from "./plan.js";
import { attach, attachLatest, currentJobId, currentJobSettled, initJob, refreshPlans } from "./job.js";
import { initDrives, refreshDrives } from "./drives.js";
import { initAlarms, initPlans, refreshAlarms, refreshPlansList } from "./history.js";
import { refreshMachine } from "./machine.js";
import { initProduction, refreshProduction } from "./production.js";
import { initPlacement } from "./placement.js";

const SCREENS = ["plan", "plans", "job", "drives", "alarms", "production", "machine"];
let screen = "plan";

function show(name) {
  screen = name;
  for (const s of SCREENS) $(`#${s}`).hidden = s !== name;
  for (const b of $$("nav button[data-screen]")) b.setAttribute("aria-current", b.dataset.screen === name ? "page" : "false");
  refreshScreen();
}

async function refreshScreen() {
  if (!state.role) return;
  try {
    if (screen === "drives") await refreshDrives();
    else if (screen === "alarms") await refreshAlarms();
    else if (screen === "machine") await refreshMachine();
    else if (screen === "production") await refreshProduction();
    else if (screen === "plans") await refreshPlansList(openPlan);
  } catch (e) { /* the connection indicator shows it */ }
}

async function openPlan(id) {
  const plan = await api("GET", `/plans/${id}`);
  fillFromPlan(plan);
  showResult(plan);
  show("plan");
}

function signedIn(session) {
  state.role = session.role; state.csrf = session.csrf_token;
  document.body.dataset.role = session.role;
  $("#signin").close?.();
  $("#signin").hidden = true;
  $("#who").textContent = t(`role.${session.role}`);
  updateControls(); // also shows the operator's controls
  refreshPlans().catch(() => {});
  refreshRecipes().catch(() => {});
  attachLatest().catch(() => {});
  refreshScreen();
}

function signedOut() {
  state.role = null; state.csrf = null;
  delete document.body.dataset.role;
  $("#signin").hidden = false;
  $("#token").value = "";
  $("#token").focus();
}

async function signIn(e) {
  e.preventDefault();
  $("#signin-error").textContent = "";
  try {
    signedIn(await api("POST", "/session", { token: $("#token").value }));
    $("#token").value = "";
  } catch (err) {
    $("#signin-error").textContent = err.status === 401 || err.status === 422 ? t("signin.wrong") : err.message;
  }
}

// The service's health every POLL_MS, each request given HEALTH_TIMEOUT_MS: a frozen, unreachable
// or restarting service shows as "no connection" within POLL_MS + HEALTH_TIMEOUT_MS (< 2 s),
// every command is disabled meanwhile, and the page recovers by itself when it answers again.
const POLL_MS = 500, HEALTH_TIMEOUT_MS = 1200;

async function poll() {
  try { await pollOnce(); } finally { setTimeout(poll, POLL_MS); }
}

async function pollOnce() {
  let health = null;
  try {
    const r = await fetch("/healthz", { cache: "no-store", signal: AbortSignal.timeout(HEALTH_TIMEOUT_MS) });
    health = await r.json();
    setOnline(r.ok);
  } catch { setOnline(false); return; }
  showAlarmCount(health?.alarms_unacknowledged ?? 0);
  showStorage(health?.storage);
  // a job started elsewhere (another panel, the API) comes on screen by itself
  const active = health?.active_job?.id;
  if (state.role && active && (active !== currentJobId() || currentJobSettled()))
    attach(active).catch(() => {}); // also a settled job resumed elsewhere
}

// a data directory that cannot be written: one line under the header until it can again
function showStorage(storage) {
  const el = $("#storage");
  const trouble = storage && storage.writable === false;
  el.hidden = !trouble;
  if (trouble) el.textContent = said(storage);
}

// the count of unacknowledged alarms, always in the header; a tap opens the alarms
let alarmCount = 0;
function showAlarmCount(n) {
  const el = $("#alarm-count");
  if (n !== alarmCount && screen === "alarms") refreshScreen();
  alarmCount = n;
  el.dataset.count = String(n);
  el.textContent = n ? t("alarms.unack_count", { n }) : t("alarms.none_unack");
  el.classList.toggle("abnormal", n > 0);
  el.hidden = !state.role;
}

function showConnection(on) {
  const el = $("#conn");
  el.textContent = on ? t("conn.online") : t("conn.offline");
  el.className = on ? "conn" : "conn abnormal";
  document.body.classList.toggle("offline", !on);
  updateControls();
  if (on && state.role) { attachLatest().catch(() => {}); refreshScreen(); }
}

function setLang(lang) {
  state.lang = lang;
  // the Chinese glyphs are fetched as soon as 中文 is chosen (the page's own @font-face, once)
  if (lang === "zh") document.fonts.load('16px "MoldcleanSC"', "模具").catch(() => {});
  localStorage.setItem("moldclean.lang", lang);
  applyLabels();
  showConnection(state.online);
  if (state.role) $("#who").textContent = t(`role.${state.role}`);
  document.dispatchEvent(new Event("language-changed"));
  showAlarmCount(alarmCount);
}

// the screen stays where it is; the message says what was stopped
async function quickStop() {
  try {
    const out = await api("POST", "/quick-stop");
    flash(out.stopped_job ? t("qs.done_job", { id: out.stopped_job }) : t("qs.done_idle"), "alarm");
  } catch (e) { flash(`${t("qs.failed")} ${refusal(e)}`, "alarm"); }
  document.dispatchEvent(new Event("drives-changed"));
}

function init() {
  for (const b of $$("nav button[data-screen]")) b.addEventListener("click", () => show(b.dataset.screen));
  $("#flash-close").addEventListener("click", () => flash(""));
  $("#signin-form").addEventListener("submit", signIn);
  $("#signout").addEventListener("click", async () => {
    try { await api("DELETE", "/session"); } catch {}
    signedOut();
  });
  $("#lang").value = state.lang;
  $("#lang").addEventListener("change", (e) => setLang(e.target.value));
  $("#quickstop").addEventListener("click", quickStop);
  $("#plan-startjob").addEventListener("click", () => { refreshPlans(state.currentPlan?.id); show("job"); });
  document.addEventListener("signed-out", signedOut);
  onConnection(showConnection);
  initPlan((plan) => refreshPlans(plan.id).catch(() => {}));
  initJob();
  initDrives();
  initPlans(openPlan);
  initAlarms();
  initProduction();
  initPlacement();
  $("#alarm-count").addEventListener("click", () => show("alarms"));
  document.addEventListener("alarms-changed", () => pollOnce().catch(() => {}));
  setLang(state.lang);
  show("plan");
  poll();
  setInterval(() => { if (screen === "drives" || screen === "job") refreshDrives().catch(() => {}); }, 1000);
  api("GET", "/session").then(signedIn, signedOut);
}

init();
