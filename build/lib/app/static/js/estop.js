/* The e-stop button and key, the same on every page: anyone connected may stop the arm. */

/** Wire a button (and Esc) to send the e-stop; returns the function that sends it. */
export function wireEstop(button, link, log) {
  const estop = (why) => {
    if (link.command("estop")) log.add("warn", `e-stop sent (${why})`);
    else log.add("error", "e-stop: not connected to the station — use the hardware e-stop");
  };
  button.addEventListener("click", () => estop("e-stop button"));
  window.addEventListener("keydown", (ev) => {
    if (ev.code !== "Escape") return;
    if (!ev.repeat) estop("Esc key"); // whatever has focus
    ev.preventDefault();
  }, true);
  return estop;
}
