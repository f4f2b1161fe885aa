"""
Unit tests of the sampled loop's bookkeeping: ofc_robot/sampled_loop.py and hold_correction.

The expected numbers come from outside the code under test: the jitter from a generator seeded
as documented, the held torque from the exact solution of the wheel dynamics (a matrix
exponential of the linear system), not from the formulas the code uses.
"""

import numpy as np
from ofc_robot.sampled import hold_correction
from ofc_robot.sampled_loop import newest_pose_stamps, PoseDelayLine, SampledLaw
from ofc_robot.scenario import load_scenario
import pytest
from scipy.linalg import expm

MS = 1_000_000  # [ns]


def test_delay_line_without_jitter_delivers_each_pose_at_its_stamp_plus_the_latency():
    line = PoseDelayLine(seed=0)
    line.add(0, (1.0, 2.0, 3.0), 0.0123456789, 0.0)
    line.add(10 * MS, (4.0, 5.0, 6.0), 0.0123456789, 0.0)
    due_first = 12_345_679  # the latency rounded to the nanosecond
    assert line.due(due_first - 1) == []
    assert line.newest is None
    assert line.due(due_first) == [(0, (1.0, 2.0, 3.0))]
    assert line.newest == (0, (1.0, 2.0, 3.0))
    assert line.due(due_first + 10 * MS) == [(10 * MS, (4.0, 5.0, 6.0))]
    assert line.due(10**12) == []


def test_delay_line_draws_one_uniform_jitter_per_pose_and_keeps_the_newest_stamp():
    jitter, latency, seed = 0.03, 0.01, 3
    draws = np.random.default_rng(seed).uniform(0.0, jitter, size=20)
    line = PoseDelayLine(seed)
    line.add(0, ('no draw',), latency, 0.0)  # a zero jitter takes nothing from the generator
    for index in range(20):
        line.add((index + 1) * 10 * MS, (index,), latency, jitter)
    expected = sorted([(10 * MS, 0, ('no draw',))] + [
        ((index + 1) * 10 * MS + 10 * MS + int(round(draw * 1e9)), (index + 1) * 10 * MS,
         (index,)) for index, draw in enumerate(draws)])
    arrived = line.due(expected[-1][0])
    assert arrived == [item[1:] for item in expected]
    stamps = [stamp for stamp, _ in arrived]
    assert stamps != sorted(stamps)  # this seed reorders poses, the case worth testing
    assert line.newest == (20 * 10 * MS, (19,))


def test_newest_pose_stamps_lag_by_the_latency_and_never_go_back():
    periods = [k * 10 * MS for k in range(30)]
    assert newest_pose_stamps(periods, 0.025, 0.0, 0) == [None] * 3 + periods[:-3]
    jittered = newest_pose_stamps(periods, 0.01, 0.03, 3)
    known = [stamp for stamp in jittered if stamp is not None]
    assert known == sorted(known) and known[-1] < periods[-1]


def make_law(scheme='midpoint', compensation=True, delay_ns=0, horizon_limit_ns=None):
    scenario = load_scenario('paper-1')
    return SampledLaw(scenario.make_observer(), scenario.controller_gains, scheme, 10 * MS,
                      compensation, delay_ns, horizon_limit_ns)


def test_the_hold_starts_when_the_torque_acts_within_the_horizon_limit():
    assert make_law(compensation=False, delay_ns=10 * MS).start_time(3 * MS, 20 * MS) == 3 * MS
    assert make_law(delay_ns=10 * MS).start_time(3 * MS, 20 * MS) == 30 * MS
    assert make_law(delay_ns=10 * MS, horizon_limit_ns=5 * MS).start_time(3 * MS, 20 * MS) \
        == 8 * MS


def test_the_law_keeps_the_torques_that_the_prediction_and_the_midpoint_scheme_need():
    law = make_law()
    for k in range(6):
        law.sent(k * 10 * MS, (float(k), 0.0))
    law.use_pose(35 * MS, (0.0, 0.0, 0.0), (0.0,) * 5)
    # The one acting at the stamp (30 ms), the later one and the two before the acting one.
    assert [start for start, _ in law.torques] == [10 * MS, 20 * MS, 30 * MS, 40 * MS,
                                                   50 * MS]
    law.use_pose(40 * MS, (0.0, 0.0, 0.0), (0.0,) * 5)
    assert [start for start, _ in law.torques] == [20 * MS, 30 * MS, 40 * MS, 50 * MS]
    # A resent torque replaces those from its start on.
    law.sent(40 * MS, (9.0, 9.0))
    assert law.torques[-1] == (40 * MS, (9.0, 9.0)) and len(law.torques) == 3


def wheel_speeds_after_hold(model, step, torque_polynomial=None, held=None):
    """
    Return the wheel speeds after ``step`` from rest under ``M omega' = tau - D omega``.

    Exactly, by the matrix exponential of the system with the torque's polynomial as states:
    ``torque_polynomial`` is ``(tau(0), tau'(0), tau''(0))``; ``held`` a constant torque.
    """
    p = model.params
    mass = np.array([[model.m11, model.m12], [model.m12, model.m11]])
    inverse = np.linalg.inv(mass)
    system = np.zeros((8, 8))
    system[0:2, 0:2] = -inverse @ np.diag([p.d11, p.d22])
    system[0:2, 2:4] = inverse
    system[2:4, 4:6] = np.eye(2)
    system[4:6, 6:8] = np.eye(2)
    start = np.zeros(8)
    if held is not None:
        start[2:4] = held
    else:
        start[2:8] = np.concatenate(torque_polynomial)
    return (expm(system * step) @ start)[0:2]


@pytest.mark.parametrize('history', ['two periods', 'one period'])
def test_hold_correction_makes_the_held_torque_end_at_the_continuous_wheel_speeds(history):
    """The corrected hold errs by O(dt^4), the midpoint value alone by O(dt^3)."""
    model = load_scenario('paper-1').make_model()
    value, slope, curvature = (np.array([3.0, -2.0]), np.array([40.0, 25.0]),
                               np.array([900.0, -600.0]))

    def torque(t):
        return tuple(value + slope * t + 0.5 * curvature * t * t)

    rates = (100.0, 200.0, 400.0)
    corrected, midpoint_only = [], []
    for rate in rates:
        step = 1.0 / rate
        step_ns = int(round(1e9 / rate))
        start_ns = 5 * step_ns
        # The torques of the previous holds, each the continuous torque at its middle.
        previous = [(start_ns - 2 * step_ns, torque(-1.5 * step)),
                    (start_ns - step_ns, torque(-0.5 * step))]
        if history == 'one period':
            previous = previous[1:]
        middle = torque(0.5 * step)
        exact = wheel_speeds_after_hold(model, step, (value, slope, curvature))
        held = hold_correction(middle, previous, start_ns, step_ns, model)
        corrected.append(np.abs(wheel_speeds_after_hold(model, step, held=held) - exact).max())
        midpoint_only.append(
            np.abs(wheel_speeds_after_hold(model, step, held=middle) - exact).max())
    order = -np.polyfit(np.log(rates), np.log(corrected), 1)[0]
    plain = -np.polyfit(np.log(rates), np.log(midpoint_only), 1)[0]
    assert plain == pytest.approx(3.0, abs=0.15), midpoint_only
    if history == 'two periods':
        assert order >= 3.8, corrected
        assert all(c < m / 10.0 for c, m in zip(corrected, midpoint_only))
    else:
        # Without the curvature only the damping's part is corrected: still O(dt^3), smaller.
        assert order == pytest.approx(3.0, abs=0.15), corrected
        assert all(c < m for c, m in zip(corrected, midpoint_only))


def test_hold_correction_needs_torques_one_period_apart():
    model = load_scenario('paper-1').make_model()
    tau = (1.0, 2.0)
    assert hold_correction(tau, [], 50 * MS, 10 * MS, model) == tau
    # The newest torque started 15 ms before, not one period: no rate can be taken from it.
    assert hold_correction(tau, [(35 * MS, (0.0, 0.0))], 50 * MS, 10 * MS, model) == tau
    one = hold_correction(tau, [(40 * MS, (0.0, 0.0))], 50 * MS, 10 * MS, model)
    gap = hold_correction(tau, [(20 * MS, (5.0, 5.0)), (40 * MS, (0.0, 0.0))], 50 * MS,
                          10 * MS, model)
    # A gap before the newest torque drops the curvature only, as with one torque.
    assert gap == one != tau
