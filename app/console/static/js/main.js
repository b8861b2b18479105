// Bootstrap: the session (sign-in, reload, sign-out), navigation, language, the connection
// indicator, the quick-stop button and the periodic refresh of the visible screen.
import { $, $$, api, applyLabels, flash, isOperator, onConnection, setOnline, state, t } from "./core.js";
import { initPlan, showResult, fill } from "./plan.js";
import { attach, attachLatest, currentJobId, currentJobSettled, initJob, refreshPlans } from "./job.js";
import { initDrives, refreshDrives } from "./drives.js";
import { initPlans, refreshAlarms, refreshPlansList } from "./history.js";
import { refreshMachine } from "./machine.js";

const SCREENS = ["plan", "plans", "job", "drives", "alarms", "machine"];
let screen = "plan";

function show(name) {
  screen = name;
  for (const s of SCREENS) $(`#${s}`).hidden = s !== name;
  for (const b of $$("nav button")) b.setAttribute("aria-current", b.dataset.screen === name ? "page" : "false");
  refreshScreen();
}

async function refreshScreen() {
  if (!state.role) return;
  try {
    if (screen === "drives") await refreshDrives();
    else if (screen === "alarms") await refreshAlarms();
    else if (screen === "machine") await refreshMachine();
    else if (screen === "plans") await refreshPlansList(openPlan);
  } catch (e) { /* the connection indicator shows it */ }
}

async function openPlan(id) {
  const plan = await api("GET", `/plans/${id}`);
  fill(plan.request);
  showResult(plan);
  show("plan");
}

function signedIn(session) {
  state.role = session.role; state.csrf = session.csrf_token;
  document.body.dataset.role = session.role;
  $("#signin").close?.();
  $("#signin").hidden = true;
  $("#who").textContent = t(`role.${session.role}`);
  for (const el of $$(".op-only")) el.hidden = !isOperator();
  refreshPlans().catch(() => {});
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

async function poll() {
  let health = null;
  try {
    const r = await fetch("/healthz", { cache: "no-store" });
    setOnline(r.ok);
    health = await r.json();
  } catch { setOnline(false); return; }
  // a job started elsewhere (another panel, the API) comes on screen by itself
  const active = health?.active_job?.id;
  if (state.role && active && (active !== currentJobId() || currentJobSettled()))
    attach(active).catch(() => {}); // also a settled job resumed elsewhere
}

function showConnection(on) {
  const el = $("#conn");
  el.textContent = on ? t("conn.online") : t("conn.offline");
  el.className = on ? "conn" : "conn abnormal";
  document.body.classList.toggle("offline", !on);
  if (on && state.role) { attachLatest().catch(() => {}); refreshScreen(); }
}

function setLang(lang) {
  state.lang = lang;
  localStorage.setItem("moldclean.lang", lang);
  applyLabels();
  showConnection(state.online);
  if (state.role) $("#who").textContent = t(`role.${state.role}`);
}

async function quickStop() {
  try {
    const out = await api("POST", "/quick-stop");
    flash(t("qs.done", { detail: out.detail }), "alarm");
  } catch (e) { flash(e.message, "alarm"); }
}

function init() {
  for (const b of $$("nav button")) b.addEventListener("click", () => show(b.dataset.screen));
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
  setLang(state.lang);
  show("plan");
  setInterval(poll, 2000);
  setInterval(() => { if (screen === "drives" || screen === "job") refreshDrives().catch(() => {}); }, 1000);
  api("GET", "/session").then(signedIn, signedOut);
}

init();
