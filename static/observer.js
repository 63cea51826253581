/* Observer page: read only. Connects as an observer, shows the state stream and the scene; it
 * never sends gamepad samples or commands (only hello and pings). */
(function () {
  "use strict";

  const T = window.Teleop;
  const $ = T.$;
  const log = new T.EventLog($("#log"), $("#errorbox"));
  const telemetry = new T.Telemetry(document);
  const dbg = (window.__teleop = { state: null, welcome: null, errors: [], states: 0 });
  let lastOperator;
  let lastStatus;

  const link = new T.Link({
    onConn(phase, detail) {
      T.showConn($("#conn"), phase, detail);
      T.showRole($("#role"), phase === "open" ? link.role : null, link.clientId);
      if (phase === "retry") {
        log.add("warn", `link lost (${detail.why}); retrying in ${(detail.delay / 1000).toFixed(1)} s`);
        telemetry.setStatus("offline", "connection lost: reconnecting…", "status: offline");
      }
    },
    onWelcome(msg) {
      dbg.welcome = msg;
      telemetry.setRobot(msg.robot);
      T.showRole($("#role"), msg.role, msg.client_id);
      log.add("info", `watching as ${msg.role} (${msg.client_id})`);
    },
    onState(s) {
      dbg.state = s;
      dbg.states += 1;
      telemetry.render(s);
      telemetry.metric("perr", 1000 * s.position_error, 2);
      if (s.operator !== lastOperator) {
        log.add("info", s.operator ? `operator: ${s.operator}` : "no operator");
        lastOperator = s.operator;
      }
      if (s.status !== lastStatus) {
        const level = s.status === "estop" || s.status === "stale" ? "warn" : "info";
        if (lastStatus !== undefined) log.add(level, `status ${s.status}${s.message ? `: ${s.message}` : ""}`);
        lastStatus = s.status;
      }
    },
    ...T.commonHandlers(log, telemetry, dbg),
  });
  dbg.link = link;

  setInterval(() => {
    const now = performance.now();
    telemetry.metric("states", telemetry.stateRate() && telemetry.rateTimes.filter((t) => now - t <= 1000).length, 0);
    if (telemetry.lastStateAt) {
      $("#state-age").textContent = `last state ${((now - telemetry.lastStateAt) / 1000).toFixed(1)} s ago`;
    }
  }, 250);

  link.connect("observer");
})();
