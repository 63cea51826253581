/* The pad's rumble: the operator feels a stop start and a limit slow the arm. A cue is a change
 * of the server's status (app/wire/statuses.py) into a stop (stopping, estop: a strong pulse)
 * or into a status in which a limit slows the arm (a light one); the first status after a
 * welcome only sets the baseline (a latched e-stop found on connecting is no stop starting).
 * The input loop plays the newest cue on the driving pad's vibrationActuator (the Gamepad API's
 * "dual-rumble"), where the pad has one, and no cue more often than its GAP_MS. */

const STOPS = new Set(["stopping", "estop"]);
// "collision": the cell's avoidance slowing an approach (the operator feels the arm near an obstacle)
const LIMITS = new Set(["singularity", "workspace_limit", "joint_speed_limit", "collision"]);
const EFFECTS = {
  stop: { startDelay: 0, duration: 140, strongMagnitude: 1.0, weakMagnitude: 0.7 },
  limit: { startDelay: 0, duration: 70, strongMagnitude: 0.0, weakMagnitude: 0.5 },
};
const GAP_MS = { stop: 300, limit: 1500 };

/** A pad's actuator if it plays "dual-rumble" (older Chrome names one type, newer a list). */
function dualRumble(actuator) {
  if (!actuator || typeof actuator.playEffect !== "function") return null;
  const kinds = Array.isArray(actuator.effects) ? actuator.effects : actuator.type ? [actuator.type] : null;
  return !kinds || kinds.includes("dual-rumble") ? actuator : null;
}

export class Rumble {
  constructor() {
    this.status = null;
    this.cue = null;
    this.playedAt = { stop: -Infinity, limit: -Infinity };
  }

  /** A new link's first state is the baseline. */
  reset() {
    this.status = null;
    this.cue = null;
  }

  /** Every state the server sends: a change into a stop, or into a limit from outside one. */
  follow(status) {
    const before = this.status;
    this.status = status;
    if (before === null || status === before) return;
    if (STOPS.has(status)) this.cue = "stop";
    else if (LIMITS.has(status) && !LIMITS.has(before) && this.cue !== "stop") this.cue = "limit";
  }

  /** From the input loop: the pending cue on this actuator (null: the cue is dropped). */
  play(actuator, now) {
    const cue = this.cue;
    this.cue = null;
    const pad = dualRumble(actuator);
    if (!cue || !pad || now - this.playedAt[cue] < GAP_MS[cue]) return;
    this.playedAt[cue] = now;
    try {
      Promise.resolve(pad.playEffect("dual-rumble", EFFECTS[cue])).catch(() => {});
    } catch (_) {
      // A pad that refuses an effect just does not rumble.
    }
  }
}
