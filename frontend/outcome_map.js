// Explore's command-to-outcome map and constraints (issue 20, items 1 and 3).
//
// The map: POST /api/checkpoints/{id}/outcome-map rolls a grid of commands out once each and
// streams the cells as NDJSON (server/protocol.py's map, map_cells, map_done, map_error; their
// fields are in PROTOCOL.outcome_map). Each cell is coloured by its worst shortfall (the server's,
// agent/evaluation.py's), shows its achieved return on hover and plays its command on click. From
// the keyboard (issue 18 item 12's reach for the map): Tab focuses the map, the arrow keys (Home,
// End, Page Up, Page Down) move an outlined current cell, a polite live region says in words what
// the hover says, and Enter or Space plays the cell as a click does.
//
// Constraints: bounds per objective ("at least", "at most"). Front points and map cells whose
// achieved return breaks a bound are greyed; the one that meets every bound with the most room
// (the smallest of its margins, each a share of the objective's range on the front, is largest)
// is proposed and played; the episode's result says which bounds held, and the reliability API
// (POST .../reliability) says how often they hold over seeds.

import { ApiError, postJSON, token } from "./api.js";
import { COLORS, axis, baseLayout, draw } from "./plots.js";
import { PROTOCOL } from "./protocol.js";
import { $, el, fmt } from "./ui.js";

export const SIZES = [10, 20, 30];
const URL_KEYS = ["map", "map_x", "map_y", "map_held", "at_least", "at_most"];
const DEFAULT_SIZE = 20;
const RELIABILITY_RUNS = 10;
const SHORTFALL_TOP = 0.5; // colour scale: 0 (delivered) to 50% of the range short, and beyond
const GREY_VALUE = -0.1; // where a cell that breaks a bound sits on the colour scale
const GREY = "#d5d9e1";
const MOVES = {
  ArrowLeft: ({ row, column }) => ({ row, column: column - 1 }),
  ArrowRight: ({ row, column }) => ({ row, column: column + 1 }),
  ArrowUp: ({ row, column }) => ({ row: row + 1, column }), // row 0 is the lowest y, at the bottom
  ArrowDown: ({ row, column }) => ({ row: row - 1, column }),
  Home: ({ row }) => ({ row, column: 0 }),
  End: ({ row }) => ({ row, column: Infinity }),
  PageUp: ({ column }) => ({ row: Infinity, column }),
  PageDown: ({ column }) => ({ row: 0, column }),
};

export const outcomeMapPath = (id) => `/api/checkpoints/${encodeURIComponent(id)}/outcome-map`;
const reliabilityPath = (id) => `/api/checkpoints/${encodeURIComponent(id)}/reliability`;

/** A streamed line checked against the generated table: a known type with exactly its fields. */
export function checkMapMessage(message) {
  const spec = PROTOCOL.outcome_map.messages[message?.type];
  if (!spec) throw new Error(`unexpected outcome-map message type ${JSON.stringify(message?.type)}`);
  const fields = Object.keys(message).filter((key) => key !== "type");
  const unknown = fields.filter((key) => !(key in spec));
  const missing = Object.keys(spec).filter((key) => !(key in message) && !("default" in spec[key]));
  if (unknown.length || missing.length) throw new Error(`outcome-map message ${message.type}: unknown ${unknown.join(", ") || "none"}, missing ${missing.join(", ") || "none"}`);
  return message;
}

/** POST a map request and call onMessage for each line as it arrives; resolves at the stream's end. */
export async function streamMap(checkpoint, body, { signal, onMessage }) {
  const headers = { "Content-Type": "application/json", Accept: "application/x-ndjson" };
  const saved = token();
  if (saved) headers.Authorization = `Bearer ${saved}`;
  let response;
  try {
    response = await fetch(outcomeMapPath(checkpoint), { method: "POST", headers, body: JSON.stringify(body), signal });
  } catch (error) {
    if (error.name === "AbortError") throw error;
    throw new ApiError(0, "The server cannot be reached. Is `pcn serve` still running?");
  }
  if (!response.ok) {
    const data = await response.json().catch(() => null);
    throw new ApiError(response.status, data?.detail ?? `The map could not be made (HTTP ${response.status})`, data);
  }
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += value;
    let newline;
    while ((newline = buffer.indexOf("\n")) >= 0) {
      const line = buffer.slice(0, newline);
      buffer = buffer.slice(newline + 1);
      if (line.trim()) onMessage(checkMapMessage(JSON.parse(line)));
    }
  }
}

// ----------------------------------------------------------------------------- bounds
/** Whether `values` meets every bound ({min, max} per objective, either may be null). */
export function meetsBounds(values, bounds) {
  return bounds.every((b, k) => (b.min === null || values[k] >= b.min) && (b.max === null || values[k] <= b.max));
}

/** The smallest margin over the bounded objectives, each as a share of its range (negative: broken). */
export function boundMargin(values, bounds, ranges) {
  let smallest = Infinity;
  bounds.forEach((b, k) => {
    if (b.min !== null) smallest = Math.min(smallest, (values[k] - b.min) / ranges[k]);
    if (b.max !== null) smallest = Math.min(smallest, (b.max - values[k]) / ranges[k]);
  });
  return smallest;
}

/** The candidate ({achieved_return, ...}) meeting every bound with the most room, or null. */
export function bestMatch(candidates, bounds, ranges) {
  let best = null;
  let bestMargin = -Infinity;
  for (const candidate of candidates) {
    if (!meetsBounds(candidate.achieved_return, bounds)) continue;
    const margin = boundMargin(candidate.achieved_return, bounds, ranges);
    if (margin > bestMargin) [best, bestMargin] = [candidate, margin];
  }
  return best;
}

const hasBounds = (bounds) => bounds.some((b) => b.min !== null || b.max !== null);
const boundText = (name, b) => [b.min !== null ? `${name} ≥ ${fmt(b.min)}` : null, b.max !== null ? `${name} ≤ ${fmt(b.max)}` : null].filter(Boolean);

/** "0,,-30," <-> [0, null, -30, null] (the share link's form of one side of the bounds). */
function encodeSide(values) {
  return values.map((v) => (v === null ? "" : String(v))).join(",");
}
function decodeSide(text, count) {
  const parts = (text ?? "").split(",");
  return Array.from({ length: count }, (_, k) => {
    const part = (parts[k] ?? "").trim();
    const value = part === "" ? null : Number(part);
    return value === null || Number.isFinite(value) ? value : null;
  });
}

// ----------------------------------------------------------------------------- the panel
export class OutcomeMapPanel {
  /** context: {summary(), front(), play(command), redraw()} (redraw: the front plot, after the bounds changed). */
  constructor(context) {
    this.context = context;
    this.map = null; // {checkpoint, head, cells: Map(index -> cell), done, seconds, cached, seed}
    this.controller = null;
    this.bounds = [];
    this.proposal = null; // {checkpoint, command, label}
    this.cursor = null; // the keyboard's current cell, {row, column}
    this.cursorShown = false; // outlined on the plot (while the map has the keyboard's focus)
    this.build();
  }

  build() {
    const root = $("#outcome-map");
    const field = (id, label, control) => el("div", { class: "field" }, el("label", { for: id }, label), control);
    root.replaceChildren(
      el("div", { class: "card-head" }, el("div", {},
        el("h2", { id: "outcome-map-title" }, "What each command gets"),
        el("p", { class: "hint" }, "A grid of commands around the front, each played once. Green: the policy delivered what the cell asked; red: it fell short (by a share of the objective's range, as fidelity counts it). Hover a cell for what it achieved; click it to watch that episode."),
      )),
      el("form", { id: "map-form", class: "map-controls", novalidate: true, autocomplete: "off" },
        field("map-x", "Across", el("select", { id: "map-x" })),
        field("map-y", "Up", el("select", { id: "map-y" })),
        el("div", { class: "field map-held-field", id: "map-held-field" }, el("label", { for: "map-held" }, "Other objectives as in"), el("select", { id: "map-held" })),
        field("map-size", "Grid", el("select", { id: "map-size" }, ...SIZES.map((n) => el("option", { value: String(n), selected: n === DEFAULT_SIZE }, `${n} × ${n}`)))),
        el("div", { class: "map-actions" }, el("button", { id: "map-button", class: "btn btn-primary", type: "submit" }, "Draw the map")),
      ),
      el("div", { class: "map-progress-row" }, el("progress", { id: "map-progress", value: "0", max: "1", hidden: true, "aria-label": "Cells rolled out" }), el("p", { id: "map-status", class: "hint", "aria-live": "polite" }, "")),
      el("div", { id: "map-plot", class: "plot plot-map", hidden: true }),
      el("p", { id: "map-cell", class: "map-cell", "aria-live": "polite" }),
      el("section", { class: "bounds", "aria-labelledby": "bounds-title" },
        el("h3", { id: "bounds-title" }, "Must hold"),
        el("p", { class: "hint" }, "State bounds on the outcome (higher is better on every objective). The front and the map grey out what breaks them; the outcome that meets them with the most room to spare is proposed and played."),
        el("div", { id: "bounds-fields", class: "bounds-fields" }),
        el("div", { class: "bounds-actions" },
          el("button", { id: "bounds-button", class: "btn btn-primary", type: "button" }, "Propose and play"),
          el("button", { id: "bounds-clear", class: "btn btn-ghost", type: "button" }, "Clear bounds"),
        ),
        el("p", { id: "bounds-status", class: "hint", "aria-live": "polite" }),
        el("div", { id: "bounds-result", class: "bounds-result", hidden: true }),
      ),
    );
    $("#map-form").addEventListener("submit", (event) => {
      event.preventDefault();
      this.start();
    });
    $("#bounds-button").addEventListener("click", () => this.propose());
    $("#bounds-clear").addEventListener("click", () => {
      for (const input of document.querySelectorAll("#bounds-fields input")) input.value = "";
      this.readBounds();
    });
  }

  // ------------------------------------------------------------------ a checkpoint
  configure(summary, front) {
    this.controller?.abort();
    this.map = null;
    this.proposal = null;
    this.cursor = null;
    $("#map-cell").textContent = "";
    const names = front.names;
    const options = (selected) => names.map((name, k) => el("option", { value: String(k), selected: k === selected }, name));
    $("#map-x").replaceChildren(...options(0));
    $("#map-y").replaceChildren(...options(1));
    const onFront = front.points.map((p, i) => ({ p, i })).filter(({ p }) => !p.dominated);
    const held = (onFront[Math.floor(onFront.length / 2)] ?? { i: 0 }).i;
    $("#map-held").replaceChildren(...front.points.map((p, i) => el("option", { value: String(i), selected: i === held }, `point ${i + 1}: ${names.map((n, k) => `${n} ${fmt(p.desired_return[k])}`).join(", ")}`)));
    $("#map-held-field").hidden = names.length <= 2;
    $("#map-button").disabled = names.length < 2 || !front.points.length;
    $("#map-plot").hidden = true;
    $("#map-progress").hidden = true;
    $("#map-status").textContent = names.length < 2 ? "A map needs two objectives." : "";
    $("#bounds-fields").replaceChildren(...names.map((name, k) => el("fieldset", { class: "bound-row" },
      el("legend", { class: "bound-name" }, name),
      el("label", { class: "bound-field" }, "at least", el("input", { id: `bound-min-${k}`, inputmode: "decimal", "aria-label": `${name}: at least` })),
      el("label", { class: "bound-field" }, "at most", el("input", { id: `bound-max-${k}`, inputmode: "decimal", "aria-label": `${name}: at most` })),
    )));
    for (const input of document.querySelectorAll("#bounds-fields input")) input.addEventListener("change", () => this.readBounds());
    this.bounds = names.map(() => ({ min: null, max: null }));
    $("#bounds-status").textContent = "";
    $("#bounds-result").hidden = true;
  }

  changed() {
    this.syncUrl();
    this.context.redraw();
  }

  /** Put this panel's part of the share link into the address bar, the rest of it unchanged. */
  syncUrl() {
    const url = new URL(location.href);
    for (const key of URL_KEYS) url.searchParams.delete(key);
    for (const [key, value] of this.params()) url.searchParams.append(key, value);
    window.history.replaceState(null, "", url);
  }

  /** The share link's part (for `checkpoint`, by default the one shown): the map's settings (once
   * drawn) and the bounds. A link to another checkpoint gets none of them. */
  params(checkpoint = this.context.front()?.id) {
    const out = [];
    const front = this.context.front();
    if (!front || checkpoint !== front.id) return out;
    if (this.map && this.map.checkpoint === front?.id) {
      const { columns, x_objective: x, y_objective: y, held_point: held } = this.map.request;
      out.push(["map", String(columns)], ["map_x", String(x)], ["map_y", String(y)]);
      if (front.names.length > 2) out.push(["map_held", String(held)]);
    }
    if (hasBounds(this.bounds)) {
      out.push(["at_least", encodeSide(this.bounds.map((b) => b.min))], ["at_most", encodeSide(this.bounds.map((b) => b.max))]);
    }
    return out;
  }

  /** A share link's map and bounds, put back (and the map drawn). */
  resume(params) {
    const names = this.context.front()?.names ?? [];
    const mins = decodeSide(params.get("at_least"), names.length);
    const maxs = decodeSide(params.get("at_most"), names.length);
    names.forEach((_, k) => {
      $(`#bound-min-${k}`).value = mins[k] === null ? "" : String(mins[k]);
      $(`#bound-max-${k}`).value = maxs[k] === null ? "" : String(maxs[k]);
    });
    this.readBounds();
    if (!params.has("map")) return;
    const set = (id, value, allowed) => {
      if (value !== null && allowed.includes(value)) $(`#${id}`).value = value;
    };
    const objectives = names.map((_, k) => String(k));
    set("map-size", params.get("map"), SIZES.map(String));
    set("map-x", params.get("map_x"), objectives);
    set("map-y", params.get("map_y"), objectives);
    set("map-held", params.get("map_held"), [...$("#map-held").options].map((o) => o.value));
    this.start();
  }

  // ------------------------------------------------------------------ the map
  request() {
    const size = Number($("#map-size").value);
    const seedText = $("#seed")?.value.trim() ?? "";
    const seed = /^\d+$/.test(seedText) ? Number(seedText) : 0;
    return { x_objective: Number($("#map-x").value), y_objective: Number($("#map-y").value), columns: size, rows: size, held_point: Number($("#map-held").value || 0), seed };
  }

  async start() {
    const summary = this.context.summary();
    const front = this.context.front();
    if (!summary || !front) return;
    const body = this.request();
    if (body.x_objective === body.y_objective) {
      $("#map-status").textContent = "Pick two different objectives, one across and one up.";
      return;
    }
    this.controller?.abort();
    const controller = new AbortController();
    this.controller = controller;
    const map = { checkpoint: summary.id, request: body, head: null, cells: new Map(), done: false, seed: body.seed };
    this.map = map;
    this.cursor = null;
    $("#map-cell").textContent = "";
    $("#map-button").textContent = "Drawing…";
    $("#map-progress").hidden = false;
    $("#map-progress").value = 0;
    $("#map-status").textContent = "Rolling the grid out…";
    $("#map-plot").dataset.state = "running";
    let pending = null;
    const paint = () => {
      pending = pending ?? requestAnimationFrame(() => {
        pending = null;
        if (this.map === map) this.render();
      });
    };
    try {
      await streamMap(summary.id, body, {
        signal: controller.signal,
        onMessage: (message) => {
          if (this.map !== map) return;
          if (message.type === "map") {
            map.head = message;
            $("#map-progress").max = message.cells;
          } else if (message.type === "map_cells") {
            for (const cell of message.cells) map.cells.set(cell.index, cell);
            $("#map-progress").value = message.finished;
            $("#map-status").textContent = `${message.finished} of ${map.head.cells} cells…`;
          } else if (message.type === "map_done") {
            Object.assign(map, { done: true, seconds: message.seconds, cached: message.cached });
          } else if (message.type === "map_error") {
            throw new Error(message.message);
          }
          paint();
        },
      });
      if (this.map !== map) return;
      if (!map.done) throw new Error("the map's stream ended early");
      const took = map.cached ? "from the cache" : `in ${fmt(map.seconds, 2)} s on the server`;
      $("#map-status").textContent = `${map.head.cells} commands, each played once (seed ${map.seed}), ${took}. ${this.deliveredText()}`;
    } catch (error) {
      if (error.name === "AbortError" || this.map !== map) return;
      $("#map-status").textContent = `The map could not be made: ${error instanceof ApiError ? error.detail : error.message}`;
      $("#map-plot").dataset.state = "error";
    } finally {
      if (this.map === map) {
        $("#map-button").textContent = "Draw the map";
        $("#map-progress").hidden = map.done;
        this.render();
        this.changed();
      }
    }
  }

  deliveredText() {
    const cells = [...this.map.cells.values()];
    const delivered = cells.filter((c) => c.shortfall !== null && c.shortfall <= this.map.head.tolerance).length;
    return `${delivered} of ${cells.length} delivered to within ${fmt(this.map.head.tolerance * 100)}% of each objective's range.`;
  }

  render() {
    const map = this.map;
    const front = this.context.front();
    if (!map?.head || !front || map.checkpoint !== front.id) return;
    const { head } = map;
    const names = front.names;
    const [xk, yk] = [head.x_objective, head.y_objective];
    const columns = head.x_values.length;
    const bounded = hasBounds(this.bounds);
    const z = head.y_values.map(() => head.x_values.map(() => null));
    const text = head.y_values.map(() => head.x_values.map(() => "not played yet"));
    for (const cell of map.cells.values()) {
      const fails = bounded && !meetsBounds(cell.achieved_return, this.bounds);
      z[cell.row][cell.column] = fails ? GREY_VALUE : Math.min(cell.shortfall ?? SHORTFALL_TOP, SHORTFALL_TOP);
      const asked = names.map((n, k) => `${n} ${fmt(cell.desired_return[k])}`).join(" · ");
      const got = names.map((n, k) => `${n} <b>${fmt(cell.achieved_return[k])}</b>`).join(" · ");
      text[cell.row][cell.column] = `<b>Asked</b> ${asked} in ${cell.desired_horizon} steps<br><b>Got</b> ${got} in ${cell.length} steps<br>${verdicts(cell, head.tolerance, fails).join(" · ")}`;
    }
    const node = $("#map-plot");
    node.hidden = false; // before measuring it
    const narrow = node.clientWidth < 560;
    const heat = { type: "heatmap", meta: "map", x: head.x_values, y: head.y_values, z, text, hovertemplate: "%{text}<extra></extra>", xgap: 1, ygap: 1, ...colourScale(head.tolerance, bounded, narrow) };
    const points = front.points.map((p, i) => ({ p, i }));
    const dots = {
      type: "scatter", mode: "markers", meta: "map-front", name: "front", x: points.map(({ p }) => p.achieved_return[xk]), y: points.map(({ p }) => p.achieved_return[yk]),
      text: points.map(({ p, i }) => `<b>Front point ${i + 1}</b> (what it achieved)<br>${names.map((n, k) => `${n} <b>${fmt(p.achieved_return[k])}</b>`).join(" · ")}`),
      hovertemplate: "%{text}<extra></extra>", showlegend: false,
      marker: { size: 8, color: points.map(({ p }) => (bounded && !meetsBounds(p.achieved_return, this.bounds) ? GREY : COLORS.front)), line: { color: "#ffffff", width: 1.5 } },
    };
    const layout = baseLayout({
      uirevision: `${map.checkpoint}:${xk}:${yk}:${columns}`, hovermode: "closest", showlegend: false,
      margin: narrow ? { l: 52, r: 8, t: 8, b: 110 } : { l: 64, r: 12, t: 12, b: 56 },
      xaxis: axis(`${names[xk]} asked`, { showgrid: false }), yaxis: axis(`${names[yk]} asked`, { showgrid: false }),
      shapes: this.cursorShapes(),
    });
    // One focusable widget: the plot's own SVG is hidden from screen readers, the live region
    // below it says what the current cell got.
    node.setAttribute("role", "application");
    node.setAttribute("tabindex", "0");
    node.setAttribute("aria-describedby", "map-cell");
    node.setAttribute("aria-label", `Outcome map: ${head.cells} commands, ${names[xk]} across and ${names[yk]} up, ${map.cells.size} played; each cell coloured by how far the policy fell short of it. Arrow keys move between cells (Home and End to a row's ends, Page Up and Page Down to the top and bottom rows); Enter or Space plays the current cell's command.`);
    node.dataset.cells = String(map.cells.size);
    node.dataset.total = String(head.cells);
    if (map.done) node.dataset.state = "done";
    draw(node, { data: [heat, dots], layout }, narrow ? { displayModeBar: false } : {}).then(() => {
      // The toolbar stays usable by mouse but out of the Tab order (as the front's, explore.js).
      for (const button of node.querySelectorAll(".modebar-btn")) button.setAttribute("tabindex", "-1");
      for (const svg of node.querySelectorAll("svg.main-svg")) svg.setAttribute("aria-hidden", "true");
      this.wire(node);
    });
    if (this.cursorShown && this.cursor) this.announce();
  }

  wire(node) {
    if (node.dataset.wired) return;
    node.dataset.wired = "1";
    node.on("plotly_click", (event) => {
      const point = (event.points ?? []).find((p) => p.data?.meta === "map");
      if (!point || !this.map?.head) return;
      const { head } = this.map;
      // No redraw here (it would remove Plotly's tooltip): the keys carry on from this cell.
      this.cursor = { row: nearestIndex(head.y_values, point.y), column: nearestIndex(head.x_values, point.x) };
      this.playCell();
    });
    node.addEventListener("focus", () => {
      // A mouse click focuses the map too; only the keyboard's focus outlines a cell.
      if (!this.map?.head || !node.matches(":focus-visible")) return;
      this.cursor = this.cursor ?? { row: 0, column: 0 };
      this.showCursor(true);
    });
    node.addEventListener("blur", () => this.showCursor(false));
    node.addEventListener("keydown", (event) => this.onKey(event));
  }

  onKey(event) {
    const head = this.map?.head;
    if (!head || event.altKey || event.ctrlKey || event.metaKey) return;
    if (event.key === "Enter" || event.key === " ") {
      event.preventDefault();
      if (!this.cursor) this.cursor = { row: 0, column: 0 };
      this.showCursor(true);
      this.playCell();
      return;
    }
    const move = MOVES[event.key];
    if (!move) return;
    event.preventDefault(); // the page does not scroll
    const next = move(this.cursor ?? { row: 0, column: 0 });
    const clamp = (value, count) => Math.max(0, Math.min(count - 1, value));
    this.cursor = { row: clamp(next.row, head.y_values.length), column: clamp(next.column, head.x_values.length) };
    this.showCursor(true);
  }

  /** Outline the current cell (or take the outline off) and say what it got. */
  showCursor(shown) {
    const node = $("#map-plot");
    if (!shown && !this.cursorShown) return;
    this.cursorShown = shown;
    if (shown) this.announce();
    if (node.data) Plotly.relayout(node, { shapes: this.cursorShapes() });
  }

  /** The current cell's outline: white between dark, visible on every colour of the scale. */
  cursorShapes() {
    const head = this.map?.head;
    if (!this.cursorShown || !this.cursor || !head) return [];
    const [x0, x1] = cellEdges(head.x_values, this.cursor.column);
    const [y0, y1] = cellEdges(head.y_values, this.cursor.row);
    const rect = (color, width) => ({ type: "rect", xref: "x", yref: "y", x0, x1, y0, y1, line: { color, width }, fillcolor: "rgba(0, 0, 0, 0)", layer: "above" });
    return [rect("#111827", 7), rect("#ffffff", 3)];
  }

  /** The live region's words for the current cell: the same numbers and verdict as its hover. */
  announce() {
    const { head, cells } = this.map;
    const names = this.context.front().names;
    const { row, column } = this.cursor;
    const cell = cells.get(row * head.x_values.length + column);
    const asked = [[head.x_objective, head.x_values[column]], [head.y_objective, head.y_values[row]]].map(([k, value]) => `${names[k]} asked ${fmt(value)}`).join(", ");
    const where = `Column ${column + 1} of ${head.x_values.length}, row ${row + 1} of ${head.y_values.length}.`;
    let words = `${asked}: not played yet. ${where}`;
    if (cell) {
      const got = names.map((n, k) => `${n} ${fmt(cell.achieved_return[k])}`).join(", ");
      const fails = hasBounds(this.bounds) && !meetsBounds(cell.achieved_return, this.bounds);
      words = `${asked}: achieved ${got} in ${cell.length} steps (asked ${cell.desired_horizon}), ${verdicts(cell, head.tolerance, fails).join(", ")}. ${where}`;
    }
    // Set again, the same words would be announced again on every repaint of a streaming map.
    if ($("#map-cell").textContent !== words) $("#map-cell").textContent = words;
  }

  /** Play the current cell's command in the episode player (a click and Enter alike). */
  playCell() {
    const { head, cells, seed } = this.map;
    const cell = cells.get(this.cursor.row * head.x_values.length + this.cursor.column);
    if (cell) this.context.play({ desired_return: cell.desired_return, desired_horizon: cell.desired_horizon, seed });
  }

  // ------------------------------------------------------------------ bounds
  readBounds(notify = true) {
    const names = this.context.front()?.names ?? [];
    const problems = [];
    const read = (id, name) => {
      const input = $(`#${id}`);
      const textValue = input.value.trim().replace(/[−–]/g, "-");
      if (textValue === "") return null;
      const value = Number(textValue);
      if (!Number.isFinite(value)) {
        problems.push(`“${input.value}” for ${name} is not a number`);
        return null;
      }
      return value;
    };
    this.bounds = names.map((name, k) => ({ min: read(`bound-min-${k}`, name), max: read(`bound-max-${k}`, name) }));
    this.bounds.forEach((b, k) => {
      if (b.min !== null && b.max !== null && b.min > b.max) problems.push(`${names[k]}: “at least” is above “at most”`);
    });
    $("#bounds-status").textContent = problems.length ? `${problems.join("; ")}.` : this.summaryText();
    this.valid = problems.length === 0;
    this.render();
    if (notify) this.changed();
  }

  summaryText() {
    if (!hasBounds(this.bounds)) return "";
    const front = this.context.front();
    const meeting = front.points.filter((p) => meetsBounds(p.achieved_return, this.bounds)).length;
    const cells = this.map?.checkpoint === front.id ? [...this.map.cells.values()] : [];
    const cellsMeeting = cells.filter((c) => meetsBounds(c.achieved_return, this.bounds)).length;
    return `${meeting} of ${front.points.length} front points meet every bound${cells.length ? `, and ${cellsMeeting} of ${cells.length} map cells` : ""}.`;
  }

  /** Grey the front points that break a bound (parallel coordinates: the bounds become axis filters). */
  decorate(figures, frontId) {
    const front = this.context.front();
    if (!front || front.id !== frontId || !hasBounds(this.bounds)) return;
    const fails = front.points.map((p) => !meetsBounds(p.achieved_return, this.bounds));
    for (const [, figure] of figures) {
      for (const trace of figure.data) {
        if (trace.meta !== "front") continue;
        if (trace.type === "parcoords") {
          trace.dimensions.forEach((dimension, k) => {
            const b = this.bounds[k];
            if (b && (b.min !== null || b.max !== null)) dimension.constraintrange = [b.min ?? -1e12, b.max ?? 1e12];
          });
        } else if (trace.marker) {
          const colours = Array.isArray(trace.marker.color) ? trace.marker.color : front.points.map(() => trace.marker.color);
          trace.marker = { ...trace.marker, color: colours.map((c, i) => (fails[i] ? GREY : c)) };
        }
      }
    }
  }

  ranges() {
    const front = this.context.front();
    if (this.map?.head && this.map.checkpoint === front.id) return this.map.head.value_range;
    return front.names.map((_, k) => {
      const values = front.points.map((p) => p.achieved_return[k]);
      return Math.max(...values) - Math.min(...values) || 1;
    });
  }

  propose() {
    this.readBounds(false);
    const front = this.context.front();
    if (!front || !this.valid) return;
    if (!hasBounds(this.bounds)) {
      $("#bounds-status").textContent = "State at least one bound first.";
      return;
    }
    const candidates = front.points.map((p, i) => ({ ...p, label: `front point ${i + 1}`, point: i }));
    if (this.map?.checkpoint === front.id) {
      for (const cell of this.map.cells.values()) candidates.push({ ...cell, label: `the map's cell asking ${front.names.map((n, k) => `${n} ${fmt(cell.desired_return[k])}`).join(", ")}`, seed: this.map.seed });
    }
    const best = bestMatch(candidates, this.bounds, this.ranges());
    $("#bounds-result").hidden = true;
    if (!best) {
      const where = this.map?.checkpoint === front.id ? "the front or the map" : "the front (drawing the map offers more commands)";
      $("#bounds-status").textContent = `Nothing on ${where} meets every bound. Loosen a bound and try again.`;
      this.changed();
      return;
    }
    const command = { desired_return: best.desired_return, desired_horizon: Math.round(best.desired_horizon), seed: best.seed ?? this.seedFromForm() };
    this.proposal = { checkpoint: front.id, command, label: best.label, expected: best.achieved_return };
    $("#bounds-status").textContent = `${this.summaryText()} Proposed: ${best.label}, which met them with the most room to spare (${front.names.map((n, k) => `${n} ${fmt(best.achieved_return[k])}`).join(", ")}). Playing it…`;
    this.changed();
    this.context.play(best.point !== undefined ? { ...command, pointIndex: best.point } : command);
  }

  seedFromForm() {
    const seedText = $("#seed")?.value.trim() ?? "";
    return /^\d+$/.test(seedText) ? Number(seedText) : 0;
  }

  /** An episode ended: if it was the proposal, say which bounds held, then how reliably. */
  episodeDone(done) {
    const proposal = this.proposal;
    if (!proposal || done.checkpoint !== proposal.checkpoint || done.reason === "stopped") return;
    const same = done.desired_horizon === proposal.command.desired_horizon && done.desired_return.every((v, k) => Math.abs(v - proposal.command.desired_return[k]) <= 1e-6 * Math.max(1, Math.abs(v)));
    if (!same) return;
    this.proposal = null;
    $("#bounds-status").textContent = $("#bounds-status").textContent.replace("Playing it…", "Played in the episode below.");
    const names = this.context.front().names;
    const rows = [];
    this.bounds.forEach((b, k) => {
      for (const [kind, limit] of [["min", b.min], ["max", b.max]]) {
        if (limit === null) continue;
        const value = done.achieved_return[k];
        const held = kind === "min" ? value >= limit : value <= limit;
        rows.push(el("li", { class: held ? "bound-held" : "bound-broken", dataset: { objective: String(k), kind, held: String(held) } },
          el("b", {}, held ? "held" : "broke"), ` ${names[k]} ${kind === "min" ? "≥" : "≤"} ${fmt(limit)}: the episode got ${fmt(value)}`));
      }
    });
    const all = rows.every((row) => row.dataset.held === "true");
    const node = $("#bounds-result");
    node.replaceChildren(
      el("p", { class: "bounds-verdict" }, all ? `Every bound held in this episode (seed ${done.seed}, ${done.length} steps).` : `Not every bound held in this episode (seed ${done.seed}, ${done.length} steps).`),
      el("ul", { class: "bound-list" }, ...rows),
      el("p", { id: "bounds-reliability", class: "hint", "aria-live": "polite" }, `How reliably: running it ${RELIABILITY_RUNS} times over seeds…`),
    );
    node.dataset.held = String(all);
    node.hidden = false;
    this.reliability(done);
  }

  async reliability(done) {
    const conditions = [];
    this.bounds.forEach((b, k) => {
      if (b.min !== null) conditions.push({ objective: k, comparison: ">=", threshold: b.min, label: "" });
      if (b.max !== null) conditions.push({ objective: k, comparison: "<=", threshold: b.max, label: "" });
    });
    const seed = done.seed ?? 0;
    const body = { desired_return: done.desired_return, desired_horizon: done.desired_horizon, seed, runs: RELIABILITY_RUNS, conditions };
    const target = $("#bounds-reliability");
    try {
      const result = await postJSON(reliabilityPath(done.checkpoint), body);
      if (!target.isConnected) return;
      const allHeld = result.runs.filter((run) => run.held.every(Boolean)).length;
      const each = result.conditions.map((c) => `${c.description}: ${c.held} of ${c.runs}`).join("; ");
      const why = result.deterministic_env ? " (this task has no randomness: every seed plays the same episode)" : "";
      target.textContent = `How reliably: every bound held in ${allHeld} of ${result.runs.length} runs, seeds ${seed} to ${seed + result.runs.length - 1}${why}. ${each}.`;
      target.dataset.held = String(allHeld);
      target.dataset.runs = String(result.runs.length);
    } catch (error) {
      if (target.isConnected) target.textContent = `How reliably: the runs could not be made (${error instanceof ApiError ? error.detail : error.message}).`;
    }
  }
}

/** The heatmap's colours: green where delivered (within tolerance), amber to red as the shortfall
 * grows to SHORTFALL_TOP of a range and beyond; with bounds stated, grey below 0 for the cells
 * that break one. */
function colourScale(tolerance, bounded, narrow) {
  const low = bounded ? GREY_VALUE : 0;
  const at = (value) => (value - low) / (SHORTFALL_TOP - low);
  const stops = [[at(0), "#15803d"], [at(tolerance), "#86efac"], [at(0.2), "#fbbf24"], [1, "#b91c1c"]];
  const colorscale = bounded ? [[0, GREY], [at(0) - 1e-6, GREY], ...stops] : stops;
  const top = `${fmt(SHORTFALL_TOP * 100)}%`;
  // A phone's bar has room for few labels: its ends are in its title.
  const ticks = narrow ? [[0.25, "25%"]] : [[0, "0%"], [tolerance, `${fmt(tolerance * 100)}%`], [0.25, "25%"], [SHORTFALL_TOP, `≥ ${top}`]];
  if (bounded) ticks.unshift([GREY_VALUE / 2, narrow ? "broken" : "breaks a bound"]);
  const bar = { tickvals: ticks.map(([v]) => v), ticktext: ticks.map(([, t]) => t), tickangle: 0, thickness: narrow ? 10 : 12 };
  // On a phone the bar lies under the map, which keeps the whole width.
  const placed = narrow
    ? { orientation: "h", x: 0.5, xanchor: "center", y: -0.32, yanchor: "top", len: 1, title: { text: `short by, 0% to ${top}+`, side: "top" } }
    : { len: 0.9, title: { text: "short by", side: "right" } };
  return { zmin: low, zmax: SHORTFALL_TOP, colorscale, colorbar: { ...bar, ...placed } };
}

/** What a cell's hover and its announcement both say of its result (the server's shortfall). */
function verdicts(cell, tolerance, breaksBound) {
  const verdict = cell.shortfall === null ? "no finite shortfall" : cell.shortfall <= tolerance ? "delivered" : `short by ${fmt(cell.shortfall * 100, 2)}% of a range`;
  return breaksBound ? [verdict, "breaks a bound"] : [verdict];
}

/** A heatmap cell's edges on one axis: halfway to its neighbours (a lone end cell mirrors its gap). */
function cellEdges(values, index) {
  const gap = (i) => values[i + 1] - values[i];
  const low = index > 0 ? (values[index - 1] + values[index]) / 2 : values[index] - gap(0) / 2;
  const high = index < values.length - 1 ? (values[index] + values[index + 1]) / 2 : values[index] + gap(values.length - 2) / 2;
  return [low, high];
}

function nearestIndex(values, value) {
  let best = 0;
  values.forEach((v, i) => {
    if (Math.abs(v - value) < Math.abs(values[best] - value)) best = i;
  });
  return best;
}
