/* The status banner and the deadman box: what the server says, never a status of this page's
 * own. The level and label of each status come from the welcome's "statuses" table (the server's
 * app/wire/statuses.py); the message is the server's, verbatim, for the operator, and the table's
 * plain words for visitors (`plain`: the dashboard). */
import { $, setText } from "./dom.js";
import { who } from "./people.js";

/** The table and the states come from one server, so every status a state names is in it. */
export class StatusBanner {
  constructor(box, { plain = false } = {}) {
    this.box = box;
    this.plain = plain;
    this.table = null;
    this.shown = "";
  }

  setTable(statuses) {
    this.table = statuses;
    this.shown = "";
  }

  levelOf(status) {
    return this.table[status].level;
  }

  /** The server's state: status -> level colour and label, its message (which names a latched
   * e-stop's reason: it is said once), or, while a controlled stop brakes the arm, what in the
   * state started it. Visitors get the status in plain words, and who stopped the arm. */
  showState(s) {
    const { level, label, plain } = this.table[s.status];
    if (this.plain) {
      this._show(s.status, level, label, plain || s.message || "", s.estop ? stoppedBy(s) : "");
      return;
    }
    const message = s.message || "";
    const reason = s.estop && s.estop_reason && !message.includes(s.estop_reason)
      ? `reason: ${s.estop_reason}` : s.status === "stopping" ? stopNote(s) : "";
    this._show(s.status, level, label, message, reason);
  }

  /** No link to the station: nothing is known about the arm, so no status is shown. */
  showOffline(text) {
    this._show("offline", "idle", "NO CONNECTION", text, "the arm's status is unknown here");
  }

  _show(status, level, label, message, note) {
    const key = [status, level, label, message, note].join("\u0000");
    if (key === this.shown) return;
    this.shown = key;
    this.box.dataset.status = status;
    this.box.dataset.level = level;
    setText($(".label", this.box), label);
    setText($(".text", this.box), message);
    $(".text", this.box).title = message;
    setText($(".note", this.box), note);
  }
}

/** Who latched the e-stop, for visitors (the station itself: a fault or its start-up). */
function stoppedBy(s) {
  const ev = s.estop_event;
  if (ev && ev.kind === "latch" && ev.by) return `stopped by ${who(ev.by, ev.by_name)}`;
  return "stopped by the station itself (a check or a fault): the operator looks into it";
}

/** Why a controlled stop runs, from the state's own fields, and where the arm will rest. */
function stopNote(s) {
  const cause = !s.operator ? "no operator" : !s.deadman ? "deadman released"
    : s.needs_rearm ? "the deadman must be pressed afresh" : "";
  const rest = "it rests at the ghost in the 3D view";
  return cause ? `why: ${cause} · ${rest}` : rest;
}

/**
 * The deadman box shows the server's `deadman` (what the arm obeys) and, labelled apart, this
 * page's pad. Its colour never says more than the banner: green only while the server follows
 * the deadman (held, armed, no e-stop) and the banner is not red.
 */
export function deadmanView(s, bannerLevel) {
  if (!s || !s.operator) return { tone: "idle", text: "—", note: "no operator" };
  if (s.estop) return { tone: "stop", text: s.deadman ? "HELD" : "RELEASED", note: "e-stop latched: no motion" };
  if (s.deadman && s.needs_rearm) return { tone: "warn", text: "RE-ARM", note: "release it, then press again" };
  if (bannerLevel === "stop") return { tone: "stop", text: s.deadman ? "HELD" : "RELEASED", note: "the arm holds" };
  if (s.deadman) return { tone: "ok", text: "HELD", note: "the arm follows the pad" };
  return { tone: "warn", text: "RELEASED", note: "hold it to move" };
}
