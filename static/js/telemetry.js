/* Telemetry views shared by the console and the dashboard: metric cells ([data-m]), key/value
 * cells ([data-kv]), the joints table (#joints: each joint's position in its limits, and its
 * velocity as a share of its max_velocity) and the end-effector table ([data-pose-panel]).
 * States arrive at up to 60/s; these views redraw a few times a second (REDRAW_HZ), since nobody
 * reads numbers faster and every DOM write costs the page's main thread. */
import { steadyRpy } from "./angles.js";
import { $, $$, deg, el, finite, fmt, setNum, setText } from "./dom.js";
import { who } from "./people.js";
import { describeThreshold, thresholdsOf, toneOf } from "./thresholds.js";

const REDRAW_HZ = 8;

export class Telemetry {
  constructor(root) {
    this.root = root || document;
    this.jointCells = [];
    this.state = null;
    this.drawn = null;
    this.solved = false; // "reached" means something only once a sample was solved
    this.thresholds = {}; // the server's (setLimits), none before the welcome
    this.shownRpy = {}; // target / pose: the roll, pitch, yaw last shown (steadyRpy follows them)
    for (const node of $$("[data-readouts]", this.root)) node.replaceWith(...readoutPanels());
    setInterval(() => this.redraw(), 1000 / REDRAW_HZ);
  }

  q(sel) {
    return $(sel, this.root);
  }

  setRobot(robot) {
    const table = this.q("#joints");
    if (!table || !robot || !Array.isArray(robot.joints)) return;
    const head = el("tr");
    const values = el("tr", { class: "vals" });
    const bars = el("tr", { class: "bars" });
    const lims = el("tr", { class: "lims" });
    const speeds = el("tr", { class: "vels" });
    const speedBars = el("tr", { class: "bars" });
    this.jointCells = robot.joints.map((j, i) => {
      const prism = j.kind === "prismatic";
      const limits = prism
        ? `${fmt(j.lower, 1)}…${fmt(j.upper, 1)} m`
        : `${fmt(deg(j.lower), 0)}…${fmt(deg(j.upper), 0)}°`;
      const symbol = prism ? `d${i + 1}` : `θ${i + 1}`;
      head.append(el("th", { title: `${j.name || ""} (${j.kind})` },
        el("span", { class: "sym", text: symbol }), ` ${j.name || ""}`));
      const value = el("td", { class: "v", "data-joint": String(i), title: `${symbol} in ${prism ? "m" : "degrees"}` });
      values.append(value);
      const marker = el("i");
      const bar = el("div", { class: "jbar", title: `limits ${limits}` }, marker);
      bars.append(el("td", {}, bar));
      lims.append(el("td", { text: limits }));
      const unit = prism ? "m/s" : "rad/s";
      const velocity = el("span", { class: "num", "data-velocity": String(i), text: "–" });
      speeds.append(el("td", { title: `${symbol} velocity, ${unit} (max ${fmt(j.max_velocity, 2)})` },
        velocity, el("small", { class: "unit", text: unit })));
      const fill = el("i");
      const speedBar = el("div", { class: "vbar", title: `share of max_velocity ${fmt(j.max_velocity, 2)} ${unit}` }, fill);
      speedBars.append(el("td", {}, speedBar));
      return { value, marker, bar, prism, lower: j.lower, upper: j.upper, velocity, fill, speedBar, max: j.max_velocity };
    });
    table.replaceChildren(el("thead", {}, head), el("tbody", {}, values, bars, lims, speeds, speedBars));
    this.drawn = null;
  }

  /** The figures' colours from the welcome's constants; each metric's tooltip says them. */
  setLimits(welcome, sendHz) {
    this.thresholds = thresholdsOf(welcome, sendHz);
    for (const node of $$("[data-m]", this.root)) {
      const t = this.thresholds[node.dataset.m];
      if (!t) continue;
      node.dataset.about ??= node.title;
      const unit = $(".unit", node);
      node.title = node.dataset.about + describeThreshold(t, unit && unit.textContent === "ms" ? "ms" : "");
    }
  }

  /** Keep the newest state; redraw() shows it. A step that ran the IK has a solve time. */
  update(s) {
    this.state = s;
    if (s.solve_time_ms > 0) this.solved = true;
  }

  metric(name, value, digits) {
    const node = this.q(`[data-m="${name}"]`);
    if (!node) return;
    setText($(".n span", node) || $(".n", node), typeof value === "string" ? value : fmt(value, digits));
    node.dataset.value = finite(value) ? String(value) : "";
    node.dataset.tone = toneOf(this.thresholds[name], value);
  }

  kv(name, text) {
    for (const node of $$(`[data-kv="${name}"]`, this.root)) setText(node, text);
  }

  redraw() {
    const s = this.state;
    if (!s || s === this.drawn) return;
    this.drawn = s;
    const driving = !!s.operator;
    this.metric("solve", this.solved ? s.solve_time_ms : NaN, 2);
    this.metric("rate", driving ? s.sample_rate : NaN, 0);
    this.metric("server", finite(s.server_ms) ? s.server_ms : NaN, 2);
    this.metric("perr", 1000 * s.position_error, 2);
    this.metric("oerr", 1000 * s.orientation_error, 2);
    this.kv("operator", s.operator ? who(s.operator, s.operator_name) : "nobody");
    this.kv("mode", s.mode || "–");
    this.kv("speed", s.speed || "–");
    this.kv("seq", String(s.seq));
    this.kv("estop", s.estop ? "LATCHED" : "clear"); // why: once, in the banner
    this.drawJoints(s.joints);
    this.drawVelocities(s.velocities);
    this.drawPose(s);
  }

  drawJoints(joints) {
    (Array.isArray(joints) ? joints : []).forEach((q, i) => {
      const cell = this.jointCells[i];
      if (!cell) return;
      setNum(cell.value, q, cell.prism ? 3 : 1, cell.prism ? 1 : 180 / Math.PI);
      cell.value.textContent += cell.prism ? " m" : "°";
      const span = cell.upper - cell.lower;
      const f = span > 0 ? Math.min(1, Math.max(0, (q - cell.lower) / span)) : 0.5;
      cell.marker.style.left = `${(100 * f).toFixed(2)}%`;
      cell.bar.classList.toggle("near", f < 0.03 || f > 0.97);
    });
  }

  /** Each joint's velocity and its share of max_velocity: a bar from the middle, right for +. */
  drawVelocities(velocities) {
    (Array.isArray(velocities) ? velocities : []).forEach((v, i) => {
      const cell = this.jointCells[i];
      if (!cell) return;
      setNum(cell.velocity, v, 2);
      const share = cell.max > 0 && finite(v) ? Math.max(-1, Math.min(1, v / cell.max)) : 0;
      cell.speedBar.dataset.share = String(share);
      cell.fill.style.left = `${(50 + 50 * Math.min(0, share)).toFixed(2)}%`;
      cell.fill.style.width = `${(50 * Math.abs(share)).toFixed(2)}%`;
      cell.speedBar.classList.toggle("near", Math.abs(share) > 0.97);
    });
  }

  drawPose(s) {
    const set = (key, value, digits, scale) => setNum(this.q(`[data-p="${key}"]`), value, digits, scale);
    for (const [which, pose] of [["target", s.target], ["pose", s.pose]]) {
      if (!pose) continue;
      ["x", "y", "z"].forEach((a, i) => set(`${which}.position.${a}`, pose.position[i], 3));
      if (Array.isArray(pose.rpy)) {
        const rpy = steadyRpy(pose.rpy, this.shownRpy[which]);
        this.shownRpy[which] = rpy;
        ["roll", "pitch", "yaw"].forEach((a, i) => set(`${which}.rpy.${a}`, rpy[i], 1, 180 / Math.PI));
      }
      const qn = this.q(`[data-p="${which}.quaternion"]`);
      if (qn && Array.isArray(pose.quaternion)) {
        setText(qn, `[${pose.quaternion.map((v) => fmt(v, 3)).join(", ")}]`);
        qn.dataset.value = JSON.stringify(pose.quaternion);
      }
    }
    set("position_error", s.position_error, 2, 1000);
    set("orientation_error", s.orientation_error, 2, 1000);
    const badge = this.q('[data-p="reached"]');
    if (!badge) return;
    const [text, cls] = !this.solved ? ["no solve yet", "idle"] : s.reached ? ["reached", "ok"] : ["not reached", "bad"];
    setText(badge, text);
    badge.className = `badge ${cls}`;
  }
}

/** The joints panel and the end-effector panel, the same on every page. */
function readoutPanels() {
  const panel = (title, aside, body) => el("div", { class: "panel tight" },
    el("h2", {}, title, el("span", { class: "aside" }, aside)), body);
  const reached = el("span", { class: "badge idle", "data-p": "reached", text: "no solve yet" });
  return [panel("Joints", "[d1, θ2 … θ6]", el("table", { id: "joints", class: "jt" })),
    panel("End effector", reached, posePanel())];
}

/** The end-effector table: target and actual pose side by side, errors and quaternions below. */
const POSE_COLS = [["x", "position.x", "m"], ["y", "position.y", "m"], ["z", "position.z", "m"],
  ["roll", "rpy.roll", "°"], ["pitch", "rpy.pitch", "°"], ["yaw", "rpy.yaw", "°"]];

function posePanel() {
  const headRow = (cells) => el("tr", {}, el("th"), ...cells.map((t) => el("th", { text: t })));
  const row = (label, key) => el("tr", {}, el("td", { text: label }),
    ...POSE_COLS.map(([, path]) => el("td", { class: "v", "data-p": `${key}.${path}`, text: "–" })));
  const units = headRow(POSE_COLS.map(([, , unit]) => unit));
  units.className = "units";
  const table = el("table", { id: "pose", class: "pt" },
    el("thead", {}, headRow(POSE_COLS.map(([name]) => name)), units),
    el("tbody", {}, row("target", "target"), row("actual", "pose")));
  const num = (key) => el("b", { class: "num", "data-p": key, text: "–" });
  const quat = (label, key, title) => el("span", { title }, `q ${label} `,
    el("span", { class: "num", "data-p": key, text: "–" }));
  const foot = el("div", { class: "posefoot" },
    el("span", {}, "error ", num("position_error"), " mm · ", num("orientation_error"), " mrad"),
    quat("target", "target.quaternion", "target quaternion (w, x, y, z)"),
    quat("actual", "pose.quaternion", "actual quaternion (w, x, y, z), FK of the joints"));
  return el("div", {}, table, foot);
}
