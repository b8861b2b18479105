// Interlocks: for every command of the console, whether it can run now and, when it cannot,
// why, in words. One table (RULES) read by one function (updateControls), called whenever
// something they depend on changes: the connection, the drives, the job on screen, the plan
// chosen. A disabled command carries its reason as its tooltip and in the line beside it, and
// the Job screen's guide shows the next step (plan → home → start).
//
// QUICK STOP is never interlocked: a stop must always be tried.
import { $, $$, ACTIVE, RESUMABLE, isOperator, state, t } from "./core.js";
import { stepWhy } from "./jog.js";

// the conditions, each a reason key or null
const offline = () => (!state.online ? "why.offline" : state.stale ? "why.stale" : null);
const jobState = () => state.job?.state ?? null;
const running = () => (ACTIVE.has(jobState()) ? "why.job_active" : null);
const drivesKnown = () => (state.drives ? null : "why.drives_unknown");
const drivesFault = () => (state.drives?.faulted ? "why.drives_fault" : null);
const drivesReady = () => (state.drives && !state.drives.ready ? "why.drives_not_ready" : null);
const referenced = () => (state.drives?.unref?.length ? "why.unreferenced" : null);
const plan = () => ($("#job-plan")?.value ? null : "why.no_plan");
const overrideAt = () => Math.round((state.job?.override?.percent ?? 100) / 10) * 10;
const hasResult = () => (state.currentPlan ? null : "why.no_result");

// command element id → the checks, in the order the operator fixes them
const RULES = {
  "plan-submit": [offline],
  "compare-go": [offline, hasResult],
  "plan-startjob": [offline, hasResult],
  "job-start": [offline, plan, running, drivesKnown, drivesFault, drivesReady, referenced],
  "job-home": [offline, running, drivesKnown, drivesFault],
  "drives-home": [offline, running, drivesKnown, drivesFault],
  // each tile's own Home (drives.js)
  ...Object.fromEntries(["x", "y", "z", "c"].map((a) =>
    [`drives-home-${a}`, [offline, running, drivesKnown, drivesFault]])),
  // the jog buttons (jog.js): no job, drives healthy, the axis referenced, a step it takes
  ...Object.fromEntries(["x", "y", "z", "c"].flatMap((a) => ["minus", "plus"].map((d) =>
    [`jog-${a}-${d}`, [offline, running, drivesKnown, drivesFault,
      () => (state.drives?.unref?.includes(a.toUpperCase()) ? "why.axis_unreferenced" : null),
      () => stepWhy(a)]]))),
  "job-reset": [offline, running],
  "drives-reset": [offline, running],
  "job-hold": [offline, () => (jobState() === "running" ? null : "why.not_running")],
  "job-resume": [offline, () => (RESUMABLE.has(jobState()) ? null : "why.not_resumable"),
    () => (jobState() === "held" ? null : drivesFault()),
    () => (jobState() === "held" ? null : referenced())],
  // the feed override: while the job streams (running, holding, held)
  ...Object.fromEntries(["job-ovr-minus", "job-ovr-plus", "job-ovr-reset"].map((id) =>
    [id, [offline, () => (["running", "holding", "held"].includes(jobState()) ? null : "why.not_streaming"),
      () => (id === "job-ovr-plus" && overrideAt() >= 150) || (id === "job-ovr-minus" && overrideAt() <= 0)
        || (id === "job-ovr-reset" && overrideAt() === 100) ? "why.override_bound" : null]])),
  "job-abort": [offline, () => (jobState() && (ACTIVE.has(jobState()) || RESUMABLE.has(jobState()))
    && jobState() !== "aborting" ? null : "why.nothing_to_abort")],
};

export function why(command) {
  for (const check of RULES[command] || []) {
    const reason = check();
    if (reason) return reason;
  }
  return null;
}

const words = (reason, command = "") => t(reason, { axes: (state.drives?.unref || []).join(" "),
  axis: (command.match(/^jog-([xyzc])-/)?.[1] ?? "").toUpperCase() });

export function updateControls() {
  for (const [command] of Object.entries(RULES)) {
    const el = document.getElementById(command);
    if (!el) continue;
    const reason = why(command);
    el.disabled = !!reason;
    el.dataset.why = reason || "";
    el.title = reason ? words(reason, command) : "";
  }
  guide();
  // the reason the main command of the Job screen cannot run, next to it
  const line = $("#job-why");
  if (line) {
    const reason = why("job-start");
    const st = jobState();
    line.textContent = reason && !(reason === "why.job_active" && st) ? words(reason) : "";
  }
  for (const el of $$(".op-only")) el.hidden = !isOperator(); // the one place that shows them
}

// plan → home → start: each step done, next or waiting
function guide() {
  const box = $("#job-guide");
  if (!box) return;
  const st = jobState();
  const steps = [
    ["plan", !plan()],
    ["home", !!state.drives && !referenced() && !drivesFault()],
    ["start", ACTIVE.has(st)],
  ];
  let next = true;
  for (const [name, done] of steps) {
    const li = box.querySelector(`[data-step="${name}"]`);
    li.dataset.state = done ? "done" : next ? "next" : "wait";
    if (!done) next = false;
  }
  // a drive in fault: the second step is the reset, then the homing
  box.querySelector('[data-step="home"]').textContent =
    t(drivesFault() ? "guide.reset" : "guide.home");
}
