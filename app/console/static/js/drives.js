// Drives screen: one tile per axis with its own Home; the statusword decoded bit by bit on
// demand; home all, reset; the jog panel (jog.js).
import { $, api, flash, h, num, refusal, said, state, stateWord, t } from "./core.js";
import { updateControls } from "./controls.js";
import { initJog, refreshJog } from "./jog.js";

const BITS = ["ready to switch on", "switched on", "operation enabled", "fault", "voltage enabled",
  "quick stop (active low)", "switch on disabled", "warning", "manufacturer", "remote",
  "target reached", "internal limit", "set-point ack / homing attained", "following error / homing error",
  "manufacturer", "manufacturer"];
const UNIT = { x: "mm", y: "mm", z: "mm", c: "°" };
let ppu = null;

export function initDrives() {
  initJog();
  $("#drives-home").addEventListener("click", () => cmd("/drives/home", {}));
  $("#drives-reset").addEventListener("click", () => cmd("/drives/reset"));
  document.addEventListener("drives-changed", refreshDrives);
  // the tiles, the jog panel and the Job screen's drives line are words: say them again
  document.addEventListener("language-changed", () => { if (state.role) refreshDrives(); });
  // one Home per tile: the tiles are drawn again on every refresh, the click is taken here
  $("#drives-tiles").addEventListener("click", (e) => {
    const btn = e.target.closest("button[data-home]");
    if (btn && !btn.disabled) cmd(`/drives/${btn.dataset.home}/home`, {});
  });
}

async function cmd(path, body) {
  try { await api("POST", path, body); flash(""); } catch (e) { flash(refusal(e), "alarm"); }
  refreshDrives();
}

// in fault by its CiA 402 state, by the service's alarm, or by statusword bit 3
const isFaulted = (dr) => dr.state === "fault" || !!dr.alarm || !!((dr.statusword ?? 0) & 8);

export async function refreshDrives() {
  if (!ppu) {
    try { const m = await api("GET", "/machine"); ppu = Object.fromEntries(Object.entries(m.axes).map(([a, v]) => [a, v.pulses_per_unit])); }
    catch { return; }
  }
  let d;
  try { d = await api("GET", "/drives"); } catch { return; }
  const unref = d.drives.filter((x) => !x.referenced).map((x) => x.axis.toUpperCase());
  state.drives = { ready: d.ready, reason: said(d), unref,
    faulted: d.drives.some(isFaulted) };
  // the actual positions, [mm, mm, mm, deg] in X Y Z C order, for the Job screen's readout
  const pos = ["x", "y", "z", "c"].map((a) => {
    const dr = d.drives.find((x) => x.axis === a);
    return dr && dr.position !== null ? dr.position / (ppu?.[a] || 1) : null;
  });
  document.dispatchEvent(new CustomEvent("positions", { detail: { position: pos, source: "drives" } }));
  const ready = $("#drives-ready");
  ready.textContent = d.ready ? t("drives.ready") : t("drives.notready", { reason: said(d) });
  ready.className = d.ready ? "status" : "status abnormal";
  $("#drives-tiles").replaceChildren(...d.drives.map(tile));
  const jd = $("#job-drives");
  jd.textContent = !d.ready ? t("drives.notready", { reason: said(d) })
    : unref.length ? t("drives.unreferenced", { axes: unref.join(" ") }) : t("drives.ready");
  jd.className = !d.ready || unref.length ? "status abnormal" : "status";
  jd.dataset.referenced = unref.length ? "no" : "all";
  updateControls();   // after the tiles: their Home buttons are among the controls
  await refreshJog();
  return d;
}

function tile(dr) {
  const sw = dr.statusword ?? 0;
  const fault = isFaulted(dr);
  const bits = BITS.map((name, i) => h("li", { class: sw & (1 << i) ? "on" : "" }, `${i}: ${name} = ${(sw >> i) & 1}`));
  const lf = dr.last_fault;
  return h("section.tile", { class: fault ? "tile abnormal" : "tile", dataset: { axis: dr.axis } },
    h("h3", {}, `${dr.axis.toUpperCase()} · ${t("drives.node", { id: dr.node_id })}`),
    kv("drives.state", stateWord(dr.state), fault),
    kv("drives.position", dr.position === null ? "—" :
      `${num(dr.position / (ppu?.[dr.axis] || 1), 3, UNIT[dr.axis])} (${dr.position} ${t("drives.counts")})`),
    kv("drives.ferr", `${dr.following_error ?? "—"} ${t("drives.counts")}`),
    kv("drives.hb", dr.heartbeat_age_ms === null ? "—" : num(dr.heartbeat_age_ms, 0, "ms")),
    kv("drives.ref", dr.referenced ? t("yes") : t("no"), !dr.referenced),
    kv("drives.fault", lf ? `${lf.emcy_hex ?? ""} ${lf.description ?? lf.text ?? ""}` : "—", !!lf),
    h("button", { type: "button", id: `drives-home-${dr.axis}`, class: "op-only",
      dataset: { home: dr.axis } }, t("drives.home_axis", { axis: dr.axis.toUpperCase() })),
    h("details", {}, h("summary", {}, `${t("drives.statusword")} ${dr.statusword_hex ?? "—"} · ${t("drives.decode")}`),
      h("ul.bits", {}, bits)));
}

function kv(key, value, abnormal = false) {
  return h("div.kv", { class: abnormal ? "kv abnormal" : "kv" }, h("span", {}, t(key)), h("b", {}, String(value)));
}
