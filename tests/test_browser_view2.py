"""The 3D view, second pass, in headless Chromium on a station in this process (the tests read
viser's clients and their cameras): the camera keeps the arm, the tool and the target in view as
the arm drives away, stops following once the viewer moves the view (a drag, or the wheel), and
the page's "Frame the arm" aims it again; viser's panel starts minimised on a phone too, with the
view a usable height and the caption beside, not over, it; the dashboard's plots label distinct
ticks with their unit.
"""

from __future__ import annotations

import contextlib
import os
import time
from types import SimpleNamespace

import browser_support
import numpy as np
import pytest
from browser_support import ARTIFACTS, CHROMIUM, FAKE_PAD, TEST_HOOKS, launched_chromium, overlap, projected
from live_server import TOKEN

if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is not installed", allow_module_level=True)

from test_browser import unlatch, wait_for_scene, wait_status, wait_until

# Software WebGL in four real viser views, one driven at a time: heavy enough that another test
# worker's load starves it, so the slow tier runs it (serially: `make test-slow`, CI runs both).
# Software WebGL's camera on two shared cores: a starved frame is retried, not a failure.
pytestmark = [pytest.mark.e2e, pytest.mark.browser, pytest.mark.slow,
              pytest.mark.flaky(reruns=2, reruns_delay=2)]
PHONE = {"width": 390, "height": 844}


@pytest.fixture(scope="module")
def browser():
    with launched_chromium() as b:
        yield b


@pytest.fixture
def context(browser, local_server):
    ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    ctx.add_init_script(TEST_HOOKS)
    try:
        yield ctx
    finally:
        ctx.close()
        wait_until(lambda: local_server.state()["operator"] is None, 5, "the operator to be released")


def new_viewer(st, known: set[int]):
    """The viser client that connected after `known` (a page's 3D view)."""
    wait_until(lambda: set(st.viser_server.get_clients()) - known, 30, "the 3D view to connect")
    cid = max(set(st.viser_server.get_clients()) - known)
    return st.viser_server.get_clients()[cid]


def settled_camera(client, after=0.0, timeout=30.0):
    """The browser's camera once it reported after `after` (time.time()) and then stopped
    reporting (a moved camera glides, and reports)."""
    wait_until(lambda: client.camera.update_timestamp > after, timeout, "the browser's camera report")
    wait_until(lambda: time.time() - client.camera.update_timestamp > 1.5, timeout,
               "the browser's camera to settle")
    return client.camera


def tool_and_target(server) -> np.ndarray:
    s = server.state()
    return np.array([s["pose"]["position"], s["target"]["position"]])


def arm_points(st) -> np.ndarray:
    return st.robot.frames(np.array(st.session.joints))[:, :3, 3]


def assert_in_view(camera, points, what):
    xy = projected(camera, points)
    assert (np.abs(xy) <= 1.0).all(), f"{what} leaves the view: {xy}"


def move_camera(page, client):
    """Move the view as a viewer does, the camera it settles at: a drag across the middle (an
    orbit), or where that brings no camera report at all, the wheel (a zoom out). Headless
    Chromium's software WebGL on two cores misses every drag now and then, however often it is
    dragged (3 of 5 runs once, from three spots), while it takes the wheel; either is a camera
    the scene did not set, which is what stops the following."""
    box = page.locator("#viewport").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    dragged = time.time()
    page.mouse.move(cx, cy)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(cx + 20 * k, cy + 4 * k)
        time.sleep(0.05)
    page.mouse.up()
    with contextlib.suppress(AssertionError):
        return settled_camera(client, dragged, timeout=10.0)
    zoomed = time.time()
    page.mouse.move(cx, cy)
    page.mouse.wheel(0, 400)
    return settled_camera(client, zoomed, timeout=10.0)


def drive(page, server, axes, until, what):
    """Hold the deadman (LB) with the sticks at `axes` until `until(position offset)`, release.
    A starved browser can miss the watchdog (the server then asks for a fresh press): press
    afresh, as an operator would."""
    start = tool_and_target(server)[0]
    offset = lambda: tool_and_target(server)[0] - start  # noqa: E731

    def pressed_until() -> bool:
        time.sleep(0.2)
        if server.state()["status"] in ("deadman_released", "stale"):
            page.evaluate(f"window.__fakePad.set({list(axes)}, [])")
            time.sleep(0.2)
            page.evaluate(f"window.__fakePad.set({list(axes)}, [4])")
        return until(offset())

    page.evaluate(f"window.__fakePad.set({list(axes)}, [4])")
    try:
        wait_until(pressed_until, 150, what)  # 18 s at 60 Hz; a starved browser samples less
    except AssertionError as exc:
        seen = page.evaluate("window.__teleop.state && window.__teleop.state.status")
        raise AssertionError(f"{exc}: the tool moved {offset()}, the server says "
                             f"{server.state()['status']}, the page {seen}") from None
    page.evaluate(f"window.__fakePad.set({list(axes)}, [])")
    wait_status(page, ["deadman_released"])
    time.sleep(0.5)


def test_camera_follows_the_arm_until_the_viewer_orbits(local_server, context):
    server, st = local_server, local_server.station
    known = set(st.viser_server.get_clients())
    page = context.new_page()
    page.add_init_script(FAKE_PAD)
    page.goto(f"{server.url}/#token={TOKEN}")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    unlatch(page)
    wait_for_scene(page, 0.5)
    client = new_viewer(st, known)
    first = settled_camera(client)
    first_view = SimpleNamespace(position=np.array(first.position), look_at=np.array(first.look_at),
                                 up_direction=np.array(first.up_direction), fov=first.fov,
                                 aspect=first.aspect)
    assert_in_view(first, np.vstack([arm_points(st), tool_and_target(server)]), "at the start, the arm")

    # z down (the mast) until the first view loses the tool or the target (where that happens
    # depends on the browser's first framing), then x out, short of the arm's reach: driven
    # together from home, x meets the reach first, where unreachable and singular steps stall
    # z too, for as long as the timing of the page's samples decides (and pull the target back).
    def lost_down_there(d) -> bool:
        return d[2] < -1.0 and (np.abs(projected(first_view, tool_and_target(server))) > 1.0).any()

    drive(page, server, [0, 0, 0, 1], lost_down_there, "the tool to go -z")
    drive(page, server, [1, 0, 0, 0], lambda d: d[0] > 0.2, "the tool to go +x")
    moved = tool_and_target(server)
    xy_before = projected(first_view, moved)
    assert (np.abs(xy_before) > 1.0).any(), f"the drive did not leave the first view {xy_before}"
    camera = settled_camera(client)
    assert_in_view(camera, np.vstack([arm_points(st), moved]), "after the drive, the arm, tool or target")
    followed = np.array(camera.position)
    page.screenshot(path=str(ARTIFACTS / "view2-camera-followed.png"))

    # The viewer moves the view: the camera stays where they put it as the arm moves on.
    orbited = np.array(move_camera(page, client).position)
    assert np.linalg.norm(orbited - followed) > 0.05, "the viewer did not move the camera"
    drive(page, server, [-1, 0, 0, -1], lambda d: d[0] < -0.2 and d[2] > 0.5, "the tool to come back")
    time.sleep(1.0)
    np.testing.assert_allclose(client.camera.position, orbited, atol=1e-6)

    # The page's "Frame the arm": a fresh view, aimed at the arm, the tool and the target.
    known = set(st.viser_server.get_clients())
    page.click("#btn-frame")
    again = new_viewer(st, known)
    assert_in_view(settled_camera(again), np.vstack([arm_points(st), tool_and_target(server)]),
                   "after Frame the arm, the arm, tool or target")


def test_phone_view_shows_the_arm_with_the_panel_minimised(local_server, browser):
    for path in ("/", "/observer"):
        ctx = browser.new_context(viewport=PHONE, is_mobile=True, has_touch=True)
        try:
            page = ctx.new_page()
            page.goto(f"{local_server.url}{path}")
            scene = wait_for_scene(page, 1.0)
            assert not scene.get_by_text("Frame the arm").is_visible(), f"{path}: viser's panel is open"
            view = page.locator("#viewport-box").bounding_box()
            assert view["height"] >= 300 and view["width"] >= 360, f"{path}: the view is small {view}"
            bar = page.locator(".view-bar").bounding_box()
            as_box = lambda b: (b["x"], b["y"], b["x"] + b["width"], b["y"] + b["height"])  # noqa: E731
            assert overlap(as_box(view), as_box(bar)) < 1, f"{path}: the caption covers the view"
            page.screenshot(path=str(ARTIFACTS / f"view2-phone{path.replace('/', '-') or '-'}.png"))
        finally:
            ctx.close()


def test_dashboard_plots_label_distinct_ticks_with_units(local_server, browser):
    ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    browser_support.without_3d_view(ctx)
    try:
        page = ctx.new_page()
        page.goto(f"{local_server.url}/observer")
        page.wait_for_selector("#plot-position")
        # Tiny, mid and large values, drawn by the page's own plot code on its canvas.
        ticks = page.evaluate("""async () => {
          const { ErrorPlot } = await import('/static/js/error-plot.js');
          const out = [];
          for (const peak of [0.00013, 0.0042, 0.37, 8.9, 260]) {
            const plot = new ErrorPlot(document.querySelector('#plot-position'),
                                       document.createElement('b'), { color: '#f00', unit: 'mm' });
            for (let k = 0; k <= 20; k++) plot.push(k, peak * k / 20);
            plot.draw();
            out.push([peak, Number(plot.canvas.dataset.top), JSON.parse(plot.canvas.dataset.ticks)]);
          }
          return out;
        }""")
        for peak, top, labels in ticks:
            assert top >= peak, (peak, top)
            assert len(set(labels)) == 3, f"peak {peak}: ticks {labels}"
            assert labels[2].endswith(" mm"), labels
            values = [float(s.split()[0]) for s in labels]
            np.testing.assert_allclose(values, [0, top / 2, top], rtol=1e-9)
        head = page.locator(".plot-head").first.bounding_box()
        plot = page.locator("#plot-position").bounding_box()
        assert head["y"] + head["height"] <= plot["y"] + 0.5, "the heading overlaps the plot"
    finally:
        ctx.close()


def test_replay_plays_per_viewer(browser, robot):
    """Two browsers on one replay: play in one moves its own timeline only."""
    import viser

    from app.recording import Replay
    from app.server.states import state_message
    from app.teleop.session import TeleopSession

    state = state_message(TeleopSession(robot).state())
    home = np.array(robot.home)
    states = [(k * 100_000_000, state.model_copy(update={"joints": (home + 0.01 * k).tolist()}))
              for k in range(60)]  # 5.9 s
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    replay = Replay(robot, states)
    replay.serve(server)
    replay.start()
    contexts = [browser.new_context(viewport={"width": 1280, "height": 720}) for _ in range(2)]
    try:
        pages = []
        for ctx in contexts:
            known = set(replay.players)
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{server.get_port()}/")
            wait_until(lambda k=known: set(replay.players) - k, 30, "the viewer's player")
            pages.append((page, max(set(replay.players) - known)))
        (page_a, a), (_, b) = pages
        page_a.get_by_label("play").check(timeout=30000)
        wait_until(lambda: replay.players[a].slider.value > 0.5, 30, "viewer A's replay to play")
        assert replay.players[b].slider.value == 0.0 and not replay.players[b].playing.value
        assert replay.players[a].slider.max == pytest.approx(5.9)
    finally:
        replay.stop()
        for ctx in contexts:
            ctx.close()
        server.stop()
