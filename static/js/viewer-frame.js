/* The embedded 3D view (viser). A frame from the same site as this page shares its renderer
 * process and main thread, and the viewer's frames (software WebGL, 100-250 ms tasks on a busy
 * 2-core machine) would starve the gamepad loop. A frame from another *site* gets a renderer
 * process of its own. So the view is loaded from another address of this same station:
 *   - `?viewer=<url>` names it (a deployment opens the console by host name and gives the
 *     station's IP address here, or the other way round);
 *   - on this machine, 127.0.0.1 and localhost are two sites for the same server;
 *   - otherwise it falls back to this site, where the page's "input loop slow" warning tells
 *     the operator when the view costs too much. */
const LOOPBACK_TWIN = { "127.0.0.1": "localhost", localhost: "127.0.0.1" };

export function viewerUrl() {
  const custom = new URLSearchParams(location.search).get("viewer");
  if (custom) return new URL(custom, location.href).href;
  const url = new URL("/viser/", location.href);
  if (LOOPBACK_TWIN[url.hostname]) url.hostname = LOOPBACK_TWIN[url.hostname];
  return url.href;
}

/** Load the view; `frameButton` (the page's "Frame the arm") loads it afresh: the viewer in
 * the frame is another site, so the page cannot reach its camera, and the station aims a new
 * viewer's camera at the arm, the tool and the target and follows them until the user orbits. */
export function loadViewer(frame, frameButton) {
  frame.src = viewerUrl();
  frameButton?.addEventListener("click", () => {
    frameButton.blur(); // a focused button would take the console's Space / Enter keys
    frame.src = viewerUrl();
  });
}
