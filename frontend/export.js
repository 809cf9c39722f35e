// Exports for a presentation: the episode shown as a GIF or MP4, and the checkpoint as one
// self-contained HTML report. The server records them (POST /api/checkpoints/{id}/clips and
// /report, server/routers/exports.py); the page only asks and saves the file.

import { ApiError, token } from "./api.js";
import { $, banner } from "./ui.js";

const MAX_REPORT_POINTS = 8; // server/schemas.py ReportRequest.points

export const exportPaths = {
  clip: (id) => `/api/checkpoints/${encodeURIComponent(id)}/clips`,
  report: (id) => `/api/checkpoints/${encodeURIComponent(id)}/report`,
};

async function download(path, body, fallbackName) {
  const headers = { "Content-Type": "application/json" };
  const saved = token();
  if (saved) headers.Authorization = `Bearer ${saved}`;
  let response;
  try {
    response = await fetch(path, { method: "POST", headers, body: JSON.stringify(body) });
  } catch {
    throw new ApiError(0, "The server cannot be reached. Is `pcn serve` still running?");
  }
  if (!response.ok) {
    let detail = `HTTP ${response.status}`;
    try {
      detail = (await response.json()).detail ?? detail;
    } catch {
      // not JSON: keep the status
    }
    throw new ApiError(response.status, detail);
  }
  const name = /filename="([^"]+)"/.exec(response.headers.get("Content-Disposition") ?? "")?.[1] ?? fallbackName;
  const url = URL.createObjectURL(await response.blob());
  const link = Object.assign(document.createElement("a"), { href: url, download: name });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
  return { name, frames: response.headers.get("X-Clip-Frames"), length: response.headers.get("X-Episode-Length") };
}

async function busy(button, text, work) {
  const label = button.textContent;
  button.disabled = true;
  button.textContent = text;
  try {
    await work();
    banner.clear("export");
  } catch (error) {
    const why = error instanceof ApiError && error.busy ? "the server is busy; try again in a moment" : error.message;
    banner.show("export", "error", `The export failed: ${why}`);
  } finally {
    button.disabled = false;
    button.textContent = label;
  }
}

/**
 * Wire the export buttons. `current()` returns {checkpoint, query, history}: the checkpoint shown,
 * the last finished episode's command (query.achieved_return set once it is done) and the queries.
 */
export function wireExports(current) {
  for (const format of ["gif", "mp4"]) {
    const button = $(`#download-${format}`);
    button.addEventListener("click", () => {
      const { checkpoint, query } = current();
      if (!checkpoint || !query || query.achieved_return === null) return;
      const body = { desired_return: query.desired_return, desired_horizon: Number(query.desired_horizon), seed: query.seed, format };
      busy(button, `Recording the ${format.toUpperCase()}…`, async () => {
        const saved = await download(exportPaths.clip(checkpoint), body, `episode.${format}`);
        $("#export-status").textContent = `Saved ${saved.name}: ${saved.frames} frames of the ${saved.length}-step episode.`;
      });
    });
  }
  const report = $("#download-report");
  report.addEventListener("click", () => {
    const { checkpoint, history } = current();
    if (!checkpoint) return;
    // The trade-offs shown are the front points run here (most recent first); none run: the server picks.
    const picked = [...new Set(history.filter((h) => h.checkpoint === checkpoint && Number.isInteger(h.point_index)).map((h) => h.point_index).reverse())];
    const points = picked.length ? picked.slice(0, MAX_REPORT_POINTS) : null;
    busy(report, "Making the report…", async () => {
      const saved = await download(exportPaths.report(checkpoint), { points, seed: 0 }, "report.html");
      banner.show("export", "ok", `Saved ${saved.name}: one file that opens in any browser, offline.`);
      setTimeout(() => banner.clear("export"), 5000);
    });
  });
  // The episode buttons work on a finished episode: enabled once its result is shown.
  const sync = () => {
    const { query } = current();
    const ready = Boolean(query && query.achieved_return) && $("#episode-status").dataset.state !== "running";
    for (const format of ["gif", "mp4"]) $(`#download-${format}`).disabled = !ready;
  };
  new MutationObserver(sync).observe($("#episode-status"), { attributes: true, childList: true });
  sync();
}
