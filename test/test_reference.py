"""Tests of the reference generators (2)."""

import logging
import math

import numpy as np
from ofc_robot.reference import (CallableProfile, ConstantTwist, ExpressionProfile,
                                 FigureEight, make_profile, TanhStop, VirtualRobot)
import pytest


def integrated(profile):
    """Return the same velocities without the closed form, so that (2) is integrated."""
    return CallableProfile(lambda t: profile.evaluate(t)[0], lambda t: profile.evaluate(t)[3],
                           lambda t: profile.evaluate(t)[1], lambda t: profile.evaluate(t)[2],
                           lambda t: profile.evaluate(t)[4], v_d_max=profile.v_d_max)


@pytest.mark.parametrize('profile', [TanhStop(0.5, 20.0), ConstantTwist(0.5, 0.0),
                                     ConstantTwist(0.4, 0.2), ConstantTwist(0.0, 0.2),
                                     ConstantTwist(0.4, -0.3)])
def test_closed_forms_match_the_integration_of_2(profile):
    start = (0.3, -0.2, 0.4)
    closed = VirtualRobot(profile, start)
    numeric = VirtualRobot(integrated(profile), start)
    for t in (0.0, 0.37, 5.0, 19.99, 25.0, 40.0):
        np.testing.assert_allclose(closed.pose(t), numeric.pose(t), atol=1e-9)


def test_tanh_stop_matches_the_paper():
    profile = TanhStop(0.5, 20.0)
    for t in (0.0, 10.0, 20.0, 21.5, 60.0):
        v, v_dot, v_ddot, w, w_dot = profile.evaluate(t)
        assert v == pytest.approx(0.5 * (math.tanh(20.0 - t) + 1.0))
        h = 1e-5
        assert v_dot == pytest.approx((profile.evaluate(t + h)[0] - profile.evaluate(t - h)[0])
                                      / (2 * h), abs=1e-8)
        assert v_ddot == pytest.approx((profile.evaluate(t + h)[1]
                                        - profile.evaluate(t - h)[1]) / (2 * h), abs=1e-7)
        assert (w, w_dot) == (0.0, 0.0)
    # It parks at x = t_s (the integral of the speed).
    assert VirtualRobot(profile).pose(200.0)[0] == pytest.approx(20.0, abs=1e-9)


def test_figure_eight_closes_after_one_period():
    robot = VirtualRobot(FigureEight(0.3, 40.0), (1.0, 2.0, 0.5))
    np.testing.assert_allclose(robot.pose(40.0), (1.0, 2.0, 0.5), atol=1e-9)
    np.testing.assert_allclose(robot.pose(80.0), (1.0, 2.0, 0.5), atol=1e-9)
    # Two lobes, one above the other: the far end is reached at half the period.
    path = np.array([robot.pose(t) for t in np.linspace(0.0, 40.0, 801)])
    assert np.ptp(path[:, 0]) > 2.0 and np.ptp(path[:, 1]) > 2.0


def test_pose_does_not_depend_on_query_order():
    forward = VirtualRobot(FigureEight(), (0, 0, 0))
    backward = VirtualRobot(FigureEight(), (0, 0, 0))
    times = [0.0, 0.4, 1.2345, 3.0, 7.5, 12.0]
    first = [forward.pose(t) for t in times]
    second = [backward.pose(t) for t in reversed(times)][::-1]
    assert first == second


def test_expression_profile_differentiates_symbolically():
    expression = ExpressionProfile('0.5*(tanh(20 - t) + 1)', '0.1*sin(0.5*t)')
    reference = TanhStop(0.5, 20.0)
    for t in (0.0, 19.0, 20.3, 33.0):
        values = expression.evaluate(t)
        np.testing.assert_allclose(values[0:3], reference.evaluate(t)[0:3], rtol=1e-12,
                                   atol=1e-15)
        np.testing.assert_allclose(values[3:5], (0.1 * math.sin(0.5 * t),
                                                 0.05 * math.cos(0.5 * t)), atol=1e-15)
    assert expression.v_d_max == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize('spec, match', [
    ({'type': 'expression', 'v_d': '__import__("os")', 'w_d': '0'}, 'unknown name'),
    ({'type': 'expression', 'v_d': 'foo(t)', 'w_d': '0'}, 'foo'),
    ({'type': 'expression', 'v_d': '1 +* t', 'w_d': '0'}, 'cannot parse'),
    ({'type': 'expression', 'v_d': 'log(t - 1)', 'w_d': '0'}, 'v_d'),
    ({'type': 'expression', 'w_d': '0'}, 'needs v_d'),
    ({'type': 'circle', 'speed': 1.0, 'radius': 0.0}, 'radius'),
    ({'type': 'circle', 'speed': 1.0, 'radus': 2.0}, 'radus'),
    ({'type': 'hyperloop'}, 'profile.type'),
    ({'speed': 1.0}, 'type'),
    ({'type': 'line', 'speed': math.nan}, 'v_d'),
])
def test_bad_profiles_are_rejected_with_a_reason(spec, match):
    with pytest.raises(ValueError, match=match):
        make_profile(spec)


def test_callable_profile_estimates_missing_derivatives_and_says_so(caplog):
    with caplog.at_level(logging.WARNING):
        profile = CallableProfile(lambda t: math.sin(t), lambda t: 0.2 * t, v_d_max=1.0)
    assert 'central differences' in caplog.text
    v, v_dot, v_ddot, w, w_dot = profile.evaluate(0.7)
    assert v_dot == pytest.approx(math.cos(0.7), abs=1e-7)
    assert v_ddot == pytest.approx(-math.sin(0.7), abs=1e-5)
    assert w_dot == pytest.approx(0.2, abs=1e-9)


def test_virtual_robot_rejects_bad_times_and_profiles():
    robot = VirtualRobot(ConstantTwist(0.1, 0.0))
    with pytest.raises(ValueError, match='t must be >= 0'):
        robot.pose(-1.0)
    with pytest.raises(ValueError, match='t must be finite'):
        robot.pose(math.nan)
    with pytest.raises(ValueError, match='initial_pose'):
        VirtualRobot(ConstantTwist(), (0.0, math.inf, 0.0))
    with pytest.raises(ValueError, match='VelocityProfile'):
        VirtualRobot(lambda t: 0.0)


class CountingProfile(FigureEight):
    """A figure-eight that counts its evaluations."""

    calls = 0

    def evaluate(self, t):
        """Count, then evaluate."""
        self.calls += 1
        return super().evaluate(t)


def solver_like_times(rng, duration, step=0.02):
    """Return times in the order an adaptive solver asks: forward, with steps back."""
    times, t = [], 0.0
    while t < duration:
        # Six stages across the step, then a rejected step now and then (a smaller retry).
        times += [t + step * s for s in (0.0, 0.2, 0.3, 0.8, 0.9, 1.0)]
        if rng.random() < 0.2:
            times += [t + 0.5 * step * s for s in (0.2, 0.5, 1.0)]
        t += step * rng.uniform(0.5, 1.5)
    return times


def test_solver_like_queries_walk_the_grid_once():
    """Going back a little (each solver step does) reuses the grid poses already walked."""
    profile = CountingProfile()
    robot = VirtualRobot(profile, (0.0, 0.0, 0.0))
    times = solver_like_times(np.random.default_rng(3), 20.0)
    poses = [robot.pose(t) for t in times]
    grid_points = 20.0 / robot.step
    # 4 evaluations per grid step once, 4 for each query's remainder step: before, every step
    # back re-walked up to a second of grid from the last checkpoint (25 times this).
    assert profile.calls <= 4 * (grid_points + 2 * len(times)) + 8
    # And the answers are the ones of a fresh robot asked in order.
    fresh = VirtualRobot(FigureEight(), (0.0, 0.0, 0.0))
    order = np.argsort(times, kind='stable')
    assert [fresh.pose(times[i]) for i in order] == [poses[i] for i in order]


def test_far_back_queries_restart_from_a_checkpoint_with_the_same_poses():
    robot = VirtualRobot(FigureEight(), (0.0, 0.0, 0.0))
    late = robot.pose(9.2345)
    early = robot.pose(1.5)  # outside the window of recent grid poses
    assert robot.pose(9.2345) == late
    assert VirtualRobot(FigureEight(), (0.0, 0.0, 0.0)).pose(1.5) == early


def test_expression_v_d_max_is_the_largest_on_the_grid():
    profile = ExpressionProfile('0.2*(1 + tanh(t - 5)) + 0.1*sin(t)', '0', horizon=20.0)
    grid = [i * 1e-3 for i in range(20001)]
    assert profile.v_d_max == pytest.approx(max(abs(profile.evaluate(t)[0]) for t in grid),
                                            rel=1e-12)
    assert ExpressionProfile('0.3', '0.1').v_d_max == 0.3
    with pytest.raises(ValueError, match='v_d is not finite at t=0.5'):
        ExpressionProfile('1/(t - 0.5)', '0', horizon=1.0)
