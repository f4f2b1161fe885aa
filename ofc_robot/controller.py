"""
Backstepping output-feedback controller (22)-(30) of Do, Jiang and Pan (2004).

Corrections to the printed equations (derived in docs/derivations.md, tested in
test/test_controller.py):

- (22) is ``tau = M B (tau_c - B^-1 N_c B nu_hat w_hat + B^-1 M^-1 D B nu_hat)`` with
  ``tau_c = (tau_vc, tau_wc)`` and ``nu_hat = (v_hat, w_hat)``: the printed version has both
  signs flipped and ``tau_vc`` twice. Simplified: ``tau = M B tau_c - M N_c omega_hat w_hat +
  D omega_hat``.
- (28) divides by ``sqrt(1 + phibar_e^2)``, not ``sqrt(1 + phi_e^2)``: this is what makes the
  Lyapunov bound (33) hold as printed.
- (30) needs the explicit time derivative of ``alpha_w`` (``k(t)`` and ``k_dot(t)`` depend on
  ``t``), which the printed law leaves out, and a ``+`` before the ``v_d_ddot`` term.

Every partial derivative is exact. The law needs only the directional derivative of the
virtual controls along the known part of the closed-loop vector field, so it is computed in one
forward-mode pass by hand (value and tangent of each subexpression).
"""

from dataclasses import dataclass, fields
import math
from typing import NamedTuple

from ofc_robot.model import require_finite, require_positive
from ofc_robot.parameters import default


def require_positive_fields(instance):
    """
    Replace every field of a frozen dataclass by itself as a float, checked finite and > 0.

    Parameters
    ----------
    instance : dataclass
        The instance, from its ``__post_init__``.

    Raises
    ------
    ValueError
        Naming the first field that is not finite and strictly positive.

    """
    for item in fields(instance):
        value = require_positive(item.name, getattr(instance, item.name))
        object.__setattr__(instance, item.name, value)


@dataclass(frozen=True)
class ControllerGains:
    """
    Gains of (26), (28) and (30); Section V values by default.

    Attributes
    ----------
    c1, c2, c3, c4 : float
        Positive gains [1/s] (``c1`` in [m/s], since it multiplies ``x_e / varpi_1``).
    delta_v, delta_w : float
        Nonlinear damping gains [s/m^2].
    lambda1 : float
        Weight of ``v_d`` in ``k(t) = lambda1 v_d + lambda2 cos(lambda3 t)`` [s/m].
    lambda2 : float
        Amplitude of the persistent excitation in ``k(t)`` [1].
    lambda3 : float
        Frequency of the persistent excitation [rad/s].

    """

    c1: float = default('gains.c1', 'controller')
    c2: float = default('gains.c2', 'controller')
    c3: float = default('gains.c3', 'controller')
    c4: float = default('gains.c4', 'controller')
    delta_v: float = default('gains.delta_v', 'controller')
    delta_w: float = default('gains.delta_w', 'controller')
    lambda1: float = default('gains.lambda1', 'controller')
    lambda2: float = default('gains.lambda2', 'controller')
    lambda3: float = default('gains.lambda3', 'controller')

    @classmethod
    def names(cls):
        """Return the names of the gains, in order."""
        return tuple(item.name for item in fields(cls))

    def __post_init__(self):
        """Check that every gain is finite and strictly positive, as Theorem 1 requires."""
        require_positive_fields(self)

    def k_bound(self, v_d_max):
        """
        Return ``k* = lambda1 v_d_max + lambda2``, the bound on ``|k(t)|``.

        Parameters
        ----------
        v_d_max : float
            Bound on ``|v_d(t)|`` [m/s].

        Returns
        -------
        float
            The bound ``k*``.

        """
        return self.lambda1 * abs(v_d_max) + self.lambda2

    def check_k_bound(self, v_d_max):
        """
        Raise ``ValueError`` unless ``|k(t)| <= k* < 1`` for every ``|v_d| <= v_d_max``.

        Parameters
        ----------
        v_d_max : float
            Bound on ``|v_d(t)|`` [m/s].

        Returns
        -------
        float
            The bound ``k*``.

        """
        bound = self.k_bound(require_finite('v_d_max', v_d_max))
        if bound >= 1.0:
            raise ValueError(
                f'lambda1, lambda2: k* = lambda1 |v_d|max + lambda2 = {self.lambda1:g} * '
                f'{abs(v_d_max):g} + {self.lambda2:g} = {bound:g} must be < 1 (26)')
        return bound


class ReferenceSample(NamedTuple):
    """
    The virtual robot (2) at one instant, with the derivatives that the law needs.

    Attributes
    ----------
    x_d, y_d : float
        Position [m].
    phi_d : float
        Continuous yaw [rad].
    v_d : float
        Linear velocity [m/s].
    w_d : float
        Yaw rate [rad/s].
    v_d_dot : float
        Linear acceleration [m/s^2].
    v_d_ddot : float
        Linear jerk [m/s^3].
    w_d_dot : float
        Yaw acceleration [rad/s^2].

    """

    x_d: float
    y_d: float
    phi_d: float
    v_d: float
    w_d: float
    v_d_dot: float
    v_d_ddot: float
    w_d_dot: float


class ControlOutput(NamedTuple):
    """
    Torque of (22) and the intermediate signals of the design.

    Attributes
    ----------
    tau_1, tau_2 : float
        Right and left wheel torques [N m].
    x_e, y_e, phi_e : float
        Tracking errors (23) [m, m, rad].
    phibar_e : float
        ``phi_e - alpha_phi_e`` of (25) [rad].
    vbar, wbar : float
        ``v_hat - alpha_v`` [m/s] and ``w_hat - alpha_w`` [rad/s] of (25).
    alpha_v, alpha_w : float
        Virtual controls (26) and (28).
    k : float
        ``k(t)`` of (26).
    tau_vc, tau_wc : float
        New inputs (30).

    """

    tau_1: float
    tau_2: float
    x_e: float
    y_e: float
    phi_e: float
    phibar_e: float
    vbar: float
    wbar: float
    alpha_v: float
    alpha_w: float
    k: float
    tau_vc: float
    tau_wc: float


def tracking_errors(eta, ref, xp=math):
    """
    Tracking errors (23).

    Parameters
    ----------
    eta : sequence of float
        Robot pose ``(x, y, phi)`` with continuous yaw [m, m, rad].
    ref : ReferenceSample
        Virtual robot.
    xp : module
        ``math`` for floats, ``numpy`` for arrays (one entry per robot).

    Returns
    -------
    tuple of float
        ``(x_e, y_e, phi_e)``; ``phi_e`` is the difference of continuous yaws, not wrapped.

    """
    cos_p, sin_p = xp.cos(eta[2]), xp.sin(eta[2])
    dx, dy = eta[0] - ref.x_d, eta[1] - ref.y_d
    return cos_p * dx + sin_p * dy, -sin_p * dx + cos_p * dy, eta[2] - ref.phi_d


def k_of_t(t, v_d, gains, xp=math):
    """
    Return ``k(t) = lambda1 v_d(t) + lambda2 cos(lambda3 t)`` of (26).

    Parameters
    ----------
    t : float or numpy.ndarray
        Time since the reference started [s].
    v_d : float or numpy.ndarray
        Reference velocity at ``t`` [m/s].
    gains : ControllerGains
        The gains (or the same attributes as arrays, one entry per robot).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    float or numpy.ndarray
        ``k(t)`` [1].

    """
    return gains.lambda1 * v_d + gains.lambda2 * xp.cos(gains.lambda3 * t)


def alpha_v_and_rate(x_e, y_e, phi_e, v_d, dx_e, dy_e, dphi_e, dv_d, gains, xp=math):
    """
    Virtual control ``alpha_v`` of (26) and its derivative along a direction.

    Parameters
    ----------
    x_e, y_e, phi_e : float
        Tracking errors [m, m, rad].
    v_d : float
        Reference linear velocity [m/s].
    dx_e, dy_e, dphi_e, dv_d : float
        Rates of ``x_e, y_e, phi_e, v_d`` along which to differentiate.
    gains : ControllerGains
        The gains.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple of float
        ``(alpha_v, d alpha_v)``.

    """
    c1 = gains.c1
    w1 = xp.sqrt(1.0 + x_e * x_e + y_e * y_e)
    dw1 = (x_e * dx_e + y_e * dy_e) / w1
    cos_e, sin_e = xp.cos(phi_e), xp.sin(phi_e)
    alpha = -c1 * x_e / w1 + v_d * cos_e
    rate = -c1 * dx_e / w1 + c1 * x_e * dw1 / (w1 * w1) + dv_d * cos_e - v_d * sin_e * dphi_e
    return alpha, rate


def alpha_w_and_rate(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d, direction, gains, xp=math):
    """
    Virtual control ``alpha_w`` of (28), its derivative along a direction, and its parts.

    ``alpha_w`` is a function of ``(x_e, y_e, phi_e, v_d, v_d_dot, w_d, t)``. The returned rate
    is the sum of its exact partial derivatives times the components of ``direction``.

    Parameters
    ----------
    t : float
        Time [s].
    x_e, y_e, phi_e : float
        Tracking errors [m, m, rad].
    v_d, v_d_dot, w_d : float
        Reference velocity [m/s], acceleration [m/s^2] and yaw rate [rad/s].
    direction : sequence of float
        Rates ``(dx_e, dy_e, dphi_e, dv_d, dv_d_dot, dw_d, dt)``; ``dt`` is 1 for the
        derivative in time and 0 to leave out the explicit time dependence.
    gains : ControllerGains
        The gains.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple of float
        ``(alpha_w, d alpha_w, k, varpi_1, varpi_2, phibar_e)``.

    """
    dx, dy, dp, dvd, dvdd, dwd, dt = direction
    g = gains
    cos_l, sin_l = xp.cos(g.lambda3 * t), xp.sin(g.lambda3 * t)
    k = k_of_t(t, v_d, g, xp)
    dk = g.lambda1 * dvd - g.lambda2 * g.lambda3 * sin_l * dt
    k_dot = g.lambda1 * v_d_dot - g.lambda2 * g.lambda3 * sin_l
    dk_dot = g.lambda1 * dvdd - g.lambda2 * g.lambda3 * g.lambda3 * cos_l * dt
    x2, y2 = x_e * x_e, y_e * y_e
    w1_sq = 1.0 + x2 + y2
    w1 = xp.sqrt(w1_sq)
    dw1_sq = 2.0 * (x_e * dx + y_e * dy)
    dw1 = 0.5 * dw1_sq / w1
    one_k2 = 1.0 - k * k
    w2 = xp.sqrt(1.0 + x2 + one_k2 * y2)
    dw2 = (x_e * dx + one_k2 * y_e * dy - k * dk * y2) / w2
    # alpha_phi_e = -asin(s) with s = k y_e / varpi_1, and sqrt(1 - s^2) = varpi_2 / varpi_1.
    s = k * y_e / w1
    ds = (dk * y_e + k * dy) / w1 - s * dw1 / w1
    phibar = phi_e + xp.asin(s)
    dphibar = dp + ds * w1 / w2
    root = xp.sqrt(1.0 + phibar * phibar)
    damping = g.c2 * phibar / root
    d_damping = g.c2 * dphibar / (root * root * root)
    # F = k_dot y_e + k c1 varpi_1^-3 x_e^2 y_e + k v_d varpi_1^-2 (1 + x_e^2) sin(phi_e).
    cos_e, sin_e = xp.cos(phi_e), xp.sin(phi_e)
    w1_cube = w1_sq * w1
    f_1 = k_dot * y_e
    df_1 = dk_dot * y_e + k_dot * dy
    f_2 = g.c1 * k * x2 * y_e / w1_cube
    df_2 = (g.c1 * (dk * x2 * y_e + 2.0 * k * x_e * dx * y_e + k * x2 * dy) / w1_cube
            - 3.0 * f_2 * dw1 / w1)
    one_x2 = 1.0 + x2
    f_3 = k * v_d * one_x2 * sin_e / w1_sq
    df_3 = ((dk * v_d * one_x2 * sin_e + k * dvd * one_x2 * sin_e
             + 2.0 * k * v_d * x_e * dx * sin_e + k * v_d * one_x2 * cos_e * dp) / w1_sq
            - f_3 * dw1_sq / w1_sq)
    f = f_1 + f_2 + f_3
    df = df_1 + df_2 + df_3
    denominator = 1.0 - k * x_e / w2
    d_denominator = -(dk * x_e + k * dx) / w2 + k * x_e * dw2 / (w2 * w2)
    numerator = -damping + w_d - f / w2
    d_numerator = -d_damping + dwd - df / w2 + f * dw2 / (w2 * w2)
    alpha = numerator / denominator
    rate = (d_numerator - alpha * d_denominator) / denominator
    return alpha, rate, k, w1, w2, phibar


def control_law(t, eta, v_hat, w_hat, ref, gains, model):
    """
    Wheel torques of (22) with the inputs (30).

    Parameters
    ----------
    t : float
        Time since the reference started [s]; ``k(t)`` depends on it.
    eta : sequence of float
        Measured pose ``(x, y, phi)``, continuous yaw [m, m, rad].
    v_hat, w_hat : float
        Observer estimates (18) [m/s, rad/s].
    ref : ReferenceSample
        Virtual robot at ``t``.
    gains : ControllerGains
        The gains.
    model : RobotModel
        The robot.

    Returns
    -------
    ControlOutput
        The torques and the intermediate signals.

    """
    try:
        output = control_signals(t, eta, v_hat, w_hat, ref, gains, model)
    except (ValueError, ZeroDivisionError, OverflowError):
        output = None
    if output is None or not (math.isfinite(output.tau_1) and math.isfinite(output.tau_2)):
        _raise_non_finite(t, eta, v_hat, w_hat, ref, gains)
    return output


def control_signals(t, eta, v_hat, w_hat, ref, gains, model, xp=math):
    """
    :func:`control_law` without the checks for bad input: for floats or numpy arrays.

    Parameters
    ----------
    t : float
        Time since the reference started [s].
    eta : sequence
        Measured pose ``(x, y, phi)``, continuous yaw: floats, or arrays of one entry per
        robot.
    v_hat, w_hat : float or numpy.ndarray
        Observer estimates (18) [m/s, rad/s].
    ref : ReferenceSample
        Virtual robot at ``t`` (its fields floats or arrays).
    gains : ControllerGains
        The gains (or the same attributes as arrays).
    model : RobotModel
        The robot (or the same attributes as arrays).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    ControlOutput
        The torques and the intermediate signals; non-finite values are not checked.

    """
    x_e, y_e, phi_e = tracking_errors(eta, ref, xp)
    cos_e, sin_e = xp.cos(phi_e), xp.sin(phi_e)
    # Rates of the errors along (24) with the unknown estimation errors set to zero.
    dx_e = v_hat - ref.v_d * cos_e + y_e * w_hat
    dy_e = ref.v_d * sin_e - x_e * w_hat
    dphi_e = w_hat - ref.w_d
    alpha_v, rate_v = alpha_v_and_rate(x_e, y_e, phi_e, ref.v_d, dx_e, dy_e, dphi_e,
                                       ref.v_d_dot, gains, xp)
    direction = (dx_e, dy_e, dphi_e, ref.v_d_dot, ref.v_d_ddot, ref.w_d_dot, 1.0)
    alpha_w, rate_w, k, w1, w2, phibar = alpha_w_and_rate(
        t, x_e, y_e, phi_e, ref.v_d, ref.v_d_dot, ref.w_d, direction, gains, xp)
    vbar = v_hat - alpha_v
    wbar = w_hat - alpha_w
    speed_sq = v_hat * v_hat + w_hat * w_hat
    tau_vc = (-gains.c3 * vbar + rate_v - gains.delta_v * speed_sq * vbar
              + k * x_e * y_e * phibar / (w2 * w1 * w1))
    tau_wc = (-gains.c4 * wbar + rate_w - (1.0 - k * x_e / w2) * phibar
              - gains.delta_w * speed_sq * wbar)
    tau_1, tau_2 = torque_from_inputs(v_hat, w_hat, tau_vc, tau_wc, model)
    return ControlOutput(tau_1, tau_2, x_e, y_e, phi_e, phibar, vbar, wbar, alpha_v, alpha_w,
                         k, tau_vc, tau_wc)


def torque_from_inputs(v_hat, w_hat, tau_vc, tau_wc, model):
    """
    Torque (22), corrected: ``tau = M B tau_c - M N_c omega_hat w_hat + D omega_hat``.

    Parameters
    ----------
    v_hat, w_hat : float
        Velocity estimates [m/s, rad/s].
    tau_vc, tau_wc : float
        New inputs (30) [m/s^2, rad/s^2].
    model : RobotModel
        The robot.

    Returns
    -------
    tuple of float
        ``(tau_1, tau_2)`` [N m].

    """
    p = model.params
    omega_1, omega_2 = model.body_to_wheel(v_hat, w_hat)
    a_1, a_2 = model.body_to_wheel(tau_vc, tau_wc)
    # N_c omega_hat w_hat with N_c = c [[n12, -n11], [n11, -n12]].
    scale = model.c * w_hat
    n_1 = scale * (model.n12 * omega_1 - model.n11 * omega_2)
    n_2 = scale * (model.n11 * omega_1 - model.n12 * omega_2)
    b_1 = a_1 - n_1
    b_2 = a_2 - n_2
    return (model.m11 * b_1 + model.m12 * b_2 + p.d11 * omega_1,
            model.m12 * b_1 + model.m11 * b_2 + p.d22 * omega_2)


def _raise_non_finite(t, eta, v_hat, w_hat, ref, gains):
    """Name the bad input; called only when the law failed or gave a non-finite torque."""
    named = [('t', t), ('x', eta[0]), ('y', eta[1]), ('phi', eta[2]), ('v_hat', v_hat),
             ('w_hat', w_hat)] + list(ref._asdict().items())
    for name, value in named:
        require_finite(name, value)
    k = k_of_t(t, ref.v_d, gains)
    if abs(k) >= 1.0:
        raise ValueError(f'v_d: k(t) = lambda1 v_d + lambda2 cos(lambda3 t) = {k:g} at t={t:g} '
                         f'with v_d={ref.v_d:g}; (26) needs |k(t)| < 1')
    raise ValueError('control law produced a non-finite torque from finite inputs '
                     f'(|k(t)| >= 1?): t={t!r}, eta={tuple(eta)!r}, ref={ref!r}')
