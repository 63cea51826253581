"""Stops from full speed through the whole session (app/bench/motion_stops.py): for each joint
alone, the deadman let go (a controlled stop) and the e-stop each stop it in the time and the
distance GET /robot reports (`stopping`), to within one step."""

import pytest

from app.bench.motion_stops import STEP, full_speed_stop
from app.teleop.motion.output import stopping_figures


@pytest.mark.parametrize("joint", range(6))
def test_a_full_speed_stop_takes_what_get_robot_reports(robot, joint):
    reported = stopping_figures(robot)[joint]
    step_travel = robot.max_velocity[joint] * STEP
    for emergency, time, distance in ((False, reported.controlled_time,
                                       reported.controlled_distance),
                                      (True, reported.estop_time, reported.estop_distance)):
        measured = full_speed_stop(robot, joint, emergency)
        assert measured["time"] == pytest.approx(time, abs=STEP), emergency
        assert measured["distance"] == pytest.approx(distance, abs=step_travel), emergency
