// Time travel through training: every evaluation a run kept is a checkpoint with id
// "<run id>@<step>" (server/kept_evaluations.py). Explore lists them beside the checkpoints; the
// Monitor's front at a kept step rolls out that evaluation's network.

import { getJSON } from "./api.js";
import { checkpointLabel, el, envShortName } from "./ui.js";

export const evaluationPaths = {
  all: () => "/api/evaluations",
  run: (runId) => `/api/runs/${encodeURIComponent(runId)}/evaluations`,
};

/** "<run id>@<step>" */
export const evaluationId = (runId, step) => `${runId}@${step}`;
export const isEvaluationId = (id) => /^[^@]+@\d+$/.test(id ?? "");

/** Every run's kept evaluations (listing entries with run_id and step); none if the server cannot say. */
export async function keptEvaluations() {
  try {
    return await getJSON(evaluationPaths.all());
  } catch {
    return [];
  }
}

export function evaluationLabel(entry) {
  if (entry.status !== "ok") return `run ${entry.run_id} @ step ${entry.step.toLocaleString("en-US")} — cannot be loaded`;
  return `run ${entry.run_id} @ step ${entry.step.toLocaleString("en-US")} · ${envShortName(entry.env_id)}`;
}

/** The checkpoint picker's options: the checkpoints, then one group per run of its kept evaluations. */
export function checkpointOptions(entries) {
  const option = (entry, label) => el("option", { value: entry.id, disabled: entry.status !== "ok" }, label);
  const checkpoints = entries.filter((entry) => entry.run_id === undefined);
  const runs = new Map();
  for (const entry of entries.filter((e) => e.run_id !== undefined)) {
    if (!runs.has(entry.run_id)) runs.set(entry.run_id, []);
    runs.get(entry.run_id).push(entry);
  }
  return [
    ...checkpoints.map((entry) => option(entry, checkpointLabel(entry))),
    ...[...runs].map(([runId, kept]) =>
      el("optgroup", { label: `Training run ${runId}: its evaluations (${kept.length} kept)` }, ...kept.map((entry) => option(entry, evaluationLabel(entry)))),
    ),
  ];
}

/** What Explore says about a kept evaluation (null for a checkpoint). */
export function evaluationFact(summary) {
  if (summary?.run_id === undefined) return null;
  return ["Evaluation", `run ${summary.run_id} at step ${summary.step.toLocaleString("en-US")}`];
}

/** A run's kept steps, asked afresh (a live run keeps more as it goes). */
export async function keptSteps(runId) {
  try {
    const listing = await getJSON(evaluationPaths.run(runId));
    return new Set(listing.evaluations.filter((e) => e.status === "ok").map((e) => e.step));
  } catch {
    return new Set();
  }
}

/**
 * Keep the picker's kept evaluations current: when it gets focus (at most every 3 s) the runs'
 * evaluations are asked again, so one a live run kept after the page loaded can be picked at once.
 * `entries()` / `setEntries(list)` read and replace the page's listing (checkpoints first).
 */
export function refreshPickerOnFocus(select, entries, setEntries) {
  let last = -Infinity;
  select.addEventListener("focus", async () => {
    if (performance.now() - last < 3000) return;
    last = performance.now();
    const fresh = await keptEvaluations();
    const current = entries();
    const checkpoints = current.filter((entry) => entry.run_id === undefined);
    const before = current.filter((entry) => entry.run_id !== undefined).map((entry) => entry.id).join(" ");
    if (fresh.map((entry) => entry.id).join(" ") === before) return;
    const value = select.value;
    setEntries([...checkpoints, ...fresh]);
    select.replaceChildren(...checkpointOptions(entries()));
    select.value = value;
  });
}
