"""End to end in a real browser: the operator console and the observer page on system Chromium.

A fake standard-mapping gamepad replaces `navigator.getGamepads` (no browser tool emulates one);
the test moves its axes and buttons through `window.__fakePad`. What is checked: the deadman
protocol seen from the page (released first, then held -> the arm moves, released -> it stops),
the joints on the server and on the page, FK of those joints (the independent oracle) against
the pose the page shows and the server reports, the 3D view actually rendered (pixels), the
observer page's state stream, and the keyboard fallback.
"""

from __future__ import annotations

import io
import os
import shutil
import time

import numpy as np
import pytest
from live_server import TOKEN
from oracle import oracle_fk

from app.server import protocol

CHROMIUM = "/usr/bin/chromium"
BROWSER_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--disable-gpu",
                "--disable-background-networking", "--disable-component-update", "--no-first-run",
                "--disable-sync", "--disable-quic"]
VIEWPORT = {"width": 1280, "height": 800}

if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is not installed", allow_module_level=True)

from playwright.sync_api import sync_playwright  # noqa: E402

# A standard-mapping pad whose state the test sets with window.__fakePad.set(...).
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
  window.__fakePad = {
    pad, second: null,
    set(axes, pressed) { setPad(pad, axes, pressed); },
    addSecond() { this.second = makePad(1, "Fake orientation pad (test)"); connected(this.second); },
    setSecond(axes, pressed) { setPad(this.second, axes, pressed); },
  };
  Object.defineProperty(Navigator.prototype, "getGamepads", {
    configurable: true,
    value: function () { return [pad, window.__fakePad.second, null, null]; },
  });
  window.addEventListener("load", () => connected(pad));
})();
"""


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    return tmp_path_factory.mktemp("screenshots")


@pytest.fixture
def context(browser, server):
    ctx = browser.new_context(viewport=VIEWPORT)
    try:
        yield ctx
    finally:
        ctx.close()
        wait_until(lambda: server.station.session.operator is None, 5, "the operator to be released")


def wait_until(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def page_state(page) -> dict | None:
    return page.evaluate("window.__teleop.state")


def wait_status(page, statuses, timeout=5.0):
    page.wait_for_function("(s) => window.__teleop.state && s.includes(window.__teleop.state.status)",
                           arg=list(statuses), timeout=1000 * timeout)
    return page_state(page)


def displayed_joints(page) -> np.ndarray:
    values = page.eval_on_selector_all("[data-joint]", "cells => cells.map(c => c.dataset.value)")
    assert len(values) == 6 and all(values), values
    return np.array([float(v) for v in values])


def displayed_pose(page, which="pose") -> tuple[np.ndarray, np.ndarray]:
    """(position, quaternion wxyz) as the page shows them (full precision in data-value)."""
    pos = [float(page.get_attribute(f'[data-p="{which}.position.{a}"]', "data-value")) for a in "xyz"]
    quat = page.eval_on_selector(f'[data-p="{which}.quaternion"]', "n => JSON.parse(n.dataset.value)")
    return np.array(pos), np.array(quat)


def quat_of(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def assert_pose_matches_fk(robot, q, position, quaternion, tol=1e-6):
    T = oracle_fk(robot, q)
    np.testing.assert_allclose(position, T[:3, 3], atol=tol)
    assert abs(float(np.dot(quat_of(T[:3, :3]), quaternion))) > 1 - 1e-9


def connect_operator(page, server):
    page.wait_for_function("window.__teleop.role === 'observer'", timeout=10000)  # auto-connect
    page.click("#btn-operator")
    page.wait_for_function("window.__teleop.role === 'operator'", timeout=10000)
    wait_until(lambda: server.station.session.operator is not None, 5, "the server to see an operator")
    if server_state(server.station)["estop"]:  # a station starts latched: the operator resets
        page.click("#btn-reset")
        page.wait_for_function("window.__teleop.state && !window.__teleop.state.estop")


def server_state(st) -> dict:
    """The session's state in its wire form, read from the test's thread."""
    return protocol.StateMessage.of(st.session.state(), None).model_dump()


def joints_settle(server, hold=0.8) -> np.ndarray:
    """The server's joints, asserted unchanged over `hold` seconds."""
    before = np.array(server.station.session.joints)
    time.sleep(hold)
    after = np.array(server.station.session.joints)
    np.testing.assert_array_equal(after, before)
    return after


def viewport_pixels(page, png: bytes) -> np.ndarray:
    """The 3D view's pixels, without viser's own panel (right) and the caption (bottom)."""
    from PIL import Image

    box = page.locator("#viewport").bounding_box()
    img = Image.open(io.BytesIO(png)).convert("RGB")
    x0, y0 = int(box["x"]) + 2, int(box["y"]) + 2
    crop = img.crop((x0, y0, int(box["x"] + box["width"]) - 360, int(box["y"] + box["height"]) - 40))
    return np.asarray(crop)


def wait_for_scene(page, seconds=2.5):
    scene = page.frame_locator("#viewport")
    scene.locator("canvas").first.wait_for(state="visible", timeout=30000)
    time.sleep(seconds)
    # viser warns about software WebGL (what headless Chromium has): dismiss the notice.
    close = scene.locator(".mantine-Notification-closeButton")
    while close.count():
        close.first.click(timeout=2000)
        time.sleep(0.3)
    time.sleep(0.5)


# ----- tests ---------------------------------------------------------------------------------------
def test_console_gamepad_drives_the_arm(server, context, shots):
    st = server.station
    home = np.array(st.robot.home)
    start = np.array(st.session.joints)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.add_init_script(FAKE_PAD)
    page.goto(f"{server.url}/#token={TOKEN}")
    assert page.input_value("#token") == TOKEN
    assert "token=" not in page.url  # the secret leaves the address bar
    wait_for_scene(page)  # the 3D client's start-up (software WebGL) starves animation frames
    home_px = viewport_pixels(page, page.screenshot(path=str(shots / "console-home.png")))
    check_scene_pixels(home_px)
    connect_operator(page, server)

    # The pad is idle: samples flow, the deadman is released, nothing moves.
    s = wait_status(page, ["deadman_released"])
    assert s["deadman"] is False
    assert "Fake standard pad" in page.inner_text("#pads")
    assert page.inner_text("#deadman-local") == "RELEASED"
    time.sleep(0.4)
    assert server_state(st)["status"] == "deadman_released"  # fed continuously: never "stale"
    np.testing.assert_array_equal(st.session.joints, start)
    assert page.evaluate("window.__teleop.sent") > 10

    # Deadman held, left stick left and right stick down: the arm moves (-x, -z).
    page.evaluate("window.__fakePad.set([-1, 0, 0, 1], [4])")
    s = wait_status(page, ["moving", "joint_speed_limit", "workspace_limit"])
    assert s["deadman"] is True
    page.wait_for_function("document.querySelector('#deadman-local').textContent === 'HELD'")
    page.wait_for_function("document.querySelector('#status').dataset.status !== 'deadman_released'")
    time.sleep(1.5)
    assert server_state(st)["status"] != "stale"
    latency = float(page.get_attribute('[data-m="latency"]', "data-value"))
    assert 0 < latency < 250
    assert float(page.get_attribute('[data-m="rate"]', "data-value")) > 10  # software WebGL competes

    # Deadman released: the arm stops where it is.
    page.evaluate("window.__fakePad.set([-1, 0, 0, 1], [])")
    wait_status(page, ["deadman_released"])
    time.sleep(0.3)
    q = joints_settle(server)
    assert np.linalg.norm(q - start) > 1e-3 and np.linalg.norm(q - home) > 1e-3
    assert server_state(st)["status"] == "deadman_released"
    state_now = server_state(st)
    moved = np.array(state_now["pose"]["position"]) - oracle_fk(st.robot, start)[:3, 3]
    assert moved[0] < -0.1 and moved[2] < -0.1, moved

    # The page shows exactly the server's joints, and the pose it shows is FK of them.
    page.wait_for_function("(seq) => window.__teleop.state.seq >= seq", arg=state_now["seq"])
    shown_q = displayed_joints(page)
    np.testing.assert_allclose(shown_q, q, atol=1e-12)
    position, quaternion = displayed_pose(page)
    assert_pose_matches_fk(st.robot, shown_q, position, quaternion)
    assert_pose_matches_fk(st.robot, q, state_now["pose"]["position"], state_now["pose"]["quaternion"])
    assert page.get_attribute("#status", "data-status") == "deadman_released"

    # The 3D view rendered the arm (software WebGL): a busy picture, not a flat background.
    time.sleep(1.5)  # let the viewer draw the last pose
    png = page.screenshot(path=str(shots / "console.png"))
    shutil.copy(shots / "console.png", "/tmp/console.png")
    px = viewport_pixels(page, png)
    check_scene_pixels(px)
    # ... and it follows the arm: the picture changed where the arm moved.
    changed = int((np.abs(px.astype(int) - home_px.astype(int)).max(axis=2) > 40).sum())
    assert changed > 300, f"the 3D view did not follow the arm ({changed} pixels changed)"
    assert not errors, errors


def check_scene_pixels(px: np.ndarray) -> None:
    """A rendered scene, not a blank canvas: a dark background, many colours, the arm's light-grey
    links and its orange joints."""
    flat = px.reshape(-1, 3).astype(int)
    colours = len(np.unique(flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]))
    spread = flat.max(axis=1) - flat.min(axis=1)
    grey = int(((flat.min(axis=1) > 110) & (spread < 40)).sum())  # steel / mast links, the floor grid
    orange = int(((flat[:, 0] > 150) & (flat[:, 0] - flat[:, 2] > 80) & (flat[:, 1] > 60)).sum())
    dark = float((flat.max(axis=1) < 80).mean())
    summary = f"{colours} colours, {grey} grey, {orange} orange, {dark:.0%} dark"
    assert colours > 150, f"the 3D view looks blank: {summary}"
    assert dark > 0.3, f"no dark background in the 3D view: {summary}"
    assert grey > 1000, f"no arm-grey pixels in the 3D view: {summary}"
    assert orange > 10, f"no orange joint pixels in the 3D view: {summary}"


def test_observer_page_shows_the_state_stream(server, context, browser, shots):
    st = server.station
    observer = context.new_page()
    observer.goto(f"{server.url}/observer")
    observer.wait_for_function("window.__teleop.welcome && window.__teleop.welcome.role === 'observer'",
                               timeout=10000)
    # An operator console in another browser context drives the arm.
    other = browser.new_context(viewport=VIEWPORT)
    try:
        console = other.new_page()
        console.add_init_script(FAKE_PAD)
        console.goto(f"{server.url}/#token={TOKEN}")
        connect_operator(console, server)
        operator_id = console.evaluate("window.__teleop.clientId")
        wait_status(console, ["deadman_released"])
        before = observer.evaluate("window.__teleop.states")
        console.evaluate("window.__fakePad.set([-1, 0, 0, 0], [4])")  # back towards the middle
        wait_status(observer, ["moving", "joint_speed_limit", "workspace_limit"])
        time.sleep(0.8)
        console.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
        wait_status(observer, ["deadman_released"])
        time.sleep(0.3)
        q = joints_settle(server, 0.5)
        assert observer.evaluate("window.__teleop.states") - before > 20
        assert observer.inner_text('#operator-box [data-kv="operator"]') == operator_id
        observer.wait_for_function("(seq) => window.__teleop.state.seq >= seq",
                                   arg=server_state(st)["seq"])
        np.testing.assert_allclose(displayed_joints(observer), q, atol=1e-12)
        position, quaternion = displayed_pose(observer)
        assert_pose_matches_fk(st.robot, q, position, quaternion)
        assert observer.get_attribute("#status", "data-status") == "deadman_released"
        assert float(observer.get_attribute('[data-m="solve"]', "data-value")) > 0
        assert float(observer.get_attribute('[data-m="rate"]', "data-value")) > 10
        # The console's operator leaves: the observer is told nobody holds control.
        other.close()
        observer.wait_for_function("window.__teleop.state.status === 'no_operator'", timeout=5000)
        assert observer.inner_text('#operator-box [data-kv="operator"]') == "nobody"
        # Read only: the observer page never sent a sample (the server would have refused it).
        assert not [e for e in observer.evaluate("window.__teleop.errors") if e["code"] == "read_only"]
        observer.screenshot(path=str(shots / "observer.png"))
    finally:
        other.close()


def test_second_pad_sets_the_orientation(server, context):
    st = server.station
    page = context.new_page()
    page.add_init_script(FAKE_PAD)
    page.goto(f"{server.url}/#token={TOKEN}")
    page.evaluate("window.__fakePad.addSecond()")
    connect_operator(page, server)
    wait_status(page, ["deadman_released"])
    page.wait_for_function("document.querySelector('#pads').innerText.includes('pad 1')")
    assert "Fake orientation pad" in page.inner_text("#pads")
    before = server_state(st)["target"]
    # Deadman on pad 0 (sticks centred), pad 1's left stick right: roll only, the point stays.
    page.evaluate("window.__fakePad.setSecond([1, 0, 0, 0], [])")
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [4])")
    wait_status(page, ["moving", "joint_speed_limit"])
    time.sleep(0.8)
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
    page.evaluate("window.__fakePad.setSecond([0, 0, 0, 0], [])")
    wait_status(page, ["deadman_released"])
    after = server_state(st)["target"]
    np.testing.assert_allclose(after["position"], before["position"], atol=1e-9)
    turned = 2 * np.arccos(min(1.0, abs(float(np.dot(after["quaternion"], before["quaternion"])))))
    assert turned > 0.1, turned


def test_keyboard_fallback_drives_the_arm(server, context, shots):
    st = server.station
    page = context.new_page()  # no fake pad: the console falls back to the keyboard
    page.goto(f"{server.url}/#token={TOKEN}")
    connect_operator(page, server)
    wait_status(page, ["deadman_released"])
    assert page.inner_text("#input-active").startswith("keyboard")
    start = np.array(st.session.joints)
    x0 = oracle_fk(st.robot, start)[0, 3]
    page.locator("#status").click()  # focus the console, not a button
    page.keyboard.down("Space")
    page.keyboard.down("d")
    wait_status(page, ["moving", "joint_speed_limit", "workspace_limit"])
    page.wait_for_function("document.querySelector('#deadman-local').textContent === 'HELD'")
    time.sleep(1.2)
    page.keyboard.up("d")
    page.keyboard.up("Space")
    wait_status(page, ["deadman_released"])
    time.sleep(0.3)
    q = joints_settle(server, 0.5)
    assert np.linalg.norm(q - start) > 1e-3
    assert oracle_fk(st.robot, q)[0, 3] > x0 + 0.05  # D pushes the stick right: +x
    page.screenshot(path=str(shots / "console-keyboard.png"))
    # A dropped link comes back by itself, as the operator again.
    page.evaluate("window.__teleop.link.ws.close()")
    page.wait_for_function("window.__teleop.role !== 'operator'")
    page.wait_for_function("window.__teleop.role === 'operator'", timeout=10000)
    assert "link lost" in page.inner_text("#log")
    wait_status(page, ["deadman_released"])
    # Esc latches the e-stop from the keyboard; the Reset button clears it.
    page.keyboard.press("Escape")
    wait_status(page, ["estop"])
    assert server_state(st)["estop"]
    page.click("#btn-reset")
    page.wait_for_function("!window.__teleop.state.estop")
    assert not server_state(st)["estop"]
