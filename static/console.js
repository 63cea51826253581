/* Operator console: reads the gamepad(s) (or the keyboard) every animation frame and streams the
 * samples to the teleop websocket; shows what the server says the arm is doing. Every safety
 * decision (deadman, re-arm, watchdog, e-stop, limits) is the server's: this page only reports
 * the inputs faithfully and keeps sending while an input is active, so the watchdog stays fed. */
(function () {
  "use strict";

  const T = window.Teleop;
  const $ = T.$;
  const TOKEN_KEY = "dpso-teleop.operator-token";
  const BUTTON_NAMES = ["A", "B", "X", "Y", "LB", "RB", "LT", "RT", "Back", "Start", "LS", "RS",
    "D-pad ↑", "D-pad ↓", "D-pad ←", "D-pad →", "Guide"];
  const DEFAULT_MAPPING = {
    deadman: 4, estop: 1, home: 0, reset: 9, mode: 8, slower: 2, faster: 3,
    pitch_up: 12, pitch_down: 13, roll_left: 14, roll_right: 15,
    axis_x: 0, axis_y: 1, axis_yaw: 2, axis_z: 3, deadzone: 0.12,
  };
  const MIN_SEND_INTERVAL = 7; // ms: at most ~140 samples/s even on a fast display
  const BACKUP_SEND_AFTER = 40; // ms: the timer sends when animation frames stall
  const MAX_BUFFERED = 64 * 1024; // bytes queued in the socket: skip a frame rather than pile up

  // ----- page state ----------------------------------------------------------------------------
  const ui = {
    token: $("#token"),
    conn: $("#conn"),
    role: $("#role"),
    source: $("#source"),
    pads: $("#pads"),
    svg: $("#padsvg"),
    mapping: $("#mapping tbody"),
    deadman: $("#deadman"),
    deadmanLocal: $("#deadman-local"),
    deadmanServer: $("#deadman-server"),
    inputActive: $("#input-active"),
    roleHint: $("#role-hint"),
    controlHint: $("#control-hint"),
    stateAge: $("#state-age"),
  };
  const log = new T.EventLog($("#log"), $("#errorbox"));
  const telemetry = new T.Telemetry(document);
  let mapping = Object.assign({}, DEFAULT_MAPPING);
  let seq = 0;
  let lastSentAt = -Infinity;
  let lastUiAt = -Infinity;
  let lastInputs = [];
  let rtt = null;
  const sentTimes = new Set();
  const sentOrder = [];
  const sendStamps = [];
  const keys = new Set();
  let prevRole = null;

  const dbg = (window.__teleop = {
    sent: 0, lastSample: null, state: null, welcome: null, errors: [],
    get role() { return link.role; },
    get clientId() { return link.clientId; },
    get inputs() { return lastInputs; },
  });

  // ----- the link ------------------------------------------------------------------------------
  const link = new T.Link({
    onConn(phase, detail) {
      T.showConn(ui.conn, phase, detail);
      T.showRole(ui.role, phase === "open" ? link.role : null, link.clientId);
      if (phase === "retry") log.add("warn", `link lost (${detail.why}); retrying in ${(detail.delay / 1000).toFixed(1)} s`);
      if (phase === "closed") {
        log.add("info", `disconnected: ${detail}`);
        telemetry.setStatus("offline", "not connected to the station", "status: offline");
      }
      if (phase === "retry") telemetry.setStatus("offline", "connection lost: reconnecting…", "status: offline");
      refreshControls();
    },
    onWelcome(msg) {
      dbg.welcome = msg;
      if (msg.mapping) mapping = Object.assign({}, DEFAULT_MAPPING, msg.mapping);
      buildMappingTable();
      telemetry.setRobot(msg.robot);
      T.showRole(ui.role, msg.role, msg.client_id);
      if (msg.role === "operator") {
        log.add("info", `connected as operator (${msg.client_id}); release, then hold the deadman to move`);
      } else {
        log.add("info", `connected as observer (${msg.client_id})`);
      }
      if (prevRole === "operator" && msg.role !== "operator") log.add("warn", "you are no longer the operator");
      prevRole = msg.role;
      refreshControls();
    },
    onState(s) {
      dbg.state = s;
      telemetry.render(s);
      if (T.finite(s.client_time) && sentTimes.has(s.client_time)) {
        const r = performance.now() - s.client_time;
        rtt = rtt === null ? r : 0.8 * rtt + 0.2 * r;
        telemetry.metric("latency", rtt, 1);
        sentTimes.delete(s.client_time);
      }
      const mine = link.role === "operator";
      ui.deadmanServer.textContent = `server: ${s.deadman ? "held" : "released"}${mine ? "" : ` (${s.operator || "no operator"})`}`;
      refreshControls();
    },
    ...T.commonHandlers(log, telemetry, dbg),
  });
  dbg.link = link;
  dbg.telemetry = telemetry;

  // ----- token ---------------------------------------------------------------------------------
  function initToken() {
    // The token travels in the fragment (/#token=...), which browsers never send to a server.
    const fragment = new URLSearchParams(location.hash.replace(/^#/, ""));
    let token = fragment.get("token");
    if (token) {
      try { localStorage.setItem(TOKEN_KEY, token); } catch (_) { /* private mode */ }
      fragment.delete("token"); // keep the secret out of the address bar and the history
      const rest = fragment.toString();
      history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
    } else {
      try { token = localStorage.getItem(TOKEN_KEY) || ""; } catch (_) { token = ""; }
    }
    ui.token.value = token || "";
    ui.token.addEventListener("change", () => {
      try { localStorage.setItem(TOKEN_KEY, ui.token.value); } catch (_) { /* ignore */ }
    });
  }

  // ----- inputs --------------------------------------------------------------------------------
  function connectedPads() {
    let list = [];
    try {
      list = Array.from((navigator.getGamepads && navigator.getGamepads()) || []);
    } catch (_) {
      list = [];
    }
    return list.filter((g) => g && g.connected !== false).sort((a, b) => a.index - b.index).slice(0, 2);
  }

  function padSample(g, slot) {
    const axes = Array.from(g.axes || []).slice(0, 16)
      .map((a) => (Number.isFinite(a) ? Math.max(-1, Math.min(1, a)) : 0));
    const buttons = Array.from(g.buttons || []).slice(0, 32).map((b) => {
      if (typeof b === "number") return { pressed: b > 0.5, value: b };
      const value = Number.isFinite(b && b.value) ? b.value : 0;
      return { pressed: !!(b && b.pressed), value };
    });
    return { pad: slot, axes, buttons, kind: "gamepad", id: g.id || "gamepad", index: g.index,
      mapping: g.mapping };
  }

  function keyboardSample() {
    const fine = keys.has("ShiftLeft") || keys.has("ShiftRight") ? 0.5 : 1;
    const axis = (neg, pos) => ((keys.has(pos) ? 1 : 0) - (keys.has(neg) ? 1 : 0)) * fine;
    const axes = [0, 0, 0, 0];
    axes[mapping.axis_x] = axis("KeyA", "KeyD");
    axes[mapping.axis_y] = axis("KeyW", "KeyS"); // stick up is negative: W moves +y
    axes[mapping.axis_yaw] = axis("KeyQ", "KeyE");
    axes[mapping.axis_z] = axis("KeyR", "KeyF"); // R pushes the right stick up: +z
    const held = {};
    held[mapping.deadman] = keys.has("Space");
    held[mapping.estop] = keys.has("Escape");
    held[mapping.home] = keys.has("KeyH");
    held[mapping.reset] = keys.has("Enter") || keys.has("NumpadEnter");
    held[mapping.mode] = keys.has("KeyM");
    held[mapping.slower] = keys.has("BracketLeft");
    held[mapping.faster] = keys.has("BracketRight");
    held[mapping.pitch_up] = keys.has("ArrowUp");
    held[mapping.pitch_down] = keys.has("ArrowDown");
    held[mapping.roll_left] = keys.has("ArrowLeft");
    held[mapping.roll_right] = keys.has("ArrowRight");
    const n = Math.min(32, Math.max(17, ...Object.keys(held).map((k) => Number(k) + 1)));
    const buttons = [];
    for (let i = 0; i < n; i++) buttons.push({ pressed: !!held[i], value: held[i] ? 1 : 0 });
    return { pad: 0, axes: axes.slice(0, Math.max(4, axes.length)), buttons, kind: "keyboard",
      id: "keyboard (synthetic standard pad)" };
  }

  function gatherInputs() {
    const source = ui.source.value;
    const pads = source === "keyboard" ? [] : connectedPads();
    if (pads.length) return pads.map((g, slot) => padSample(g, slot));
    if (source === "gamepad") return [];
    return [keyboardSample()];
  }

  // ----- the loop ------------------------------------------------------------------------------
  function tick(fromTimer) {
    const now = performance.now();
    if (fromTimer && (now - lastSentAt < BACKUP_SEND_AFTER || document.visibilityState !== "visible")) return;
    const inputs = gatherInputs();
    lastInputs = inputs;
    if (link.isOpen() && link.role === "operator" && inputs.length
        && now - lastSentAt >= MIN_SEND_INTERVAL && link.buffered() < MAX_BUFFERED) {
      // Pad 1 first: the server keeps it, then applies pad 0 with the fresh orientation pad.
      for (const inp of inputs.slice().reverse()) {
        seq += 1;
        const msg = { type: "gamepad", seq, axes: inp.axes, buttons: inp.buttons, t: now, pad: inp.pad };
        if (link.send(msg)) {
          rememberSent(now);
          if (inp.pad === 0) dbg.lastSample = msg;
        }
      }
      dbg.sent += 1;
      lastSentAt = now;
      sendStamps.push(now);
    }
    if (now - lastUiAt > 66) {
      lastUiAt = now;
      renderInputs(inputs, now);
    }
  }

  function rememberSent(t) {
    if (sentTimes.has(t)) return;
    sentTimes.add(t);
    sentOrder.push(t);
    while (sentOrder.length > 600) sentTimes.delete(sentOrder.shift());
  }

  function frame() {
    tick(false);
    requestAnimationFrame(frame);
  }

  // ----- input views ---------------------------------------------------------------------------
  const pressed = (inp, i) => !!(inp && inp.buttons[i] && inp.buttons[i].pressed);
  const axisOf = (inp, i) => (inp && Number.isFinite(inp.axes[i]) ? inp.axes[i] : 0);

  function renderInputs(inputs, now) {
    while (sendStamps.length && now - sendStamps[0] > 1000) sendStamps.shift();
    telemetry.metric("sent", sendStamps.length, 0);
    // Pads list.
    const rows = [];
    if (!inputs.length) {
      const why = ui.source.value === "gamepad" ? "no gamepad: plug one in and press a button"
        : "no input";
      rows.push(T.el("div", { class: "pad-row none" }, T.el("span", { class: "slot", text: "—" }),
        T.el("span", { class: "id", text: why })));
    }
    for (const inp of inputs) {
      const role = inp.pad === 0 ? "position" : "orientation";
      const note = inp.kind === "gamepad" && inp.mapping !== "standard" ? " ⚠ non-standard mapping" : "";
      const focus = inp.kind === "keyboard" && !document.hasFocus() ? " (click the console to use keys)" : "";
      rows.push(T.el("div", { class: "pad-row" },
        T.el("span", { class: "slot", text: `pad ${inp.pad} · ${role}` }),
        T.el("span", { class: "id", text: `${inp.id}${note}${focus}`, title: inp.id })));
    }
    ui.pads.replaceChildren(...rows);
    const op = link.role === "operator" && link.isOpen();
    const src = inputs.length ? inputs[0].kind : "none";
    ui.inputActive.textContent = inputs.length ? `${src}${op ? " · streaming" : " · not operator"}` : "inactive";

    const p0 = inputs.find((i) => i.pad === 0);
    // Deadman as this page reads it (what it sends); the server's view is underneath.
    const held = pressed(p0, mapping.deadman);
    ui.deadman.classList.toggle("held", held);
    ui.deadmanLocal.textContent = held ? "HELD" : "RELEASED";
    // Diagram.
    for (const node of T.$$("[data-b]", ui.svg)) node.classList.toggle("on", pressed(p0, Number(node.dataset.b)));
    const knob = (id, ax, ay, r) => {
      const n = $(id, ui.svg);
      const cx = Number(n.getAttribute("data-cx") || n.getAttribute("cx"));
      const cy = Number(n.getAttribute("data-cy") || n.getAttribute("cy"));
      n.setAttribute("data-cx", cx);
      n.setAttribute("data-cy", cy);
      n.setAttribute("transform", `translate(${(axisOf(p0, ax) * r).toFixed(1)} ${(axisOf(p0, ay) * r).toFixed(1)})`);
    };
    knob("#stick-l", mapping.axis_x, mapping.axis_y, 8);
    knob("#stick-r", mapping.axis_yaw, mapping.axis_z, 7);
    // Live mapping column.
    for (const row of T.$$("tr[data-live]", ui.mapping)) {
      const cell = $("td.live", row);
      const [kind, a, b] = row.dataset.live.split(":");
      if (kind === "b") {
        const on = pressed(p0, Number(a));
        cell.textContent = on ? "●" : "○";
        cell.classList.toggle("on", on);
      } else if (kind === "bb") {
        const v = (pressed(p0, Number(b)) ? 1 : 0) - (pressed(p0, Number(a)) ? 1 : 0);
        cell.textContent = v > 0 ? "● +" : v < 0 ? "● −" : "○";
        cell.title = v > 0 ? "positive" : v < 0 ? "negative" : "";
        cell.classList.toggle("on", v !== 0);
      } else {
        const v = axisOf(p0, Number(a));
        const bar = $(".axisbar i", cell);
        const w = Math.min(50, Math.abs(v) * 50);
        bar.style.left = `${v < 0 ? 50 - w : 50}%`;
        bar.style.width = `${w}%`;
        cell.title = v.toFixed(2);
      }
    }
    if (telemetry.lastStateAt) {
      ui.stateAge.textContent = `last state ${((now - telemetry.lastStateAt) / 1000).toFixed(1)} s ago · ${telemetry.stateRate()}/s`;
    }
    if (op && !inputs.length) {
      ui.controlHint.textContent = "no input device";
    } else {
      ui.controlHint.textContent = "";
    }
  }

  function buildMappingTable() {
    const m = mapping;
    const name = (i) => `${BUTTON_NAMES[i] || "button"} (${i})`;
    const rows = [
      ["Deadman — hold to move", name(m.deadman), `b:${m.deadman}`],
      ["E-stop (latched)", name(m.estop), `b:${m.estop}`],
      ["Reset e-stop", name(m.reset), `b:${m.reset}`],
      ["Home", name(m.home), `b:${m.home}`],
      ["Rate / absolute", name(m.mode), `b:${m.mode}`],
      ["Slower · faster", `${name(m.slower)} · ${name(m.faster)}`, `bb:${m.slower}:${m.faster}`],
      ["x", `left stick ↔ (axis ${m.axis_x})`, `a:${m.axis_x}`],
      ["y", `left stick ↕ (axis ${m.axis_y})`, `a:${m.axis_y}`],
      ["z", `right stick ↕ (axis ${m.axis_z})`, `a:${m.axis_z}`],
      ["yaw", `right stick ↔ (axis ${m.axis_yaw})`, `a:${m.axis_yaw}`],
      ["pitch", `D-pad ↑ ↓ (${m.pitch_up} / ${m.pitch_down})`, `bb:${m.pitch_down}:${m.pitch_up}`],
      ["roll", `D-pad ← → (${m.roll_left} / ${m.roll_right})`, `bb:${m.roll_left}:${m.roll_right}`],
    ];
    ui.mapping.replaceChildren(...rows.map(([what, input, live]) => {
      const cell = T.el("td", { class: "live" });
      if (live.startsWith("a:")) cell.append(T.el("div", { class: "axisbar" }, T.el("i")));
      return T.el("tr", { "data-live": live }, T.el("td", { text: what }), T.el("td", { text: input }), cell);
    }));
  }

  // ----- keyboard ------------------------------------------------------------------------------
  const DRIVE_KEYS = new Set(["Space", "KeyW", "KeyA", "KeyS", "KeyD", "KeyR", "KeyF", "KeyQ", "KeyE",
    "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "ShiftLeft", "ShiftRight", "Escape", "Enter",
    "NumpadEnter", "KeyH", "KeyM", "BracketLeft", "BracketRight"]);

  function typing(ev) {
    const t = ev.target;
    return t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA" || t.isContentEditable);
  }

  window.addEventListener("keydown", (ev) => {
    if (ev.code === "Escape") {
      // E-stop from the keyboard always works, whatever has focus and whatever the input source.
      if (!ev.repeat) estop("Esc key");
      keys.add("Escape");
      ev.preventDefault();
      return;
    }
    if (typing(ev) || ev.ctrlKey || ev.metaKey || ev.altKey || !DRIVE_KEYS.has(ev.code)) return;
    keys.add(ev.code);
    ev.preventDefault(); // no page scroll on arrows/space, no button click on space
  }, true);
  window.addEventListener("keyup", (ev) => {
    if (keys.delete(ev.code) || DRIVE_KEYS.has(ev.code)) {
      if (!typing(ev)) ev.preventDefault();
    }
  }, true);
  // Keys held when the focus leaves (3D view clicked, window switched) would never see their
  // keyup: drop them all, which releases the deadman.
  window.addEventListener("blur", () => keys.clear());
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState !== "visible") keys.clear();
  });

  // ----- gamepad events ------------------------------------------------------------------------
  window.addEventListener("gamepadconnected", (ev) => {
    const g = ev.gamepad;
    log.add("info", `gamepad connected: ${g ? g.id : "?"} (index ${g ? g.index : "?"}${g && g.mapping !== "standard" ? ", non-standard mapping" : ""})`);
  });
  window.addEventListener("gamepaddisconnected", (ev) => {
    log.add("warn", `gamepad disconnected: ${ev.gamepad ? ev.gamepad.id : "?"}`);
  });

  // ----- buttons -------------------------------------------------------------------------------
  function estop(why) {
    if (link.command("estop")) {
      log.add("warn", `e-stop sent (${why})`);
    } else {
      log.add("error", "e-stop: not connected — use the hardware e-stop");
    }
  }

  function refreshControls() {
    const open = link.isOpen();
    const op = open && link.role === "operator";
    const s = telemetry.lastState;
    for (const id of ["#btn-home", "#btn-reset"]) $(id).disabled = !op;
    for (const b of T.$$("#seg-mode button, #seg-speed button")) {
      b.disabled = !op;
      const current = b.parentElement.id === "seg-mode" ? s && s.mode : s && s.speed;
      b.classList.toggle("on", !!current && b.dataset.value === current);
    }
    $("#btn-take").disabled = !open || op;
    $("#btn-release").disabled = !op;
    $("#btn-estop").disabled = !open;
    $("#btn-disconnect").disabled = link.manual;
    if (!open) {
      ui.roleHint.textContent = "Not connected. Connect as operator (token) to drive, or as observer to watch.";
      ui.roleHint.className = "hint";
    } else if (op) {
      ui.roleHint.textContent = "You are the operator. Hold the deadman (LB / Space) to move; release it to stop.";
      ui.roleHint.className = "hint";
    } else {
      const who = s && s.operator ? `control is held by ${s.operator}` : "nobody holds control";
      ui.roleHint.textContent = `Observer (read only): ${who}. Take control with the operator token.`;
      ui.roleHint.className = "hint warn";
    }
  }

  function saveToken() {
    try { localStorage.setItem(TOKEN_KEY, ui.token.value); } catch (_) { /* ignore */ }
  }

  $("#btn-operator").addEventListener("click", () => {
    if (!ui.token.value) {
      log.add("error", "enter the operator token first");
      ui.token.focus();
      return;
    }
    saveToken();
    log.clearBox();
    link.connect("operator", ui.token.value);
  });
  $("#btn-observer").addEventListener("click", () => link.connect("observer"));
  $("#btn-disconnect").addEventListener("click", () => link.disconnect());
  $("#btn-estop").addEventListener("click", () => estop("console button"));
  $("#btn-home").addEventListener("click", () => link.command("home"));
  $("#btn-reset").addEventListener("click", () => link.command("reset"));
  $("#btn-take").addEventListener("click", () => {
    saveToken();
    link.token = ui.token.value;
    link.command("take", { token: ui.token.value });
  });
  $("#btn-release").addEventListener("click", () => link.command("release"));
  for (const b of T.$$("#seg-mode button")) b.addEventListener("click", () => link.command("mode", { value: b.dataset.value }));
  for (const b of T.$$("#seg-speed button")) b.addEventListener("click", () => link.command("speed", { value: b.dataset.value }));
  $("#btn-clear-log").addEventListener("click", () => $("#log").replaceChildren());
  // Buttons must not keep the focus: Space would "click" them instead of holding the deadman.
  for (const b of T.$$("button")) b.addEventListener("mouseup", () => b.blur());

  // ----- start ---------------------------------------------------------------------------------
  initToken();
  const params = new URLSearchParams(location.search);
  buildMappingTable();
  refreshControls();
  requestAnimationFrame(frame);
  setInterval(() => tick(true), 20);
  if (params.get("connect") === "operator" && ui.token.value) {
    link.connect("operator", ui.token.value);
  } else {
    link.connect("observer");
  }
})();
