// The REST API, with every failure turned into an ApiError whose message a person can act on.

const TOKEN_KEY = "pcn-explorer.token";

export class ApiError extends Error {
  /** status 0 means the server could not be reached at all. */
  constructor(status, detail, body = null) {
    super(detail);
    this.status = status;
    this.detail = detail;
    this.body = body;
  }

  get busy() {
    return this.status === 429;
  }
}

export function token() {
  return localStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) localStorage.setItem(TOKEN_KEY, value);
  else localStorage.removeItem(TOKEN_KEY);
}

const STATUS_TEXT = {
  401: "The server needs an access token",
  403: "The server refused the request",
  404: "Not found",
  409: "Not possible right now",
  422: "Invalid request",
  429: "The server is busy",
  503: "The run store cannot be read",
};

/** fetch() a JSON endpoint; resolves with the parsed body or throws ApiError. */
export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const saved = token();
  if (saved && method !== "GET") headers.Authorization = `Bearer ${saved}`;
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), signal });
  } catch (error) {
    if (error.name === "AbortError") throw error;
    throw new ApiError(0, "The server cannot be reached. Is `pcn serve` still running?");
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (!response.ok) {
    const detail = data?.detail ?? `${STATUS_TEXT[response.status] ?? "Server error"} (HTTP ${response.status})`;
    throw new ApiError(response.status, detail, data);
  }
  return data;
}

export const getJSON = (path, options) => api(path, options);
export const postJSON = (path, body, options) => api(path, { ...options, method: "POST", body });

/** Paths of the API, in one place. */
export const paths = {
  health: () => "/api/health",
  limits: () => "/api/limits",
  checkpoints: () => "/api/checkpoints",
  checkpoint: (id) => `/api/checkpoints/${encodeURIComponent(id)}`,
  front: (id) => `/api/checkpoints/${encodeURIComponent(id)}/front`,
  rollouts: (id) => `/api/checkpoints/${encodeURIComponent(id)}/rollouts`,
  presets: () => "/api/presets",
  runs: () => "/api/runs",
  run: (id) => `/api/runs/${encodeURIComponent(id)}`,
  runMetrics: (id, after = 0) => `/api/runs/${encodeURIComponent(id)}/metrics?after=${after}`,
  runFronts: (id, after = 0) => `/api/runs/${encodeURIComponent(id)}/fronts?after=${after}`,
  runEvents: (id) => `/api/runs/${encodeURIComponent(id)}/events`,
  stopRun: (id) => `/api/runs/${encodeURIComponent(id)}/stop`,
  baselines: () => "/api/baselines",
};
