// Side by side: two or three trade-offs of one checkpoint played on one clock. Each is rolled out
// over the rollout websocket (the same `start` Explore sends, frames included), one after another
// on one socket so the page holds one rollout slot; once all have arrived, one play/pause/scrub
// control moves every video, scoreboard cell and chart cursor to the same step. The state
// (checkpoint, trade-offs, the paused step) is in the URL (frontend/trade_offs.js).

import { ApiError, getJSON, paths, token } from "./api.js";
import { axis, baseLayout, COLORS, draw, grid } from "./plots.js";
import { ERROR_TEXT, RolloutClient, defaultSocketUrl } from "./protocol.js";
import { MAX_TRADE_OFFS, decodeTradeOff, sideBySideUrl } from "./trade_offs.js";
import { $, actionNames, banner, el, envName, fmt, renderHeader } from "./ui.js";

const LANE_COLOURS = ["#4338ca", "#0d9488", "#db2777"];
const LANE_NAMES = ["A", "B", "C"];
const FRAMES_PER_LANE = 240; // frames asked for per episode (every n-th step), enough to look smooth
// MuJoCo renders on the CPU here (EGL): 0.05-0.4 s a frame, so its episodes get fewer frames.
const SLOW_RENDER = /^mo-(hopper|halfcheetah|swimmer|walker2d|ant|humanoid|reacher)/;
const FRAMES_PER_SLOW_LANE = 60;
const BUSY_RETRIES = 4;
const CURSOR_INTERVAL_MS = 90;

const state = {
  checkpoints: [],
  summary: null,
  detail: null,
  front: null, // {names, points}
  lanes: [], // {command, steps, frames, done}
  t: 0,
  length: 0, // steps of the longest episode
  playing: false,
  loaded: false,
  generation: 0,
};

const client = new RolloutClient({ url: defaultSocketUrl(token()) });
let current = null; // the lane whose rollout the socket is streaming: {lane, resolve, reject}

// ----------------------------------------------------------------------------- start-up
async function main() {
  renderHeader("explore");
  wireClient();
  wireControls();
  client.connect();
  try {
    state.checkpoints = (await getJSON(paths.checkpoints())).filter((c) => c.status === "ok");
  } catch (error) {
    banner.show("checkpoints", "error", `Could not list the checkpoints: ${error.message}`);
    return;
  }
  if (!state.checkpoints.length) {
    banner.show("checkpoints", "warn", "The server has no usable checkpoints.");
    return;
  }
  const params = new URLSearchParams(location.search);
  const wanted = params.get("checkpoint");
  const chosen = state.checkpoints.find((c) => c.id === wanted) ?? state.checkpoints[0];
  if (wanted && chosen.id !== wanted) banner.show("url", "warn", `This server has no checkpoint “${wanted}”; showing “${chosen.id}”.`);
  const commands = chosen.id === wanted ? params.getAll("t").map(decodeTradeOff) : [];
  if (commands.some((c) => c === null)) banner.show("url", "warn", "Some trade-offs in the link could not be read and were left out.");
  await selectCheckpoint(chosen.id, commands.filter(Boolean));
  const step = Number(params.get("step"));
  await playAll({ startAt: params.has("step") && Number.isInteger(step) ? step : null });
}

async function selectCheckpoint(id, commands = []) {
  const summary = state.checkpoints.find((c) => c.id === id);
  const [detail, front] = await Promise.all([getJSON(paths.checkpoint(id)), getJSON(paths.front(id))]);
  Object.assign(state, { summary, detail, front: { names: front.objective_names, points: front.points } });
  $("#sbs-task").textContent = `${envName(summary.env_id)} · ${front.objective_names.join(", ")} · the same policy asked for different trade-offs, played on one clock.`;
  $("#back-to-explore").href = `/?checkpoint=${encodeURIComponent(id)}`;
  const wanted = commands.filter((c) => c.desired_return.length === front.objective_names.length);
  if (wanted.length < commands.length) banner.show("url", "warn", `Trade-offs need ${front.objective_names.length} desired-return values on this checkpoint; the others were left out.`);
  // A link with one trade-off (Explore's) gets front points beside it; one with none, three.
  const chosen = wanted.length >= 2 ? wanted : [...wanted, ...frontPicks(wanted.length)];
  state.lanes = chosen.slice(0, MAX_TRADE_OFFS).map((command) => newLane(command));
  renderEditor();
}

/** Front points spread over the first objective (best, worst, middle of the non-dominated ones,
 * then dominated ones where the front has fewer than three). */
function frontPicks(have) {
  const byFirst = (points) => [...points].sort((a, b) => b.achieved_return[0] - a.achieved_return[0]);
  const spread = (sorted) => [sorted[0], sorted[sorted.length - 1], sorted[Math.floor(sorted.length / 2)]].filter(Boolean);
  const picks = [...spread(byFirst(state.front.points.filter((p) => !p.dominated))), ...spread(byFirst(state.front.points.filter((p) => p.dominated)))];
  const distinct = picks.filter((p, i) => picks.indexOf(p) === i);
  return distinct.slice(0, Math.max(0, MAX_TRADE_OFFS - have)).map(pointCommand);
}

function pointCommand(point) {
  return { desired_return: point.desired_return, desired_horizon: Math.max(1, Math.round(point.desired_horizon)), seed: 0 };
}

function newLane(command) {
  return { command, steps: [], frames: [], done: null };
}

// ----------------------------------------------------------------------------- the editor
function pointLabel(point, i) {
  const values = state.front.names.map((name, k) => `${name} ${fmt(point.achieved_return[k])}`).join(" · ");
  return `Point ${i + 1}: ${values}${point.dominated ? " (dominated)" : ""}`;
}

function matchingPoint(command) {
  return state.front.points.findIndex(
    (p) => Math.round(p.desired_horizon) === command.desired_horizon && p.desired_return.every((v, k) => Math.abs(v - command.desired_return[k]) < 1e-9),
  );
}

function renderEditor() {
  const names = state.front.names;
  const rows = state.lanes.map((lane, i) => {
    const match = matchingPoint(lane.command);
    const select = el(
      "select",
      { "aria-label": `Trade-off ${LANE_NAMES[i]}: a front point`, dataset: { role: "point" } },
      el("option", { value: "", selected: match < 0 }, "Typed command"),
      ...state.front.points.map((p, k) => el("option", { value: String(k), selected: match === k }, pointLabel(p, k))),
    );
    select.addEventListener("change", () => {
      if (select.value === "") return;
      lane.command = pointCommand(state.front.points[Number(select.value)]);
      renderEditor();
      updateUrl();
    });
    const returns = names.map((name, k) => {
      const exact = lane.command.desired_return[k];
      return el("label", { class: "sbs-field" }, el("span", {}, name), el("input", { value: shown(exact), inputmode: "decimal", dataset: { role: "return", exact: String(exact) } }));
    });
    const horizon = el("label", { class: "sbs-field sbs-field-short" }, el("span", {}, "steps"), el("input", { value: String(lane.command.desired_horizon), inputmode: "numeric", dataset: { role: "horizon" } }));
    const seed = el("label", { class: "sbs-field sbs-field-short" }, el("span", {}, "seed"), el("input", { value: String(lane.command.seed ?? 0), inputmode: "numeric", dataset: { role: "seed" } }));
    const remove = state.lanes.length > 2 ? el("button", { type: "button", class: "btn btn-small btn-ghost", "aria-label": `Remove trade-off ${LANE_NAMES[i]}`, onclick: () => removeLane(i) }, "✕") : null;
    return el(
      "div",
      { class: "sbs-edit-row", dataset: { lane: String(i) } },
      el("span", { class: "lane-chip", style: `--lane:${LANE_COLOURS[i]}` }, LANE_NAMES[i]),
      el("div", { class: "sbs-edit-fields" }, select, el("div", { class: "sbs-inputs" }, ...returns, horizon, seed)),
      remove,
    );
  });
  $("#sbs-lanes-edit").replaceChildren(...rows);
  $("#sbs-add").hidden = state.lanes.length >= MAX_TRADE_OFFS;
}

/** A command value for the field: 6 significant digits (the field keeps the exact value it shows). */
function shown(value) {
  return String(Number(value.toPrecision(6)));
}

/** A field's number: the exact value behind it while the person has not changed what it shows. */
function fieldNumber(input) {
  const exact = input.dataset.exact;
  if (exact !== undefined && input.value === shown(Number(exact))) return Number(exact);
  return Number(input.value.trim().replace(/[−–]/g, "-"));
}

/** The editor's commands, checked; null (with a banner) if a field is not a number. */
function readEditor() {
  const commands = [];
  for (const row of document.querySelectorAll(".sbs-edit-row")) {
    const i = Number(row.dataset.lane);
    const number = (input) => Number(input.value.trim().replace(/[−–]/g, "-"));
    const desired = [...row.querySelectorAll('[data-role="return"]')].map(fieldNumber);
    const horizon = number(row.querySelector('[data-role="horizon"]'));
    const seed = number(row.querySelector('[data-role="seed"]'));
    if (!desired.every(Number.isFinite) || !Number.isInteger(horizon) || horizon < 1 || !Number.isInteger(seed) || seed < 0) {
      banner.show("editor", "error", `Trade-off ${LANE_NAMES[i]}: every return must be a number, steps a whole number of at least 1, the seed a whole number from 0.`);
      return null;
    }
    commands.push({ desired_return: desired, desired_horizon: horizon, seed });
  }
  banner.clear("editor");
  return commands;
}

function removeLane(index) {
  const commands = readEditor();
  if (!commands) return;
  commands.splice(index, 1);
  state.lanes = commands.map(newLane);
  renderEditor();
  updateUrl();
}

function addLane() {
  const commands = readEditor();
  if (!commands || commands.length >= MAX_TRADE_OFFS) return;
  const unused = state.front.points.find((p) => !commands.some((c) => matchingPoint(c) === state.front.points.indexOf(p)));
  commands.push(unused ? pointCommand(unused) : { ...commands[commands.length - 1], seed: (commands[commands.length - 1].seed ?? 0) + 1 });
  state.lanes = commands.map(newLane);
  renderEditor();
  updateUrl();
}

// ----------------------------------------------------------------------------- rolling out
function wireClient() {
  client.on("step", (step) => {
    current?.lane.steps.push(step);
    if (current && step.t % 25 === 0) loadingStatus(current.lane, `Rolling out… step ${step.t + 1}`);
  });
  client.on("frame", (frame) => {
    if (!current) return;
    const src = `data:${frame.mime};base64,${frame.data}`;
    current.lane.frames.push({ t: frame.t, src });
    const figure = $(`.sbs-lane[data-lane="${state.lanes.indexOf(current.lane)}"]`);
    if (figure) showFrame(figure, src); // the episode as it arrives, before the clock starts
  });
  client.on("done", (done) => finishCurrent((c) => c.resolve(done)));
  client.on("error", (error) => finishCurrent((c) => c.reject(error)));
  client.on("lost", () => finishCurrent((c) => c.reject({ code: "lost", message: "The connection to the server dropped." })));
}

function loadingStatus(lane, text) {
  const status = $(`.sbs-lane[data-lane="${state.lanes.indexOf(lane)}"] .lane-status`);
  if (status) status.textContent = text;
}

function finishCurrent(settle) {
  const running = current;
  current = null;
  if (running) settle(running);
}

/** Roll one lane out over the socket; resolves with its `done` message. */
async function rollOut(lane) {
  const point = state.front.points[matchingPoint(lane.command)];
  const expected = Math.max(lane.command.desired_horizon, point?.length ?? 0);
  for (let attempt = 0; ; attempt++) {
    lane.steps = [];
    lane.frames = [];
    await client.ready();
    const finished = new Promise((resolve, reject) => (current = { lane, resolve, reject }));
    client.send("start", {
      checkpoint: state.summary.id,
      desired_return: lane.command.desired_return,
      desired_horizon: lane.command.desired_horizon,
      seed: lane.command.seed ?? 0,
      frames: true,
      frame_every: Math.max(1, Math.ceil(expected / (SLOW_RENDER.test(state.summary.env_id) ? FRAMES_PER_SLOW_LANE : FRAMES_PER_LANE))),
    });
    try {
      return await finished;
    } catch (error) {
      if (error.code !== "busy" || attempt >= BUSY_RETRIES) throw error;
      $("#sbs-loading").textContent = "The server is busy; trying again…";
      await new Promise((resolve) => setTimeout(resolve, 1500));
    }
  }
}

async function playAll({ startAt = null } = {}) {
  const commands = readEditor();
  if (!commands) return;
  const generation = ++state.generation;
  pause();
  state.lanes = commands.map(newLane);
  state.loaded = false;
  $("#sbs-play").disabled = true;
  $("#sbs-scrub").disabled = true;
  $("#sbs-play-these").disabled = true;
  renderStage();
  updateUrl();
  try {
    for (const [i, lane] of state.lanes.entries()) {
      $("#sbs-loading").textContent = `Rolling out trade-off ${LANE_NAMES[i]} (${i + 1} of ${state.lanes.length})…`;
      const status = $(`.sbs-lane[data-lane="${i}"] .lane-status`);
      if (status) status.textContent = "Rolling out…";
      lane.done = await rollOut(lane);
      if (generation !== state.generation) return;
      renderLaneStatus(i);
    }
  } catch (error) {
    if (generation !== state.generation) return;
    const text = ERROR_TEXT[error.code] ?? "";
    banner.show("rollout", "error", `The episodes could not be played: ${text} ${error.message ?? ""}`.trim(), [{ label: "Try again", onClick: () => playAll() }]);
    $("#sbs-loading").textContent = "";
    return;
  } finally {
    if (generation === state.generation) $("#sbs-play-these").disabled = false;
  }
  banner.clear("rollout");
  $("#sbs-loading").textContent = "";
  state.loaded = true;
  state.length = Math.max(...state.lanes.map((lane) => lane.steps.length));
  const scrub = $("#sbs-scrub");
  scrub.max = String(Math.max(0, state.length - 1));
  scrub.disabled = false;
  $("#sbs-play").disabled = false;
  drawCharts();
  const start = startAt === null ? 0 : Math.min(Math.max(0, startAt), state.length - 1);
  showAt(start);
  if (startAt === null) play();
  else updateUrl();
}

// ----------------------------------------------------------------------------- the stage
function renderStage() {
  const names = state.front.names;
  const videos = state.lanes.map((lane, i) => {
    const asked = names.map((name, k) => `${name} ${fmt(lane.command.desired_return[k])}`).join(" · ");
    return el(
      "figure",
      { class: "sbs-lane", style: `--lane:${LANE_COLOURS[i]}`, dataset: { lane: String(i) } },
      el("figcaption", {}, el("span", { class: "lane-chip", style: `--lane:${LANE_COLOURS[i]}` }, LANE_NAMES[i]), el("span", { class: "lane-asked" }, `asked ${asked} in ${lane.command.desired_horizon} steps · seed ${lane.command.seed ?? 0}`)),
      el("div", { class: "frame-box sbs-frame" }, el("img", { alt: `Trade-off ${LANE_NAMES[i]}, as rendered`, hidden: true }), el("div", { class: "frame-placeholder" }, "Waiting…")),
      el("p", { class: "lane-status" }, "Waiting to roll out…"),
    );
  });
  $("#sbs-videos").style.setProperty("--lanes", String(state.lanes.length));
  $("#sbs-videos").replaceChildren(...videos);
  renderScoreboard();
  $("#sbs-clock").textContent = "step 0 of 0";
}

function renderLaneStatus(i) {
  const lane = state.lanes[i];
  const figure = $(`.sbs-lane[data-lane="${i}"]`);
  if (!figure || !lane.done) return;
  figure.dataset.achieved = JSON.stringify(lane.done.achieved_return);
  figure.dataset.length = String(lane.done.length);
  figure.dataset.seed = String(lane.done.seed);
  figure.querySelector(".lane-status").textContent = `Ready: ${lane.done.length} steps`;
  const last = lane.frames[lane.frames.length - 1];
  if (last) showFrame(figure, last.src);
}

function showFrame(figure, src) {
  const img = figure.querySelector("img");
  if (img.getAttribute("src") !== src) img.src = src;
  img.hidden = false;
  figure.querySelector(".frame-placeholder").hidden = true;
}

function renderScoreboard() {
  const names = state.front.names;
  const head = el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Objective"), ...state.lanes.map((_, i) => el("th", { scope: "col", class: "num" }, el("span", { class: "lane-chip", style: `--lane:${LANE_COLOURS[i]}` }, LANE_NAMES[i])))));
  const cell = (i, k) => el("td", { class: "num", dataset: { lane: String(i), objective: String(k) } }, el("b", { class: "so-far" }, "—"), el("span", { class: "asked" }, `asked ${fmt(state.lanes[i].command.desired_return[k])}`));
  const rows = names.map((name, k) => el("tr", {}, el("th", { scope: "row" }, name), ...state.lanes.map((_, i) => cell(i, k))));
  rows.push(el("tr", { class: "steps-row" }, el("th", { scope: "row" }, "steps"), ...state.lanes.map((_, i) => el("td", { class: "num", dataset: { lane: String(i), objective: "steps" } }, el("b", { class: "so-far" }, "—"), el("span", { class: "asked" }, "")))));
  $("#sbs-scoreboard").replaceChildren(el("caption", { class: "sr-only" }, "Return collected so far by each trade-off at the clock's step"), head, el("tbody", {}, rows));
}

/** Move every lane to step `t` of the shared clock (a lane that has ended shows its last step). */
function showAt(t) {
  state.t = t;
  $("#sbs-scrub").value = String(t);
  $("#sbs-clock").textContent = `step ${t + 1} of ${state.length}`;
  state.lanes.forEach((lane, i) => {
    const index = Math.min(t, lane.steps.length - 1);
    const step = lane.steps[index];
    const figure = $(`.sbs-lane[data-lane="${i}"]`);
    if (!step || !figure) return;
    const frame = frameAt(lane.frames, index);
    if (frame) showFrame(figure, frame.src);
    const ended = t >= lane.steps.length - 1;
    figure.classList.toggle("ended", ended && t > 0);
    figure.querySelector(".lane-status").textContent = ended ? `Finished after ${lane.steps.length} steps (${lane.done.reason === "terminated" ? "the episode ended" : lane.done.reason === "truncated" ? "time limit" : lane.done.reason})` : `Step ${index + 1} of ${lane.steps.length}`;
    state.front.names.forEach((_, k) => {
      const node = $(`#sbs-scoreboard td[data-lane="${i}"][data-objective="${k}"]`);
      node.dataset.value = String(step.accrued_return[k]);
      node.querySelector(".so-far").textContent = fmt(step.accrued_return[k]);
    });
    const steps = $(`#sbs-scoreboard td[data-lane="${i}"][data-objective="steps"]`);
    steps.dataset.value = String(index + 1);
    steps.querySelector(".so-far").textContent = String(index + 1);
    steps.querySelector(".asked").textContent = ended ? "done" : `of ${lane.steps.length}`;
  });
  moveCursor();
}

function frameAt(frames, index) {
  let best = null;
  for (const frame of frames) {
    if (frame.t > index) break;
    best = frame;
  }
  return best;
}

// ----------------------------------------------------------------------------- the charts
function panels(titles, series, { narrow }) {
  const cols = narrow || titles.length === 1 ? 1 : 2;
  const cells = grid(titles.length, cols, { gapY: 0.2 });
  const data = [];
  const layout = baseLayout({ showlegend: true, hovermode: "x unified", margin: { l: 52, r: 14, t: 54, b: 40 }, annotations: [], legend: { orientation: "h", x: 0, y: 1.0, yanchor: "bottom", yref: "container", font: { size: 12 } } });
  titles.forEach((title, k) => {
    const { suffix, x, y } = cells[k];
    for (const trace of series(k)) data.push({ ...trace, xaxis: `x${suffix}`, yaxis: `y${suffix}`, showlegend: k === 0 && trace.showlegend !== false });
    const bottom = k >= titles.length - cols;
    layout[`xaxis${suffix}`] = axis(bottom ? "step" : "", { domain: x, anchor: `y${suffix}`, range: [0, Math.max(state.length, 1)], title: { text: bottom ? "step" : "", standoff: 4 } });
    layout[`yaxis${suffix}`] = axis("", { domain: y, anchor: `x${suffix}` });
    layout.annotations.push({ text: `<b>${title}</b>`, showarrow: false, xref: "paper", yref: "paper", x: x[0], y: y[1], xanchor: "left", yanchor: "bottom", yshift: 2, font: { size: 12 } });
  });
  layout.height = Math.ceil(titles.length / cols) * (narrow ? 190 : 220) + 90;
  return { data, layout, grid: cells };
}

let charts = null;

function drawCharts() {
  const narrow = $("#sbs-returns").clientWidth < 640;
  const names = state.front.names;
  const returns = panels(names, (k) =>
    state.lanes.flatMap((lane, i) => [
      { type: "scatter", mode: "lines", name: `${LANE_NAMES[i]}`, x: lane.steps.map((s) => s.t + 1), y: lane.steps.map((s) => s.accrued_return[k]), line: { color: LANE_COLOURS[i], width: 2.5, shape: "hv" }, hovertemplate: `${LANE_NAMES[i]}: %{y:.4~f}<extra></extra>`, meta: `returns-${i}-${k}` },
      { type: "scatter", mode: "lines", name: `${LANE_NAMES[i]} asked`, x: [0, state.length], y: [lane.command.desired_return[k], lane.command.desired_return[k]], line: { color: LANE_COLOURS[i], width: 1.5, dash: "dash" }, hoverinfo: "skip", showlegend: false },
    ]),
  { narrow });
  const dims = state.detail.spaces?.action?.shape?.[0] ?? state.lanes[0]?.steps[0]?.action.length ?? 1;
  const labels = actionNames(state.summary.env_id, dims);
  const actions = panels(labels, (k) =>
    state.lanes.map((lane, i) => ({ type: "scatter", mode: "lines", name: LANE_NAMES[i], x: lane.steps.map((s) => s.t + 1), y: lane.steps.map((s) => s.action[k]), line: { color: LANE_COLOURS[i], width: 2, shape: "hv" }, hovertemplate: `${LANE_NAMES[i]}: %{y:.3~f}<extra></extra>` })),
  { narrow });
  charts = { returns, actions, lastCursor: 0 };
  // The box is as tall as the figure, so Plotly's own resizing (responsive) keeps that height.
  for (const [id, figure] of [["#sbs-returns", returns], ["#sbs-actions", actions]]) {
    $(id).style.height = `${figure.layout.height}px`;
    draw($(id), figure, { displayModeBar: false });
  }
}

function cursorShapes(grid, x) {
  return grid.map(({ suffix }) => ({ type: "line", xref: `x${suffix}`, yref: `y${suffix} domain`, x0: x, x1: x, y0: 0, y1: 1, line: { color: COLORS.muted, width: 1.5, dash: "dot" } }));
}

function moveCursor(force = false) {
  if (!charts) return;
  const now = performance.now();
  if (!force && state.playing && now - charts.lastCursor < CURSOR_INTERVAL_MS) return;
  charts.lastCursor = now;
  const x = state.t + 1;
  Plotly.relayout($("#sbs-returns"), { shapes: cursorShapes(charts.returns.grid, x) });
  Plotly.relayout($("#sbs-actions"), { shapes: cursorShapes(charts.actions.grid, x) });
}

// ----------------------------------------------------------------------------- the clock
let frameRequest = null;

function speed() {
  const value = $("#sbs-speed").value;
  return value === "auto" ? Math.min(60, Math.max(5, Math.round(state.length / 10))) : Number(value);
}

function play() {
  if (!state.loaded) return;
  if (state.t >= state.length - 1) showAt(0);
  state.playing = true;
  $("#sbs-play").textContent = "❚❚";
  $("#sbs-play").setAttribute("aria-label", "Pause");
  let origin = performance.now();
  let from = state.t;
  const tick = (now) => {
    if (!state.playing) return;
    const t = Math.min(state.length - 1, from + Math.floor(((now - origin) / 1000) * speed()));
    if (t !== state.t) showAt(t);
    if (t >= state.length - 1) {
      pause();
      return;
    }
    frameRequest = requestAnimationFrame(tick);
  };
  $("#sbs-speed").onchange = () => {
    origin = performance.now();
    from = state.t;
  };
  frameRequest = requestAnimationFrame(tick);
}

function pause() {
  if (frameRequest) cancelAnimationFrame(frameRequest);
  frameRequest = null;
  const was = state.playing;
  state.playing = false;
  $("#sbs-play").textContent = "▶";
  $("#sbs-play").setAttribute("aria-label", "Play");
  if (was) {
    moveCursor(true);
    updateUrl();
  }
}

// ----------------------------------------------------------------------------- the link
function currentCommands() {
  return readEditorQuiet() ?? state.lanes.map((lane) => lane.command);
}

function readEditorQuiet() {
  const rows = document.querySelectorAll(".sbs-edit-row");
  if (!rows.length) return null;
  const commands = [...rows].map((row) => {
    const number = (input) => Number(input.value.trim().replace(/[−–]/g, "-"));
    return { desired_return: [...row.querySelectorAll('[data-role="return"]')].map(fieldNumber), desired_horizon: number(row.querySelector('[data-role="horizon"]')), seed: number(row.querySelector('[data-role="seed"]')) };
  });
  return commands.every((c) => c.desired_return.every(Number.isFinite) && Number.isInteger(c.desired_horizon) && Number.isInteger(c.seed)) ? commands : null;
}

function shareLink() {
  const paused = state.loaded && !state.playing && state.t > 0;
  return `${location.origin}${sideBySideUrl(state.summary.id, currentCommands(), paused ? state.t : null)}`;
}

function updateUrl() {
  if (state.summary) window.history.replaceState(null, "", shareLink());
}

async function copyLink() {
  const url = shareLink();
  try {
    await navigator.clipboard.writeText(url);
    banner.show("copied", "ok", "Link copied: opening it plays these trade-offs again.");
  } catch {
    banner.show("copied", "info", el("span", {}, "Copy this link: ", el("code", { class: "link-text" }, url)));
  }
  setTimeout(() => banner.clear("copied"), 4000);
}

function wireControls() {
  $("#sbs-play").addEventListener("click", () => (state.playing ? pause() : play()));
  $("#sbs-scrub").addEventListener("input", (event) => {
    pause();
    showAt(Number(event.target.value));
    moveCursor(true);
    updateUrl();
  });
  $("#sbs-play-these").addEventListener("click", () => playAll());
  $("#sbs-add").addEventListener("click", addLane);
  $("#sbs-copy").addEventListener("click", copyLink);
  $("#sbs-lanes-edit").addEventListener("change", (event) => {
    if (event.target.matches("input")) updateUrl();
  });
  // A phone turned (or a window narrowed) past 640 px: the charts' panels go one a row, or two.
  let narrow = null;
  window.addEventListener("resize", () => {
    const now = $("#sbs-returns").clientWidth < 640;
    if (narrow === null) narrow = now;
    if (now === narrow || !state.loaded) return;
    narrow = now;
    drawCharts();
    moveCursor(true);
  });
  window.addEventListener("keydown", (event) => {
    if (event.key !== " " || event.target.closest("input, select, button, textarea") || !state.loaded) return;
    event.preventDefault();
    if (state.playing) pause();
    else play();
  });
}

main().catch((error) => {
  banner.show("fatal", "error", `The page failed to start: ${error instanceof ApiError ? error.detail : error.message}`);
});
