"""Helpers for the headless-Chromium tests: the browser, a fake gamepad, an observer that records
the state stream, the CSP the station's pages are served under, and element-box geometry."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import websockets

CHROMIUM = "/usr/bin/chromium"
BROWSER_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--disable-gpu",
                "--disable-background-networking", "--disable-component-update", "--no-first-run",
                "--disable-sync", "--disable-quic"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
# The pages expose window.__teleop (their state, welcome, link) only when asked before they load.
TEST_HOOKS = "window.__teleopHooks = true;"


@contextlib.contextmanager
def launched_chromium():
    """System Chromium under Playwright (it downloads no browser of its own)."""
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def without_3d_view(target) -> None:
    """Abort viser's requests on a page or context: the pages' own logic without the WebGL view
    (headless Chromium renders it in software, the most CPU the browser tests use)."""
    target.route("**/viser/**", lambda route: route.abort())


# A standard-mapping pad whose state the test sets with window.__fakePad.set(axes, pressed);
# drive(period_s, amp) moves the left stick round a circle, computed at each read (no timer).
FAKE_PAD = """
(() => {
  const makePad = (index, id) => ({
    id, index, connected: true, mapping: "standard", timestamp: performance.now(), axes: [0, 0, 0, 0],
    buttons: Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0})),
    vibrationActuator: null,
  });
  const setPad = (pad, axes, pressed) => {
    pad.axes = axes.slice();
    pad.buttons = Array.from({length: 17}, (_, i) => {
      const on = pressed.includes(i);
      return {pressed: on, touched: on, value: on ? 1 : 0};
    });
    pad.timestamp = performance.now();
  };
  const connected = (pad) => {
    const ev = new Event("gamepadconnected");
    Object.defineProperty(ev, "gamepad", {value: pad});
    window.dispatchEvent(ev);
  };
  const pad = makePad(0, "Fake standard pad (test)");
  let circle = null;
  window.__fakePad = {
    pad, second: null,
    set(axes, pressed) { circle = null; setPad(pad, axes, pressed); },
    drive(period, amp, pressed) { setPad(pad, [0, 0, 0, 0], pressed); circle = {period, amp}; },
    addSecond() { this.second = makePad(1, "Fake orientation pad (test)"); connected(this.second); },
    setSecond(axes, pressed) { setPad(this.second, axes, pressed); },
  };
  Object.defineProperty(Navigator.prototype, "getGamepads", {
    configurable: true,
    value: function () {
      if (circle) {
        const a = performance.now() / 1000 * 2 * Math.PI / circle.period;
        pad.axes = [circle.amp * Math.cos(a), circle.amp * Math.sin(a), 0, 0];
      }
      return [pad, window.__fakePad.second, null, null];
    },
  });
  window.addEventListener("load", () => connected(pad));
})();
"""

# Long main-thread tasks, to explain a slow loop in a failure message.
LONG_TASKS = """
window.__longTasks = [];
try {
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) window.__longTasks.push(Math.round(e.duration));
  }).observe({type: "longtask", buffered: true});
} catch (_) { /* not supported */ }
"""


class StateRecorder:
    """An observer websocket in a thread, recording (time, state) for every state it receives."""

    def __init__(self, ws_url: str) -> None:
        self.url = f"{ws_url}/ws/teleop"
        self.states: list[tuple[float, dict]] = []
        self.welcome: dict | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    async def _run(self) -> None:
        async with websockets.connect(self.url) as ws:
            await ws.send(json.dumps({"type": "hello", "role": "observer"}))
            while not self._stop.is_set():
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 0.2))
                except TimeoutError:
                    continue
                if msg.get("type") == "welcome":
                    self.welcome = msg
                elif msg.get("type") == "state":
                    self.states.append((time.monotonic(), msg))

    def __enter__(self) -> StateRecorder:
        self._thread.start()
        deadline = time.monotonic() + 10
        while self.welcome is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert self.welcome is not None, "the observer websocket got no welcome"
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def between(self, t0: float, t1: float) -> list[dict]:
        return [s for t, s in self.states if t0 <= t <= t1]


BOXES = """(sels) => {
  const out = {};
  for (const sel of sels) {
    out[sel] = Array.from(document.querySelectorAll(sel)).filter((n) => n.getClientRects().length)
      .map((n) => { const r = n.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; });
  }
  return {boxes: out, scrollWidth: document.documentElement.scrollWidth, width: innerWidth,
          height: innerHeight};
}"""


def overlap(a, b) -> float:
    """Area two boxes (left, top, right, bottom) share."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0.0, w) * max(0.0, h)


def load_average() -> float:
    return os.getloadavg()[0]


def projected(camera, points: np.ndarray) -> np.ndarray:
    """Normalised image coordinates (x right, y up, -1..1 across the view) of world points."""
    f = np.asarray(camera.look_at) - np.asarray(camera.position)
    f /= np.linalg.norm(f)
    r = np.cross(f, camera.up_direction)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = points - np.asarray(camera.position)
    z = rel @ f
    assert (z > 0).all(), "part of the arm is behind the camera"
    t = np.tan(camera.fov / 2)
    return np.stack([(rel @ r) / z / (t * camera.aspect), (rel @ u) / z / t], axis=1)
