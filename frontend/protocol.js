// The rollout websocket's wire protocol, generated from server/protocol.py.
//
// The block between the GENERATED PROTOCOL markers is written by `python -m server.protocol --write`
// (`make protocol`) from the server's JSON schema: every message type with its fields, each field's
// bounds (minimum, maximum, maxItems, ...), the nested records (`step`, `limits`), the error codes
// and done reasons. tests/server/test_protocol_sync.py fails when it differs from what the server
// would write, so never edit it by hand. The code below builds and checks messages from this table,
// so a field added on one side only shows up here as an error. The server's own limits (largest
// horizon, ...) arrive in the `hello` message's `limits`, which `RolloutClient.limits` holds.

// BEGIN GENERATED PROTOCOL: `python -m server.protocol --write` (make protocol) writes this block from server/protocol.py; do not edit it by hand.
export const PROTOCOL = {
  "version": 3,
  "client": {
    "start": {
      "checkpoint": {
        "description": "registry id of the checkpoint",
        "maxLength": 200,
        "minLength": 1,
        "type": "string"
      },
      "desired_return": {
        "items": {
          "maximum": 1000000000.0,
          "minimum": -1000000000.0,
          "type": "number"
        },
        "maxItems": 64,
        "minItems": 1,
        "type": "array"
      },
      "desired_horizon": {
        "description": "desired horizon: a positive integer number of steps",
        "minimum": 1,
        "type": "integer"
      },
      "seed": {
        "anyOf": [
          {
            "maximum": 2147483647,
            "minimum": 0,
            "type": "integer"
          },
          {
            "type": "null"
          }
        ],
        "default": 0,
        "description": "environment seed (null: random)"
      },
      "frames": {
        "default": false,
        "description": "send JPEG frames of the env's render",
        "type": "boolean"
      },
      "frame_every": {
        "default": 1,
        "description": "send a frame every n-th step",
        "maximum": 10000,
        "minimum": 1,
        "type": "integer"
      },
      "frame_fps": {
        "anyOf": [
          {
            "maximum": 1000.0,
            "minimum": 0.1,
            "type": "number"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "at most this many frames a second"
      },
      "fps": {
        "anyOf": [
          {
            "maximum": 10000.0,
            "minimum": 1.0,
            "type": "number"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "pace the stream at most this many steps a second (null: as fast as the environment runs)"
      }
    },
    "stop": {}
  },
  "server": {
    "hello": {
      "protocol_version": {
        "default": 3,
        "type": "integer"
      },
      "server_version": {
        "type": "string"
      },
      "limits": {
        "record": "limits"
      }
    },
    "steps": {
      "steps": {
        "items": {
          "record": "step"
        },
        "maxItems": 64,
        "minItems": 1,
        "type": "array"
      }
    },
    "frame": {
      "t": {
        "type": "integer"
      },
      "mime": {
        "const": "image/jpeg",
        "default": "image/jpeg",
        "type": "string"
      },
      "width": {
        "type": "integer"
      },
      "height": {
        "type": "integer"
      },
      "data": {
        "description": "base64 of the JPEG bytes",
        "type": "string"
      }
    },
    "done": {
      "checkpoint": {
        "type": "string"
      },
      "seed": {
        "anyOf": [
          {
            "type": "integer"
          },
          {
            "type": "null"
          }
        ]
      },
      "desired_return": {
        "description": "the command as started",
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "desired_horizon": {
        "type": "integer"
      },
      "achieved_return": {
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "length": {
        "description": "environment steps taken",
        "type": "integer"
      },
      "reason": {
        "enum": [
          "terminated",
          "truncated",
          "stopped"
        ],
        "type": "string"
      }
    },
    "error": {
      "code": {
        "enum": [
          "bad_json",
          "unknown_type",
          "invalid_message",
          "invalid_command",
          "unauthorized",
          "not_found",
          "broken_checkpoint",
          "busy",
          "rollout_failed"
        ],
        "type": "string"
      },
      "message": {
        "type": "string"
      }
    }
  },
  "records": {
    "step": {
      "t": {
        "description": "0-based step index",
        "type": "integer"
      },
      "observation": {
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "action": {
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "reward": {
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "accrued_return": {
        "description": "sum of rewards up to and including this step",
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "desired_return": {
        "description": "the remaining desired return after this step",
        "items": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ]
        },
        "type": "array"
      },
      "desired_horizon": {
        "anyOf": [
          {
            "type": "number"
          },
          {
            "type": "null"
          }
        ],
        "description": "the remaining desired horizon after this step"
      },
      "terminated": {
        "type": "boolean"
      },
      "truncated": {
        "type": "boolean"
      }
    },
    "limits": {
      "max_horizon": {
        "description": "largest desired_horizon a command may ask for",
        "type": "integer"
      },
      "max_rollout_steps": {
        "description": "environment steps after which a rollout is truncated",
        "type": "integer"
      },
      "max_episodes": {
        "description": "most episodes of one REST rollout request",
        "type": "integer"
      },
      "max_abs_return": {
        "default": 1000000000.0,
        "description": "desired_return entries lie in [-max_abs_return, max_abs_return]",
        "type": "number"
      },
      "max_objectives": {
        "default": 64,
        "description": "most desired_return entries",
        "type": "integer"
      },
      "max_seed": {
        "default": 2147483647,
        "description": "seeds lie in [0, max_seed] (or null: random)",
        "type": "integer"
      },
      "max_frame_every": {
        "default": 10000,
        "description": "largest frame_every",
        "type": "integer"
      },
      "max_frame_fps": {
        "default": 1000.0,
        "description": "largest frame_fps",
        "type": "number"
      },
      "max_fps": {
        "default": 10000.0,
        "description": "largest fps (pace)",
        "type": "number"
      },
      "min_fps": {
        "default": 1.0,
        "description": "smallest fps (pace)",
        "type": "number"
      },
      "min_frame_fps": {
        "default": 0.1,
        "description": "smallest frame_fps",
        "type": "number"
      },
      "max_rollout_seconds": {
        "default": 300.0,
        "description": "wall-clock seconds after which a streamed rollout is truncated",
        "type": "number"
      },
      "max_reliability_runs": {
        "default": 100,
        "description": "most runs of one reliability request (POST .../reliability)",
        "type": "integer"
      },
      "max_map_cells": {
        "default": 900,
        "description": "most cells (columns x rows) of one outcome map (POST .../outcome-map)",
        "type": "integer"
      },
      "max_run_steps": {
        "default": 100000000,
        "description": "largest steps of a training run started with POST /api/runs",
        "type": "integer"
      }
    }
  },
  "error_codes": [
    "bad_json",
    "unknown_type",
    "invalid_message",
    "invalid_command",
    "unauthorized",
    "not_found",
    "broken_checkpoint",
    "busy",
    "rollout_failed"
  ],
  "done_reasons": [
    "terminated",
    "truncated",
    "stopped"
  ],
  "outcome_map": {
    "request": {
      "x_objective": {
        "default": 0,
        "exclusiveMaximum": 64,
        "minimum": 0,
        "type": "integer"
      },
      "y_objective": {
        "default": 1,
        "exclusiveMaximum": 64,
        "minimum": 0,
        "type": "integer"
      },
      "columns": {
        "default": 20,
        "maximum": 450,
        "minimum": 2,
        "type": "integer"
      },
      "rows": {
        "default": 20,
        "maximum": 450,
        "minimum": 2,
        "type": "integer"
      },
      "x_range": {
        "anyOf": [
          {
            "items": {
              "maximum": 1000000000.0,
              "minimum": -1000000000.0,
              "type": "number"
            },
            "maxItems": 2,
            "minItems": 2,
            "type": "array"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "[low, high] desired return on x (null: the front's, 10% wider)"
      },
      "y_range": {
        "anyOf": [
          {
            "items": {
              "maximum": 1000000000.0,
              "minimum": -1000000000.0,
              "type": "number"
            },
            "maxItems": 2,
            "minItems": 2,
            "type": "array"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "as x_range, on y"
      },
      "held_point": {
        "default": 0,
        "description": "front point whose command holds the objectives off the axes",
        "minimum": 0,
        "type": "integer"
      },
      "held_return": {
        "anyOf": [
          {
            "items": {
              "maximum": 1000000000.0,
              "minimum": -1000000000.0,
              "type": "number"
            },
            "maxItems": 64,
            "minItems": 1,
            "type": "array"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "the held values, one per objective (the axes' entries are ignored); overrides held_point"
      },
      "desired_horizon": {
        "anyOf": [
          {
            "description": "desired horizon: a positive integer number of steps",
            "minimum": 1,
            "type": "integer"
          },
          {
            "type": "null"
          }
        ],
        "default": null,
        "description": "every cell's horizon (null: that of the front command nearest the cell)"
      },
      "seed": {
        "anyOf": [
          {
            "maximum": 2147483647,
            "minimum": 0,
            "type": "integer"
          },
          {
            "type": "null"
          }
        ],
        "default": 0,
        "description": "every cell's environment seed"
      }
    },
    "messages": {
      "map": {
        "checkpoint": {
          "type": "string"
        },
        "x_objective": {
          "type": "integer"
        },
        "y_objective": {
          "type": "integer"
        },
        "x_values": {
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "y_values": {
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "held_return": {
          "description": "the first cell's command: the held values, and the axes' lows",
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "value_range": {
          "description": "per objective, the scale of the shortfall (the front's spread)",
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "tolerance": {
          "description": "a cell whose shortfall is at most this delivered its command (fidelity)",
          "type": "number"
        },
        "cells": {
          "type": "integer"
        },
        "cached": {
          "description": "the map was computed before and is served from the cache",
          "type": "boolean"
        }
      },
      "map_cells": {
        "cells": {
          "items": {
            "record": "cell"
          },
          "type": "array"
        },
        "finished": {
          "description": "cells finished so far, these included",
          "type": "integer"
        }
      },
      "map_done": {
        "cells": {
          "type": "integer"
        },
        "seconds": {
          "description": "wall-clock seconds the rollouts took (0 when cached)",
          "type": "number"
        },
        "cached": {
          "type": "boolean"
        }
      },
      "map_error": {
        "message": {
          "type": "string"
        }
      }
    },
    "records": {
      "cell": {
        "index": {
          "description": "row * columns + column",
          "type": "integer"
        },
        "column": {
          "type": "integer"
        },
        "row": {
          "type": "integer"
        },
        "desired_return": {
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "desired_horizon": {
          "type": "integer"
        },
        "achieved_return": {
          "items": {
            "anyOf": [
              {
                "type": "number"
              },
              {
                "type": "null"
              }
            ]
          },
          "type": "array"
        },
        "length": {
          "type": "integer"
        },
        "shortfall": {
          "anyOf": [
            {
              "type": "number"
            },
            {
              "type": "null"
            }
          ],
          "description": "worst normalised shortfall over the objectives (agent.evaluation.worst_shortfalls on value_range)"
        }
      }
    }
  }
};
// END GENERATED PROTOCOL

/** A message that does not fit the protocol table (from the server or about to be sent). */
export class ProtocolMismatch extends Error {}

/**
 * A client message of `type` with `fields`, checked against the table: unknown types and fields
 * the server would reject are caught here, in the page, with a message naming them.
 */
export function clientMessage(type, fields = {}) {
  const known = PROTOCOL.client[type];
  if (!known) throw new ProtocolMismatch(`unknown client message type ${JSON.stringify(type)}`);
  const extra = Object.keys(fields).filter((name) => !(name in known));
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
  if (message.type === "hello") checkFields("limits in the hello message", message.limits, PROTOCOL.records.limits);
  return message;
}

function checkFields(what, object, fields) {
  if (!object || typeof object !== "object") throw new ProtocolMismatch(`${what} is not an object`);
  const known = Object.keys(fields);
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
    this.limits = null; // the server's limits from its hello (see PROTOCOL.records.limits)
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
      this.limits = message.limits;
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
