/* Shared by the operator console and the observer page: the teleop websocket link (hello,
 * reconnect with backoff, ping) and the telemetry views (status banner, metrics, joints, pose,
 * event log). Plain script, no build step: everything hangs off window.Teleop. */
(function () {
  "use strict";

  const T = (window.Teleop = {});

  T.$ = (sel, root) => (root || document).querySelector(sel);
  T.$$ = (sel, root) => Array.from((root || document).querySelectorAll(sel));

  T.el = function (tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else if (k.startsWith("data-")) node.setAttribute(k, v);
      else node[k] = v;
    }
    for (const c of children) node.append(c);
    return node;
  };

  const finite = (x) => typeof x === "number" && Number.isFinite(x);
  T.finite = finite;
  T.fmt = function (x, digits = 3) {
    if (!finite(x)) return "–";
    const s = x.toFixed(digits);
    return /^-0\.?0*$/.test(s) ? s.slice(1) : s; // no "-0.0"
  };
  T.deg = (r) => (r * 180) / Math.PI;

  /** Set a cell's text and keep the full-precision number in data-value (tests read it). */
  T.setNum = function (node, value, digits, scale = 1) {
    if (!node) return;
    node.textContent = T.fmt(finite(value) ? value * scale : value, digits);
    node.dataset.value = finite(value) ? String(value) : "";
  };

  // What each server status means, for the big banner.
  T.STATUS = {
    moving: ["Moving", "the arm follows the target"],
    holding: ["Holding", "deadman held, target still"],
    homing: ["Homing", "driving back to the home pose"],
    deadman_released: ["Deadman released", "hold LB (button 4) to move"],
    stale: ["Link stale", "no gamepad sample within the watchdog time"],
    unreachable: ["Unreachable", "target outside the reachable set"],
    workspace_limit: ["Workspace limit", "target held at the boundary"],
    joint_speed_limit: ["Joint speed limit", "approaching the IK answer"],
    estop: ["E-STOP", "latched: release it, then reset"],
    no_operator: ["No operator", "nobody holds control"],
    offline: ["Offline", "not connected to the station"],
  };

  // ----- the websocket link ------------------------------------------------------------------
  /**
   * One teleop websocket. connect(role, token) opens it (closing any previous one) and sends the
   * hello; a dropped connection is re-opened with exponential backoff, asking again for the role
   * the server last granted. Callbacks: onConn(phase, detail), onWelcome(msg), onState(msg),
   * onError(msg), onPong(rttMs).
   */
  class Link {
    constructor(handlers) {
      this.h = handlers || {};
      this.ws = null;
      this.role = null; // granted by the server's welcome
      this.wantRole = "observer";
      this.token = "";
      this.clientId = null;
      this.manual = true;
      this.attempt = 0;
      this.timer = null;
      this.pingTimer = null;
      this.pingRtt = null;
      this.welcomed = false;
      this.fastRetry = false;
    }

    get url() {
      const proto = location.protocol === "https:" ? "wss:" : "ws:";
      return `${proto}//${location.host}/ws/teleop`;
    }

    isOpen() {
      return !!this.ws && this.ws.readyState === WebSocket.OPEN && this.welcomed;
    }

    connect(role, token) {
      this.wantRole = role;
      if (token !== undefined) this.token = token;
      this.manual = false;
      this.attempt = 0;
      this._open();
    }

    disconnect() {
      this.manual = true;
      clearTimeout(this.timer);
      this._drop();
      this._emit("onConn", "closed", "disconnected");
    }

    send(msg) {
      if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
      this.ws.send(JSON.stringify(msg));
      return true;
    }

    command(action, extra) {
      return this.send(Object.assign({ type: "command", action }, extra || {}));
    }

    buffered() {
      return this.ws ? this.ws.bufferedAmount : 0;
    }

    _emit(name, ...args) {
      const fn = this.h[name];
      if (fn) {
        try {
          fn(...args);
        } catch (err) {
          console.error(err);
        }
      }
    }

    _drop() {
      clearInterval(this.pingTimer);
      const ws = this.ws;
      this.ws = null;
      this.role = null;
      this.welcomed = false;
      if (ws) {
        ws.onopen = ws.onmessage = ws.onclose = ws.onerror = null;
        try {
          ws.close(1000);
        } catch (_) {
          /* already closed */
        }
      }
    }

    _open() {
      clearTimeout(this.timer);
      this._drop();
      this._emit("onConn", "connecting", this.wantRole);
      let ws;
      try {
        ws = new WebSocket(this.url);
      } catch (err) {
        this._emit("onError", { code: "socket", message: String(err) });
        this._schedule();
        return;
      }
      this.ws = ws;
      ws.onopen = () => {
        const hello = { type: "hello", role: this.wantRole };
        if (this.wantRole === "operator") hello.token = this.token;
        ws.send(JSON.stringify(hello));
      };
      ws.onmessage = (ev) => {
        let msg;
        try {
          msg = JSON.parse(ev.data);
        } catch (_) {
          return;
        }
        this._message(msg);
      };
      ws.onclose = (ev) => {
        if (this.ws !== ws) return;
        const why = ev.code === 1008 ? "refused by the server" : `closed (code ${ev.code})`;
        this._drop();
        if (this.manual) {
          this._emit("onConn", "closed", why);
        } else {
          this._schedule(why);
        }
      };
      ws.onerror = () => {
        /* onclose follows and schedules the retry */
      };
    }

    _schedule(why) {
      const base = Math.min(8000, 500 * 2 ** this.attempt);
      const delay = this.attempt === 0 && this.fastRetry ? 50 : base * (0.8 + 0.4 * Math.random());
      this.fastRetry = false;
      this.attempt += 1;
      this._emit("onConn", "retry", { why: why || "connection lost", delay });
      this.timer = setTimeout(() => this._open(), delay);
    }

    _message(msg) {
      switch (msg.type) {
        case "welcome":
          this.welcomed = true;
          this.attempt = 0;
          this.role = msg.role;
          this.wantRole = msg.role; // a reconnect asks again for what we were granted
          this.clientId = msg.client_id;
          clearInterval(this.pingTimer);
          this.pingTimer = setInterval(() => this.send({ type: "ping", t: performance.now() }), 2000);
          this.send({ type: "ping", t: performance.now() });
          this._emit("onConn", "open", msg.role);
          this._emit("onWelcome", msg);
          if (msg.state) this._emit("onState", msg.state);
          break;
        case "state":
          this._emit("onState", msg);
          break;
        case "pong":
          if (finite(msg.t)) {
            this.pingRtt = performance.now() - msg.t;
            this._emit("onPong", this.pingRtt);
          }
          break;
        case "error":
          if (!this.welcomed && msg.code === "bad_token") {
            // The server closes after a refused hello: come back as an observer at once.
            this.wantRole = "observer";
            this.fastRetry = true;
          }
          this._emit("onError", msg);
          break;
        default:
          break;
      }
    }
  }
  T.Link = Link;

  // ----- event log and error box -------------------------------------------------------------
  class EventLog {
    constructor(list, box) {
      this.list = list;
      this.box = box;
      this.boxTimer = null;
    }

    add(level, text) {
      const now = new Date();
      const stamp = now.toTimeString().slice(0, 8);
      const li = T.el("li", { class: level }, T.el("time", { text: stamp }), T.el("span", { text }));
      if (this.list) {
        this.list.prepend(li);
        while (this.list.children.length > 80) this.list.lastChild.remove();
      }
      if (level === "error" && this.box) {
        this.box.replaceChildren(T.el("b", { text: "Error: " }), document.createTextNode(text));
        this.box.classList.add("show");
        clearTimeout(this.boxTimer);
        this.boxTimer = setTimeout(() => this.box.classList.remove("show"), 12000);
      }
    }

    clearBox() {
      if (this.box) this.box.classList.remove("show");
    }
  }
  T.EventLog = EventLog;

  // ----- telemetry views ---------------------------------------------------------------------
  /**
   * Renders states into a page that follows the shared markup: #status (banner), [data-m=...]
   * metric cells, [data-kv=...] key/value cells, #joints tbody, #pose tbody.
   */
  class Telemetry {
    constructor(root) {
      this.root = root || document;
      this.robot = null;
      this.jointCells = [];
      this.lastState = null;
      this.lastStateAt = 0;
      this.rateTimes = [];
    }

    q(sel) {
      return T.$(sel, this.root);
    }

    setRobot(robot) {
      this.robot = robot;
      const table = this.q("#joints");
      if (!table || !robot || !Array.isArray(robot.joints)) return;
      const head = T.el("tr");
      const values = T.el("tr", { class: "vals" });
      const bars = T.el("tr", { class: "bars" });
      const lims = T.el("tr", { class: "lims" });
      this.jointCells = robot.joints.map((j, i) => {
        const prism = j.kind === "prismatic";
        const limits = prism
          ? `${T.fmt(j.lower, 1)}…${T.fmt(j.upper, 1)} m`
          : `${T.fmt(T.deg(j.lower), 0)}…${T.fmt(T.deg(j.upper), 0)}°`;
        const symbol = prism ? `d${i + 1}` : `θ${i + 1}`;
        head.append(T.el("th", { title: `${j.name || ""} (${j.kind})` },
          T.el("span", { class: "sym", text: symbol }), ` ${j.name || ""}`));
        const value = T.el("td", { class: "v", "data-joint": String(i), title: `${symbol} in ${prism ? "m" : "degrees"}` });
        values.append(value);
        const marker = T.el("i");
        const bar = T.el("div", { class: "jbar", title: `limits ${limits}` }, marker);
        bars.append(T.el("td", {}, bar));
        lims.append(T.el("td", { text: limits }));
        return { value, marker, bar, prism, lower: j.lower, upper: j.upper };
      });
      table.replaceChildren(T.el("thead", {}, head), T.el("tbody", {}, values, bars, lims));
    }

    setStatus(status, message, extra) {
      const box = this.q("#status");
      if (!box) return;
      const info = T.STATUS[status] || [status, ""];
      box.dataset.status = status;
      T.$(".label", box).textContent = info[0];
      const msg = T.$(".msg", box);
      const text = message || info[1];
      msg.replaceChildren(T.el("span", { class: "text", text, title: text }),
        T.el("small", { text: extra || `status: ${status}` }));
    }

    metric(name, value, digits) {
      const node = this.q(`[data-m="${name}"]`);
      if (!node) return;
      const n = T.$(".n span", node) || T.$(".n", node);
      n.textContent = typeof value === "string" ? value : T.fmt(value, digits);
      node.dataset.value = finite(value) ? String(value) : "";
    }

    kv(name, text) {
      const node = this.q(`[data-kv="${name}"]`);
      if (node) node.textContent = text;
    }

    render(s) {
      this.lastState = s;
      this.lastStateAt = performance.now();
      this.rateTimes.push(this.lastStateAt);
      while (this.rateTimes.length && this.lastStateAt - this.rateTimes[0] > 1000) this.rateTimes.shift();
      this.setStatus(s.status, s.message, `status: ${s.status} · seq ${s.seq}`);
      this.metric("solve", s.solve_time_ms, 2);
      this.metric("rate", s.sample_rate, 0);
      if (finite(s.server_ms)) this.metric("server", s.server_ms, 2);
      this.kv("operator", s.operator || "nobody");
      this.kv("mode", s.mode || "–");
      this.kv("speed", s.speed || "–");
      this.kv("seq", String(s.seq));
      this.kv("estop", s.estop ? "LATCHED" : "clear");
      this.kv("deadman", s.deadman ? "held" : "released");
      const joints = Array.isArray(s.joints) ? s.joints : [];
      joints.forEach((q, i) => {
        const cell = this.jointCells[i];
        if (!cell) return;
        T.setNum(cell.value, q, cell.prism ? 3 : 1, cell.prism ? 1 : 180 / Math.PI);
        cell.value.textContent += cell.prism ? " m" : "°";
        const span = cell.upper - cell.lower;
        const f = span > 0 ? Math.min(1, Math.max(0, (q - cell.lower) / span)) : 0.5;
        cell.marker.style.left = `${(100 * f).toFixed(2)}%`;
        cell.bar.classList.toggle("near", f < 0.03 || f > 0.97);
      });
      this.renderPose(s);
    }

    renderPose(s) {
      const set = (key, value, digits, scale) => T.setNum(this.q(`[data-p="${key}"]`), value, digits, scale);
      for (const [which, pose] of [["target", s.target], ["pose", s.pose]]) {
        if (!pose) continue;
        ["x", "y", "z"].forEach((a, i) => set(`${which}.position.${a}`, pose.position[i], 3));
        ["roll", "pitch", "yaw"].forEach((a, i) => set(`${which}.rpy.${a}`, pose.rpy[i], 1, 180 / Math.PI));
        const qn = this.q(`[data-p="${which}.quaternion"]`);
        if (qn && Array.isArray(pose.quaternion)) {
          qn.textContent = `[${pose.quaternion.map((v) => T.fmt(v, 3)).join(", ")}]`;
          qn.dataset.value = JSON.stringify(pose.quaternion);
        }
      }
      set("position_error", s.position_error, 2, 1000);
      set("orientation_error", s.orientation_error, 2, 1000);
      const reached = this.q('[data-p="reached"]');
      if (reached) {
        reached.textContent = s.reached ? "reached" : "not reached";
        reached.className = `badge ${s.reached ? "ok" : "bad"}`;
      }
    }

    /** States per second arriving at this page. */
    stateRate() {
      return this.rateTimes.length;
    }
  }
  T.Telemetry = Telemetry;

  /** The connection pill in the top bar. */
  T.showConn = function (pill, phase, detail) {
    if (!pill) return;
    pill.classList.remove("ok", "warn", "bad");
    if (phase === "open") {
      pill.classList.add("ok");
      pill.textContent = "connected";
    } else if (phase === "connecting") {
      pill.classList.add("warn");
      pill.textContent = "connecting…";
    } else if (phase === "retry") {
      pill.classList.add("bad");
      pill.textContent = `reconnecting in ${(detail.delay / 1000).toFixed(1)} s`;
    } else {
      pill.textContent = "disconnected";
    }
  };

  T.showRole = function (pill, role, clientId) {
    if (!pill) return;
    pill.classList.remove("role-operator", "role-observer");
    if (role) pill.classList.add(`role-${role}`);
    pill.textContent = role ? `${role}${clientId ? ` · ${clientId}` : ""}` : "no role";
    pill.title = clientId ? `this page is ${clientId}` : "";
  };
  /** The end-effector table (target vs actual) shared by the console and the observer page. */
  const POSE_COLS = [["x", "position.x", "m"], ["y", "position.y", "m"], ["z", "position.z", "m"],
    ["roll", "rpy.roll", "°"], ["pitch", "rpy.pitch", "°"], ["yaw", "rpy.yaw", "°"]];
  T.buildPosePanel = function (root) {
    const head = POSE_COLS.map(([name]) => `<th>${name}</th>`).join("");
    const units = POSE_COLS.map(([, , unit]) => `<th>${unit}</th>`).join("");
    const row = (label, key) => `<tr><td>${label}</td>${POSE_COLS.map(([, path]) =>
      `<td class="v" data-p="${key}.${path}">–</td>`).join("")}</tr>`;
    root.innerHTML = `<table id="pose" class="pt"><thead><tr><th></th>${head}</tr>` +
      `<tr class="units"><th></th>${units}</tr></thead>` +
      `<tbody>${row("target", "target")}${row("actual", "pose")}</tbody></table>` +
      `<div class="posefoot"><span>error <b class="num" data-p="position_error">–</b> mm · ` +
      `<b class="num" data-p="orientation_error">–</b> mrad</span>` +
      `<span title="target quaternion (w, x, y, z)">q<sub>target</sub> ` +
      `<span class="num" data-p="target.quaternion">–</span></span>` +
      `<span title="actual quaternion (w, x, y, z), FK of the joints">q<sub>actual</sub> ` +
      `<span class="num" data-p="pose.quaternion">–</span></span></div>`;
  };
  for (const node of T.$$("[data-pose-panel]")) T.buildPosePanel(node);

  /** Link callbacks both pages share: errors go to the log, pongs to the ping metric. */
  T.commonHandlers = function (log, telemetry, dbg) {
    return {
      onError(msg) {
        dbg.errors.push(msg);
        log.add("error", `${msg.code}: ${msg.message}`);
      },
      onPong(ms) {
        telemetry.metric("ping", ms, 1);
      },
    };
  };
})();
