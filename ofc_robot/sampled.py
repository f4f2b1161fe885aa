"""
Sampled-data schemes for the law (22)-(30): which torque to hold over a control period.

The law is static: the closed loop's state is the plant's and the observer's. A sampled loop
computes the torque at ``t_k`` and holds it over ``[t_a, t_a + dt)``; ``t_a = t_k``, or
``t_(k+1)`` with a computation delay. The schemes (derived in docs/derivations.md, section 14,
"the sampled-data scheme"):

- ``zoh``: the law at the time ``t_a`` the torque starts to act, on the state predicted to
  ``t_a`` (without latency nor delay: the newest pose and estimate, the paper's law sampled;
  deviation from the continuous loop first order in ``dt``).
- ``midpoint`` (the default): the law at the middle of the hold, ``t_a + dt / 2``, on the
  state that the continuous closed loop would reach then, plus a correction of order
  ``dt^2`` for the damping and the curvature of the torque over the hold
  (:func:`hold_correction`); the deviation from the continuous loop is second order in
  ``dt``.

The prediction (:func:`predict_state`) starts at the newest pose (stamp ``t_s``) and the
observer state at that stamp, and uses only what the controller knows: the observer's model
and the torques sent, each from the time it starts to act. So the same functions compensate
pose latency and computation delay: the prediction runs from the pose's stamp to the time at
which the torque acts.

Times are integer nanoseconds, as ROS stamps (``rclpy.time.Time.nanoseconds``), so that the
ROS nodes and :func:`ofc_robot.simulation.simulate_sampled` take the same steps. The functions
hold no state: the caller keeps the histories.

ROS parameters (the nodes declare them; ``ofc-sim`` reads them from the same YAML files):
``controller.sampling_scheme`` (string, one of ``SAMPLING_SCHEMES``),
``controller.latency_compensation`` (bool), ``controller.computation_delay`` (bool),
``plant_simulator.pose_latency`` [s], ``plant_simulator.pose_latency_jitter`` [s] and
``plant_simulator.latency_seed`` (int).
"""

from functools import lru_cache, partial
import math
from typing import NamedTuple

from ofc_robot.compiled import flat_function
from ofc_robot.controller import control_law, ControlOutput
from ofc_robot.model import check_state, PLANT_STATE_NAMES, require_positive, substep_count
from ofc_robot.observer import OBSERVER_STATE_NAMES, observer_step, velocity_estimate
from ofc_robot.parameters import default, SAMPLING_SCHEMES
from ofc_robot.transform import q_entries

DEFAULT_SAMPLING_SCHEME = default('sampling_scheme')
# Fixed-point passes of the midpoint scheme: the prediction over the hold needs the torque it
# computes. The first pass predicts with the newest torque sent; each pass shrinks the error of
# the guess by a factor of order dt times the law's gain on the velocity estimate
# (docs/derivations.md, section 14).
MIDPOINT_PASSES = 3
# Largest RK4 substep of the prediction [s]: against the damping rate lambda of the observer
# (about 27 1/s on the Section V robot) the local relative error (lambda h)^5 / 120 is 4e-7.
PREDICTION_SUBSTEP = 5e-3


class HeldTorque(NamedTuple):
    """
    The torque to hold and where the law was evaluated.

    Attributes
    ----------
    output : ControlOutput
        The law's output at ``time_ns`` (``output.tau_1``, ``output.tau_2`` [N m]).
    time_ns : int
        Time at which the law was evaluated [ns].
    eta : tuple of float
        Predicted pose at ``time_ns`` [m, m, rad].
    x_hat : tuple of float
        Predicted observer state at ``time_ns``.
    v_hat, w_hat : float
        Predicted velocity estimates at ``time_ns`` [m/s, rad/s].

    """

    output: object
    time_ns: int
    eta: tuple
    x_hat: tuple
    v_hat: float
    w_hat: float


def check_scheme(scheme):
    """
    Return ``scheme`` if it is one of ``SAMPLING_SCHEMES``, else raise ``ValueError``.

    Parameters
    ----------
    scheme : str
        Name of the sampled-data scheme.

    Returns
    -------
    str
        The scheme.

    """
    if scheme not in SAMPLING_SCHEMES:
        raise ValueError(f'sampling_scheme must be one of {SAMPLING_SCHEMES}, got {scheme!r}')
    return scheme


def check_time_ns(name, value):
    """Return ``value`` if it is an integer time [ns], else raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} must be an integer time in nanoseconds, got {value!r}')
    return value


def observer_state_from_estimate(eta_hat, v_hat, w_hat, phi, model):
    """
    Return the observer state from a published estimate (pose and body velocities).

    Inverts (16) and (18) as :func:`ofc_robot.observer.velocity_estimate` computes them:
    ``X_hat = Q(phi) omega_hat`` with ``omega_hat`` the wheel speeds of ``(v_hat, w_hat)``.

    Parameters
    ----------
    eta_hat : sequence of float
        Estimated pose ``(x_hat, y_hat, phi_hat)`` [m, m, rad], continuous yaw (unwrapped
        next to ``phi``).
    v_hat, w_hat : float
        Estimated velocities [m/s, rad/s].
    phi : float
        Measured continuous yaw that the estimate was computed with [rad].
    model : RobotModel
        The robot.

    Returns
    -------
    tuple of float
        ``(x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``.

    """
    check_state('estimate', tuple(eta_hat) + (v_hat, w_hat, phi),
                ('x_hat', 'y_hat', 'phi_hat', 'v_hat', 'w_hat', 'phi'))
    omega_1, omega_2 = model.body_to_wheel(v_hat, w_hat)
    q11, q12, q21, q22 = q_entries(phi, model)
    return tuple(eta_hat) + (q11 * omega_1 + q12 * omega_2, q21 * omega_1 + q22 * omega_2)


def torque_pieces(torques, start_ns, end_ns):
    """
    Split ``[start_ns, end_ns]`` where the applied torque changes.

    Parameters
    ----------
    torques : sequence of (int, tuple of float)
        ``(start_ns, (tau_1, tau_2))``: each torque acts from its start until the next one
        starts [ns, N m]; sorted by start. Before the first start the torque is zero.
    start_ns, end_ns : int
        The interval [ns], ``start_ns <= end_ns``.

    Returns
    -------
    list of (int, int, tuple of float)
        ``(begin_ns, end_ns, tau)`` of each piece of positive length, in order.

    """
    if end_ns < start_ns:
        raise ValueError(f'interval ends before it starts: {start_ns} > {end_ns}')
    pieces = []
    position = start_ns
    current = (0.0, 0.0)
    for index, (begin, tau) in enumerate(torques):
        if index and begin < torques[index - 1][0]:
            raise ValueError('torques must be sorted by their start times')
        if begin <= position:
            current = tuple(tau)
            continue
        if begin >= end_ns:
            break
        pieces.append((position, begin, current))
        position, current = begin, tuple(tau)
    if position < end_ns:
        pieces.append((position, end_ns, current))
    return pieces


def torque_at(torques, time_ns):
    """
    Return the torque acting at ``time_ns`` in a schedule as :func:`torque_pieces` takes it.

    Parameters
    ----------
    torques : sequence of (int, tuple of float)
        ``(start_ns, tau)``, sorted by start [ns, N m].
    time_ns : int
        The time [ns].

    Returns
    -------
    tuple of float
        The torque of the newest start not after ``time_ns``; zero before the first [N m].

    """
    return torque_pieces(torques, time_ns, time_ns + 1)[0][2]


def advance_observer(x_hat, start, end, torques, observer, method='rk4-foh'):
    """
    Advance the observer between two poses, one :func:`observer_step` per torque piece.

    The pose is linear between both ends (each piece starts and ends exactly at the given
    poses when it covers the whole interval), as the observer node does.

    Parameters
    ----------
    x_hat : sequence of float
        Observer state at ``start``.
    start, end : (int, tuple of float)
        ``(stamp_ns, eta)`` at both ends, ``end`` not before ``start``.
    torques : sequence of (int, tuple of float)
        Torque schedule, as :func:`torque_pieces` takes it.
    observer : PassiveObserver
        Model and gains.
    method : str
        One of ``OBSERVER_METHODS``.

    Returns
    -------
    tuple of float
        Observer state at ``end``.

    """
    start_ns, start_eta = start
    end_ns, end_eta = end

    def at(time_ns):
        if time_ns in (start_ns, end_ns):
            return start_eta if time_ns == start_ns else end_eta
        weight = (time_ns - start_ns) / (end_ns - start_ns)
        return tuple(a + weight * (b - a) for a, b in zip(start_eta, end_eta))

    estimate = tuple(x_hat)
    for begin, finish, tau in torque_pieces(torques, start_ns, end_ns):
        estimate = observer_step(estimate, at(begin), at(finish), tau, (finish - begin) / 1e9,
                                 observer, method)
    return estimate


def predict_state(t_ns, poses, x_hat, torques, observer, max_substep=PREDICTION_SUBSTEP):
    """
    Predict the pose and the observer state from the newest pose to ``t_ns``, by the model.

    No pose is measured after the newest one, so the observer's model predicts both: the pose
    moves with the observer's velocity estimate, ``d eta_p / dt = J(eta_p) Q^-1(phi_p) X_hat``
    (18), and the observer (12) runs on that pose, under the torque schedule. Both are one
    system, integrated by RK4 substeps of at most ``max_substep`` within each torque piece.
    The prediction is exact for the model when the observer has converged; otherwise the pose
    errs by the horizon times the velocity error of the estimate.

    Parameters
    ----------
    t_ns : int
        Time to predict to [ns], not before the newest stamp.
    poses : sequence of (int, tuple of float)
        ``(stamp_ns, eta)`` with continuous yaw [ns, (m, m, rad)], stamps increasing; the
        newest (last) is the one predicted from.
    x_hat : sequence of float
        Observer state at the newest stamp.
    torques : sequence of (int, tuple of float)
        ``(start_ns, tau)``: every torque that acts after the newest stamp, and the one acting
        at it [ns, N m], sorted (:func:`torque_pieces`).
    observer : PassiveObserver
        Model and gains.
    max_substep : float
        Largest RK4 substep [s], > 0.

    Returns
    -------
    tuple
        ``(eta, x_hat)`` at ``t_ns``.

    """
    stamp, eta = _prediction_start(t_ns, poses, x_hat, max_substep)
    return _predict(predictor_constants(observer), tuple(eta), tuple(x_hat),
                    torque_pieces(torques, stamp, t_ns), max_substep)


def _prediction_start(t_ns, poses, x_hat, max_substep):
    """Check the inputs of :func:`predict_state`; return the newest pose's stamp and pose."""
    check_time_ns('t_ns', t_ns)
    if not poses:
        raise ValueError('predict_state needs at least one pose')
    stamp, eta = poses[-1]
    check_time_ns('pose stamp', stamp)
    if t_ns < stamp:
        raise ValueError(f'cannot predict back in time: t_ns={t_ns} before the pose stamp '
                         f'{stamp}')
    require_positive('max_substep', max_substep)
    check_state('pose', eta, PLANT_STATE_NAMES)
    check_state('observer state', x_hat, OBSERVER_STATE_NAMES)
    return stamp, eta


def _predict(constants, pose, estimate, pieces, max_substep):
    """Run :func:`predict_state`'s substeps over checked ``pieces`` of :func:`torque_pieces`."""
    for begin, end, tau in pieces:
        duration = (end - begin) / 1e9
        count = substep_count(duration, max_substep)
        for _ in range(count):
            pose, estimate = _model_step(constants, pose, estimate, tau, duration / count)
    return pose, estimate


def model_step(observer, eta, x_hat, tau, dt, xp=math):
    """
    Take one RK4 step of the predictor: pose by the estimated velocity, observer on that pose.

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains.
    eta : tuple of float
        Predicted pose ``(x, y, phi)`` [m, m, rad].
    x_hat : tuple of float
        Observer state.
    tau : tuple of float
        Wheel torques held over the step [N m].
    dt : float
        Step [s].
    xp : module
        ``math`` for floats, ``numpy`` for arrays of one entry per robot (the batch).

    Returns
    -------
    tuple
        ``(eta, x_hat)`` after the step.

    """
    return _model_step(predictor_constants(observer), eta, x_hat, tau, dt, xp)


def predictor_constants(observer):
    """
    Return the constants of :func:`model_step` for ``observer``, in the order it unpacks them.

    Parameters
    ----------
    observer : PassiveObserver
        Model and gains.

    Returns
    -------
    tuple of float
        ``(q_rate, n11, n12, delta, inv_det, det, half_r, b, d11, d22, k01_x, k01_y,
        k01_phi, p01_x, p01_y, p01_phi, p02_1, p02_2)``.

    """
    model = observer.model
    p = model.params
    gains = observer.gains
    return ((model.q_rate, model.n11, model.n12, model.delta,
             -1.0 / (model.n11 * model.delta), -model.n11 * model.delta, 0.5 * p.r, p.b,
             p.d11, p.d22) + tuple(gains.k01) + tuple(gains.p01) + tuple(gains.p02))


# One closure per pair of functions: numpy's is asked for at every step of the batch.
@lru_cache(maxsize=4)
def _flat_model_step(cos, sin):
    """Return the flat predictor step on ``cos`` and ``sin``: ``math``'s or ``numpy``'s."""
    def flat_model_step(constants, eta, x_hat, tau, dt):
        """
        :func:`model_step` as one flat function of :func:`predictor_constants`.

        It is the RK4 step of :func:`ofc_robot.observer.pose_terms`,
        :func:`ofc_robot.observer.derivative_from_terms` and ``RobotModel.wheel_to_body``
        written out, the same floating-point operations in the same order, so its results are
        the same bit for bit (test/test_sampled.py compares it with those functions): CPython
        spends most of the generic step on calls, tuples and attribute look-ups (four stages
        per step, four steps per midpoint torque at 500 Hz with compensation). Each stage
        computes, at the pose ``(x, y, phi)`` and the estimate ``(xh, yh, ph, X_1, X_2)``:
        the entries of ``Q^-1`` and ``Q`` (10), the factors of ``K02`` (13),
        ``omega_hat = Q^-1 X_hat`` (16), ``(v_hat, w_hat)`` (18), the pose rate
        ``(cos phi v_hat, sin phi v_hat, w_hat)`` and the observer's right-hand side (12).
        """
        (q_rate, n11, n12, delta, inv_det, det, half_r, b, d11, d22, k_x, k_y, k_p, p_x, p_y,
         p_p, p02_1, p02_2) = constants
        tau_1, tau_2 = tau
        x0, y0, p0 = eta
        xh0, yh0, ph0, big0_1, big0_2 = x_hat

        def rates(x, y, phi, xh, yh, ph, big_1, big_2):
            angle = q_rate * phi
            cos_a = cos(angle)
            sin_a = sin(angle)
            qq11 = n11 * cos_a
            qq12 = delta * sin_a - n12 * cos_a
            qq21 = n11 * sin_a
            qq22 = -n12 * sin_a - delta * cos_a
            i11, i12 = qq22 * inv_det, -qq12 * inv_det
            i21, i22 = -qq21 * inv_det, qq11 * inv_det
            q11, q12, q21, q22 = i22 * det, -i12 * det, -i21 * det, i11 * det
            cos_p, sin_p = cos(phi), sin(phi)
            u_1 = half_r * (i11 + i21)
            u_2 = half_r * (i12 + i22)
            s_1 = half_r * (i11 - i21) / b
            s_2 = half_r * (i12 - i22) / b
            omega_1 = i11 * big_1 + i12 * big_2
            omega_2 = i21 * big_1 + i22 * big_2
            v_hat = half_r * (omega_1 + omega_2)
            w_hat = half_r * (omega_1 - omega_2) / b
            e_x, e_y, e_phi = x - xh, y - yh, phi - ph
            f_1 = tau_1 - d11 * omega_1
            f_2 = tau_2 - d22 * omega_2
            g_1 = n11 * f_1 + n12 * f_2
            g_2 = n12 * f_1 + n11 * f_2
            planar = cos_p * p_x * e_x + sin_p * p_y * e_y
            heading = p_p * e_phi
            # The pose moves as the estimate says: cos phi v_hat is both rates' first term.
            v_x, v_y = cos_p * v_hat, sin_p * v_hat
            return (v_x, v_y, w_hat, v_x + k_x * e_x, v_y + k_y * e_y, w_hat + k_p * e_phi,
                    q11 * g_1 + q12 * g_2 + (u_1 * planar + s_1 * heading) / p02_1,
                    q21 * g_1 + q22 * g_2 + (u_2 * planar + s_2 * heading) / p02_2)

        a_0, a_1, a_2, a_3, a_4, a_5, a_6, a_7 = rates(x0, y0, p0, xh0, yh0, ph0, big0_1, big0_2)
        h = 0.5 * dt
        b_0, b_1, b_2, b_3, b_4, b_5, b_6, b_7 = rates(
            x0 + h * a_0, y0 + h * a_1, p0 + h * a_2, xh0 + h * a_3, yh0 + h * a_4,
            ph0 + h * a_5, big0_1 + h * a_6, big0_2 + h * a_7)
        c_0, c_1, c_2, c_3, c_4, c_5, c_6, c_7 = rates(
            x0 + h * b_0, y0 + h * b_1, p0 + h * b_2, xh0 + h * b_3, yh0 + h * b_4,
            ph0 + h * b_5, big0_1 + h * b_6, big0_2 + h * b_7)
        d_0, d_1, d_2, d_3, d_4, d_5, d_6, d_7 = rates(
            x0 + dt * c_0, y0 + dt * c_1, p0 + dt * c_2, xh0 + dt * c_3, yh0 + dt * c_4,
            ph0 + dt * c_5, big0_1 + dt * c_6, big0_2 + dt * c_7)
        h = dt / 6.0
        return ((x0 + h * (a_0 + 2.0 * b_0 + 2.0 * c_0 + d_0),
                 y0 + h * (a_1 + 2.0 * b_1 + 2.0 * c_1 + d_1),
                 p0 + h * (a_2 + 2.0 * b_2 + 2.0 * c_2 + d_2)),
                (xh0 + h * (a_3 + 2.0 * b_3 + 2.0 * c_3 + d_3),
                 yh0 + h * (a_4 + 2.0 * b_4 + 2.0 * c_4 + d_4),
                 ph0 + h * (a_5 + 2.0 * b_5 + 2.0 * c_5 + d_5),
                 big0_1 + h * (a_6 + 2.0 * b_6 + 2.0 * c_6 + d_6),
                 big0_2 + h * (a_7 + 2.0 * b_7 + 2.0 * c_7 + d_7)))

    return flat_model_step


# On floats, the loop's case, compiled if it can be (ofc_robot.compiled); arguments as the
# predictor passes them: the constants, the pose, the estimate, the torque, the step.
_model_step_floats = flat_function(((1.0,) * 18, (0.0, 0.0, 0.0), (0.0,) * 5, (0.0, 0.0),
                                    1e-3))(_flat_model_step(math.cos, math.sin))


def _model_step(constants, eta, x_hat, tau, dt, xp=math):
    """
    :func:`model_step` as one flat function of :func:`predictor_constants`.

    On floats (``xp`` is ``math``) the function of :data:`_model_step_floats`, compiled
    by numba if it can be, else the same function on ``numpy``'s ``cos`` and ``sin``.
    """
    if xp is math:
        return _model_step_floats(constants, tuple(eta), tuple(x_hat), tuple(tau), dt)
    return _flat_model_step(xp.cos, xp.sin)(constants, eta, x_hat, tau, dt)


def held_torque(start_ns, step_ns, poses, x_hat, torques, reference, gains, observer,
                scheme=DEFAULT_SAMPLING_SCHEME, max_substep=PREDICTION_SUBSTEP,
                time_origin_ns=0):
    """
    Return the torque to hold over ``[start_ns, start_ns + step_ns)`` by a sampled-data scheme.

    ``zoh``: the law at ``start_ns`` on the state predicted to it. ``midpoint``: the law at
    ``start_ns + step_ns / 2`` on the state that the continuous closed loop would reach then,
    plus :func:`hold_correction`. The prediction over the hold needs the torque being
    computed: it is solved by ``MIDPOINT_PASSES`` fixed-point passes from the newest torque
    sent.

    Parameters
    ----------
    start_ns : int
        Time at which the torque starts to act [ns], not before the newest pose's stamp: the
        sample time plus the computation delay with latency compensation; the newest pose's
        stamp without it (the law then takes the pose as current).
    step_ns : int
        Hold [ns], > 0.
    poses : sequence of (int, tuple of float)
        ``(stamp_ns, eta)`` [ns, (m, m, rad)], continuous yaw, the newest last.
    x_hat : sequence of float
        Observer state at the newest stamp.
    torques : sequence of (int, tuple of float)
        ``(start_ns, tau)`` [ns, N m] of the torques sent, sorted: the one acting at the newest
        stamp and every later one (the midpoint scheme also uses the two before
        ``start_ns``); those from ``start_ns`` on are ignored.
    reference : callable
        ``reference(t) -> ReferenceSample``, the virtual robot at its own time ``t`` [s].
    gains : ControllerGains
        The law's gains.
    observer : PassiveObserver
        The observer (its model is the robot's).
    scheme : str
        One of ``SAMPLING_SCHEMES``.
    max_substep : float
        Largest RK4 substep of the prediction [s].
    time_origin_ns : int
        Stamp at which the reference's time is zero [ns]: the law runs at
        ``t = (time_ns - time_origin_ns) / 1e9``.

    Returns
    -------
    HeldTorque
        The torque (``output.tau_1``, ``output.tau_2``) and the predicted state it came from.

    """
    check_scheme(scheme)
    check_time_ns('start_ns', start_ns)
    check_time_ns('step_ns', step_ns)
    if step_ns <= 0:
        raise ValueError(f'step_ns must be > 0, got {step_ns}')
    known = [item for item in torques if item[0] < start_ns]
    check_time_ns('time_origin_ns', time_origin_ns)
    # What predict_state checks, once: the passes below share the checked inputs.
    stamp, eta = _prediction_start(start_ns, poses, x_hat, max_substep)
    constants = predictor_constants(observer)
    # Every pass predicts over the same torques up to start_ns (the pieces of the prediction
    # to the midpoint begin with those to start_ns), so that part is integrated once.
    at_start = _predict(constants, tuple(eta), tuple(x_hat),
                        torque_pieces(known, stamp, start_ns), max_substep)
    law = partial(_law_from, gains=gains, model=observer.model, time_origin_ns=time_origin_ns)
    if scheme == 'zoh':
        return law(start_ns, at_start, reference((start_ns - time_origin_ns) / 1e9))
    target_ns = start_ns + step_ns // 2
    if known:
        previous = guess = tuple(known[-1][1])
    else:
        first = law(stamp, (tuple(eta), tuple(x_hat)), reference((stamp - time_origin_ns) / 1e9))
        previous = guess = (first.output.tau_1, first.output.tau_2)
    sample = reference((target_ns - time_origin_ns) / 1e9)
    # Each pass predicts over the one piece [start_ns, target_ns], by _predict's substeps.
    hold_s = (target_ns - start_ns) / 1e9
    count = substep_count(hold_s, max_substep) if target_ns > start_ns else 0
    substep = hold_s / count if count else 0.0
    guess_1, guess_2 = guess
    previous_1, previous_2 = previous
    for _ in range(MIDPOINT_PASSES):
        # The continuous law's torque over [t_a, t_a + dt/2] is about a ramp to the torque
        # sought, of slope (guess - previous) / dt: held at its mean, 3/4 guess + 1/4
        # previous, the model reaches the continuous loop's state at the midpoint to O(dt^3).
        ramp = (0.75 * guess_1 + 0.25 * previous_1, 0.75 * guess_2 + 0.25 * previous_2)
        predicted = at_start
        for _ in range(count):
            predicted = _model_step(constants, *predicted, ramp, substep)
        result = law(target_ns, predicted, sample)
        guess_1, guess_2 = result.output.tau_1, result.output.tau_2
    guess = (guess_1, guess_2)
    tau_1, tau_2 = hold_correction(guess, known, start_ns, step_ns, observer.model)
    # As _replace twice, without its keyword machinery.
    return HeldTorque(ControlOutput(tau_1, tau_2, *result.output[2:]), *result[1:])


def hold_correction(tau, torques, start_ns, step_ns, model):
    """
    Add to the midpoint torque what makes the held torque act as the continuous law's.

    Over a hold of ``dt`` the damping weighs the early part of the continuous torque less
    (``omega_dot = M^-1 (tau - D omega) + ...``), and the midpoint value misses the curvature
    of the torque: holding ``tau_m + dt^2 (tau_ddot / 24 + D M^-1 tau_dot / 12)`` ends the hold
    at the continuous law's wheel speeds up to ``O(dt^4)`` (docs/derivations.md). The rates come
    from the torques of the two previous periods, when they are one period apart.

    Parameters
    ----------
    tau : tuple of float
        The law's torque at the middle of the hold [N m].
    torques : sequence of (int, tuple of float)
        ``(start_ns, tau)`` of the torques sent before, sorted.
    start_ns, step_ns : int
        Start and length of the hold [ns].
    model : RobotModel
        The robot (its ``D`` and ``M^-1``).

    Returns
    -------
    tuple of float
        The torque to hold [N m].

    """
    # Written out on floats (the same operations in the same order as on the vectors of
    # docs/derivations.md): once per torque, with two passes of the law, it counts.
    if not torques or torques[-1][0] != start_ns - step_ns:
        return tuple(tau)
    tau_1, tau_2 = tau
    last = torques[-1][1]
    dt = step_ns / 1e9
    rate_1 = (tau_1 - last[0]) / dt
    rate_2 = (tau_2 - last[1]) / dt
    if len(torques) > 1 and torques[-2][0] == start_ns - 2 * step_ns:
        first = torques[-2][1]
        dt_sq = dt * dt
        curvature_1 = (tau_1 - 2.0 * last[0] + first[0]) / dt_sq
        curvature_2 = (tau_2 - 2.0 * last[1] + first[1]) / dt_sq
    else:
        curvature_1 = curvature_2 = 0.0
    p = model.params
    # D M^-1 tau_dot, M^-1 = [[n11, n12], [n12, n11]].
    damped_1 = p.d11 * (model.n11 * rate_1 + model.n12 * rate_2)
    damped_2 = p.d22 * (model.n12 * rate_1 + model.n11 * rate_2)
    h2 = dt * dt
    return (tau_1 + h2 * (curvature_1 / 24.0 + damped_1 / 12.0),
            tau_2 + h2 * (curvature_2 / 24.0 + damped_2 / 12.0))


def _law_from(t_ns, predicted, sample, gains, model, time_origin_ns):
    """Return the law at ``t_ns`` on ``predicted = (eta, x_hat)`` and the reference ``sample``."""
    eta, x_hat = predicted
    _, _, v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)
    output = control_law((t_ns - time_origin_ns) / 1e9, eta, v_hat, w_hat, sample, gains, model)
    return HeldTorque(output, t_ns, eta, x_hat, v_hat, w_hat)
