"""
Tests of the batch simulator: each run must be simulate_sampled of its scenario, to round-off.

Why round-off is the only possible difference: the batch evaluates, for every run, the same
sequence of IEEE operations as the scalar code (same operands, same order, same association),
on numpy arrays instead of Python floats; ``+ - * / sqrt`` are correctly rounded in both, and
the only functions that may differ (by an ulp) are the transcendental ones (numpy's ``cos``,
``sin``, ``arcsin``, ``tanh``, ``exp``, ``log1p`` against ``math``'s). On this machine numpy
calls the same libm and most columns agree bit for bit; the tolerance 1e-10 leaves room for
another libm or for SIMD implementations of these functions.
"""

import math

import numpy as np
from ofc_robot import batch, controller, model, observer, sampled_loop, simulation, transform
from ofc_robot.batch import BatchRun, simulate_batch, VECTORIZE_REFERENCES_FROM
from ofc_robot.controller import ControllerGains
from ofc_robot.model import RobotModel, RobotParameters
from ofc_robot.observer import ObserverGains
from ofc_robot.sampled_loop import arrival_delays_ns, newest_pose_stamps
from ofc_robot.scenario import load_scenario, PoseEvent, Scenario
from ofc_robot.simulation import simulate_sampled, TRAJECTORY_COLUMNS
import pytest

RATE_HZ = 200.0
TOLERANCE = {'rtol': 1e-10, 'atol': 1e-10}


def single_robot(run, rate_hz, duration, monkeypatch, observer_method=None, scheme=None):
    """
    Return simulate_sampled of a BatchRun: mismatched plant, noise and torque limit as the batch.

    simulate_sampled knows of one model and no torque limit: the mismatched plant replaces
    advance_plant, and the limit saturates what held_torque returns, so that the loop sends,
    keeps for its prediction and applies the saturated torque, as the controller node does.
    """
    rng = np.random.default_rng(run.noise_seed)

    def noisy(t, eta):
        # The plant simulator node's noise: one draw of three per sample, in order.
        return tuple(np.add(eta, rng.normal(0.0, run.pose_noise_std)))

    measure = noisy if run.noisy else None
    with monkeypatch.context() as patch:
        if run.plant_robot is not None:
            original = simulation.advance_plant
            plant = RobotModel(run.plant_robot)

            def advance_plant(state, tau, start_ns, end_ns, model, events, max_substep):
                return original(state, tau, start_ns, end_ns, plant, events, max_substep)

            # simulate_sampled looks advance_plant up in its module at every step.
            patch.setattr(simulation, 'advance_plant', advance_plant)
        if run.torque_limit is not None:
            held_torque, limit = sampled_loop.held_torque, run.torque_limit

            def saturated(*args, **kwargs):
                held = held_torque(*args, **kwargs)
                output = held.output._replace(
                    tau_1=min(limit, max(-limit, held.output.tau_1)),
                    tau_2=min(limit, max(-limit, held.output.tau_2)))
                return held._replace(output=output)

            # SampledLaw.compute looks held_torque up in its module at every torque.
            patch.setattr(sampled_loop, 'held_torque', saturated)
        result = simulate_sampled(run.scenario, rate_hz, observer_method, duration, measure,
                                  scheme=scheme)
    if run.plant_robot is not None:
        # The logged true velocities are the plant's; simulate_sampled logs the nominal
        # model's (it knows of one model only).
        v, w = plant.wheel_to_body(result.columns['omega_1'], result.columns['omega_2'])
        result.columns['v'], result.columns['w'] = v, w
    return result


def assert_same_runs(batch, runs, rate_hz, duration, monkeypatch, observer_method=None,
                     scheme=None):
    """Compare every column of every run of ``batch`` with the single-robot simulator."""
    for index, run in enumerate(runs):
        expected = single_robot(run, rate_hz, duration, monkeypatch, observer_method,
                                scheme).columns
        got = batch.run(index).columns
        assert set(got) == set(TRAJECTORY_COLUMNS)
        for name in TRAJECTORY_COLUMNS:
            values = got[name]
            if run.torque_limit is not None and name in ('tau_1', 'tau_2'):
                # The batch records the law's torque, the scalar loop here the saturated one.
                values = np.clip(values, -run.torque_limit, run.torque_limit)
            np.testing.assert_allclose(values, expected[name], **TOLERANCE,
                                       err_msg=f'run {index}, column {name}')


def varied_paper_1_runs():
    """Return runs of paper-1 that differ in everything a batch allows."""
    base = load_scenario('paper-1')
    return [
        BatchRun(base),
        BatchRun(base.with_changes(initial_pose=(-1.0, 1.5, 0.4),
                                   initial_estimate=(-0.5, 0.5, 0.1, 0.2, -0.1),
                                   reference_pose=(0.5, -0.2, 0.1))),
        BatchRun(base.with_changes(
            initial_wheel_speeds=(1.0, -0.5),
            controller_gains=ControllerGains(c1=1.5, c2=2.5, c3=3.0, c4=1.0, delta_v=0.2,
                                             delta_w=0.05, lambda1=0.6, lambda2=0.2,
                                             lambda3=0.8),
            reference_pose=(0.0, 1.0, -0.3))),
        BatchRun(base.with_changes(
            observer_gains=ObserverGains(k01=(2.0, 1.5, 1.0), p01=(1.0, 2.0, 1.0),
                                         p02=(1.0, 1.1)),
            profile={'type': 'tanh_stop', 'speed': 0.4, 't_s': 3.0})),
        BatchRun(base.with_changes(robot=RobotParameters(m_c=28.0, I_c=14.0, d11=9.0,
                                                         d22=11.0),
                                   reference_pose=(-0.5, 0.0, 0.2))),
        # Model mismatch: the plant is heavier and more damped than the observer believes.
        BatchRun(base, plant_robot=RobotParameters(m_c=33.0, d11=11.0, d22=10.5)),
        BatchRun(base, pose_noise_std=(0.01, 0.02, 0.005), noise_seed=7),
        # An event inside a sample period (the step is split) and two in the same period.
        BatchRun(base.with_changes(events=(PoseEvent(1.2345, 'phi', 0.3, 'add'),
                                           PoseEvent(2.0, 'x', -1.0, 'set'),
                                           PoseEvent(3.0012, 'y', 0.2, 'add'),
                                           PoseEvent(3.0031, 'x', 0.1, 'add'))),
                 pose_noise_std=0.003, noise_seed=11),
    ]


def test_every_run_of_a_batch_is_the_single_robot_simulation(monkeypatch):
    runs = varied_paper_1_runs()
    batch = simulate_batch(runs, rate_hz=RATE_HZ, duration=5.0)
    assert batch.t.shape == (1001,)
    assert batch.columns['err_norm'].shape == (len(runs), 1001)
    assert not batch.failures
    assert_same_runs(batch, runs, RATE_HZ, 5.0, monkeypatch)


@pytest.mark.parametrize('method', ['euler', 'rk4-zoh', 'rk4-foh-substeps'])
def test_other_observer_methods_match_too(monkeypatch, method):
    runs = varied_paper_1_runs()[:3]
    batch = simulate_batch(runs, rate_hz=RATE_HZ, observer_method=method, duration=1.0)
    assert batch.observer_method == method
    assert_same_runs(batch, runs, RATE_HZ, 1.0, monkeypatch, method)


def scaled(function, factor):
    """Return ``function`` with every entry of its tuple result multiplied by ``factor``."""
    def changed(*args, **kwargs):
        return tuple(factor * value for value in function(*args, **kwargs))
    return changed


@pytest.mark.parametrize('module, name', [
    (controller, 'torque_from_inputs'), (controller, 'alpha_v_and_rate'),
    (observer, 'derivative_from_terms'), (model, 'plant_derivative'),
    (transform, 'q_entries')])
def test_a_change_to_an_equation_reaches_the_batch_and_the_scalar_loop(monkeypatch, module,
                                                                       name):
    # One implementation of each equation: changed in one place, both simulators follow.
    runs = varied_paper_1_runs()[:2]
    before = simulate_batch(runs, rate_hz=RATE_HZ, duration=0.5)
    monkeypatch.setattr(module, name, scaled(getattr(module, name), 0.9))
    batch = simulate_batch(runs, rate_hz=RATE_HZ, duration=0.5)
    assert np.abs(batch.columns['x'] - before.columns['x']).max() > 1e-6
    assert_same_runs(batch, runs, RATE_HZ, 0.5, monkeypatch)


def test_tracking_parking_and_the_impact_match_in_a_short_paper_1(monkeypatch):
    # paper-1 compressed in time: slows down at 1.5 s, impact on y at 2.5 s, default 100 Hz.
    base = load_scenario('paper-1').with_changes(
        profile={'type': 'tanh_stop', 'speed': 0.5, 't_s': 1.5},
        events=(PoseEvent(2.5, 'y', 1.5, 'set'),), duration=4.0)
    runs = [BatchRun(base), BatchRun(base.with_changes(initial_pose=(-1.0, 2.5, 0.5)))]
    batch = simulate_batch(runs)
    assert batch.rate_hz == base.rate_hz
    assert_same_runs(batch, runs, None, None, monkeypatch)
    y = batch.columns['y'][:, batch.t.searchsorted(2.5)]
    np.testing.assert_array_equal(y, [1.5, 1.5])


def test_vectorized_references_match_virtual_robot_sample(monkeypatch):
    base = Scenario(duration=2.0, initial_pose=(-0.5, 0.5, 0.3))
    profiles = [{'type': 'line', 'speed': 0.3}, {'type': 'circle', 'speed': 0.4, 'radius': 2.0},
                {'type': 'circle', 'speed': 0.3, 'radius': -1.5},
                {'type': 'spin', 'yaw_rate': 0.2}, {'type': 'parking'},
                {'type': 'figure_eight', 'speed': 0.3, 'period': 20.0},
                {'type': 'tanh_stop', 'speed': 0.4, 't_s': 1.0}]
    runs = [BatchRun(base.with_changes(profile=p, reference_pose=(0.1 * i, -0.1 * i, 0.2 * i)))
            for i, p in enumerate(profiles)]
    assert sum(p['type'] in ('line', 'circle', 'spin', 'parking') for p in profiles) \
        >= VECTORIZE_REFERENCES_FROM
    batch = simulate_batch(runs)
    assert_same_runs(batch, runs, None, None, monkeypatch)


def test_the_reference_yaw_is_taken_on_the_branch_nearest_the_robot(monkeypatch):
    # As simulate_sampled (NearestBranch): whole turns between the initial yaws are dropped.
    base = load_scenario('paper-1').with_changes(duration=1.0)
    runs = [BatchRun(base.with_changes(initial_pose=(-2.0, 2.0, yaw)))
            for yaw in (-0.5 + 2.0 * math.pi, 4.0, -0.5, -9.0)]
    shared = simulate_batch(runs)
    assert_same_runs(shared, runs, None, None, monkeypatch)
    assert abs(shared.columns['phi_e'][0, 0] + 0.5) < 1e-12
    # The same with one reference per run (the vectorized closed forms).
    runs = [BatchRun(run.scenario.with_changes(reference_pose=(0.0, 0.1 * i, 0.0)))
            for i, run in enumerate(runs)]
    assert_same_runs(simulate_batch(runs), runs, None, None, monkeypatch)


def test_record_keeps_only_the_columns_asked_for():
    runs = varied_paper_1_runs()[:2]
    batch = simulate_batch(runs, rate_hz=RATE_HZ, duration=0.5, record=('err_norm', 'tau_1'))
    assert set(batch.columns) == {'err_norm', 'tau_1'}
    full = simulate_batch(runs, rate_hz=RATE_HZ, duration=0.5)
    for name in ('err_norm', 'tau_1'):
        np.testing.assert_array_equal(batch.columns[name], full.columns[name])
    result = batch.run(1)
    assert set(result.columns) == {'t', 'err_norm', 'tau_1'}
    assert result.mode == 'sampled' and result.scenario is runs[1].scenario
    assert len(batch) == 2


def test_a_run_does_not_depend_on_the_others():
    runs = varied_paper_1_runs()
    alone = simulate_batch(runs[6:7], rate_hz=RATE_HZ, duration=1.0)
    together = simulate_batch(runs, rate_hz=RATE_HZ, duration=1.0)
    for name in TRAJECTORY_COLUMNS[1:]:
        np.testing.assert_allclose(together.columns[name][6], alone.columns[name][0],
                                   **TOLERANCE)


def diverging_runs():
    """Return three runs of which the second overflows in its first plant step."""
    base = load_scenario('paper-1').with_changes(duration=0.1)
    return [base, base.with_changes(initial_wheel_speeds=(1e160, -1e160)), base]


def test_a_non_finite_run_raises_naming_the_run_and_the_field():
    with pytest.raises(ValueError, match=r'run 1 \(paper-1\): plant state .* is not finite'):
        simulate_batch(diverging_runs(), rate_hz=RATE_HZ)


def test_a_non_finite_run_can_be_flagged_instead():
    runs = diverging_runs()
    batch = simulate_batch(runs, rate_hz=RATE_HZ, on_non_finite='flag')
    assert list(batch.failures) == [1]
    assert 'plant state' in batch.failures[1]
    assert np.isnan(batch.columns['x'][1, 1:]).all()
    assert np.isfinite(batch.columns['x'][1, 0])
    good = simulate_batch([runs[0]], rate_hz=RATE_HZ)
    for index in (0, 2):
        np.testing.assert_array_equal(batch.columns['err_norm'][index],
                                      good.columns['err_norm'][0])


@pytest.mark.parametrize('name, change', [
    ('rate_hz', {'rate_hz': 50.0}), ('duration', {'duration': 3.0}),
    ('observer_method', {'observer_method': 'euler'}), ('max_substep', {'max_substep': 2e-3})])
def test_runs_must_share_the_time_grid(name, change):
    base = load_scenario('paper-1')
    with pytest.raises(ValueError, match=f'{name} must be the same for every run.*run 1'):
        simulate_batch([base, base.with_changes(**change)])


def test_an_override_lifts_the_shared_field_check():
    base = load_scenario('paper-1')
    batch = simulate_batch([base, base.with_changes(rate_hz=50.0)], rate_hz=RATE_HZ,
                           duration=0.05, record=('x',))
    assert batch.columns['x'].shape == (2, 11)


@pytest.mark.parametrize('kwargs, message', [
    ({'record': ('err_norm', 'nope')}, 'unknown column'),
    ({'on_non_finite': 'ignore'}, 'on_non_finite'),
    ({'observer_method': 'rk2'}, 'observer_method'),
    ({'duration': -1.0}, 'duration'),
    ({'rate_hz': 0.0}, 'rate_hz')])
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        simulate_batch([load_scenario('paper-1')], **kwargs)


def test_an_empty_batch_is_refused():
    with pytest.raises(ValueError, match='at least one'):
        simulate_batch([])


@pytest.mark.parametrize('kwargs, message', [
    ({'scenario': 'paper-1'}, 'scenario must be a Scenario'),
    ({'plant_robot': {'m_c': 30.0}}, 'plant_robot'),
    ({'pose_noise_std': -0.1}, 'pose_noise_std'),
    ({'pose_noise_std': (0.1, 0.1)}, 'pose_noise_std'),
    ({'pose_noise_std': 0.1}, 'noise_seed'),
    ({'pose_noise_std': 0.1, 'noise_seed': -3}, 'noise_seed')])
def test_bad_runs_are_named(kwargs, message):
    kwargs.setdefault('scenario', load_scenario('paper-1'))
    with pytest.raises(ValueError, match=message):
        BatchRun(**kwargs)


@pytest.mark.parametrize('scheme', ['midpoint', 'zoh'])
def test_a_torque_limit_saturates_what_the_plant_the_observer_and_the_scheme_get(
        monkeypatch, scheme):
    # paper-1 asks for more than 100 N m at the start: a 15 N m limit binds for a while.
    base = load_scenario('paper-1').with_changes(duration=2.0, sampling_scheme=scheme)
    limit = 15.0
    runs = [BatchRun(base, torque_limit=limit), BatchRun(base),
            BatchRun(base.with_changes(pose_latency=0.02), torque_limit=limit),
            BatchRun(base, plant_robot=RobotParameters(m_c=33.0), torque_limit=2.0 * limit)]
    batch = simulate_batch(runs, rate_hz=RATE_HZ)
    assert np.abs(batch.columns['tau_1'][0]).max() > 2.0 * limit, 'the limit must bind'
    assert_same_runs(batch, runs, RATE_HZ, None, monkeypatch)
    unlimited = simulate_batch(runs[1:2], rate_hz=RATE_HZ)
    np.testing.assert_array_equal(batch.columns['x'][1], unlimited.columns['x'][0])
    assert np.abs(batch.columns['x'][0] - batch.columns['x'][1]).max() > 1e-3


@pytest.mark.parametrize('limit', [0.0, -1.0, math.nan])
def test_a_torque_limit_must_be_positive(limit):
    with pytest.raises(ValueError, match='torque_limit'):
        BatchRun(load_scenario('paper-1'), torque_limit=limit)


def latency_runs(base):
    """Return runs of ``base`` whose poses arrive late, each by its own latency and jitter."""
    return [BatchRun(base), BatchRun(base.with_changes(pose_latency=0.02)),
            BatchRun(base.with_changes(pose_latency=0.035, pose_latency_jitter=0.02,
                                       latency_seed=3)),
            BatchRun(base.with_changes(pose_latency_jitter=0.03, latency_seed=5,
                                       initial_pose=(-1.0, 1.0, 0.3))),
            BatchRun(base.with_changes(pose_latency=0.011), pose_noise_std=0.002,
                     noise_seed=4, plant_robot=RobotParameters(d11=6.0, d22=4.0))]


@pytest.mark.parametrize('scheme', ['midpoint', 'zoh'])
@pytest.mark.parametrize('loop', [{}, {'computation_delay': True},
                                  {'latency_compensation': False}])
def test_latency_drawn_per_run_matches_the_single_robot_loop(monkeypatch, scheme, loop):
    # Runs whose newest pose is of another age at a sample take the steps of their own loop.
    base = load_scenario('paper-1').with_changes(duration=1.5, sampling_scheme=scheme, **loop)
    runs = latency_runs(base)
    batch = simulate_batch(runs)
    assert not batch.failures
    assert_same_runs(batch, runs, None, None, monkeypatch)
    # The latency matters: the late runs differ from the first.
    late = simulate_batch([BatchRun(run.scenario.with_changes(pose_latency=0.0,
                                                              pose_latency_jitter=0.0))
                           for run in runs[1:3]])
    assert np.abs(late.columns['x'] - batch.columns['x'][1:3]).max() > 1e-4


def test_paper_2_with_mismatch_matches_in_both_schemes(monkeypatch):
    base = load_scenario('paper-2').with_changes(duration=3.0)
    plant = RobotParameters(m_c=36.0, I_c=12.0, d11=6.0, d22=4.0)
    for scheme in ('midpoint', 'zoh'):
        runs = [BatchRun(base.with_changes(sampling_scheme=scheme), plant_robot=plant),
                BatchRun(base.with_changes(sampling_scheme=scheme,
                                           initial_pose=(0.5, -0.5, 1.0)),
                         plant_robot=RobotParameters(m_c=24.0, d11=4.0, d22=6.0))]
        batch = simulate_batch(runs)
        expected = [single_robot(run, None, None, monkeypatch).columns for run in runs]
        for index in range(len(runs)):
            # The err_norm rows, to 1e-9, as the brief of issue 18 asks.
            np.testing.assert_allclose(batch.columns['err_norm'][index],
                                       expected[index]['err_norm'], rtol=0.0, atol=1e-9)
        assert_same_runs(batch, runs, None, None, monkeypatch)


def test_the_batch_runs_the_scheme_that_the_scenario_asks_for(monkeypatch):
    base = load_scenario('paper-1').with_changes(duration=1.0)
    midpoint = simulate_batch([base], RATE_HZ)
    zoh = simulate_batch([base.with_changes(sampling_scheme='zoh')], RATE_HZ)
    overridden = simulate_batch([base], RATE_HZ, scheme='zoh')
    np.testing.assert_array_equal(overridden.columns['x'], zoh.columns['x'])
    assert np.abs(midpoint.columns['x'] - zoh.columns['x']).max() > 1e-6
    assert_same_runs(midpoint, [BatchRun(base)], RATE_HZ, None, monkeypatch)
    assert_same_runs(zoh, [BatchRun(base)], RATE_HZ, None, monkeypatch, scheme='zoh')


@pytest.mark.parametrize('change', [
    {'sampling_scheme': 'zoh'}, {'computation_delay': True}, {'latency_compensation': False}])
def test_runs_must_share_what_every_sample_does(change):
    base = load_scenario('paper-1')
    name = next(iter(change))
    with pytest.raises(ValueError, match=f'{name} must be the same for every run.*run 1'):
        simulate_batch([base, base.with_changes(**change)], duration=0.05, record=('x',))


@pytest.mark.parametrize('change', [
    {'pose_latency': 0.02}, {'pose_latency_jitter': 0.01}, {'computation_delay': True}])
def test_a_baseline_with_latency_is_refused(change):
    base = load_scenario('paper-1').with_changes(**change)
    name = next(iter(change))
    with pytest.raises(ValueError, match=f'run 0 .*kanayama-pi.* with {name}'):
        simulate_batch([base], duration=0.05, controller='kanayama-pi')


def test_a_latency_beyond_the_duration_is_refused():
    base = load_scenario('paper-1')
    with pytest.raises(ValueError, match='run 1 .*pose_latency .* below the duration'):
        simulate_batch([base, base.with_changes(pose_latency=0.2)], duration=0.1)


def test_planned_goals_run_in_a_batch_as_alone_and_recovery_is_refused(monkeypatch):
    goal = {'type': 'goals', 'goals': {'time': [0.0], 'x': [0.0], 'y': [0.0], 'yaw': [0.0]}}
    runs = [BatchRun(Scenario(name='behind', initial_pose=(1.5, 0.0, 0.0),
                              reference_pose=(1.5, 0.0, 0.0), duration=3.0, profile=goal)),
            BatchRun(Scenario(name='parking', duration=3.0))]
    assert_same_runs(simulate_batch(runs, RATE_HZ), runs, RATE_HZ, 3.0, monkeypatch)
    with pytest.raises(ValueError, match='recovery.enabled'):
        simulate_batch([load_scenario('goals')])


@pytest.mark.parametrize('latency, jitter, seed', [
    (0.0, 0.0, 0), (0.02, 0.0, 0), (0.013, 0.0, 0), (0.0, 0.03, 5), (0.011, 0.045, 3)])
def test_the_batch_delay_line_gives_the_newest_stamps_of_pose_delay_line(latency, jitter, seed):
    # Jitter above the period: poses overtake each other, and the newest never goes back.
    step_ns, steps = 10_000_000, 400
    scenario = load_scenario('paper-1').with_changes(
        pose_latency=latency, pose_latency_jitter=jitter, latency_seed=seed)
    line = batch._DelayLine([load_scenario('paper-1'), scenario], step_ns, steps)
    expected = newest_pose_stamps([k * step_ns for k in range(steps + 1)], latency, jitter,
                                  seed)
    got = []
    for k in range(steps + 1):
        line.send(k, np.zeros((3, 2)))
        newest = line.newest(k)[0]
        assert newest[0] == k, 'the run without latency has the pose of t_k'
        got.append(None if newest[1] < 0 else int(newest[1]) * step_ns)
    assert got == expected


def test_arrival_delays_drawn_at_once_are_those_drawn_one_by_one():
    many = arrival_delays_ns(0.011, 0.03, np.random.default_rng(7), 500)
    rng = np.random.default_rng(7)
    assert list(many) == [arrival_delays_ns(0.011, 0.03, rng) for _ in range(500)]
    assert len(set(many)) > 400 and min(many) >= 11_000_000
