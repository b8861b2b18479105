// Plans list (search by date and shape, open) and the alarms & history screen: the alarms in
// their ISA-18.2 states (active / cleared, acknowledged or not) with acknowledge, in pages; job
// state changes; the audit log.
import { $, api, flash, h, isOperator, num, refusal, said, stateWord, t, when } from "./core.js";

export function initPlans(open) {
  $("#plans-date").addEventListener("change", () => refreshPlansList(open));
  $("#plans-shape").addEventListener("change", () => refreshPlansList(open));
  $("#plans-refresh").addEventListener("click", () => refreshPlansList(open));
}

export async function refreshPlansList(open) {
  const { items } = await api("GET", "/plans?limit=500");
  const day = $("#plans-date").value, shape = $("#plans-shape").value;
  const shown = items.filter((p) => (!shape || p.shape === shape) &&
    (!day || when(p.created_at).startsWith(day)));
  const body = $("#plans-table tbody");
  body.replaceChildren(...shown.map((p) => h("tr", {},
    h("td", {}, when(p.created_at)), h("td", {}, p.id), h("td", {}, p.shape || "—"),
    h("td", {}, recipeWords(p.recipe)),
    h("td", {}, String(p.summary.n_layers)), h("td", {}, num(p.summary.duration_s, 1, "s")),
    h("td", {}, p.summary.interpolation || "—"),
    h("td", {}, h("button", { type: "button", onclick: () => open(p.id) }, t("plans.open")),
      isOperator() ? h("button.delete", { type: "button", onclick: () => remove(p.id, open) },
        t("plans.delete")) : null))));
  $("#plans-empty").hidden = shown.length > 0;
}

// a recipe version in words: "Plum blossom 6 × 500 v2", or "—"
export const recipeWords = (r) => (r ? `${r.name} v${r.version}` : "—");

async function remove(id, open) {
  if (!window.confirm(t("plans.delete_confirm", { id }))) return;
  try { await api("DELETE", `/plans/${encodeURIComponent(id)}`); flash(""); }
  catch (e) { flash(e.message, "alarm"); }
  refreshPlansList(open);
}

// ISA-101 priority by what stopped: a drive or bus fault is high; a job stopped by the service
// itself (a move that does not fit, a plan mismatch, an internal error) is medium
const PRIORITY = { drive_fault: "prio.high", job_fault: "prio.medium" };
const PAGE = 20;
let alarmPage = 0;

function table(sel, rows) {
  const body = $(`${sel} tbody`);
  body.replaceChildren(...(rows.length ? rows : [h("tr", {}, h("td", { colspan: 7 }, t("alarms.empty")))]));
}

export function initAlarms() {
  $("#alarms-ack-all").addEventListener("click", () => acknowledge(null));
  $("#alarms-newer").addEventListener("click", () => { alarmPage = Math.max(0, alarmPage - 1); refreshAlarms(); });
  $("#alarms-older").addEventListener("click", () => { alarmPage += 1; refreshAlarms(); });
}

async function acknowledge(ids) {
  try { await api("POST", "/faults/acknowledge", { ids }); flash(""); }
  catch (e) { flash(refusal(e), "alarm"); }
  document.dispatchEvent(new Event("alarms-changed"));
  refreshAlarms();
}

// one alarm row: the state in words and by its look; an unacknowledged one has its button
function alarmRow(f) {
  const unacked = f.state === "active_unacknowledged" || f.state === "cleared_unacknowledged";
  return h("tr", { class: `alarm ${f.state}`, dataset: { id: f.id, state: f.state } },
    h("td", {}, when(f.at)), h("td", {}, t(`alarm.${f.state}`)),
    h("td", {}, t(PRIORITY[f.code] || "prio.high")), h("td", {}, t(`alarmcode.${f.code}`)),
    h("td", {}, said(f, "message")), h("td", {}, f.job_id || "—"),
    h("td", {}, unacked && isOperator() ? h("button.ack", { type: "button", onclick: () => acknowledge([f.id]) },
      t("alarms.ack")) : f.acked_by ? t("alarms.acked_by", { who: f.acked_by }) : ""));
}

export async function refreshAlarms() {
  const [faults, jobs, audit] = await Promise.all([
    api("GET", `/faults?limit=${PAGE}&offset=${alarmPage * PAGE}`),
    api("GET", "/jobs?limit=20"), api("GET", "/audit?limit=100")]);
  table("#alarms-faults", faults.items.map(alarmRow));
  const c = faults.counts;
  $("#alarms-counts").textContent = t("alarms.counts", { unack: c.unacknowledged, active: c.active, total: c.total });
  $("#alarms-ack-all").disabled = c.unacknowledged === 0;
  $("#alarms-newer").disabled = alarmPage === 0;
  $("#alarms-older").disabled = (alarmPage + 1) * PAGE >= c.total;
  $("#alarms-page").textContent = t("alarms.page", { n: alarmPage + 1, of: Math.max(1, Math.ceil(c.total / PAGE)) });
  const changes = [];
  for (const j of jobs.items.slice(0, 10)) {
    const full = await api("GET", `/jobs/${j.id}`);
    for (const c of full.history || []) changes.push([c.at, j.id, c.state, said(c), j.recipe]);
  }
  changes.sort((a, b) => b[0] - a[0]);
  table("#alarms-jobs", changes.map(([at, id, st, reason, rec]) => h("tr", { class: ["faulted", "interrupted"].includes(st) ? "abnormal" : "" },
    h("td", {}, when(at)), h("td", {}, id), h("td", {}, recipeWords(rec)), h("td", {}, stateWord(st)),
    h("td", {}, reason || ""))));
  table("#alarms-audit", audit.items.map((a) => h("tr", { class: a.result.startsWith("refused") ? "abnormal" : "" },
    h("td", {}, when(a.at)), h("td", {}, `${a.who} (${a.role})`), h("td", {}, a.action),
    h("td", {}, a.target || ""), h("td", {}, a.result), h("td", {}, a.detail || ""))));
}
