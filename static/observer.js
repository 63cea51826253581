/* The live dashboard (/observer), for a big screen in a visitors' room: the arm, the status and
 * who is operating at a glance (by name, in plain words), telemetry and the live error plots. It
 * watches as an observer and sends no gamepad samples; its one command is the e-stop, which
 * anyone may press (named by the name this browser gave the console, if any). */
import { showConnection } from "./js/connection.js";
import { $, fmt, setText } from "./js/dom.js";
import { ErrorPlot } from "./js/error-plot.js";
import { wireEstop } from "./js/estop.js";
import { EventLog } from "./js/event-log.js";
import { SEND_HZ } from "./js/input-loop.js";
import { TeleopLink } from "./js/link.js";
import { EstopEvents, loadName, who } from "./js/people.js";
import { deadmanView, StatusBanner } from "./js/status-banner.js";
import { Telemetry } from "./js/telemetry.js";
import { exposeForTests } from "./js/test-hooks.js";
import { store, takeTokenFromUrl } from "./js/token.js";
import { loadViewer } from "./js/viewer-frame.js";

const TOKEN_KEY = "dpso-teleop.viewer-token";
const PLOT_HZ = 5;
const STATUS_SETTLE = 400; // ms a status must last before the log records it (stop-level at once)

const log = new EventLog($("#log"), $("#errorbox"));
const telemetry = new Telemetry(document);
const banner = new StatusBanner($("#status"), { plain: true });
const plots = {
  position: new ErrorPlot($("#plot-position"), $("#plot-position-value"), { color: "#ff6b5b", digits: 3, unit: "mm" }),
  orientation: new ErrorPlot($("#plot-orientation"), $("#plot-orientation-value"), { color: "#4ea1ff", digits: 3, unit: "mrad" }),
};
const stateTimes = [];
const dbg = exposeForTests({ state: null, welcome: null, errors: [], states: 0 });
let loggedStatus = null;
let statusTimer = null;
let loggedOperator;
let statuses = {};

function logStatus(s, level) {
  clearTimeout(statusTimer);
  if (s.status === loggedStatus) return;
  const record = () => {
    loggedStatus = s.status;
    const info = statuses[s.status] || {};
    log.add(level === "stop" ? "warn" : "info", `${info.label || s.status}: ${info.plain || s.message || ""}`);
  };
  if (level === "stop") record();
  else statusTimer = setTimeout(record, STATUS_SETTLE);
}

const link = new TeleopLink({
  onConn(phase, detail) {
    showConnection(phase, detail, { link, log, banner, pill: $("#conn") });
  },
  onWelcome(msg) {
    dbg.welcome = msg;
    banner.setTable(msg.statuses);
    statuses = msg.statuses;
    estopEvents.reset();
    telemetry.setRobot(msg.robot);
    telemetry.setLimits(msg, SEND_HZ);
    $('[data-m="states"]').title = `state messages this page receives per second (at most ${fmt(msg.observer_rate_hz, 0)})`;
    $("#token-form").hidden = true;
    log.add("info", `watching as ${msg.role} (${who(msg.client_id, link.name)})`);
  },
  onState(s) {
    dbg.state = s;
    dbg.states += 1;
    estopEvents.follow(s);
    stateTimes.push(performance.now());
    telemetry.update(s);
    banner.showState(s);
    const level = banner.levelOf(s.status);
    const view = deadmanView(s, level);
    $("#operator-box").dataset.tone = s.operator ? view.tone : "idle";
    setText($("#deadman-server"), view.text === "—" ? "–" : view.text.toLowerCase());
    logStatus(s, level);
    const operator = s.operator && who(s.operator, s.operator_name);
    if (operator !== loggedOperator) {
      log.add("info", operator ? `operator: ${operator}` : "no operator");
      loggedOperator = operator;
    }
  },
  onError(msg) {
    dbg.errors.push(msg);
    log.add("error", msg.message || msg.code);
    if (msg.code === "bad_token" && link.refusedAs === "observer") {
      $("#token-form").hidden = false; // this site wants a token from viewers too
      $("#token").focus();
    }
  },
  onPong(ms) {
    telemetry.metric("ping", ms, 1);
  },
});
dbg.link = link;
link.name = loadName();
const estopEvents = new EstopEvents(log, () => link.clientId);
wireEstop($("#btn-estop"), link, log);

$("#token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const token = $("#token").value.trim();
  store(TOKEN_KEY, token);
  log.clearBox();
  link.connect("observer", token);
});

// The plots sample the newest state a few times a second; the link line says the link is alive
// even when no state arrives (no operator: states only come on a change).
const t0 = performance.now();
setInterval(() => {
  const now = performance.now();
  while (stateTimes.length && now - stateTimes[0] > 1000) stateTimes.shift();
  telemetry.metric("states", stateTimes.length, 0);
  const s = dbg.state;
  if (s && link.isOpen()) {
    plots.position.push((now - t0) / 1000, 1000 * s.position_error);
    plots.orientation.push((now - t0) / 1000, 1000 * s.orientation_error);
  }
  plots.position.draw();
  plots.orientation.draw();
  const pong = link.lastPongAt ? (now - link.lastPongAt) / 1000 : NaN;
  setText($("#link-age"), link.isOpen() ? `link alive · last pong ${fmt(pong, 1)} s ago` : "no link");
}, 1000 / PLOT_HZ);

const { token, fromUrl } = takeTokenFromUrl(TOKEN_KEY);
$("#token").value = token;
banner.showOffline("connecting to the station…");
loadViewer($("#viewport"), $("#btn-frame"));
link.connect("observer", fromUrl ? token : "");
