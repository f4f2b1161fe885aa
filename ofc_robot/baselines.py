"""
Baseline controllers that the simulators run in place of the law (22)-(30) (issue 11, part 3).

``controller=`` of :func:`ofc_robot.simulation.simulate_sampled` and
:func:`ofc_robot.batch.simulate_batch` names one of ``CONTROLLERS``:

- ``paper``: the output-feedback law (22)-(30) fed the observer's estimates (the default).
- ``state-feedback``: the same law (:func:`~ofc_robot.controller.control_signals`) fed the true
  wheel velocities of the plant, converted to ``(v, w)`` with the controller's ``r`` and ``b``
  (as ideal wheel encoders would be): what the observer costs.
- ``kanayama-pi``: what a user would pick instead. Kanayama's kinematic tracking law
  (Kanayama, Kimura, Miyazaki and Noguchi, ICRA 1990),
  ``v_c = v_d cos e_phi + k_x e_x``, ``w_c = w_d + v_d (k_y e_y + k_phi sin e_phi)``,
  turned into wheel-speed set points by (18), and one PI loop per wheel from the set point to
  the wheel torque, on wheel speeds estimated by differentiating the sampled pose
  (:func:`finite_difference_velocity`), with back-calculation anti-windup at the torque limit.

Every equation is a function of floats or of numpy arrays (``xp=math`` or ``xp=numpy``), so that
the scalar loop and the batch run the same code, as they do for the paper's law. The two
classes hold what a controller keeps between samples (the previous pose, the integrators).

Kanayama's errors are those of the reference seen from the robot,
``(e_x, e_y, e_phi) = -(x_e, y_e, phi_e)`` of (23), which the outputs report as (23) does.

Kanayama's law cannot stabilize a fixed pose: with ``v_d = w_d = 0`` it reduces to
``v_c = k_x e_x``, ``w_c = 0``, so a lateral or heading error stays (Brockett's condition rules
out any smooth time-invariant state feedback there). On the parking part of paper-1, on paper-2
(``v_d = 0``) and on parking it stops short; docs/comparison.md shows it.
"""

from dataclasses import dataclass
import math

from ofc_robot.controller import (control_signals, ControlOutput, require_positive_fields,
                                  tracking_errors)
from ofc_robot.model import require_positive

CONTROLLERS = ('paper', 'state-feedback', 'kanayama-pi')


@dataclass(frozen=True)
class KanayamaGains:
    """
    Gains of Kanayama's tracking law.

    The defaults are critically damped at 1 rad/s for a reference at 0.5 m/s: linearized about
    zero error at a constant ``v_d`` and ``w_d = 0``, ``e_y`` obeys
    ``s^2 + v_d k_phi s + v_d^2 k_y = 0`` and ``e_x`` decays at ``k_x``. So ``omega_n = v_d
    sqrt(k_y)`` and ``zeta = k_phi / (2 sqrt(k_y))``: ``k_y = (1 / 0.5)^2 = 4``, ``k_phi = 2
    sqrt(k_y) = 4`` (``zeta = 1`` at every speed), and ``k_x = 2 zeta omega_n = 2``, the rate
    ``c1 = 2`` of the paper's law. At 1 m/s (paper-1 before it stops) ``omega_n`` is 2 rad/s.
    See :meth:`critically_damped`.

    Attributes
    ----------
    k_x : float
        Gain on the longitudinal error [1/s].
    k_y : float
        Gain on the lateral error [1/m^2].
    k_phi : float
        Gain on the heading error [1/m].

    """

    k_x: float = 2.0
    k_y: float = 4.0
    k_phi: float = 4.0

    def __post_init__(self):
        """Check that every gain is finite and strictly positive."""
        require_positive_fields(self)

    @classmethod
    def critically_damped(cls, natural_frequency, design_speed):
        """
        Return the gains critically damped at ``natural_frequency`` for ``design_speed``.

        Parameters
        ----------
        natural_frequency : float
            ``omega_n`` of the lateral error at ``design_speed`` [rad/s], > 0.
        design_speed : float
            Reference speed ``v_d`` of the linearization [m/s], > 0.

        Returns
        -------
        KanayamaGains
            ``k_y = (omega_n / v)^2``, ``k_phi = 2 omega_n / v``, ``k_x = 2 omega_n``.

        """
        omega = require_positive('natural_frequency', natural_frequency)
        speed = require_positive('design_speed', design_speed)
        return cls(k_x=2.0 * omega, k_y=(omega / speed) ** 2, k_phi=2.0 * omega / speed)


@dataclass(frozen=True)
class WheelSpeedPI:
    """
    Design of the PI wheel-speed loops: a bandwidth and a torque limit.

    Each wheel is modelled as ``m11 omega_dot = tau - d omega`` (the coupling ``m12`` of ``M``
    is 4 % of ``m11`` for the paper's robot, the Coriolis term is small at these yaw rates).
    The PI's zero cancels the wheel's pole ``-d / m11``: ``k_p = bandwidth m11`` and ``k_i =
    bandwidth d``, so the loop is first order, ``omega / omega_c = bandwidth / (s +
    bandwidth)``. The default 20 rad/s is 10 times the tracking law's rates, 16 times below
    the Nyquist frequency at 100 Hz, and loses 11 degrees of phase margin to the one sample
    of delay (half from the finite difference, half from the zero-order hold). The back-
    calculation time is ``k_p / k_i = m11 / d`` (0.04 s for the paper's robot), as usual for
    a PI.

    Attributes
    ----------
    bandwidth : float
        Closed-loop bandwidth of each wheel-speed loop [rad/s].
    torque_limit : float
        Per-wheel torque limit [N m]; 200 N m, the default ``torque_limit`` of the nodes.

    """

    bandwidth: float = 20.0
    torque_limit: float = 200.0

    def __post_init__(self):
        """Check that both are finite and strictly positive."""
        require_positive_fields(self)

    def gains(self, model):
        """
        Return the PI gains for a robot.

        Parameters
        ----------
        model : RobotModel
            The robot that the controller knows (or the same attributes as arrays).

        Returns
        -------
        tuple
            ``(k_p, k_i, tracking_time)`` [N m s/rad, N m/rad, s]; ``d`` is the mean of
            ``d11`` and ``d22``.

        """
        damping = 0.5 * (model.params.d11 + model.params.d22)
        k_p = self.bandwidth * model.m11
        k_i = self.bandwidth * damping
        return k_p, k_i, k_p / k_i


def saturate(value, limit, xp=math):
    """
    Clip ``value`` to ``[-limit, limit]``, exactly (a clipped value is the limit).

    Parameters
    ----------
    value : float or numpy.ndarray
        Value to clip.
    limit : float
        Bound, >= 0.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    float or numpy.ndarray
        ``min(limit, max(-limit, value))``.

    """
    if xp is math:
        return min(limit, max(-limit, value))
    return xp.clip(value, -limit, limit)


def finite_difference_velocity(eta_prev, eta, dt, xp=math):
    """
    Body velocities from two consecutive sampled poses.

    The robot is taken to move on a circular arc between the samples (constant ``v`` and
    ``w``): then the chord points along the mean heading and is ``2 sin(h) / (2 h)`` times the
    arc, with ``h`` half the heading change. The factor is ``1 + h^2 / 6`` to ``O(h^4)``
    (``h`` is 5e-3 rad at 1 rad/s and 100 Hz). The estimate is that of the mid-sample time, half
    a sample late.

    Parameters
    ----------
    eta_prev, eta : sequence
        Poses ``(x, y, phi)`` at ``t - dt`` and ``t``, continuous yaw [m, m, rad]: floats or
        arrays.
    dt : float
        Sample period [s], > 0.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(v, w)`` [m/s, rad/s].

    """
    dx = eta[0] - eta_prev[0]
    dy = eta[1] - eta_prev[1]
    dphi = eta[2] - eta_prev[2]
    half = 0.5 * dphi
    heading = eta_prev[2] + half
    chord = xp.cos(heading) * dx + xp.sin(heading) * dy
    return chord * (1.0 + half * half / 6.0) / dt, dphi / dt


def kanayama_velocity(eta, ref, gains, xp=math):
    """
    Kanayama's tracking law: the body velocities to command.

    Parameters
    ----------
    eta : sequence
        Pose ``(x, y, phi)``, continuous yaw [m, m, rad].
    ref : ReferenceSample
        Virtual robot.
    gains : KanayamaGains
        The gains.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(v_c, w_c, x_e, y_e, phi_e)``: commanded velocities [m/s, rad/s] and the errors (23).

    """
    x_e, y_e, phi_e = tracking_errors(eta, ref, xp)
    # (e_x, e_y, e_phi) = -(x_e, y_e, phi_e); cos is even, sin odd.
    v_c = ref.v_d * xp.cos(phi_e) - gains.k_x * x_e
    w_c = ref.w_d - ref.v_d * (gains.k_y * y_e + gains.k_phi * xp.sin(phi_e))
    return v_c, w_c, x_e, y_e, phi_e


def wheel_pi_step(integral, set_point, estimate, dt, k_p, k_i, tracking_time, limit, xp=math):
    """
    One sample of a PI wheel-speed loop with back-calculation anti-windup.

    ``u = k_p e + I``, ``tau = sat(u)``, then ``I += dt (k_i e + (tau - u) / T_t)``: while the
    torque saturates, the integrator is pulled back until ``u - tau = k_i T_t e``, so it stays
    bounded and the loop leaves saturation without the overshoot of a wound-up integrator.

    Parameters
    ----------
    integral : float or numpy.ndarray
        Integrator ``I`` [N m].
    set_point, estimate : float or numpy.ndarray
        Wheel-speed set point and estimate [rad/s].
    dt : float
        Sample period [s]; ``dt <= tracking_time`` keeps the back-calculation stable.
    k_p, k_i : float or numpy.ndarray
        Proportional [N m s/rad] and integral [N m/rad] gains.
    tracking_time : float or numpy.ndarray
        Back-calculation time ``T_t`` [s].
    limit : float
        Torque limit [N m].
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(tau, integral)``: the torque to apply [N m], within the limit, and the next
        integrator.

    """
    error = set_point - estimate
    demand = k_p * error + integral
    torque = saturate(demand, limit, xp)
    return torque, integral + dt * (k_i * error + (torque - demand) / tracking_time)


def _check_scalar(name, t, output, xp):
    """Raise ``ValueError`` when a scalar run's torque is not finite (the batch flags it)."""
    if xp is math and not (math.isfinite(output.tau_1) and math.isfinite(output.tau_2)):
        raise ValueError(f'{name}: non-finite torque ({output.tau_1!r}, {output.tau_2!r}) '
                         f'at t={t!r} s')
    return output


class StateFeedback:
    """
    The law (22)-(30) fed the plant's true velocities instead of the observer's.

    Parameters
    ----------
    model : RobotModel
        The robot that the controller knows (or the same attributes as arrays).
    gains : ControllerGains
        Gains of the law (or the same attributes as arrays).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    """

    name = 'state-feedback'

    def __init__(self, model, gains, xp=math):
        self.model = model
        self.gains = gains
        self.xp = xp

    def step(self, t, eta, plant, ref):
        """
        Return the law's output at ``t``, and the velocities it used.

        Parameters
        ----------
        t : float
            Time since the reference started [s].
        eta : sequence
            Measured pose [m, m, rad].
        plant : sequence
            True plant state ``(x, y, phi, omega_1, omega_2)``; only the wheel speeds
            [rad/s] are read.
        ref : ReferenceSample
            Virtual robot at ``t``.

        Returns
        -------
        tuple
            ``(ControlOutput, v, w)``, with ``(v, w)`` [m/s, rad/s] the true velocities.

        """
        v, w = self.model.wheel_to_body(plant[3], plant[4])
        output = control_signals(t, eta, v, w, ref, self.gains, self.model, self.xp)
        return _check_scalar(self.name, t, output, self.xp), v, w


class KanayamaPI:
    """
    Kanayama's law, wheel-speed set points, and PI torque loops on finite-difference speeds.

    The outputs fill :class:`~ofc_robot.controller.ControlOutput` by analogy with the
    backstepping design: ``alpha_v, alpha_w`` are the kinematic commands ``(v_c, w_c)``,
    ``vbar, wbar`` the estimate minus them, ``phibar_e = phi_e`` (there is no virtual heading),
    ``k = 0`` (no ``k(t)``), and ``tau_vc, tau_wc`` are NaN (not defined for this law, not
    logged).

    Parameters
    ----------
    model : RobotModel
        The robot that the controller knows (or the same attributes as arrays).
    dt : float
        Sample period [s].
    gains : KanayamaGains, optional
        Tracking gains; the defaults.
    pi : WheelSpeedPI, optional
        Wheel loops; the defaults.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Notes
    -----
    The first sample has no previous pose: the speed estimate is then zero, as the simulated
    robots start at rest.

    """

    name = 'kanayama-pi'

    def __init__(self, model, dt, gains=None, pi=None, xp=math):
        self.model = model
        self.dt = require_positive('dt', dt)
        self.gains = KanayamaGains() if gains is None else gains
        self.pi = WheelSpeedPI() if pi is None else pi
        self.k_p, self.k_i, self.tracking_time = self.pi.gains(model)
        too_slow = self.dt > self.tracking_time
        if too_slow if xp is math else too_slow.any():
            raise ValueError(f'dt = {self.dt:g} s exceeds the anti-windup time k_p / k_i '
                             f'{self.tracking_time} s: sample faster')
        self.xp = xp
        self.eta_prev = None
        self.integrals = (0.0, 0.0)

    def step(self, t, eta, plant, ref):
        """
        Return the torques at ``t`` and the speed estimate, and advance the controller's state.

        Parameters
        ----------
        t : float
            Time since the reference started [s].
        eta : sequence
            Measured pose ``(x, y, phi)``, continuous yaw [m, m, rad].
        plant : sequence
            True plant state; not read (the loop sees only the pose).
        ref : ReferenceSample
            Virtual robot at ``t``.

        Returns
        -------
        tuple
            ``(ControlOutput, v_est, w_est)``, with the finite-difference velocities [m/s,
            rad/s].

        """
        xp, model = self.xp, self.model
        # + 0.0 copies an array, so that the stored pose cannot change with the caller's.
        eta = tuple(value + 0.0 for value in eta[0:3])
        if self.eta_prev is None:
            v_est, w_est = 0.0 * eta[0], 0.0 * eta[0]
        else:
            v_est, w_est = finite_difference_velocity(self.eta_prev, eta, self.dt, xp)
        self.eta_prev = eta
        v_c, w_c, x_e, y_e, phi_e = kanayama_velocity(eta, ref, self.gains, xp)
        set_points = model.body_to_wheel(v_c, w_c)
        estimates = model.body_to_wheel(v_est, w_est)
        torques = []
        integrals = []
        for integral, set_point, estimate in zip(self.integrals, set_points, estimates):
            torque, integral = wheel_pi_step(integral, set_point, estimate, self.dt, self.k_p,
                                             self.k_i, self.tracking_time,
                                             self.pi.torque_limit, xp)
            torques.append(torque)
            integrals.append(integral)
        self.integrals = tuple(integrals)
        undefined = math.nan + 0.0 * x_e
        output = ControlOutput(torques[0], torques[1], x_e, y_e, phi_e, phi_e, v_est - v_c,
                               w_est - w_c, v_c, w_c, 0.0 * x_e, undefined, undefined)
        return _check_scalar(self.name, t, output, xp), v_est, w_est


def make_baseline(controller, model, gains, dt, xp=math):
    """
    Build the controller named ``controller``, or ``None`` for the paper's law.

    Parameters
    ----------
    controller : str
        One of ``CONTROLLERS``.
    model : RobotModel
        The robot that the controller knows (or the same attributes as arrays).
    gains : ControllerGains
        Gains of the paper's law (used by ``state-feedback``).
    dt : float
        Sample period [s].
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    StateFeedback or KanayamaPI or None
        Its ``step(t, eta, plant, ref)`` returns ``(ControlOutput, v, w)``.

    """
    if controller == 'paper':
        return None
    if controller == 'state-feedback':
        return StateFeedback(model, gains, xp)
    if controller == 'kanayama-pi':
        return KanayamaPI(model, dt, xp=xp)
    raise ValueError(f'controller must be one of {CONTROLLERS}, got {controller!r}')
