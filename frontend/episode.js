// The episode panel: live video, the command counting down, return and action charts, and a
// player (play, pause, scrub) once the episode is done.

import { draw, episodeActions, episodeReturns } from "./plots.js";
import { $, actionNames, el, fmt } from "./ui.js";

const CHART_INTERVAL_MS = 80; // redraw the charts at most ~12 times a second while streaming

/**
 * Run `callback` in a task right after the current frame is painted (call from an animation frame).
 * One channel for all: making a MessageChannel per call cost milliseconds inside the very frame
 * that paints the first step.
 */
const paintChannel = new MessageChannel();
const afterPaintCallbacks = [];
paintChannel.port1.onmessage = () => afterPaintCallbacks.shift()?.();
function afterPaint(callback) {
  afterPaintCallbacks.push(callback);
  paintChannel.port2.postMessage(null);
}

export class EpisodeView {
  constructor() {
    this.names = [];
    this.actionLabels = [];
    this.bounds = null;
    this.reset();
    this.playTimer = null;
    this.rendering = false;
    this.lastChart = 0;
    this.chartTimer = null;
    $("#scrub").addEventListener("input", (event) => {
      this.pause();
      this.showAt(Number(event.target.value));
    });
    $("#play-button").addEventListener("click", () => (this.playTimer ? this.pause() : this.play()));
  }

  reset() {
    this.steps = [];
    this.frames = [];
    this.desired = [];
    this.horizon = 1;
    this.fps = 10;
    this.live = false;
    this.finished = false;
    this.cursor = null;
    this.markedStep = false;
    this.markedFrame = false;
    this.markedFrameReceived = false;
    this.pendingFrame = null;
    this.shownT = null;
    this.stepPainted = false;
    this.framePainted = false;
    this.firstPaintDone = false;
    this.firstPaintCallbacks = [];
  }

  configure({ names, envId, action }) {
    this.pause();
    this.names = names;
    // Two objectives side by side; more in rows of two, which need more height to stay readable.
    $("#returns-plot").classList.toggle("plot-returns-tall", names.length > 2);
    const dims = action?.shape?.[0] ?? 1;
    this.actionLabels = actionNames(envId, dims);
    const finite = (values) => Array.isArray(values) && values.every((v) => v !== null && Number.isFinite(v));
    this.bounds = action && finite(action.low) && finite(action.high) ? { low: action.low, high: action.high } : null;
    this.reset();
    $("#episode-idle").hidden = false;
    $("#episode-body").hidden = true;
    this.setStatus("idle", "Not started");
    $("#episode-hint").textContent = "Run a command to watch the policy act on it, step by step.";
    this.showFrame(null);
    this.updatePlayer();
    this.renderScoreboard(-1);
    for (const id of ["#returns-plot", "#actions-plot"]) Plotly.purge($(id));
  }

  start({ desired, horizon, fps }) {
    this.pause();
    clearTimeout(this.chartTimer);
    this.reset();
    this.desired = desired;
    this.horizon = horizon;
    this.fps = fps ?? 30;
    this.live = true;
    $("#episode-idle").hidden = true;
    $("#episode-body").hidden = false;
    $("#episode-hint").textContent = "The policy is acting now: watch the return it collects close in on what you asked for.";
    this.showFrame(null, "Waiting for the first frame…");
    this.updatePlayer();
    this.renderScoreboard(-1);
    // New axes for the new episode, drawn after its first step is painted (not in the way of it).
    this.revision = `r${Math.random()}`;
    for (const id of ["#returns-plot", "#actions-plot"]) delete $(id).dataset.points;
  }

  step(message) {
    if (!this.steps.length) performance.mark("pcn:first-step-received");
    this.steps.push(message);
    this.setStatus("running", `Step ${message.t + 1} of ${this.horizon} asked`);
    this.schedule();
  }

  frame(message) {
    const frame = { t: message.t, src: `data:${message.mime};base64,${message.data}`, width: message.width, height: message.height };
    this.frames.push(frame);
    if (!this.live) return;
    if (!this.markedFrameReceived) {
      this.markedFrameReceived = true;
      performance.mark("pcn:first-frame-received");
    }
    if (this.markedFrame) {
      frame.decoded = true; // later frames replace a shown one: decoded as they are painted
    } else {
      // Until one is on screen, frames are decoded as they arrive, off the page, and join it
      // decoded: the first is painted in the first animation frame after its decode, not decoded
      // in one and painted in the next (and never shown half-loaded).
      const image = new Image();
      image.src = frame.src;
      const ready = () => {
        frame.decoded = true;
        this.schedule();
      };
      image.decode().then(() => {
        frame.image = image;
        ready();
      }, ready); // shown anyway: the <img> reports what is wrong with it
    }
    this.pendingFrame = frame;
    this.schedule();
  }

  done(message) {
    this.live = false;
    this.finished = true;
    // Nothing waits for a first paint once an episode is done: what still waited runs now.
    clearTimeout(this.firstPaintTimer);
    const waiting = this.firstPaintDone ? [] : this.firstPaintCallbacks.splice(0);
    this.firstPaintCallbacks = [];
    this.firstPaintDone = true;
    waiting.forEach((callback) => callback());
    const reasons = { terminated: "Finished", truncated: "Time limit reached", stopped: "Stopped" };
    this.setStatus(message.reason === "stopped" ? "stopped" : "done", `${reasons[message.reason]} after ${message.length} step${message.length === 1 ? "" : "s"}`);
    $("#episode-hint").textContent = this.frames.length
      ? "Press play or drag the slider to replay the episode; the charts follow."
      : "Drag the slider to step through the episode; the charts follow.";
    this.cursor = null;
    this.updatePlayer();
    this.showAt(this.steps.length - 1, { fromDone: true });
  }

  setStatus(kind, text) {
    const badge = $("#episode-status");
    badge.dataset.state = kind;
    badge.textContent = text;
  }

  // ------------------------------------------------------------------ drawing
  schedule() {
    if (this.rendering) return;
    this.rendering = true;
    requestAnimationFrame(() => {
      this.rendering = false;
      // The newest frame that can be painted now (before the first is shown, the newest decoded).
      const ready = this.pendingFrame?.decoded ? this.pendingFrame : this.pendingFrame && this.frames.findLast((f) => f.decoded && f.t > (this.shownT ?? -1));
      if (ready) {
        this.inAnimationFrame = true;
        this.showFrame(ready);
        this.inAnimationFrame = false;
        if (ready === this.pendingFrame) this.pendingFrame = null;
        this.shownT = ready.t;
      }
      this.renderScoreboard(this.steps.length - 1);
      if (this.steps.length && !this.markedStep) {
        // Measured in bench/frontend_latency.py: from the click to the first step on screen. A
        // task posted from the animation frame runs once the frame (layout and paint) is done.
        this.markedStep = true;
        afterPaint(() => {
          performance.mark("pcn:first-step");
          this.stepPainted = true;
          this.maybeFirstPaint();
        });
      }
      // The charts (Plotly, the heaviest drawing here) wait until the first step and frame are on
      // screen, then follow in tasks after each frame's paint, at most every 80 ms.
      if (this.firstPaintDone) this.scheduleCharts();
    });
  }

  scheduleCharts() {
    clearTimeout(this.chartTimer);
    const wait = Math.max(0, CHART_INTERVAL_MS - (performance.now() - this.lastChart));
    this.chartTimer = setTimeout(() => this.drawCharts(), wait);
  }

  /**
   * Run `callback` once the episode's first step (and, with video, its first frame) is on screen:
   * heavy redraws elsewhere on the page wait for that, so they never delay what the person waits for.
   */
  afterFirstPaint(callback) {
    this.firstPaintCallbacks.push(callback);
    clearTimeout(this.firstPaintTimer);
    this.firstPaintTimer = setTimeout(() => this.runFirstPaintCallbacks(), 1000); // nothing came: do it anyway
    this.maybeFirstPaint();
  }

  maybeFirstPaint() {
    const video = $("#video")?.checked !== false;
    if (!this.firstPaintDone && this.stepPainted && (!video || this.framePainted || this.finished)) this.runFirstPaintCallbacks();
  }

  runFirstPaintCallbacks() {
    clearTimeout(this.firstPaintTimer);
    if (this.firstPaintDone) return;
    this.firstPaintDone = true;
    const waiting = this.firstPaintCallbacks.splice(0);
    setTimeout(() => {
      waiting.forEach((callback) => callback());
      if (this.live) this.scheduleCharts();
    }, 0);
  }

  drawCharts(resetZoom = false) {
    this.lastChart = performance.now();
    if ($("#episode-body").hidden) return;
    const revision = resetZoom ? `r${Math.random()}` : this.revision ?? "r0";
    this.revision = revision;
    const names = this.names;
    if (!names.length) return;
    const desired = this.desired.length ? this.desired : names.map(() => 0);
    const returns = episodeReturns(names, { desired, horizon: this.horizon, steps: this.steps, cursor: this.cursor, uirevision: revision });
    const actions = episodeActions(this.actionLabels, { steps: this.steps, bounds: this.bounds, horizon: this.horizon, cursor: this.cursor === null ? null : this.cursor - 1, uirevision: revision });
    draw($("#returns-plot"), returns);
    draw($("#actions-plot"), actions);
    $("#returns-plot").dataset.points = String(this.steps.length);
  }

  renderScoreboard(index) {
    const body = $("#scoreboard tbody");
    const step = index >= 0 ? this.steps[index] : null;
    const desired = this.desired;
    // Still to get is what was asked minus what was collected, as the text under the table says:
    // below zero when the episode got more (or took longer) than asked. The policy's own input is
    // the same command clamped (at least 1 step left, at most its max_return), shown on hover.
    const rows = this.names.map((name, k) =>
      el(
        "tr",
        {},
        el("th", { scope: "row" }, name),
        el("td", {}, desired.length ? fmt(desired[k], 4) : "—"),
        el("td", {}, step ? fmt(step.accrued_return[k], 4) : desired.length ? "0" : "—"),
        el(
          "td",
          { class: "countdown", title: step ? `the policy was steered by ${fmt(step.desired_return[k], 4)}` : null },
          step ? fmt(desired[k] - step.accrued_return[k], 4) : desired.length ? fmt(desired[k], 4) : "—",
        ),
      ),
    );
    const taken = step ? step.t + 1 : 0;
    rows.push(
      el(
        "tr",
        { class: "steps-row" },
        el("th", { scope: "row" }, "steps"),
        el("td", {}, desired.length ? fmt(this.horizon) : "—"),
        el("td", {}, desired.length ? fmt(taken) : "—"),
        el(
          "td",
          { class: "countdown", title: step ? `the policy was steered by ${fmt(step.desired_horizon)} steps left` : null },
          step ? fmt(this.horizon - taken) : desired.length ? fmt(this.horizon) : "—",
        ),
      ),
    );
    body.replaceChildren(...rows);
    const last = $("#last-step");
    if (!step) {
      last.replaceChildren();
      return;
    }
    const parts = (labels, values) => labels.map((label, k) => `${label} ${fmt(values[k])}`).join(", ");
    last.replaceChildren(
      el("b", {}, `Step ${step.t + 1}: `),
      `reward ${parts(this.names, step.reward)}; action ${parts(this.actionLabels, step.action)}`,
      step.terminated ? " · the episode ended here" : step.truncated ? " · the time limit ended it here" : "",
    );
  }

  showFrame(frame, placeholder = "The video appears here") {
    let image = $("#frame");
    const box = $("#frame-placeholder");
    if (!frame) {
      image.hidden = true;
      image.removeAttribute("src");
      box.hidden = false;
      box.textContent = $("#video")?.checked === false && this.live ? "Video is off for this episode" : placeholder;
      return;
    }
    if (frame.image) {
      // The first frame, decoded off the page (see frame()): the element itself joins the page.
      frame.image.id = image.id;
      frame.image.alt = image.alt;
      image.replaceWith(frame.image);
      [image, frame.image] = [frame.image, null];
    } else if (image.getAttribute("src") !== frame.src) {
      image.src = frame.src;
    }
    if (!this.markedFrame) {
      // Measured in bench/frontend_latency.py: from the click to the first frame on screen. In
      // schedule()'s animation frame it is painted with that frame; anywhere else, with the next.
      this.markedFrame = true;
      const painted = () =>
        afterPaint(() => {
          performance.mark("pcn:first-frame");
          this.framePainted = true;
          this.maybeFirstPaint();
        });
      if (this.inAnimationFrame) painted();
      else requestAnimationFrame(painted);
    }
    image.dataset.t = String(frame.t);
    image.hidden = false;
    box.hidden = true;
  }

  /** The frame shown at step index `index`: the last one rendered at or before it. */
  frameAt(index) {
    let found = null;
    for (const frame of this.frames) {
      if (frame.t <= index) found = frame;
      else break;
    }
    return found ?? this.frames[0] ?? null;
  }

  showAt(index, { fromDone = false } = {}) {
    if (!this.steps.length) {
      this.updatePlayer();
      return;
    }
    const clamped = Math.max(0, Math.min(this.steps.length - 1, index));
    const last = clamped === this.steps.length - 1;
    this.cursor = fromDone || last ? null : clamped + 1;
    $("#scrub").value = String(clamped);
    $("#scrub-label").textContent = `step ${clamped + 1} of ${this.steps.length}`;
    this.showFrame(this.frameAt(clamped), this.frames.length ? undefined : "No video for this episode");
    this.renderScoreboard(clamped);
    this.drawCharts();
  }

  updatePlayer() {
    const ready = this.finished && this.steps.length > 0;
    const scrub = $("#scrub");
    scrub.disabled = !ready;
    scrub.max = String(Math.max(0, this.steps.length - 1));
    $("#play-button").disabled = !ready;
    if (!ready) {
      scrub.value = "0";
      $("#scrub-label").textContent = this.live ? "live" : `step 0 of ${this.steps.length}`;
    }
  }

  play() {
    if (!this.finished || !this.steps.length) return;
    let index = Number($("#scrub").value);
    if (index >= this.steps.length - 1) index = 0;
    const interval = 1000 / Math.min(30, this.fps ?? 30);
    $("#play-button").textContent = "❚❚";
    $("#play-button").setAttribute("aria-label", "Pause");
    this.showAt(index);
    this.playTimer = setInterval(() => {
      index += 1;
      if (index >= this.steps.length) {
        this.pause();
        this.showAt(this.steps.length - 1, { fromDone: true });
        return;
      }
      this.showAt(index);
    }, interval);
  }

  pause() {
    clearInterval(this.playTimer);
    this.playTimer = null;
    const button = $("#play-button");
    if (button) {
      button.textContent = "▶";
      button.setAttribute("aria-label", "Play");
    }
  }
}
