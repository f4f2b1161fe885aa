"""
The batch simulator with the adaptation extension and the plant's disturbance (issue 18).

Each run of a batch must be ``simulate_sampled`` of its scenario and plant to round-off
(test/test_batch.py says why round-off is the only difference), ``theta_hat`` included: with
``adaptation.method`` ``regressor`` and ``disturbance-observer``, on mismatched plants, under
a slope and Coulomb friction, in both schemes, with latency that splits the runs into groups.
"""

from dataclasses import replace
import math

import numpy as np
from ofc_robot.adaptation import AdaptationSettings, ESTIMATE_NAMES
from ofc_robot.batch import BatchRun, simulate_batch
from ofc_robot.disturbance import PlantDisturbance
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_sampled, TRAJECTORY_COLUMNS
import pytest

RATE_HZ = 100.0
DURATION = 2.0  # [s]: the estimates move from 0.5 s (start_delay) on
TOLERANCE = {'rtol': 1e-10, 'atol': 1e-10}
# The cases: a 5-degree slope and 2 N m of Coulomb friction per wheel.
SLOPE_AND_COULOMB = PlantDisturbance(slope_angle=math.radians(5.0), coulomb_torque=(2.0, 2.0))
# Columns compared: v and w are the plant's true velocities in the batch, the nominal model's
# in simulate_sampled given plant_robot= (compared through omega_1 and omega_2).
COMPARED = [name for name in TRAJECTORY_COLUMNS[1:] if name not in ('v', 'w')]


def adaptive(method='regressor', **changes):
    """Return paper-1 with the extension ``method`` (estimates from 0.5 s on) and changes."""
    settings = AdaptationSettings(method=method, start_delay=0.5)
    return load_scenario('paper-1').with_changes(adaptation=settings, **changes)


def mismatched_plants(scenario):
    """Return three plants: two 10-20 % off the scenario's robot, and the robot itself."""
    robot = scenario.robot
    return [replace(robot, d11=1.2 * robot.d11, d22=0.8 * robot.d22, m_c=1.1 * robot.m_c),
            replace(robot, d11=0.85 * robot.d11, d22=1.15 * robot.d22, I_c=0.9 * robot.I_c),
            None]


def assert_batch_is_simulate_sampled(runs, scheme=None):
    """Run ``runs`` as one batch and each alone; compare every column and estimate."""
    estimates = ESTIMATE_NAMES if runs[0].scenario.adaptation.enabled else ()
    batch = simulate_batch(runs, rate_hz=RATE_HZ, duration=DURATION, scheme=scheme,
                           record=TRAJECTORY_COLUMNS + estimates)
    for index, run in enumerate(runs):
        alone = simulate_sampled(run.scenario, RATE_HZ, duration=DURATION, scheme=scheme,
                                 plant_robot=run.plant_robot)
        together = batch.run(index)
        for name in COMPARED:
            np.testing.assert_allclose(together.columns[name], alone.columns[name],
                                       err_msg=f'run {index} column {name}', **TOLERANCE)
        for name in estimates:
            np.testing.assert_allclose(together.estimates[name], alone.estimates[name],
                                       err_msg=f'run {index} estimate {name}', **TOLERANCE)
    return batch


@pytest.mark.parametrize('method, scheme', [('regressor', 'midpoint'), ('regressor', 'zoh'),
                                            ('disturbance-observer', 'midpoint')])
def test_adaptive_runs_of_a_batch_are_simulate_sampled(method, scheme):
    scenario = adaptive(method)
    runs = [BatchRun(scenario, plant_robot=plant) for plant in mismatched_plants(scenario)]
    batch = assert_batch_is_simulate_sampled(runs, scheme)
    # The estimates moved: a batch that ignored the extension could not have matched.
    moved = batch.columns['bias_1'][:, -1]
    assert (np.abs(moved) > 1e-3).all(), moved
    if method == 'regressor':
        assert (np.abs(batch.columns['d11'][:2, -1] - scenario.robot.d11) > 1e-3).all()
    else:
        np.testing.assert_array_equal(batch.columns['d11'], scenario.robot.d11)


@pytest.mark.parametrize('method', ['off', 'regressor'])
def test_a_slope_and_coulomb_friction_in_a_batch_are_simulate_sampled(method):
    scenario = adaptive(method, disturbance=SLOPE_AND_COULOMB)
    runs = [BatchRun(scenario, plant_robot=plant) for plant in mismatched_plants(scenario)]
    batch = assert_batch_is_simulate_sampled(runs)
    # The disturbance acts: without it the plant moves otherwise.
    calm = simulate_batch([BatchRun(scenario.with_changes(disturbance=PlantDisturbance()),
                                    plant_robot=plant) for plant in mismatched_plants(scenario)],
                          rate_hz=RATE_HZ, duration=DURATION, record=('omega_1',))
    assert np.abs(calm.columns['omega_1'][:, -1] - batch.columns['omega_1'][:, -1]).min() > 1e-3


def test_adaptive_runs_with_their_own_latency_are_simulate_sampled():
    """Latency and jitter per run split the runs into groups; the start delay is per stamp."""
    scenario = adaptive(computation_delay=True)
    runs = [BatchRun(scenario.with_changes(pose_latency=latency, pose_latency_jitter=jitter,
                                           latency_seed=seed), plant_robot=plant)
            for (latency, jitter, seed), plant in zip(
                [(0.0, 0.0, 0), (0.013, 0.0, 0), (0.004, 0.02, 7)], mismatched_plants(scenario))]
    assert_batch_is_simulate_sampled(runs)


def test_the_extension_off_leaves_the_batch_bit_for_bit():
    scenario = load_scenario('paper-1')
    plant = mismatched_plants(scenario)[0]
    paper = simulate_batch([BatchRun(scenario, plant_robot=plant)], rate_hz=RATE_HZ,
                           duration=DURATION)
    off = simulate_batch([BatchRun(scenario.with_changes(
        adaptation=AdaptationSettings(method='off', damping_rate=5.0)), plant_robot=plant)],
        rate_hz=RATE_HZ, duration=DURATION)
    for name in TRAJECTORY_COLUMNS[1:]:
        np.testing.assert_array_equal(off.columns[name], paper.columns[name])


def diverging_runs(method='regressor'):
    """Return three adaptive runs of which the second overflows in its first plant step."""
    base = adaptive(method, duration=0.1)
    return [base, base.with_changes(initial_wheel_speeds=(1e160, -1e160)), base]


def test_a_non_finite_adaptive_run_raises_or_is_flagged():
    runs = diverging_runs()
    with pytest.raises(ValueError, match=r'run 1 \(paper-1\): .* is not finite'):
        simulate_batch(runs, rate_hz=RATE_HZ)
    batch = simulate_batch(runs, rate_hz=RATE_HZ, on_non_finite='flag',
                           record=('err_norm',) + ESTIMATE_NAMES)
    assert list(batch.failures) == [1]
    assert np.isnan(batch.columns['d11'][1, 1:]).all()
    good = simulate_batch([runs[0]], rate_hz=RATE_HZ, record=('err_norm',) + ESTIMATE_NAMES)
    for index in (0, 2):
        for name in ('err_norm',) + ESTIMATE_NAMES:
            np.testing.assert_array_equal(batch.columns[name][index], good.columns[name][0])


def nan_in_the_estimate_rate(monkeypatch, estimate):
    """Make the batch's rate of ``ESTIMATE_NAMES[estimate]`` NaN for run 1 of three."""
    # The batch steps theta_hat with the extension's updated_estimate, which reads the rate.
    from ofc_robot import adaptation as adaptation_module
    original = adaptation_module.adaptation_rate

    def broken(observer, settings, x_hat, eta, xp):
        rate = list(original(observer, settings, x_hat, eta, xp))
        rate[estimate] = rate[estimate] * np.array([1.0, math.nan, 1.0])
        return tuple(rate)

    monkeypatch.setattr(adaptation_module, 'adaptation_rate', broken)


def test_a_non_finite_estimate_is_named(monkeypatch):
    """A NaN in theta_hat alone (the torque may stay finite) is caught and named."""
    nan_in_the_estimate_rate(monkeypatch, ESTIMATE_NAMES.index('bias_2'))
    scenario = adaptive(duration=0.7)
    with pytest.raises(ValueError, match=r'run 1 .*adaptation estimate bias_2 is not finite'):
        simulate_batch([scenario] * 3, rate_hz=RATE_HZ)
    flagged = simulate_batch([scenario] * 3, rate_hz=RATE_HZ, on_non_finite='flag')
    assert list(flagged.failures) == [1]
    assert 'adaptation estimate bias_2' in flagged.failures[1]


@pytest.mark.parametrize('change, message', [
    ({'adaptation': AdaptationSettings(method='disturbance-observer')}, 'adaptation must be'),
    ({'disturbance': PlantDisturbance(slope_angle=0.1)}, 'disturbance must be')])
def test_runs_must_share_the_extension_and_the_disturbance(change, message):
    scenario = adaptive()
    with pytest.raises(ValueError, match=message):
        simulate_batch([scenario, scenario.with_changes(**change)], duration=0.05)


def test_bad_adaptive_batches_are_refused():
    scenario = adaptive()
    with pytest.raises(ValueError, match='no adaptation extension'):
        simulate_batch([scenario], duration=0.05, controller='kanayama-pi')
    with pytest.raises(ValueError, match='unknown column'):
        simulate_batch([load_scenario('paper-1')], duration=0.05, record=('d11',))
    outside = scenario.with_changes(robot=replace(scenario.robot, d11=1e3))
    with pytest.raises(ValueError, match=r'run 1 .*outside \[adaptation.damping_min'):
        simulate_batch([scenario, outside], duration=0.05)
