"""Tests of the baseline controllers and of the ``controller=`` hook of the simulators."""

import json
import math

import numpy as np
from ofc_robot import cli
from ofc_robot.baselines import (CONTROLLERS, finite_difference_velocity, KanayamaGains,
                                 KanayamaPI, saturate, wheel_pi_step, WheelSpeedPI)
from ofc_robot.batch import simulate_batch
from ofc_robot.controller import control_law
from ofc_robot.model import RobotModel
from ofc_robot.reference import NearestBranch
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate, simulate_sampled, TRAJECTORY_COLUMNS
import pytest


def paper_1_before_the_impact(**changes):
    """Return paper-1 up to just before the impact at 30 s."""
    return load_scenario('paper-1').with_changes(**{'duration': 29.0, **changes})


def test_state_feedback_converges_and_meets_the_paper_law_once_the_observer_has():
    # Moving wheels at the start, which the observer's X_hat(0) = 0 gets wrong.
    scenario = paper_1_before_the_impact(initial_wheel_speeds=(3.0, 1.0))
    # The law sampled at t_k, as the baseline is (not the default midpoint scheme).
    paper = simulate_sampled(scenario, scheme='zoh').columns
    state = simulate_sampled(scenario, controller='state-feedback').columns
    t = state['t']
    # The law is fed the true velocities, not the estimates.
    np.testing.assert_allclose(state['v_hat'], state['v'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(state['w_hat'], state['w'], rtol=0, atol=1e-12)
    assert state['err_norm'][-1] < 1e-3
    early = t < 1.0
    late = t > 10.0
    torque_gap = np.abs(paper['tau_1'] - state['tau_1'])
    # The observer's initial error makes the laws differ, then the difference dies out.
    assert torque_gap[early].max() > 1.0
    assert torque_gap[late].max() < 1e-3 * np.abs(paper['tau_1']).max()
    assert np.abs(paper['err_norm'] - state['err_norm'])[late].max() < 1e-4
    assert paper['obs_err_norm'][late].max() < 0.05


@pytest.mark.parametrize('speed, radius, initial_pose', [
    (0.4, 2.0, (1.0, -1.0, 1.0)),   # config/circle.yaml
    (0.2, 1.0, (0.0, 0.6, 0.0)),
    (0.8, 4.0, (-1.0, -1.0, -1.0)),
    (0.4, -2.0, (0.5, 0.5, 3.0)),   # clockwise, starting backwards
])
def test_kanayama_pi_tracks_a_circle(speed, radius, initial_pose):
    scenario = load_scenario('circle').with_changes(
        profile={'type': 'circle', 'speed': speed, 'radius': radius},
        initial_pose=initial_pose, duration=30.0, rate_hz=100.0)
    columns = simulate_sampled(scenario, controller='kanayama-pi').columns
    after_transient = columns['t'] >= 20.0
    # Kanayama's law sees the heading through sin and cos: it may settle a turn away.
    heading = np.angle(np.exp(1j * columns['phi_e']))
    error = np.hypot(np.hypot(columns['x_e'], columns['y_e']), heading)
    assert error[0] > 0.5
    assert error[after_transient].max() < 1e-3
    limit = WheelSpeedPI().torque_limit
    assert np.abs(columns['tau_1']).max() <= limit and np.abs(columns['tau_2']).max() <= limit


def test_kanayama_pi_cannot_park():
    # v_d = w_d = 0: the law is v_c = k_x e_x, w_c = 0, so the heading error stays.
    scenario = load_scenario('parking').with_changes(duration=20.0)
    columns = simulate_sampled(scenario, controller='kanayama-pi').columns
    assert abs(columns['phi_e'][-1] - columns['phi_e'][0]) < 1e-3
    assert abs(columns['x_e'][-1]) < 1e-3  # only the error along the heading goes
    assert math.hypot(columns['x_e'][-1], columns['y_e'][-1]) > 0.9


@pytest.mark.parametrize('v, w', [(0.5, 0.0), (1.0, 1.0), (-0.3, -2.0), (0.0, 0.7)])
def test_finite_differences_recover_the_velocities_of_an_arc(v, w):
    dt = 0.1  # long, so that the chord differs from the arc by 4e-4 at 1 rad/s
    phi_0 = 0.3

    def pose(t):
        if w == 0.0:
            return (v * t * math.cos(phi_0), v * t * math.sin(phi_0), phi_0)
        radius = v / w
        phi = phi_0 + w * t
        return (radius * (math.sin(phi) - math.sin(phi_0)),
                -radius * (math.cos(phi) - math.cos(phi_0)), phi)

    got = finite_difference_velocity(pose(1.0), pose(1.0 + dt), dt)
    # The chord alone would be 1.7e-3 short at 2 rad/s; the arc correction leaves O(h^4).
    np.testing.assert_allclose(got, (v, w), rtol=1e-5, atol=1e-12)
    batched = finite_difference_velocity(np.array([pose(1.0)] * 2).T,
                                         np.array([pose(1.0 + dt)] * 2).T, dt, np)
    np.testing.assert_allclose(np.array(batched).T, [got, got], rtol=1e-14)


def test_saturate_is_a_clip():
    values = np.random.default_rng(3).normal(0.0, 10.0, 1000)
    np.testing.assert_array_equal(saturate(values, 5.0, np), np.clip(values, -5.0, 5.0))
    assert saturate(7.0, 5.0) == 5.0 and saturate(-7.0, 5.0) == -5.0 and saturate(2.0, 5.0) == 2.0


def wheel_response(set_points, tracking_time, dt=0.01, limit=200.0):
    """Run one PI loop on the paper's wheel ``m11 omega_dot = tau - d omega`` (exact ZOH)."""
    model = RobotModel()
    k_p, k_i, _ = WheelSpeedPI(torque_limit=limit).gains(model)
    pole = math.exp(-model.params.d11 / model.m11 * dt)
    omega = integral = 0.0
    torques, speeds, integrals = [], [], []
    for set_point in set_points:
        torque, integral = wheel_pi_step(integral, set_point, omega, dt, k_p, k_i,
                                         tracking_time, limit)
        omega = pole * omega + (1.0 - pole) * torque / model.params.d11
        torques.append(torque)
        speeds.append(omega)
        integrals.append(integral)
    return np.array(torques), np.array(speeds), np.array(integrals)


def test_the_wheel_loop_stays_within_the_limit_and_does_not_wind_up():
    # 40 rad/s needs 400 N m against the damping: the 200 N m limit holds 20 rad/s at most.
    set_points = np.r_[np.full(500, 40.0), np.full(300, 10.0)]
    tracking_time = WheelSpeedPI().gains(RobotModel())[2]
    torques, speeds, integrals = wheel_response(set_points, tracking_time)
    assert np.abs(torques).max() <= 200.0
    assert torques[400:500].min() == 200.0  # saturated
    # Back-calculation holds the integrator at the limit while saturated ...
    np.testing.assert_allclose(integrals[400:500], 200.0, rtol=1e-6)
    # ... so that the speed settles on the new set point within 0.5 s, without undershoot.
    assert speeds[500:].min() > 10.0 - 0.05
    assert np.abs(speeds[550:] - 10.0).max() < 0.05
    # Without it (an infinite back-calculation time) the integrator winds up: stuck at 20.
    _, wound_speeds, wound_integrals = wheel_response(set_points, math.inf)
    assert wound_integrals[499] > 10 * 200.0
    assert np.abs(wound_speeds[550:] - 10.0).max() > 5.0, 'the test must see windup'


def test_kanayama_pi_rejects_a_sample_period_longer_than_the_anti_windup_time():
    with pytest.raises(ValueError, match='anti-windup'):
        KanayamaPI(RobotModel(), 0.1)


def test_critically_damped_gains():
    gains = KanayamaGains.critically_damped(1.0, 0.5)
    assert gains == KanayamaGains()
    assert gains.k_phi == pytest.approx(2.0 * math.sqrt(gains.k_y))
    with pytest.raises(ValueError, match='k_y'):
        KanayamaGains(k_y=0.0)


@pytest.mark.parametrize('name', ['Kanayama', 'state_feedback', '', None])
def test_unknown_controllers_are_rejected(name):
    scenario = paper_1_before_the_impact(duration=1.0)
    with pytest.raises(ValueError, match='controller must be one of'):
        simulate_sampled(scenario, controller=name)
    with pytest.raises(ValueError, match='controller must be one of'):
        simulate_batch([scenario], controller=name)


def test_the_default_controller_is_the_paper_law_on_the_observer_estimates():
    scenario = paper_1_before_the_impact(duration=5.0, initial_wheel_speeds=(3.0, 1.0))
    for scheme in ('midpoint', 'zoh'):
        default = simulate_sampled(scenario, scheme=scheme).columns
        explicit = simulate_sampled(scenario, scheme=scheme, controller='paper').columns
        for name in TRAJECTORY_COLUMNS:
            np.testing.assert_array_equal(default[name], explicit[name], err_msg=name)
    columns = default
    # With zoh, each logged torque is control_law of the logged pose and estimates.
    model = scenario.make_model()
    reference = NearestBranch(scenario.make_reference(), scenario.initial_pose[2])
    for k in range(0, columns['t'].size, 37):
        t = float(columns['t'][k])
        eta = tuple(float(columns[name][k]) for name in ('x', 'y', 'phi'))
        output = control_law(t, eta, float(columns['v_hat'][k]), float(columns['w_hat'][k]),
                             reference.sample(t), scenario.controller_gains, model)
        assert (output.tau_1, output.tau_2) == (columns['tau_1'][k], columns['tau_2'][k])
    assert np.abs(columns['v_hat'] - columns['v']).max() > 0.1, 'the estimates must differ'


@pytest.mark.parametrize('controller, scheme', [
    (name, scheme) for name in CONTROLLERS
    for scheme in (('zoh', 'midpoint') if name == 'paper' else (None,))])
def test_the_batch_runs_each_controller_as_simulate_sampled(controller, scheme):
    base = paper_1_before_the_impact(duration=3.0)
    other = base.with_changes(initial_pose=(-1.0, 1.0, 0.5), initial_wheel_speeds=(1.0, 0.0))
    batch = simulate_batch([base, other], controller=controller, scheme=scheme)
    for index, scenario in enumerate((base, other)):
        # The paper's law under both schemes; a baseline takes no scheme (it does not apply).
        options = {'scheme': scheme} if scheme else {}
        expected = simulate_sampled(scenario, controller=controller, **options).columns
        got = batch.run(index).columns
        for name in TRAJECTORY_COLUMNS:
            np.testing.assert_allclose(got[name], expected[name], rtol=1e-9, atol=1e-9,
                                       err_msg=f'{controller} run {index}: {name}')


def test_ofc_sim_runs_a_baseline_in_the_sampled_mode_only(tmp_path, capsys):
    out = tmp_path / 'kanayama'
    assert cli.main(['--scenario', 'circle', '--mode', 'sampled', '--duration', '1',
                     '--controller', 'kanayama-pi', '--out', str(out)]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['controller'] == 'kanayama-pi' and summary['all_finite']
    scenario = load_scenario('circle')
    expected = simulate(scenario, 'sampled', duration=1.0, controller='kanayama-pi')
    paper = simulate(scenario, 'sampled', duration=1.0)
    torque = np.abs(expected.columns['tau_1']).max()
    assert summary['max_abs_torque'] >= torque > np.abs(paper.columns['tau_1']).max()
    capsys.readouterr()
    assert cli.main(['--scenario', 'circle', '--controller', 'state-feedback', '--out',
                     str(tmp_path / 'continuous')]) == 2
    assert '--controller apply to --mode sampled only' in capsys.readouterr().err


@pytest.mark.parametrize('controller', [name for name in CONTROLLERS if name != 'paper'])
@pytest.mark.parametrize('flags, named', [
    (['--scheme', 'midpoint'], "scheme='midpoint'"), (['--scheme', 'zoh'], "scheme='zoh'"),
    (['--no-latency-compensation'], 'latency_compensation=False')])
def test_a_scheme_or_latency_compensation_given_with_a_baseline_is_refused(
        tmp_path, capsys, controller, flags, named):
    scenario = paper_1_before_the_impact(duration=1.0)
    option = {'scheme': flags[1]} if flags[0] == '--scheme' else {'latency_compensation': False}
    with pytest.raises(ValueError, match=f'{controller!r}.*do not apply to it, got {named}'):
        simulate_sampled(scenario, controller=controller, **option)
    out = tmp_path / 'out'
    assert cli.main(['--scenario', 'circle', '--mode', 'sampled', '--duration', '0.1',
                     '--controller', controller, *flags, '--out', str(out)]) == 2
    assert 'do not apply to it' in capsys.readouterr().err
    assert not out.exists()
