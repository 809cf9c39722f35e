// Small helpers shared by the pages: building elements, formatting numbers, plain-language names,
// the header, and the page's message banner.

import { getJSON, paths } from "./api.js";

/** el("div", {class: "x", onclick: f}, child, "text", ...) */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs ?? {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on") && typeof value === "function") node.addEventListener(key.slice(2), value);
    else if (key === "class") node.className = value;
    else if (key === "dataset") Object.assign(node.dataset, value);
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export const $ = (selector, root = document) => root.querySelector(selector);
export const $$ = (selector, root = document) => [...root.querySelectorAll(selector)];

// Number formatters by fraction digits: `toLocaleString` with options builds a new formatter on
// every call, which made the scoreboard's numbers the largest script cost of a first step.
const integerFormat = new Intl.NumberFormat("en-US");
const fractionFormats = new Map();
function fractionFormat(digits) {
  let format = fractionFormats.get(digits);
  if (!format) fractionFormats.set(digits, (format = new Intl.NumberFormat("en-US", { maximumFractionDigits: digits, minimumFractionDigits: 0 })));
  return format;
}

/** A number for people: a few significant digits, a real minus sign, "—" for missing. */
export function fmt(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "—";
  if (!Number.isFinite(value)) return value > 0 ? "∞" : "−∞";
  if (value === 0) return "0"; // also −0, which reads as a mistake
  const magnitude = Math.abs(value);
  let text;
  if (magnitude !== 0 && (magnitude >= 1e6 || magnitude < 1e-3)) text = value.toExponential(2);
  else if (Number.isInteger(value)) text = integerFormat.format(value);
  else text = fractionFormat(Math.max(0, digits - Math.floor(Math.log10(magnitude || 1)) - 1)).format(value);
  return text.replace(/^-/, "−");
}

/** A signed difference: "+0.12", "−3", "±0". */
export function fmtSigned(value, digits = 3) {
  if (value === null || value === undefined || !Number.isFinite(value)) return fmt(value, digits);
  if (Math.abs(value) < 5e-4) return "±0";
  return (value > 0 ? "+" : "") + fmt(value, digits);
}

export function fmtTime(unixSeconds) {
  if (!unixSeconds) return "—";
  const date = new Date(unixSeconds * 1000);
  const sameDay = date.toDateString() === new Date().toDateString();
  return sameDay
    ? date.toLocaleTimeString("en-GB", { hour: "2-digit", minute: "2-digit", second: "2-digit" })
    : date.toLocaleString("en-GB", { day: "numeric", month: "short", hour: "2-digit", minute: "2-digit" });
}

export function fmtDuration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return "—";
  if (seconds < 60) return `${seconds.toFixed(seconds < 10 ? 1 : 0)} s`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
  return `${Math.floor(seconds / 3600)} h ${Math.round((seconds % 3600) / 60)} min`;
}

// ----------------------------------------------------------------------------- plain language
const ENV_NAMES = {
  "ccdst-v0": "Deep Sea Treasure (continuous)",
  "mo-lunar-lander-continuous-deterministic-v0": "Lunar Lander (continuous, deterministic)",
  "mo-lunar-lander-continuous-v3": "Lunar Lander (continuous)",
  "mo-mountaincarcontinuous-deterministic-v0": "Mountain Car (continuous, deterministic)",
  "mo-mountaincarcontinuous-v0": "Mountain Car (continuous)",
  "mo-hopper-v5": "Hopper (MuJoCo)",
};

const ENV_BLURBS = {
  "ccdst-v0": "A submarine picks a heading each step: farther treasures are worth more but take longer to reach.",
  "mo-lunar-lander-continuous-deterministic-v0": "A lander fires its engines to touch down on the pad: landing well against fuel spent.",
  "mo-lunar-lander-continuous-v3": "A lander fires its engines to touch down on the pad: landing well against fuel spent.",
  "mo-mountaincarcontinuous-deterministic-v0": "An underpowered car rocks itself up a hill: getting there fast against fuel spent.",
  "mo-mountaincarcontinuous-v0": "An underpowered car rocks itself up a hill: getting there fast against fuel spent.",
  "mo-hopper-v5": "A one-legged robot (MuJoCo) hops: its rewards for moving forward, for height and for control are traded against each other.",
};

const OBJECTIVE_HINTS = {
  time: "−1 per step: closer to 0 is faster",
  treasure: "value of the treasure collected",
  landing: "+100 for landing, −100 for crashing",
  shaping: "reward for approaching the pad steadily",
  "main engine fuel": "fuel the main engine burns (0 is none)",
  "side engine fuel": "fuel the side engines burn (0 is none)",
  fuel: "fuel burnt (0 is none)",
};

const ACTION_NAMES = {
  "ccdst-v0": ["heading"],
  "mo-lunar-lander-continuous-deterministic-v0": ["main engine", "side engines"],
  "mo-lunar-lander-continuous-v3": ["main engine", "side engines"],
  "mo-mountaincarcontinuous-deterministic-v0": ["push"],
  "mo-mountaincarcontinuous-v0": ["push"],
};

// The names agent/objectives.py gives checkpoints, for runs whose checkpoint is not here yet.
const OBJECTIVE_NAMES = {
  "ccdst-v0": ["time", "treasure"],
  "mo-lunar-lander-continuous-deterministic-v0": ["landing", "shaping", "main engine fuel", "side engine fuel"],
  "mo-lunar-lander-continuous-v3": ["landing", "shaping", "main engine fuel", "side engine fuel"],
  "mo-mountaincarcontinuous-deterministic-v0": ["time", "fuel"],
  "mo-mountaincarcontinuous-v0": ["time", "fuel"],
};

export function objectiveNames(envId, count) {
  const names = OBJECTIVE_NAMES[envId];
  return names && names.length === count ? [...names] : Array.from({ length: count }, (_, i) => `objective ${i + 1}`);
}

export const envShortName = (envId) => envName(envId).replace(/ \(.*\)$/, "");
export const envName = (envId) => ENV_NAMES[envId] ?? envId;
export const envBlurb = (envId) => ENV_BLURBS[envId] ?? "";
export const objectiveHint = (name) => OBJECTIVE_HINTS[name] ?? "";
export function actionNames(envId, count) {
  const names = ACTION_NAMES[envId];
  return names && names.length === count ? names : Array.from({ length: count }, (_, i) => `action ${i + 1}`);
}

// ----------------------------------------------------------------------------- banner
/**
 * The page's message area: one message per key (a new one with the same key replaces it), each
 * with a kind (error, warn, info, ok) and optional action buttons.
 */
export const banner = {
  show(key, kind, text, actions = []) {
    const host = $("#banner");
    if (!host) return;
    let node = host.querySelector(`[data-key="${CSS.escape(key)}"]`);
    const body = el("div", { class: "banner-text" }, text);
    const buttons = actions.map(({ label, onClick }) => el("button", { class: "btn btn-small", type: "button", onclick: onClick }, label));
    const close = el("button", { class: "banner-close", type: "button", "aria-label": "Dismiss", onclick: () => banner.clear(key) }, "×");
    const fresh = el("div", { class: `banner-item banner-${kind}`, role: kind === "error" ? "alert" : "status", dataset: { key } }, body, ...buttons, close);
    if (node) node.replaceWith(fresh);
    else host.append(fresh);
    node = fresh;
    return node;
  },
  clear(key) {
    $(`#banner [data-key="${CSS.escape(key)}"]`)?.remove();
  },
};

// ----------------------------------------------------------------------------- header
const PAGES = [
  { href: "/", label: "Explore", id: "explore" },
  { href: "/compare.html", label: "Compare", id: "compare" },
  { href: "/monitor.html", label: ["Monitor", el("span", { class: "nav-extra" }, "\u00a0training")], id: "monitor" },
];

/** The header: product name, page links and the server's status (polled). */
export function renderHeader(active) {
  const header = $("#app-header");
  const status = el("span", { class: "server-status", id: "server-status", title: "Server status" }, el("span", { class: "dot" }), el("span", { class: "label" }, "Connecting…"));
  header.replaceChildren(
    el(
      "a",
      { class: "brand", href: "/" },
      el("span", { class: "brand-mark", "aria-hidden": "true" }, brandMark()),
      el("span", { class: "brand-name" }, "PCN Explorer"),
    ),
    el("nav", { class: "nav" }, PAGES.map((page) => el("a", { href: page.href, class: page.id === active ? "active" : "", "aria-current": page.id === active ? "page" : null }, page.label))),
    status,
  );
  pollHealth();
}

let viserUrl = null;
let viserTarget = null; // {checkpoint, point (from 1)}: what the page shows, for the 3-D view to open on

/** The 3-D view's link, shown when the server started one beside itself. */
function showViserLink(url) {
  viserUrl = url;
  const nav = $("#app-header nav");
  if (!nav) return;
  let link = nav.querySelector("a.viser-link");
  if (!url) {
    link?.remove();
    return;
  }
  if (!link) {
    link = el("a", { class: "viser-link", target: "_blank", rel: "noopener", title: "The front and rollouts in 3-D (viser), in a new tab" }, "3-D view ↗");
    nav.append(link);
  }
  link.href = viserHref(url, viserTarget);
}

/** Open the 3-D view on `checkpoint` (and front point `point`, numbered from 1) from now on. */
export function setViserTarget(target) {
  viserTarget = target?.checkpoint ? target : null;
  if (viserUrl) showViserLink(viserUrl);
}

/**
 * The 3-D view's address for a checkpoint and point. Viser's page connects to the websocket its
 * `websocket` parameter names, and the 3-D view reads what to open from that socket's path
 * (/open/<checkpoint>/<point>, server/viser_view/sessions.py).
 */
export function viserHref(url, target) {
  const base = url.replace(/\/+$/, "");
  if (!target?.checkpoint) return `${base}/`;
  const point = Number.isInteger(target.point) && target.point >= 1 ? `/${target.point}` : "";
  const socket = `${base.replace(/^http/, "ws")}/open/${encodeURIComponent(target.checkpoint)}${point}`;
  return `${base}/?websocket=${encodeURIComponent(socket)}`;
}

function brandMark() {
  const svg = document.createElementNS("http://www.w3.org/2000/svg", "svg");
  svg.setAttribute("viewBox", "0 0 24 24");
  svg.innerHTML = '<path d="M3 20 C 6 9, 12 5, 21 4" fill="none" stroke="currentColor" stroke-width="2.2" stroke-linecap="round"/><circle cx="5.5" cy="13.5" r="2.2" fill="currentColor"/><circle cx="10.5" cy="7.8" r="2.2" fill="currentColor"/><circle cx="17" cy="4.8" r="2.2" fill="currentColor"/>';
  return svg;
}

let healthTimer = null;
let serverState = { ok: null, health: null };
const healthListeners = [];

export function onHealth(listener) {
  healthListeners.push(listener);
  if (serverState.ok !== null) listener(serverState);
}

/** Set the header's status pill: kind is ok, warn or error. */
export function setServerStatus(kind, text, title = "") {
  const node = $("#server-status");
  if (!node) return;
  node.dataset.kind = kind;
  node.querySelector(".label").textContent = text;
  node.title = title || text;
}

/** The server cannot be reached: one banner (the same the health check shows), the header offline. */
export function serverUnreachable(text = SERVER_DOWN_TEXT, actions = []) {
  socketDown = true;
  serverState = { ok: false, health: null, error: null };
  setServerStatus("error", "Server offline", "The server cannot be reached");
  banner.show("server-down", "error", text, actions);
  clearTimeout(healthTimer);
  healthTimer = setTimeout(pollHealth, 3_000);
}

/** The page's socket is back: ask the server's health now instead of at the next poll. */
export function checkHealthNow() {
  socketDown = false;
  pollHealth();
}

// While the page's rollout socket is reconnecting, a health answer alone does not make it online.
let socketDown = false;

const SERVER_DOWN_TEXT = "The server cannot be reached. The page keeps trying and picks up where it left off once it is back.";

async function pollHealth() {
  clearTimeout(healthTimer);
  try {
    const health = await getJSON(paths.health());
    serverState = { ok: true, health };
    const slots = `${health.rollouts.active}/${health.rollouts.capacity} rollout slots in use`;
    showViserLink(health.viser_url);
    if (socketDown) {
      setServerStatus("warn", "Reconnecting…", "The server answers, and the page is reconnecting its rollout connection");
    } else {
      setServerStatus("ok", "Server online", `pcn-explorer ${health.version} · ${slots}`);
      if ($('#banner [data-key="server-down"].banner-error')) banner.clear("server-down");
    }
  } catch (error) {
    const wasDown = serverState.ok === false;
    serverState = { ok: false, health: null, error };
    setServerStatus("error", "Server offline", error.message);
    // The socket's own message (with its reconnect countdown) may already say it; keep that one.
    if (!wasDown || !$('#banner [data-key="server-down"]')) banner.show("server-down", "error", SERVER_DOWN_TEXT);
  }
  for (const listener of healthListeners) listener(serverState);
  healthTimer = setTimeout(pollHealth, serverState.ok ? 10_000 : 3_000);
}

/** Trigger a download of `text` as a file. */
export function download(filename, text, type = "text/plain") {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const link = el("a", { href: url, download: filename });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/** Checkpoint label for pickers: "ccdst-tiny — Deep Sea Treasure · 608 steps". */
export function checkpointLabel(summary) {
  if (summary.status !== "ok") return `${summary.id} — cannot be loaded`;
  return `${summary.id} — ${envName(summary.env_id)} · ${fmtSteps(summary.steps)}`;
}

export function fmtSteps(steps) {
  if (steps === null || steps === undefined) return "—";
  if (steps >= 1e6) return `${(steps / 1e6).toFixed(steps >= 1e7 ? 0 : 1)}M steps`;
  if (steps >= 1e4) return `${Math.round(steps / 1e3)}k steps`;
  return `${steps.toLocaleString("en-US")} steps`;
}
