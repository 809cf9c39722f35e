// The history of queries made in this browser: a table, re-run, share links, export CSV or JSON.

import { $, download, el, fmt, fmtSigned, fmtTime } from "./ui.js";

const STORAGE_KEY = "pcn-explorer.history";
const MAX_ENTRIES = 500;

function load() {
  try {
    const entries = JSON.parse(localStorage.getItem(STORAGE_KEY) ?? "[]");
    return Array.isArray(entries) ? entries.filter((e) => e && Array.isArray(e.desired_return) && Array.isArray(e.achieved_return)) : [];
  } catch {
    return [];
  }
}

export class History {
  constructor() {
    this.entries = load();
    this.onRerun = () => {};
    this.onCopyLink = () => {};
    this.shareUrl = () => location.href;
  }

  add(entry) {
    const full = { id: (this.entries.at(-1)?.id ?? 0) + 1, time: Date.now() / 1000, ...entry };
    this.entries.push(full);
    if (this.entries.length > MAX_ENTRIES) this.entries.splice(0, this.entries.length - MAX_ENTRIES);
    this.save();
    this.render();
    return full;
  }

  /** Remove every entry; returns them, so the page can offer an undo. */
  clear() {
    const removed = this.entries;
    this.entries = [];
    this.save();
    this.render();
    return removed;
  }

  restore(entries) {
    this.entries = [...entries, ...this.entries];
    this.save();
    this.render();
  }

  save() {
    try {
      localStorage.setItem(STORAGE_KEY, JSON.stringify(this.entries));
    } catch {
      // Storage full or disabled: the history still lives for this page.
    }
  }

  render() {
    const body = $("#history-body");
    if (!body) return;
    const pairs = (names, values) => el("span", { class: "pairs" }, names.map((name, k) => el("span", { class: "pair" }, el("span", { class: "pair-name" }, name), " ", fmt(values[k]))));
    const gaps = (entry) =>
      el(
        "span",
        { class: "pairs" },
        entry.objective_names.map((name, k) => {
          const gap = entry.achieved_return[k] - entry.desired_return[k];
          return el("span", { class: `pair gap-${Math.abs(gap) < 1e-6 ? "even" : gap > 0 ? "over" : "under"}` }, el("span", { class: "pair-name" }, name), " ", fmtSigned(gap));
        }),
      );
    // data-label names each cell where the table is shown as cards (phones).
    const rows = [...this.entries].reverse().map((entry) =>
      el(
        "tr",
        { dataset: { id: entry.id } },
        el("td", { class: "num", dataset: { label: "#" } }, String(entry.id)),
        el("td", { dataset: { label: "When" } }, fmtTime(entry.time)),
        el("td", { class: "mono", dataset: { label: "Policy" } }, entry.checkpoint),
        el("td", { dataset: { label: "Asked" } }, pairs(entry.objective_names, entry.desired_return)),
        el("td", { class: "num", dataset: { label: "Steps allowed" } }, fmt(entry.desired_horizon)),
        el("td", { class: "num", dataset: { label: "Seed" } }, entry.seed === null || entry.seed === undefined ? "—" : `${entry.seed}${entry.seed_drawn ? " (random)" : ""}`),
        el("td", { dataset: { label: "Achieved" } }, pairs(entry.objective_names, entry.achieved_return)),
        el("td", { dataset: { label: "Gap" } }, gaps(entry)),
        el("td", { class: "num", dataset: { label: "Steps taken" } }, `${entry.length}${entry.reason === "stopped" ? " (stopped)" : ""}`),
        el(
          "td",
          {},
          el(
            "div",
            { class: "row-actions" },
            el("button", { class: "btn btn-small", type: "button", onclick: () => this.onRerun(entry) }, "Re-run"),
            el("button", { class: "btn btn-small btn-ghost", type: "button", title: "Copy a link that reproduces this query", dataset: { link: this.shareUrl(entry) }, onclick: (event) => this.onCopyLink(this.shareUrl(entry), event.currentTarget) }, "Copy link"),
          ),
        ),
      ),
    );
    body.replaceChildren(...rows);
    $("#history-empty").hidden = rows.length > 0;
    for (const id of ["#export-csv", "#export-json", "#clear-history"]) $(id).disabled = rows.length === 0;
  }

  exportJson() {
    download(`pcn-queries-${stamp()}.json`, JSON.stringify(this.entries, null, 2), "application/json");
  }

  exportCsv() {
    const width = Math.max(0, ...this.entries.map((e) => e.desired_return.length));
    const header = ["id", "time", "checkpoint", "env_id", "objective_names", "desired_horizon", "seed", "length", "reason"];
    for (const prefix of ["desired", "achieved", "gap"]) for (let k = 1; k <= width; k++) header.push(`${prefix}_${k}`);
    const lines = [header.join(",")];
    for (const e of this.entries) {
      const row = [e.id, new Date(e.time * 1000).toISOString(), e.checkpoint, e.env_id, e.objective_names.join("|"), e.desired_horizon, e.seed ?? "", e.length, e.reason];
      const cell = (values, k) => (k < values.length ? values[k] : "");
      for (let k = 0; k < width; k++) row.push(cell(e.desired_return, k));
      for (let k = 0; k < width; k++) row.push(cell(e.achieved_return, k));
      for (let k = 0; k < width; k++) row.push(k < e.desired_return.length ? e.achieved_return[k] - e.desired_return[k] : "");
      lines.push(row.map(csvCell).join(","));
    }
    download(`pcn-queries-${stamp()}.csv`, `${lines.join("\n")}\n`, "text/csv");
  }
}

function csvCell(value) {
  const text = value === null || value === undefined ? "" : String(value);
  return /[",\n]/.test(text) ? `"${text.replace(/"/g, '""')}"` : text;
}

function stamp() {
  return new Date().toISOString().slice(0, 19).replace(/[:T]/g, "-");
}
