"""The scene's camera geometry and plot ranges, without a browser: a camera `frame_points` aims
shows the points filling the share asked for (judged by the browser tests' own projection), and
`in_view` agrees with that projection; the plots' time axis spans the samples shown."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from browser_support import projected

from app.scene import VIEWS, frame_points, in_view, time_span


@pytest.mark.parametrize("view", sorted(VIEWS))
@pytest.mark.parametrize("aspect", [0.46, 1.0, 1.78])
def test_a_framed_camera_shows_the_points_at_the_share_asked(view, aspect, rng):
    fov = math.radians(50)
    look, up = VIEWS[view]
    for _ in range(20):
        points = rng.uniform(-3, 3, (9, 3)) * rng.uniform(0.2, 2.0, 3)
        position, look_at = frame_points(points, look, up, fov, aspect, fill=0.8)
        camera = SimpleNamespace(position=position, look_at=look_at, up_direction=np.array(up),
                                 fov=fov, aspect=aspect)
        extent = float(np.abs(projected(camera, points)).max())
        assert extent <= 0.8 + 1e-9
        assert in_view(points, position, look_at, np.array(up), fov, aspect, share=extent + 1e-9)
        assert not in_view(points, position, look_at, np.array(up), fov, aspect, share=extent - 1e-6)


def test_a_point_behind_the_camera_is_not_in_view():
    up = np.array([0.0, 0.0, 1.0])
    assert not in_view(np.array([[0.0, -1.0, 0.0]]), np.zeros(3), np.array([0.0, 1.0, 0.0]), up,
                       math.radians(50), 1.0)
    assert not in_view(np.array([[0.0, 1.0, 0.0]]), np.zeros(3), np.zeros(3), up, math.radians(50), 1.0)


def test_the_time_axis_spans_the_samples_and_a_second_at_least():
    assert time_span(np.array([])) == (0.0, 1.0)
    assert time_span(np.array([4.2])) == (4.2, 5.2)
    assert time_span(np.array([3.0, 3.5, 12.25])) == (3.0, 12.25)
