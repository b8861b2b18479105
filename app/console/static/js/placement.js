// Plan screen, "Where the mold stands": touch points taught where the brush is (on the wall or
// resting on the rim), and the recipe's mold fitted to them and planned there in one step.
import { $, api, flash, h, isOperator, num, refusal, t, when } from "./core.js";
import { currentRecipe, planned } from "./plan.js";

export function initPlacement() {
  $("#touch-wall").addEventListener("click", () => touch("wall"));
  $("#touch-rim").addEventListener("click", () => touch("rim"));
  $("#touch-clear").addEventListener("click", clear);
  $("#touch-fit").addEventListener("click", fitAndPlan);
  $("#placement").addEventListener("toggle", () => { if ($("#placement").open) refreshTouches(); });
  document.addEventListener("language-changed", () => {
    if (!$("#placement").open) return;
    refreshTouches().catch(() => {});
    if (lastFit) $("#touch-result").textContent = fittedWords(lastFit);
  });
}

let lastFit = null;      // the last fit shown, and its residuals by touch id
let residuals = {};

const fittedWords = (fit) => t("touch.fitted", {
  x: num(fit.center_mm[0], 2), y: num(fit.center_mm[1], 2),
  rot: fit.rotation_deg === null ? "—" : num(fit.rotation_deg, 2, "°"), worst: num(fit.worst_mm, 2, "mm") });

async function touch(kind) {
  if (!isOperator()) return;
  try { await api("POST", "/placement/points", { kind }); flash(""); }
  catch (e) { flash(refusal(e), "alarm"); }
  refreshTouches();
}

async function clear() {
  try { await api("DELETE", "/placement/points"); flash(""); } catch (e) { flash(refusal(e), "alarm"); }
  $("#touch-result").textContent = "";
  lastFit = null; residuals = {};
  refreshTouches();
}

export async function refreshTouches() {
  const { items } = await api("GET", "/placement/points");
  $("#touch-table tbody").replaceChildren(...items.map((p, i) => h("tr", {},
    h("td", {}, String(i + 1)), h("td", {}, t(`touch.${p.kind}`)),
    h("td", {}, `${num(p.x_mm, 1)}, ${num(p.y_mm, 1)}, ${num(p.z_mm, 1)} mm`),
    h("td", {}, residuals[p.id] === undefined ? "—" : num(residuals[p.id] + 0, 2, "mm")),
    h("td", {}, when(p.at)))));
  $("#touch-count").textContent = t("touch.count", { n: items.filter((p) => p.kind === "wall").length });
  $("#touch-fit").disabled = !isOperator();
}

async function fitAndPlan() {
  const r = currentRecipe();
  if (!r) { flash(t("touch.need_recipe"), "warn"); return; }
  const btn = $("#touch-fit");
  btn.disabled = true;
  try {
    const fit = await api("POST", "/placement/fit", { recipe_id: r.id, plan: true });
    residuals = Object.fromEntries(fit.points.map((p) => [p.id, p.residual_mm]));
    lastFit = fit;
    await refreshTouches();
    $("#touch-result").textContent = fittedWords(fit);
    if (fit.plan) planned(await api("GET", `/plans/${fit.plan.id}`));
  } catch (e) {
    $("#touch-result").textContent = refusal(e);
  } finally { btn.disabled = false; }
}
