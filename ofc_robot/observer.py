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
from ofc_robot.model import rk4_step, RobotModel, substep_count
from ofc_robot.parameters import default, OBSERVER_METHODS
from ofc_robot.transform import q_entries, q_inverse_entries

# Largest step of rk4-foh-substeps [s]: the observer's damping (about 27 1/s on the Section V
# robot) makes one RK4 step over a long period damp wrongly (its factor at 10 Hz is 0.88
# instead of exp(-2.7) = 0.07).
OBSERVER_SUBSTEP = 5e-3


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

    k01: tuple = tuple(default('observer_gains.k01'))
    p01: tuple = tuple(default('observer_gains.p01'))
    p02: tuple = tuple(default('observer_gains.p02'))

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
        smallest = q02_smallest_eigenvalue(self.model, self.gains.p02)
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
        terms = pose_terms(self, (0.0, 0.0, phi))
        planar_x, planar_y, u_1, u_2, s_1, s_2 = terms[13:19]
        heading = self.gains.p01[2]
        p02 = self.gains.p02
        return np.array([[u_1 * planar_x, u_1 * planar_y, s_1 * heading],
                         [u_2 * planar_x, u_2 * planar_y, s_2 * heading]]) / np.array(p02)[:, None]


def q02_smallest_eigenvalue(model, p02, samples=721):
    """
    Return the smallest eigenvalue of ``Q02 = D_eta^T P02 + P02 D_eta`` of (13) over the yaw.

    ``Q(phi) = Q0 R(phi)`` with ``R`` a rotation-like exponential of period
    ``2 pi / (c Delta)``, so one period of yaw covers every value that ``Q02`` takes.

    Parameters
    ----------
    model : RobotModel
        The robot.
    p02 : sequence of float
        Diagonal of ``P02``.
    samples : int
        Yaws on one period, both ends included.

    Returns
    -------
    float
        The smallest eigenvalue [1/s]; ``Q02`` is positive definite for every yaw if > 0.

    """
    p02 = np.diag(p02)
    # Every yaw at once, as stacked 2x2 matrices: one eigvalsh call (it was 721, 25 ms, in the
    # parameter callback of every node that builds an observer).
    phi = np.linspace(0.0, 2.0 * math.pi / model.q_rate, samples)
    q = np.stack(q_entries(phi, model, np), axis=-1).reshape(-1, 2, 2)
    q_inv = np.stack(q_inverse_entries(phi, model, np), axis=-1).reshape(-1, 2, 2)
    d_eta_phi = q @ (model.M_inv @ model.D) @ q_inv
    q02 = np.swapaxes(d_eta_phi, 1, 2) @ p02 + p02 @ d_eta_phi
    return float(np.linalg.eigvalsh(q02).min())


# Order of the terms returned by pose_terms.
POSE_TERMS = ('x', 'y', 'phi', 'cos_p', 'sin_p', 'i11', 'i12', 'i21', 'i22', 'q11', 'q12', 'q21',
              'q22', 'planar_x', 'planar_y', 'u_1', 'u_2', 's_1', 's_2')


def pose_terms(observer, eta, xp=math):
    """
    Return the terms of (12) that depend on the measured pose only (once per pose).

    ``K02 = P02^-1 (J Q^-1)^T P01`` of (13) is kept as factors: ``J Q^-1`` has the rows
    ``(cos phi u, sin phi u, s)`` with ``u = r/2`` times the column sums of ``Q^-1`` and
    ``s = r/(2b)`` times their differences, so ``(K02 e)_j = (u_j (cos phi p01_x e_x +
    sin phi p01_y e_y) + s_j p01_phi e_phi) / p02_j``.

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains (or the same attributes as arrays, one entry per observer).
    eta : sequence
        Measured pose ``(x, y, phi)`` [m, m, rad], continuous yaw: floats or arrays.
    xp : module
        ``math`` for floats, ``numpy`` for arrays (its ``cos`` and ``sin``).

    Returns
    -------
    tuple
        The terms named by ``POSE_TERMS``: the pose, ``cos phi``, ``sin phi``, the entries
        of ``Q^-1`` and of ``Q``, and the factors of ``K02``.

    """
    model = observer.model
    p = model.params
    p01 = observer.gains.p01
    phi = eta[2]
    i11, i12, i21, i22 = q_inverse_entries(phi, model, xp)
    det = -model.n11 * model.delta
    # Q from Q^-1, since det Q^-1 = -1 / (n11 delta).
    q11, q12, q21, q22 = i22 * det, -i12 * det, -i21 * det, i11 * det
    cos_p, sin_p = xp.cos(phi), xp.sin(phi)
    half_r = 0.5 * p.r
    return (eta[0], eta[1], phi, cos_p, sin_p, i11, i12, i21, i22, q11, q12, q21, q22,
            cos_p * p01[0], sin_p * p01[1], half_r * (i11 + i21), half_r * (i12 + i22),
            half_r * (i11 - i21) / p.b, half_r * (i12 - i22) / p.b)


def wheel_estimate(i11, i12, i21, i22, x_hat):
    """Return ``omega_hat = Q^-1 X_hat`` of (16) from the entries of ``Q^-1``."""
    big_x_1, big_x_2 = x_hat[3], x_hat[4]
    return i11 * big_x_1 + i12 * big_x_2, i21 * big_x_1 + i22 * big_x_2


def derivative_from_terms(observer, x_hat, terms, tau):
    """
    Right-hand side of (12) from the pose terms of :func:`pose_terms`; floats or arrays.

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains (or the same attributes as arrays).
    x_hat : sequence
        Observer state ``(x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``.
    terms : tuple
        :func:`pose_terms` of the measured pose.
    tau : sequence
        Wheel torques ``(tau_1, tau_2)`` [N m].

    Returns
    -------
    tuple
        The derivative of the observer state.

    """
    model = observer.model
    p = model.params
    gains = observer.gains
    (x, y, phi, cos_p, sin_p, i11, i12, i21, i22, q11, q12, q21, q22, planar_x, planar_y,
     u_1, u_2, s_1, s_2) = terms
    omega_1, omega_2 = wheel_estimate(i11, i12, i21, i22, x_hat)
    # J Q^-1 X_hat = (cos phi v_hat, sin phi v_hat, w_hat).
    v_hat, w_hat = model.wheel_to_body(omega_1, omega_2)
    e_x, e_y, e_phi = x - x_hat[0], y - x_hat[1], phi - x_hat[2]
    k01, p02 = gains.k01, gains.p02
    # -D_eta X_hat + Q M^-1 tau = Q M^-1 (tau - D omega_hat), D_eta = Q M^-1 D Q^-1 (11).
    f_1 = tau[0] - p.d11 * omega_1
    f_2 = tau[1] - p.d22 * omega_2
    g_1 = model.n11 * f_1 + model.n12 * f_2
    g_2 = model.n12 * f_1 + model.n11 * f_2
    planar = planar_x * e_x + planar_y * e_y
    heading = gains.p01[2] * e_phi
    return (cos_p * v_hat + k01[0] * e_x,
            sin_p * v_hat + k01[1] * e_y,
            w_hat + k01[2] * e_phi,
            q11 * g_1 + q12 * g_2 + (u_1 * planar + s_1 * heading) / p02[0],
            q21 * g_1 + q22 * g_2 + (u_2 * planar + s_2 * heading) / p02[1])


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
    return derivative_from_terms(observer, x_hat, pose_terms(observer, eta), tau)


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
      default: it uses the newest measurement, and its error is second order in ``dt``);
    - ``rk4-foh-substeps``: ``rk4-foh`` in equal substeps of at most ``OBSERVER_SUBSTEP``
      (the same pose line), for low rates; one substep, hence ``rk4-foh`` exactly, from
      200 Hz up.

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
    if method not in OBSERVER_METHODS:
        raise ValueError(f'observer method must be one of {OBSERVER_METHODS}, got {method!r}')
    s = tuple(x_hat)
    now = pose_terms(params, eta_now) if method.startswith('rk4-foh') else None
    result = advance(params, s, pose_terms(params, eta_prev), now, tau, dt, method)
    return _checked(result, s, eta_prev, eta_now, tau)


def advance(observer, x_hat, prev, now, tau, dt, method, xp=math):
    """
    Take the step of :func:`observer_step` from the pose terms at both ends (floats or arrays).

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains (or the same attributes as arrays).
    x_hat : sequence
        Observer state at the start of the period.
    prev, now : tuple
        :func:`pose_terms` of the pose at the start and at the end of the period (``now``
        is used by the ``rk4-foh`` methods only).
    tau : sequence
        Wheel torques applied over the period [N m].
    dt : float
        Period [s].
    method : str
        One of ``OBSERVER_METHODS``.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        Observer state at the end of the period.

    """
    if method == 'rk4-foh-substeps':
        count = substep_count(dt, OBSERVER_SUBSTEP)
        if count == 1:
            return advance(observer, x_hat, prev, now, tau, dt, 'rk4-foh', xp)
        begin = prev
        for index in range(1, count + 1):
            weight = index / count
            end = now if index == count else pose_terms(observer, tuple(
                a + weight * (b - a) for a, b in zip(prev[0:3], now[0:3])), xp)
            x_hat = advance(observer, x_hat, begin, end, tau, dt / count, 'rk4-foh', xp)
            begin = end
        return x_hat
    f = derivative_from_terms
    if method == 'euler':
        s_x, s_y, s_phi, s_1, s_2 = x_hat
        a_x, a_y, a_phi, a_1, a_2 = f(observer, x_hat, prev, tau)
        return (s_x + dt * a_x, s_y + dt * a_y, s_phi + dt * a_phi, s_1 + dt * a_1,
                s_2 + dt * a_2)
    if method == 'rk4-zoh':
        mid = end = prev
    else:
        mid = pose_terms(observer, (0.5 * (prev[0] + now[0]), 0.5 * (prev[1] + now[1]),
                                    0.5 * (prev[2] + now[2])), xp)
        end = now
    # The pose terms of the RK4 stages, by the stage's time: start, middle, end.
    terms = {0.0: prev, 0.5 * dt: mid, dt: end}

    def rates(t, estimate):
        return f(observer, estimate, terms[t], tau)

    return rk4_step(rates, 0.0, x_hat, dt)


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


def velocity_estimate(phi, x_hat, model, xp=math):
    """
    Velocity estimates (16) and (18) from ``X_hat`` and the measured yaw.

    Parameters
    ----------
    phi : float or numpy.ndarray
        Measured continuous yaw [rad].
    x_hat : sequence
        Observer state; only ``X_hat = x_hat[3:5]`` is used.
    model : RobotModel
        The robot (or the same attributes as arrays).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple of float
        ``(omega_hat_1, omega_hat_2, v_hat, w_hat)`` [rad/s, rad/s, m/s, rad/s].

    """
    omega_1, omega_2 = wheel_estimate(*q_inverse_entries(phi, model, xp), x_hat)
    v_hat, w_hat = model.wheel_to_body(omega_1, omega_2)
    return omega_1, omega_2, v_hat, w_hat
