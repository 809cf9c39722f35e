// The Explore page: pick a checkpoint, see its front, ask for a trade-off, watch the episode.

import { ApiError, getJSON, paths, setToken, token } from "./api.js";
import { History } from "./history.js";
import { COLORS, draw, front2D, front3D, frontCounts, parallel, projections, scatterMatrix } from "./plots.js";
import { ERROR_TEXT, PROTOCOL, RolloutClient, defaultSocketUrl } from "./protocol.js";
import { EpisodeView } from "./episode.js";
import { OutcomeMapPanel } from "./outcome_map.js";
import { wireExports } from "./export.js";
import { checkpointOptions, evaluationFact, keptEvaluations, refreshPickerOnFocus } from "./time_travel.js";
import { ReliabilityPanel } from "./reliability.js";
import { sideBySideUrl } from "./trade_offs.js";
import { $, banner, checkHealthNow, el, envBlurb, envName, fmt, fmtSigned, fmtSteps, objectiveHint, renderHeader, serverUnreachable } from "./ui.js";
import { setViserTarget } from "./ui.js";

const SPEEDS = { slow: 5, normal: 20, fast: 60, max: null };
const MAX_SEED = 2 ** 31 - 1; // until the server's hello says (limits.max_seed)
const BUSY_RETRIES = 3;

const state = {
  checkpoints: [],
  summary: null, // the selected checkpoint's listing entry
  detail: null, // its full metadata (action bounds)
  front: null, // {id, names, points, known}
  query: null, // the current or last command: {checkpoint, desired_return, desired_horizon, seed, achieved_return, length, reason}
  pending: null, // the command being started (kept for a busy retry)
  // Rollouts on this socket, counted: every start ends in exactly one done or error, in order, so
  // the messages arriving belong to rollout number `ended + 1`. Only rollout number `shown` is
  // painted; 0 means none (a checkpoint switch or a new start discards what is still arriving).
  sent: 0,
  ended: 0,
  shown: 0,
  busyRetries: 0,
  touched: false, // validate as the user types only after the first submit or edit
  maxHorizon: 2000,
  maxSeed: MAX_SEED,
  maxAbsReturn: 1e9, // until the server's hello says (limits.max_abs_return)
};

const client = new RolloutClient({ url: defaultSocketUrl(token()) });
const queries = new History();
let episode;
let outcomeMap;
let reliability;

// ----------------------------------------------------------------------------- start-up
async function main() {
  renderHeader("explore");
  episode = new EpisodeView();
  outcomeMap = new OutcomeMapPanel({ summary: () => state.summary, front: () => state.front, play: playFromMap, redraw: () => state.front && drawFront() });
  reliability = new ReliabilityPanel({
    command: () => readForm().command ?? null,
    checkpoint: () => state.summary,
    names: () => state.front?.names ?? [],
    redraw: () => drawFront(),
    onShare: () => readForm().command && updateUrl(readForm().command),
  });
  wireForm();
  wireExports(() => ({ checkpoint: state.summary?.id, query: state.query, history: queries.entries }));
  refreshPickerOnFocus($("#checkpoint-select"), () => state.checkpoints, (list) => (state.checkpoints = list));
  wireClient();
  queries.onRerun = (entry) => rerun(entry);
  queries.render();
  client.connect();
  await loadCheckpoints();
}

async function loadCheckpoints() {
  const select = $("#checkpoint-select");
  try {
    // the checkpoints, then every run's kept evaluations (ids "<run id>@<step>", time_travel.js)
    state.checkpoints = [...(await getJSON(paths.checkpoints())), ...(await keptEvaluations())];
  } catch (error) {
    banner.show("checkpoints", "error", `Could not list the checkpoints: ${error.message}`, [{ label: "Try again", onClick: loadCheckpoints }]);
    return;
  }
  banner.clear("checkpoints");
  const usable = state.checkpoints.filter((c) => c.status === "ok");
  select.replaceChildren(...checkpointOptions(state.checkpoints));
  select.disabled = usable.length === 0;
  if (!usable.length) {
    select.replaceChildren(el("option", {}, "No checkpoints on this server"));
    banner.show("checkpoints", "warn", "The server has no usable checkpoints. Train one with `pcn train --out checkpoints/<name>` (or start a run on the Monitor page), then reload.");
    return;
  }
  const params = new URLSearchParams(location.search);
  const wanted = params.get("checkpoint");
  const chosen = usable.find((c) => c.id === wanted) ?? usable[0];
  if (wanted && chosen.id !== wanted) banner.show("url", "warn", `The link asks for checkpoint “${wanted}”, which this server does not have; showing “${chosen.id}” instead.`);
  select.value = chosen.id;
  await selectCheckpoint(chosen.id);
  const command = commandFromUrl(params);
  if (command && chosen.id === wanted) {
    fillForm(command);
    // A link opened cold: the socket may not have said hello yet, and a start now would be refused.
    await Promise.race([client.ready(), new Promise((resolve) => setTimeout(resolve, 5000))]);
    run(command);
    reliability.resume(params);
  }
  if (chosen.id === wanted) outcomeMap.resume(params);
  // The 3-D view's way back: ?checkpoint=...&point=N (numbered from 1) runs that front point.
  const point = Number(params.get("point"));
  if (!command && chosen.id === wanted && Number.isInteger(point) && state.front?.points[point - 1]) {
    await Promise.race([client.ready(), new Promise((resolve) => setTimeout(resolve, 5000))]);
    runPoint(point - 1);
  }
}

function commandFromUrl(params) {
  if (!params.has("return") || !params.has("horizon")) return null;
  const speed = params.get("speed");
  if (speed && (speed === "auto" || speed in SPEEDS)) $("#speed").value = speed;
  return {
    desired_return: params.get("return").split(",").map((v) => v.trim()),
    desired_horizon: params.get("horizon"),
    seed: params.has("seed") ? params.get("seed") : "0",
    raw: true,
  };
}

// ----------------------------------------------------------------------------- the checkpoint
async function selectCheckpoint(id) {
  const summary = state.checkpoints.find((c) => c.id === id);
  state.summary = summary;
  state.query = null;
  setViserTarget({ checkpoint: id }); // the header's 3-D view link opens on what Explore shows
  try {
    const [detail, front] = await Promise.all([getJSON(paths.checkpoint(id)), getJSON(paths.front(id))]);
    state.detail = detail;
    state.front = { id, names: front.objective_names, points: front.points, known: front.true_front, refPoint: front.ref_point };
  } catch (error) {
    banner.show("checkpoint", "error", `Could not load checkpoint “${id}”: ${error.message}`);
    return;
  }
  // One message about the chosen checkpoint at a time; a broken one cannot be run at all.
  for (const key of ["checkpoint", "rollout"]) banner.clear(key);
  const usable = state.detail.status === "ok";
  if (!usable) banner.show("checkpoint", "error", `Checkpoint “${id}” cannot be rolled out: ${state.detail.error}`);
  $("#run-button").disabled = !usable;
  renderFacts();
  buildReturnFields();
  episode.configure({ names: state.front.names, envId: summary.env_id, action: state.detail.spaces?.action ?? null });
  $("#result").hidden = true;
  reliability.configure(summary);
  outcomeMap.configure(summary, state.front);
  drawFront();
}

/** "11 on the front · 9 dominated": the one count of a front (distinct non-dominated outcomes). */
export function frontCountText(points) {
  const { onFront, dominated } = frontCounts(points);
  const main = `${onFront} on the front`;
  return dominated ? `${main} · ${dominated} dominated` : main;
}

/** The share of the front's commands its policy delivers (within 5% of each objective's range), and
 * for a front settled on what the policy delivers, the share of the commands it was trained on. */
export function deliveredFact(metrics) {
  const share = metrics?.fidelity;
  if (share === undefined || share === null) return null;
  const before = metrics.buffer_fidelity;
  const text = `${Math.round(share * 100)}% of the front's commands`;
  if (before === undefined || before === null) return ["Delivered", text];
  return ["Delivered", `${text} (settled; ${Math.round(before * 100)}% of the commands it was trained on)`];
}

function renderFacts() {
  const { summary, front } = state;
  const metrics = summary.metrics ?? {};
  const facts = [
    ["Task", envName(summary.env_id)],
    ["Objectives", front.names.join(", ")],
    ["Trained for", fmtSteps(summary.steps)],
    ["Front", frontCountText(front.points)],
  ];
  const evaluation = evaluationFact(summary);
  if (evaluation) facts.push(evaluation);
  if (metrics.hypervolume !== undefined) facts.push(["Hypervolume", fmt(metrics.hypervolume)]);
  if (metrics.hypervolume_ratio !== undefined && metrics.hypervolume_ratio !== null) facts.push(["Vs. best possible", `${Math.round(metrics.hypervolume_ratio * 100)}% of its hypervolume`]);
  const delivered = deliveredFact(metrics);
  if (delivered) facts.push(delivered);
  $("#checkpoint-facts").replaceChildren(...facts.flatMap(([term, value]) => [el("div", { class: "fact" }, el("dt", {}, term), el("dd", {}, value))]));
  $("#env-blurb").textContent = envBlurb(summary.env_id);
}

// ----------------------------------------------------------------------------- the front
function frontPlotIds(dims) {
  if (dims === 2) return [["front-plot", "plot plot-front"]];
  if (dims === 3) return [["front-3d", "plot plot-front-3d"], ["front-projections", "plot plot-projections"]];
  return [["front-parallel", "plot plot-parallel"], ["front-splom", "plot plot-splom"]];
}

const FRONT_HINTS = {
  2: "Click a dot to watch the policy go for that outcome, or click anywhere else to ask for that trade-off. Drag to zoom; double-click to zoom out.",
  3: "Click a dot (in 3-D or in a flat view below) to watch the policy go for it. Drag the 3-D view to turn it.",
  many: "Each line crosses the objectives at the return one policy outcome reached (drag along an axis to filter). Click a dot in the grid below to watch the policy go for it.",
};

function drawFront() {
  const { front, query } = state;
  const host = $("#front-plots");
  const dims = front.names.length;
  const wanted = frontPlotIds(dims);
  if (host.dataset.layout !== String(dims) || host.dataset.checkpoint !== front.id) {
    for (const node of host.querySelectorAll(".js-plotly-plot")) Plotly.purge(node);
    host.replaceChildren(...wanted.map(([id, cls]) => el("div", { id, class: cls })));
    host.dataset.layout = String(dims);
    host.dataset.checkpoint = front.id;
    wired = new WeakSet();
  }
  host.dataset.frontPoints = String(front.points.length);
  $("#front-empty").hidden = front.points.length > 0;
  $("#front-count").hidden = false;
  $("#front-count").textContent = frontCountText(front.points);
  $("#front-count").dataset.onFront = String(frontCounts(front.points).onFront);
  $("#front-hint").textContent = FRONT_HINTS[dims] ?? FRONT_HINTS.many;
  const uirevision = front.id;
  const shown = query && query.checkpoint === front.id ? query : null;
  renderFrontLegend(dims, Boolean(shown));
  const earlier = queries.entries.filter((h) => h.checkpoint === front.id && h !== shown?.entry).slice(-30);
  const figures = [];
  if (dims === 2) figures.push(["front-plot", front2D(front, { query: shown, history: earlier, uirevision })]);
  else if (dims === 3) figures.push(["front-3d", front3D(front, { query: shown, uirevision })], ["front-projections", projections(front, { query: shown, uirevision })]);
  else figures.push(["front-parallel", parallel(front, { query: shown, uirevision, ranges: parallelRanges(front, shown), narrow: host.clientWidth < 640 })], ["front-splom", scatterMatrix(front, { query: shown, uirevision })]);
  reliability?.decorate(figures, front.id);
  outcomeMap?.decorate(figures, front.id);
  renderPointsTable();
  return Promise.all(figures.map(([id, figure]) => draw($(`#${id}`), figure).then((node) => {
    wireFrontClicks(node, dims);
    describePlot(node, dims);
    // On a touch screen nothing ever "leaves" the plot: a redraw must not bring the tooltip back.
    if (matchMedia("(hover: none)").matches) Plotly.Fx.unhover(node);
  })));
}

/** The plot for screen readers is one labelled figure (the table below has the points); its toolbar
 * stays usable by mouse but out of the Tab order, which reaches the table's Run buttons instead. */
function describePlot(node, dims) {
  const { onFront, dominated } = frontCounts(state.front.points);
  node.setAttribute("role", "figure");
  node.setAttribute("aria-label", `The front, ${dims} objectives (${state.front.names.join(", ")}): ${onFront} outcome${onFront === 1 ? "" : "s"} on the front${dominated ? `, ${dominated} dominated` : ""}. The table of points below lists them and runs them.`);
  for (const button of node.querySelectorAll(".modebar-btn")) button.setAttribute("tabindex", "-1");
  for (const svg of node.querySelectorAll("svg.main-svg")) svg.setAttribute("aria-hidden", "true");
}

/** Every front point in a table: its outcome, its steps, whether another dominates it, a Run button. */
function renderPointsTable() {
  const { front } = state;
  const table = $("#points-table");
  if (!table) return;
  const head = el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Point"), ...front.names.map((name) => el("th", { scope: "col", class: "num" }, name)), el("th", { scope: "col", class: "num" }, "Steps"), el("th", { scope: "col" }, "On the front"), el("th", { scope: "col" }, el("span", { class: "sr-only" }, "Action"))));
  const rows = front.points.map((p, i) =>
    el(
      "tr",
      { class: p.dominated ? "dominated" : "" },
      el("th", { scope: "row", dataset: { label: "Point" } }, String(i + 1)),
      ...front.names.map((name, k) => el("td", { class: "num", dataset: { label: name } }, fmt(p.achieved_return[k], 4))),
      el("td", { class: "num", dataset: { label: "Steps" } }, fmt(p.length)),
      el("td", { dataset: { label: "On the front" } }, p.dominated ? "no: dominated" : "yes"),
      el("td", {}, el("button", { class: "btn btn-small", type: "button", "aria-label": `Run point ${i + 1}`, onclick: () => runPoint(i) }, "Run")),
    ),
  );
  table.replaceChildren(el("caption", {}, `${front.points.length} point${front.points.length === 1 ? "" : "s"}: what each reached; Run rolls out its command.`), head, el("tbody", {}, rows));
}

/** Parallel coordinates have no legend of their own: say what the line colours mean. */
function renderFrontLegend(dims, withQuery) {
  let legend = $("#front-legend");
  if (dims < 4) {
    legend?.remove();
    return;
  }
  if (!legend) {
    legend = el("div", { id: "front-legend", class: "html-legend" });
    $("#front-parallel").before(legend);
  }
  const key = (colour, text) => el("span", { class: "legend-item" }, el("span", { class: "legend-line", style: `background:${colour}` }), text);
  legend.replaceChildren(
    key(COLORS.front, "what the policy learned (front)"),
    ...(withQuery ? [key(COLORS.desired, "you asked for"), key(COLORS.achieved, "the policy achieved")] : []),
  );
}

/** Axis ranges of the parallel plot that include the front, the reference point's side and the query. */
function parallelRanges(front, query) {
  const rows = front.points.map((p) => p.achieved_return);
  if (query) rows.push(query.desired_return, ...(query.achieved_return ? [query.achieved_return] : []));
  return front.names.map((_, k) => {
    const values = rows.map((r) => r[k]).filter((v) => v !== null && Number.isFinite(v));
    if (!values.length) return undefined;
    let low = Math.min(...values);
    let high = Math.max(...values);
    if (high - low < 1e-9) {
      low -= 1;
      high += 1;
    }
    const pad = (high - low) * 0.05;
    return [low - pad, high + pad];
  });
}

let wired = new WeakSet();
function wireFrontClicks(node, dims) {
  if (wired.has(node)) return;
  wired.add(node);
  node.on("plotly_click", (event) => onFrontClick(event, node, dims));
}
// Plotly's click carries the press (mousedown); a click is made on release. The release's time,
// taken before Plotly handles it (on the cover Plotly lays over the page while the button is
// down, hence the window), is when the person's wait begins.
let lastRelease = null;
window.addEventListener("pointerup", (event) => (lastRelease = event.timeStamp), true);

function onFrontClick(event, node, dims) {
  // A tap has no "mouse leaves": without this the tooltip stays over the plot after it.
  // (Plotly hands over the mouseup, a MouseEvent without pointerType: Chrome says by
  // sourceCapabilities whether touch made it. A mouse click keeps its tooltip, and spares the page
  // a redraw between the click and the first step.)
  const pointer = event.event;
  const touch = pointer?.pointerType ? pointer.pointerType !== "mouse" : pointer?.sourceCapabilities?.firesTouchEvents !== false;
  if (touch || matchMedia("(hover: none)").matches) setTimeout(() => Plotly.Fx.unhover(node), 0);
  // The release's own time (the press's where none was seen), so the latency measured includes
  // Plotly's click handling.
  performance.clearMarks();
  const pressed = event.event?.timeStamp;
  const clickedAt = lastRelease !== null && pressed !== undefined && lastRelease >= pressed ? lastRelease : pressed;
  performance.mark("pcn:click", clickedAt ? { startTime: clickedAt } : undefined);
  let point = (event.points ?? []).find((p) => p.data?.meta === "front");
  // The last result's star (or an earlier query's ring) may sit on a dot: a click there means the dot.
  if (!point && dims === 2) point = frontPointUnder(event, node);
  if (point) {
    const index = point.customdata ?? point.pointIndex ?? point.pointNumber;
    const pointIndex = Array.isArray(index) ? index[0] : index;
    runPoint(pointIndex);
    return;
  }
  // Empty space on a 2-D front: ask for the return under the pointer, with the horizon of the
  // front point nearest to it (the policy learned which horizons go with which returns).
  if (dims !== 2 || node.id !== "front-plot" || (event.points ?? []).length) return;
  const x = event.xvals?.[0];
  const y = event.yvals?.[0];
  if (!Number.isFinite(x) || !Number.isFinite(y)) return;
  const desired = [round(x, true), round(y, true)];
  const command = { desired_return: desired, desired_horizon: nearestHorizon(desired), seed: readSeedForClick() };
  fillForm(command);
  run(command);
}

/** The front dot drawn where another marker was clicked (within a few pixels), as a Plotly point. */
function frontPointUnder(event, node) {
  const clicked = (event.points ?? [])[0];
  const trace = node._fullData?.find((t) => t.meta === "front");
  const layout = node._fullLayout;
  if (!clicked || !trace || !layout?.xaxis) return null;
  const px = layout.xaxis.l2p(clicked.x);
  const py = layout.yaxis.l2p(clicked.y);
  let best = null;
  let bestDistance = 6; // pixels
  trace.x.forEach((x, i) => {
    const distance = Math.hypot(layout.xaxis.l2p(x) - px, layout.yaxis.l2p(trace.y[i]) - py);
    if (distance < bestDistance) [best, bestDistance] = [i, distance];
  });
  return best === null ? null : { customdata: best };
}

/** A command from the outcome map or the constraints: a front point's own (judged against the dot) or a cell's. */
function playFromMap(command) {
  if (command.pointIndex !== undefined) runPoint(command.pointIndex);
  else {
    fillForm(command);
    run(command);
  }
  $("#episode").scrollIntoView({ behavior: "smooth", block: "nearest" });
}

/** Roll out front point `index`'s own command: the page then says whether the dot was reproduced. */
export function runPoint(index) {
  const target = state.front?.points[index];
  if (!target) return;
  const point = { index, achieved_return: target.achieved_return, length: target.length ?? null };
  const command = { desired_return: target.desired_return, desired_horizon: Math.round(target.desired_horizon), seed: readSeedForClick(), point };
  fillForm(command);
  run(command);
}

/** A value for the form: precise enough to be the same command, short enough to read. */
function round(value, coarse = false) {
  const magnitude = Math.abs(value);
  const digits = (magnitude >= 100 ? 2 : magnitude >= 1 ? 3 : 4) - (coarse ? 1 : 0);
  return Number(value.toFixed(digits));
}

function nearestHorizon(desired) {
  const best = nearestPoint(desired);
  return best ? Math.max(1, Math.round(best.desired_horizon)) : 10;
}

/** The front point whose outcome is nearest to `desired` (objectives scaled by their spread). */
function nearestPoint(desired) {
  const points = state.front.points;
  if (!points.length) return null;
  const spans = desired.map((_, k) => {
    const values = points.map((p) => p.achieved_return[k]);
    return Math.max(...values) - Math.min(...values) || 1;
  });
  let best = points[0];
  let bestDistance = Infinity;
  for (const p of points) {
    const distance = desired.reduce((sum, v, k) => sum + ((v - p.achieved_return[k]) / spans[k]) ** 2, 0);
    if (distance < bestDistance) [best, bestDistance] = [p, distance];
  }
  return best;
}

function readSeedForClick() {
  const text = $("#seed").value.trim();
  if (text === "") return null;
  const seed = Number(text);
  return Number.isInteger(seed) && seed >= 0 && seed <= state.maxSeed ? seed : 0;
}

// ----------------------------------------------------------------------------- the form
function buildReturnFields() {
  const names = state.front.names;
  const maxReturn = state.summary.max_return ?? [];
  const points = state.front.points;
  const legend = el("legend", {}, "Desired return");
  const fields = names.map((name, k) => {
    const values = points.map((p) => p.achieved_return[k]).filter(Number.isFinite);
    const range = values.length ? `front: ${fmt(Math.min(...values))} to ${fmt(Math.max(...values))}` : "";
    const hint = [objectiveHint(name), range].filter(Boolean).join(" · ");
    return el(
      "div",
      { class: "field", dataset: { field: `return-${k}` } },
      el("label", { for: `return-${k}` }, name),
      el("input", { id: `return-${k}`, name: `return-${k}`, inputmode: "decimal", "aria-describedby": `return-${k}-hint return-${k}-error`, dataset: { max: maxReturn[k] ?? "" } }),
      el("p", { id: `return-${k}-hint`, class: "field-hint" }, hint),
      el("p", { id: `return-${k}-error`, class: "field-error", "aria-live": "polite" }),
    );
  });
  $("#return-fields").replaceChildren(legend, ...fields);
  // Pre-fill with an outcome on the front (a non-dominated one, from the middle), not with the
  // command it was evaluated with: commands can lie far outside the front the hints describe.
  const onFront = points.filter((p) => !p.dominated);
  const first = (onFront.length ? onFront : points)[Math.floor((onFront.length || points.length) / 2)];
  if (first) fillForm({ desired_return: first.achieved_return, desired_horizon: Math.max(1, Math.round(first.length ?? first.desired_horizon)), seed: $("#seed").value });
  state.touched = false;
  clearErrors();
}

function fillForm(command) {
  command.desired_return.forEach((value, k) => {
    const input = $(`#return-${k}`);
    if (input) input.value = typeof value === "number" ? String(round(value)) : value;
  });
  $("#horizon").value = String(command.desired_horizon);
  $("#seed").value = command.seed === null || command.seed === undefined ? "" : String(command.seed);
}

const NUMBER = /^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$/;

function parseNumber(text) {
  const clean = String(text).trim().replace(/[−–]/g, "-");
  if (clean === "") return { error: "Enter a number." };
  if (!NUMBER.test(clean)) return { error: `“${text}” is not a number.` };
  const value = Number(clean);
  const limit = state.maxAbsReturn;
  if (!Number.isFinite(value) || Math.abs(value) > limit) {
    const shown = limit.toExponential(0).replace("+", ""); // 1e9
    return { error: `Too large: use a value between −${shown} and ${shown}.` };
  }
  return { value };
}

/** Read and check the form: {command} when it is valid, else {errors: {fieldId: message}}. */
function readForm() {
  const names = state.front?.names ?? [];
  const errors = {};
  const warnings = {};
  const desired = names.map((name, k) => {
    const input = $(`#return-${k}`);
    const { value, error } = parseNumber(input.value);
    if (error) errors[`return-${k}`] = error;
    const cap = Number(input.dataset.max);
    if (!error && input.dataset.max !== "" && Number.isFinite(cap) && value > cap + 1e-9) {
      warnings[`return-${k}`] = `Above ${fmt(cap)}, the most this policy was trained to ask for: it will aim for ${fmt(cap)}.`;
    }
    return value;
  });
  const horizonText = $("#horizon").value.trim();
  const horizon = Number(horizonText);
  if (horizonText === "") errors.horizon = "Enter how many steps the policy may take.";
  else if (Number.isFinite(horizon) && horizon < 1) errors.horizon = "At least 1 step: the policy needs one step to act.";
  else if (!/^\d+$/.test(horizonText) || !Number.isInteger(horizon)) errors.horizon = `“${horizonText}” is not a whole number of steps; use one like 10.`;
  else if (horizon > state.maxHorizon) errors.horizon = `At most ${state.maxHorizon} steps on this server.`;
  const seedText = $("#seed").value.trim();
  let seed = null;
  if (seedText !== "") {
    seed = Number(seedText);
    if (!/^\d+$/.test(seedText) || !Number.isInteger(seed) || seed > state.maxSeed) errors.seed = `A whole number from 0 to ${state.maxSeed}, or empty for random.`;
  }
  if (Object.keys(errors).length) return { errors, warnings };
  return { command: { desired_return: desired, desired_horizon: horizon, seed }, warnings };
}

function clearErrors() {
  for (const node of document.querySelectorAll("#command-form .field-error")) node.textContent = "";
  for (const node of document.querySelectorAll("#command-form [aria-invalid]")) node.removeAttribute("aria-invalid");
  for (const node of document.querySelectorAll("#command-form .field")) node.classList.remove("has-error", "has-warning");
  $("#form-error").textContent = "";
}

function showErrors(errors, warnings = {}) {
  clearErrors();
  for (const [id, message] of Object.entries({ ...warnings, ...errors })) {
    const input = $(`#${id}`);
    const field = input?.closest(".field");
    const isError = id in errors;
    field?.classList.add(isError ? "has-error" : "has-warning");
    if (isError) input?.setAttribute("aria-invalid", "true");
    const target = $(`#${id}-error`);
    if (target) target.textContent = message;
  }
}

function validateLive() {
  if (!state.touched || !state.front) return;
  const { errors = {}, warnings } = readForm();
  showErrors(errors, warnings);
}

function wireForm() {
  $("#checkpoint-select").addEventListener("change", async (event) => {
    endRollout();
    await selectCheckpoint(event.target.value);
    updateUrl(null);
  });
  $("#command-form").addEventListener("submit", (event) => {
    event.preventDefault();
    state.touched = true;
    const { command, errors, warnings } = readForm();
    if (!command) {
      showErrors(errors, warnings);
      $("#form-error").textContent = "Fix the highlighted fields to run the episode.";
      $("#command-form [aria-invalid]")?.focus();
      return;
    }
    showErrors({}, warnings);
    run(command);
  });
  $("#command-form").addEventListener("input", (event) => {
    if (event.target.matches("input[type=checkbox]")) return;
    state.touched = true;
    validateLive();
  });
  $("#stop-button").addEventListener("click", () => client.stop());
  $("#copy-link").addEventListener("click", copyLink);
  $("#side-by-side-link").addEventListener("click", (event) => (event.currentTarget.href = sideBySideLink()));
  $("#export-csv").addEventListener("click", () => queries.exportCsv());
  $("#export-json").addEventListener("click", () => queries.exportJson());
  $("#clear-history").addEventListener("click", () => {
    const removed = queries.clear();
    if (state.front) drawFront();
    banner.show("history", "info", `Cleared ${removed.length} quer${removed.length === 1 ? "y" : "ies"} from this browser.`, [
      {
        label: "Undo",
        onClick: () => {
          queries.restore(removed);
          banner.clear("history");
          if (state.front) drawFront();
        },
      },
    ]);
  });
}

/** The side-by-side page with the form's command and this checkpoint's last two other queries. */
function sideBySideLink() {
  const id = state.summary?.id;
  if (!id) return "/side_by_side.html";
  const key = (c) => `${c.desired_return.map(Number).join(",")}:${c.desired_horizon}:${c.seed}`;
  const commands = [readForm().command, ...queries.entries.filter((h) => h.checkpoint === id).reverse()].filter(Boolean);
  const distinct = commands.filter((c, i) => commands.findIndex((d) => key(d) === key(c)) === i);
  return sideBySideUrl(id, distinct.slice(0, 3));
}

async function copyLink() {
  const { command } = readForm();
  await copyText(command ? shareUrl(state.summary?.id, command) : location.href);
}

/** Copy a link to the clipboard (or show it to copy by hand where the clipboard is not allowed). */
async function copyText(url, button = null) {
  try {
    await navigator.clipboard.writeText(url);
    banner.show("copied", "ok", "Link copied: opening it runs this query again.");
    if (button) {
      button.textContent = "Copied ✓";
      setTimeout(() => (button.textContent = "Copy link"), 2000);
    }
  } catch {
    banner.show("copied", "info", el("span", {}, "Copy this link: ", el("code", { class: "link-text" }, url)));
  }
  setTimeout(() => banner.clear("copied"), 4000);
}

export function shareUrl(checkpoint, command, speed = $("#speed")?.value) {
  const params = new URLSearchParams();
  params.set("checkpoint", checkpoint);
  params.set("return", command.desired_return.map((v) => String(v)).join(","));
  params.set("horizon", String(command.desired_horizon));
  params.set("seed", command.seed === null || command.seed === undefined ? "" : String(command.seed));
  if (speed && speed !== "auto") params.set("speed", speed);
  for (const [key, value] of reliability?.params(command) ?? []) params.append(key, value);
  for (const [key, value] of outcomeMap?.params(checkpoint) ?? []) params.append(key, value);
  return `${location.origin}${location.pathname}?${params}`;
}

function updateUrl(command) {
  const url = command ? shareUrl(state.summary.id, command) : `${location.pathname}?checkpoint=${encodeURIComponent(state.summary.id)}`;
  window.history.replaceState(null, "", url);
}

// ----------------------------------------------------------------------------- running
/** Steps a second: "Easy to follow" shows an episode of the expected length in about five seconds. */
function paceFor(expectedSteps) {
  const speed = $("#speed").value;
  if (speed in SPEEDS) return SPEEDS[speed];
  return Math.min(60, Math.max(3, Math.round(expectedSteps / 5)));
}

async function run(command) {
  if (!state.front) return;
  if (command.raw) {
    // From a URL: validate like typed input, so a bad link shows its errors inline.
    state.touched = true;
    const wanted = state.front.names.length;
    if (command.desired_return.length !== wanted) {
      const given = command.desired_return.length;
      $("#form-error").textContent = `The link gives ${given === 1 ? "one desired-return value" : `${given} desired-return values`}, but this checkpoint has ${wanted} objectives (${state.front.names.join(", ")}): it needs one value for each, separated by commas.`;
      return;
    }
    const checked = readForm();
    if (!checked.command) {
      showErrors(checked.errors, checked.warnings);
      $("#form-error").textContent = "The link's command is not valid for this checkpoint; fix the highlighted fields.";
      return;
    }
    command = checked.command;
  }
  const names = state.front.names;
  if (command.desired_return.length !== names.length) {
    $("#form-error").textContent = `This checkpoint needs ${names.length} desired-return values (${names.join(", ")}).`;
    return;
  }
  $("#form-error").textContent = "";
  banner.clear("rollout");
  state.shown = 0; // whatever the previous rollout still sends is not this episode's
  // A random seed is drawn here, so the episode can be shown, linked and exported with it.
  const seedDrawn = command.seed === null || command.seed === undefined;
  if (seedDrawn) command = { ...command, seed: randomSeed() };
  // Offline, nothing is queued: a Run pressed now must not fire by itself once the server is back.
  if (!(client.hello && client.socket?.readyState === WebSocket.OPEN)) {
    setRunning(false);
    episode.setStatus("error", "Not connected");
    state.notConnectedShown = true;
    banner.show("rollout", "error", "Not connected to the server, so the episode was not started. Press Run again once the header says the server is online.", [
      { label: "Reconnect now", onClick: () => client.retryNow() },
    ]);
    return;
  }
  const checkpoint = state.summary.id;
  const fps = paceFor(expectedLength(command));
  const desired = command.desired_return.map(Number);
  state.pending = { ...command, checkpoint, fps };
  state.query = { checkpoint, desired_return: desired, desired_horizon: command.desired_horizon, seed: command.seed, seedDrawn, point: command.point ?? null, achieved_return: null };
  // The start goes out first, synchronously: everything drawn below (the episode panel, the front
  // with the query marked) would otherwise stand between the click and the first step.
  try {
    client.send("start", { checkpoint, desired_return: desired, desired_horizon: command.desired_horizon, seed: command.seed, frames: $("#video").checked, frame_every: 1, frame_fps: 30, fps });
  } catch (error) {
    setRunning(false);
    banner.show("rollout", "error", `Could not start the episode: ${error.message}`);
    return;
  }
  performance.mark("pcn:start-sent");
  state.sent += 1;
  state.shown = state.sent;
  $("#episode").dataset.fps = fps === null ? "" : String(fps);
  episode.start({ desired, horizon: command.desired_horizon, fps });
  setRunning(true, "Running…");
  $("#result").hidden = true;
  // What the person does not wait for waits until the first step is on screen: the front's redraw
  // (Plotly, tens of milliseconds), the share link in the address bar (a same-document navigation,
  // 5-15 ms of the renderer's main thread here) and the 3-D view's link.
  const sent = state.sent;
  episode.afterFirstPaint(() => {
    if (sent === state.sent) {
      updateUrl(command);
      setViserTarget({ checkpoint, point: command.point ? command.point.index + 1 : null });
    }
    drawFront();
  });
  performance.mark("pcn:run-end");
}

/** How long the episode will probably run: a clicked dot's own length, else the nearest dot's. */
function expectedLength(command) {
  const known = command.point?.length ?? nearestPoint(command.desired_return.map(Number))?.length;
  return Math.max(command.desired_horizon, Number.isFinite(known) ? known : 0);
}

function randomSeed() {
  const values = new Uint32Array(1);
  crypto.getRandomValues(values);
  return values[0] % (state.maxSeed + 1);
}

function setRunning(running, text) {
  $("#run-button").textContent = running ? "Run again" : "Run episode";
  $("#stop-button").disabled = !running;
  if (text) episode.setStatus(running ? "running" : "idle", text);
}

function wireClient() {
  client.on("state", ({ state: socketState, delay }) => {
    // One message while the server is away (the header's health check uses the same key), and
    // the header says so at once instead of at its next poll.
    if (socketState === "reconnecting" && delay !== undefined) {
      const seconds = Math.max(1, Math.round(delay / 1000));
      const cut = state.lostEpisode ? " during the episode, so it was cut short" : "";
      serverUnreachable(`The connection to the server dropped${cut}. Reconnecting in ${seconds} s… (nothing runs until it is back; then press Run again)`, [{ label: "Retry now", onClick: () => client.retryNow() }]);
    } else if (socketState === "open") {
      // A new socket: whatever the old one had open is gone with it.
      state.sent = state.ended = state.shown = 0;
      const cut = state.lostEpisode && state.pending;
      state.lostEpisode = false;
      if (state.notConnectedShown) {
        state.notConnectedShown = false;
        banner.clear("rollout");
        episode.setStatus("idle", "Not started");
      }
      if (cut) {
        banner.show("server-down", "ok", "Reconnected to the server. The episode that was cut short can run again.", [{ label: "Run again", onClick: () => state.pending && run(state.pending) }]);
      } else if ($('#banner [data-key="server-down"]')) {
        banner.show("server-down", "ok", "Reconnected to the server.");
        setTimeout(() => banner.clear("server-down"), 2500);
      }
      checkHealthNow();
    }
  });
  client.on("hello", (hello) => {
    state.maxHorizon = hello.limits.max_horizon;
    state.maxSeed = hello.limits.max_seed ?? MAX_SEED;
    state.maxAbsReturn = hello.limits.max_abs_return ?? state.maxAbsReturn;
    if (hello.protocol_version !== PROTOCOL.version) {
      banner.show("protocol", "error", `The server speaks rollout protocol version ${hello.protocol_version}, this page version ${PROTOCOL.version}. Reload the page (the server may have been upgraded).`, [{ label: "Reload", onClick: () => location.reload() }]);
    }
  });
  client.on("step", (step) => {
    if (isShown()) episode.step(step);
  });
  client.on("frame", (frame) => {
    if (isShown()) episode.frame(frame);
  });
  client.on("done", (done) => {
    if (endOfRollout()) finish(done);
  });
  client.on("error", (error) => {
    // protocol_mismatch is the page's own finding about a message, not the end of a rollout.
    if (error.code === "protocol_mismatch" || endOfRollout()) onServerError(error);
  });
  client.on("lost", () => {
    setRunning(false);
    episode.setStatus("error", "Connection lost");
    state.lostEpisode = true; // said in the one server-down message that follows
  });
}

/** Whether the messages arriving now are the episode the page shows. */
function isShown() {
  return state.shown !== 0 && state.ended + 1 === state.shown;
}

/** A done or error arrived: it ends the oldest rollout still open. True if that is the shown one. */
function endOfRollout() {
  const shown = isShown();
  if (state.ended < state.sent) state.ended += 1;
  return shown || state.sent === 0;
}

/** Stop the running rollout on the server and forget it on the page (switching checkpoint). */
function endRollout() {
  // client.running turns false at any "done", also that of a rollout a newer start replaced, so
  // the page's own count decides whether one is still open.
  if (state.sent > state.ended || client.running) client.stop();
  state.shown = 0;
  state.pending = null;
  setRunning(false);
}

function finish(done) {
  setRunning(false);
  state.busyRetries = 0;
  const query = state.query;
  if (!query) return;
  Object.assign(query, { achieved_return: done.achieved_return, length: done.length, reason: done.reason, seed: done.seed });
  episode.done(done);
  renderResult(done);
  outcomeMap.episodeDone(done);
  query.entry = queries.add({
    checkpoint: done.checkpoint,
    env_id: state.summary.env_id,
    objective_names: state.front.names,
    desired_return: done.desired_return,
    desired_horizon: done.desired_horizon,
    seed: done.seed,
    achieved_return: done.achieved_return,
    length: done.length,
    reason: done.reason,
    seed_drawn: query.seedDrawn,
    point_index: query.point?.index ?? null,
  });
  drawFront();
}

const REASONS = {
  terminated: "the episode ended",
  truncated: "it hit the time limit",
  stopped: "you stopped it",
};

/** How close still counts as the same: 1% of the objective's spread on the front. */
function tolerance(k, value) {
  const values = state.front.points.map((p) => p.achieved_return[k]).filter(Number.isFinite);
  const spread = values.length ? Math.max(...values) - Math.min(...values) : 0;
  return 0.01 * Math.max(spread, Math.abs(value), 1e-6);
}

/**
 * What the episode is judged against. A click on a dot asks "show me this outcome": the dot's own
 * return, with the command it was evaluated with as a detail. A typed command (or a click on empty
 * space) is judged against what was asked, capped where the policy caps it (its max_return).
 */
function reference(query, done) {
  if (query.point) {
    return { kind: "point", values: query.point.achieved_return, label: `Front point ${query.point.index + 1}`, length: query.point.length };
  }
  const caps = state.summary?.max_return ?? [];
  const values = done.desired_return.map((v, k) => (Number.isFinite(caps[k]) ? Math.min(v, caps[k]) : v));
  const capped = done.desired_return.map((v, k) => (values[k] < v ? k : -1)).filter((k) => k >= 0);
  return { kind: "command", values, label: "Asked", length: done.desired_horizon, capped };
}

function renderResult(done) {
  const names = state.front.names;
  const ref = reference(state.query, done);
  const gaps = names.map((_, k) => done.achieved_return[k] - ref.values[k]);
  const even = names.map((_, k) => Math.abs(gaps[k]) < tolerance(k, ref.values[k]));
  const rows = names.map((name, k) =>
    el(
      "tr",
      { class: `gap-${even[k] ? "even" : gaps[k] > 0 ? "over" : "under"}` },
      el("th", { scope: "row" }, name),
      el("td", { class: "reference-cell" }, fmt(ref.values[k], 4)),
      el("td", { class: "achieved-cell" }, fmt(done.achieved_return[k], 4)),
      el("td", { class: "gap-cell" }, fmtSigned(gaps[k])),
    ),
  );
  const refSteps = ref.length ?? done.desired_horizon;
  rows.push(
    el("tr", { class: "steps-row" }, el("th", { scope: "row" }, "steps"), el("td", { class: "reference-cell" }, fmt(refSteps)), el("td", { class: "achieved-cell" }, fmt(done.length)), el("td", { class: "gap-cell" }, fmtSigned(done.length - refSteps))),
  );
  const distance = Math.hypot(...gaps);
  const steps = `${done.length} step${done.length === 1 ? "" : "s"}`;
  const seedText = state.query.seedDrawn ? `seed ${done.seed}, drawn at random` : `seed ${done.seed}`;
  let summary;
  if (done.reason === "stopped") summary = `Stopped after ${steps}.`;
  else if (ref.kind === "point") {
    const off = names.filter((_, k) => !even[k]);
    summary = off.length === 0
      ? `Reproduced ${ref.label.toLowerCase()}: the episode reached the dot's return (to within 1%) in ${steps} (${REASONS[done.reason]}; ${seedText}).`
      : `Did not reproduce ${ref.label.toLowerCase()}: off by ${off.map((name) => `${fmtSigned(gaps[names.indexOf(name)])} on ${name}`).join(" and ")} (${steps}, ${REASONS[done.reason]}; ${seedText}).`;
  } else {
    const under = names.filter((_, k) => !even[k] && gaps[k] < 0);
    summary = under.length === 0
      ? `The policy got what it was asked for (to within 1%), in ${steps} (${REASONS[done.reason]}; ${seedText}).`
      : `The policy fell short on ${under.join(" and ")}; it took ${steps} (${REASONS[done.reason]}; ${seedText}).`;
  }
  const details = [];
  if (ref.kind === "point") {
    const pairs = names.map((name, k) => `${name} ${fmt(done.desired_return[k], 4)}`).join(", ");
    details.push(el("p", { class: "result-command" }, `Command used (the one this dot was evaluated with): ${pairs} in ${fmt(done.desired_horizon)} steps.`));
  }
  if (ref.capped?.length) {
    const typed = ref.capped.map((k) => `${names[k]} ${fmt(done.desired_return[k])} (the most it was trained to ask for is ${fmt(ref.values[k])})`).join(", ");
    details.push(el("p", { class: "result-command" }, `Compared with the capped command: you typed ${typed}.`));
  }
  const node = $("#result");
  node.replaceChildren(
    el("h3", {}, ref.kind === "point" ? "The dot vs. this episode" : "Asked for vs. achieved"),
    el("p", { class: "result-summary" }, summary),
    el(
      "table",
      { class: "result-table" },
      el("thead", {}, el("tr", {}, el("th", {}, ""), el("th", {}, ref.kind === "point" ? "Dot" : "Asked"), el("th", {}, "Achieved"), el("th", {}, ref.kind === "point" ? "Off by" : "Gap"))),
      el("tbody", {}, rows),
    ),
    ...details,
    el("p", { class: "result-distance" }, `Overall gap, all objectives together (straight-line distance): ${fmt(distance)}`),
    el("p", { class: "result-distance" }, el("span", { class: "arrow-key", style: `color:${COLORS.achieved}` }, "➜ "), "On the front, the arrow runs from what you asked for to what the policy achieved."),
  );
  node.dataset.achieved = JSON.stringify(done.achieved_return);
  node.dataset.desired = JSON.stringify(done.desired_return);
  node.dataset.reference = JSON.stringify(ref.values);
  node.dataset.compared = ref.kind;
  node.dataset.reproduced = String(even.every(Boolean));
  node.dataset.length = String(done.length);
  node.dataset.seed = done.seed === null ? "" : String(done.seed);
  node.hidden = false;
}

function onServerError(error) {
  const text = ERROR_TEXT[error.code] ?? "The server reported a problem.";
  if (error.code === "invalid_command" || error.code === "invalid_message") {
    setRunning(false);
    episode.setStatus("error", "Not started");
    $("#form-error").textContent = `${text} ${error.message}`;
    return;
  }
  if (error.code === "busy") {
    if (state.pending && state.busyRetries < BUSY_RETRIES) {
      state.busyRetries += 1;
      episode.setStatus("waiting", "Waiting for a free slot…");
      banner.show("rollout", "warn", `${text} Trying again in 2 s (attempt ${state.busyRetries} of ${BUSY_RETRIES})…`);
      setTimeout(() => state.pending && run(state.pending), 2000);
      return;
    }
    state.busyRetries = 0;
    setRunning(false);
    episode.setStatus("error", "Server busy");
    banner.show("rollout", "error", `${text} Other episodes are still running; try again in a moment.`, [{ label: "Try again", onClick: () => state.pending && run(state.pending) }]);
    return;
  }
  if (error.code === "unauthorized") {
    setRunning(false);
    episode.setStatus("error", "Not allowed");
    askForToken();
    return;
  }
  setRunning(false);
  episode.setStatus("error", "Failed");
  const actions = error.code === "not_found" ? [{ label: "Reload checkpoints", onClick: loadCheckpoints }] : [];
  banner.show("rollout", "error", `${text} ${error.message}`, actions);
}

function askForToken() {
  const input = el("input", { type: "password", class: "token-input", placeholder: "access token", "aria-label": "Access token" });
  const save = () => {
    setToken(input.value.trim());
    location.reload();
  };
  banner.show("token", "error", el("span", {}, "This server requires an access token (the one `pcn serve --token` was started with). ", input), [{ label: "Save and reload", onClick: save }]);
}

async function rerun(entry) {
  if (entry.checkpoint !== state.summary?.id) {
    if (!state.checkpoints.some((c) => c.id === entry.checkpoint && c.status === "ok")) {
      banner.show("rollout", "error", `Checkpoint “${entry.checkpoint}” is not on this server any more.`);
      return;
    }
    $("#checkpoint-select").value = entry.checkpoint;
    await selectCheckpoint(entry.checkpoint);
  }
  const command = { desired_return: entry.desired_return, desired_horizon: entry.desired_horizon, seed: entry.seed };
  fillForm(command);
  window.scrollTo({ top: 0, behavior: "smooth" });
  run(command);
}

queries.shareUrl = (entry) => shareUrl(entry.checkpoint, entry);
queries.onCopyLink = (url, button) => copyText(url, button);

main().catch((error) => {
  banner.show("fatal", "error", `The page failed to start: ${error instanceof ApiError ? error.detail : error.message}`);
});
