"""The console and the dashboard in a real browser, second pass (issue 19): keys that focus
cannot take from the arm, people named instead of ids, every e-stop and reset logged with who
made it on every page, visitors told statuses in plain words, and the pad's rumble.

Every check reads the station's state over its own websocket (`server.state()`), not the page's
display; the pages run without the 3D view (its software WebGL is the costliest part and none
of this is about it). Screenshots of what these tests show go to test-artifacts/.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import test_browser
from browser_support import ARTIFACTS, FAKE_PAD, TEST_HOOKS, without_3d_view
from live_server import TOKEN
from oracle import oracle_fk
from test_browser import LAPTOP, MOVING, SIZES, STALE_AFTER, unlatch, wait_status, wait_until

from app.wire.statuses import PLAIN, STATUSES

# test_browser's fixtures: its Chromium, and a context with or without the 3D view.
browser, context, context_2d, station = (test_browser.browser, test_browser.context,
                                         test_browser.context_2d, test_browser.station)
pytestmark = [pytest.mark.e2e, pytest.mark.browser,
              pytest.mark.drives_arm(DPSO_TELEOP__STALE_AFTER=str(STALE_AFTER))]

NAME_KEY = "dpso-teleop.display-name"
# A vibrationActuator on the fake pad that records what it is asked to play.
RECORDING_ACTUATOR = """
window.addEventListener("load", () => {
  window.__rumbles = [];
  window.__fakePad.pad.vibrationActuator = {
    effects: ["dual-rumble"],
    playEffect(type, params) {
      window.__rumbles.push({type, ...params});
      return Promise.resolve("complete");
    },
  };
});
"""


def named(target, name: str) -> None:
    """The name this browser gave before (what the console remembers)."""
    target.add_init_script(f"localStorage.setItem({json.dumps(NAME_KEY)}, {json.dumps(name)});")


def client_id(page) -> str:
    page.wait_for_function("() => !!window.__teleop.link.clientId")
    return page.evaluate("window.__teleop.link.clientId")


def log_text(page) -> str:
    return page.inner_text("#log")


def wait_log(page, text: str, timeout: float = 10.0) -> None:
    page.wait_for_function("(t) => document.querySelector('#log').innerText.includes(t)",
                           arg=text, timeout=1000 * timeout)


def take_control_by_keyboard(page, server, name: str) -> str:
    """Open the console without a token, type the name and the token, press Enter."""
    page.goto(server.url)
    page.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
    page.fill("#name", name)
    page.click("#token")
    page.keyboard.type(TOKEN)
    page.keyboard.press("Enter")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    me = client_id(page)
    wait_until(lambda: server.state()["operator"] == me, 5, "the server to see this page as the "
               "operator")
    return me


def shots(page, what: str) -> None:
    """`page` at the four screen sizes, into test-artifacts/; the page is left at LAPTOP."""
    for size, (w, h) in SIZES.items():
        page.set_viewport_size({"width": w, "height": h})
        page.screenshot(path=str(ARTIFACTS / f"issue19-{what}-{size}-{w}x{h}.png"))
    page.set_viewport_size(LAPTOP)


def hold_until(page, server, key: str, pred, what: str, timeout: float = 5.0) -> dict:
    """Press `key`, holding it up to a second, again until the server's state satisfies `pred`
    (as an operator presses again: a reset pressed in the same sample as the e-stop key's tap
    is refused, the button being still down, and a held key makes no new press); that state."""
    deadline = time.monotonic() + timeout
    while True:
        page.keyboard.down(key)
        try:
            wait_until(lambda: pred(server.state()), min(1.0, max(deadline - time.monotonic(),
                                                                   0.05)), what)
            return server.state()
        except AssertionError:
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None
        finally:
            page.keyboard.up(key)
        time.sleep(0.1)


def test_keys_act_on_the_arm_wherever_focus_is(server, robot, context_2d):
    page = context_2d.new_page()
    me = take_control_by_keyboard(page, server, "Ada")
    # Taking control left the field; Enter, Space and W now belong to the arm.
    assert page.evaluate("document.activeElement && document.activeElement.id") not in ("token", "name")
    assert server.state()["operator_name"] == "Ada"
    if server.state()["estop"]:  # the station starts latched: Enter resets it
        wait_status(page, ["estop"])
        shots(page, "console-first-start")
        hold_until(page, server, "Enter", lambda s: not s["estop"], "Enter to reset the start-up latch")
    # The focus back in the token field, as a person clicking it would: the keys still drive.
    page.focus("#token")
    typed = page.input_value("#token")
    page.keyboard.press("Escape")
    wait_until(lambda: server.state()["estop"], 5, "Esc to latch the e-stop")
    s = server.state()
    assert s["operator"] == me and s["estop_event"]["kind"] == "latch"
    assert (s["estop_event"]["by"], s["estop_event"]["by_name"]) == (me, "Ada")
    s = hold_until(page, server, "Enter", lambda s: not s["estop"], "Enter to reset the e-stop")
    assert s["operator"] == me, "Enter released control"
    assert s["estop_event"]["kind"] == "reset" and s["estop_event"]["by"] == me
    y0 = oracle_fk(robot, np.array(server.state()["joints"]))[1, 3]
    page.keyboard.down("Space")
    page.keyboard.down("w")
    try:
        wait_until(lambda: server.state()["status"] in MOVING, 5, "Space + W to drive the arm")
        wait_until(lambda: oracle_fk(robot, np.array(server.state()["joints"]))[1, 3] > y0 + 0.02,
                   10, "the tool to move +y (W pushes the stick up)")
    finally:
        page.keyboard.up("w")
        page.keyboard.up("Space")
    assert server.state()["operator"] == me
    assert page.input_value("#token") == typed, "the keys typed into the token field"
    wait_log(page, f"E-STOP latched by you, Ada ({me})")
    wait_log(page, f"e-stop reset by you, Ada ({me})")
    # The button, not a key, gives control back.
    page.click("#btn-control")
    wait_until(lambda: server.state()["operator"] is None, 5, "the button to release control")


def test_every_page_logs_every_estop_and_reset_with_who(server, browser, context_2d):
    named(context_2d, "Ada")
    console = context_2d.new_page()
    console.add_init_script(FAKE_PAD)
    console.goto(f"{server.url}/#token={TOKEN}")
    console.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    unlatch(console)
    ada = client_id(console)
    wait_until(lambda: server.state()["operator_name"] == "Ada", 5, "the operator's name")
    other = browser.new_context(viewport=LAPTOP)
    other.add_init_script(TEST_HOOKS)
    without_3d_view(other)
    named(other, "Bob")
    try:
        dash = other.new_page()
        dash.goto(f"{server.url}/observer")
        dash.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
        bob = client_id(dash)
        dash.wait_for_function("(t) => document.querySelector('[data-kv=operator]').innerText === t",
                               arg=f"Ada ({ada})")
        # Visitors read the status in plain words, never the operator's instructions.
        wait_status(dash, ["deadman_released"])
        assert dash.inner_text("#status .text") == PLAIN["deadman_released"]
        assert server.state()["message"] not in dash.inner_text("#status")
        dash.click("#btn-estop")
        wait_until(lambda: server.state()["estop"], 5, "the dashboard's e-stop to latch")
        event = server.state()["estop_event"]
        assert (event["kind"], event["by"], event["by_name"]) == ("latch", bob, "Bob")
        wait_log(console, f"E-STOP latched by Bob ({bob})")
        wait_log(dash, f"E-STOP latched by you, Bob ({bob})")
        wait_status(dash, ["estop"])
        assert dash.inner_text("#status .label") == STATUSES["estop"][1]
        assert dash.inner_text("#status .text") == PLAIN["estop"]
        assert f"stopped by Bob ({bob})" in dash.inner_text("#status .note")
        # The reason is said once on the console: in the banner's message, not again beside it.
        wait_status(console, ["estop"])
        reason = server.state()["estop_reason"]
        assert console.inner_text("#status").count(reason) == 1
        assert reason not in console.inner_text("[data-kv=estop]")
        shots(console, "console-estop")
        shots(dash, "dashboard-estop")
        console.click("#btn-reset")
        wait_until(lambda: not server.state()["estop"], 5, "the operator's reset")
        event = server.state()["estop_event"]
        assert (event["kind"], event["by"], event["by_name"]) == ("reset", ada, "Ada")
        wait_log(dash, f"e-stop reset by Ada ({ada})")
        wait_log(console, f"e-stop reset by you, Ada ({ada})")
    finally:
        other.close()


def test_a_name_the_station_would_refuse_is_not_sent(server, context_2d):
    named(context_2d, "Ada")  # remembered from before
    page = context_2d.new_page()
    page.goto(server.url)
    page.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
    assert page.input_value("#name") == "Ada"
    page.fill("#name", "Ada\u0007\tLovelace")  # control characters: not printable
    page.fill("#token", TOKEN)
    page.click("#btn-control")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    assert "1 to 40 printable characters" in page.inner_text("#errorbox")
    assert server.state()["operator_name"] == "Ada"  # the remembered one, not the bad one
    page.click("#btn-control")
    wait_until(lambda: server.state()["operator"] is None, 5, "the release")


def test_the_pad_rumbles_when_a_stop_starts_and_on_the_estop(server, context_2d):
    page = context_2d.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(RECORDING_ACTUATOR)
    page.goto(f"{server.url}/#token={TOKEN}")
    page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
    unlatch(page)
    page.evaluate("window.__rumbles.length = 0")
    # Drive, then let the deadman go: a controlled stop starts, and the pad says so.
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
    wait_until(lambda: server.state()["status"] == "deadman_released", 5, "the deadman up")
    page.evaluate("window.__fakePad.set([0.8, 0, 0, 0], [4])")
    wait_until(lambda: server.state()["status"] in MOVING, 5, "the arm to move")
    page.wait_for_timeout(600)
    page.evaluate("window.__fakePad.set([0, 0, 0, 0], [])")
    page.wait_for_function("() => window.__rumbles.some((r) => r.strongMagnitude === 1)",
                           timeout=5000)
    assert all(r["type"] == "dual-rumble" for r in page.evaluate("window.__rumbles"))
    wait_until(lambda: server.state()["status"] == "deadman_released", 10, "the stop to end")
    page.wait_for_timeout(400)  # past the stop cue's minimum gap
    before = page.evaluate("window.__rumbles.length")
    page.click("#btn-estop")
    wait_until(lambda: server.state()["estop"], 5, "the e-stop")
    page.wait_for_function("(n) => window.__rumbles.length > n && "
                           "window.__rumbles[window.__rumbles.length - 1].strongMagnitude === 1",
                           arg=before, timeout=5000)
    page.click("#btn-reset")
    wait_until(lambda: not server.state()["estop"], 5, "the reset")


def test_orientation_readouts_do_not_flip_while_the_orientation_holds(server, context_2d):
    """The station's RPY of one orientation may come as either equivalent triple and any angle
    a turn off; the page shows one that is the same rotation and continues the last one shown."""
    from app.pose import rpy_to_matrix

    page = context_2d.new_page()
    page.goto(server.url)
    page.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
    rng = np.random.default_rng(19)
    base = np.array([0.4, 1.2, -2.9])  # a tool that does not turn...
    twin = np.array([base[0] + np.pi, np.pi - base[1], base[2] - np.pi])  # ...as the other triple
    sent = [(twin if k % 2 else base) + 2 * np.pi * rng.integers(-1, 2, 3) for k in range(12)]
    shown = page.evaluate("""async (seq) => {
      const { steadyRpy } = await import("/static/js/angles.js");
      let prev = null;
      return seq.map((rpy) => (prev = steadyRpy(rpy, prev)));
    }""", [s.tolist() for s in sent])
    for rpy, seen in zip(sent, shown, strict=True):
        np.testing.assert_allclose(rpy_to_matrix(seen), rpy_to_matrix(rpy), atol=1e-12)
    np.testing.assert_allclose(np.array(shown), np.array([shown[0]] * len(shown)), atol=1e-12)


def test_the_pad_rumbles_lightly_as_a_limit_slows_the_arm(server, context_2d):
    """The limit cue from the statuses in which a limit slows the arm (the server reaches them
    only in particular poses, so the page's module is fed the statuses a drive there sends)."""
    page = context_2d.new_page()
    page.goto(server.url)
    page.wait_for_function("() => window.__teleop.welcome !== null", timeout=10000)
    played = page.evaluate("""async () => {
      const { Rumble } = await import("/static/js/rumble.js");
      const calls = [];
      const pad = { effects: ["dual-rumble"], playEffect: (type, p) => { calls.push({ type, ...p }); } };
      const rumble = new Rumble();
      const feed = [["moving", 0], ["singularity", 2000], ["singularity", 2100], ["moving", 2200],
                    ["workspace_limit", 4000], ["estop", 4100]];
      for (const [status, now] of feed) { rumble.follow(status); rumble.play(pad, now); }
      return calls;
    }""")
    # the baseline, then a limit entered (not again while in it), another limit, the e-stop
    assert [(c["strongMagnitude"] > 0, c["weakMagnitude"] > 0) for c in played] == \
        [(False, True), (False, True), (True, True)]
    assert all(c["type"] == "dual-rumble" for c in played)
