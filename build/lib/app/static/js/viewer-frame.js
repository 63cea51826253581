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

export function loadViewer(frame) {
  frame.src = viewerUrl();
}
