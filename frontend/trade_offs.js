// Trade-offs in a link: the side-by-side page's state (?checkpoint=ID&t=R1,R2:H:S&t=...&step=K),
// written by Explore's "Side by side" link and read back by side_by_side.js.

export const MAX_TRADE_OFFS = 3;

/** {desired_return: [..], desired_horizon, seed} -> "-3,3:5:0" (an empty seed: drawn at random). */
export function encodeTradeOff(command) {
  const seed = command.seed === null || command.seed === undefined ? "" : String(command.seed);
  return `${command.desired_return.map((v) => String(v)).join(",")}:${command.desired_horizon}:${seed}`;
}

/** "-3,3:5:0" -> {desired_return, desired_horizon, seed}, or null when it is not one. */
export function decodeTradeOff(text) {
  const [returns, horizon, seed = "0"] = String(text).split(":");
  const desired = (returns ?? "").split(",").map((v) => Number(v.trim().replace(/[−–]/g, "-")));
  const steps = Number(horizon);
  if (!returns || !desired.length || !desired.every(Number.isFinite) || !Number.isInteger(steps) || steps < 1) return null;
  const seedValue = seed === "" ? null : Number(seed);
  if (seedValue !== null && (!Number.isInteger(seedValue) || seedValue < 0)) return null;
  return { desired_return: desired, desired_horizon: steps, seed: seedValue };
}

/** The side-by-side page's link for a checkpoint and its trade-offs (at most three). */
export function sideBySideUrl(checkpoint, commands, step = null) {
  const params = new URLSearchParams();
  params.set("checkpoint", checkpoint);
  for (const command of commands.slice(0, MAX_TRADE_OFFS)) params.append("t", encodeTradeOff(command));
  if (step !== null) params.set("step", String(step));
  return `/side_by_side.html?${params}`;
}
