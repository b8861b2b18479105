// Plan screen: the request form (every field, its unit and its rule in docs/request.md) filled
// from a recipe (the service's /recipes: pick, save a new version or a new recipe, export,
// import), the server's 422 next to the field it names, the result and a comparison.
import { $, api, flash, h, isOperator, num, refusal, sayCode, state, t } from "./core.js";
import { sectionSketch, sideView } from "./views.js";

// [path, kind, unit, rule, shapes (null = all)]
export const FIELDS = [
  ["mold.shape", ["plum_blossom", "round", "rounded_rectangle"], "", "shape of the section", null],
  ["mold.petals", "int", "", "2 ≤ n ≤ 64", ["plum_blossom"]],
  ["mold.r0_mm", "num", "mm", "> 0", ["plum_blossom", "round"]],
  ["mold.amplitude_mm", "num", "mm", "0 ≤ A < r0", ["plum_blossom"]],
  ["mold.phase_deg", "num", "°", "default 0", ["plum_blossom"]],
  ["mold.width_mm", "num", "mm", "> 0, along X", ["rounded_rectangle"]],
  ["mold.depth_mm", "num", "mm", "> 0, along Y", ["rounded_rectangle"]],
  ["mold.corner_radius_mm", "num", "mm", "0 ≤ r ≤ half the smaller side", ["rounded_rectangle"]],
  ["mold.rotation_deg", "num", "°", "default 0; the width's angle from X, ccw", ["rounded_rectangle"]],
  ["mold.height_mm", "num", "mm", "rim to bottom, > 0", null],
  ["mold.taper_mm", "num", "mm", "half-size shrink rim→bottom; < 0 wider at the bottom", null],
  ["mold.center_mm", "pair", "mm", "mold axis [x, y], machine frame", null],
  ["mold.rim_z_mm", "num", "mm", "machine Z of the rim (Z points down)", null],
  ["cleaning.brush_diameter_mm", "num", "mm", "> 0, ≤ 2000", null],
  ["cleaning.press_mm", "num", "mm", "0 ≤ press < diameter/2", null],
  ["cleaning.layer_pitch_mm", "opt", "mm", "exactly one of pitch and depths; ≤ brush diameter", null],
  ["cleaning.depths_mm", "list", "mm", "comma-separated depths below the rim", null],
  ["cleaning.interpolation", ["improved_bspline", "bspline", "linear", "c2_spline"], "", "method", null],
  ["cleaning.waypoints_per_layer", "optint", "", "6…5000; at most one with tolerance; neither → 120", null],
  ["cleaning.tolerance_mm", "opt", "mm", "> 0; picks the smallest N within it", null],
  ["cleaning.feed_mm_s", "opt", "mm/s", "tangential cap; empty = axis limits only", null],
  ["cleaning.direction", ["alternate", "ccw", "cw"], "", "alternate: C never unwinds", null],
  ["cleaning.max_facing_error_deg", "num", "°", "0…45; empty = 0: the brush faces the wall normal", null],
  ["cleaning.allow_uncleaned", "bool", "", "on: corners too tight for the brush stay uncleaned; off: refused", null],
];

const id = (path) => "f-" + path.replace(".", "-");
// fields left empty are left out of the request: the service's default applies
const DEFAULTED = new Set(["phase_deg", "rotation_deg", "max_facing_error_deg"]);
// the words of a choice: shape.*, method.* or opt.*
const optionKey = (path, v) => path === "mold.shape" ? `shape.${v}`
  : path === "cleaning.interpolation" ? `method.${v}` : `opt.${v}`;
let onPlanned = () => {};

export function initPlan(planned) {
  onPlanned = planned;
  document.addEventListener("language-changed", () => {
    if (state.currentPlan) showResult(state.currentPlan, { scroll: false });
    edited(dirty);            // the recipe line in the new language
  });
  const form = $("#plan-form");
  $("#recipe").addEventListener("change", () => loadRecipe($("#recipe").value));
  $("#recipe-version").addEventListener("click", () => saveRecipe(false));
  $("#recipe-new").addEventListener("click", () => saveRecipe(true));
  // the file input stays hidden (its own words are the browser's): a button of ours opens it
  $("#recipe-import-pick").addEventListener("click", () => $("#recipe-import").click());
  $("#recipe-import").addEventListener("change", importRecipe);
  const groups = { mold: $("#plan-mold"), cleaning: $("#plan-cleaning") };
  for (const [path, kind, unit, rule, shapes] of FIELDS) {
    const key = path.split(".")[1];
    let input;
    if (Array.isArray(kind)) {
      input = h("select", { id: id(path), name: path }, kind.map((v) => h("option", { value: v, "data-t": optionKey(path, v) }, t(optionKey(path, v)))));
    } else if (kind === "pair") {
      input = h("span.pair", {}, h("input", { id: id(path) + "-0", inputmode: "decimal", "aria-label": `${key} x` }),
        h("input", { id: id(path) + "-1", inputmode: "decimal", "aria-label": `${key} y` }));
    } else if (kind === "bool") {
      input = h("input", { id: id(path), name: path, type: "checkbox" });
    } else {
      input = h("input", { id: id(path), name: path, inputmode: kind === "list" ? "text" : "decimal" });
    }
    const field = h("div.field", { dataset: { field: path, shapes: shapes ? shapes.join(" ") : "" } },
      h("label", { for: id(path), "data-t": `field.${path}` }, t(`field.${path}`)), input, h("span.unit", {}, unit),
      // the rule, and the request's field name for the engineer who reads the API
      h("small.rule", {}, h("span", { "data-t": `rule.${path}` }, t(`rule.${path}`)), " · ", h("code", {}, key)),
      h("p.err", { role: "alert" }));
    groups[path.split(".")[0]].append(field);
  }
  $("#" + id("mold.shape")).addEventListener("change", showShapeFields);
  form.addEventListener("submit", (e) => { e.preventDefault(); submit(); });
  form.addEventListener("input", sketch);
  form.addEventListener("change", sketch);
  // a field typed in: the form is no longer the recipe's (recipe bar fields excepted)
  for (const kind of ["input", "change"])
    form.addEventListener(kind, (e) => { if (e.target.closest(".field")) edited(true); });
  $("#compare-go").addEventListener("click", compare);
  showShapeFields();
}

// ---- recipes: the form comes from one, and plans from it while it is unchanged ----
let recipe = null;      // {id, name, version} the form was filled from
let dirty = true;       // the form differs from it
// the recipe the form is (null when typed in or changed here): what a placement fit plans
export const currentRecipe = () => (recipe && !dirty ? recipe : null);
// a plan made elsewhere on this screen (the placement fit): shown and offered like our own
export function planned(plan) { showResult(plan); onPlanned(plan); }

function edited(yes) {
  dirty = yes;
  const r = recipe;
  $("#recipe-state").textContent = !r ? t("recipe.none")
    : t(yes ? "recipe.changed" : "recipe.as_saved", { name: r.name, v: r.version });
  $("#recipe-version").disabled = !r;
  $("#recipe-export").hidden = !r;
  if (r) $("#recipe-export").href = `/api/v1/recipes/${encodeURIComponent(r.id)}/export?version=${r.version}`;
}

export async function refreshRecipes(choose) {
  const { items } = await api("GET", "/recipes");
  const sel = $("#recipe");
  sel.replaceChildren(h("option", { value: "", "data-t": "recipe.choose" }, t("recipe.choose")),
    ...items.map((r) => h("option", { value: r.id, dataset: { shape: r.shape || "" } },
      `${r.name} · v${r.version}`)));
  const want = choose ?? recipe?.id ?? (items[0]?.id || "");
  sel.value = items.some((r) => r.id === want) ? want : "";
  if (choose !== undefined || (!recipe && dirty && sel.value)) await loadRecipe(sel.value);
  sel.dataset.loaded = "yes";
}

async function loadRecipe(rid) {
  if (!rid) { recipe = null; edited(true); return; }
  try {
    const r = await api("GET", `/recipes/${encodeURIComponent(rid)}`);
    fill(r.request);
    recipe = { id: r.id, name: r.name, version: r.version };
    edited(false);
  } catch (e) { flash(refusal(e), "alarm"); }
}

async function saveRecipe(asNew) {
  if (!isOperator()) return;
  const name = $("#recipe-name").value.trim();
  try {
    const r = asNew ? await api("POST", "/recipes", { name, note: $("#recipe-note").value, request: readForm() })
      : await api("PUT", `/recipes/${encodeURIComponent(recipe.id)}`,
        { request: readForm(), ...(name ? { name } : {}), ...($("#recipe-note").value ? { note: $("#recipe-note").value } : {}) });
    flash(t("recipe.saved", { name: r.name, v: r.version }));
    $("#recipe-name").value = ""; $("#recipe-note").value = "";
    recipe = { id: r.id, name: r.name, version: r.version };
    await refreshRecipes(r.id);
  } catch (e) {
    if (e.status === 422 && e.body?.field?.startsWith("request.")) showErrors({ ...e.body, field: e.body.field.slice(8) });
    else flash(refusal(e), "alarm");
  }
}

async function importRecipe(e) {
  const file = e.target.files?.[0];
  e.target.value = "";
  if (!file) return;
  try {
    const out = await api("POST", "/recipes/import", JSON.parse(await file.text()));
    flash(t(out.created ? "recipe.imported_new" : "recipe.imported_version",
      { name: out.recipe.name, v: out.recipe.version }));
    await refreshRecipes(out.recipe.id);
  } catch (err) { flash(err instanceof SyntaxError ? t("recipe.not_json") : refusal(err), "alarm"); }
}

// the plan shown came from elsewhere (the plans list): the form is its request, no recipe's
export function fillFromPlan(plan) {
  fill(plan.request);
  recipe = plan.recipe ? { ...plan.recipe } : null;
  $("#recipe").value = recipe?.id ?? "";
  edited(!plan.recipe);
}

function showShapeFields() {
  const shape = $("#" + id("mold.shape")).value;
  for (const el of document.querySelectorAll("#plan-form .field")) {
    const shapes = el.dataset.shapes;
    el.hidden = !!shapes && !shapes.split(" ").includes(shape);
  }
}

// the section as typed, redrawn on every change (no round trip)
function sketch() {
  const req = readForm();
  const svg = sectionSketch(req.mold, req.cleaning);
  const box = $("#plan-sketch");
  box.dataset.drawn = svg ? "yes" : "no";
  box.replaceChildren(svg || h("p.mute", {}, t("plan.sketch_wait")));
}

export function fill(req) {
  for (const [path, kind] of FIELDS) {
    const [grp, key] = path.split(".");
    const v = req[grp]?.[key];
    if (kind === "pair") {
      $("#" + id(path) + "-0").value = v?.[0] ?? ""; $("#" + id(path) + "-1").value = v?.[1] ?? "";
    } else if (kind === "list") $("#" + id(path)).value = v ? v.join(", ") : "";
    else if (kind === "bool") $("#" + id(path)).checked = v === true;
    else $("#" + id(path)).value = v ?? "";
  }
  showShapeFields();
  clearErrors();
  sketch();
}

function numberOrText(text) {
  const x = Number(text);
  return text.trim() !== "" && Number.isFinite(x) ? x : text; // the server names a bad value
}

export function readForm() {
  const req = { mold: {}, cleaning: {} };
  const shape = $("#" + id("mold.shape")).value;
  for (const [path, kind, , , shapes] of FIELDS) {
    const [grp, key] = path.split(".");
    if (shapes && !shapes.includes(shape)) continue;
    let v;
    if (kind === "pair") v = [0, 1].map((i) => numberOrText($("#" + id(path) + "-" + i).value));
    else if (kind === "bool") v = $("#" + id(path)).checked ? true : undefined;  // off: the default
    else {
      const raw = $("#" + id(path)).value;
      if (Array.isArray(kind)) v = raw;
      else if (kind === "list") v = raw.trim() ? raw.split(/[,\s]+/).filter(Boolean).map(numberOrText) : null;
      else if (raw.trim() === "") v = kind.startsWith("opt") ? null : (DEFAULTED.has(key) ? undefined : "");
      else v = numberOrText(raw);
    }
    if (v !== undefined) req[grp][key] = v;
  }
  return req;
}

export function clearErrors() {
  for (const el of document.querySelectorAll("#plan-form .field")) {
    el.classList.remove("invalid"); el.querySelector(".err").textContent = "";
  }
  $("#plan-error").textContent = "";
}

export function showErrors(body) {
  clearErrors();
  const problems = body.problems?.length ? body.problems
    : [{ field: body.field, rule: body.detail }];
  let placed = false;
  for (const p of problems) {
    const path = (p.field || "").replace(/\[\d+\]$/, "");
    const el = document.querySelector(`#plan-form .field[data-field="${CSS.escape(path)}"]`);
    if (el && !el.hidden) {
      el.classList.add("invalid");
      el.querySelector(".err").textContent = p.rule;
      if (!placed) el.querySelector("input,select")?.focus();
      placed = true;
    }
  }
  $("#plan-error").textContent = placed ? `${t("plan.fix")} ${body.detail || ""}` : (body.detail || "");
}

async function submit() {
  if (!isOperator()) { flash(t("plan.viewer"), "warn"); return; }
  clearErrors();
  const btn = $("#plan-submit");
  btn.disabled = true; btn.textContent = t("plan.planning");
  try {
    const made = recipe && !dirty
      ? await api("POST", `/recipes/${encodeURIComponent(recipe.id)}/plan`, { version: recipe.version })
      : await api("POST", "/plans", readForm());
    const plan = await api("GET", `/plans/${made.id}`);
    showResult(plan);
    onPlanned(plan);
  } catch (e) {
    if (e.status === 422) showErrors(e.body); else $("#plan-error").textContent = e.message;
  } finally {
    btn.disabled = false; btn.textContent = t("plan.submit");
  }
}

function peakJerk(sm) {
  const j = sm.max_j || {};
  return ["x", "y", "z"].map((a) => j[a] ?? 0).reduce((m, v) => Math.max(m, v), 0);
}
// a binding limit in words: "x.j" → "X jerk", "feed" → "Feed"
export function limitWords(key) {
  if (!key) return "—";
  const [axis, q] = key.split(".");
  return q ? `${axis.toUpperCase()} ${t(`qty.${q}`)}` : t(`qty.${axis}`);
}
function binding(sm) {
  const b = [...new Set((sm.layers || []).map((l) => l.binding).filter(Boolean))];
  return b.length ? b.map(limitWords).join(", ") : t("sum.none");
}

// a layer's worst facing error and where it is: "0.56° at 1234 mm"
function facingWords(f) {
  if (!f) return "–";
  return `${num(f.max_deg, 2, "°")} ${t("layer.facing_at")} ${num(f.at_path_mm, 0, "mm")}`;
}

// a wall area: "583 391 mm² (0.58 m²)"
function areaWords(mm2) {
  return `${num(mm2, 0, "mm²")} (${num(mm2 / 1e6, 2, "m²")})`;
}

export function summaryRows(sm) {
  return [
    ["sum.layers", String(sm.n_layers)], ["sum.duration", num(sm.duration_s, 1, "s")],
    ["sum.path", num(sm.path_length_mm / 1000, 2, "m")],
    ["sum.deviation", num(sm.max_deviation_mm, 3, "mm")],
    ["sum.facing", sm.max_facing_error_deg == null ? "–"
      : `${num(sm.max_facing_error_deg, 2, "°")} (${t("sum.facing_limit")} ${num(sm.facing_bound_deg, 1, "°")})`],
    ...(sm.uncleaned_mm2 > 0 ? [["sum.uncleaned", areaWords(sm.uncleaned_mm2)]] : []),
    ["sum.binding", binding(sm)],
    ["sum.peak_jerk", num(peakJerk(sm), 0, "mm/s³")], ["sum.method", t(`method.${sm.interpolation}`)],
  ];
}

export function showResult(plan, { scroll = true } = {}) {
  const sm = plan.summary;
  const box = $("#plan-result");
  box.hidden = false;
  $("#result-id").textContent = plan.id;
  $("#result-recipe").textContent = plan.recipe
    ? t("recipe.from", { name: plan.recipe.name, v: plan.recipe.version }) : "";
  $("#result-summary").replaceChildren(...summaryRows(sm).map(([k, v]) =>
    h("div.kv", {}, h("span", { "data-t": k }, t(k)), h("b", {}, v))));
  const warn = (sm.warnings || []).map((w, i) =>
    sayCode(w, sm.warning_codes?.[i]?.code, sm.warning_codes?.[i]?.args));
  $("#result-warnings").replaceChildren(...(warn.length ? warn : [t("sum.none")]).map((w) => h("li", {}, w)));
  // the uncleaned corners' column only where a layer leaves some (cleaning.allow_uncleaned)
  const corners = (sm.layers || []).some((l) => l.uncleaned_mm2 > 0);
  const cols = ["layer.index", "layer.depth", "layer.z", "layer.dir", "layer.wps", "layer.duration",
    "layer.length", "layer.dev", "layer.facing", ...(corners ? ["layer.uncleaned"] : []), "layer.binding"];
  $("#result-layers").replaceChildren(
    h("thead", {}, h("tr", {}, cols.map((c) => h("th", { "data-t": c }, t(c))))),
    h("tbody", {}, (sm.layers || []).map((l) => h("tr", {},
      h("td", {}, String(l.index + 1)), h("td", {}, num(l.depth_mm, 1, "mm")), h("td", {}, num(l.z_mm, 1, "mm")),
      h("td", {}, t(`opt.${l.direction}`)), h("td", {}, String(l.waypoints)), h("td", {}, num(l.duration_s, 2, "s")),
      h("td", {}, num(l.path_length_mm, 0, "mm")), h("td", {}, num(l.max_deviation_mm, 3, "mm")),
      h("td", {}, facingWords(l.facing)), ...(corners ? [h("td", {}, num(l.uncleaned_mm2, 0, "mm²"))] : []),
      h("td", {}, limitWords(l.binding))))));
  showPreview(plan);
  $("#result-side").replaceChildren(sideView(plan.request.mold, sm.layers || [], -1, null));
  if (scroll) $("#compare-table").replaceChildren();
  $("#plan-startjob").hidden = !isOperator();
  state.currentPlan = plan;
  // the result replaces the form on screen: its summary and Start are visible without scrolling
  if (scroll) box.scrollIntoView({ block: "start" });
}

// the service's drawing, in the page (not an <img>): its words in the operator's language are
// drawn with the console's own Chinese font, which an image could not use
export function showPreview(plan) {
  return Promise.all([drawing(plan, "#result-preview", "preview.svg", "view.preview"),
    drawing(plan, "#result-coverage", "coverage.svg", "view.coverage")]);
}

async function drawing(plan, where, name, label) {
  const box = $(where);
  box.dataset.drawn = "";
  const lang = state.lang === "zh" ? "zh-CN" : "en";
  let text;
  try {
    text = await api("GET", `/plans/${encodeURIComponent(plan.id)}/${name}?lang=${lang}`,
      undefined, { text: true });
  } catch (e) {
    box.replaceChildren(h("p.why", {}, refusal(e)));
    return;
  }
  if (state.currentPlan?.id !== plan.id) return;  // another plan was shown meanwhile
  const svg = new DOMParser().parseFromString(text, "image/svg+xml").documentElement;
  if (svg.nodeName !== "svg") return;
  svg.removeAttribute("width");
  svg.removeAttribute("height");
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", t(label));
  box.replaceChildren(document.importNode(svg, true));
  box.dataset.drawn = `${plan.id}:${lang}`;
}

async function compare() {
  const base = state.currentPlan;
  if (!base) return;
  const method = $("#compare-method").value;
  const req = structuredClone(base.request);
  req.cleaning.interpolation = method;
  const btn = $("#compare-go");
  btn.disabled = true;
  const table = $("#compare-table");
  try {
    let other;
    try { other = (await api("POST", "/plans", req)); other = await api("GET", `/plans/${other.id}`); }
    catch (e) { other = { error: e.message }; }
    const col = (p) => p.error ? [p.error, "", "", ""] : [t(`method.${p.summary.interpolation}`),
      num(p.summary.duration_s, 1, "s"), num(p.summary.max_deviation_mm, 3, "mm"), num(peakJerk(p.summary), 0, "mm/s³")];
    const a = col(base), b = col(other);
    const rows = ["sum.method", "sum.duration", "sum.deviation", "sum.peak_jerk"];
    table.replaceChildren(h("tbody", {}, rows.map((k, i) =>
      h("tr", {}, h("th", { "data-t": k }, t(k)), h("td", {}, a[i]), h("td", {}, b[i])))));
  } finally { btn.disabled = false; }
}
