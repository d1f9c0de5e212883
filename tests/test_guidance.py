"""Potential-field guidance: gradient signs, exact acceleration, clearance around an obstacle."""
import math

import numpy as np
import pytest

from autopilot.reference import CircleReference
from autopilot.guidance import GuidanceConfig, GuidedReference, acceleration, velocity

CFG = GuidanceConfig()


def test_attraction_points_to_the_target_and_is_bounded_by_cs():
    v = velocity((10.0, 0.0, 0.0), (0.0, 0.0, 0.0), CFG, [])
    assert v[0] < 0 and v[1] == 0 and v[2] == 0
    assert math.hypot(*v) < CFG.c_s_mps
    assert math.hypot(*velocity((1e4, 0, 0), (0, 0, 0), CFG, [])) == pytest.approx(CFG.c_s_mps, rel=1e-6)


def test_repulsion_points_away_from_the_obstacle():
    v = velocity((1.0, 0.0, 5.0), (1.0, 0.0, 5.0), CFG, [((0.0, 0.0, 0.0), 1.0)])
    assert v[0] > 0 and abs(v[1]) < 1e-12


def test_acceleration_is_the_time_derivative_of_velocity_along_the_motion():
    obs = [((0.3, 0.2, 0.0), 1.0)]
    p = np.array([1.0, -0.5, 4.0])
    tgt = np.array([2.0, 1.0, 5.0])
    tv = np.array([0.3, -0.2, 0.1])
    v = np.array(velocity(p, tgt, CFG, obs))
    a = acceleration(p, tgt, tv, v, CFG, obs)
    h = 1e-6
    v2 = np.array(velocity(p + h * v, tgt + h * tv, CFG, obs))
    np.testing.assert_allclose(a, (v2 - v) / h, rtol=1e-4, atol=1e-6)


def test_guide_point_goes_around_an_obstacle_on_the_circle():
    obs = [((0.0, -5.0, 5.0), 1.0)]
    g = GuidedReference(CircleReference(), CFG, obs)
    dmin = min(math.dist(g.sample(k * 0.01)[0][:2], obs[0][0][:2]) for k in range(3000))
    assert dmin > 1.2  # keeps clear of the 1 m radius
    p_end = g.sample(30.0)[0]
    assert math.dist(p_end, CircleReference().sample(30.0)[0]) < 1.0  # and rejoins the reference
