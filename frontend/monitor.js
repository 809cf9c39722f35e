// The Monitor page: the run store's runs, a run's live curves over server-sent events, the
// front's evolution during training, and starting and stopping runs.

import { ApiError, getJSON, paths, postJSON } from "./api.js";
import { COLORS, axis, baseLayout, curve, draw, parallel, scatterMatrix } from "./plots.js";
import { evaluationId, keptSteps } from "./time_travel.js";
import { $, banner, el, envName, fmt, fmtDuration, fmtSteps, envShortName, fmtTime, objectiveNames, renderHeader } from "./ui.js";

const RUNS_POLL_MS = 3000;
const RECONNECT_MS = 3000;
const MAX_GHOSTS = 12;

/** The charts of a run, in plain language. Each series is one metric name from the store. */
const CURVES = [
  {
    id: "hypervolume", title: "Hypervolume", explain: "How much of the space of outcomes the front covers. Higher is better.",
    series: [{ metric: "eval/hypervolume", name: "evaluated front" }, { metric: "train/buffer_hypervolume", name: "best episodes so far", color: COLORS.known }],
  },
  {
    id: "utility", title: "Expected utility", explain: "The score a user with random preferences would get from the best point for them. Higher is better.",
    series: [{ metric: "eval/expected_utility", name: "evaluated front" }],
  },
  {
    id: "fidelity", title: "Commands delivered", explain: "Share of the front's commands whose rollout reached the asked return on every objective, within 5% of that objective's range. Higher is better.",
    series: [{ metric: "eval/fidelity", name: "delivered" }, { metric: "settled/fidelity", name: "settled front (the run's result)", color: COLORS.achieved }],
  },
  {
    id: "loss", title: "Training loss", explain: "How far the network is from imitating its best episodes. Lower is better; it often rises as new episodes arrive.",
    series: [{ metric: "train/loss", name: "loss" }], logY: true,
  },
  {
    id: "speed", title: "Training speed", explain: "Environment steps simulated per second.",
    series: [{ metric: "train/steps_per_second", name: "steps per second" }],
  },
];

const state = {
  runs: [],
  selected: null, // run id
  run: null, // its latest summary
  source: null, // EventSource
  lastEventId: null,
  metrics: new Map(), // metric name -> {x: [], y: []}
  fronts: [], // [{id, step, points}]
  names: [],
  frontIndex: -1,
  checkpoints: [],
  drawQueued: false,
  reconnectTimer: null,
};

async function main() {
  renderHeader("monitor");
  buildCurveCards();
  wireControls();
  loadPresets();
  getJSON(paths.checkpoints()).then((list) => (state.checkpoints = list)).catch(() => {});
  getJSON(paths.limits()).then((limits) => (maxRunSteps = limits.max_run_steps ?? maxRunSteps)).catch(() => {});
  await refreshRuns();
  const wanted = new URLSearchParams(location.search).get("run");
  const initial = state.runs.find((r) => r.id === wanted) ?? state.runs.find((r) => r.status === "running") ?? state.runs[0];
  if (wanted && initial?.id !== wanted) banner.show("url", "warn", `There is no run “${wanted}” in this run store.`);
  if (initial) selectRun(initial.id);
  setInterval(refreshRuns, RUNS_POLL_MS);
}

// ----------------------------------------------------------------------------- the run list
let shownRuns = "";

async function refreshRuns() {
  try {
    state.runs = await getJSON(paths.runs());
    banner.clear("runs");
  } catch (error) {
    banner.show("runs", "error", `Could not list the runs: ${error.message}`);
    return;
  }
  // Redraw the list only when something changed, so it does not flicker under the pointer.
  const fingerprint = JSON.stringify([state.selected, state.runs]);
  if (fingerprint !== shownRuns) renderRunList();
  shownRuns = fingerprint;
  const current = state.runs.find((r) => r.id === state.selected);
  if (current) {
    state.run = current;
    renderRunHead();
  }
}

function renderRunList() {
  const list = $("#run-list");
  $("#runs-count").textContent = String(state.runs.length);
  $("#runs-empty").hidden = state.runs.length > 0;
  list.replaceChildren(
    ...state.runs.map((run) =>
      el(
        "button",
        {
          type: "button", role: "option", class: `run-item${run.id === state.selected ? " selected" : ""}`,
          "aria-selected": run.id === state.selected ? "true" : "false", dataset: { id: run.id }, onclick: () => selectRun(run.id),
        },
        el("span", { class: "run-title", title: envName(run.env) }, envShortName(run.env)),
        el("span", { class: "run-badge", dataset: { status: run.status } }, run.status),
        el("span", { class: "run-sub" }, `${run.id} · ${fmtSteps(run.steps)} · seed ${run.seed ?? "—"} · ${fmtTime(run.started)}`),
      ),
    ),
  );
}

// ----------------------------------------------------------------------------- one run
function selectRun(id) {
  if (state.selected === id && state.source) return;
  closeStream();
  state.selected = id;
  state.run = state.runs.find((r) => r.id === id) ?? null;
  state.metrics = new Map();
  state.fronts = [];
  state.kept = new Set();
  state.frontIndex = -1;
  state.lastEventId = null;
  state.names = [];
  window.history.replaceState(null, "", `${location.pathname}?run=${encodeURIComponent(id)}`);
  $("#run-none").hidden = true;
  $("#run-view").hidden = false;
  $("#run-error").textContent = "";
  renderRunList();
  renderRunHead();
  scheduleDraw();
  openStream();
}

function openStream() {
  clearTimeout(state.reconnectTimer);
  const id = state.selected;
  // EventSource resends Last-Event-ID by itself when it reconnects; a stream opened again by this
  // page (after the browser gave up) passes the cursor in the query instead.
  const url = state.lastEventId ? `${paths.runEvents(id)}?cursor=${encodeURIComponent(state.lastEventId)}` : paths.runEvents(id);
  const source = new EventSource(url);
  state.source = source;
  const track = (handler) => (event) => {
    if (source !== state.source) return;
    if (event.lastEventId) state.lastEventId = event.lastEventId;
    handler(JSON.parse(event.data));
  };
  source.addEventListener("open", () => {
    setLive(true);
    banner.clear("stream");
  });
  source.addEventListener("status", track((run) => {
    state.run = run;
    renderRunHead();
  }));
  source.addEventListener("metrics", track((batch) => addMetrics(batch.metrics)));
  source.addEventListener("front", track((snapshot) => addFront(snapshot)));
  source.addEventListener("end", track((data) => {
    state.run = data.run ?? data;
    closeStream();
    renderRunHead();
    refreshRuns();
  }));
  source.addEventListener("error", (event) => {
    if (source !== state.source) return;
    if (event.data) {
      // The server's own "error" event: the run or the store cannot be read.
      const detail = JSON.parse(event.data).detail;
      closeStream();
      banner.show("stream", "error", `Live updates stopped: ${detail}`, [{ label: "Retry", onClick: openStream }]);
      return;
    }
    setLive(false);
    if (source.readyState === EventSource.CLOSED) {
      // The browser gave up (an HTTP error): try again ourselves, from the last event seen.
      state.source = null;
      banner.show("stream", "warn", `Lost the live connection to the server; retrying in ${RECONNECT_MS / 1000} s…`);
      state.reconnectTimer = setTimeout(openStream, RECONNECT_MS);
    } else {
      banner.show("stream", "warn", "Lost the live connection to the server; reconnecting… (no data is lost: it resumes where it stopped)");
    }
  });
}

function closeStream() {
  clearTimeout(state.reconnectTimer);
  state.source?.close();
  state.source = null;
  setLive(false);
}

function setLive(live) {
  const node = $("#run-live");
  const running = state.run && (state.run.status === "running" || state.run.status === "starting");
  node.dataset.live = String(live && running);
  node.textContent = live && running ? "live" : running ? "connecting…" : "ended";
}

function renderRunHead() {
  const run = state.run;
  if (!run) return;
  $("#run-title").textContent = envName(run.env);
  const badge = $("#run-status");
  badge.textContent = run.status;
  badge.dataset.status = run.status;
  $("#run-env").textContent = `Run ${run.id}${run.sweep ? ` · sweep ${run.sweep}` : ""}`;
  const latestStep = Math.max(0, ...[...state.metrics.values()].map((s) => s.x.at(-1) ?? 0));
  const elapsed = (run.finished ?? Date.now() / 1000) - run.started;
  // A run ends after the iteration that crosses its budget, so it may report more steps than asked.
  const progress = !run.steps
    ? fmtSteps(latestStep)
    : latestStep >= run.steps
      ? `${fmtSteps(latestStep)}: its ${fmtSteps(run.steps)} budget done${latestStep > run.steps ? " (the last iteration ran past it)" : ""}`
      : `${fmtSteps(latestStep)} of ${fmtSteps(run.steps)} (${Math.floor((100 * latestStep) / run.steps)}%)`;
  const facts = [
    ["Progress", progress],
    ["Started", fmtTime(run.started)],
    [run.finished ? "Took" : "Running for", fmtDuration(elapsed)],
    ["Seed", run.seed ?? "—"],
    ["Evaluations", String(state.fronts.length)],
  ];
  const kept = keptStep();
  if (kept !== null) facts.push(["Result", `best evaluation, step ${kept.toLocaleString("en-US")}`]);
  $("#run-facts").replaceChildren(...facts.map(([term, value]) => el("div", { class: "fact" }, el("dt", {}, term), el("dd", {}, value))));
  $("#run-error").textContent = run.error ? `The run failed: ${run.error}` : "";
  const explore = $("#run-explore");
  explore.hidden = !run.checkpoint_id;
  if (run.checkpoint_id) explore.href = `/?checkpoint=${encodeURIComponent(run.checkpoint_id)}`;
  const stop = $("#stop-run");
  stop.hidden = !(run.managed && (run.status === "running" || run.status === "starting"));
  stop.disabled = run.stop_requested;
  if (stop.dataset.confirm !== "yes") stop.textContent = run.stop_requested ? "Stopping…" : "Stop run";
  setLive(Boolean(state.source) && state.source.readyState === EventSource.OPEN);
}

// ----------------------------------------------------------------------------- data
function addMetrics(rows) {
  for (const row of rows) {
    if (row.value === null) continue;
    let series = state.metrics.get(row.name);
    if (!series) {
      series = { x: [], y: [] };
      state.metrics.set(row.name, series);
    }
    series.x.push(row.step);
    series.y.push(row.value);
  }
  scheduleDraw();
}

function addFront(snapshot) {
  state.fronts.push(snapshot);
  refreshKept();
  if (!state.names.length) state.names = namesFor(snapshot);
  const follow = $("#follow-latest").checked;
  if (follow || state.frontIndex < 0) state.frontIndex = state.fronts.length - 1;
  scheduleDraw();
}

/** Which evaluations' networks the run kept (time travel), asked again as fronts arrive (debounced). */
let keptTimer = null;
function refreshKept() {
  clearTimeout(keptTimer);
  const id = state.selected;
  keptTimer = setTimeout(async () => {
    const steps = await keptSteps(id);
    if (state.selected !== id) return;
    state.kept = steps;
    scheduleDraw();
  }, 250);
}

function namesFor(snapshot) {
  const dims = snapshot.points[0]?.achieved_return?.length ?? 2;
  const checkpoint = state.checkpoints.find((c) => c.env_id === state.run?.env && c.reward_dim === dims);
  const names = checkpoint?.objective_names ?? objectiveNames(state.run?.env, dims);
  $("#view-picker").hidden = dims <= 2;
  $("#axis-pickers").hidden = dims <= 2 || $("#evolution-view").value === "all";
  if (dims > 2) {
    const options = () => names.map((name, k) => el("option", { value: String(k) }, name));
    $("#axis-x").replaceChildren(...options());
    $("#axis-y").replaceChildren(...options());
    $("#axis-x").value = "0";
    $("#axis-y").value = "1";
  }
  return names;
}

// ----------------------------------------------------------------------------- drawing
function buildCurveCards() {
  $("#curves").replaceChildren(
    ...CURVES.map((c) =>
      el(
        "div",
        { class: "curve-card" },
        el("h3", {}, el("span", {}, c.title), el("span", { class: "latest", id: `latest-${c.id}` }, "—")),
        el("p", { class: "explain" }, c.explain),
        el("div", { id: `curve-${c.id}`, class: "plot plot-curve", dataset: { points: "0" } }),
      ),
    ),
  );
}

function scheduleDraw() {
  if (state.drawQueued) return;
  state.drawQueued = true;
  requestAnimationFrame(() => {
    state.drawQueued = false;
    drawCurves();
    drawEvolution();
    renderRunHead();
  });
}

function drawCurves() {
  for (const c of CURVES) {
    const series = c.series
      .map((s) => ({ ...s, ...(state.metrics.get(s.metric) ?? { x: [], y: [] }), meta: s.metric }))
      .filter((s, k) => k === 0 || s.x.length);
    const node = $(`#curve-${c.id}`);
    const figure = curve(c.title, series, { uirevision: state.selected, logY: c.logY && spansDecades(series[0].y) });
    // Every chart spans the run's whole budget, so they line up and show how far along it is.
    const latest = Math.max(0, ...series.map((s) => s.x.at(-1) ?? 0));
    const budget = Math.max(state.run?.steps ?? 0, latest);
    if (budget > 0) figure.layout.xaxis.range = [0, budget * 1.02];
    if (!series[0].x.length) {
      figure.layout.annotations = [{ text: "no data yet", showarrow: false, xref: "paper", yref: "paper", x: 0.5, y: 0.5, font: { color: COLORS.muted, size: 13 } }];
      figure.layout.xaxis.showticklabels = false;
      figure.layout.yaxis.showticklabels = false;
    }
    if (c.id === "hypervolume") markKept(figure, series[0]);
    draw(node, figure, { displayModeBar: false });
    node.dataset.points = String(series[0].x.length);
    const last = series[0].y.at(-1);
    const headline = $(`#latest-${c.id}`);
    headline.textContent = last === undefined ? "—" : fmt(last);
    headline.title = "the latest value";
    // One number for the network the run returned: with keep_best that is the kept evaluation's (the
    // ringed one, the checkpoint Explore shows), not the latest.
    const kept = c.id === "hypervolume" ? keptValue(series[0]) : null;
    if (kept !== null) {
      headline.textContent = `kept ${fmt(kept)}`;
      headline.title = `the kept evaluation's (the run's result); the latest is ${fmt(last)}`;
    }
    // A run that settled its front (settle_rounds) returns the settled front: its numbers are the checkpoint's.
    const settled = settledValue(series[0].meta);
    if (settled !== null) {
      headline.textContent = `settled ${fmt(settled)}`;
      headline.title = `the settled front's (the run's result and its checkpoint's); the ${kept !== null ? "kept" : "latest"} evaluation's is ${fmt(kept ?? last)}`;
    }
    headline.dataset.value = String(settled ?? kept ?? last ?? "");
  }
}

/** The settled front's value of an evaluation metric ("eval/fidelity" -> "settled/fidelity"), or null. */
function settledValue(metric) {
  if (!metric?.startsWith("eval/")) return null;
  const settled = state.metrics.get(`settled/${metric.slice(5)}`);
  return settled?.y.length ? settled.y.at(-1) : null;
}

/** The step of the evaluation a keep_best run returned (its checkpoint's network), or null. */
function keptStep() {
  const kept = state.metrics.get("eval/kept_step");
  return kept?.y.length ? kept.y.at(-1) : null;
}

/** The kept evaluation's value on a curve of evaluations, or null when the run keeps the last. */
function keptValue(evaluated) {
  const step = keptStep();
  const k = step === null ? -1 : evaluated.x.indexOf(step);
  return k < 0 ? null : evaluated.y[k];
}

/** Ring the evaluation the run kept on the hypervolume curve, so it is clear which one the checkpoint holds. */
function markKept(figure, evaluated) {
  const step = keptStep();
  const k = step === null ? -1 : evaluated.x.indexOf(step);
  if (k < 0) return;
  figure.data.push({
    type: "scatter", mode: "markers", name: "kept (the run's result)", meta: "kept",
    x: [step], y: [evaluated.y[k]],
    marker: { size: 16, color: "rgba(0,0,0,0)", line: { color: COLORS.front, width: 2.5 } },
    hovertemplate: `kept: the best evaluation, at step ${step.toLocaleString("en-US")}<extra></extra>`,
  });
}

/** A log axis only helps (and only reads well) when the values cover more than a decade or so. */
function spansDecades(values) {
  if (values.length < 2 || !values.every((v) => v > 0)) return false;
  return Math.max(...values) / Math.min(...values) > 30;
}

function drawEvolution() {
  const node = $("#evolution-plot");
  const slider = $("#front-step");
  const label = $("#front-step-label");
  const count = state.fronts.length;
  slider.disabled = count < 2;
  slider.max = String(Math.max(0, count - 1));
  slider.value = String(Math.max(0, state.frontIndex));
  if (!count) {
    label.textContent = "no evaluations yet";
    draw(node, { data: [], layout: baseLayout({ xaxis: axis("", { showticklabels: false }), yaxis: axis("", { showticklabels: false }), annotations: [{ text: "The front appears after the first evaluation", showarrow: false, xref: "paper", yref: "paper", x: 0.5, y: 0.5, font: { color: COLORS.muted } }] }) }, { displayModeBar: false });
    node.dataset.fronts = "0";
    return;
  }
  const index = state.frontIndex;
  const current = state.fronts[index];
  const dims = current.points.find((p) => p.achieved_return)?.achieved_return.length ?? 2;
  const all = dims > 2 && $("#evolution-view").value === "all";
  $("#axis-pickers").hidden = dims <= 2 || all;
  $("#evolution-parallel").hidden = !all;
  const kept = current.step === keptStep() ? " · kept (the run's result)" : "";
  const travel = state.kept?.has(current.step) ? " · network kept: click a dot to roll it out" : "";
  label.textContent = `evaluation ${index + 1} of ${count} · step ${current.step.toLocaleString("en-US")}${kept}${travel}`;
  node.dataset.keptNetwork = travel ? "yes" : "no";
  const x = Number($("#axis-x").value || 0);
  const y = Number($("#axis-y").value || 1);
  const names = state.names.length ? state.names : ["objective 1", "objective 2"];
  const data = [];
  const start = Math.max(0, index - MAX_GHOSTS);
  for (let k = start; k < index; k++) {
    const age = index - k; // 1 = the one before
    const points = state.fronts[k].points.filter((p) => p.achieved_return);
    data.push({
      type: "scatter", mode: "markers", name: k === index - 1 ? "earlier fronts" : `step ${state.fronts[k].step}`, showlegend: k === index - 1, legendgroup: "ghosts",
      x: points.map((p) => p.achieved_return[x]), y: points.map((p) => p.achieved_return[y]),
      marker: { color: COLORS.ghost, size: 9, opacity: Math.max(0.12, 0.6 - (age - 1) * 0.08), line: { width: 0 } },
      hovertemplate: `step ${state.fronts[k].step.toLocaleString("en-US")}: ${names[x]} %{x:.3~f}, ${names[y]} %{y:.3~f}<extra></extra>`,
    });
  }
  const points = current.points.filter((p) => p.achieved_return);
  data.push({
    type: "scatter", mode: "markers", name: `front at step ${current.step.toLocaleString("en-US")}`, meta: "current",
    x: points.map((p) => p.achieved_return[x]), y: points.map((p) => p.achieved_return[y]),
    marker: { color: COLORS.front, size: 12, line: { color: "#fff", width: 1.5 } },
    hovertemplate: `${names[x]} %{x:.3~f}, ${names[y]} %{y:.3~f}<extra>front at step ${current.step}</extra>`,
  });
  node.dataset.fronts = String(count);
  node.dataset.view = all ? "all" : "pair";
  if (all) {
    // Explore's views of the same front: parallel coordinates and the scatter matrix.
    const front = { id: state.selected, names, points, known: null };
    const uirevision = `${state.selected}-all`;
    if (node.dataset.kind === "pair") purge(node);
    node.dataset.kind = "all";
    draw($("#evolution-parallel"), parallel(front, { uirevision, narrow: node.clientWidth < 640 }));
    draw(node, scatterMatrix(front, { uirevision })).then(wireEvolutionClicks);
    return;
  }
  if (node.dataset.kind === "all") purge(node);
  node.dataset.kind = "pair";
  data.at(-1).customdata = points.map((_, i) => i);
  draw(node, { data, layout: baseLayout({ uirevision: `${state.selected}-${x}-${y}`, hovermode: "closest", margin: { l: 64, r: 18, t: 36, b: 56 }, xaxis: axis(names[x]), yaxis: axis(names[y]) }) }).then(wireEvolutionClicks);
}

/** Switching between a cartesian plot and a scatter matrix: start the node afresh (listeners too). */
function purge(node) {
  Plotly.purge(node);
  delete node.dataset.wired;
}

/** A click on a point of the current front runs its command on the run's checkpoint, in Explore. */
function wireEvolutionClicks(node) {
  if (node.dataset.wired) return;
  node.dataset.wired = "yes";
  node.on("plotly_click", async (event) => {
    const hit = (event.points ?? []).find((p) => p.data?.meta === "current" || p.data?.meta === "front");
    if (!hit) return;
    const index = Array.isArray(hit.customdata) ? hit.customdata[0] : hit.customdata ?? hit.pointIndex;
    const current = state.fronts[state.frontIndex];
    const point = current?.points.filter((p) => p.achieved_return)[index];
    if (!point) return;
    // Time travel: the network of the evaluation shown, when the run kept it (asked afresh: a live
    // run keeps more, and thins old ones); else the run's checkpoint.
    const runId = state.selected;
    const kept = point.desired_return && (await keptSteps(runId)).has(current.step);
    const id = kept ? evaluationId(runId, current.step) : state.run?.checkpoint_id;
    if (!id || !point.desired_return) {
      banner.show("explore", "info", "This run has no checkpoint to explore yet: its points can be run once it has saved one.");
      return;
    }
    const params = new URLSearchParams({ checkpoint: id, return: point.desired_return.join(","), horizon: String(Math.round(point.desired_horizon)), seed: "0" });
    location.href = `/?${params}`;
  });
}

// ----------------------------------------------------------------------------- controls
function wireControls() {
  $("#front-step").addEventListener("input", (event) => {
    state.frontIndex = Number(event.target.value);
    $("#follow-latest").checked = state.frontIndex === state.fronts.length - 1;
    scheduleDraw();
  });
  $("#follow-latest").addEventListener("change", (event) => {
    if (event.target.checked) state.frontIndex = state.fronts.length - 1;
    scheduleDraw();
  });
  for (const id of ["#axis-x", "#axis-y", "#evolution-view"]) $(id).addEventListener("change", scheduleDraw);
  $("#stop-run").addEventListener("click", confirmStop);
  $("#start-form").addEventListener("submit", (event) => {
    event.preventDefault();
    startRun();
  });
  $("#preset").addEventListener("change", () => {
    const preset = state.presets?.find((p) => p.env === $("#preset").value);
    if (preset) $("#run-steps").value = String(preset.steps);
  });
}

async function loadPresets() {
  try {
    state.presets = await getJSON(paths.presets());
  } catch (error) {
    $("#start-error").textContent = `Could not load the presets: ${error.message}`;
    return;
  }
  const select = $("#preset");
  select.replaceChildren(...state.presets.map((p) => el("option", { value: p.env }, `${envName(p.env)}`)));
  select.disabled = false;
  $("#run-steps").value = String(state.presets[0]?.steps ?? 10000);
}

// The server's bound on a run's budget (limits.max_run_steps of GET /api/limits); until it has
// answered, only the server checks it (and plainError words its answer).
let maxRunSteps = Infinity;

/** A pydantic message ("body.steps: Input should be less than or equal to 100000000") in words. */
export function plainError(text) {
  const names = { steps: "Steps", seed: "Seed", env: "Task" };
  return String(text).replace(/body\.(\w+): Input should be (less|greater) than or equal to (\d+)/g, (_, field, side, bound) =>
    `${names[field] ?? field}: ${side === "less" ? "at most" : "at least"} ${Number(bound).toLocaleString("en-US")}`,
  );
}

function stepsError(text) {
  if (text === "") return "Steps: enter how many environment steps to train for.";
  if (!/^\d+$/.test(text)) return `Steps: “${text}” is not a whole number of environment steps.`;
  const steps = Number(text);
  if (steps < 1) return "Steps: at least 1.";
  if (steps > maxRunSteps) return `Steps: at most ${maxRunSteps.toLocaleString("en-US")} on this server (you asked for ${steps.toLocaleString("en-US")}).`;
  return "";
}

async function startRun() {
  const stepsText = $("#run-steps").value.trim().replace(/[,_ ]/g, "");
  const seedText = $("#run-seed").value.trim() || "0";
  $("#run-steps-error").textContent = stepsError(stepsText);
  $("#run-seed-error").textContent = /^\d+$/.test(seedText) && Number(seedText) < 2 ** 31 ? "" : "Seed: a whole number from 0 to 2147483647.";
  $("#start-error").textContent = "";
  if ($("#run-steps-error").textContent || $("#run-seed-error").textContent) return;
  const button = $("#start-run");
  button.disabled = true;
  try {
    const run = await postJSON(paths.runs(), { env: $("#preset").value, steps: Number(stepsText), seed: Number(seedText) });
    banner.show("started", "ok", `Started run ${run.id}. Its curves appear as soon as the trainer reports.`);
    setTimeout(() => banner.clear("started"), 5000);
    await refreshRuns();
    selectRun(run.id);
  } catch (error) {
    const text = error instanceof ApiError && error.busy ? `The server is already training as many runs as it allows. Stop one or wait for it to finish. (${error.message})` : plainError(error.message);
    $("#start-error").textContent = text;
  } finally {
    button.disabled = false;
  }
}

/** Stopping a run cannot be undone: the first press asks, a second one within 5 s stops it. */
function confirmStop() {
  const button = $("#stop-run");
  if (button.dataset.confirm === "yes") {
    clearTimeout(confirmTimer);
    delete button.dataset.confirm;
    stopRun();
    return;
  }
  button.dataset.confirm = "yes";
  button.textContent = "Really stop? Press again";
  banner.show("stopped", "warn", "Stopping ends the training now (it saves its checkpoint first) and cannot be undone. Press “Really stop?” again within 5 seconds to stop it.");
  confirmTimer = setTimeout(() => {
    delete button.dataset.confirm;
    banner.clear("stopped");
    renderRunHead();
  }, 5000);
}
let confirmTimer = null;

async function stopRun() {
  const id = state.selected;
  $("#stop-run").disabled = true;
  try {
    state.run = await postJSON(paths.stopRun(id), {});
    renderRunHead();
    banner.show("stopped", "info", "Stopping the run: it finishes its current iteration and saves its checkpoint.");
    setTimeout(() => banner.clear("stopped"), 5000);
  } catch (error) {
    banner.show("stopped", "error", `Could not stop the run: ${error.message}`);
    $("#stop-run").disabled = false;
  }
}

main().catch((error) => banner.show("fatal", "error", `The page failed to start: ${error.message}`));
