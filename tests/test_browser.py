"""End to end in a real browser: the operator console, the dashboard, the 3D view and the API docs
on system Chromium (software WebGL), with the pages under the station's CSP.

A fake standard-mapping gamepad replaces `navigator.getGamepads` (no browser tool emulates one).
What is checked: the deadman protocol seen from the page; the joints and FK of them (the
independent oracle) on the page and the server; the 3D view rendered and framed on the arm;
one status on every channel (console, dashboard, viser panel) with a latched e-stop; the layouts at
four screen sizes by their element boxes; nothing fetched off this machine; the keyboard
fallback and a second pad. Screenshots go to test-artifacts/. The gamepad loop's rate with the
3D view on screen is a figure, not a test: tests/measure_input_loop.py measures it.
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from browser_support import (
    ARTIFACTS,
    BOXES,
    CHROMIUM,
    FAKE_PAD,
    TEST_HOOKS,
    launched_chromium,
    overlap,
    projected,
    without_3d_view,
)
from live_server import TOKEN
from oracle import oracle_fk

from app.teleop.arm import IN_POSITION
from app.wire.statuses import PLAIN, STATUSES, status_table

if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is not installed", allow_module_level=True)

from playwright.sync_api import Error as PlaywrightError

# A real server (a station of its own: the module drives its arm) and headless Chromium. Its
# watchdog allows 0.5 s between samples (0.25 s by default): a Chromium the other test worker
# starves for a few frames would otherwise show "stale" and ask for a fresh deadman press, which
# the console rightly never makes by itself. test_ws checks the default watchdog.
STALE_AFTER = 0.5
pytestmark = [pytest.mark.e2e, pytest.mark.browser,
              pytest.mark.drives_arm(DPSO_TELEOP__STALE_AFTER=str(STALE_AFTER))]

LAPTOP = {"width": 1280, "height": 720}
SIZES = {"desktop": (1920, 1080), "laptop": (1280, 720), "tablet": (768, 1024), "phone": (390, 844)}
MOVING = ["moving", "joint_speed_limit", "workspace_limit", "singularity",
          "orientation_limited"]  # the arm follows


@pytest.fixture(scope="module")
def browser():
    with launched_chromium() as b:
        yield b


@pytest.fixture
def station(request, server):
    """The station a test drives: the session's station process, or the one in this process for
    the tests that read the scene's objects (its status panel, viser's clients and cameras)."""
    return request.getfixturevalue("local_server") if "local_server" in request.fixturenames \
        else server


@pytest.fixture
def context(browser, station):
    ctx = browser.new_context(viewport=LAPTOP)
    ctx.add_init_script(TEST_HOOKS)
    try:
        yield ctx
    finally:
        ctx.close()
        wait_until(lambda: station.state()["operator"] is None, 5, "the operator to be released")


@pytest.fixture
def context_2d(context):
    """The context without the 3D view (its requests aborted), for the tests of the pages' own
    logic: headless Chromium renders viser's WebGL in software, the most CPU these tests use. The
    3D view is tested with the pages in the others (driving, the camera, nothing fetched off the
    machine); the layouts are the pages' boxes, the view's iframe among them."""
    without_3d_view(context)
    return context


def server_state(server) -> dict:
    """The session's state in its wire form, as an observer reads it."""
    return server.state()


def server_joints(server) -> np.ndarray:
    return np.array(server.state()["joints"])


def wait_until(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def page_state(page) -> dict | None:
    return page.evaluate("window.__teleop.state")


def wait_status(page, statuses, timeout=10.0):
    page.wait_for_function("(s) => window.__teleop.state && s.includes(window.__teleop.state.status)",
                           arg=list(statuses), timeout=1000 * timeout)
    return page_state(page)


def open_console(context, server, errors=None, pad=True):
    """The console opened with the token in the fragment: it takes control at once."""
    page = context.new_page()
    if errors is not None:
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
    if pad:
        page.add_init_script(FAKE_PAD)
    page.goto(f"{server.url}/#token={TOKEN}")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    wait_until(lambda: server.state()["operator"] is not None, 5, "the server to see an operator")
    unlatch(page)
    return page


def unlatch(page):
    """A server starts with the e-stop latched (no saved safety state): Reset, as an operator would."""
    s = wait_status(page, [*STATUSES, "offline"])
    if s["estop"]:
        page.click("#btn-reset")
        page.wait_for_function("() => !window.__teleop.state.estop")


def displayed_joints(page) -> np.ndarray:
    page.wait_for_function("() => document.querySelectorAll('[data-joint]').length === 6")
    values = page.eval_on_selector_all("[data-joint]", "cells => cells.map(c => c.dataset.value)")
    assert all(values), values
    return np.array([float(v) for v in values])


def displayed_pose(page, which="pose") -> tuple[np.ndarray, np.ndarray]:
    """(position, quaternion wxyz) as the page shows them (full precision in data-value)."""
    pos = [float(page.get_attribute(f'[data-p="{which}.position.{a}"]', "data-value")) for a in "xyz"]
    quat = page.eval_on_selector(f'[data-p="{which}.quaternion"]', "n => JSON.parse(n.dataset.value)")
    return np.array(pos), np.array(quat)


def shown_after(page, seq):
    """Wait until the page has drawn (not only received) state `seq` (it redraws at 8 Hz)."""
    page.wait_for_function("(seq) => window.__teleop.state.seq >= seq", arg=seq)
    time.sleep(0.3)


def quat_of(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def assert_pose_matches_fk(robot, q, position, quaternion, tol=1e-6):
    T = oracle_fk(robot, q)
    np.testing.assert_allclose(position, T[:3, 3], atol=tol)
    assert abs(float(np.dot(quat_of(T[:3, :3]), quaternion))) > 1 - 1e-9


def joints_settle(server, hold=0.8) -> np.ndarray:
    """The server's joints, asserted unchanged over `hold` seconds, to within the drive's
    in-position window: the simulated servo's last sub-micron of settling after a stop, then
    its snap onto the command (a run saw 3.8e-7 rad of it after "deadman_released")."""
    before = server_joints(server)
    time.sleep(hold)
    after = server_joints(server)
    np.testing.assert_allclose(after, before, rtol=0, atol=IN_POSITION)
    return after


def viewer_frame(page):
    frame = page.frame_locator("#viewport")
    frame.locator("canvas").first.wait_for(state="visible", timeout=30000)
    return frame


def wait_for_scene(page, seconds=2.0):
    scene = viewer_frame(page)
    time.sleep(seconds)
    # viser warns about software WebGL (what headless Chromium has): dismiss the notice.
    close = scene.locator(".mantine-Notification-closeButton")
    for _ in range(3):
        if not close.count():
            break
        try:
            close.first.click(timeout=2000)
        except PlaywrightError:
            break
        time.sleep(0.3)
    time.sleep(0.5)
    return scene


def viewport_pixels(page, png: bytes) -> np.ndarray:
    """The 3D view's pixels without the caption (bottom); viser's panel starts minimised."""
    from PIL import Image

    box = page.locator("#viewport").bounding_box()
    img = Image.open(io.BytesIO(png)).convert("RGB")
    crop = img.crop((int(box["x"]) + 2, int(box["y"]) + 60, int(box["x"] + box["width"]) - 2,
                     int(box["y"] + box["height"]) - 40))
    return np.asarray(crop)


def scene_problem(px: np.ndarray) -> str | None:
    """None for a rendered scene, not a blank canvas: a dark background, many colours, the arm's
    light-grey links and its orange joints; else what is missing."""
    flat = px.reshape(-1, 3).astype(int)
    colours = len(np.unique(flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]))
    spread = flat.max(axis=1) - flat.min(axis=1)
    grey = int(((flat.min(axis=1) > 110) & (spread < 40)).sum())  # steel / mast links
    orange = int(((flat[:, 0] > 150) & (flat[:, 0] - flat[:, 2] > 80) & (flat[:, 1] > 60)).sum())
    dark = float((flat.max(axis=1) < 80).mean())
    summary = f"{colours} colours, {grey} grey, {orange} orange, {dark:.0%} dark"
    for ok, problem in ((colours > 150, "the 3D view looks blank"),
                        (dark > 0.3, "no dark background in the 3D view"),
                        (grey > 400, "no arm-grey pixels in the 3D view"),
                        (orange > 10, "no orange joint pixels in the 3D view")):
        if not ok:
            return f"{problem}: {summary}"
    return None


def rendered_view(page, path: Path | None = None, within: float = 15.0) -> np.ndarray:
    """The 3D view's pixels once the scene shows (`scene_problem`), asserted within `within` s:
    software WebGL on a loaded machine draws the arm's meshes seconds after the grid."""
    deadline = time.monotonic() + within
    while True:
        px = viewport_pixels(page, page.screenshot(path=None if path is None else str(path)))
        problem = scene_problem(px)
        if problem is None:
            return px
        assert time.monotonic() < deadline, problem
        time.sleep(0.5)


# ----- driving ---------------------------------------------------------------------------------
def test_console_gamepad_drives_the_arm(server, robot, context):
    home = np.array(robot.home)
    errors: list[str] = []
    page = open_console(context, server, errors)
    assert "token" not in page.url  # the secret left the address bar (and the history)
    assert page.input_value("#token") == TOKEN
    assert page.inner_text("#btn-control") == "Release control"
    scene = wait_for_scene(page)
    assert not scene.get_by_text("Top view (Fig. 7)").is_visible()  # viser's panel starts minimised
    start = server_joints(server)
    home_px = rendered_view(page)
    # "no solve yet" until this page has seen a solved step (the shared station may have one)
    first = page_state(page)
    expected = ("reached" if first["reached"] else "not reached") if first["solve_time_ms"] > 0 \
        else "no solve yet"
    assert page.inner_text('[data-p="reached"]') in (expected, "no solve yet")

    # The pad is idle: samples flow, the deadman is released, nothing moves (once the shared
    # station's last controlled stop, if any, has ended).
    s = wait_status(page, ["deadman_released"], timeout=15)
    assert s["deadman"] is False
    assert "Fake standard pad" in page.inner_text("#pads")
    page.wait_for_function("() => document.querySelector('#deadman-local').textContent === 'your pad: LB up'")
    time.sleep(0.4)
    assert server_state(server)["status"] == "deadman_released"  # fed continuously: never "stale"
    np.testing.assert_array_equal(server_joints(server), start)
    assert page.evaluate("window.__teleop.sent") > 10

    # Deadman held, left stick left and right stick down: the arm moves (-x, -z).
    page.evaluate("window.__fakePad.set([-1, 0, 0, 1], [4])")
    s = wait_status(page, MOVING)
    assert s["deadman"] is True
    page.wait_for_function("() => document.querySelector('#deadman').dataset.tone === 'ok'")
    assert page.inner_text("#deadman-server") == "HELD"
    assert page.inner_text("#deadman-local") == "your pad: LB pressed"
    # The stick's speed ramps up (jerk-limited): drive until the tool has gone 0.15 m each way.
    home_point = oracle_fk(robot, start)[:3, 3]

    def gone() -> bool:
        time.sleep(0.2)
        d = np.array(server_state(server)["pose"]["position"]) - home_point
        return d[0] < -0.15 and d[2] < -0.15

    wait_until(gone, 20, "the tool to move 0.15 m along -x and -z")
    assert server_state(server)["status"] != "stale"
    latency = float(page.get_attribute('[data-m="latency"]', "data-value"))
    assert 0 < latency < 250
    assert page.get_attribute('[data-m="latency"]', "data-tone") in ("ok", "warn", "bad")
    assert page.inner_text('[data-p="reached"]') in ("reached", "not reached")

    # Deadman released: the arm stops where it is.
    page.evaluate("window.__fakePad.set([-1, 0, 0, 1], [])")
    wait_status(page, ["deadman_released"])
    time.sleep(0.3)
    q = joints_settle(server)
    assert np.linalg.norm(q - start) > 1e-3 and np.linalg.norm(q - home) > 1e-3
    state_now = server_state(server)
    moved = np.array(state_now["pose"]["position"]) - oracle_fk(robot, start)[:3, 3]
    assert moved[0] < -0.1 and moved[2] < -0.1, moved

    # The page shows exactly the server's joints, and the pose it shows is FK of them.
    shown_after(page, state_now["seq"])
    shown_q = displayed_joints(page)
    np.testing.assert_allclose(shown_q, q, atol=1e-12)
    position, quaternion = displayed_pose(page)
    assert_pose_matches_fk(robot, shown_q, position, quaternion)
    assert_pose_matches_fk(robot, q, state_now["pose"]["position"], state_now["pose"]["quaternion"])
    assert page.get_attribute("#status", "data-status") == "deadman_released"

    # The 3D view follows the arm: the picture changed where the arm moved.
    time.sleep(1.0)
    px = rendered_view(page, ARTIFACTS / "console-after-drive.png")
    changed = int((np.abs(px.astype(int) - home_px.astype(int)).max(axis=2) > 40).sum())
    assert changed > 300, f"the 3D view did not follow the arm ({changed} pixels changed)"

    # Home with the deadman up says what to do; the arm drives home once it is pressed afresh.
    page.click("#btn-home")
    page.wait_for_function("() => document.querySelector('#control-hint').textContent.includes('deadman')")
    assert "release and press the deadman" in page.inner_text("#control-hint")
    assert not errors, errors


def test_slow_input_loop_is_reported(server, context_2d):
    """A page whose main thread is blocked says so before the watchdog trips."""
    page = open_console(context_2d, server)
    wait_status(page, ["deadman_released"])
    estop_box, view_box = page.locator("#btn-estop").bounding_box(), page.locator("#viewport").bounding_box()
    page.evaluate("""() => {
      const busy = () => { const t = performance.now(); while (performance.now() - t < 120) {} };
      window.__busy = setInterval(busy, 150);
    }""")
    page.wait_for_function("() => !document.querySelector('#loop-warning').hidden", timeout=5000)
    assert page.inner_text("#loop-warning").startswith("input loop slow: ")
    assert page.is_visible("#loop-warning")
    warning = page.locator("#loop-warning").bounding_box()
    assert warning["width"] > 200 and warning["height"] > 10, warning
    # It appears over what follows: the E-STOP under the operator's pointer and the 3D view stay.
    assert page.locator("#btn-estop").bounding_box() == estop_box
    assert page.locator("#viewport").bounding_box() == view_box
    page.evaluate("clearInterval(window.__busy)")
    page.wait_for_function("() => document.querySelector('#loop-warning').hidden", timeout=15000)


def test_second_pad_sets_the_orientation(server, context_2d):
    page = open_console(context_2d, server)
    page.evaluate("window.__fakePad.addSecond()")
    wait_status(page, ["deadman_released"])
    page.wait_for_function("() => document.querySelector('#pads').innerText.includes('pad 1')")
    assert "Fake orientation pad" in page.inner_text("#pads")
    before = server_state(server)["target"]
    # Deadman on pad 0 (sticks centred), pad 1's left stick right: roll only, the point stays.
    page.evaluate("window.__fakePad.setSecond([1, 0, 0, 0], [])")
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [4])")
    wait_status(page, MOVING)

    def turned() -> float:
        q = server_state(server)["target"]["quaternion"]
        return 2 * np.arccos(min(1.0, abs(float(np.dot(q, before["quaternion"])))))

    # Near a singular wrist the joint speed limits slow the turn: wait for it, within reason.
    wait_until(lambda: turned() > 0.1, 20, "the target to turn by 0.1 rad")
    turning = server_state(server)["target"]  # (once released, the target is the stop's rest pose)
    np.testing.assert_allclose(turning["position"], before["position"], atol=1e-9)
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
    page.evaluate("window.__fakePad.setSecond([0, 0, 0, 0], [])")
    wait_status(page, ["deadman_released"])


def test_keyboard_fallback_and_reconnect(server, robot, context_2d):
    page = open_console(context_2d, server, pad=False)  # no pad: the console falls back to the keyboard
    wait_status(page, ["deadman_released"])
    page.wait_for_function("() => document.querySelector('#input-active').textContent.startsWith('keyboard')")
    x0 = oracle_fk(robot, server_joints(server))[0, 3]
    page.locator("#status").click()  # focus the console, not a button
    page.keyboard.down("Space")
    page.keyboard.down("d")
    wait_status(page, MOVING)
    time.sleep(1.2)
    page.keyboard.up("d")
    page.keyboard.up("Space")
    wait_status(page, ["deadman_released"])
    time.sleep(0.3)
    q = joints_settle(server, 0.5)
    assert oracle_fk(robot, q)[0, 3] > x0 + 0.05  # D pushes the stick right: +x
    # A dropped link comes back by itself, as the operator again.
    page.evaluate("window.__teleop.link.ws.close()")
    page.wait_for_function("() => window.__teleop.role !== 'operator'")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    assert "link lost" in page.inner_text("#log")
    # Release control, then take it again: one control, named for what it does.
    page.click("#btn-control")
    page.wait_for_function("() => window.__teleop.role === 'observer'")
    assert page.inner_text("#btn-control") == "Take control"
    page.wait_for_function("() => document.querySelector('#status').dataset.status === 'no_operator'")
    page.click("#btn-control")
    page.wait_for_function("() => window.__teleop.role === 'operator'")


# ----- one truth on every channel --------------------------------------------------------------
def test_latched_estop_is_one_status_everywhere(local_server, context_2d, browser):
    """The viser panel's status is read from the station's scene (what every viser client is
    sent), so the station runs in this process; the pages run without the 3D view, whose
    software rendering would slow every step."""
    server = local_server
    st = server.station
    console = open_console(context_2d, server)
    assert console.evaluate("window.__teleop.welcome.statuses") == status_table()
    other = browser.new_context(viewport=LAPTOP)
    other.add_init_script(TEST_HOOKS)
    without_3d_view(other)
    try:
        dash = other.new_page()
        dash.goto(f"{server.url}/observer")
        dash.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
        # The operator drives, then latches the e-stop with Esc and keeps the deadman held.
        console.evaluate("window.__fakePad.set([0, 0, 0, 0], [4])")
        console.locator("#status").click()  # the keys go to the console's document
        console.keyboard.press("Escape")
        for page in (console, dash):
            wait_status(page, ["estop"])
        time.sleep(3 * STALE_AFTER)  # several watchdog periods: the status must not turn "stale"
        label = STATUSES["estop"][1]
        message = server_state(server)["message"]
        # The operator reads the server's message; visitors its plain words (issue 19).
        for page, text in ((console, message), (dash, PLAIN["estop"])):
            assert page.get_attribute("#status", "data-level") == "stop"
            assert page.inner_text("#status .label") == label
            assert page.inner_text("#status .text") == text
            assert "STALE" not in page.inner_text("#status")
        assert console.get_attribute("#deadman", "data-tone") == "stop"  # never green beside red
        panel = st.scene.status_panel.content
        assert label in panel and "#e5484d" in panel
        assert console.is_enabled("#btn-reset")
        assert "release the e-stop" in console.inner_text("#control-hint")
        console.screenshot(path=str(ARTIFACTS / "console-estop.png"))
        # Reset (after releasing the deadman), then the dashboard's own e-stop button latches it.
        console.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
        console.click("#btn-reset")
        console.wait_for_function("() => !window.__teleop.state.estop")
        assert not console.is_enabled("#btn-reset")
        dash.click("#btn-estop")
        wait_until(lambda: server_state(server)["estop"], 5, "the dashboard's e-stop to latch")
        wait_status(dash, ["estop"])
        console.click("#btn-reset")
        console.wait_for_function("() => !window.__teleop.state.estop")
    finally:
        other.close()


def test_dashboard_shows_the_state_stream(server, robot, context_2d, browser):
    dash = context_2d.new_page()
    dash.goto(f"{server.url}/observer")
    dash.wait_for_function("() => window.__teleop.welcome && window.__teleop.welcome.role === 'observer'",
                           timeout=10000)
    other = browser.new_context(viewport=LAPTOP)
    other.add_init_script(TEST_HOOKS)
    without_3d_view(other)
    try:
        console = open_console(other, server)
        operator_id = console.evaluate("window.__teleop.clientId")
        wait_status(console, ["deadman_released"])
        before = dash.evaluate("window.__teleop.states")
        console.evaluate("window.__fakePad.drive(3, 0.8, [4])")
        wait_status(dash, MOVING)
        time.sleep(2.0)
        # While moving: the dashboard shows a solve time (waited for, since on a loaded machine
        # the state it holds at one instant may be a step that solved nothing, e.g. stale).
        # (the value read where it was seen: the next redraw may show a step with no solve)
        solving = dash.wait_for_function(
            "() => { const v = Number(document.querySelector('[data-m=\"solve\"]').dataset.value);"
            " return v > 0 ? v : null; }", timeout=20000).json_value()
        console.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
        wait_status(dash, ["deadman_released"])
        q = joints_settle(server, 0.5)
        assert dash.evaluate("window.__teleop.states") - before > 20
        shown_after(dash, server_state(server)["seq"])
        assert dash.inner_text('#operator-box [data-kv="operator"]') == operator_id
        np.testing.assert_allclose(displayed_joints(dash), q, atol=1e-12)
        position, quaternion = displayed_pose(dash)
        assert_pose_matches_fk(robot, q, position, quaternion)
        assert solving > 0
        assert float(dash.get_attribute("#plot-position", "data-top")) > 0  # the plots have data
        assert dash.inner_text("#plot-position-value") != "–"
        log = dash.inner_text("#log").splitlines()
        assert len(log) < 40, log  # de-duplicated: no line per state
        dash.screenshot(path=str(ARTIFACTS / "dashboard-1280x720.png"))
        # The operator leaves: the dashboard says nobody operates.
        other.close()
        dash.wait_for_function("() => window.__teleop.state.status === 'no_operator'", timeout=5000)
        dash.wait_for_function("() => document.querySelector('#operator-box .v').textContent"
                               ".startsWith('nobody')")
        assert not [e for e in dash.evaluate("window.__teleop.errors") if e["code"] == "read_only"]
    finally:
        other.close()


# ----- the 3D view -----------------------------------------------------------------------------
@pytest.mark.slow  # software WebGL's camera glide, judged once settled: the slow tier, serially
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # a starved frame is retried, not a failure
def test_camera_is_framed_on_the_arm(local_server, context):
    """On the station in this process: the test reads viser's clients and their cameras."""
    server = local_server
    st = server.station
    page = context.new_page()
    page.goto(f"{server.url}/observer")
    wait_for_scene(page, 0.5)
    clients = list(st.viser_server.get_clients().values())
    assert clients
    client = clients[-1]
    arm = st.robot.frames(np.array(st.session.joints))[:, :3, 3]
    for view in ("default", "top", "side"):
        if view != "default":
            asked = time.time()
            st.scene.point_camera(client, view)
            # The browser reports its camera back: judge the view by the browser's own report.
            wait_until(lambda t=asked: client.camera.update_timestamp > t, 20,
                       f"the browser to report its camera after the {view} view")
        # ... once it has settled (a loaded browser reports its first cameras while it lays out)
        wait_until(lambda: time.time() - client.camera.update_timestamp > 1.0, 20,
                   f"the browser's camera to settle on the {view} view")
        xy = projected(client.camera, arm)
        assert (np.abs(xy) <= 1.0).all(), f"{view}: the arm leaves the view {xy}"
        extent = max(np.ptp(xy[:, 1]), np.ptp(xy[:, 0]) * client.camera.aspect) / 2
        assert extent >= 1 / 3, f"{view}: the arm fills only {extent:.0%} of the view"


# ----- layouts ---------------------------------------------------------------------------------
KEY_BOXES = ["header.bar", "#status", "#deadman, #operator-box", "#btn-estop", "#viewport-box",
             ".side > .panel"]


def check_layout(page, where: str) -> None:
    geo = page.evaluate(BOXES, KEY_BOXES)
    width, height = geo["width"], geo["height"]
    assert geo["scrollWidth"] <= width, f"{where}: sideways scroll ({geo['scrollWidth']} > {width})"
    boxes = [(sel, b) for sel, bs in geo["boxes"].items() for b in bs]
    for sel, b in boxes:
        assert b[0] >= -0.5 and b[2] <= width + 0.5, f"{where}: {sel} {b} leaves the page"
    for i, (sa, a) in enumerate(boxes):
        for sb, b in boxes[i + 1:]:
            assert overlap(a, b) < 1, f"{where}: {sa} {a} overlaps {sb} {b}"
    status = page.evaluate("(() => { const s = document.querySelector('#status');"
                           " return [s.scrollWidth, s.clientWidth, s.scrollHeight, s.clientHeight]; })()")
    assert status[0] <= status[1] and status[2] <= status[3], f"{where}: the status text is cut off {status}"
    for scrolled in ("top", "bottom"):
        if scrolled == "bottom":
            page.evaluate("window.scrollTo(0, document.body.scrollHeight);"
                          " document.querySelector('.side').scrollTop = 1e6")
            time.sleep(0.2)
        e = page.locator("#btn-estop").bounding_box()
        inside = min(e["x"], e["y"]) >= 0 and e["x"] + e["width"] <= width and e["y"] + e["height"] <= height
        assert inside, f"{where}, scrolled to the {scrolled}: the e-stop is not fully on screen {e}"
        assert e["width"] >= 100 and e["height"] >= 56, f"{where}: the e-stop is small {e}"
        top = page.evaluate("(() => { const r = document.querySelector('#btn-estop').getBoundingClientRect();"
                            " const n = document.elementFromPoint(r.left + r.width / 2,"
                            " r.top + r.height / 2); return !!n && !!n.closest('#btn-estop'); })()")
        assert top, f"{where}, scrolled to the {scrolled}: something covers the e-stop"
    colour = page.evaluate("getComputedStyle(document.querySelector('#btn-estop')).backgroundColor")
    r, g, b = (int(v) for v in colour[colour.index("(") + 1:colour.index(")")].split(",")[:3])
    assert r > 180 and g < 80 and b < 80, f"{where}: the e-stop is not red ({colour})"
    page.evaluate("window.scrollTo(0, 0); document.querySelector('.side').scrollTop = 0")


def settled(page, timeout=10.0) -> None:
    """Until the key boxes stop moving (the same in two reads 0.2 s apart) after a resize."""
    deadline = time.monotonic() + timeout
    geo = page.evaluate(BOXES, KEY_BOXES)
    while time.monotonic() < deadline:
        time.sleep(0.2)
        geo, before = page.evaluate(BOXES, KEY_BOXES), geo
        if geo == before:
            return
    raise AssertionError(f"the layout kept moving for {timeout} s after a resize")


@pytest.mark.parametrize("path", ["/", "/observer"])
def test_layouts_fit_every_screen(server, browser, path):
    """The pages' own boxes at four sizes (the 3D view's iframe is one of them; its software
    rendering would make each screenshot cost seconds, so its content is not loaded)."""
    ctx = browser.new_context(viewport=LAPTOP)
    without_3d_view(ctx)
    try:
        page = ctx.new_page()
        page.add_init_script(FAKE_PAD)
        page.add_init_script(TEST_HOOKS)
        page.goto(f"{server.url}{path}")
        page.wait_for_function("() => window.__teleop.state !== null", timeout=10000)
        name = "console" if path == "/" else "dashboard"
        for size, (w, h) in SIZES.items():
            page.set_viewport_size({"width": w, "height": h})
            settled(page)
            page.screenshot(path=str(ARTIFACTS / f"{name}-{size}-{w}x{h}.png"))
            check_layout(page, f"{path} at {w}x{h}")
    finally:
        ctx.close()


# ----- test hooks --------------------------------------------------------------------------------
def test_the_test_hooks_exist_only_when_a_test_asks(server, browser):
    """A page connected to the station exposes window.__teleop only with window.__teleopHooks
    set before it loads; without it, no script on the page can read the page's link or state."""
    errors: list[str] = []
    for hooks in (False, True):
        ctx = browser.new_context(viewport=LAPTOP)
        try:
            if hooks:
                ctx.add_init_script(TEST_HOOKS)
            for path in ("/", "/observer"):
                page = ctx.new_page()
                page.on("pageerror", lambda exc, p=path: errors.append(f"{p}: {exc}"))
                without_3d_view(page)
                page.goto(f"{server.url}{path}")
                # The welcome has been applied: the pill names the role the server granted.
                page.wait_for_function("() => document.querySelector('#conn').textContent"
                                       ".startsWith('connected')", timeout=10000)
                expected = "object" if hooks else "undefined"
                assert page.evaluate("typeof window.__teleop") == expected, (path, hooks)
                page.close()
        finally:
            ctx.close()
    assert not errors, errors


# ----- offline ---------------------------------------------------------------------------------
def test_nothing_is_fetched_off_this_machine(server, browser):
    """Every page, and the 3D view's client (viser, in the console's iframe: the dashboard embeds
    the same client, so its copy is not loaded a second time)."""
    ctx = browser.new_context(viewport=LAPTOP)
    requests: list[str] = []
    errors: list[str] = []
    ctx.on("request", lambda r: requests.append(r.url))
    try:
        for path in ("/", "/observer", "/docs", "/redoc"):
            page = ctx.new_page()
            if path == "/observer":
                without_3d_view(page)
            page.on("console", lambda m, p=path: m.type == "error" and errors.append(f"{p}: {m.text}"))
            page.on("pageerror", lambda exc, p=path: errors.append(f"{p}: {exc}"))
            page.goto(f"{server.url}{path}")
            if path == "/docs":
                page.get_by_text("/solve", exact=True).first.wait_for(timeout=15000)
            elif path == "/redoc":
                page.get_by_text("DPSO teleoperation station").first.wait_for(timeout=15000)
            elif path == "/":
                viewer_frame(page)
            else:
                page.wait_for_function("() => document.querySelector('#conn').textContent"
                                       ".startsWith('connected')", timeout=10000)
            time.sleep(0.5)
            page.close()
    finally:
        ctx.close()
    local = ("http://127.0.0.1:", "ws://127.0.0.1:", "http://localhost:", "ws://localhost:", "data:", "blob:")
    remote = [u for u in requests if not u.startswith(local)]
    assert not remote, remote
    assert not errors, errors
