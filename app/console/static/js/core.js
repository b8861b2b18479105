// Shared plumbing: labels (t), DOM helpers, the API client with the session's CSRF token,
// and the connection state shown in the header.
import { LABELS } from "./labels.js";

// what the interlocks read (controls.js): the session, the connection, the drives, the job on
// screen and the plan chosen for the next job
export const state = { lang: localStorage.getItem("moldclean.lang") || "en", role: null,
  csrf: null, online: true, lastContact: 0, drives: null, job: null, currentPlan: null };

// how long a request may take before the console stops waiting: a read is quick; a command
// (home, reset) answers when the drives have done it; planning takes seconds on a busy machine
const TIMEOUT_MS = { read: 4000, command: 60000, plan: 120000 };

// the job states the console tells apart (the API's JobState): still moving or about to,
// finished one way or another, and those a resume accepts
export const ACTIVE = new Set(["queued", "starting", "running", "holding", "held", "completing", "aborting"]);
export const SETTLED = new Set(["completed", "aborted", "faulted", "interrupted"]);
export const RESUMABLE = new Set(["held", "interrupted", "faulted"]);

export function t(key, vars = {}) {
  const table = LABELS[state.lang] || LABELS.en;
  let s = table[key] ?? LABELS.en[key] ?? key;
  for (const [k, v] of Object.entries(vars)) s = s.replaceAll(`{${k}}`, v);
  return s;
}

export function applyLabels(root = document) {
  for (const el of root.querySelectorAll("[data-t]")) el.textContent = t(el.dataset.t);
  document.documentElement.lang = state.lang === "zh" ? "zh-CN" : "en";
}

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => [...root.querySelectorAll(sel)];

// h("div.cls#id", {attr: v, onclick: fn}, child, …): children are nodes or text
export function h(tag, attrs = {}, ...kids) {
  const [name, ...rest] = tag.split(/(?=[.#])/);
  const el = document.createElement(name);
  for (const r of rest) r[0] === "." ? el.classList.add(r.slice(1)) : (el.id = r.slice(1));
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of kids.flat()) if (c !== null && c !== undefined) el.append(c);
  return el;
}

export const SVGNS = "http://www.w3.org/2000/svg";
export function s(tag, attrs = {}) {
  const el = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  return el;
}

// numbers always with their unit
export function num(v, digits = 1, unit = "") {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  const text = Number(v).toLocaleString(state.lang === "zh" ? "zh-CN" : "en-GB",
    { minimumFractionDigits: digits, maximumFractionDigits: digits });
  return unit ? `${text} ${unit}` : text;
}
export function dur(sec) {
  if (sec === null || sec === undefined) return "—";
  sec = Math.max(0, Math.round(sec));
  const m = Math.floor(sec / 60), r = sec % 60;
  return m ? `${m} min ${String(r).padStart(2, "0")} s` : `${r} s`;
}
export function when(epoch) {
  if (!epoch) return "—";
  const d = new Date(epoch * 1000);
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ` +
    `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

export class ApiError extends Error {
  constructor(status, body) {
    super(body?.detail || `HTTP ${status}`);
    this.status = status; this.body = body || {};
  }
}

const listeners = new Set();
export function onConnection(fn) { listeners.add(fn); }
export function setOnline(on) {
  if (on) state.lastContact = Date.now();
  if (on === state.online) return;
  state.online = on;
  for (const fn of listeners) fn(on);
}

// a JSON answer parsed; with { text: true } the answer's text (an SVG drawing)
export async function api(method, path, body, { text: asText = false } = {}) {
  const kind = method === "GET" ? "read" : path === "/plans" ? "plan" : "command";
  const headers = { Accept: asText ? "*/*" : "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (method !== "GET" && state.csrf) headers["X-CSRF-Token"] = state.csrf;
  let r;
  try {
    r = await fetch(`/api/v1${path}`, { method, headers, credentials: "same-origin",
      body: body === undefined ? undefined : JSON.stringify(body),
      signal: AbortSignal.timeout(TIMEOUT_MS[kind]) });
  } catch (e) {
    // a refused connection or a request that timed out: the health poll decides what the
    // header shows; the caller gets words
    throw new ApiError(0, { error: "network", detail: t(e.name === "TimeoutError" ? "err.timeout" : "err.network") });
  }
  setOnline(true);
  const text = await r.text();
  if (asText && r.ok) return text;
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = { detail: text }; }
  if (r.status === 401 && path !== "/session") document.dispatchEvent(new Event("signed-out"));
  if (!r.ok) throw new ApiError(r.status, data);
  return data;
}

// the message bar under the navigation; the operator dismisses it (×)
export function flash(msg, kind = "info") {
  const box = $("#flash");
  $("#flash-text").textContent = msg;
  box.className = `flash ${kind}`;
  box.hidden = !msg;
}

// a state of the job or of a drive in words ("st.<name>"), never the enum name
// a reason the server gave (a job's state, an alarm, the drives' readiness) in the operator's
// language: its code's label with the values filled in; the server's own text when the code is
// unknown (a record older than the codes)
export function said(o, key = "reason") {
  return sayCode(o?.[key], o?.[`${key}_code`], o?.[`${key}_args`]);
}

// the same for a text, its code and the code's values given apart (a plan's warnings)
export function sayCode(text, code, values) {
  const label = `reason.${code}`;
  if (!code || t(label) === label) return text || "";
  const args = { ...(values || {}) };
  if (args.action) args.action = t(`act.${args.action}`);
  if (args.state) args.state = stateWord(args.state);
  return t(label, args);
}

export function stateWord(name) {
  if (!name) return "—";
  const key = `st.${name}`;
  const word = t(key);
  return word === key ? name.replaceAll("_", " ") : word;
}

// a server refusal in the operator's words: its stable code translated when the console knows
// it ("code.<error>"), the server's text as the detail
export function refusal(e) {
  const code = e.body?.error;
  const key = `code.${code}`;
  const word = code ? t(key) : key;
  if (e.status === 403) return `${t("err.forbidden")} (${e.message})`;
  return word !== key ? `${word} (${e.message})` : e.message;
}

export function isOperator() { return state.role === "operator"; }
