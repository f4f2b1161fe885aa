"""Tests of ofc_robot.planning: goals and paths planned into references that the law tracks."""

from dataclasses import replace
import math

import numpy as np
from numpy.testing import assert_allclose
from ofc_robot.cli import planned_requests
from ofc_robot.conditions import reference_torques, ReferenceGrid
from ofc_robot.controller import ControllerGains
from ofc_robot.model import RobotModel, RobotParameters
from ofc_robot.planning import (cross_track, GoalSchedule, PlannedReference, PlanningLimits,
                                RecoverySettings)
from ofc_robot.scenario import load_scenario, PoseEvent, Scenario
from ofc_robot.simulation import simulate_sampled
import pytest

MODEL = RobotModel(RobotParameters())
GAINS = ControllerGains()
LIMITS = PlanningLimits()
# Goals from (0, 0, 0): ahead, straight behind, purely beside, a U-turn on the spot, any
# heading.
GOALS = [(2.0, 0.5, 0.3), (-1.5, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, math.pi),
         (-2.0, 1.5, 2.5)]


def timeline(recovery=None, torque_limit=200.0, limits=LIMITS):
    """Return a fresh timeline at the origin."""
    return PlannedReference((0.0, 0.0, 0.0), replace(limits, torque_limit=torque_limit), GAINS,
                            MODEL, recovery)


def dense(reference, start, end, step=0.002):
    """Return the samples on a grid as an array with columns t, x, y, phi, v, w, a, j, w_dot."""
    times = np.arange(start, end, step)
    return times, np.array([reference.sample(t) for t in times])


def columns(rows):
    """Name the columns of ReferenceSample rows."""
    names = ('x', 'y', 'phi', 'v', 'w', 'a', 'j', 'w_dot')
    return {name: rows[:, i] for i, name in enumerate(names)}


@pytest.mark.parametrize('goal', GOALS)
def test_limits_hold_on_every_plan_sampled_densely(goal):
    reference = timeline()
    outcome = reference.goal(0.0, goal)
    assert outcome.accepted, outcome.reason
    _, rows = dense(reference, 0.0, outcome.duration + 0.5)
    c = columns(rows)
    slack = 1.0 + 1e-6
    assert np.abs(c['v']).max() <= LIMITS.max_speed * slack
    assert np.abs(c['a']).max() <= LIMITS.max_acceleration * slack
    assert np.abs(c['j']).max() <= LIMITS.max_jerk * slack
    assert np.abs(c['w']).max() <= LIMITS.max_yaw_rate * slack
    # kappa v^2 = w v.
    assert np.abs(c['w'] * c['v']).max() <= LIMITS.max_lateral_acceleration * slack


@pytest.mark.parametrize('goal', GOALS)
def test_v_d_is_c2_and_the_pose_integrates_2(goal):
    reference = timeline()
    outcome = reference.goal(0.0, goal)
    step = 1e-3
    t, rows = dense(reference, 0.0, outcome.duration + 0.2, step)
    c = columns(rows)
    # The derivatives given are those of v_d, and v_d_ddot is continuous (C2).
    assert_allclose(np.gradient(c['v'], step)[1:-1], c['a'][1:-1], atol=1e-4)
    assert_allclose(np.gradient(c['a'], step)[1:-1], c['j'][1:-1], atol=2e-3)
    assert np.abs(np.diff(c['j'])).max() < 0.02
    # The pose is (2) driven by v_d and w_d: x' = v cos(phi), y' = v sin(phi), phi' = w.
    assert_allclose(np.gradient(c['x'], step)[1:-1], (c['v'] * np.cos(c['phi']))[1:-1],
                    atol=1e-5)
    assert_allclose(np.gradient(c['y'], step)[1:-1], (c['v'] * np.sin(c['phi']))[1:-1],
                    atol=1e-5)
    assert_allclose(np.gradient(c['phi'], step)[1:-1], c['w'][1:-1], atol=1e-4)
    assert_allclose(np.gradient(c['w'], step)[1:-1], c['w_dot'][1:-1], atol=2e-3)


@pytest.mark.parametrize('goal', GOALS)
def test_plan_ends_at_rest_on_the_goal(goal):
    reference = timeline()
    outcome = reference.goal(0.0, goal)
    end = reference.sample(outcome.duration)
    after = reference.sample(outcome.duration + 10.0)
    for sample in (end, after):
        assert_allclose(sample[:2], goal[:2], atol=1e-9)
        assert abs(math.remainder(sample.phi_d - goal[2], 2.0 * math.pi)) < 1e-9
        assert_allclose(sample[3:], 0.0, atol=1e-12)
    assert reference.status(outcome.duration + 1.0).state == 'arrived'
    assert reference.status(0.5 * outcome.duration).state == 'tracking'


def test_reversing_where_shorter_and_cusps_keep_the_heading():
    reference = timeline()
    reference.goal(0.0, (-1.5, 0.0, 0.0))
    t, rows = dense(reference, 0.0, 10.0)
    c = columns(rows)
    assert c['v'].min() < -0.1 and c['v'].max() <= 0.0
    # Purely beside, without turning on the spot: a cusp (v_d changes sign through zero) with
    # a continuous heading.
    reference = timeline(limits=replace(LIMITS, allow_spin=False))
    outcome = reference.goal(0.0, (0.0, 1.0, 0.0))
    t, rows = dense(reference, 0.0, outcome.duration)
    c = columns(rows)
    assert c['v'].min() < -0.05 and c['v'].max() > 0.05
    assert np.abs(np.diff(c['phi'])).max() < 1e-2


def test_a_turn_on_the_spot_and_a_new_goal_mid_spin():
    reference = timeline()
    outcome = reference.goal(0.0, (0.0, 0.0, math.pi))
    assert outcome.accepted, outcome.reason
    t, rows = dense(reference, 0.0, outcome.duration + 0.5)
    c = columns(rows)
    assert_allclose(c['v'], 0.0, atol=0.0)
    assert_allclose(np.hypot(c['x'], c['y']), 0.0, atol=0.0)
    assert np.abs(c['w']).max() <= LIMITS.max_yaw_rate * (1 + 1e-9)
    assert np.abs(c['w_dot']).max() <= LIMITS.max_yaw_acceleration * (1 + 1e-6)
    assert abs(math.remainder(reference.sample(outcome.duration)[2] - math.pi, 2 * math.pi)) < 1e-9
    # A new goal while it turns: the spin stops within its limits first, continuously.
    switch = 0.4 * outcome.duration
    before = reference.sample(switch)
    assert abs(before.w_d) > 0.1
    replanned = reference.goal(switch, (1.0, 1.0, 0.0))
    assert replanned.accepted, replanned.reason
    after = reference.sample(switch)
    for name in ('x_d', 'y_d', 'phi_d', 'v_d', 'v_d_dot', 'w_d', 'w_d_dot'):
        assert abs(getattr(after, name) - getattr(before, name)) <= 1e-6, name
    t, rows = dense(reference, switch, switch + replanned.duration + 0.5)
    c = columns(rows)
    assert np.abs(np.diff(c['w'])).max() < 0.01
    assert_allclose(reference.sample(switch + replanned.duration)[:3], (1.0, 1.0, 0.0),
                    atol=1e-9)
    # And a cancel mid-spin stops the turn within the limits.
    reference = timeline()
    reference.goal(0.0, (0.0, 0.0, math.pi))
    stop = reference.cancel(switch)
    assert stop.accepted, stop.reason
    t, rows = dense(reference, switch, switch + stop.duration + 0.5)
    c = columns(rows)
    assert np.abs(c['w_dot']).max() <= LIMITS.max_yaw_acceleration * (1 + 1e-6)
    assert_allclose(reference.sample(switch + stop.duration)[3:], 0.0, atol=1e-12)


@pytest.mark.parametrize('goal', GOALS)
def test_geometry_is_curvature_continuous(goal):
    reference = timeline()
    outcome = reference.goal(0.0, goal)
    t, rows = dense(reference, 0.0, outcome.duration, 1e-3)
    c = columns(rows)
    moving = np.abs(c['v']) > 0.02
    kappa = np.where(moving, c['w'] / np.where(moving, c['v'], 1.0), np.nan)
    # Between consecutive moving samples the curvature changes by little (no jump: G2).
    both = moving[1:] & moving[:-1]
    if both.any():  # a turn on the spot has no curvature
        assert np.nanmax(np.abs(np.diff(kappa))[both]) < 0.05
    assert np.abs(np.diff(c['x'])).max() < 1e-3 and np.abs(np.diff(c['y'])).max() < 1e-3


@pytest.mark.parametrize('switch', [1.0, 2.5, 4.0])
def test_a_new_goal_mid_motion_is_continuous(switch):
    reference = timeline()
    reference.goal(0.0, (3.0, 1.0, 0.5))
    before = reference.sample(switch)
    outcome = reference.goal(switch, (-1.0, 2.0, 2.0))
    assert outcome.accepted, outcome.reason
    after = reference.sample(switch)
    assert abs(before.v_d) > 0.05
    # Septic segments match the curvature rate too: w_d_dot and v_d_ddot do not jump either.
    for name in ('x_d', 'y_d', 'phi_d', 'v_d', 'v_d_dot', 'w_d', 'v_d_ddot', 'w_d_dot'):
        assert abs(getattr(after, name) - getattr(before, name)) <= 1e-6, name
    # And it ends at rest on the new goal.
    end = reference.sample(switch + outcome.duration)
    assert_allclose(end[:3], (-1.0, 2.0, 2.0), atol=1e-9)
    assert_allclose(end[3:], 0.0, atol=1e-12)


def test_torque_check_slows_an_infeasible_plan_down():
    goal = (3.0, 0.0, 0.0)
    fast = timeline()
    outcome = fast.goal(0.0, goal)
    peak = peak_torque(fast, outcome.duration)
    slow = timeline(torque_limit=0.8 * peak)
    slowed = slow.goal(0.0, goal)
    assert slowed.accepted and slowed.slowdown < 1.0, slowed
    assert 'torque' in slowed.reason
    assert slow.status(0.0).slowdown == slowed.slowdown
    assert slowed.duration > outcome.duration
    assert peak_torque(slow, slowed.duration) <= 0.8 * peak


def peak_torque(reference, duration):
    """Return the largest wheel torque that the reference alone needs."""
    times, rows = dense(reference, 0.0, duration, 0.005)
    c = columns(rows)
    grid = ReferenceGrid(times, c['v'], c['a'], c['j'], c['w'], c['w_dot'], 1.0)
    return float(np.abs(reference_torques(MODEL, grid)).max())


@pytest.mark.parametrize('request_, reason', [
    (('goal', (math.nan, 0.0, 0.0)), 'finite'),
    (('goal', (80.0, 0.0, 0.0)), 'max_goal_distance'),
    (('path', [(1.0, 1.0)]), 'at least two'),
    (('path', [(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (2.0, 0.0)]), 'repeats'),
    (('path', [(0.0, 0.0), (1.0, math.inf)]), 'finite'),
    (('time', 0.5), 'not before'),
])
def test_bad_requests_are_refused_and_change_nothing(request_, reason):
    reference = timeline()
    reference.goal(1.0, (2.0, 1.0, 1.0))
    times = np.linspace(0.0, 20.0, 41)
    before = [reference.sample(t) for t in times]
    kind, target = request_
    if kind == 'goal':
        outcome = reference.goal(2.0, target)
    elif kind == 'path':
        outcome = reference.follow(2.0, target)
    else:
        outcome = reference.goal(target, (1.0, 1.0, 0.0))
    assert not outcome.accepted
    assert reason in outcome.reason
    assert reference.status(3.0).last_refusal == outcome.reason
    assert [reference.sample(t) for t in times] == before


def test_gains_that_break_the_k_bound_are_refused():
    with pytest.raises(ValueError, match='k\\*'):
        PlannedReference((0.0, 0.0, 0.0), PlanningLimits(max_speed=2.0), GAINS, MODEL)


def test_before_the_first_goal_it_holds_the_initial_pose():
    reference = PlannedReference((1.0, -2.0, 0.5), LIMITS, GAINS, MODEL)
    assert reference.sample(7.0) == (1.0, -2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert reference.status(7.0).state == 'idle'


def test_recovery_replans_back_to_the_goal_from_the_measured_pose():
    recovery = RecoverySettings(enabled=True, position_threshold=0.05,
                                yaw_threshold=math.radians(5.0), settle_time=1.0)
    reference = timeline(recovery)
    goal = (1.0, 0.5, 0.0)
    duration = reference.goal(0.0, goal).duration
    # Within the thresholds, or before the plan has settled: nothing.
    assert reference.observe(duration + 2.0, (1.03, 0.5, 0.05)) is None
    assert reference.observe(duration + 0.5, (1.0, 1.5, 0.0)) is None
    pushed = (1.0, 1.7, 0.1)
    outcome = reference.observe(duration + 3.0, pushed)
    assert outcome.accepted, outcome
    start = reference.sample(duration + 3.0)
    assert_allclose(start[:3], pushed, atol=1e-12)
    assert_allclose(start[3:], 0.0, atol=1e-12)
    end = reference.sample(duration + 3.0 + outcome.duration)
    assert_allclose(end[:3], goal, atol=1e-9)
    # Off: pure regulation.
    off = timeline(RecoverySettings(enabled=False))
    off.goal(0.0, goal)
    assert off.observe(duration + 3.0, pushed) is None


def test_cancel_stops_smoothly_within_the_limits():
    reference = timeline()
    planned = reference.goal(0.0, (4.0, 0.0, 0.0)).duration
    before = reference.sample(3.0)
    outcome = reference.cancel(3.0)
    assert outcome.accepted, outcome
    after = reference.sample(3.0)
    for name in ('x_d', 'y_d', 'phi_d', 'v_d', 'v_d_dot', 'w_d'):
        assert abs(getattr(after, name) - getattr(before, name)) <= 1e-6, name
    assert 3.0 + outcome.duration < planned
    t, rows = dense(reference, 3.0, 3.0 + outcome.duration + 1.0)
    c = columns(rows)
    assert np.abs(c['a']).max() <= LIMITS.max_acceleration * (1 + 1e-6)
    assert np.abs(c['j']).max() <= LIMITS.max_jerk * (1 + 1e-6)
    assert_allclose(reference.sample(3.0 + outcome.duration)[3:], 0.0, atol=1e-12)
    assert reference.status(3.0 + outcome.duration + 1.0).state == 'cancelled'


def jagged_path():
    """Return a grid planner's path: 5 cm cells, a staircase and two 90-degree corners."""
    points, x, y = [(0.0, 0.0)], 0.0, 0.0
    for dx, dy, count in ((0.05, 0.0, 20), (None, None, 12), (0.0, 0.05, 20),
                          (-0.05, 0.0, 20)):
        for _ in range(count):
            if dx is None:
                x += 0.05
                points.append((x, y))
                y += 0.05
            else:
                x, y = x + dx, y + dy
            points.append((x, y))
    return np.array(points)


def test_a_jagged_grid_path_is_followed_near_its_points():
    path = jagged_path()
    reference = timeline()
    outcome = reference.follow(0.0, [tuple(p) for p in path[:-1]] + [(*path[-1], math.pi)])
    assert outcome.accepted, outcome.reason
    t, rows = dense(reference, 0.0, outcome.duration, 0.01)
    c = columns(rows)
    assert cross_track(path, np.column_stack([c['x'], c['y']])).max() < 0.05
    assert_allclose(reference.sample(outcome.duration)[:3], (*path[-1], math.pi), atol=1e-9)
    slack = 1.0 + 1e-6
    for name, limit in (('a', LIMITS.max_acceleration), ('j', LIMITS.max_jerk),
                        ('w', LIMITS.max_yaw_rate), ('w_dot', LIMITS.max_yaw_acceleration)):
        assert np.abs(c[name]).max() <= limit * slack, name
    assert np.abs(c['w'] * c['v']).max() <= LIMITS.max_lateral_acceleration * slack


@pytest.mark.parametrize('offset', [170.0, 180.0, -170.0])
def test_a_path_that_leaves_behind_the_robot_turns_on_the_spot_first(offset):
    # A 2 m path with one 90-degree corner, its first leg nearly behind the robot: the join
    # alone turned nearly around at its curvature's cap (a 1558 s plan, 20 s to check) or
    # found no plan (180 degrees).
    path = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    reference = PlannedReference((0.0, 0.0, math.radians(offset)), LIMITS, GAINS, MODEL)
    outcome = reference.follow(0.0, path)
    assert outcome.accepted, outcome.reason
    assert outcome.duration < 20.0
    t, rows = dense(reference, 0.0, outcome.duration, 0.01)
    c = columns(rows)
    assert cross_track(np.array(path), np.column_stack([c['x'], c['y']])).max() < 0.05
    slack = 1.0 + 1e-6
    for name, limit in (('v', LIMITS.max_speed), ('a', LIMITS.max_acceleration),
                        ('j', LIMITS.max_jerk), ('w', LIMITS.max_yaw_rate),
                        ('w_dot', LIMITS.max_yaw_acceleration)):
        assert np.abs(c[name]).max() <= limit * slack, name
    # It turns at rest onto the first leg (+x), then drives.
    turning = np.abs(c['w']) > 1e-6
    assert np.all(np.abs(c['v'][turning & (t < 2.0)]) < 1e-9)
    assert reference.sample(outcome.duration)[:2] == pytest.approx((1.0, 1.0), abs=1e-9)


def test_same_calls_give_the_same_samples_in_any_order_of_the_queries():
    schedule = GoalSchedule(goals=((0.5, (2.0, 1.0, 1.0)), (3.0, (-1.0, 0.0, 3.0))))
    first = schedule.timeline((0.0, 0.0, 0.0), LIMITS, GAINS, MODEL)
    second = schedule.timeline((0.0, 0.0, 0.0), LIMITS, GAINS, MODEL)
    times = np.linspace(0.0, 15.0, 61)
    forward = [first.sample(t) for t in times]
    backward = [second.sample(t) for t in times[::-1]][::-1]
    assert forward == backward


def test_scenario_files_parse_and_bad_fields_are_named():
    scenario = load_scenario('goals')
    assert scenario.profile['type'] == 'goals'
    assert load_scenario('path').make_reference().sample(30.0).v_d == 0.0
    with pytest.raises(ValueError, match='unknown'):
        Scenario(profile={'type': 'goals', 'goal': {}}).make_reference()
    with pytest.raises(ValueError, match='max_speed'):
        PlanningLimits.from_mapping({'max_speed': -1.0})
    with pytest.raises(ValueError, match='unknown planning limit'):
        PlanningLimits.from_mapping({'max_sped': 1.0})
    assert scenario.planning == PlanningLimits(path_tolerance=0.04)
    assert scenario.recovery.enabled


def goal_scenario(start, goal, duration):
    """Return a scenario: the robot and the reference at ``start``, a goal at t = 0."""
    return Scenario(name='goal', initial_pose=start, reference_pose=start, duration=duration,
                    profile={'type': 'goals', 'goals': {'time': [0.0], 'x': [goal[0]],
                                                        'y': [goal[1]], 'yaw': [goal[2]]}})


@pytest.mark.parametrize('start', [(1.5, 0.0, 0.0), (0.0, -0.8, 0.0)])
def test_closed_loop_arrives_on_the_goal(start):
    goal = (0.0, 0.0, 0.0)
    probe = goal_scenario(start, goal, 1.0).make_reference()
    duration = probe.timeline.goal(0.0, goal).duration
    result = simulate_sampled(goal_scenario(start, goal, duration + 5.0))
    c = result.columns
    assert_allclose((c['x'][-1], c['y'][-1]), goal[:2], atol=0.01)
    assert abs(c['phi'][-1] - goal[2]) < 0.01
    assert np.abs(np.column_stack([c['tau_1'], c['tau_2']])).max() <= 200.0


@pytest.mark.parametrize('enabled', [True, False])
def test_closed_loop_recovers_a_push_at_rest_only_when_enabled(enabled):
    # At rest on the start pose (no goal), pushed 0.3 m sideways at t = 1 s.
    base = Scenario(name='push', duration=1.0, profile={'type': 'parking'})
    recovery = RecoverySettings(enabled=enabled, settle_time=0.5)
    probe = base.with_changes(recovery=RecoverySettings(enabled=True, settle_time=0.5))
    reference = probe.make_reference()
    outcome = reference.observe(1.0, (0.0, 0.3, 0.0))
    assert outcome.accepted, outcome.reason
    scenario = base.with_changes(duration=1.0 + outcome.duration + 3.0, recovery=recovery,
                                 events=(PoseEvent(1.0, 'y', 0.3),))
    c = simulate_sampled(scenario).columns
    distance = math.hypot(c['x'][-1], c['y'][-1])
    if enabled:
        assert distance < 0.01 and abs(c['phi'][-1]) < 0.01
    else:
        assert distance > 0.1  # the paper's regulation: slow


def test_ofc_sim_lists_each_scheduled_request_with_its_plan_or_refusal():
    scenario = Scenario(profile={'type': 'goals', 'goals': {
        'time': [0.0, 1.0], 'x': [1.0, 80.0], 'y': [0.0, 0.0], 'yaw': [0.0, 0.0]}})
    lines = planned_requests(scenario, 5.0)
    assert len(lines) == 2
    assert lines[0].startswith('  goal at 0 s: accepted, goal to (1, 0, 0)')
    assert 'goal at 1 s: goal refused' in lines[1] and 'max_goal_distance' in lines[1]
    assert planned_requests(Scenario(), 5.0) == []


def test_replaying_the_history_rebuilds_the_same_timeline():
    recovery = RecoverySettings(enabled=True, settle_time=0.5)
    original = timeline(recovery)
    first = original.goal(0.0, (2.0, 1.0, 1.0))
    original.goal(2.0, (-1.0, 0.5, 3.0))
    rest = 2.0 + original.status(2.0).time_to_arrival
    assert original.observe(rest + 1.0, (-0.7, 0.2, 3.1)).accepted
    original.follow(rest + 3.0, [(0.0, 1.0), (1.0, 1.0), (1.0, 0.0)])
    original.cancel(rest + 5.0)
    assert first.accepted and [kind for _, kind, _ in original.history] == [
        'goal', 'goal', 'recovery', 'path', 'cancel']
    rebuilt = timeline(recovery)
    assert all(outcome.accepted for outcome in rebuilt.replay(original.history))
    times = np.linspace(0.0, rest + 30.0, 301)
    assert [rebuilt.sample(t) for t in times] == [original.sample(t) for t in times]
    with pytest.raises(ValueError, match='unknown request kind'):
        rebuilt.replay([(50.0, 'teleport', None)])


def test_cross_track_is_the_distance_to_the_nearest_edge():
    polyline = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    points = [(0.5, 0.2), (2.0, 0.5), (1.5, -1.0), (-1.0, 0.0), (1.0, 0.5)]
    assert_allclose(cross_track(polyline, points), [0.2, 1.0, math.hypot(0.5, 1.0), 1.0, 0.0],
                    atol=1e-15)


@pytest.mark.parametrize('delay', [0.0, 0.005])
def test_a_cancel_at_or_just_after_a_plans_start_is_a_stop_never_refused(delay):
    """At the first instant the stop is to hold; 5 ms on, a short stop (no excitation check)."""
    reference = timeline()
    reference.goal(1.0, (2.0, 0.5, 0.3))
    outcome = reference.cancel(1.0 + delay)
    assert outcome.accepted, outcome
    assert outcome.duration <= 0.01
    _, rows = dense(reference, 1.0 + delay + outcome.duration, 3.0, step=0.01)
    assert_allclose(rows[:, 3:], 0.0, atol=1e-9)
    assert np.ptp(rows[:, :3], axis=0).max() <= 1e-12
    assert reference.status(3.0).state == 'cancelled'


def test_a_path_sent_while_reversing_is_refused_for_that_reason():
    reference = timeline()
    reference.goal(0.0, (-1.5, 0.0, 0.0))
    assert reference.sample(2.0).v_d < -0.05
    outcome = reference.follow(2.0, [(0.0, 0.0), (1.0, 0.0)])
    assert not outcome.accepted
    assert 'driving backwards' in outcome.reason, outcome.reason


def assert_within_limits(c, limits=LIMITS):
    """Assert the columns of dense samples keep every limit (slack 1e-6)."""
    slack = 1.0 + 1e-6
    for name, limit in (('v', limits.max_speed), ('a', limits.max_acceleration),
                        ('j', limits.max_jerk), ('w', limits.max_yaw_rate)):
        assert np.abs(c[name]).max() <= limit * slack, name
    assert np.abs(c['w'] * c['v']).max() <= limits.max_lateral_acceleration * slack


@pytest.mark.parametrize('when', [0.855, 0.9, 0.93, 1.2])
def test_a_cancel_near_peak_acceleration_brakes_at_once(when):
    # The start accelerating at 0.99 of the limit or more, its jerk still raising it: a phase
    # held to the start's own acceleration was never feasible, and the cancel fell back on
    # the plan's own stop 10 m on, after 21 s.
    reference = timeline()
    reference.goal(0.0, (10.0, 0.0, 0.0))
    outcome = reference.cancel(when)
    assert outcome.accepted, outcome
    assert outcome.duration < 3.0, outcome.reason
    assert reference.status(when).goal[0] < 1.5
    _, rows = dense(reference, when, when + outcome.duration + 0.5)
    c = columns(rows)
    assert_within_limits(c)
    assert c['v'].min() >= -1e-9
    assert_allclose(rows[-1, 3:], 0.0, atol=1e-12)


@pytest.mark.parametrize('when', [0.9, 20.9])
def test_a_goal_near_peak_acceleration_or_deceleration_is_planned(when):
    reference = timeline()
    reference.goal(0.0, (10.0, 0.0, 0.0))
    outcome = reference.goal(when, (6.0, 1.0, 0.0))
    assert outcome.accepted, outcome.reason
    _, rows = dense(reference, when, when + outcome.duration + 0.5, step=0.005)
    assert_within_limits(columns(rows))


def test_path_simplification_keeps_an_out_and_back_leg():
    # Ramer-Douglas-Peucker measured to the infinite line: (2, 0) lay on the line from the
    # start to (1, 0.02), and the plan drove 1 m and turned, never reaching it.
    path = [(0.5, 0.0), (2.0, 0.0), (2.0, 0.02), (1.0, 0.02)]
    reference = timeline()
    outcome = reference.follow(0.0, path)
    assert outcome.accepted, outcome.reason
    t, rows = dense(reference, 0.0, outcome.duration, 0.01)
    c = columns(rows)
    assert c['x'].max() >= 2.0 - LIMITS.path_tolerance
    polyline = np.array([(0.0, 0.0)] + path)
    assert cross_track(polyline, np.column_stack([c['x'], c['y']])).max() <= 0.05
    assert_within_limits(c)


def test_a_u_turn_in_a_path_is_a_stop_and_turn_on_the_spot():
    path = [(1.0, 0.0), (1.0, 1.0), (1.0, 0.0), (2.0, 0.0)]
    reference = timeline()
    outcome = reference.follow(0.0, path)
    assert outcome.accepted, outcome.reason
    t, rows = dense(reference, 0.0, outcome.duration, 0.01)
    c = columns(rows)
    positions = np.column_stack([c['x'], c['y']])
    assert np.hypot(*(positions - (1.0, 1.0)).T).min() <= LIMITS.path_tolerance
    assert cross_track(np.array([(0.0, 0.0)] + path), positions).max() <= 0.05
    assert_within_limits(c)
    assert_allclose(reference.sample(outcome.duration)[:3], (2.0, 0.0, 0.0), atol=1e-9)
    # Without turns on the spot it is refused, and the reason says why.
    no_spin = timeline(limits=replace(LIMITS, allow_spin=False))
    refused = no_spin.follow(0.0, path)
    assert not refused.accepted
    assert 'turns back' in refused.reason and 'allow_spin' in refused.reason, refused.reason


def test_a_goal_slowed_for_the_torque_check_from_a_moving_reference_is_still_planned():
    # The retry's scaled limits put the cruising start above their caps, not above the robot's.
    reference = timeline(torque_limit=40.0)
    assert reference.goal(0.0, (10.0, 0.0, 0.0)).accepted
    outcome = reference.goal(8.0, (6.0, 2.0, 1.5))
    assert outcome.accepted and outcome.slowdown < 1.0, outcome.reason
    _, rows = dense(reference, 8.0, 8.0 + outcome.duration + 0.5)
    c = columns(rows)
    slack = 1.02 + 1e-6  # the caps' own check allows 2 %
    assert np.abs(c['w']).max() <= LIMITS.max_yaw_rate * slack
    assert np.abs(c['w'] * c['v']).max() <= LIMITS.max_lateral_acceleration * slack


def test_a_goal_out_of_reach_from_rest_without_turns_on_the_spot_says_why():
    # At rest the reason was "too fast to stop before the target?".
    no_spin = timeline(limits=replace(LIMITS, allow_spin=False))
    refused = no_spin.goal(0.0, (0.0, 0.0, math.pi))
    assert not refused.accepted
    assert 'from rest' in refused.reason and 'allow_spin is false' in refused.reason
    assert 'too fast' not in refused.reason, refused.reason


@pytest.mark.parametrize('behind', [0.06, 0.5])
def test_a_path_from_behind_a_moving_reference_is_joined_where_the_plan_starts(behind):
    # A planner's path starts at the robot, in real time replan_lead behind the switch: driven
    # from its first point it went back, and a path is driven forwards, so it was refused.
    def follow(back):
        reference = timeline()
        reference.goal(0.0, (6.0, 0.0, 0.0))
        x = reference.sample(3.0).x_d
        path = [(x - back, 0.0), (x + 2.0, 0.0), (x + 2.0, 1.5)]
        return reference, path, reference.follow(3.0, path)

    reference, path, outcome = follow(behind)
    assert outcome.accepted, outcome.reason
    assert_allclose(outcome.duration, follow(0.0)[2].duration, rtol=1e-12)
    _, rows = dense(reference, 3.0, 3.0 + outcome.duration + 0.5, step=0.01)
    c = columns(rows)
    assert c['v'].min() >= -1e-9  # never backwards
    assert cross_track(path, rows[:, :2]).max() <= LIMITS.path_tolerance + 1e-6


@pytest.mark.parametrize('behind', [0.03, 0.06, 0.3])
def test_a_path_from_a_little_behind_the_reference_at_rest_is_driven_forwards(behind):
    # From 6 cm behind it turned around, drove back and turned again: 17.3 s instead of 5.9.
    reference = timeline()
    outcome = reference.follow(0.0, [(-behind, 0.0), (2.0, 0.0)])
    assert outcome.accepted, outcome.reason
    _, rows = dense(reference, 0.0, outcome.duration + 0.5, step=0.01)
    c = columns(rows)
    assert c['v'].min() >= -1e-9 and np.abs(c['w']).max() <= 1e-9
    assert_allclose(outcome.duration, timeline().follow(0.0, [(0.0, 0.0), (2.0, 0.0)]).duration,
                    rtol=1e-12)


def test_a_path_that_comes_back_near_its_start_is_not_cut_short():
    # Only its leading stretch is searched for the join: the last leg ends 5 mm from the
    # reference, nearer than the first (2 cm beside it), and the whole loop is driven.
    reference = timeline()
    path = [(-0.5, 0.02), (2.0, 0.02), (2.0, 2.0), (0.0, 2.0), (0.0, 0.005)]
    outcome = reference.follow(0.0, path)
    assert outcome.accepted, outcome.reason
    _, rows = dense(reference, 0.0, outcome.duration + 0.5, step=0.01)
    # Out to x = 2 and up to y = 2, the corners blended within path_tolerance of the path.
    assert rows[:, 0].max() >= 2.0 - LIMITS.path_tolerance
    assert rows[:, 1].max() >= 2.0 - LIMITS.path_tolerance
    assert cross_track(path, rows[:, :2]).max() <= LIMITS.path_tolerance + 1e-6
    assert_allclose(rows[-1, :2], (0.0, 0.005), atol=1e-9)


@pytest.mark.parametrize('path', [
    [(3.0, 0.0), (0.0, 0.0), (0.0, 3.0)],  # starts ahead, comes back through the reference
    [(3.0, 0.0), (-3.0, 0.0), (-3.0, 2.0)],
    [(-0.5, 0.0), (-2.0, 0.0), (-2.0, 1.0)],  # starts behind, runs away from the heading
])
def test_a_path_that_does_not_run_on_from_behind_the_reference_is_driven_from_its_start(path):
    # Only a path from behind the reference, along its heading, is joined on its way: these
    # are driven as given, their first leg included.
    reference = timeline()
    outcome = reference.follow(0.0, path)
    assert outcome.accepted, outcome.reason
    _, rows = dense(reference, 0.0, outcome.duration + 0.5, step=0.01)
    assert np.hypot(rows[:, 0] - path[0][0], rows[:, 1] - path[0][1]).min() <= \
        LIMITS.path_tolerance
