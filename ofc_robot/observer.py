"""
Passive observer (12)-(18) of Do, Jiang and Pan (2004).

State ``(x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``: the estimate of the pose and of
``X = Q(eta) omega``. Inputs: the measured pose ``eta`` (continuous yaw) and the wheel torques.

Gains (13): ``K02(eta) = P02^-1 (J(eta) Q^-1(eta))^T P01``. ``eta`` has three components and
``X`` two, so ``K01`` and ``P01`` are 3x3 and ``P02`` 2x2; Section V prints
``P01 = K01 = diag(1, 1)``, which must be ``diag(1, 1, 1)``. Here ``K01``, ``P01`` and ``P02``
are diagonal.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from ofc_robot.model import check_state, PLANT_STATE_NAMES, require_finite_vector
from ofc_robot.model import RobotModel
from ofc_robot.transform import q_inverse, q_inverse_entries, q_matrix

OBSERVER_METHODS = ('euler', 'rk4-zoh', 'rk4-foh')


@dataclass(frozen=True)
class ObserverGains:
    """
    Diagonals of the observer gain matrices, Section V values by default.

    Attributes
    ----------
    k01 : tuple of float
        Diagonal of ``K01`` for ``(x, y, phi)`` [1/s].
    p01 : tuple of float
        Diagonal of ``P01`` (Lyapunov weight of the pose error).
    p02 : tuple of float
        Diagonal of ``P02`` (Lyapunov weight of the ``X`` error).

    """

    k01: tuple = (1.0, 1.0, 1.0)
    p01: tuple = (1.0, 1.0, 1.0)
    p02: tuple = (1.0, 1.0)

    def __post_init__(self):
        """Check that every diagonal entry is finite and positive."""
        for name, size in (('k01', 3), ('p01', 3), ('p02', 2)):
            values = require_finite_vector(name, getattr(self, name), size)
            for index, value in enumerate(values):
                if value <= 0.0:
                    raise ValueError(f'{name}[{index}] must be > 0, got {value!r}')
            object.__setattr__(self, name, values)


@dataclass(frozen=True)
class PassiveObserver:
    """
    The observer (12) for one robot and one set of gains, with its guaranteed decay rate.

    Attributes
    ----------
    model : RobotModel
        The robot.
    gains : ObserverGains
        The gains.
    decay_rate : float
        ``sigma_0`` of (15) [1/s]: ``||(eta~, X~)(t)|| <= kappa ||(eta~, X~)(t0)||
        exp(-sigma_0 (t - t0))``.
    overshoot : float
        ``kappa`` of that bound, ``sqrt(max(P) / min(P))``.

    """

    model: RobotModel = field(default_factory=RobotModel)
    gains: ObserverGains = field(default_factory=ObserverGains)
    decay_rate: float = field(init=False)
    overshoot: float = field(init=False)

    def __post_init__(self):
        """Check (13): ``Q02 = D_eta^T P02 + P02 D_eta`` positive definite for every yaw."""
        p02 = np.diag(self.gains.p02)
        model = self.model
        # Q(phi) = Q0 R(phi) with R a rotation-like exponential of period 2 pi / (c delta),
        # so one period of yaw covers every value that Q02 takes.
        period = 2.0 * math.pi / model.q_rate
        smallest = math.inf
        for phi in np.linspace(0.0, period, 721):
            d_eta = q_matrix(phi, model) @ model.M_inv @ model.D @ q_inverse(phi, model)
            q02 = d_eta.T @ p02 + p02 @ d_eta
            smallest = min(smallest, float(np.linalg.eigvalsh(q02).min()))
        if smallest <= 0.0:
            raise ValueError('p02: D_eta^T P02 + P02 D_eta is not positive definite for every '
                             f'yaw (smallest eigenvalue {smallest:.3g}); choose another P02')
        q01_min = 2.0 * min(k * p for k, p in zip(self.gains.k01, self.gains.p01))
        p_all = self.gains.p01 + self.gains.p02
        # V0 = e^T P e, dV0/dt = -e^T diag(Q01, Q02) e <= -(min eig Q / max P) V0.
        rate = min(q01_min, smallest) / max(p_all)
        object.__setattr__(self, 'decay_rate', 0.5 * rate)
        object.__setattr__(self, 'overshoot', math.sqrt(max(p_all) / min(p_all)))

    def k02(self, phi):
        """
        Gain ``K02(eta) = P02^-1 (J Q^-1)^T P01`` of (13).

        Parameters
        ----------
        phi : float
            Measured continuous yaw [rad].

        Returns
        -------
        numpy.ndarray
            The 2x3 gain.

        """
        jq = self.model.J(phi) @ q_inverse(phi, self.model)
        return np.diag(1.0 / np.array(self.gains.p02)) @ jq.T @ np.diag(self.gains.p01)


def observer_derivative(observer, x_hat, eta, tau):
    """
    Right-hand side of (12) in scalar form.

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains.
    x_hat : sequence of float
        Observer state ``(x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``.
    eta : sequence of float
        Measured pose ``(x, y, phi)`` [m, m, rad], continuous yaw.
    tau : sequence of float
        Wheel torques ``(tau_1, tau_2)`` [N m].

    Returns
    -------
    tuple of float
        The derivative of the observer state.

    """
    model = observer.model
    p = model.params
    gains = observer.gains
    phi = eta[2]
    i11, i12, i21, i22 = q_inverse_entries(phi, model)
    x1, x2 = x_hat[3], x_hat[4]
    # omega_hat = Q^-1 X_hat (16); J Q^-1 X_hat = (cos phi v_hat, sin phi v_hat, w_hat).
    omega_1 = i11 * x1 + i12 * x2
    omega_2 = i21 * x1 + i22 * x2
    half_r = 0.5 * p.r
    v_hat = half_r * (omega_1 + omega_2)
    w_hat = half_r * (omega_1 - omega_2) / p.b
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    e_x, e_y, e_phi = eta[0] - x_hat[0], eta[1] - x_hat[1], phi - x_hat[2]
    k01, p01, p02 = gains.k01, gains.p01, gains.p02
    # -D_eta X_hat + Q M^-1 tau = Q M^-1 (tau - D omega_hat).
    f_1 = tau[0] - p.d11 * omega_1
    f_2 = tau[1] - p.d22 * omega_2
    g_1 = model.n11 * f_1 + model.n12 * f_2
    g_2 = model.n12 * f_1 + model.n11 * f_2
    q11, q12, q21, q22 = _q_from_inverse(i11, i12, i21, i22, model)
    # (J Q^-1)^T P01 e = rows u = r/2 (Q^-1 row sums), s = r/(2b) (Q^-1 row differences).
    planar = cos_p * p01[0] * e_x + sin_p * p01[1] * e_y
    heading = p01[2] * e_phi
    u_1, u_2 = half_r * (i11 + i21), half_r * (i12 + i22)
    s_1, s_2 = half_r * (i11 - i21) / p.b, half_r * (i12 - i22) / p.b
    return (cos_p * v_hat + k01[0] * e_x,
            sin_p * v_hat + k01[1] * e_y,
            w_hat + k01[2] * e_phi,
            q11 * g_1 + q12 * g_2 + (u_1 * planar + s_1 * heading) / p02[0],
            q21 * g_1 + q22 * g_2 + (u_2 * planar + s_2 * heading) / p02[1])


def _q_from_inverse(i11, i12, i21, i22, model):
    """Return the entries of ``Q`` from those of ``Q^-1`` (``det Q^-1 = -1 / (n11 delta)``)."""
    det = -model.n11 * model.delta
    return (i22 * det, -i12 * det, -i21 * det, i11 * det)


def observer_rhs(t, x, u, params):
    """
    Right-hand side of the observer (12), python-control style.

    Parameters
    ----------
    t : float
        Time [s] (the observer is time invariant).
    x : sequence of float
        Observer state ``(x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``.
    u : sequence of float
        ``(x, y, phi, tau_1, tau_2)``: measured pose (continuous yaw) and wheel torques.
    params : PassiveObserver
        Model and gains.

    Returns
    -------
    numpy.ndarray
        The state derivative.

    """
    return np.array(observer_derivative(params, x, u[0:3], u[3:5]))


def observer_step(x_hat, eta_prev, eta_now, tau, dt, params, method='rk4-foh'):
    """
    Advance the observer over one sample period.

    The torque is the one applied over the period (zero-order hold), so it is exact. The pose is
    known at both ends of the period only; the methods differ in what they assume between them:

    - ``euler``: one forward Euler step from the pose at the start;
    - ``rk4-zoh``: one RK4 step with the pose held at its value at the start;
    - ``rk4-foh``: one RK4 step with the pose interpolated linearly between both ends (the
      default: it uses the newest measurement, and its error is second order in ``dt``).

    Parameters
    ----------
    x_hat : sequence of float
        Observer state at the start of the period.
    eta_prev : sequence of float
        Measured pose at the start of the period (continuous yaw).
    eta_now : sequence of float
        Measured pose at the end of the period (continuous yaw).
    tau : sequence of float
        Wheel torques applied over the period [N m].
    dt : float
        Period [s].
    params : PassiveObserver
        Model and gains.
    method : str
        One of ``OBSERVER_METHODS``.

    Returns
    -------
    tuple of float
        Observer state at the end of the period.

    """
    s = tuple(x_hat)
    f = observer_derivative
    if method == 'euler':
        k1 = f(params, s, eta_prev, tau)
        return _checked(tuple(s[i] + dt * k1[i] for i in range(5)), s, eta_prev, eta_now, tau)
    if method == 'rk4-zoh':
        eta_mid = eta_end = eta_prev
    elif method == 'rk4-foh':
        eta_mid = [0.5 * (eta_prev[i] + eta_now[i]) for i in range(3)]
        eta_end = eta_now
    else:
        raise ValueError(f'observer method must be one of {OBSERVER_METHODS}, got {method!r}')
    h = dt
    k1 = f(params, s, eta_prev, tau)
    k2 = f(params, [s[i] + 0.5 * h * k1[i] for i in range(5)], eta_mid, tau)
    k3 = f(params, [s[i] + 0.5 * h * k2[i] for i in range(5)], eta_mid, tau)
    k4 = f(params, [s[i] + h * k3[i] for i in range(5)], eta_end, tau)
    result = tuple(s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                   for i in range(5))
    return _checked(result, s, eta_prev, eta_now, tau)


OBSERVER_STATE_NAMES = ('x_hat', 'y_hat', 'phi_hat', 'X_hat_1', 'X_hat_2')


def _checked(result, x_hat, eta_prev, eta_now, tau):
    """Return ``result`` if finite; otherwise raise ``ValueError`` naming the bad input."""
    if all(map(math.isfinite, result)):
        return result
    check_state('observer state', x_hat, OBSERVER_STATE_NAMES)
    check_state('previous pose', eta_prev, PLANT_STATE_NAMES)
    check_state('pose', eta_now, PLANT_STATE_NAMES)
    check_state('torque', tau, ('tau_1', 'tau_2'))
    raise ValueError('observer state became non-finite from finite inputs')


def velocity_estimate(phi, x_hat, model):
    """
    Velocity estimates (16) and (18) from ``X_hat`` and the measured yaw.

    Parameters
    ----------
    phi : float
        Measured continuous yaw [rad].
    x_hat : sequence of float
        Observer state; only ``X_hat = x_hat[3:5]`` is used.
    model : RobotModel
        The robot.

    Returns
    -------
    tuple of float
        ``(omega_hat_1, omega_hat_2, v_hat, w_hat)`` [rad/s, rad/s, m/s, rad/s].

    """
    i11, i12, i21, i22 = q_inverse_entries(phi, model)
    omega_1 = i11 * x_hat[3] + i12 * x_hat[4]
    omega_2 = i21 * x_hat[3] + i22 * x_hat[4]
    v_hat, w_hat = model.wheel_to_body(omega_1, omega_2)
    return omega_1, omega_2, v_hat, w_hat
