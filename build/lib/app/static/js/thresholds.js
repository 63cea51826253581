/* When a figure turns amber or red (README, "The console"). Round trip and ping against the
 * 250 ms watchdog; IK solve time against the 4 ms solve budget of a 60 Hz sample; the sample rate
 * against the 60 Hz the console sends. */
export const THRESHOLDS = {
  latency: { warn: 50, bad: 150 }, // ms, gamepad sample -> state
  ping: { warn: 50, bad: 150 }, // ms, websocket round trip
  server: { warn: 4, bad: 8 }, // ms, sample -> broadcast on the server
  solve: { warn: 4, bad: 8 }, // ms, IK solve of one sample
  rate: { warn: 50, bad: 30, low: true }, // samples/s the server receives (lower is worse)
  sent: { warn: 50, bad: 30, low: true }, // samples/s this page sends
};

/** "ok" | "warn" | "bad" for a metric, "" when it has no threshold or no value. */
export function toneOf(name, value) {
  const t = THRESHOLDS[name];
  if (!t || typeof value !== "number" || !Number.isFinite(value)) return "";
  if (t.low) return value < t.bad ? "bad" : value < t.warn ? "warn" : "ok";
  return value > t.bad ? "bad" : value > t.warn ? "warn" : "ok";
}
