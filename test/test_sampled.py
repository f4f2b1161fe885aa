"""
Tests of the sampled-data schemes (ofc_robot/sampled.py) and of latency in simulate_sampled.

The deviations are measured against simulate_continuous, the design the sampled loop should
stay close to (issue 10, docs/derivations.md section 14).
"""

from dataclasses import replace
import json
import math

import numpy as np
from ofc_robot import cli
from ofc_robot.controller import control_law
from ofc_robot.model import plant_step, rk4_step, RobotModel, substep_count
from ofc_robot.observer import (derivative_from_terms, observer_step, PassiveObserver, pose_terms,
                                velocity_estimate, wheel_estimate)
from ofc_robot.reference import NearestBranch
from ofc_robot.sampled import (advance_observer, held_torque, hold_correction, MIDPOINT_PASSES,
                               model_step, observer_state_from_estimate, predict_state,
                               PREDICTION_SUBSTEP, SAMPLING_SCHEMES, torque_pieces)
from ofc_robot.scenario import load_document, load_scenario, parse_parameters, Scenario
from ofc_robot.simulation import simulate, simulate_continuous, simulate_sampled
from ofc_robot.transform import q_entries
import pytest

HORIZON = 2.0  # [s]: the largest deviations of paper-1 and paper-2 lie before t = 1.5 s
# A robot that starts at rest on a reference that starts from rest: the law's torque is zero
# at t = 0, so a loop that waits for its first late pose loses nothing at the start, and the
# deviation from the continuous loop measures the compensation alone.
SMOOTH_START = Scenario(name='smooth-start', duration=3.0, profile={
    'type': 'expression', 'v_d': '0.5*(1 - cos(t))', 'w_d': '0.2*(1 - cos(t))',
    'v_d_max': 1.0})


@pytest.fixture(scope='module')
def continuous_runs():
    """Continuous runs, one per scenario, shared by the tests of this module."""
    runs = {name: simulate_continuous(load_scenario(name), duration=HORIZON, output_step=0.01)
            for name in ('paper-1', 'paper-2')}
    runs['smooth-start'] = simulate_continuous(SMOOTH_START, output_step=0.01)
    return runs


def deviation(continuous, scenario, rate_hz, **options):
    """Return max |err_norm sampled - err_norm continuous| at the continuous run's rows."""
    duration = float(continuous.columns['t'][-1])
    sampled = simulate_sampled(scenario, rate_hz, duration=duration, **options).columns
    rows = int(round(rate_hz * 0.01))
    assert rows >= 1 and sampled['t'].size == (continuous.columns['t'].size - 1) * rows + 1
    np.testing.assert_allclose(sampled['t'][::rows], continuous.columns['t'], atol=1e-12)
    return float(np.abs(sampled['err_norm'][::rows] - continuous.columns['err_norm']).max())


def fitted_order(rates, deviations):
    """Slope of log(deviation) against log(period), by least squares."""
    return -np.polyfit(np.log(rates), np.log(deviations), 1)[0]


@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_midpoint_scheme_is_second_order_and_zoh_first(name, continuous_runs):
    scenario = load_scenario(name)
    rates = (200.0, 400.0, 800.0)
    midpoint = [deviation(continuous_runs[name], scenario, rate) for rate in rates]
    zoh = [deviation(continuous_runs[name], scenario, rate, scheme='zoh') for rate in rates]
    assert fitted_order(rates, midpoint) >= 1.8, midpoint
    assert fitted_order(rates, zoh) == pytest.approx(1.0, abs=0.1), zoh
    assert all(m < z / 100.0 for m, z in zip(midpoint, zoh))


@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_midpoint_scheme_meets_the_goal_of_issue_10_at_100_hz(name, continuous_runs):
    scenario = load_scenario(name)
    assert scenario.sampling_scheme == 'midpoint'
    assert deviation(continuous_runs[name], scenario, 100.0) <= 1e-3
    # The paper's law sampled misses it by far (9.5e-2 and 2.6e-2).
    assert deviation(continuous_runs[name], scenario, 100.0, scheme='zoh') > 2e-2


def test_zoh_scheme_is_the_law_on_the_newest_pose_and_estimate():
    """Without latency nor delay each row's torque is the law on that row's pose and estimate."""
    scenario = load_scenario('paper-1')
    model = scenario.make_model()
    columns = simulate_sampled(scenario, 100.0, duration=1.0, scheme='zoh').columns
    reference = NearestBranch(scenario.make_reference(), float(columns['phi'][0]))
    names = ('x_hat', 'y_hat', 'phi_hat', 'X_hat_1', 'X_hat_2')
    for row, t in enumerate(columns['t']):
        eta = tuple(float(columns[name][row]) for name in ('x', 'y', 'phi'))
        x_hat = tuple(float(columns[name][row]) for name in names)
        _, _, v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)
        output = control_law(float(t), eta, v_hat, w_hat, reference.sample(float(t)),
                             scenario.controller_gains, model)
        np.testing.assert_allclose((columns['tau_1'][row], columns['tau_2'][row]),
                                   (output.tau_1, output.tau_2), rtol=1e-12, atol=1e-12)
    # The plant moves under each torque over one period, exactly as plant_step integrates it.
    state = tuple(float(columns[name][50]) for name in ('x', 'y', 'phi', 'omega_1', 'omega_2'))
    tau = (columns['tau_1'][50], columns['tau_2'][50])
    np.testing.assert_array_equal(
        [columns[name][51] for name in ('x', 'y', 'phi', 'omega_1', 'omega_2')],
        plant_step(0.5, state, tau, 0.01, model, scenario.max_substep))


@pytest.mark.parametrize('latency', [0.005, 0.02, 0.05])
def test_latency_compensation_keeps_the_latency_free_accuracy(latency, continuous_runs):
    reference = continuous_runs['smooth-start']
    free = deviation(reference, SMOOTH_START, 100.0)
    compensated = deviation(reference, SMOOTH_START, 100.0, pose_latency=latency)
    naive = deviation(reference, SMOOTH_START, 100.0, pose_latency=latency,
                      latency_compensation=False)
    # Measured: 4.9e-5 free; 5.0e-5, 5.0e-5, 1.2e-4 compensated; 0.025, 0.052, 0.13 not.
    assert compensated <= (2.0 if latency <= 0.02 else 3.0) * free
    assert naive >= 100.0 * compensated


def test_computation_delay_is_compensated_too(continuous_runs):
    reference = continuous_runs['smooth-start']
    free = deviation(reference, SMOOTH_START, 100.0)
    compensated = deviation(reference, SMOOTH_START, 100.0, computation_delay=True)
    naive = deviation(reference, SMOOTH_START, 100.0, computation_delay=True,
                      latency_compensation=False)
    assert compensated <= 2.0 * free
    assert naive >= 100.0 * compensated
    both = deviation(reference, SMOOTH_START, 100.0, computation_delay=True,
                     pose_latency=0.02, pose_latency_jitter=0.02)
    assert both <= 5.0 * free


def test_computation_delay_applies_each_torque_one_period_late():
    scenario = load_scenario('paper-1')
    delayed = simulate_sampled(scenario, 100.0, duration=0.05, computation_delay=True,
                               scheme='zoh', latency_compensation=False).columns
    # Nothing acts over the first period; then the torque computed one period before.
    assert delayed['omega_1'][1] == scenario.initial_wheel_speeds[0]
    model = scenario.make_model()
    state = tuple(delayed[name][1] for name in ('x', 'y', 'phi', 'omega_1', 'omega_2'))
    tau = (delayed['tau_1'][0], delayed['tau_2'][0])
    expected = plant_step(0.01, state, tau, 0.01, model, scenario.max_substep)
    np.testing.assert_array_equal(
        [delayed[name][2] for name in ('x', 'y', 'phi', 'omega_1', 'omega_2')], expected)


def test_jitter_is_seeded_and_out_of_order_poses_are_survived(continuous_runs):
    options = {'pose_latency': 0.01, 'pose_latency_jitter': 0.03, 'duration': 1.0}
    first = simulate_sampled(SMOOTH_START, 100.0, latency_seed=3, **options).columns
    again = simulate_sampled(SMOOTH_START, 100.0, latency_seed=3, **options).columns
    other = simulate_sampled(SMOOTH_START, 100.0, latency_seed=4, **options).columns
    np.testing.assert_array_equal(first['x'], again['x'])
    assert not np.array_equal(first['tau_1'], other['tau_1'])
    # A jitter of three periods reorders poses; the loop keeps the newest stamp.
    reference = continuous_runs['smooth-start']
    free = deviation(reference, SMOOTH_START, 100.0)
    assert deviation(reference, SMOOTH_START, 100.0, pose_latency=0.01,
                     pose_latency_jitter=0.03) <= 5.0 * free


def test_no_torque_before_the_first_pose_arrives():
    columns = simulate_sampled(load_scenario('paper-1'), 100.0, duration=0.1,
                               pose_latency=0.035).columns
    np.testing.assert_array_equal(columns['tau_1'][:4], 0.0)
    assert columns['tau_1'][4] != 0.0


def test_the_predictor_is_the_model_from_an_exact_estimate():
    """From an exact estimate the observer's model reproduces the plant under the torques."""
    scenario = load_scenario('paper-1')
    model, observer = scenario.make_model(), scenario.make_observer()
    plant = (0.3, -0.2, 0.4, 2.0, 1.0)
    q11, q12, q21, q22 = q_entries(plant[2], model)
    x_hat = plant[0:3] + (q11 * plant[3] + q12 * plant[4], q21 * plant[3] + q22 * plant[4])
    torques = [(-5_000_000, (1.0, -0.5)), (4_000_000, (3.0, 2.0)), (12_000_000, (-1.0, 0.5))]
    eta, _ = predict_state(30_000_000, [(0, plant[0:3])], x_hat, torques, observer,
                           max_substep=1e-3)
    state = plant
    for begin, end, tau in torque_pieces(torques, 0, 30_000_000):
        state = plant_step(0.0, state, tau, (end - begin) / 1e9, model, 1e-4)
    np.testing.assert_allclose(eta, state[0:3], rtol=0, atol=1e-9)


def test_torque_pieces_split_where_the_torque_changes():
    torques = [(0, (1.0, 1.0)), (10, (2.0, 2.0)), (20, (3.0, 3.0))]
    assert torque_pieces(torques, 5, 25) == [
        (5, 10, (1.0, 1.0)), (10, 20, (2.0, 2.0)), (20, 25, (3.0, 3.0))]
    assert torque_pieces(torques, 10, 20) == [(10, 20, (2.0, 2.0))]
    assert torque_pieces(torques, -5, 3) == [(-5, 0, (0.0, 0.0)), (0, 3, (1.0, 1.0))]
    assert torque_pieces(torques, 7, 7) == []


def test_advance_observer_over_one_piece_is_one_observer_step():
    observer = load_scenario('paper-1').make_observer()
    x_hat, start, end = (0.1, 0.2, 0.3, 1.0, -1.0), (0, (0.0, 0.0, 0.0)), \
        (10_000_000, (0.01, 0.002, 0.003))
    tau = (2.0, -1.0)
    got = advance_observer(x_hat, start, end, [(-10, tau)], observer, 'rk4-foh')
    assert got == observer_step(x_hat, start[1], end[1], tau, 0.01, observer, 'rk4-foh')


def test_the_observer_state_is_rebuilt_from_the_published_estimate():
    model = load_scenario('paper-1').make_model()
    x_hat, phi = (0.1, 0.2, 7.3, 1.5, -0.7), 7.25
    _, _, v_hat, w_hat = velocity_estimate(phi, x_hat, model)
    np.testing.assert_allclose(observer_state_from_estimate(x_hat[0:3], v_hat, w_hat, phi,
                                                            model), x_hat, rtol=1e-14,
                               atol=1e-14)
    with pytest.raises(ValueError, match='v_hat'):
        observer_state_from_estimate(x_hat[0:3], math.nan, w_hat, phi, model)


def test_observer_substeps_are_rk4_foh_steps_of_at_most_5_ms():
    observer = load_scenario('paper-1').make_observer()
    x_hat, eta_0, eta_1, tau = (0.1, 0.2, 0.3, 1.0, -1.0), (0.0, 0.0, 0.0), \
        (0.1, 0.02, 0.03), (2.0, -1.0)
    assert observer_step(x_hat, eta_0, eta_1, tau, 0.005, observer, 'rk4-foh-substeps') == \
        observer_step(x_hat, eta_0, eta_1, tau, 0.005, observer, 'rk4-foh')
    chained = x_hat
    for k in range(20):
        chained = observer_step(chained, tuple(a + k / 20 * (b - a) for a, b in zip(eta_0, eta_1)),
                                tuple(a + (k + 1) / 20 * (b - a) for a, b in zip(eta_0, eta_1)),
                                tau, 0.005, observer, 'rk4-foh')
    np.testing.assert_allclose(
        observer_step(x_hat, eta_0, eta_1, tau, 0.1, observer, 'rk4-foh-substeps'), chained,
        rtol=1e-13, atol=1e-13)


def test_observer_substeps_keep_the_midpoint_scheme_close_at_10_hz():
    scenario = load_scenario('paper-1')
    continuous = simulate_continuous(scenario, duration=10.0, output_step=0.1)
    gaps = {}
    for method in ('rk4-foh', 'rk4-foh-substeps'):
        sampled = simulate_sampled(scenario, 10.0, method, duration=10.0).columns
        gaps[method] = np.abs(sampled['err_norm'] - continuous.columns['err_norm']).max()
    # Measured: 1.9 with one RK4 step per period (its damping factor is 0.88 instead of
    # exp(-2.7) = 0.07), 0.11 with substeps.
    assert gaps['rk4-foh-substeps'] < gaps['rk4-foh'] / 5.0, gaps


def test_the_law_runs_on_the_reference_time_of_the_stamps():
    """A node's stamps are clock times: shifted stamps and origin give the same torque."""
    scenario = load_scenario('paper-1')
    observer, gains = scenario.make_observer(), scenario.controller_gains
    reference = scenario.make_reference().sample
    x_hat = (-1.9, 2.0, -0.45, 3.0, -2.0)
    poses = [(10_000_000, (-2.0, 2.0, -0.5))]
    torques = [(0, (5.0, 4.0)), (10_000_000, (6.0, 3.0))]
    offset = 1_700_000_000_123_456_789
    at_zero = held_torque(20_000_000, 10_000_000, poses, x_hat, torques, reference, gains,
                          observer)
    shifted = held_torque(20_000_000 + offset, 10_000_000, [(t + offset, e) for t, e in poses],
                          x_hat, [(t + offset, u) for t, u in torques], reference, gains,
                          observer, time_origin_ns=offset)
    assert shifted.time_ns == at_zero.time_ns + offset == 25_000_000 + offset
    np.testing.assert_allclose(shifted.output, at_zero.output, rtol=1e-12, atol=1e-12)


def test_zero_horizon_prediction_is_the_newest_pose_and_estimate():
    observer = load_scenario('paper-1').make_observer()
    x_hat = (0.1, 0.2, 0.3, 1.0, -1.0)
    assert predict_state(7, [(3, (0.0, 0.0, 0.0)), (7, (1.0, 2.0, 3.0))], x_hat, [],
                         observer) == ((1.0, 2.0, 3.0), x_hat)


@pytest.mark.parametrize('options, field', [
    ({'pose_latency': -0.01}, 'pose_latency'),
    ({'pose_latency': math.nan}, 'pose_latency'),
    ({'pose_latency': math.inf}, 'pose_latency'),
    ({'pose_latency_jitter': -1e-3}, 'pose_latency_jitter'),
    ({'pose_latency_jitter': math.nan}, 'pose_latency_jitter'),
    ({'scheme': 'foh'}, 'sampling_scheme'),
    ({'computation_delay': 1}, 'computation_delay'),
    ({'latency_compensation': 'yes'}, 'latency_compensation'),
    ({'latency_seed': -1}, 'latency_seed'),
    ({'latency_seed': 1.5}, 'latency_seed'),
])
def test_bad_loop_settings_are_refused_by_name(options, field):
    with pytest.raises(ValueError, match=field):
        simulate_sampled(load_scenario('paper-1'), 100.0, duration=0.1, **options)


def test_bad_inputs_of_the_scheme_functions_are_refused():
    scenario = load_scenario('paper-1')
    observer, gains = scenario.make_observer(), scenario.controller_gains
    reference = scenario.make_reference().sample
    poses = [(0, (0.0, 0.0, 0.0))]
    x_hat = (0.0,) * 5
    with pytest.raises(ValueError, match='back in time'):
        predict_state(-1, poses, x_hat, [], observer)
    with pytest.raises(ValueError, match='nanoseconds'):
        predict_state(0.5, poses, x_hat, [], observer)
    with pytest.raises(ValueError, match='phi is not finite'):
        predict_state(10, [(0, (0.0, 0.0, math.nan))], x_hat, [], observer)
    with pytest.raises(ValueError, match='X_hat_1 is not finite'):
        predict_state(10, poses, (0.0, 0.0, 0.0, math.inf, 0.0), [], observer)
    with pytest.raises(ValueError, match='at least one pose'):
        predict_state(10, [], x_hat, [], observer)
    with pytest.raises(ValueError, match='step_ns'):
        held_torque(0, 0, poses, x_hat, [], reference, gains, observer)
    with pytest.raises(ValueError, match='sampling_scheme'):
        held_torque(0, 10, poses, x_hat, [], reference, gains, observer, scheme='euler')
    with pytest.raises(ValueError, match='sorted'):
        torque_pieces([(10, (0.0, 0.0)), (5, (0.0, 0.0))], 0, 20)


def test_scenario_files_set_the_scheme_and_the_latency():
    document = {'/**/controller': {'ros__parameters': {
        'sampling_scheme': 'zoh', 'computation_delay': True, 'latency_compensation': False}},
        '/**/plant_simulator': {'ros__parameters': {
            'pose_latency': 0.02, 'pose_latency_jitter': 0.005, 'latency_seed': 7}}}
    scenario, unused = parse_parameters(document)
    assert (scenario.sampling_scheme, scenario.computation_delay,
            scenario.latency_compensation) == ('zoh', True, False)
    assert (scenario.pose_latency, scenario.pose_latency_jitter, scenario.latency_seed) == \
        (0.02, 0.005, 7)
    assert unused == []
    # Every scheme the schema lists is read from a file and run, and each is its own scheme:
    # their torques differ (an alias, or a scheme the simulator ignores, would give the same).
    torques = []
    for scheme in SAMPLING_SCHEMES:
        _, paper_1 = load_document('paper_1')
        paper_1.setdefault('/**/controller', {'ros__parameters': {}})['ros__parameters'][
            'sampling_scheme'] = scheme
        parsed, _ = parse_parameters(paper_1)
        assert parsed.sampling_scheme == scheme
        run = simulate_sampled(parsed, 100.0, duration=0.3)
        torques.append(run.columns['tau_1'])
    for i, first in enumerate(torques):
        for second in torques[i + 1:]:
            assert np.abs(first - second).max() > 1e-6
    with pytest.raises(ValueError, match='sampling_scheme'):
        parse_parameters({'/**/controller': {'ros__parameters': {'sampling_scheme': 'x'}}})


def test_ofc_sim_takes_the_scheme_and_latency_flags(tmp_path, capsys):
    out = tmp_path / 'run'
    assert cli.main(['--scenario', 'paper-1', '--mode', 'sampled', '--duration', '0.2',
                     '--scheme', 'zoh', '--pose-latency', '0.02', '--latency-jitter', '0.01',
                     '--latency-seed', '2', '--computation-delay',
                     '--no-latency-compensation', '--out', str(out)]) == 0
    parameters = json.loads((out / 'summary.json').read_text())['parameters']
    assert {name: parameters[name] for name in (
        'sampling_scheme', 'pose_latency', 'pose_latency_jitter', 'latency_seed',
        'computation_delay', 'latency_compensation')} == {
        'sampling_scheme': 'zoh', 'pose_latency': 0.02, 'pose_latency_jitter': 0.01,
        'latency_seed': 2, 'computation_delay': True, 'latency_compensation': False}
    assert cli.main(['--scenario', 'paper-1', '--duration', '0.2', '--pose-latency', '0.02',
                     '--out', str(tmp_path / 'c')]) == 2
    assert '--pose-latency apply to --mode sampled only' in capsys.readouterr().err
    with pytest.raises(ValueError, match='continuous'):
        simulate(load_scenario('paper-1'), 'continuous', duration=0.1, scheme='zoh')


@pytest.mark.parametrize('latency', [0.5, 0.6, 10.0])
def test_a_pose_latency_at_or_above_the_duration_is_refused(latency, tmp_path, capsys):
    scenario = load_scenario('paper-1')
    with pytest.raises(ValueError, match=r'pose_latency \(.*\) must be below the duration '
                                         r'\(0.5 s\): no pose would arrive'):
        simulate_sampled(scenario, 100.0, duration=0.5, pose_latency=latency)
    assert cli.main(['--scenario', 'paper-1', '--mode', 'sampled', '--duration', '0.5',
                     '--pose-latency', str(latency), '--out', str(tmp_path / 'run')]) == 2
    assert 'must be below the duration' in capsys.readouterr().err


def test_a_pose_latency_just_below_the_duration_runs_and_applies_a_torque():
    columns = simulate_sampled(load_scenario('paper-1'), 100.0, duration=0.5,
                               pose_latency=0.48).columns
    assert not np.any(columns['tau_1'][:48]) and np.all(columns['tau_1'][48:] != 0.0)


def straightforward_model_step(observer, eta, x_hat, tau, dt):
    """Take the predictor's RK4 step with the observer's own functions, stage by stage."""
    def rates(state):
        terms = pose_terms(observer, state[0:3])
        omega_1, omega_2 = wheel_estimate(*terms[5:9], state[3:8])
        v_hat, w_hat = observer.model.wheel_to_body(omega_1, omega_2)
        return np.array((v_hat * terms[3], v_hat * terms[4], w_hat)
                        + derivative_from_terms(observer, state[3:8], terms, tau))

    state = np.array(eta + x_hat)
    k_1 = rates(state)
    k_2 = rates(state + 0.5 * dt * k_1)
    k_3 = rates(state + 0.5 * dt * k_2)
    k_4 = rates(state + dt * k_3)
    state = state + dt / 6.0 * (k_1 + 2.0 * k_2 + 2.0 * k_3 + k_4)
    return tuple(state[0:3]), tuple(state[3:8])


def straightforward_held_torque(start_ns, step_ns, poses, x_hat, torques, reference, gains,
                                observer, scheme):
    """Return held_torque as docs/derivations.md section 14 states it: each pass afresh."""
    def law(t_ns, schedule):
        eta, predicted = poses[-1][1], x_hat
        for begin, end, tau in torque_pieces(schedule, poses[-1][0], t_ns):
            count = substep_count((end - begin) / 1e9, PREDICTION_SUBSTEP)
            for _ in range(count):
                eta, predicted = straightforward_model_step(observer, eta, predicted, tau,
                                                            (end - begin) / 1e9 / count)
        _, _, v_hat, w_hat = velocity_estimate(eta[2], predicted, observer.model)
        return control_law(t_ns / 1e9, eta, v_hat, w_hat, reference(t_ns / 1e9), gains,
                           observer.model), eta, predicted

    known = [item for item in torques if item[0] < start_ns]
    if scheme == 'zoh':
        return law(start_ns, known)
    if known:
        previous = guess = known[-1][1]
    else:
        first = law(poses[-1][0], [])[0]
        previous = guess = (first.tau_1, first.tau_2)
    for _ in range(MIDPOINT_PASSES):
        output, eta, predicted = law(start_ns + step_ns // 2, known + [(
            start_ns, tuple(0.75 * g + 0.25 * p for g, p in zip(guess, previous)))])
        guess = (output.tau_1, output.tau_2)
    return output._replace(tau_1=guess[0], tau_2=guess[1]), eta, predicted


def test_the_fast_predictor_step_is_the_observers_functions():
    observer = load_scenario('paper-2').make_observer()
    rng = np.random.default_rng(19)
    for _ in range(200):
        eta = tuple(rng.normal(scale=(2.0, 2.0, 10.0)))
        x_hat = tuple(rng.normal(scale=(2.0, 2.0, 10.0, 20.0, 20.0)))
        tau = tuple(rng.normal(scale=30.0, size=2))
        dt = float(rng.uniform(1e-4, PREDICTION_SUBSTEP))
        got = model_step(observer, eta, x_hat, tau, dt)
        expected = straightforward_model_step(observer, eta, x_hat, tau, dt)
        np.testing.assert_allclose(got[0], expected[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[1], expected[1], rtol=1e-12, atol=1e-12)


def uneven_observer():
    """paper-2's observer on a robot whose wheels differ (d22 = 1.7 d11): no two alike."""
    scenario = load_scenario('paper-2')
    params = scenario.make_model().params
    return PassiveObserver(RobotModel(replace(params, d22=1.7 * params.d11)),
                           scenario.observer_gains)


@pytest.mark.parametrize('uneven', [False, True])
def test_the_flat_predictor_step_is_the_one_rk4_bit_for_bit(uneven):
    """model_step is rk4_step over the observer's functions, unrolled for the hot path."""
    observer = uneven_observer() if uneven else load_scenario('paper-2').make_observer()

    def rates(_, state, tau):
        terms = pose_terms(observer, state[0:3])
        omega_1, omega_2 = wheel_estimate(*terms[5:9], state[3:8])
        v_hat, w_hat = observer.model.wheel_to_body(omega_1, omega_2)
        return ((v_hat * terms[3], v_hat * terms[4], w_hat)
                + derivative_from_terms(observer, state[3:8], terms, tau))

    rng = np.random.default_rng(20)
    for _ in range(200):
        eta = tuple(float(v) for v in rng.normal(scale=(2.0, 2.0, 10.0)))
        x_hat = tuple(float(v) for v in rng.normal(scale=(2.0, 2.0, 10.0, 20.0, 20.0)))
        tau = tuple(float(v) for v in rng.normal(scale=30.0, size=2))
        dt = float(rng.uniform(1e-4, PREDICTION_SUBSTEP))
        state = rk4_step(lambda t, z: rates(t, z, tau), 0.0, eta + x_hat, dt)
        assert model_step(observer, eta, x_hat, tau, dt) == (state[0:3], state[3:8])


@pytest.mark.parametrize('scheme', SAMPLING_SCHEMES)
def test_held_torque_is_the_straightforward_scheme_over_random_states(scheme):
    """The fused passes (one prediction to t_a, one flat step) give the scheme's torque."""
    scenario = load_scenario('paper-1')
    observer, gains = scenario.make_observer(), scenario.controller_gains
    reference = scenario.make_reference().sample
    rng = np.random.default_rng(2004)
    for _ in range(60):
        step_ns = int(rng.choice([1_000_000, 2_000_000, 10_000_000, 100_000_000]))
        stamp = int(rng.integers(1, 30_000)) * 1_000_000
        ref = reference(stamp / 1e9)
        eta = (ref.x_d + rng.normal(scale=0.3), ref.y_d + rng.normal(scale=0.3),
               ref.phi_d + rng.normal(scale=0.3))
        x_hat = tuple(np.add(eta, rng.normal(scale=0.05, size=3))) + tuple(
            rng.normal(scale=8.0, size=2))
        start_ns = stamp + int(rng.choice([0, 1, 2, 3])) * step_ns // 2
        torques = [(stamp - k * step_ns, tuple(rng.normal(scale=20.0, size=2)))
                   for k in range(int(rng.integers(0, 4)), 0, -1)]
        torques += [(stamp + k * step_ns // 2, tuple(rng.normal(scale=20.0, size=2)))
                    for k in range(int(rng.integers(0, 3)))]
        torques = sorted(set(torques))
        got = held_torque(start_ns, step_ns, [(stamp - step_ns, eta), (stamp, eta)], x_hat,
                          torques, reference, gains, observer, scheme)
        output, eta_p, x_hat_p = straightforward_held_torque(
            start_ns, step_ns, [(stamp, eta)], x_hat, torques, reference, gains, observer,
            scheme)
        np.testing.assert_allclose(got.eta, eta_p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.x_hat, x_hat_p, rtol=1e-12, atol=1e-12)
        if scheme == 'midpoint':
            # hold_correction is added on top of the last pass's torque.
            known = [item for item in torques if item[0] < start_ns]
            expected = hold_correction((output.tau_1, output.tau_2), known, start_ns, step_ns,
                                       observer.model)
        else:
            expected = (output.tau_1, output.tau_2)
        np.testing.assert_allclose((got.output.tau_1, got.output.tau_2), expected, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(got.output[2:], output[2:], rtol=1e-12, atol=1e-12)
