// Reliability on the Explore page: run the form's command N times over seeds (POST
// /api/checkpoints/{id}/reliability, in chunks so the runs stream in), draw the cloud of achieved
// returns on the front plot and say how often each stated condition held ("lands: 7 of 10").
//
// The counting rule lives on the server (agent/reliability.py): each run comes back with the
// conditions it met, and the page only adds the chunks' runs up.

import { ApiError, getJSON, postJSON } from "./api.js";
import { $, el, fmt } from "./ui.js";

const CHUNK = 20; // runs a request (played in lock-step on the server): progress every chunk, a slot held briefly
const DEFAULT_RUNS = 10;
const COMPARISONS = [">", ">=", "<", "<="];
const CLOUD_COLOUR = "rgba(13, 148, 136, 0.55)";
const CLOUD_LINE = "#0f766e";

export const reliabilityPath = (id) => `/api/checkpoints/${encodeURIComponent(id)}/reliability`;

/** "0>0~lands" <-> {objective: 0, comparison: ">", threshold: 0, label: "lands"} ("steps" for the length). */
export function encodeCondition(c) {
  const quantity = c.objective === null ? "steps" : String(c.objective);
  return `${quantity}${c.comparison}${c.threshold}${c.label ? `~${c.label}` : ""}`;
}

export function decodeCondition(text) {
  const match = /^(steps|\d+)(>=|<=|>|<)(-?[\d.]+(?:e[+-]?\d+)?)(?:~(.*))?$/i.exec(text.trim());
  if (!match) return null;
  const threshold = Number(match[3]);
  if (!Number.isFinite(threshold)) return null;
  return { objective: match[1] === "steps" ? null : Number(match[1]), comparison: match[2], threshold, label: match[4] ?? "" };
}

export class ReliabilityPanel {
  /** context: {command(): {desired_return, desired_horizon, seed} | null, checkpoint(): summary, names(): [...], redraw()} */
  constructor(context) {
    this.context = context;
    this.info = null;
    this.conditions = [];
    this.result = null; // {checkpoint, runs: [...], counts: [...], identical, deterministic_env, desired_return, total}
    this.generation = 0;
    this.maxRuns = 100;
    $("#reliability-form").addEventListener("submit", (event) => {
      event.preventDefault();
      this.run();
    });
    $("#reliability-add").addEventListener("click", () => this.addCondition());
    $("#reliability-stop").addEventListener("click", () => this.cancel("Stopped."));
  }

  /** A new checkpoint: its preset conditions, no cloud. */
  configure(summary) {
    this.ready = this.load(summary);
    return this.ready;
  }

  async load(summary) {
    this.cancel();
    this.result = null;
    this.info = null;
    this.conditions = [];
    this.renderResult();
    try {
      this.info = await getJSON(reliabilityPath(summary.id));
    } catch (error) {
      $("#reliability-note").textContent = `Reliability is not available for this checkpoint: ${error.message}`;
      return;
    }
    this.maxRuns = this.info.max_runs;
    $("#reliability-runs").max = String(this.maxRuns);
    this.conditions = this.info.preset_conditions.map((c) => ({ ...c }));
    this.renderConditions();
    $("#reliability-note").textContent = this.info.deterministic_env
      ? "This task has no randomness: every run of a command is the same episode, whatever the seed. Run it anyway to see that."
      : "This task starts each episode a little differently (the seed sets the start), so one command can end in different places.";
  }

  addCondition(condition = { objective: 0, comparison: ">", threshold: 0, label: "" }) {
    this.readConditions();
    this.conditions.push(condition);
    this.renderConditions();
  }

  renderConditions() {
    const names = this.context.names();
    const list = $("#reliability-conditions");
    const rows = this.conditions.map((c, i) => {
      const quantity = el(
        "select",
        { "aria-label": `Condition ${i + 1}: what is compared`, dataset: { role: "quantity" } },
        ...names.map((name, k) => el("option", { value: String(k), selected: c.objective === k }, name)),
        el("option", { value: "steps", selected: c.objective === null }, "steps taken"),
      );
      const comparison = el("select", { "aria-label": `Condition ${i + 1}: comparison`, dataset: { role: "comparison" } }, ...COMPARISONS.map((op) => el("option", { value: op, selected: c.comparison === op }, op)));
      const threshold = el("input", { value: String(c.threshold), inputmode: "decimal", "aria-label": `Condition ${i + 1}: threshold`, dataset: { role: "threshold" } });
      const label = el("input", { value: c.label, placeholder: "name (optional)", "aria-label": `Condition ${i + 1}: name`, dataset: { role: "label" }, maxlength: "80" });
      const remove = el("button", { type: "button", class: "btn btn-small btn-ghost", "aria-label": `Remove condition ${i + 1}`, onclick: () => this.removeCondition(i) }, "✕");
      return el("li", { class: "condition-row" }, label, quantity, comparison, threshold, remove);
    });
    list.replaceChildren(...rows);
    $("#reliability-conditions-empty").hidden = rows.length > 0;
  }

  removeCondition(index) {
    this.readConditions();
    this.conditions.splice(index, 1);
    this.renderConditions();
  }

  /** The condition rows as the server wants them; throws with a message on a bad threshold. */
  readConditions() {
    const rows = [...document.querySelectorAll("#reliability-conditions .condition-row")];
    const read = rows.map((row, i) => {
      const value = row.querySelector('[data-role="quantity"]').value;
      const text = row.querySelector('[data-role="threshold"]').value.trim().replace(/[−–]/g, "-");
      const threshold = Number(text);
      if (text === "" || !Number.isFinite(threshold)) throw new Error(`Condition ${i + 1}: “${text}” is not a number.`);
      return {
        objective: value === "steps" ? null : Number(value),
        comparison: row.querySelector('[data-role="comparison"]').value,
        threshold,
        label: row.querySelector('[data-role="label"]').value.trim(),
      };
    });
    this.conditions = read;
    return read;
  }

  /** Share-link parameters of `command`: how many runs and the conditions, once it was run N times. */
  params(command) {
    const result = this.result;
    const same = (a, b) => a.length === b.length && a.every((v, k) => Number(v) === Number(b[k]));
    if (!result || !command || !same(result.desired_return, command.desired_return) || Number(command.desired_horizon) !== Number(result.desired_horizon)) return [];
    return [["runs", String(this.result.total)], ...this.result.conditions.map((c) => ["cond", encodeCondition(c)])];
  }

  /** A link with `runs` (and `cond`s) asks for the reliability runs once the command is loaded. */
  async resume(params) {
    const runs = Number(params.get("runs"));
    if (!params.has("runs") || !Number.isInteger(runs)) return;
    await this.ready;
    const conditions = params.getAll("cond").map(decodeCondition).filter(Boolean);
    if (params.has("cond")) {
      this.conditions = conditions;
      this.renderConditions();
    }
    $("#reliability-runs").value = String(runs);
    await this.run();
  }

  cancel(text) {
    this.generation += 1;
    this.controller?.abort();
    this.setRunning(false);
    if (text) $("#reliability-status").textContent = text;
  }

  setRunning(running) {
    $("#reliability-button").disabled = running;
    $("#reliability-stop").hidden = !running;
    $("#reliability-progress").hidden = !running;
  }

  async run() {
    const summary = this.context.checkpoint();
    const command = this.context.command();
    const status = $("#reliability-status");
    if (!summary || !command) {
      status.textContent = "Fill in a valid command above first: the runs repeat it.";
      return;
    }
    let conditions;
    try {
      conditions = this.readConditions();
    } catch (error) {
      status.textContent = error.message;
      return;
    }
    const total = Number($("#reliability-runs").value);
    if (!Number.isInteger(total) || total < 1 || total > this.maxRuns) {
      status.textContent = `Runs: a whole number from 1 to ${this.maxRuns} (this server's limit).`;
      return;
    }
    this.cancel();
    const generation = this.generation;
    this.controller = new AbortController();
    const firstSeed = command.seed ?? 0;
    this.result = { checkpoint: summary.id, desired_return: command.desired_return, desired_horizon: command.desired_horizon, firstSeed, total, conditions, runs: [], counts: conditions.map(() => 0), identical: true, deterministic_env: false };
    this.setRunning(true);
    const progress = $("#reliability-progress");
    progress.max = total;
    progress.value = 0;
    try {
      for (let done = 0; done < total; done += CHUNK) {
        const runs = Math.min(CHUNK, total - done);
        status.textContent = `Running ${done + 1}–${done + runs} of ${total}…`;
        const body = { desired_return: command.desired_return, desired_horizon: command.desired_horizon, seed: firstSeed + done, runs, conditions };
        const chunk = await postJSON(reliabilityPath(summary.id), body, { signal: this.controller.signal });
        if (generation !== this.generation) return;
        this.absorb(chunk);
        progress.value = this.result.runs.length;
        this.renderResult();
        this.context.redraw();
      }
      status.textContent = `${total} run${total === 1 ? "" : "s"} of this command, seeds ${firstSeed} to ${firstSeed + total - 1}.`;
      this.context.onShare?.();
    } catch (error) {
      if (error.name === "AbortError" || generation !== this.generation) return;
      status.textContent = `The runs failed: ${error instanceof ApiError ? error.detail : error.message}`;
    } finally {
      if (generation === this.generation) this.setRunning(false);
    }
  }

  absorb(chunk) {
    const result = this.result;
    const first = result.runs[0] ?? chunk.runs[0];
    result.runs.push(...chunk.runs);
    chunk.conditions.forEach((c, i) => (result.counts[i] += c.held));
    result.descriptions = chunk.conditions.map((c) => c.description);
    result.deterministic_env = chunk.deterministic_env;
    const same = (run) => run.length === first.length && run.achieved_return.every((v, k) => v === first.achieved_return[k]);
    result.identical = result.identical && chunk.identical && chunk.runs.every(same);
  }

  renderResult() {
    const node = $("#reliability-result");
    const result = this.result;
    if (!result || !result.runs.length) {
      node.hidden = true;
      node.replaceChildren();
      return;
    }
    const names = this.context.names();
    const n = result.runs.length;
    const counts = result.conditions.map((c, i) =>
      el(
        "li",
        { class: "reliability-count", dataset: { held: String(result.counts[i]), runs: String(n), condition: encodeCondition(c) } },
        el("span", { class: "count-label" }, result.descriptions?.[i] ?? encodeCondition(c)),
        el("b", {}, `${result.counts[i]} of ${n}`),
        el("span", { class: "count-bar", "aria-hidden": "true" }, el("span", { style: `width:${(100 * result.counts[i]) / n}%` })),
      ),
    );
    let spread;
    if (result.identical) {
      spread = el(
        "p",
        { class: "reliability-identical" },
        n === 1
          ? "One run: ask for more to see how much the outcome varies."
          : result.deterministic_env
            ? `All ${n} runs are the same episode: this task has no randomness, so the seed changes nothing and there is no spread to show.`
            : `All ${n} runs ended with exactly the same return.`,
      );
    } else {
      const rows = names.map((name, k) => {
        const values = result.runs.map((r) => r.achieved_return[k]);
        const mean = values.reduce((a, b) => a + b, 0) / n;
        const sd = Math.sqrt(values.reduce((a, b) => a + (b - mean) ** 2, 0) / n);
        return el("tr", {}, el("th", { scope: "row" }, name), el("td", {}, fmt(mean, 4)), el("td", {}, fmt(sd, 3)), el("td", {}, fmt(Math.min(...values), 4)), el("td", {}, fmt(Math.max(...values), 4)));
      });
      spread = el(
        "table",
        { class: "result-table reliability-spread" },
        el("thead", {}, el("tr", {}, el("th", {}, ""), el("th", {}, "Mean"), el("th", {}, "Std. dev."), el("th", {}, "Worst"), el("th", {}, "Best"))),
        el("tbody", {}, rows),
      );
    }
    node.replaceChildren(
      counts.length ? el("ul", { class: "reliability-counts" }, counts) : el("p", { class: "hint" }, "No conditions: add one to count how often it holds."),
      spread,
      el("p", { class: "hint" }, "Each run is a teal dot on the front plot above."),
    );
    node.dataset.returns = JSON.stringify(result.runs.map((r) => r.achieved_return));
    node.dataset.seeds = JSON.stringify(result.runs.map((r) => r.seed));
    node.dataset.identical = String(result.identical);
    node.dataset.complete = String(n === result.total);
    node.hidden = false;
  }

  /** Add the cloud of achieved returns to the front figures ([[plotId, figure], ...]) being drawn. */
  decorate(figures, frontId) {
    const result = this.result;
    if (!result || result.checkpoint !== frontId || !result.runs.length) return;
    const names = this.context.names();
    const rows = result.runs.map((r) => r.achieved_return);
    const hover = result.runs.map((r, i) => `<b>Run ${i + 1} (seed ${r.seed})</b><br>${names.map((name, k) => `${name} <b>${fmt(r.achieved_return[k])}</b>`).join(" · ")} in ${r.length} steps`);
    const marker = { color: CLOUD_COLOUR, size: 8, line: { color: CLOUD_LINE, width: 1 } };
    const common = { name: `${rows.length} runs of this command`, text: hover, hovertemplate: "%{text}<extra></extra>", meta: "cloud" };
    const column = (k) => rows.map((row) => row[k]);
    for (const [id, figure] of figures) {
      if (id === "front-plot") figure.data.push({ type: "scatter", mode: "markers", x: column(0), y: column(1), marker, ...common });
      else if (id === "front-3d") figure.data.push({ type: "scatter3d", mode: "markers", x: column(0), y: column(1), z: column(2), marker: { ...marker, size: 4 }, ...common });
      else if (id === "front-projections") {
        [[0, 1], [0, 2], [1, 2]].forEach(([x, y], k) => {
          const suffix = k === 0 ? "" : String(k + 1);
          figure.data.push({ type: "scatter", mode: "markers", x: column(x), y: column(y), xaxis: `x${suffix}`, yaxis: `y${suffix}`, marker, ...common, showlegend: false });
        });
      } else if (id === "front-splom") {
        const dimensions = names.map((name, k) => ({ label: name, values: column(k) }));
        figure.data.push({ type: "splom", dimensions, showupperhalf: false, diagonal: { visible: false }, marker: { ...marker, size: 7 }, ...common });
      }
    }
  }
}
