"""The operator sees and feels the motion (issue 17, part 5): the 3D scene's ghost of the stopping
pose, and in a real browser the console's joint-velocity readout and the pad's rumble when a
stop starts.

The ghost is checked against kinematics computed apart from the scene's (app.robot.frames): the
compiled chain kernel's frame origins and the tests' own oracle FK of the tool."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import viser
from browser_support import BROWSER_ARGS, CHROMIUM, FAKE_PAD, TEST_HOOKS, without_3d_view
from live_server import TOKEN, live_server
from oracle import oracle_fk
from scipy.spatial.transform import Rotation

from app import dh_kernels
from app.scene import GHOST_REFRESH_HZ, GHOST_STEP, ArmScene
from app.server.states import state_message
from app.teleop.session import TeleopSession


@pytest.fixture(scope="module")
def scene(robot):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield ArmScene(server, robot, 2.0, (-10.0, 0.0))
    finally:
        server.stop()


def _local(handle) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.roll(handle.wxyz, -1)).as_matrix()
    T[:3, 3] = handle.position
    return T


def ghost_frames(scene) -> list[np.ndarray]:
    """The ghost's world frames 0..6, composed from its kinematic tree's nodes."""
    out = [_local(scene.ghost.root)]
    for frame in scene.ghost.frames:
        out.append(out[-1] @ _local(frame))
    return out


def chain_origins(robot, q) -> np.ndarray:
    """Origins of frames 0..6 from the compiled chain kernel."""
    fz, fo = np.empty((robot.dof, 3)), np.empty((robot.dof, 3))
    tip = dh_kernels.chain(np.asarray(q, float), robot.model, fz, fo)
    return np.vstack([fo, tip[9:]])


def a_state(robot, joints, stop_joints):
    base = state_message(TeleopSession(robot).state())
    return base.model_copy(update={"joints": list(joints), "stop_joints": list(stop_joints)})


def assert_ghost_at(scene, robot, rest):
    frames = ghost_frames(scene)
    origins = chain_origins(robot, rest)
    np.testing.assert_allclose([T[:3, 3] for T in frames], origins, atol=1e-9)
    np.testing.assert_allclose(frames[-1], oracle_fk(robot, rest), atol=1e-9)
    # Each joint's cylinder along z_{j-1} starts at frame j-1's origin and ends |a_j| short of
    # frame j's (the fixed link along x_j spans the rest): the drawn links join up.
    for j, (cylinder, joint) in enumerate(zip(scene.ghost.axial, robot.joints, strict=True)):
        if not cylinder.visible:
            assert np.linalg.norm(origins[j + 1] - origins[j]) == pytest.approx(abs(joint.a))
            continue
        T = frames[j] @ _local(cylinder)
        half = 0.5 * float(np.asarray(cylinder.scale)[2])  # of a unit-height cylinder along z
        ends = [(T @ [0.0, 0.0, side * half, 1.0])[:3] for side in (-1.0, 1.0)]
        start, end = sorted(ends, key=lambda p: float(np.linalg.norm(p - origins[j])))
        np.testing.assert_allclose(start, origins[j], atol=1e-9)
        assert np.linalg.norm(origins[j + 1] - end) == pytest.approx(abs(joint.a), abs=1e-9)


def test_the_ghost_is_the_arm_at_its_stopping_pose(scene, robot, rng):
    pairs = zip(robot.random_joints(rng, 5), robot.random_joints(rng, 5), strict=True)
    for k, (joints, rest) in enumerate(pairs):
        scene.show_state(a_state(robot, joints, rest), moving=True)
        scene.flush(time.monotonic() + 10.0 * (k + 1))  # a clock past every refresh limit
        assert not scene.has_pending
        assert scene.ghost.root.visible
        assert_ghost_at(scene, robot, rest)
        # The arm itself stays where its joints put it.
        arm = np.eye(4)
        for frame in scene.frames:
            arm = arm @ _local(frame)
        np.testing.assert_allclose(arm, oracle_fk(robot, joints), atol=1e-9)


def test_the_ghost_hides_at_rest_and_moves_only_by_more_than_a_step(scene, robot, rng):
    joints, rest = robot.random_joints(rng, 2)
    scene.update_arm(joints, None, rest)
    assert scene.ghost.root.visible
    # A rest pose under GHOST_STEP away is not redrawn (the mast's tip moves by exactly dq).
    nudged = rest + np.r_[0.4 * GHOST_STEP, np.zeros(robot.dof - 1)]
    scene.update_arm(joints, None, nudged)
    assert_ghost_at(scene, robot, rest)
    moved = rest + np.r_[3 * GHOST_STEP, np.zeros(robot.dof - 1)]
    scene.update_arm(joints, None, moved)
    assert_ghost_at(scene, robot, moved)
    # At rest the stopping pose is the arm's own: no ghost; nor when none is known.
    scene.update_arm(moved, None, moved)
    assert not scene.ghost.root.visible
    scene.update_arm(moved + np.r_[0.4 * GHOST_STEP, np.zeros(robot.dof - 1)], None, moved)
    assert not scene.ghost.root.visible
    # By the refresh clock: written as it appears, then at most GHOST_REFRESH_HZ times a second;
    # a pose held back is written by a flush once due.
    period = 1.0 / GHOST_REFRESH_HZ
    scene.update_arm(joints, None, rest, now=100.0)
    assert scene.ghost.root.visible and not scene.has_pending
    assert_ghost_at(scene, robot, rest)
    scene.update_arm(joints, None, moved, now=100.0 + 0.5 * period)
    scene.flush(100.0 + 0.6 * period)
    assert scene.has_pending
    assert_ghost_at(scene, robot, rest)
    scene.flush(100.0 + 1.5 * period)
    assert not scene.has_pending
    assert_ghost_at(scene, robot, moved)
    scene.update_arm(joints, None, None)
    assert not scene.ghost.root.visible


# ----- in the browser ----------------------------------------------------------------------------
# The fake pad gets an actuator that records what it is asked to play.
ACTUATOR = """
window.__fakePad.pad.vibrationActuator = {
  effects: ["dual-rumble"], calls: [],
  playEffect(type, params) { this.calls.push({type, params}); return Promise.resolve("complete"); },
};
"""
RUMBLES = "window.__fakePad.pad.vibrationActuator.calls.length"
# Every status the banner shows, with its label and note, recorded as it changes.
BANNER_LOG = """
window.addEventListener("DOMContentLoaded", () => {
  const box = document.querySelector("#status");
  if (!box) return;  // a frame (the 3D view's)
  window.__banner = [];
  new MutationObserver(() => window.__banner.push({status: box.dataset.status,
    label: box.querySelector(".label").textContent, note: box.querySelector(".note").textContent}))
    .observe(box, {attributes: true, attributeFilter: ["data-status"], subtree: true,
                   childList: true, characterData: true});
});
"""
STATUS_IS = "(s) => window.__teleop.state && s.includes(window.__teleop.state.status)"
# The rumble's rules on a recording actuator, with the clock given: (status, ms) -> cues played.
RUMBLE_RULES = """async (steps) => {
  const { Rumble } = await import("/static/js/rumble.js");
  const rumble = new Rumble();
  const played = [];
  const pads = {
    pad: { effects: ["dual-rumble"],
           playEffect: (type, p) => { played.push(p.strongMagnitude > 0 ? "stop" : "limit"); } },
    other: { effects: ["trigger-rumble"], playEffect: () => { played.push("wrong"); } },
    none: null,
  };
  const out = [];
  for (const [status, now, actuator] of steps) {
    rumble.follow(status);
    rumble.play(pads[actuator], now);
    out.push(played.splice(0).join(","));
  }
  return out;
}"""
# What the joints table shows, read in one task so it is all of one redraw.
READOUT = """() => ({
  state: window.__teleop.telemetry.drawn,
  values: Array.from(document.querySelectorAll("[data-velocity]"), (n) => n.dataset.value),
  units: Array.from(document.querySelectorAll("[data-velocity]"), (n) => n.nextSibling.textContent),
  shares: Array.from(document.querySelectorAll(".vbar"), (n) => n.dataset.share),
})"""


@pytest.fixture(scope="module")
def local_server():
    """This module's station in this process, its watchdog allowing 0.5 s between samples: a
    Chromium the other test worker starves for a few frames would otherwise show `stale` and
    need a fresh deadman press, which the fake pad (held) never makes."""
    with live_server(teleop={"stale_after": 0.5}) as live:
        yield live


@pytest.mark.browser
@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed")
def test_the_console_shows_the_velocities_and_a_release_rumbles_once(local_server, robot):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 720})
            context.add_init_script(TEST_HOOKS)
            context.add_init_script(FAKE_PAD)
            context.add_init_script(ACTUATOR)
            context.add_init_script(BANNER_LOG)
            without_3d_view(context)
            page = context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(f"{local_server.url}/#token={TOKEN}")
            page.wait_for_function("() => window.__teleop.role === 'operator'", timeout=10000)
            page.wait_for_function("() => window.__teleop.state", timeout=5000)
            if page.evaluate("window.__teleop.state.estop"):  # a test station starts latched
                page.click("#btn-reset")
            page.wait_for_function(STATUS_IS, arg=["deadman_released"], timeout=5000)

            # Deadman held, left stick left: once up to speed the table shows the velocities.
            page.evaluate("window.__fakePad.set([-1, 0, 0, 0], [4])")
            page.wait_for_function(STATUS_IS, arg=["moving", "joint_speed_limit"], timeout=15000)
            page.wait_for_function("() => Math.max(...window.__teleop.telemetry.drawn.velocities"
                                   ".map(Math.abs)) > 0.05", timeout=15000)
            shown = page.evaluate(READOUT)
            assert not errors, errors
            velocities = np.array(shown["state"]["velocities"])
            np.testing.assert_array_equal([float(v) for v in shown["values"]], velocities)
            np.testing.assert_allclose([float(v) for v in shown["shares"]],
                                       np.clip(velocities / robot.max_velocity, -1, 1), atol=1e-12)
            assert shown["units"] == ["m/s"] + ["rad/s"] * (robot.dof - 1)

            # Released while moving: the banner says STOPPING and why, and the pad rumbles once.
            before = page.evaluate(RUMBLES)
            shown_before = page.evaluate("window.__banner.length")
            page.evaluate("window.__fakePad.set([-1, 0, 0, 0], [])")
            page.wait_for_function(STATUS_IS, arg=["deadman_released"], timeout=5000)
            banner = page.evaluate("window.__banner")[shown_before:]
            stopping = [b for b in banner if b["status"] == "stopping"]
            assert stopping, banner
            assert stopping[-1]["label"] == "STOPPING"
            assert stopping[-1]["note"].startswith("why: deadman released"), stopping
            page.wait_for_timeout(300)  # a second cue would be played by now
            calls = page.evaluate("window.__fakePad.pad.vibrationActuator.calls")[before:]
            assert len(calls) == 1, calls
            assert calls[0]["type"] == "dual-rumble" and calls[0]["params"]["strongMagnitude"] > 0
            assert not errors, errors

            # The rules: the first status is the baseline; a stop always cues (not twice in
            # 300 ms), a limit only from outside one and not twice in 1.5 s; only a pad that
            # plays dual-rumble, and none without a pad (the cue is dropped, not kept).
            steps = [("estop", 0, "pad"), ("deadman_released", 100, "pad"), ("moving", 200, "pad"),
                     ("joint_speed_limit", 300, "pad"), ("singularity", 400, "pad"),
                     ("moving", 500, "pad"), ("joint_speed_limit", 600, "pad"),
                     ("stopping", 700, "pad"), ("estop", 800, "pad"), ("deadman_released", 1200, "pad"),
                     ("stopping", 1300, "pad"), ("moving", 2000, "pad"),
                     ("workspace_limit", 2100, "other"), ("moving", 2200, "pad"),
                     ("stopping", 2400, "none"), ("moving", 2500, "pad"),
                     ("workspace_limit", 3900, "pad"), ("moving", 5000, "pad"),
                     ("collision", 5600, "pad")]
            assert page.evaluate(RUMBLE_RULES, [list(step) for step in steps]) == [
                "", "", "", "limit", "", "", "", "stop", "", "", "stop", "", "", "", "", "", "limit",
                "", "limit"]
        finally:
            browser.close()
