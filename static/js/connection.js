/* What both pages say about the link: the connection pill, a log line, and the banner while
 * there is no link (the arm's status is then unknown here). */
import { who } from "./people.js";

export function showConnection(phase, detail, { link, log, banner, pill }) {
  if (phase === "retry") {
    log.add("warn", `link lost (${detail.why}); retrying in ${(detail.delay / 1000).toFixed(1)} s`);
    banner.showOffline("connection lost: reconnecting…");
  } else if (phase === "closed") {
    log.add("info", `disconnected: ${detail}`);
    banner.showOffline(`not connected to the station (${detail})`);
  }
  pill.className = `pill ${phase === "open" ? "ok" : phase === "connecting" ? "warn" : "bad"}`;
  pill.textContent = phase === "open" ? `connected · ${link.role} · ${who(link.clientId, link.name)}`
    : phase === "connecting" ? "connecting…"
      : phase === "retry" ? `reconnecting in ${(detail.delay / 1000).toFixed(1)} s` : "disconnected";
}
