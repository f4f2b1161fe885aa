"""
Tests of the adaptation extension (ofc_robot/adaptation.py) and the plant's disturbance terms.

Issue 18: off by default and then the paper's law bit for bit; on, it estimates d11, d22 and a
torque bias per wheel inside physical bounds, and the loop tracks a plant 20 % off its model,
parks, and rides a slope. test/data/paper_law_sampled.json holds rows of simulate_sampled on
main before the extension; regenerate it (only when the paper's law itself changes, on
purpose) with ``PYTHONPATH=. python test/test_adaptation.py --write``.
"""

from dataclasses import replace
import json
import math
from pathlib import Path
import sys

import numpy as np
from ofc_robot.adaptation import (adaptation_rate, AdaptationSettings, AdaptiveExtension,
                                  ESTIMATE_NAMES, EstimateHistory, make_extension, project,
                                  read_report, REPORT_LABELS, report_values)
from ofc_robot.batch import BatchRun
from ofc_robot.disturbance import GRAVITY, PlantDisturbance
from ofc_robot.model import plant_derivative, plant_step, RobotModel
from ofc_robot.sampled import observer_state_from_estimate
from ofc_robot.scenario import load_scenario, scenario_from_parameters
from ofc_robot.simulation import simulate_continuous, simulate_sampled
import pytest
import yaml

GOLDEN = Path(__file__).resolve().parent / 'data' / 'paper_law_sampled.json'
GOLDEN_DURATION = 20.0  # [s]
GOLDEN_EVERY = 25  # rows
ON = AdaptationSettings(method='regressor')


def golden_rows(name):
    """Return every ``GOLDEN_EVERY``-th row of simulate_sampled on scenario ``name``."""
    result = simulate_sampled(load_scenario(name), duration=GOLDEN_DURATION)
    return {key: np.asarray(column)[::GOLDEN_EVERY] for key, column in result.columns.items()}


def mismatched(scenario, **factors):
    """Return ``scenario`` whose simulated robot has some parameters scaled by ``factors``."""
    robot = scenario.robot
    return scenario.with_changes(plant_robot=replace(
        robot, **{name: getattr(robot, name) * factor for name, factor in factors.items()}))


def error_at(result, t):
    """Return ``err_norm`` at the row nearest ``t`` [s]."""
    columns = result.columns
    return float(columns['err_norm'][int(np.argmin(np.abs(columns['t'] - t)))])


# -- off: the paper's law as it was --------------------------------------------------------
@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_off_is_the_paper_law_bit_for_bit(name):
    """Off by default, simulate_sampled gives the rows it gave before the extension existed."""
    assert not load_scenario(name).adaptation.enabled
    golden = json.loads(GOLDEN.read_text())
    assert (golden['duration'], golden['every']) == (GOLDEN_DURATION, GOLDEN_EVERY)
    rows = golden_rows(name)
    assert set(rows) >= set(golden['runs'][name])
    for key, values in golden['runs'][name].items():
        np.testing.assert_array_equal(rows[key], np.array(values), err_msg=key)


@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_the_extension_without_gains_is_the_paper_law_bit_for_bit(name):
    """With zero rates the extension's observer and law are the paper's, to the last bit."""
    scenario = load_scenario(name)
    still = AdaptationSettings(method='regressor', damping_rate=0.0, bias_rate=0.0,
                               start_delay=0.0)
    paper = simulate_sampled(scenario, duration=5.0)
    extended = simulate_sampled(scenario.with_changes(adaptation=still), duration=5.0)
    assert paper.estimates is None
    for key, column in paper.columns.items():
        np.testing.assert_array_equal(extended.columns[key], column, err_msg=key)
    robot = scenario.robot
    assert set(extended.estimates['d11']) == {robot.d11}
    assert set(extended.estimates['bias_2']) == {0.0}


def test_settings_are_checked_and_set_once_for_both_nodes():
    """Bad settings name the key; adaptation.* is one value, of the /** section only."""
    with pytest.raises(ValueError, match='adaptation.method'):
        AdaptationSettings(method='magic')
    with pytest.raises(ValueError, match='damping_min'):
        AdaptationSettings(damping_min=20.0, damping_max=10.0)
    with pytest.raises(ValueError, match='adaptation.bias_rate'):
        AdaptationSettings(bias_rate=-1.0)
    with pytest.raises(ValueError, match='adaptation.bias_max'):
        AdaptationSettings(bias_max=math.nan)
    with pytest.raises(ValueError, match='off'):
        AdaptiveExtension(load_scenario('paper-1').make_observer(), AdaptationSettings())
    assert make_extension(load_scenario('paper-1').make_observer(), AdaptationSettings()) is None
    with pytest.raises(ValueError, match=r'robot.d11 = 10.0 is outside'):
        make_extension(load_scenario('paper-1').make_observer(), replace(ON, damping_max=5.0,
                                                                         damping_min=2.0))
    document = yaml.safe_load((Path(__file__).resolve().parent.parent / 'config'
                               / 'paper_1.yaml').read_text())
    document['/**']['ros__parameters']['adaptation'] = {'method': 'regressor', 'bias_max': 5.0}
    scenario = scenario_from_parameters(document)
    assert scenario.adaptation == AdaptationSettings(method='regressor', bias_max=5.0)
    document['/**']['ros__parameters']['adaptation']['bias_mx'] = 6.0
    with pytest.raises(ValueError, match='bias_mx'):
        scenario_from_parameters(document)
    del document['/**']['ros__parameters']['adaptation']
    # In one node's section it could differ between the observer and the controller.
    document['/**/controller']['ros__parameters']['adaptation'] = {'method': 'regressor'}
    with pytest.raises(ValueError, match='/\\*\\* section only'):
        scenario_from_parameters(document)


def test_the_batch_takes_its_plant_from_the_batch_run_only():
    """The batch runs both (test_batch_adaptation.py); its plant is BatchRun.plant_robot."""
    scenario = load_scenario('paper-1')
    with pytest.raises(ValueError, match='BatchRun.plant_robot'):
        BatchRun(scenario.with_changes(plant_robot=replace(scenario.robot, d11=12.0)))
    for changes in ({'adaptation': ON}, {'disturbance': PlantDisturbance(slope_angle=0.1)}):
        BatchRun(scenario.with_changes(**changes))


def test_the_continuous_mode_refuses_the_extension():
    """The update is discrete (one step per pose): no silent paper's law instead."""
    with pytest.raises(ValueError, match='sampled mode'):
        simulate_continuous(load_scenario('paper-1').with_changes(adaptation=ON), duration=0.1)


# -- the update law --------------------------------------------------------------------------
def test_projection_keeps_floats_and_arrays_in_the_box():
    """The box of physical bounds, on floats and on arrays of runs alike."""
    bounds = ON.bounds()
    assert bounds == ((1.0, 30.0), (1.0, 30.0), (-20.0, 20.0), (-20.0, 20.0))
    assert project((0.5, 40.0, -25.0, 3.0), bounds) == (1.0, 30.0, -20.0, 3.0)
    arrays = project((np.array([0.5, 10.0]), np.array([40.0, 2.0]), np.array([-25.0, 0.0]),
                      np.array([3.0, 21.0])), bounds, np)
    np.testing.assert_array_equal(np.array(arrays), [[1.0, 10.0], [30.0, 2.0], [-20.0, 0.0],
                                                     [3.0, 20.0]])


def test_rate_broadcasts_over_runs_as_each_scalar_run():
    """A batch simulator may call the update law on arrays of shape (n,): the same numbers."""
    observer = load_scenario('paper-1').make_observer()
    rng = np.random.default_rng(18)
    x_hat = rng.normal(size=(5, 7))
    eta = x_hat[0:3] + rng.normal(scale=0.05, size=(3, 7))
    batch = adaptation_rate(observer, ON, x_hat, eta, np)
    assert np.shape(batch) == (4, 7)
    for run in range(7):
        single = adaptation_rate(observer, ON, tuple(x_hat[:, run]), tuple(eta[:, run]))
        np.testing.assert_allclose(np.asarray(batch)[:, run], single, rtol=1e-14, atol=1e-14)


def test_rate_follows_the_innovation_and_stops_without_it():
    """Zero innovation, zero rate; a pose ahead of the estimate raises both biases."""
    observer = load_scenario('paper-1').make_observer()
    # Both wheels forward at 0.5 m/s.
    x_hat = observer_state_from_estimate((0.0, 0.0, 0.0), 0.5, 0.0, 0.0, observer.model)
    assert adaptation_rate(observer, ON, x_hat, x_hat[0:3]) == (0.0, 0.0, 0.0, 0.0)
    ahead = adaptation_rate(observer, ON, x_hat, (0.01, 0.0, 0.0))
    assert ahead[2] > 0.0 and ahead[3] > 0.0
    # Moving forward and ahead of the estimate: the robot damps less than D_hat says.
    assert ahead[0] < 0.0 and ahead[1] < 0.0
    bias_only = adaptation_rate(observer, replace(ON, method='disturbance-observer'), x_hat,
                                (0.01, 0.0, 0.0))
    assert bias_only[0:2] == (0.0, 0.0) and bias_only[2:] == ahead[2:]


# -- the loop with the extension ---------------------------------------------------------
@pytest.fixture(scope='module')
def mismatch_runs():
    """Paper-1 to 29.9 s on a plant 20 % off the model in its damping, without and with it."""
    scenario = mismatched(load_scenario('paper-1'), d11=1.2, d22=0.8, m_c=1.1, I_c=0.85)
    return {method: simulate_sampled(scenario.with_changes(
        adaptation=AdaptationSettings(method=method)), duration=29.95)
        for method in ('off', 'regressor', 'disturbance-observer')}


def test_the_extension_tracks_where_the_paper_law_misses(mismatch_runs):
    """The failure mode of issue 18 (|d11 - d22| of the plant): the extension recovers it."""
    assert error_at(mismatch_runs['off'], 29.9) > 0.3
    assert error_at(mismatch_runs['regressor'], 29.9) < 0.05
    assert error_at(mismatch_runs['disturbance-observer'], 29.9) < 0.05


def test_estimates_stay_in_their_bounds_and_move_towards_the_plant(mismatch_runs):
    """Every row inside the box; d11 up and d22 down, towards the plant's 12 and 8."""
    estimates = mismatch_runs['regressor'].estimates
    for name, (low, high) in zip(ESTIMATE_NAMES, ON.bounds()):
        assert np.all(np.isfinite(estimates[name]))
        assert np.all((estimates[name] >= low) & (estimates[name] <= high)), name
    assert estimates['d11'][-1] > 10.5 and estimates['d22'][-1] < 9.9
    t = mismatch_runs['regressor'].columns['t']
    before = t < ON.start_delay - 0.01
    assert set(estimates['d11'][before]) == {10.0}


def test_projection_holds_against_a_plant_beyond_the_bounds():
    """A plant that damps more than damping_max: the estimate stops at the bound."""
    settings = AdaptationSettings(method='regressor', damping_max=11.0, start_delay=1.0,
                                  damping_rate=300.0)
    scenario = mismatched(load_scenario('paper-1'), d11=2.0, d22=2.0).with_changes(
        adaptation=settings)
    estimates = simulate_sampled(scenario, duration=8.0).estimates
    assert np.max(estimates['d11']) == 11.0 and np.max(estimates['d22']) == 11.0
    assert np.min(estimates['d11']) >= settings.damping_min


def test_nominal_plant_stays_within_one_percent_of_the_paper_law():
    """On the model's own plant the estimates barely move, and the error curve stays."""
    scenario = load_scenario('paper-1')
    paper = simulate_sampled(scenario, duration=10.05)
    extended = simulate_sampled(scenario.with_changes(adaptation=ON), duration=10.05)
    for t in (5.0, 10.0):
        assert error_at(extended, t) == pytest.approx(error_at(paper, t), rel=0.01)
    assert np.max(np.abs(extended.estimates['bias_1'])) < 0.2  # [N m], 1 % of bias_max


def test_parking_converges_with_the_extension():
    """The single law parks with the extension on, as without it."""
    scenario = load_scenario('parking')
    paper = simulate_sampled(scenario, duration=40.0)
    extended = simulate_sampled(scenario.with_changes(adaptation=ON), duration=40.0)
    start, end = error_at(extended, 0.0), error_at(extended, 40.0)
    assert end < 0.5 * start
    assert end == pytest.approx(error_at(paper, 40.0), rel=0.05)
    assert np.all(np.isfinite(extended.columns['tau_1']))


def test_a_slope_is_compensated_by_the_bias_estimate():
    """5 degrees uphill along x: the paper's law lags, the bias estimate takes the pull."""
    scenario = load_scenario('paper-1').with_changes(
        disturbance=PlantDisturbance(slope_angle=math.radians(5.0)))
    paper = simulate_sampled(scenario, duration=20.05)
    extended = simulate_sampled(scenario.with_changes(adaptation=ON), duration=20.05)
    assert error_at(extended, 20.0) < 0.2 * error_at(paper, 20.0)
    # The pull along the heading, per wheel: -r m g sin(5 deg) / 2 at phi near 0. At a
    # steady speed a bias and a damping error look alike: what is estimated is their sum at
    # the wheel's speed, beta_hat_j - (d_hat_j - d_jj) omega_j.
    model = scenario.make_model()
    pull = -0.5 * scenario.robot.r * model.m * GRAVITY * math.sin(math.radians(5.0))
    estimates, columns = extended.estimates, extended.columns
    for j in (1, 2):
        lumped = (estimates[f'bias_{j}'][-1] - (estimates[f'd{j}{j}'][-1] - 10.0)
                  * columns[f'omega_{j}'][-1])
        assert lumped == pytest.approx(pull, rel=0.25)


# -- the estimates on the wire (observer node to controller node) -------------------------
def test_a_report_carries_estimates_bounds_and_stamp_and_is_checked():
    """What the observer publishes on ``adaptation``, and what the controller accepts."""
    stamp = 12_345_678_901_234_567
    values = report_values(stamp, (11.0, 9.0, 0.5, -0.5), ON)
    assert len(values) == len(REPORT_LABELS) == 14
    assert values[4:12] == [1.0, 1.0, -20.0, -20.0, 30.0, 30.0, 20.0, 20.0]
    assert read_report(values, ON) == (stamp, (11.0, 9.0, 0.5, -0.5))
    with pytest.raises(ValueError, match='14'):
        read_report(values[:-1], ON)
    with pytest.raises(ValueError, match='differ between the nodes'):
        read_report(values, replace(ON, bias_max=5.0))
    with pytest.raises(ValueError, match='outside its bounds'):
        read_report([40.0] + values[1:], ON)
    with pytest.raises(ValueError, match='not finite'):
        read_report([math.nan] + values[1:], ON)
    with pytest.raises(ValueError, match='not finite'):
        report_values(stamp, (math.inf, 9.0, 0.0, 0.0), ON)


def test_the_controller_takes_the_estimates_of_the_poses_stamp_or_the_newest_before():
    """The report of the pose's stamp when it came; else the one before; else the initial."""
    history = EstimateHistory((10.0, 10.0, 0.0, 0.0), size=3)
    assert history.at(5) == ((10.0, 10.0, 0.0, 0.0), False)
    history.add(10, (11.0, 10.0, 0.0, 0.0))
    history.add(20, (12.0, 10.0, 0.0, 0.0))
    assert history.at(20) == ((12.0, 10.0, 0.0, 0.0), True)
    assert history.at(25) == ((12.0, 10.0, 0.0, 0.0), False)
    assert history.at(15) == ((11.0, 10.0, 0.0, 0.0), False)
    history.add(20, (13.0, 10.0, 0.0, 0.0))  # a repeat replaces
    history.add(30, (14.0, 10.0, 0.0, 0.0))
    history.add(40, (15.0, 10.0, 0.0, 0.0))
    assert [stamp for stamp, _ in history.reports] == [20, 30, 40]
    assert history.at(20) == ((13.0, 10.0, 0.0, 0.0), True)


# -- the disturbance terms of the plant ----------------------------------------------------
def test_no_disturbance_by_default_and_zero_terms_are_none():
    """Off by default: a section of zeros runs model (1) as it is."""
    assert not load_scenario('paper-1').disturbance.active
    assert load_scenario('paper-1').disturbance.acting is None
    zeros = PlantDisturbance.from_mapping({'slope_angle': 0.0, 'coulomb_torque': [0, 0]})
    assert zeros.acting is None and zeros == PlantDisturbance()
    with pytest.raises(ValueError, match='slope_angle'):
        PlantDisturbance(slope_angle=2.0)
    with pytest.raises(ValueError, match='coulomb_torque'):
        PlantDisturbance(coulomb_torque=(-1.0, 0.0))
    with pytest.raises(ValueError, match='unknown'):
        PlantDisturbance.from_mapping({'slope': 0.1})
    with pytest.raises(ValueError, match='disturbance must be PlantDisturbance'):
        load_scenario('paper-1').with_changes(disturbance=None)
    with pytest.raises(ValueError, match='adaptation must be AdaptationSettings'):
        load_scenario('paper-1').with_changes(adaptation='regressor')


def test_slope_torques_are_the_power_of_gravity():
    """tau_dist . omega = -m g d(height of the centre of mass)/dt, at random states."""
    model = RobotModel(load_scenario('paper-1').robot)
    p = model.params
    slope = PlantDisturbance(slope_angle=0.3, slope_direction=0.7)
    rng = np.random.default_rng(5)
    for phi, omega_1, omega_2 in rng.normal(scale=2.0, size=(20, 3)):
        tau_1, tau_2 = slope.wheel_torques(model, phi, omega_1, omega_2)
        v, phi_dot = model.wheel_to_body(omega_1, omega_2)
        # Centre of mass: m_c a / m ahead of the axle; the plane rises along slope_direction.
        offset = p.m_c * p.a / model.m
        rise = math.sin(0.3) * (v * math.cos(phi - 0.7)
                                - offset * phi_dot * math.sin(phi - 0.7))
        assert tau_1 * omega_1 + tau_2 * omega_2 == pytest.approx(-model.m * GRAVITY * rise,
                                                                  rel=1e-12, abs=1e-12)


def test_coulomb_friction_opposes_each_wheel_and_bias_adds():
    """A smooth sign: -T tanh(omega / speed) per wheel, plus the constant bias."""
    model = RobotModel(load_scenario('paper-1').robot)
    friction = PlantDisturbance(coulomb_torque=(2.0, 1.0), coulomb_speed=0.01,
                                bias_torque=(0.5, -0.5))
    tau_1, tau_2 = friction.wheel_torques(model, 0.3, 1.0, -1.0)
    assert tau_1 == pytest.approx(-2.0 + 0.5) and tau_2 == pytest.approx(1.0 - 0.5)
    assert friction.wheel_torques(model, 0.3, 0.0, 0.0) == (0.5, -0.5)
    arrays = friction.wheel_torques(model, np.zeros(3), np.array([1.0, 0.0, -1.0]),
                                    np.ones(3), np)
    np.testing.assert_allclose(arrays[0], [-1.5, 0.5, 2.5])


def test_plant_step_with_a_disturbance_adds_its_torque():
    """The plant's RK4 integrates model (1) with the disturbance's torque added."""
    model = RobotModel(load_scenario('paper-1').robot)
    bias = PlantDisturbance(bias_torque=(1.0, 2.0))
    state = (0.0, 0.0, 0.2, 1.0, 0.5)
    assert plant_step(0.0, state, (0.0, 0.0), 0.01, model) == plant_step(
        0.0, state, (0.0, 0.0), 0.01, model, disturbance=None)
    np.testing.assert_allclose(plant_step(0.0, state, (0.0, 0.0), 0.01, model,
                                          disturbance=bias),
                               plant_step(0.0, state, (1.0, 2.0), 0.01, model), rtol=1e-15)
    derivative = plant_derivative(model, 0.2, 1.0, 0.5, 1.0, 2.0)
    assert all(map(math.isfinite, derivative))


def test_the_plant_robot_and_disturbance_come_from_the_plant_simulator_section():
    """``plant_simulator.robot.*`` over the shared robot, and ``plant_simulator.disturbance``."""
    document = yaml.safe_load((Path(__file__).resolve().parent.parent / 'config'
                               / 'paper_1.yaml').read_text())
    plant = document['/**/plant_simulator']['ros__parameters']
    plant['robot'] = {'d11': 12.0}
    plant['disturbance'] = {'coulomb_torque': [2.0, 2.0]}
    scenario = scenario_from_parameters(document)
    assert scenario.robot.d11 == 10.0
    assert scenario.plant_robot == replace(scenario.robot, d11=12.0)
    assert scenario.disturbance == PlantDisturbance(coulomb_torque=(2.0, 2.0))


if __name__ == '__main__':
    if sys.argv[1:] != ['--write']:
        sys.exit('usage: PYTHONPATH=. python test/test_adaptation.py --write')
    GOLDEN.write_text(json.dumps({
        'comment': f'simulate_sampled(load_scenario(NAME), duration={GOLDEN_DURATION}), every '
                   f"{GOLDEN_EVERY}th row: the paper's law (test_adaptation.py)",
        'duration': GOLDEN_DURATION, 'every': GOLDEN_EVERY,
        'runs': {name: {key: [float(v) for v in values] for key, values in
                        golden_rows(name).items()} for name in ('paper-1', 'paper-2')}},
        indent=0) + '\n')
