// Production screen: molds cleaned per recipe per shift and per day, cycle times, faults and
// the time jobs spent in each state (GET /production); the brush's life and its change.
import { $, api, flash, h, isOperator, num, refusal, stateWord, t, when } from "./core.js";

// the job states whose time the table shows, in the order an operator reads them
const SHOWN = ["running", "held", "holding", "starting", "completing", "faulted", "interrupted"];

export function initProduction() {
  $("#production-days").addEventListener("change", refreshProduction);
  $("#brush-change").addEventListener("click", changeBrush);
}

// a duration: minutes under an hour, else hours
const hours = (s) => ((s || 0) < 3600 ? num((s || 0) / 60, 1, "min") : num(s / 3600, 2, "h"));
const recipeLine = (g) => `${g.recipe ? `${g.recipe.name} v${g.recipe.version}` : t("production.no_recipe")}: ` +
  `${g.molds} · ${t("production.mean")} ${num(g.mean_cycle_s / 60, 1, "min")} · ${t("production.worst")} ${num(g.worst_cycle_s / 60, 1, "min")}`;

function row(first, second, r) {
  return h("tr", { class: r.faults ? "abnormal" : "" }, h("td", {}, first), h("td", {}, second),
    h("td", {}, String(r.molds)),
    h("td", {}, r.recipes.length ? h("ul.plain", {}, r.recipes.map((g) => h("li", {}, recipeLine(g)))) : "—"),
    h("td", {}, String(r.faults)),
    h("td", {}, SHOWN.filter((s) => r.state_s[s]).map((s) => `${stateWord(s)} ${hours(r.state_s[s])}`).join(" · ") || "—"));
}

export async function refreshProduction() {
  const rep = await api("GET", `/production?days=${$("#production-days").value}`);
  const shifts = [...rep.shifts].reverse();              // the current shift first
  $("#production-shifts tbody").replaceChildren(...shifts.map((s) =>
    row(s.day, t("production.shift_n", { n: s.shift, from: rep.shift_starts[s.shift - 1] }), s)));
  $("#production-days-table tbody").replaceChildren(...[...rep.days].reverse().map((d) =>
    row(d.day, "", d)));
  showBrush(rep.brush);
}

function showBrush(b) {
  const due = b.replace_due;
  $("#brush-life").replaceChildren(
    h("div.kv", {}, h("span", {}, t("brush.diameter")), h("b", {}, b.diameter_mm == null ? "—" : num(b.diameter_mm, 1, "mm"))),
    h("div.kv", {}, h("span", {}, t("brush.since")), h("b", {}, b.since == null ? t("brush.never") : when(b.since))),
    h("div.kv", { class: due ? "kv abnormal" : "kv" }, h("span", {}, t("brush.hours")),
      h("b", {}, `${num(b.hours, 1, "h")} / ${num(b.replace_after_h, 0, "h")}`)),
    h("div.kv", {}, h("span", {}, t("brush.contact")), h("b", {}, num(b.contact_m, 1, "m"))));
  $("#brush-due").hidden = !due;
  $("#brush-due").textContent = due ? t("brush.due", { h: num(b.replace_after_h, 0, "h") }) : "";
}

async function changeBrush() {
  if (!isOperator()) return;
  const d = Number($("#brush-diameter").value);
  try {
    const b = await api("POST", "/brush/change", { diameter_mm: d });
    flash(t("brush.changed", { d: num(b.diameter_mm, 1, "mm") }));
    $("#brush-diameter").value = "";
    showBrush(b);
  } catch (e) { flash(refusal(e), "alarm"); }
}
