"""A rate step refused while the arm moves (the lag rule at the workspace's stretched edge) is a
controlled stop: the target becomes the pose where the stop brings the arm to rest, and the arm
ends there without coming back, instead of chasing the held goal past it and returning."""

import numpy as np
from oracle import oracle_fk
from test_teleop_unit import Driver


def test_a_step_refused_while_moving_brakes_to_the_rest_pose(robot):
    d = Driver(robot)
    d.command("speed", "fast")
    d.send()  # a speed change needs a fresh press
    refused = None
    for _ in range(600):
        s = d.send(axes=(1, 0, 0, 0), buttons=(4,))
        if s.status == "unreachable" and np.abs(s.velocities).max() > 0.05:
            refused = s
            break
    assert refused is not None, "the stick never ran into a refused step at speed"
    rest = oracle_fk(robot, refused.stop_joints)[:3, 3]
    np.testing.assert_allclose(refused.target.position, rest, atol=1e-4)
    states = [d.send(buttons=(4,)) for _ in range(180)]  # the stick let go, the deadman held
    np.testing.assert_allclose(states[-1].joints, refused.stop_joints, atol=1e-6)
    np.testing.assert_allclose(states[-1].velocities, 0.0, atol=1e-9)
    # braking all the way: the tool never gets farther from the rest pose than it was
    gaps = [np.linalg.norm(oracle_fk(robot, s.joints)[:3, 3] - rest) for s in [refused, *states]]
    assert np.all(np.diff(gaps) <= 1e-9)
