// The Compare page: overlay the fronts of several checkpoints of one task (and the task's known
// front and baseline fronts, where the server has them), with their scores side by side.

import { getJSON, paths } from "./api.js";
import { COLORS, axis, baseLayout, dominatedFlags, draw, frontCounts, seriesColor } from "./plots.js";
import { $, banner, el, envName, fmt, fmtSteps, renderHeader } from "./ui.js";

const SCORES = [
  { key: "hypervolume", label: "Hypervolume", better: "high" },
  { key: "hypervolume_ratio", label: "Of best possible", better: "high", percent: true },
  { key: "expected_utility", label: "Expected utility", better: "high" },
  { key: "cardinality", label: "Points", better: "high" },
  { key: "sparsity", label: "Sparsity", better: "low" },
  { key: "igd", label: "IGD", better: "low" },
  { key: "additive_epsilon", label: "Additive ε", better: "low" },
];

const state = {
  checkpoints: [],
  baselines: [],
  fronts: new Map(), // checkpoint id -> front response
  env: null,
  chosen: new Set(), // source keys: "ckpt:<id>", "base:<id>", "known"
};

async function main() {
  renderHeader("compare");
  try {
    state.checkpoints = (await getJSON(paths.checkpoints())).filter((c) => c.status === "ok");
  } catch (error) {
    banner.show("load", "error", `Could not list the checkpoints: ${error.message}`);
    return;
  }
  state.baselines = await loadBaselines();
  const envs = [...new Set([...state.checkpoints.map((c) => c.env_id), ...state.baselines.map((b) => b.env_id)])];
  const select = $("#task");
  if (!envs.length) {
    select.replaceChildren(el("option", {}, "No checkpoints on this server"));
    $("#sources").replaceChildren(el("p", { class: "empty" }, "Nothing to compare yet."));
    return;
  }
  select.replaceChildren(...envs.map((env) => el("option", { value: env }, `${envName(env)} (${state.checkpoints.filter((c) => c.env_id === env).length})`)));
  select.disabled = false;
  const params = new URLSearchParams(location.search);
  const env = envs.includes(params.get("env")) ? params.get("env") : envs[0];
  select.value = env;
  select.addEventListener("change", () => chooseEnv(select.value, null));
  const show = params.get("show");
  await chooseEnv(env, show ? show.split(",") : null);
}

/** Baseline fronts, if this server offers them (asked of the server; see SERVER_REQUESTS.md). */
async function loadBaselines() {
  try {
    const schema = await getJSON("/openapi.json");
    if (!schema?.paths?.[paths.baselines()]) return [];
    const baselines = await getJSON(paths.baselines());
    return Array.isArray(baselines) ? baselines.filter((b) => Array.isArray(b.points) && b.env_id) : [];
  } catch (error) {
    banner.show("baselines", "warn", `Baseline fronts are unavailable: ${error.message}`);
    return [];
  }
}

async function chooseEnv(env, show) {
  state.env = env;
  const checkpoints = state.checkpoints.filter((c) => c.env_id === env);
  try {
    await Promise.all(checkpoints.filter((c) => !state.fronts.has(c.id)).map(async (c) => state.fronts.set(c.id, await getJSON(paths.front(c.id)))));
  } catch (error) {
    banner.show("load", "error", `Could not load a front: ${error.message}`);
  }
  const known = checkpoints.map((c) => state.fronts.get(c.id)?.true_front).find(Boolean);
  const keys = [
    ...checkpoints.map((c) => `ckpt:${c.id}`),
    ...state.baselines.filter((b) => b.env_id === env).map((b) => `base:${b.id}`),
    ...(known ? ["known"] : []),
  ];
  // In links, a checkpoint is its id; baselines are "base:<id>" and the known front "known".
  state.chosen = new Set(show ? keys.filter((k) => show.includes(k.replace(/^ckpt:/, ""))) : keys.slice(0, 6));
  if (known && !show) state.chosen.add("known");
  renderSources(checkpoints, known);
  render();
}

function sources() {
  const env = state.env;
  const list = [];
  for (const c of state.checkpoints.filter((c) => c.env_id === env)) {
    const front = state.fronts.get(c.id);
    if (!front) continue;
    // The front's size is counted as Explore counts it (distinct outcomes no other point dominates).
    const metrics = { ...(c.metrics ?? {}), cardinality: frontCounts(front.points).onFront };
    list.push({ key: `ckpt:${c.id}`, label: c.id, sub: fmtSteps(c.steps), names: front.objective_names, points: front.points.map((p) => p.achieved_return), summary: c, metrics, href: `/?checkpoint=${encodeURIComponent(c.id)}`, kind: "checkpoint" });
  }
  for (const b of state.baselines.filter((b) => b.env_id === env)) {
    const flags = dominatedFlags(b.points);
    const points = b.points.map((p, i) => ({ achieved_return: p, dominated: flags[i] }));
    const metrics = { ...(b.metrics ?? {}), cardinality: frontCounts(points).onFront };
    list.push({ key: `base:${b.id}`, label: b.label ?? b.id, sub: b.algorithm ?? "baseline", title: b.source, names: b.objective_names, points: b.points, metrics, kind: "baseline" });
  }
  const known = list.map((s) => s.summary && state.fronts.get(s.summary.id)?.true_front).find(Boolean);
  if (known) list.push({ key: "known", label: "Best possible (known front)", sub: "the environment's true front", names: list[0]?.names, points: known, kind: "known" });
  list.forEach((s, k) => (s.color = s.kind === "known" ? COLORS.known : seriesColor(k)));
  return list;
}

function renderSources() {
  const all = sources();
  const group = (kind, title, items = all.filter((s) => s.kind === kind)) => {
    if (!items.length) return [];
    const toggle = (on) => {
      for (const s of items) on ? state.chosen.add(s.key) : state.chosen.delete(s.key);
      renderSources();
      render();
    };
    const actions = items.length > 2
      ? el("span", { class: "group-actions" }, el("button", { class: "btn btn-small btn-ghost", type: "button", onclick: () => toggle(true) }, "all"), el("button", { class: "btn btn-small btn-ghost", type: "button", onclick: () => toggle(false) }, "none"))
      : null;
    return [
      el("p", { class: "group-title" }, title, actions),
      el(
        "div",
        { class: "choice-list" },
        items.map((s) =>
          el(
            "label",
            { class: "choice", title: s.title ?? s.label },
            el("input", {
              type: "checkbox", checked: state.chosen.has(s.key), dataset: { key: s.key },
              onchange: (event) => {
                if (event.target.checked) state.chosen.add(s.key);
                else state.chosen.delete(s.key);
                render();
              },
            }),
            el("span", { class: "swatch", style: `background:${s.color}` }),
            // In an algorithm's group its name is the group's title: the seed says which.
            el("span", { class: s.kind === "checkpoint" ? "mono" : "" }, s.kind === "baseline" ? (s.label.match(/seed \d+/)?.[0] ?? s.label) : s.label),
            s.kind === "checkpoint" ? el("span", { class: "choice-sub" }, s.sub) : null,
          ),
        ),
      ),
    ];
  };
  // Baselines come one group per algorithm (its seeds side by side), not as one long list.
  const baselines = all.filter((s) => s.kind === "baseline");
  const algorithms = [...new Set(baselines.map((s) => s.sub))];
  $("#sources").replaceChildren(
    ...group("checkpoint", "Checkpoints"),
    ...algorithms.flatMap((algorithm) => {
      const items = baselines.filter((s) => s.sub === algorithm);
      const name = items[0].label.replace(/ \(seed \d+\)$/, "");
      return group("baseline", `Baseline: ${name}`, items);
    }),
    ...group("known", "Reference"),
  );
}

function render() {
  const shown = sources().filter((s) => state.chosen.has(s.key));
  const show = [...state.chosen].map((k) => k.replace(/^ckpt:/, ""));
  window.history.replaceState(null, "", `${location.pathname}?env=${encodeURIComponent(state.env)}&show=${show.map(encodeURIComponent).join(",")}`);
  const fronts = shown.filter((s) => s.kind !== "known");
  $("#overlay-count").textContent = `${fronts.length} front${fronts.length === 1 ? "" : "s"}`;
  const names = shown[0]?.names ?? sources()[0]?.names ?? [];
  $("#overlay-hint").textContent = names.length === 2
    ? `Higher is better on both axes (${names[0]} and ${names[1]}): the front nearest the top right is best. Hover a dot for its values.`
    : names.length === 3
      ? "Higher is better on every axis. Drag to turn the view; hover a dot for its values."
      : "Each line is one point of a front, crossing every objective at its value; higher is better on every axis. Below, the same points two objectives at a time.";
  drawOverlay(shown, names);
  renderScores(shown.filter((s) => s.kind !== "known"));
}

function drawOverlay(shown, names) {
  const host = $("#overlay-plots");
  const dims = names.length;
  const ids = dims <= 3 ? ["compare-plot"] : ["compare-parallel", "compare-splom"];
  if (host.dataset.dims !== String(dims)) {
    for (const node of host.querySelectorAll(".js-plotly-plot")) Plotly.purge(node);
    host.replaceChildren(...ids.map((id) => el("div", { id, class: `plot ${id === "compare-splom" ? "plot-compare-splom" : id === "compare-parallel" ? "plot-parallel" : "plot-compare"}` })));
    host.dataset.dims = String(dims);
  }
  const uirevision = state.env;
  const hover = (s) => s.points.map((p) => `<b>${s.label}</b><br>${names.map((n, k) => `${n} <b>${fmt(p[k])}</b>`).join(" · ")}`);
  if (dims === 2) {
    const data = shown.map((s) => {
      const order = s.kind === "known" ? [...s.points].sort((a, b) => a[0] - b[0]) : s.points;
      return {
        type: "scatter", mode: s.kind === "known" ? "lines+markers" : "markers", name: s.label, x: order.map((p) => p[0]), y: order.map((p) => p[1]), meta: s.key,
        marker: s.kind === "known" ? { color: "rgba(0,0,0,0)", size: 16, line: { color: s.color, width: 1.5 } } : { color: s.color, size: 11, opacity: 0.85, line: { color: "#fff", width: 1 }, symbol: s.kind === "baseline" ? "square" : "circle" },
        line: { color: s.color, width: 1.5, dash: "dot" }, text: hover({ ...s, points: order }), hovertemplate: "%{text}<extra></extra>",
      };
    });
    draw($("#compare-plot"), { data, layout: baseLayout({ uirevision, hovermode: "closest", xaxis: axis(names[0]), yaxis: axis(names[1]), margin: { l: 64, r: 18, t: 40, b: 56 } }) });
  } else if (dims === 3) {
    const data = shown.map((s) => ({
      type: "scatter3d", mode: "markers", name: s.label, x: s.points.map((p) => p[0]), y: s.points.map((p) => p[1]), z: s.points.map((p) => p[2]), meta: s.key,
      marker: { color: s.color, size: 5 }, text: hover(s), hovertemplate: "%{text}<extra></extra>",
    }));
    const sceneAxis = (title) => ({ title: { text: title }, gridcolor: COLORS.grid });
    draw($("#compare-plot"), { data, layout: baseLayout({ uirevision, margin: { l: 0, r: 0, t: 30, b: 0 }, scene: { xaxis: sceneAxis(names[0]), yaxis: sceneAxis(names[1]), zaxis: sceneAxis(names[2]) } }) });
  } else {
    const rows = [];
    const colour = [];
    const n = Math.max(1, shown.length);
    shown.forEach((s, k) => {
      for (const p of s.points) {
        rows.push(p);
        colour.push((k + 0.5) / n);
      }
    });
    const colorscale = shown.flatMap((s, k) => [[k / n, s.color], [(k + 1) / n, s.color]]);
    draw($("#compare-parallel"), {
      data: [{
        type: "parcoords", line: { color: colour, cmin: 0, cmax: 1, colorscale: colorscale.length ? colorscale : [[0, COLORS.front], [1, COLORS.front]] },
        dimensions: names.map((name, k) => ({ label: name, values: rows.map((r) => r[k]) })), labelangle: 0, labelfont: { size: 13 }, tickfont: { size: 11 },
      }],
      layout: baseLayout({ uirevision, margin: { l: 60, r: 60, t: 48, b: 24 } }),
    });
    const data = shown.map((s) => ({
      type: "splom", name: s.label, meta: s.key, dimensions: names.map((name, k) => ({ label: name, values: s.points.map((p) => p[k]) })),
      showupperhalf: false, diagonal: { visible: false }, marker: { color: s.color, size: 8, opacity: 0.85 }, text: hover(s), hovertemplate: "%{text}<extra></extra>",
    }));
    draw($("#compare-splom"), { data, layout: baseLayout({ uirevision, hovermode: "closest", margin: { l: 70, r: 16, t: 40, b: 60 } }) });
  }
  host.dataset.sources = String(shown.length);
}

function renderScores(shown) {
  const table = $("#scores");
  const value = (c, key) => c.metrics?.[key];
  const scores = SCORES.filter((s) => shown.some((c) => value(c, s.key) !== undefined && value(c, s.key) !== null));
  const best = Object.fromEntries(scores.map((s) => {
    const values = shown.map((c) => value(c, s.key)).filter((v) => v !== null && v !== undefined);
    return [s.key, s.better === "high" ? Math.max(...values) : Math.min(...values)];
  }));
  const head = el("thead", {}, el("tr", {}, el("th", {}, "Front"), el("th", { class: "num" }, "Training"), ...scores.map((s) => el("th", { class: "num", title: s.better === "high" ? "higher is better" : "lower is better" }, `${s.label} ${s.better === "high" ? "↑" : "↓"}`))));
  const rows = shown.map((c) =>
    el(
      "tr",
      { dataset: { key: c.key } },
      el(
        "td",
        { dataset: { label: "Front" } },
        el("span", { class: "swatch", style: `background:${c.color};display:inline-block;margin-right:0.5rem;vertical-align:middle` }),
        c.href ? el("a", { href: c.href, class: "mono" }, c.label) : el("span", {}, c.label),
      ),
      el("td", { class: "num", dataset: { label: "Training" } }, c.summary ? fmtSteps(c.summary.steps) : "—"),
      ...scores.map((s) => {
        const v = value(c, s.key);
        const isBest = shown.length > 1 && v !== null && v !== undefined && v === best[s.key];
        const text = v === null || v === undefined ? "—" : s.percent ? `${Math.round(v * 100)}%` : fmt(v);
        return el("td", { class: `num${isBest ? " best" : ""}`, dataset: { score: s.key, label: s.label } }, isBest ? `★ ${text}` : text);
      }),
    ),
  );
  table.replaceChildren(head, el("tbody", {}, rows.length ? rows : [el("tr", {}, el("td", { colspan: String(scores.length + 2), class: "empty" }, "Tick a front to see its scores."))]));
}

main().catch((error) => banner.show("fatal", "error", `The page failed to start: ${error.message}`));
