"""Tests of the robot model (1) and the coordinate change (6)-(10)."""

import math
import os
import subprocess
import sys

import numpy as np
from ofc_robot.model import plant_rhs, plant_step, RobotModel, RobotParameters
from ofc_robot.transform import (d_eta, nearest_branch_offset, q_derivative, q_inverse,
                                 q_matrix, reference_yaw_branch, ReferenceYawTracker,
                                 unwrap_angle, wrap_angle, yaw_of_quaternion)
import pytest

MODEL = RobotModel()


def bracket_residual(q_function, phi, omega, model):
    """Return ``Q_dot omega - Q M^-1 C(eta_dot) omega`` of (7), Q_dot by central differences."""
    phi_dot = model.params.r * (omega[0] - omega[1]) / (2.0 * model.params.b)
    h = 1e-6
    q_dot = (q_function(phi + h) - q_function(phi - h)) / (2.0 * h) * phi_dot
    return q_dot @ omega - q_function(phi) @ model.M_inv @ model.C(phi_dot) @ omega


def printed_q(phi, model):
    """Q(eta) of (10) exactly as printed, with the argument a delta phi."""
    angle = model.params.a * model.delta * phi
    n11, n12, delta = model.n11, model.n12, model.delta
    return np.array([[n11 * math.cos(angle), delta * math.sin(angle) - n12 * math.cos(angle)],
                     [n11 * math.sin(angle), -n12 * math.sin(angle) - delta * math.cos(angle)]])


def test_derived_quantities_of_section_v():
    assert MODEL.m == pytest.approx(32.0)
    assert MODEL.I == pytest.approx(30 * 0.09 + 2 * 0.5625 + 15.625 + 0.005)
    assert MODEL.m11 == pytest.approx(0.37955)
    assert MODEL.m12 == pytest.approx(-0.01455)
    assert MODEL.c == pytest.approx(0.135)
    np.testing.assert_allclose(MODEL.M @ MODEL.M_inv, np.eye(2), atol=1e-14)
    assert MODEL.delta == pytest.approx(math.sqrt(MODEL.n11 ** 2 - MODEL.n12 ** 2))


def test_wheel_one_is_the_right_wheel():
    v, w = MODEL.wheel_to_body(2.0, 1.0)
    assert w > 0.0, 'a faster wheel 1 must turn counter-clockwise'
    np.testing.assert_allclose(MODEL.body_to_wheel(v, w), (2.0, 1.0))
    np.testing.assert_allclose(MODEL.B @ np.array([v, w]), (2.0, 1.0))


@pytest.mark.parametrize('seed', range(5))
def test_q_cancels_the_quadratic_velocity_terms(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        phi = rng.uniform(-30.0, 30.0)
        omega = rng.normal(scale=5.0, size=2)
        residual = bracket_residual(lambda p: q_matrix(p, MODEL), phi, omega, MODEL)
        np.testing.assert_allclose(residual, 0.0, atol=1e-7)


def test_printed_q_with_a_delta_phi_does_not_cancel_them():
    omega = np.array([3.0, -1.0])
    residual = bracket_residual(lambda p: printed_q(p, MODEL), 0.7, omega, MODEL)
    assert np.linalg.norm(residual) > 1e-2


@pytest.mark.parametrize('phi', [-20.0, -3.0, 0.0, 0.4, 7.5, 19.0])
def test_q_inverse_derivative_and_d_eta(phi):
    np.testing.assert_allclose(q_matrix(phi, MODEL) @ q_inverse(phi, MODEL), np.eye(2),
                               atol=1e-13)
    assert np.linalg.det(q_matrix(phi, MODEL)) == pytest.approx(-MODEL.n11 * MODEL.delta)
    h = 1e-6
    numeric = (q_matrix(phi + h, MODEL) - q_matrix(phi - h, MODEL)) / (2 * h)
    np.testing.assert_allclose(q_derivative(phi, MODEL), numeric, atol=1e-8)
    n = np.array([[-MODEL.n12, MODEL.n11], [-MODEL.n11, MODEL.n12]])
    np.testing.assert_allclose(q_derivative(phi, MODEL), MODEL.c * q_matrix(phi, MODEL) @ n,
                               atol=1e-12)
    # D_eta from the dynamics, not from its formula: with tau = 0, (7) leaves X_dot = -D_eta X.
    # X_dot by central differences along the plant (1), for two wheel-speed vectors.
    h = 1e-6
    big_x, big_x_dot = [], []
    for omega in ((1.0, 0.4), (-0.3, 0.8)):
        state = np.array((0.1, -0.2, phi) + omega)
        rate = plant_rhs(0.0, state, (0.0, 0.0), MODEL)
        after, before = state + h * rate, state - h * rate
        big_x.append(q_matrix(phi, MODEL) @ state[3:5])
        big_x_dot.append((q_matrix(after[2], MODEL) @ after[3:5]
                          - q_matrix(before[2], MODEL) @ before[3:5]) / (2 * h))
    from_dynamics = -np.column_stack(big_x_dot) @ np.linalg.inv(np.column_stack(big_x))
    np.testing.assert_allclose(d_eta(phi, MODEL), from_dynamics, rtol=1e-6, atol=1e-8)
    # The eigenvalues of D_eta are those of M^-1 D: positive.
    assert np.all(np.linalg.eigvals(d_eta(phi, MODEL)).real > 0.0)


def test_q_is_not_two_pi_periodic():
    """Q must see the continuous yaw: a wrapped yaw gives another matrix."""
    difference = q_matrix(2.0 * math.pi + 0.1, MODEL) - q_matrix(0.1, MODEL)
    assert np.abs(difference).max() > 0.1
    period = 2.0 * math.pi / MODEL.q_rate
    np.testing.assert_allclose(q_matrix(0.1 + period, MODEL), q_matrix(0.1, MODEL),
                               atol=1e-12)


@pytest.mark.parametrize('angle', [0.0, 1.0, math.pi, -math.pi, 3 * math.pi + 0.2, -20.0])
def test_wrap_and_unwrap(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-12)
    assert unwrap_angle(angle - 0.3, wrapped) == pytest.approx(angle, abs=1e-12)


def test_plant_rhs_matches_the_matrix_form():
    rng = np.random.default_rng(7)
    for _ in range(10):
        x = rng.normal(size=5)
        u = rng.normal(size=2)
        phi_dot = MODEL.params.r * (x[3] - x[4]) / (2 * MODEL.params.b)
        omega_dot = MODEL.M_inv @ (u - MODEL.C(phi_dot) @ x[3:5] - MODEL.D @ x[3:5])
        expected = np.concatenate([MODEL.J(x[2]) @ x[3:5], omega_dot])
        np.testing.assert_allclose(plant_rhs(0.0, x, u, MODEL), expected, atol=1e-12)


def test_plant_step_converges_at_fourth_order():
    x0 = (0.0, 0.0, 0.3, 5.0, 2.0)
    tau = (3.0, -1.0)
    fine = plant_step(0.0, x0, tau, 0.1, MODEL, max_substep=1e-5)
    errors = [np.abs(np.subtract(plant_step(0.0, x0, tau, 0.1, MODEL, max_substep=h), fine)).max()
              for h in (0.005, 0.0025)]
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.1)


@pytest.mark.parametrize('name, value', [('m_c', 0.0), ('m_w', -1.0), ('b', 0.0), ('r', -0.1),
                                         ('I_c', 0.0), ('d11', 0.0), ('a', math.nan),
                                         ('I_w', math.inf)])
def test_bad_parameters_are_rejected_by_name(name, value):
    with pytest.raises(ValueError, match=name):
        RobotParameters(**{name: value})


def test_unknown_parameter_is_rejected():
    with pytest.raises(ValueError, match='mass'):
        RobotParameters.from_mapping({'mass': 3.0})


def test_non_finite_state_is_rejected_by_name():
    with pytest.raises(ValueError, match='omega_2'):
        plant_step(0.0, (0.0, 0.0, 0.0, 1.0, math.nan), (0.0, 0.0), 0.01, MODEL)
    with pytest.raises(ValueError, match='tau_1'):
        plant_step(0.0, (0.0, 0.0, 0.0, 1.0, 1.0), (math.inf, 0.0), 0.01, MODEL)


@pytest.mark.parametrize('robot_yaw, reference_yaw, turns', [
    (-0.5, 0.0, 0), (2 * math.pi - 0.5, 0.0, 1), (-7.0, 0.3, -1), (20.0, -1.0, 3),
    (0.0, 4 * math.pi + 0.1, -2)])
def test_reference_yaw_branch_is_the_nearest_whole_turn(robot_yaw, reference_yaw, turns):
    offset = reference_yaw_branch(robot_yaw, reference_yaw)
    assert offset == 2 * math.pi * turns
    assert abs(reference_yaw + offset - robot_yaw) <= math.pi


def test_reference_yaw_tracker_on_wrapped_samples_follows_the_same_rule():
    """A wrapped reference (as on the wire) gets the branch NearestBranch gives the library."""
    yaws = 0.2 * np.arange(200) - 3.0  # turns through 40 rad
    for robot_yaw in (-0.5, 2 * math.pi - 0.5, -9.0):
        tracker = ReferenceYawTracker()
        followed = [tracker.follow(robot_yaw, wrap_angle(y)) for y in yaws]
        np.testing.assert_allclose(followed, yaws + reference_yaw_branch(robot_yaw, yaws[0]),
                                   atol=1e-12)


def test_nearest_branch_offset():
    assert nearest_branch_offset(0.1, 6.0) == 2 * math.pi
    assert nearest_branch_offset(0.1, -3.0) == 0.0
    assert nearest_branch_offset(13.0, 0.0) == -4 * math.pi


def test_the_library_imports_no_rclpy():
    """ofc_robot is the pure library: importing every module of it loads no ROS."""
    code = ('import importlib, pkgutil, sys\n'
            'import ofc_robot\n'
            'for module in pkgutil.iter_modules(ofc_robot.__path__):\n'
            '    importlib.import_module("ofc_robot." + module.name)\n'
            'from ofc_robot.reference import make_profile\n'
            'make_profile({"type": "expression", "v_d": "0.1", "w_d": "0"})\n'
            'ros = sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rcl_interfaces", "rosidl_parser", "rpyutils"))\n'
            'print(len([m for m in sys.modules if m.startswith("ofc_robot.")]), ros)\n')
    environment = {k: v for k, v in os.environ.items() if k != 'PYTHONSTARTUP'}
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=environment, timeout=120, check=True)
    count, ros = result.stdout.split(' ', 1)
    assert int(count) >= 12, result.stdout
    assert ros.strip() == '[]', result.stdout


@pytest.mark.parametrize('yaw', [0.0, 0.7, -2.9, math.pi])
@pytest.mark.parametrize('scale', [1.0, 0.2, 5.0])
def test_yaw_of_quaternion_reads_any_nonzero_scale(yaw, scale):
    # The nodes and ofc-identify read poses with this one function: a bag's quaternion
    # need not be unit.
    q = (0.0, 0.0, scale * math.sin(0.5 * yaw), scale * math.cos(0.5 * yaw))
    np.testing.assert_allclose(yaw_of_quaternion(*q), wrap_angle(yaw), atol=1e-12)


@pytest.mark.parametrize('q', [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, math.nan, 1.0),
                               (0.0, 0.0, 0.0, math.inf)])
def test_yaw_of_quaternion_refuses_what_is_not_a_rotation(q):
    with pytest.raises(ValueError, match='not a rotation'):
        yaw_of_quaternion(*q)
