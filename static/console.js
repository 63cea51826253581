/* Operator console: reads the gamepad(s) (or the keyboard) on a fixed 60 Hz timer and streams
 * the samples to the teleop websocket; shows what the server says the arm is doing. Every safety
 * decision (deadman, re-arm, watchdog, e-stop, limits) is the server's: this page reports the
 * inputs faithfully, keeps sending while an input is active so the watchdog stays fed, and shows
 * the server's status as the server states it (and rumbles the pad when a stop starts or a
 * limit slows the arm: js/rumble.js). */
import { showConnection } from "./js/connection.js";
import { $, $$, fmt, setText } from "./js/dom.js";
import { wireEstop } from "./js/estop.js";
import { EventLog } from "./js/event-log.js";
import { DRIVE_KEYS, pressed, readInputs } from "./js/gamepad.js";
import { FixedRateLoop, SEND_HZ } from "./js/input-loop.js";
import { TeleopLink } from "./js/link.js";
import { buttonName, labelButtons, PadView } from "./js/pad-view.js";
import { cleanName, EstopEvents, loadName, MAX_NAME, saveName, who } from "./js/people.js";
import { Rumble } from "./js/rumble.js";
import { deadmanView, StatusBanner } from "./js/status-banner.js";
import { Telemetry } from "./js/telemetry.js";
import { exposeForTests } from "./js/test-hooks.js";
import { store, takeTokenFromUrl } from "./js/token.js";
import { loadViewer } from "./js/viewer-frame.js";

const TOKEN_KEY = "dpso-teleop.operator-token";
const UI_HZ = 10; // the input panel, the deadman box and the link line
const MAX_BUFFERED = 64 * 1024; // bytes queued in the socket: skip a sample rather than pile up

const ui = {
  form: $("#connect-form"),
  name: $("#name"),
  token: $("#token"),
  control: $("#btn-control"),
  controlHint: $("#control-hint"),
  source: $("#source"),
  deadman: $("#deadman"),
  deadmanServer: $("#deadman-server"),
  deadmanNote: $("#deadman-note"),
  deadmanLocal: $("#deadman-local"),
  loopWarning: $("#loop-warning"),
  linkAge: $("#link-age"),
  inputActive: $("#input-active"),
  inputPanel: $("#input-panel"),
  reset: $("#btn-reset"),
  home: $("#btn-home"),
};
const log = new EventLog($("#log"), $("#errorbox"));
const telemetry = new Telemetry(document);
const banner = new StatusBanner($("#status"));
const rumble = new Rumble();
const padView = new PadView({ pads: $("#pads"), svg: $("#padsvg"), mapping: $("#mapping tbody") });
const keys = new Set(); // held now
const tapped = new Set(); // pressed since the last tick: a tap between two ticks is still sent once
const sentAt = new Set(); // client times of samples in flight, for the round trip
// The server's constants, from its welcome: nothing is driven before it arrives.
let mapping = null;
let staleAfterMs = null;
let takeoverAfter = ""; // "2 s"
let seq = 0;
let inputs = [];
let rtt = null;
let operatorSince = Infinity;
let controlsKey = "";
let homeAsked = false;
let lastNotice = null; // the station's notice last logged (state.notice)
const estopEvents = new EstopEvents(log, () => link.clientId);

const link = new TeleopLink({
  onConn(phase, detail) {
    showConnection(phase, detail, { link, log, banner, pill: $("#conn") });
    refreshControls(true);
  },
  onWelcome(msg) {
    dbg.welcome = msg;
    mapping = msg.mapping;
    staleAfterMs = msg.stale_after_ms;
    takeoverAfter = `${Number((msg.takeover_after_ms / 1000).toFixed(1))} s`;
    banner.setTable(msg.statuses);
    rumble.reset();
    padView.buildMapping(mapping);
    labelButtons(document, mapping);
    ui.control.title = `Take control with the token (displaces an operator whose link is stale for more than ${takeoverAfter}), or give it back`;
    telemetry.setRobot(msg.robot);
    telemetry.setLimits(msg, SEND_HZ);
    const wasOperator = dbg.lastRole === "operator";
    estopEvents.reset();
    if (msg.role === "operator") {
      if (!wasOperator) operatorSince = performance.now();
      leaveTheFields(); // the drive and safety keys are the arm's now, not a field's
      log.add("info", `you are the operator (${who(msg.client_id, link.name)}): release, then hold the deadman to move`);
    } else {
      operatorSince = Infinity;
      log.add(wasOperator ? "warn" : "info", `watching as ${msg.role} (${msg.client_id})`);
    }
    dbg.lastRole = msg.role;
    refreshControls(true);
  },
  onState(s) {
    dbg.state = s;
    if (s.notice !== lastNotice) {
      if (s.notice) log.add("warn", s.notice); // e.g. recording stopped: the arm is not affected
      lastNotice = s.notice;
    }
    estopEvents.follow(s);
    telemetry.update(s);
    banner.showState(s);
    rumble.follow(s.status);
    if (sentAt.delete(s.client_time)) {
      const r = performance.now() - s.client_time;
      rtt = rtt === null ? r : 0.8 * rtt + 0.2 * r;
    }
    if (homeAsked && s.status === "homing" && s.deadman && !s.needs_rearm) homeAsked = false;
    refreshControls(false);
  },
  onError(msg) {
    dbg.errors.push(msg);
    log.add("error", msg.message || msg.code);
    if (msg.code === "bad_name") {
      saveName(""); // the link comes back without it; ask again
      ui.name.value = "";
      ui.name.focus();
    }
    // A site that wants a token from observers too: watch with the token in the field.
    if (msg.code === "bad_token" && link.refusedAs === "observer" && !link.token && ui.token.value) {
      link.connect("observer", ui.token.value.trim());
    }
  },
  onPong(ms) {
    telemetry.metric("ping", ms, 1);
  },
});

const dbg = exposeForTests({
  state: null, welcome: null, errors: [], sent: 0, lastRole: null, link, telemetry,
  get role() { return link.role; },
  get clientId() { return link.clientId; },
  get inputs() { return inputs; },
  get loop() { return loop.health(); },
});

// ----- the input loop: 60 Hz, on its own timer ------------------------------------------------
const loop = new FixedRateLoop(SEND_HZ, (now) => {
  inputs = readInputs(ui.source.value, new Set([...keys, ...tapped]), mapping);
  tapped.clear();
  const driving = inputs.find((i) => i.pad === 0);
  rumble.play(link.isOperator() && driving ? driving.actuator : null, now);
  if (!link.isOperator() || !inputs.length || document.visibilityState !== "visible") return;
  if (link.buffered() > MAX_BUFFERED) return;
  // Pad 1 first: the server keeps it, then applies pad 0 with the fresh orientation pad.
  for (const inp of inputs.slice().reverse()) {
    seq += 1;
    link.send({ type: "gamepad", seq, axes: inp.axes, buttons: inp.buttons, t: now, pad: inp.pad });
  }
  sentAt.add(now);
  if (sentAt.size > 600) sentAt.delete(sentAt.values().next().value);
  dbg.sent += 1;
});

// ----- the page's own views, a few times a second ---------------------------------------------
function drawInputs(now) {
  const s = dbg.state;
  const operator = link.isOperator();
  const view = deadmanView(link.isOpen() ? s : null, s && banner.levelOf(s.status));
  ui.deadman.dataset.tone = view.tone;
  setText(ui.deadmanServer, view.text);
  setText(ui.deadmanNote, view.note);
  const p0 = inputs.find((i) => i.pad === 0);
  setText(ui.deadmanLocal, !p0 || !mapping ? "your pad: none"
    : `your pad: ${buttonName(mapping.deadman)} ${pressed(p0, mapping.deadman) ? "pressed" : "up"}`);

  const health = loop.health(now);
  const slow = operator && now - operatorSince > 1500 && loop.isSlow(staleAfterMs, now);
  ui.loopWarning.hidden = !slow;
  if (slow) setText(ui.loopWarning, `input loop slow: ${health.hz} Hz`);
  telemetry.metric("sent", operator ? health.hz : NaN, 0);
  telemetry.metric("latency", operator ? rtt : NaN, 1);

  const src = inputs.length ? inputs[0].kind : "none";
  setText(ui.inputActive, inputs.length ? `${src} · ${operator ? "streaming" : "not operator"}` : "no input");
  if (ui.inputPanel.getBoundingClientRect().bottom > 0) {
    const why = ui.source.value === "gamepad" ? "no gamepad: plug one in and press a button" : "no input";
    padView.draw(inputs, why);
  }
  const pong = link.lastPongAt ? (now - link.lastPongAt) / 1000 : NaN;
  setText(ui.linkAge, link.isOpen() ? `link alive · last pong ${fmt(pong, 1)} s ago` : "no link");
}

/** Buttons and hints follow the role and the server's state; redrawn when either changes. */
function refreshControls(force) {
  const s = dbg.state;
  const open = link.isOpen();
  const op = link.isOperator();
  const key = JSON.stringify([open, op, s && s.estop, s && s.operator, s && s.mode, s && s.speed,
    s && s.deadman, s && s.needs_rearm, homeAsked]);
  if (!force && key === controlsKey) return;
  controlsKey = key;
  ui.control.textContent = op ? "Release control" : "Take control";
  ui.control.classList.toggle("primary", !op);
  ui.home.disabled = !op || !!(s && s.estop);
  ui.reset.disabled = !op || !(s && s.estop);
  ui.reset.classList.toggle("attention", op && !!(s && s.estop));
  for (const b of $$("#seg-mode button, #seg-speed button")) {
    b.disabled = !op;
    const current = b.parentElement.id === "seg-mode" ? s && s.mode : s && s.speed;
    b.classList.toggle("on", !!current && b.dataset.value === current);
  }
  setText(ui.controlHint, controlHint(s, open, op));
  ui.controlHint.classList.toggle("warn", open && (!op || !!(s && s.estop) || homeAsked));
}

function controlHint(s, open, op) {
  if (!open) return "Not connected: the page reconnects by itself.";
  if (!mapping) return "Connected: waiting for the station's welcome.";
  if (!op) {
    const holder = s && s.operator ? `${who(s.operator, s.operator_name)} is the operator` : "nobody is the operator";
    return `Watching (read only): ${holder}. Take control with the operator token; it displaces an ` +
      `operator only if their link has been stale for more than ${takeoverAfter}.`;
  }
  const deadman = `${buttonName(mapping.deadman)} / Space`;
  if (s && s.estop) return `E-stop latched: 1. release the e-stop (pad ${buttonName(mapping.estop)}, Esc), 2. press Reset.`;
  if (homeAsked) return `Home: release and press the deadman (${deadman}), then hold it: the arm drives home.`;
  return `You are the operator: hold the deadman (${deadman}) to move; release it to stop.`;
}

// ----- controls --------------------------------------------------------------------------------
/** Take control with the token in the field (and the name, if one is given). */
function takeControl() {
  const token = ui.token.value.trim();
  if (!token) {
    log.showError("enter the operator token first");
    ui.token.focus();
    return;
  }
  store(TOKEN_KEY, token);
  log.clearBox();
  rememberName();
  if (link.isOpen()) {
    link.token = token;
    link.command("take", link.name ? { token, name: link.name } : { token });
  } else {
    link.connect("operator", token);
  }
}

/** The name field, once it is valid: remembered, and sent with the next hello or take. */
function rememberName() {
  const typed = ui.name.value.trim();
  const name = cleanName(typed);
  if (typed && !name) {
    log.showError(`a name is 1 to ${MAX_NAME} printable characters: it is not sent`);
    return;
  }
  ui.name.value = name;
  saveName(name);
  link.name = name;
}

/** Focus out of the header's fields (taking control from one must not leave the keys there). */
function leaveTheFields() {
  if (ui.form.contains(document.activeElement)) document.activeElement.blur();
}

// The button alone releases control: Enter in a field only ever takes it (never a release).
ui.control.addEventListener("click", () => (link.isOperator() ? link.command("release") : takeControl()));
ui.form.addEventListener("submit", (ev) => {
  ev.preventDefault();
  if (!link.isOperator()) takeControl();
});
// Two fields and no submit button: the browser submits nothing on Enter, so the fields do it.
ui.form.addEventListener("keydown", (ev) => {
  if ((ev.code === "Enter" || ev.code === "NumpadEnter") && !link.isOperator()) {
    ev.preventDefault();
    takeControl();
  }
});
ui.name.addEventListener("change", rememberName);
ui.home.addEventListener("click", () => {
  link.command("home");
  homeAsked = true;
  log.add("info", "home requested: release and press the deadman, then hold it");
  refreshControls(true);
});
ui.reset.addEventListener("click", () => link.command("reset"));
for (const b of $$("#seg-mode button")) b.addEventListener("click", () => link.command("mode", { value: b.dataset.value }));
for (const b of $$("#seg-speed button")) b.addEventListener("click", () => link.command("speed", { value: b.dataset.value }));
$("#btn-clear-log").addEventListener("click", () => log.clear());
// Buttons must not keep the focus: Space would "click" them instead of holding the deadman.
for (const b of $$("button")) b.addEventListener("mouseup", () => b.blur());
wireEstop($("#btn-estop"), link, log);

// ----- keyboard ------------------------------------------------------------------------------
// While this page is the operator the drive and safety keys are the arm's wherever the focus is
// (a field, a button, the source list): nothing else may take Space, Enter or W from it. Before
// that, the fields are the person's (typing the name and the token).
const typing = (ev) => {
  const t = ev.target;
  return !link.isOperator() && t && (t.tagName === "INPUT" || t.tagName === "SELECT" ||
    t.tagName === "TEXTAREA" || t.isContentEditable);
};
window.addEventListener("keydown", (ev) => {
  if (ev.code === "Escape") {
    keys.add("Escape"); // the e-stop itself is sent by wireEstop
    tapped.add("Escape");
  }
  if (ev.code === "Escape" || typing(ev) || ev.ctrlKey || ev.metaKey || ev.altKey || !DRIVE_KEYS.has(ev.code)) return;
  keys.add(ev.code);
  if (!ev.repeat) tapped.add(ev.code);
  ev.preventDefault(); // no page scroll on arrows/space, no button click, no typing, no submit
}, true);
window.addEventListener("keyup", (ev) => {
  if (keys.delete(ev.code) && !typing(ev)) ev.preventDefault();
}, true);
// Keys held when the focus leaves (3D view clicked, window switched) would never see their
// keyup: drop them all, which releases the deadman.
const dropKeys = () => {
  keys.clear();
  tapped.clear();
};
window.addEventListener("blur", dropKeys);
document.addEventListener("visibilitychange", () => {
  if (document.visibilityState !== "visible") dropKeys();
});
window.addEventListener("gamepadconnected", (ev) => {
  const g = ev.gamepad;
  log.add("info", `gamepad connected: ${g ? g.id : "?"}${g && g.mapping !== "standard" ? " (non-standard mapping)" : ""}`);
});
window.addEventListener("gamepaddisconnected", (ev) => log.add("warn", `gamepad disconnected: ${ev.gamepad ? ev.gamepad.id : "?"}`));

// ----- start -----------------------------------------------------------------------------------
const { token, fromUrl } = takeTokenFromUrl(TOKEN_KEY);
ui.token.value = token;
link.name = loadName();
ui.name.value = link.name;
banner.showOffline("connecting to the station…");
loadViewer($("#viewport"), $("#btn-frame"));
refreshControls(true);
loop.start();
setInterval(() => drawInputs(performance.now()), 1000 / UI_HZ);
// A token in the address (the URL `serve` prints) means "I am the operator": take control.
link.connect(fromUrl ? "operator" : "observer", fromUrl ? token : "");
