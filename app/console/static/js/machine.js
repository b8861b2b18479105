// Machine screen: the effective configuration, axes and limits, bus load, cycle lateness.
import { $, api, h, num, t } from "./core.js";

export async function refreshMachine() {
  const m = await api("GET", "/machine");
  $("#machine-summary").replaceChildren(
    h("div.kv", {}, h("span", {}, t("machine.cycle")), h("b", {}, num(m.cycle_ms, 1, "ms"))),
    h("div.kv", {}, h("span", {}, t("machine.busload")), h("b", {}, num(m.bus_load_percent, 1, "%"))),
    h("div.kv", {}, h("span", {}, t("machine.simulated")), h("b", {}, m.simulated ? t("yes") : t("no"))));
  $("#machine-axes tbody").replaceChildren(...Object.entries(m.axes).map(([ax, a]) => h("tr", {},
    h("td", {}, ax), h("td", {}, `${num(a.min, 0, a.unit)} … ${num(a.max, 0, a.unit)}`),
    h("td", {}, num(a.v_max, 0, `${a.unit}/s`)), h("td", {}, num(a.a_max, 0, `${a.unit}/s²`)),
    h("td", {}, a.j_max === null ? "—" : num(a.j_max, 0, `${a.unit}/s³`)),
    h("td", {}, num(a.pulses_per_unit, 0, `1/${a.unit}`)))));
  $("#machine-config").textContent = JSON.stringify(m.config, null, 2);
  const text = await fetch("/metrics", { credentials: "same-origin" }).then((r) => r.text());
  const buckets = [...text.matchAll(/^moldclean_cycle_lateness_seconds_bucket\{le="([^"]+)"\} (\S+)$/gm)]
    .map((x) => [x[1], Number(x[2])]);
  const hist = $("#machine-hist");
  hist.replaceChildren();
  let prev = 0;
  const counts = buckets.map(([le, n]) => { const c = n - prev; prev = n; return [le, c]; });
  const max = Math.max(1, ...counts.map((c) => c[1]));
  for (const [le, c] of counts) {
    const label = le === "+Inf" ? t("hist.over") : `≤ ${num(Number(le) * 1e6, 0, "µs")}`;
    hist.append(h("div.bar", {}, h("span", {}, label),
      h("span.track", {}, fill(c / max)), h("b", {}, String(c))));
  }
}

function fill(share) {
  const el = h("span.fill");
  el.style.width = `${(100 * share).toFixed(1)}%`; // CSSOM: allowed by the page's CSP
  return el;
}
