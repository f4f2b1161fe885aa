"""Tests of the passive observer (12)-(18)."""

import math

import numpy as np
from ofc_robot.model import plant_derivative, RobotModel
from ofc_robot.observer import (observer_derivative, observer_rhs, observer_step,
                                ObserverGains, PassiveObserver, velocity_estimate)
from ofc_robot.scenario import paper_scenario
from ofc_robot.simulation import simulate_continuous
from ofc_robot.transform import d_eta, q_entries, q_inverse, q_matrix
import pytest

MODEL = RobotModel()
OBSERVER = PassiveObserver(MODEL)


def big_x(state):
    q11, q12, q21, q22 = q_entries(state[2], MODEL)
    return np.array([q11 * state[3] + q12 * state[4], q21 * state[3] + q22 * state[4]])


@pytest.mark.parametrize('seed', range(5))
def test_error_dynamics_are_14_and_v0_decreases_as_derived(seed):
    rng = np.random.default_rng(seed)
    plant = rng.normal(size=5) * [2, 2, 5, 4, 4]
    estimate = rng.normal(size=5)
    tau = rng.normal(size=2) * 5
    d_plant = np.array(plant_derivative(MODEL, plant[2], plant[3], plant[4], *tau))
    d_est = np.array(observer_derivative(OBSERVER, estimate, plant[0:3], tau))
    eta_t = plant[0:3] - estimate[0:3]
    x_t = big_x(plant) - estimate[3:5]
    # d X / dt along the plant, by the chain rule with dQ/dphi.
    h = 1e-6
    d_big_x = (big_x(plant + h * d_plant) - big_x(plant - h * d_plant)) / (2 * h)
    jq = MODEL.J(plant[2]) @ q_inverse(plant[2], MODEL)
    expected_eta = jq @ x_t - np.diag(OBSERVER.gains.k01) @ eta_t
    expected_x = -d_eta(plant[2], MODEL) @ x_t - OBSERVER.k02(plant[2]) @ eta_t
    np.testing.assert_allclose(d_plant[0:3] - d_est[0:3], expected_eta, atol=1e-9)
    np.testing.assert_allclose(d_big_x - d_est[3:5], expected_x, rtol=1e-6, atol=1e-6)
    # V0 = e' P e, dV0/dt = -eta~' Q01 eta~ - X~' Q02 X~ (cross terms cancel by (13)).
    de = np.concatenate([expected_eta, expected_x])
    e = np.concatenate([eta_t, x_t])
    v0_rate = 2 * e @ de
    d = d_eta(plant[2], MODEL)
    q02 = d.T + d
    expected = -eta_t @ (2 * np.diag(OBSERVER.gains.k01)) @ eta_t - x_t @ q02 @ x_t
    assert v0_rate == pytest.approx(expected, rel=1e-9)


def test_k02_solves_13():
    gains = ObserverGains(k01=(1, 2, 3), p01=(1, 2, 0.5), p02=(2, 3))
    observer = PassiveObserver(MODEL, gains)
    phi = 0.8
    jq = MODEL.J(phi) @ q_inverse(phi, MODEL)
    np.testing.assert_allclose(jq.T @ np.diag(gains.p01) - np.diag(gains.p02) @ observer.k02(phi),
                               0.0, atol=1e-12)


@pytest.mark.parametrize('seed', range(3))
def test_derivative_is_12_in_matrix_form_with_unequal_gains(seed):
    # The components (K02 as factors, D_eta folded into Q M^-1 (tau - D omega_hat)) against
    # (12) written with the matrices of (10), (11) and (13).
    gains = ObserverGains(k01=(1.0, 2.0, 3.0), p01=(1.0, 2.0, 0.5), p02=(2.0, 3.0))
    observer = PassiveObserver(MODEL, gains)
    rng = np.random.default_rng(40 + seed)
    state = rng.normal(size=5) * [1, 1, 3, 5, 5]
    eta = state[0:3] + rng.normal(size=3)
    tau = rng.normal(size=2) * 5
    phi = eta[2]
    e = eta - state[0:3]
    jq = MODEL.J(phi) @ q_inverse(phi, MODEL)
    expected = np.concatenate([
        jq @ state[3:5] + np.diag(gains.k01) @ e,
        -d_eta(phi, MODEL) @ state[3:5] + q_matrix(phi, MODEL) @ MODEL.M_inv @ tau
        + observer.k02(phi) @ e])
    np.testing.assert_allclose(observer_derivative(observer, state, eta, tau), expected,
                               rtol=1e-12, atol=1e-12)


def test_papers_decay_rate():
    # Q01 = 2 I and the smallest eigenvalue of Q02 is about 50: V0 decays as exp(-2 t).
    assert OBSERVER.decay_rate == pytest.approx(1.0)
    assert OBSERVER.overshoot == pytest.approx(1.0)


@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_observer_error_obeys_the_exponential_bound_15(name):
    scenario = paper_scenario(1 if name == 'paper-1' else 2).with_changes(duration=25.0)
    result = simulate_continuous(scenario)
    t = result.columns['t']
    error = result.columns['obs_err_norm']
    bound = OBSERVER.overshoot * error[0] * np.exp(-OBSERVER.decay_rate * t)
    # The floor is the solver's: rtol = 1e-10 on states of size 10 to 20.
    floor = 1e-6
    assert np.all(error <= bound * (1 + 1e-6) + floor)
    assert np.count_nonzero(bound > floor) > 500
    assert error[-1] < 1e-6


def test_velocity_estimate_inverts_q():
    plant = (0.3, -0.2, 11.0, 4.0, -1.5)
    estimate = (0, 0, 0, *big_x(plant))
    omega_1, omega_2, v, w = velocity_estimate(plant[2], estimate, MODEL)
    np.testing.assert_allclose((omega_1, omega_2), plant[3:5], rtol=1e-12)
    np.testing.assert_allclose((v, w), MODEL.wheel_to_body(*plant[3:5]), rtol=1e-12)


def test_observer_rhs_is_the_matrix_form_12():
    x_hat = np.array([0.1, 0.2, 0.3, 1.0, -2.0])
    eta = np.array([0.5, -0.1, 0.7])
    tau = np.array([2.0, 1.0])
    e = eta - x_hat[0:3]
    phi = eta[2]
    jq = MODEL.J(phi) @ q_inverse(phi, MODEL)
    expected = np.concatenate([
        jq @ x_hat[3:5] + e,
        -d_eta(phi, MODEL) @ x_hat[3:5] + q_matrix(phi, MODEL) @ MODEL.M_inv @ tau
        + OBSERVER.k02(phi) @ e])
    np.testing.assert_allclose(observer_rhs(0.0, x_hat, np.concatenate([eta, tau]), OBSERVER),
                               expected, atol=1e-12)


def ideal_and_discrete_estimates(method, rate, duration=1.0):
    """
    Drive the observer with a plant under a fixed piecewise-constant torque.

    Returns the discrete observer's states and those of the observer (12) integrated jointly
    with the plant, seeing the continuous pose, at the sample times.
    """
    from scipy.integrate import solve_ivp

    dt = 1.0 / rate
    steps = int(round(duration * rate))
    plant = np.array([-2.0, 2.0, -0.5, 1.0, -1.0])
    ideal = discrete = (0.0, 0.0, 0.0, 0.0, 0.0)
    ideals, discretes = [], []
    for k in range(steps):
        t = k * dt
        tau = (20.0 * math.sin(3.0 * t) + 5.0, 15.0 * math.cos(2.0 * t))

        def joint(_, z, tau=tau):
            return np.array(plant_derivative(MODEL, z[2], z[3], z[4], *tau)
                            + observer_derivative(OBSERVER, z[5:10], z[0:3], tau))

        solution = solve_ivp(joint, (t, t + dt), np.concatenate([plant, ideal]),
                             method='DOP853', rtol=1e-12, atol=1e-12)
        new_plant, ideal = solution.y[0:5, -1], tuple(solution.y[5:10, -1])
        discrete = observer_step(discrete, plant[0:3], new_plant[0:3], tau, dt, OBSERVER,
                                 method)
        plant = new_plant
        ideals.append(ideal)
        discretes.append(discrete)
    return np.array(ideals), np.array(discretes)


@pytest.mark.parametrize('method, order', [('euler', 1), ('rk4-zoh', 1), ('rk4-foh', 2)])
def test_discretization_error_order(method, order):
    """Against (12) fed the continuous pose, the error is O(dt^order)."""
    errors = []
    for rate in (200.0, 400.0):
        ideal, discrete = ideal_and_discrete_estimates(method, rate)
        errors.append(np.abs(ideal - discrete).max())
    assert errors[0] / errors[1] == pytest.approx(2.0 ** order, rel=0.25)


def test_first_order_hold_is_the_most_accurate():
    errors = {m: np.abs(np.subtract(*ideal_and_discrete_estimates(m, 100.0))).max()
              for m in ('euler', 'rk4-zoh', 'rk4-foh')}
    assert errors['rk4-foh'] < errors['rk4-zoh'] < errors['euler']


def test_bad_observer_gains_are_rejected():
    with pytest.raises(ValueError, match='k01'):
        ObserverGains(k01=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match='p02'):
        ObserverGains(p02=(1.0,))
    with pytest.raises(ValueError, match='p01'):
        ObserverGains(p01=(1.0, math.nan, 1.0))


def test_unknown_method_and_non_finite_pose_are_rejected():
    with pytest.raises(ValueError, match='method'):
        observer_step((0,) * 5, (0, 0, 0), (0, 0, 0), (0, 0), 0.01, OBSERVER, 'trapezoid')
    with pytest.raises(ValueError, match='phi'):
        observer_step((0,) * 5, (0, 0, 0), (0, 0, math.nan), (0, 0), 0.01, OBSERVER)
