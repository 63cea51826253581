/* People, not ids: the display name this browser gives the station (its hello's and take's
 * `name`, remembered in localStorage), how a page names a client ("Ada (client-3)"; the id stays,
 * for the audit), and the e-stop's latches and resets logged with who made them: every state
 * carries the newest one (`estop_event`, counted), so each page logs each count once. */

const NAME_KEY = "dpso-teleop.display-name";
export const MAX_NAME = 40; // the server's (app/wire/teleop.py MAX_NAME)

/** The name as the server accepts it (trimmed, 1..MAX_NAME printable characters), or "". */
export function cleanName(text) {
  const name = String(text || "").trim();
  const chars = [...name];
  const printable = chars.every((ch) => ch === " " || !/[\p{C}\p{Z}]/u.test(ch));
  return chars.length && chars.length <= MAX_NAME && printable ? name : "";
}

export function loadName() {
  try {
    return cleanName(localStorage.getItem(NAME_KEY));
  } catch (_) {
    return "";
  }
}

export function saveName(name) {
  try {
    if (name) localStorage.setItem(NAME_KEY, name);
    else localStorage.removeItem(NAME_KEY);
  } catch (_) {
    /* private mode: the name lives in the field only */
  }
}

/** "Ada (client-3)", or the id alone when the client gave no name. */
export function who(id, name) {
  if (!id) return "the station";
  return name ? `${name} (${id})` : id;
}

/** Logs each e-stop latch and reset once, with who made it; `self()` is this page's client id. */
export class EstopEvents {
  constructor(log, self) {
    this.log = log;
    this.self = self;
    this.seen = null; // the count of the newest event logged; null: the next state is the baseline
  }

  /** A new link: its first state is the baseline (what happened before is not news). */
  reset() {
    this.seen = null;
  }

  follow(s) {
    const ev = s.estop_event;
    const count = ev ? ev.count : 0;
    if (this.seen === null) {
      this.seen = count;
      if (s.estop) this.log.add("warn", `e-stop latched before you connected${ev && ev.kind === "latch" ? ` (by ${this.by(ev)})` : ""}`);
      return;
    }
    if (count === this.seen) return;
    const missed = count - this.seen - 1;
    this.seen = count;
    const earlier = missed > 0 ? ` (after ${missed} more latch/reset${missed > 1 ? "es" : ""} in between)` : "";
    if (ev.kind === "latch") {
      this.log.add("warn", ev.by ? `E-STOP latched by ${this.by(ev)}${earlier}` : `E-STOP latched: ${ev.reason}${earlier}`);
    } else {
      this.log.add("info", `e-stop reset by ${this.by(ev)}${earlier}`);
    }
  }

  by(ev) {
    const name = who(ev.by, ev.by_name);
    return ev.by && ev.by === this.self() ? `you, ${name}` : name;
  }
}
