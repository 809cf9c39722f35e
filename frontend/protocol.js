// The rollout websocket's wire protocol, mirrored from server/protocol.py.
//
// The block between BEGIN and END is exactly what `python -m server.protocol` prints: every message
// type and its fields. tests/server/test_protocol_sync.py fails when the two drift, so regenerate it
// with `python -m server.protocol` when the server's messages change. The code below builds and
// checks messages from this table, so a field added on one side only shows up here as an error.

// BEGIN PROTOCOL
export const PROTOCOL = {
  "version": 2,
  "client": {
    "start": [
      "checkpoint",
      "desired_return",
      "desired_horizon",
      "seed",
      "frames",
      "frame_every",
      "frame_fps",
      "fps"
    ],
    "stop": []
  },
  "server": {
    "hello": [
      "protocol_version",
      "server_version",
      "max_horizon",
      "max_rollout_steps"
    ],
    "steps": [
      "steps"
    ],
    "frame": [
      "t",
      "mime",
      "width",
      "height",
      "data"
    ],
    "done": [
      "checkpoint",
      "seed",
      "desired_return",
      "desired_horizon",
      "achieved_return",
      "length",
      "reason"
    ],
    "error": [
      "code",
      "message"
    ]
  },
  "records": {
    "step": [
      "t",
      "observation",
      "action",
      "reward",
      "accrued_return",
      "desired_return",
      "desired_horizon",
      "terminated",
      "truncated"
    ]
  }
};
// END PROTOCOL

/** A message that does not fit the protocol table (from the server or about to be sent). */
export class ProtocolMismatch extends Error {}

/**
 * A client message of `type` with `fields`, checked against the table: unknown types and fields
 * the server would reject are caught here, in the page, with a message naming them.
 */
export function clientMessage(type, fields = {}) {
  const known = PROTOCOL.client[type];
  if (!known) throw new ProtocolMismatch(`unknown client message type ${JSON.stringify(type)}`);
  const extra = Object.keys(fields).filter((name) => !known.includes(name));
  if (extra.length) throw new ProtocolMismatch(`${type} has no field(s) ${extra.join(", ")}`);
  return { type, ...fields };
}

/**
 * Parse one text frame from the server into a message object, checking that its type is known and
 * that it carries every field the table lists (and no others).
 */
export function parseServerMessage(text) {
  let message;
  try {
    message = JSON.parse(text);
  } catch {
    throw new ProtocolMismatch("the server sent a frame that is not JSON");
  }
  const known = message && PROTOCOL.server[message.type];
  if (!known) throw new ProtocolMismatch(`the server sent an unknown message type ${JSON.stringify(message?.type)}`);
  checkFields(`${message.type} message`, message, known);
  if (message.type === "steps") {
    if (!Array.isArray(message.steps) || !message.steps.length) throw new ProtocolMismatch("steps message without steps");
    for (const step of message.steps) checkFields("step in a steps message", step, PROTOCOL.records.step);
  }
  return message;
}

function checkFields(what, object, known) {
  if (!object || typeof object !== "object") throw new ProtocolMismatch(`${what} is not an object`);
  const missing = known.filter((name) => !(name in object));
  const extra = Object.keys(object).filter((name) => name !== "type" && !known.includes(name));
  if (missing.length || extra.length) {
    const parts = [missing.length && `missing ${missing.join(", ")}`, extra.length && `unexpected ${extra.join(", ")}`];
    throw new ProtocolMismatch(`${what} does not match this page: ${parts.filter(Boolean).join("; ")}`);
  }
}

/** Plain-language text for each error code of the protocol (the server's message follows it). */
export const ERROR_TEXT = {
  bad_json: "The page sent something the server could not read.",
  unknown_type: "The page and the server disagree about the protocol; reload the page.",
  invalid_message: "The page sent a malformed request.",
  invalid_command: "The server rejected this command.",
  unauthorized: "The server needs an access token.",
  not_found: "That checkpoint is not on the server (any more).",
  broken_checkpoint: "That checkpoint cannot be loaded.",
  busy: "The server is busy: every rollout slot is in use.",
  rollout_failed: "The episode failed on the server.",
  // Raised by this page, not the server: a message that does not fit the table above.
  protocol_mismatch: "This page and the server disagree about the rollout protocol; reload the page.",
};

/**
 * One websocket to /ws/rollout that reconnects by itself.
 *
 * Events (subscribe with `on(name, handler)`): "state" ({state, attempt, delay}) with state one of
 * connecting, open, reconnecting; "hello", "frame", "done", "error" with the server's message;
 * "step" with each step of a `steps` message, in order; "lost" when the connection drops while a
 * rollout is running.
 */
export class RolloutClient {
  constructor({ url = defaultSocketUrl(), maxDelayMs = 10_000 } = {}) {
    this.url = url;
    this.maxDelayMs = maxDelayMs;
    this.handlers = new Map();
    this.socket = null;
    this.hello = null;
    this.running = false;
    this.attempt = 0;
    this.closed = false;
    this.waiters = [];
    this.timer = null;
  }

  on(name, handler) {
    if (!this.handlers.has(name)) this.handlers.set(name, []);
    this.handlers.get(name).push(handler);
    return this;
  }

  emit(name, payload) {
    for (const handler of this.handlers.get(name) ?? []) handler(payload);
  }

  connect() {
    this.closed = false;
    clearTimeout(this.timer);
    this.timer = null;
    this.emit("state", { state: this.attempt ? "reconnecting" : "connecting", attempt: this.attempt });
    const socket = new WebSocket(this.url);
    this.socket = socket;
    socket.addEventListener("message", (event) => this.receive(event.data));
    socket.addEventListener("close", () => this.dropped(socket));
    // A failed connection also fires "close"; the reconnect is scheduled there.
    socket.addEventListener("error", () => {});
  }

  receive(text) {
    let message;
    try {
      message = parseServerMessage(text);
    } catch (error) {
      this.emit("error", { type: "error", code: "protocol_mismatch", message: error.message });
      return;
    }
    if (message.type === "hello") {
      this.attempt = 0;
      this.hello = message;
      this.emit("state", { state: "open" });
      for (const resolve of this.waiters.splice(0)) resolve(message);
    }
    if (message.type === "done" || (message.type === "error" && this.running)) this.running = false;
    if (message.type === "steps") {
      // The server batches consecutive steps into one message; the page handles them one by one.
      for (const step of message.steps) this.emit("step", step);
      return;
    }
    this.emit(message.type, message);
  }

  dropped(socket) {
    if (socket !== this.socket) return;
    this.socket = null;
    this.hello = null;
    if (this.running) {
      this.running = false;
      this.emit("lost", {});
    }
    if (this.closed) return;
    const delay = Math.min(this.maxDelayMs, 500 * 2 ** this.attempt);
    this.attempt += 1;
    this.emit("state", { state: "reconnecting", attempt: this.attempt, delay });
    this.timer = setTimeout(() => this.connect(), delay);
  }

  /** Resolves with the hello message once the socket is open (waits through reconnects). */
  ready() {
    if (this.hello && this.socket?.readyState === WebSocket.OPEN) return Promise.resolve(this.hello);
    if (!this.socket && !this.timer && !this.closed) this.connect();
    return new Promise((resolve) => this.waiters.push(resolve));
  }

  /** Connect now instead of waiting for the next scheduled attempt. */
  retryNow() {
    if (this.socket) return;
    clearTimeout(this.timer);
    this.timer = null;
    this.connect();
  }

  send(type, fields) {
    const message = clientMessage(type, fields);
    if (this.socket?.readyState !== WebSocket.OPEN) throw new ProtocolMismatch("not connected to the server");
    this.socket.send(JSON.stringify(message));
    if (type === "start") this.running = true;
    return message;
  }

  async start(fields) {
    await this.ready();
    return this.send("start", fields);
  }

  stop() {
    if (this.socket?.readyState === WebSocket.OPEN) this.send("stop", {});
  }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    this.socket?.close();
  }
}

export function defaultSocketUrl(token = null) {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  const query = token ? `?token=${encodeURIComponent(token)}` : "";
  return `${scheme}//${location.host}/ws/rollout${query}`;
}
