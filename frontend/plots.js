// Figures for Plotly (the global `Plotly` from /vendor/plotly.min.js): the Pareto front in the
// shape that suits its number of objectives, the episode's charts and the training curves.
// Every figure is built from plain data and drawn with Plotly.react, so redrawing keeps the
// zoom (uirevision) and costs only what changed.

import { fmt } from "./ui.js";

export const COLORS = {
  front: "#4338ca",
  frontFill: "rgba(67, 56, 202, 0.16)",
  desired: "#d97706",
  achieved: "#e11d48",
  known: "#94a3b8",
  dominated: "#8b93a7",
  history: "rgba(100, 116, 139, 0.55)",
  grid: "#e6e8ef",
  zero: "#c9cdd8",
  text: "#1e2433",
  muted: "#5d6579",
  ghost: "#94a3b8",
};

/** Distinct colours for series (objectives, checkpoints, actions). */
export const PALETTE = ["#4338ca", "#0d9488", "#db2777", "#d97706", "#2563eb", "#7c3aed", "#059669", "#dc2626"];

/**
 * Colour k of a series: the palette first, then, greedily, the candidate colour farthest (in RGB)
 * from every colour already given, so even a few dozen series keep telling apart.
 */
export function seriesColor(k) {
  while (SERIES.length <= k) {
    let best = null;
    let bestDistance = -1;
    for (const candidate of CANDIDATES) {
      const distance = Math.min(...SERIES.map((c) => rgbDistance(hexRgb(c), candidate.rgb)));
      if (distance > bestDistance) [best, bestDistance] = [candidate, distance];
    }
    if (!best) break;
    SERIES.push(best.hex);
  }
  return SERIES[k] ?? PALETTE[k % PALETTE.length];
}

const SERIES = [...PALETTE];
const hexRgb = (hex) => [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
const rgbDistance = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
// Saturated hues at three lightnesses: dark enough to read on white, never near-grey.
const CANDIDATES = [30, 42, 54].flatMap((lightness) =>
  Array.from({ length: 36 }, (_, h) => {
    const rgb = hslRgb(h * 10, 0.7, lightness / 100);
    return { rgb, hex: `#${rgb.map((v) => v.toString(16).padStart(2, "0")).join("")}` };
  }),
);

function hslRgb(hue, saturation, lightness) {
  const a = saturation * Math.min(lightness, 1 - lightness);
  const channel = (n) => {
    const k = (n + hue / 30) % 12;
    return Math.round(255 * (lightness - a * Math.max(-1, Math.min(k - 3, 9 - k, 1))));
  };
  return [channel(0), channel(8), channel(4)];
}

/** For each return vector, whether another one dominates it (at least as good everywhere, better somewhere). */
export function dominatedFlags(rows) {
  return rows.map((mine) => rows.some((other) => other !== mine && other.every((v, k) => v >= mine[k]) && other.some((v, k) => v > mine[k])));
}

export const FONT = 'Inter, "Segoe UI", system-ui, -apple-system, Roboto, "Helvetica Neue", Arial, sans-serif';

export const PLOT_CONFIG = {
  responsive: true,
  displaylogo: false,
  modeBarButtonsToRemove: ["lasso2d", "select2d", "autoScale2d"],
  toImageButtonOptions: { format: "png", scale: 2 },
};

export function baseLayout(extra = {}) {
  return {
    font: { family: FONT, size: 13, color: COLORS.text },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#ffffff",
    margin: { l: 64, r: 18, t: 18, b: 56 },
    hoverlabel: { font: { family: FONT, size: 13 }, bgcolor: "#ffffff", bordercolor: "#cfd3de", align: "left" },
    legend: { orientation: "h", x: 0, y: 1.02, yanchor: "bottom", font: { size: 12 }, bgcolor: "rgba(0,0,0,0)" },
    ...extra,
  };
}

export function axis(title, extra = {}) {
  return {
    title: { text: title, standoff: 8 },
    gridcolor: COLORS.grid,
    zerolinecolor: COLORS.zero,
    linecolor: "#c9cdd8",
    ticks: "outside",
    tickcolor: "#c9cdd8",
    automargin: true,
    ...extra,
  };
}

/** Draw (or redraw) a figure into `node`; resolves when drawn. */
export function draw(node, figure, config = {}) {
  return Plotly.react(node, figure.data, figure.layout, { ...PLOT_CONFIG, ...config });
}

// ----------------------------------------------------------------------------- fronts
/**
 * The data every front figure is built from.
 * front = {id, names, points: [{desired_return, desired_horizon, achieved_return, length}], known}
 * query = {desired_return, desired_horizon, achieved_return (null while running)} or null
 */
export function hoverText(names, point, title) {
  const pairs = (values) => names.map((name, i) => `${name} <b>${fmt(values[i])}</b>`).join(" · ");
  const lines = [`<b>${title}</b>`, `Achieved: ${pairs(point.achieved_return)}`];
  if (point.length !== undefined && point.length !== null) lines[1] += ` in ${fmt(point.length)} steps`;
  lines.push(`Command: ${pairs(point.desired_return)} in ${fmt(point.desired_horizon)} steps`);
  lines.push("<i>Click to roll out this command</i>");
  return lines.join("<br>");
}

function frontHover(front) {
  return front.points.map((p, i) =>
    hoverText(front.names, p, p.dominated ? `Point ${i + 1} · dominated (another point did at least as well on every objective)` : `Front point ${i + 1}`),
  );
}

/**
 * How many outcomes are on the front: distinct returns no other point dominates. The one count every
 * page shows; dominated evaluation results are drawn hollow and counted apart.
 */
export function frontCounts(points) {
  const key = (p) => p.achieved_return.map((v) => fmt(v, 4)).join("|");
  const onFront = new Set(points.filter((p) => !p.dominated).map(key)).size;
  return { onFront, dominated: points.filter((p) => p.dominated).length, total: points.length };
}

/**
 * Per-point marker styles of a front trace: filled on the front, hollow and grey when dominated.
 * WebGL traces (splom, scatter3d) take one outline for all points, so there the colour says it.
 */
function frontMarker(front, size, lineWidth, { webgl = false } = {}) {
  const dominated = front.points.map((p) => Boolean(p.dominated));
  if (webgl) {
    return {
      color: dominated.map((d) => (d ? COLORS.dominated : COLORS.front)),
      size,
      symbol: dominated.map((d) => (d ? "circle-open" : "circle")),
      line: { color: "#ffffff", width: lineWidth },
    };
  }
  // An open symbol is stroked in the marker colour, so a dominated dot's colour is its outline.
  return {
    color: dominated.map((d) => (d ? COLORS.dominated : COLORS.front)),
    size,
    symbol: dominated.map((d) => (d ? "circle-open" : "circle")),
    line: { color: dominated.map((d) => (d ? COLORS.dominated : "#ffffff")), width: dominated.map((d) => (d ? 2 : lineWidth)) },
  };
}

/** The front's legend entry, drawn as a front dot whatever the first point's style. */
function frontKey(front) {
  return {
    type: "scatter", mode: "markers", name: "What the policy learned (front)", x: [null], y: [null], hoverinfo: "skip", meta: "front-key",
    marker: { color: COLORS.front, size: 12, line: { color: "#ffffff", width: 1.5 } }, visible: front.points.length ? true : "legendonly",
  };
}

/** A legend entry (no data) saying what a hollow dot is, when the front has any. */
function dominatedKey(front) {
  if (!front.points.some((p) => p.dominated)) return [];
  return [{
    type: "scatter", mode: "markers", name: "Dominated by another point", x: [null], y: [null], hoverinfo: "skip", meta: "dominated-key",
    marker: { color: COLORS.dominated, size: 11, symbol: "circle-open", line: { color: COLORS.dominated, width: 2 } },
  }];
}

function queryHover(names, query, which) {
  const values = which === "desired" ? query.desired_return : query.achieved_return;
  const label = which === "desired" ? "You asked for" : "The policy achieved";
  return `<b>${label}</b><br>${names.map((n, i) => `${n} <b>${fmt(values[i])}</b>`).join(" · ")}`;
}

const col = (rows, k) => rows.map((row) => row[k]);

/** A 2-D front: x and y are objective indices (axis pickers pass others than 0 and 1). */
export function front2D(front, { x = 0, y = 1, query = null, history = [], uirevision, clickAnywhere = true, height } = {}) {
  const names = front.names;
  const achieved = front.points.map((p) => p.achieved_return);
  const data = [];
  if (front.known?.length && names.length === 2) {
    const known = [...front.known].sort((a, b) => a[x] - b[x]);
    data.push({
      type: "scatter", mode: "lines+markers", name: "Best possible (known front)", x: col(known, x), y: col(known, y),
      line: { color: COLORS.known, width: 1.5, dash: "dot" }, marker: { color: "rgba(0,0,0,0)", size: 16, line: { color: COLORS.known, width: 1.5 } },
      hoverinfo: "skip", meta: "known",
    });
  }
  if (history.length) {
    data.push({
      type: "scatter", mode: "markers", name: "Earlier queries", x: history.map((h) => h.achieved_return[x]), y: history.map((h) => h.achieved_return[y]),
      marker: { color: COLORS.history, size: 8, symbol: "circle-open", line: { width: 1.5 } },
      text: history.map((h) => queryHover(names, h, "achieved")), hovertemplate: "%{text}<extra></extra>", meta: "history",
    });
  }
  data.push({
    type: "scatter", mode: "markers", name: "What the policy learned (front)", x: col(achieved, x), y: col(achieved, y),
    customdata: front.points.map((_, i) => i), text: frontHover(front), hovertemplate: "%{text}<extra></extra>",
    marker: frontMarker(front, 12, 1.5), meta: "front", showlegend: false,
  });
  data.push(frontKey(front), ...dominatedKey(front));
  const annotations = [];
  if (query) {
    data.push({
      type: "scatter", mode: "markers", name: "You asked for", x: [query.desired_return[x]], y: [query.desired_return[y]],
      marker: { color: "rgba(0,0,0,0)", size: 16, symbol: "diamond", line: { color: COLORS.desired, width: 3 } },
      text: [queryHover(names, query, "desired")], hovertemplate: "%{text}<extra></extra>", meta: "desired",
    });
    if (query.achieved_return) {
      data.push({
        type: "scatter", mode: "markers", name: "The policy achieved", x: [query.achieved_return[x]], y: [query.achieved_return[y]],
        marker: { color: COLORS.achieved, size: 15, symbol: "star", line: { color: "#ffffff", width: 1 } },
        text: [queryHover(names, query, "achieved")], hovertemplate: "%{text}<extra></extra>", meta: "achieved",
      });
      const moved = Math.abs(query.achieved_return[x] - query.desired_return[x]) + Math.abs(query.achieved_return[y] - query.desired_return[y]);
      if (moved > 1e-9) {
        annotations.push({
          x: query.achieved_return[x], y: query.achieved_return[y], ax: query.desired_return[x], ay: query.desired_return[y],
          xref: "x", yref: "y", axref: "x", ayref: "y", text: "", showarrow: true, arrowhead: 3, arrowsize: 1.3, arrowwidth: 2,
          arrowcolor: COLORS.achieved, standoff: 8, startstandoff: 8,
        });
      }
    }
  }
  const layout = baseLayout({
    uirevision, hovermode: "closest", clickanywhere: clickAnywhere, dragmode: "zoom", annotations,
    xaxis: axis(names[x]), yaxis: axis(names[y]), margin: { l: 64, r: 18, t: 40, b: 56 },
  });
  if (height) layout.height = height;
  return { data, layout };
}

/** A 3-D front (three objectives), with the query drawn as a line from asked to achieved. */
export function front3D(front, { query = null, uirevision, dims = [0, 1, 2] } = {}) {
  const names = front.names;
  const [a, b, c] = dims;
  const achieved = front.points.map((p) => p.achieved_return);
  const data = [{
    type: "scatter3d", mode: "markers", name: "What the policy learned (front)", x: col(achieved, a), y: col(achieved, b), z: col(achieved, c),
    customdata: front.points.map((_, i) => i), text: frontHover(front), hovertemplate: "%{text}<extra></extra>",
    marker: frontMarker(front, 5, 0.5, { webgl: true }), meta: "front",
  }];
  if (query) {
    const ends = query.achieved_return ? [query.desired_return, query.achieved_return] : [query.desired_return];
    data.push({
      type: "scatter3d", mode: query.achieved_return ? "lines+markers" : "markers", name: "Asked → achieved",
      x: ends.map((v) => v[a]), y: ends.map((v) => v[b]), z: ends.map((v) => v[c]),
      marker: { color: [COLORS.desired, COLORS.achieved].slice(0, ends.length), size: 7, symbol: ["diamond-open", "diamond"].slice(0, ends.length) },
      line: { color: COLORS.achieved, width: 5 },
      text: [queryHover(names, query, "desired"), query.achieved_return && queryHover(names, query, "achieved")].filter(Boolean),
      hovertemplate: "%{text}<extra></extra>", meta: "query",
    });
  }
  const sceneAxis = (title) => ({ title: { text: title }, gridcolor: COLORS.grid, backgroundcolor: "#ffffff", showbackground: true, zerolinecolor: COLORS.zero });
  return {
    data,
    layout: baseLayout({
      uirevision, margin: { l: 0, r: 0, t: 30, b: 0 },
      scene: { xaxis: sceneAxis(names[a]), yaxis: sceneAxis(names[b]), zaxis: sceneAxis(names[c]), aspectmode: "cube", camera: { eye: { x: 1.6, y: 1.4, z: 1.0 } } },
    }),
  };
}

/** The three 2-D projections of a 3-objective front, side by side. */
export function projections(front, { query = null, uirevision } = {}) {
  const pairs = [[0, 1], [0, 2], [1, 2]];
  const data = [];
  const layout = baseLayout({ uirevision, hovermode: "closest", showlegend: false, margin: { l: 56, r: 12, t: 12, b: 52 }, annotations: [] });
  const gap = 0.07;
  const width = (1 - gap * 2) / 3;
  pairs.forEach(([x, y], k) => {
    const suffix = k === 0 ? "" : String(k + 1);
    const sub = front2D(front, { x, y, query });
    for (const trace of sub.data) data.push({ ...trace, xaxis: `x${suffix}`, yaxis: `y${suffix}`, showlegend: false });
    for (const note of sub.layout.annotations) layout.annotations.push({ ...note, xref: `x${suffix}`, yref: `y${suffix}`, axref: `x${suffix}`, ayref: `y${suffix}` });
    layout[`xaxis${suffix}`] = axis(front.names[x], { domain: [k * (width + gap), k * (width + gap) + width], anchor: `y${suffix}` });
    layout[`yaxis${suffix}`] = axis(front.names[y], { anchor: `x${suffix}` });
  });
  return { data, layout };
}

/** Parallel coordinates for four or more objectives: one line per front point, the query on top. */
export function parallel(front, { query = null, uirevision, ranges = null, narrow = false } = {}) {
  const rows = front.points.map((p) => p.achieved_return);
  const colour = front.points.map((p) => (p.dominated ? 0.25 : 0));
  if (query) {
    rows.push(query.desired_return);
    colour.push(0.5);
    if (query.achieved_return) {
      rows.push(query.achieved_return);
      colour.push(1);
    }
  }
  return {
    data: [{
      type: "parcoords", meta: "front",
      line: { color: colour, cmin: 0, cmax: 1, colorscale: [[0, COLORS.front], [0.25, COLORS.dominated], [0.5, COLORS.desired], [1, COLORS.achieved]], showscale: false },
      // On a phone the axes stand ~80 px apart: one word a line keeps the titles from running together.
      dimensions: front.names.map((name, k) => ({ label: narrow ? name.split(" ").join("<br>") : name, values: col(rows, k), range: ranges?.[k] })),
      labelfont: { size: narrow ? 11 : 13, color: COLORS.text }, tickfont: { size: 11, color: COLORS.muted }, rangefont: { size: 10, color: narrow ? "rgba(0,0,0,0)" : COLORS.muted }, // no room for the range over a 3-line title
      labelangle: 0, labelside: "top",
    }],
    layout: baseLayout({ uirevision, margin: narrow ? { l: 40, r: 40, t: 96, b: 24 } : { l: 60, r: 60, t: 48, b: 24 } }),
  };
}

/** A scatter matrix (lower triangle) for four or more objectives; hover and click like the 2-D plot. */
export function scatterMatrix(front, { query = null, uirevision } = {}) {
  const names = front.names;
  const dimensions = (rows) => names.map((name, k) => ({ label: name, values: col(rows, k) }));
  const achieved = front.points.map((p) => p.achieved_return);
  const data = [{
    type: "splom", name: "What the policy learned (front)", dimensions: dimensions(achieved), meta: "front",
    customdata: front.points.map((_, i) => i), text: frontHover(front), hovertemplate: "%{text}<extra></extra>",
    showupperhalf: false, diagonal: { visible: false },
    marker: frontMarker(front, 9, 1, { webgl: true }),
  }];
  if (query) {
    data.push({
      type: "splom", name: "You asked for", dimensions: dimensions([query.desired_return]), meta: "desired",
      text: [queryHover(names, query, "desired")], hovertemplate: "%{text}<extra></extra>", showupperhalf: false, diagonal: { visible: false },
      marker: { color: COLORS.desired, size: 13, symbol: "diamond-open", line: { color: COLORS.desired, width: 2.5 } },
    });
    if (query.achieved_return) {
      data.push({
        type: "splom", name: "The policy achieved", dimensions: dimensions([query.achieved_return]), meta: "achieved",
        text: [queryHover(names, query, "achieved")], hovertemplate: "%{text}<extra></extra>", showupperhalf: false, diagonal: { visible: false },
        marker: { color: COLORS.achieved, size: 13, symbol: "diamond" },
      });
    }
  }
  const layout = baseLayout({ uirevision, hovermode: "closest", dragmode: "zoom", margin: { l: 70, r: 16, t: 36, b: 60 } });
  // Lower triangle without the diagonal: rows 2..n and columns 1..n-1 are the visible panels.
  const n = names.length;
  for (let k = 0; k < n; k++) {
    const suffix = k === 0 ? "" : String(k + 1);
    layout[`xaxis${suffix}`] = axis(k < n - 1 ? names[k] : "", { title: { text: k < n - 1 ? names[k] : "", font: { size: 12 } }, tickfont: { size: 10 }, showticklabels: k < n - 1 });
    layout[`yaxis${suffix}`] = axis(k > 0 ? names[k] : "", { title: { text: k > 0 ? names[k] : "", font: { size: 12 } }, tickfont: { size: 10 }, showticklabels: k > 0 });
  }
  return { data, layout };
}

// ----------------------------------------------------------------------------- the episode
/** Axis domains of a rows × cols grid of subplots, with titles as annotations above each. */
export function grid(count, cols, { gapX = 0.08, gapY = 0.16 } = {}) {
  const rows = Math.ceil(count / cols);
  const width = (1 - gapX * (cols - 1)) / cols;
  const height = (1 - gapY * (rows - 1)) / rows;
  return Array.from({ length: count }, (_, k) => {
    const r = Math.floor(k / cols);
    const c = k % cols;
    const x0 = c * (width + gapX);
    const y1 = 1 - r * (height + gapY);
    return { suffix: k === 0 ? "" : String(k + 1), x: [x0, x0 + width], y: [y1 - height, y1] };
  });
}

/** Steps are whole numbers: on short episodes, one tick per step rather than 0.5, 1.5, ... */
function stepTicks(span) {
  return span <= 12 ? { dtick: 1, tick0: 0 } : {};
}

/**
 * Accrued return per objective against time, one small chart each (objectives have different
 * scales), with the desired return as a dashed reference line and an optional time cursor.
 */
export function episodeReturns(names, { desired, horizon, steps, cursor = null, uirevision }) {
  const cols = names.length <= 2 ? names.length : 2;
  const cells = grid(names.length, cols, { gapY: names.length > 2 ? 0.14 : 0.16 });
  const t = [0, ...steps.map((s) => s.t + 1)];
  const xMax = Math.max(horizon, t[t.length - 1], 1);
  const data = [];
  const layout = baseLayout({ uirevision, showlegend: false, hovermode: "x unified", margin: { l: 56, r: 16, t: 30, b: 44 }, annotations: [], shapes: [] });
  names.forEach((name, k) => {
    const { suffix, x, y } = cells[k];
    const accrued = [0, ...steps.map((s) => s.accrued_return[k])];
    data.push({
      type: "scatter", mode: "lines", name: `${name} so far`, x: t, y: accrued, xaxis: `x${suffix}`, yaxis: `y${suffix}`,
      line: { color: COLORS.front, width: 2.5, shape: "hv" }, hovertemplate: `${name} so far: %{y:.3~f}<extra></extra>`,
    });
    data.push({
      type: "scatter", mode: "lines", name: `${name} asked`, x: [0, xMax], y: [desired[k], desired[k]], xaxis: `x${suffix}`, yaxis: `y${suffix}`,
      line: { color: COLORS.desired, width: 2, dash: "dash" }, hovertemplate: `asked: %{y:.3~f}<extra></extra>`,
    });
    const bottom = k >= names.length - cols;
    layout[`xaxis${suffix}`] = axis(bottom ? "step" : "", { domain: x, anchor: `y${suffix}`, range: [0, xMax], showticklabels: bottom, title: { text: bottom ? "step" : "", standoff: 4 }, ...stepTicks(xMax) });
    layout[`yaxis${suffix}`] = axis("", { domain: y, anchor: `x${suffix}` });
    layout.annotations.push({
      text: `<b>${name}</b> <span style="color:${COLORS.desired}">– – asked ${fmt(desired[k])}</span>`, showarrow: false,
      xref: "paper", yref: "paper", x: x[0], y: y[1], xanchor: "left", yanchor: "bottom", yshift: 4, font: { size: 12 },
    });
    if (cursor !== null) {
      layout.shapes.push({ type: "line", xref: `x${suffix}`, yref: `y${suffix} domain`, x0: cursor, x1: cursor, y0: 0, y1: 1, line: { color: COLORS.muted, width: 1.5, dash: "dot" } });
    }
  });
  return { data, layout };
}

/** The actions the policy took, one line per action dimension, within the action bounds. */
export function episodeActions(actionLabels, { steps, bounds = null, horizon, cursor = null, uirevision }) {
  const t = steps.map((s) => s.t);
  const data = actionLabels.map((label, k) => ({
    type: "scatter", mode: "lines", name: label, x: t, y: steps.map((s) => s.action[k]),
    line: { color: PALETTE[(k + 4) % PALETTE.length], width: 2, shape: "hv" }, hovertemplate: `${label}: %{y:.3~f}<extra></extra>`,
  }));
  const yaxis = axis("action");
  if (bounds) yaxis.range = [Math.min(...bounds.low) - 0.05, Math.max(...bounds.high) + 0.05];
  const shapes = cursor === null ? [] : [{ type: "line", xref: "x", yref: "y domain", x0: cursor, x1: cursor, y0: 0, y1: 1, line: { color: COLORS.muted, width: 1.5, dash: "dot" } }];
  return {
    data,
    layout: baseLayout({
      uirevision, hovermode: "x unified", shapes, showlegend: actionLabels.length > 1, margin: { l: 56, r: 16, t: 26, b: 44 },
      xaxis: axis("step", { range: [0, Math.max(horizon - 1, t[t.length - 1] ?? 0, 1)], ...stepTicks(horizon) }), yaxis,
    }),
  };
}

// ----------------------------------------------------------------------------- training curves
/** Exponential moving average, debiased (as TensorBoard smooths its curves). */
export function smooth(values, weight = 0.9) {
  let average = 0;
  return values.map((value, k) => {
    average = weight * average + (1 - weight) * value;
    return average / (1 - weight ** (k + 1));
  });
}

/**
 * One training curve (a metric over environment steps); several series share the axes. Long, noisy
 * series are drawn faintly as they are, with a smoothed line on top.
 */
export function curve(title, series, { uirevision, yTitle = "", logY = false } = {}) {
  const data = [];
  series.forEach((s, k) => {
    const color = s.color ?? PALETTE[k % PALETTE.length];
    const long = s.x.length > 40;
    // Copies: Plotly.react only notices new data through new arrays (the caller appends in place).
    data.push({
      type: "scatter", mode: s.x.length > 60 ? "lines" : "lines+markers", name: s.name, x: s.x.slice(), y: s.y.slice(), meta: s.meta ?? s.name,
      line: { color, width: long ? 1 : 2 }, marker: { size: 5 }, opacity: long ? 0.3 : 1, showlegend: !long,
      hovertemplate: long ? `${s.name}: %{y:.4~g}<extra></extra>` : `${s.name}: %{y:.4~g} at step %{x:,}<extra></extra>`,
    });
    if (long) {
      const y = logY ? smooth(s.y.map(Math.log10)).map((v) => 10 ** v) : smooth(s.y);
      data.push({
        type: "scatter", mode: "lines", name: s.name, x: s.x.slice(), y, meta: `${s.meta ?? s.name} (smoothed)`,
        line: { color, width: 2.2 }, hovertemplate: `${s.name} (smoothed): %{y:.4~g}<extra>step %{x:,}</extra>`,
      });
    }
  });
  const yaxis = logY ? axis(yTitle, { type: "log", exponentformat: "power" }) : axis(yTitle, { tickformat: "~g" });
  return {
    data,
    layout: baseLayout({
      uirevision, hovermode: "x unified", showlegend: series.length > 1, margin: { l: 60, r: 14, t: 12, b: 40 },
      legend: { orientation: "h", x: 0, y: 1.0, yanchor: "bottom", font: { size: 11 } },
      xaxis: axis("environment steps", { tickformat: "~s" }), yaxis,
    }),
  };
}

