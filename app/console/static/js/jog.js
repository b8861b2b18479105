// Jog (Drives screen): per axis − and + buttons. "While the button is held" runs the axis as
// long as the button is pressed: the press starts a hold-to-run jog and renews its lease a few
// times per lease; releasing it, leaving it, the pointer being cancelled or the page losing
// focus stops it (and if the console goes silent the lease lapses and the service stops it by
// itself). A step size instead moves the axis by that much per click. Positions, soft limits
// and jog speeds come from GET /jog.
import { $, api, flash, h, num, refusal, state, t } from "./core.js";
import { updateControls } from "./controls.js";

const UNIT = { x: "mm", y: "mm", z: "mm", c: "°" };
let info = null;       // the last GET /jog
let pressed = null;    // the button held down (hold-to-run)
let active = null;     // {id, timer} of the jog this console runs
let poll = null;       // fast refresh while a jog moves

export function initJog() {
  const body = $("#jog-axes tbody");
  body.addEventListener("pointerdown", onDown);
  // a release anywhere ends the press (wherever the pointer is by then)
  for (const type of ["pointerup", "pointercancel"]) document.addEventListener(type, release, true);
  // leaving the button: pointerleave does not bubble, so it is taken on its way down
  body.addEventListener("pointerleave", (e) => { if (e.target === pressed) release(); }, true);
  body.addEventListener("click", onClick);
  body.addEventListener("contextmenu", (e) => { if (e.target.closest("button[data-jog]")) e.preventDefault(); });
  window.addEventListener("blur", release);
  document.addEventListener("visibilitychange", () => { if (document.hidden) release(); });
  $("#jog-stop").addEventListener("click", () => stopJog());
  $("#jog-mode").addEventListener("change", () => { draw(); updateControls(); });
}

export const jogMode = () => $("#jog-mode")?.value ?? "hold";

// a step the axis does not take (c has no 0.01° step): the reason, else null
export function stepWhy(axis) {
  const m = jogMode();
  if (m === "hold" || !info) return null;
  const ax = info.axes.find((a) => a.axis === axis);
  return ax && !ax.steps.includes(Number(m)) ? "why.jog_step" : null;
}

export async function refreshJog() {
  try { info = await api("GET", "/jog"); } catch { return; }
  state.jog = info.jog;
  draw();
  updateControls();
  if (info.jog && !poll) poll = setInterval(refreshJog, 200);
  if (!info.jog && poll) { clearInterval(poll); poll = null; }
}

// the rows are made once and then only their texts change: the button under a finger must
// stay the same element for as long as it is pressed
function draw() {
  if (!info) return;
  const st = $("#jog-state");
  st.textContent = info.jog ? t("jog.moving", { axis: info.jog.axis.toUpperCase() }) : t("jog.idle");
  st.className = info.jog ? "status abnormal" : "status";
  const body = $("#jog-axes tbody");
  if (body.rows.length !== info.axes.length) body.replaceChildren(...info.axes.map(row));
  for (const a of info.axes) {
    const tr = body.querySelector(`tr[data-axis="${a.axis}"]`);
    tr.cells[1].textContent = a.position === null ? "—" : num(a.position, a.axis === "c" ? 2 : 3, UNIT[a.axis]);
    tr.cells[2].textContent = `${num(a.min, 0)} … ${num(a.max, 0, UNIT[a.axis])}`;
    tr.cells[3].textContent = num(a.jog_v, 0, `${UNIT[a.axis]}/s`);
  }
}

function row(a) {
  return h("tr", { dataset: { axis: a.axis } },
    h("td", {}, a.axis.toUpperCase()), h("td", { class: "num" }), h("td", {}), h("td", {}),
    h("td", {}, ...[-1, 1].map((dir) => h("button", { type: "button", id: `jog-${a.axis}-${dir < 0 ? "minus" : "plus"}`,
      class: "jogbtn", dataset: { jog: a.axis, dir: String(dir) } }, `${dir < 0 ? "−" : "+"} ${a.axis.toUpperCase()}`))));
}

async function onDown(e) {
  const btn = e.target.closest("button[data-jog]");
  if (!btn || btn.disabled || jogMode() !== "hold" || e.button > 0) return;
  e.preventDefault();
  // a touch captures the pointer to the pressed element, so sliding off would not leave it:
  // released here, the button sees the finger go (pointerleave) as a mouse's
  if (btn.hasPointerCapture?.(e.pointerId)) btn.releasePointerCapture(e.pointerId);
  pressed = btn;
  const axis = btn.dataset.jog, direction = Number(btn.dataset.dir);
  try {
    const j = await api("POST", "/jog", { axis, direction });
    if (pressed !== btn) { await stopJog(); return; }  // released while it was starting
    if (active) clearInterval(active.timer);  // never two renewal timers
    active = { id: j.id, timer: setInterval(() => renew(j.id), Math.max(20, j.lease_ms / 4)) };
    flash("");
  } catch (err) {
    pressed = null;
    flash(refusal(err), "alarm");
  }
  refreshJog();
}

let inflight = null;    // the renewal on its way (a stop waits for it: never a renewal after it)

async function renew(id) {
  if (!pressed) { stopJog(); return; }  // no button held: nothing to keep moving
  try { inflight = api("POST", `/jog/${id}/renew`); await inflight; } catch {
    // ended by itself (its soft limit, a fault, a quick stop): stop renewing
    if (active?.id === id) { clearInterval(active.timer); active = null; }
    refreshJog();
  }
}

function release() {
  if (!pressed) return;
  pressed = null;
  if (active) stopJog();
}

export async function stopJog() {
  if (active) { clearInterval(active.timer); active = null; }
  await inflight?.catch(() => {});
  try { await api("POST", "/jog/stop"); } catch (err) { flash(refusal(err), "alarm"); }
  refreshJog();
}

async function onClick(e) {
  const btn = e.target.closest("button[data-jog]");
  if (!btn || btn.disabled || jogMode() === "hold") return;
  const distance = Number(jogMode()) * Number(btn.dataset.dir);
  try { await api("POST", "/jog", { axis: btn.dataset.jog, distance }); flash(""); }
  catch (err) { flash(refusal(err), "alarm"); }
  refreshJog();
}
