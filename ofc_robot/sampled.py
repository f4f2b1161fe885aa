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

from functools import partial
from typing import NamedTuple

from ofc_robot.controller import control_law
from ofc_robot.model import (check_state, PLANT_STATE_NAMES, require_positive, rk4_step,
                             substep_count)
from ofc_robot.observer import (derivative_from_terms, OBSERVER_STATE_NAMES, observer_step,
                                pose_terms, velocity_estimate, wheel_estimate)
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
    pose, estimate = tuple(eta), tuple(x_hat)
    for begin, end, tau in torque_pieces(torques, stamp, t_ns):
        duration = (end - begin) / 1e9
        count = substep_count(duration, max_substep)
        for _ in range(count):
            pose, estimate = model_step(observer, pose, estimate, tau, duration / count)
    return pose, estimate


def model_step(observer, eta, x_hat, tau, dt):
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

    Returns
    -------
    tuple
        ``(eta, x_hat)`` after the step.

    """
    def rates(_, state):
        terms = pose_terms(observer, state[0:3])
        omega_1, omega_2 = wheel_estimate(*terms[5:9], state[3:8])
        v_hat, w_hat = observer.model.wheel_to_body(omega_1, omega_2)
        return ((v_hat * terms[3], v_hat * terms[4], w_hat)
                + derivative_from_terms(observer, state[3:8], terms, tau))

    state = rk4_step(rates, 0.0, tuple(eta) + tuple(x_hat), dt)
    return state[0:3], state[3:8]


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
    law = partial(_law_at, poses=poses, x_hat=x_hat, reference=reference, gains=gains,
                  observer=observer, max_substep=max_substep, time_origin_ns=time_origin_ns)
    if scheme == 'zoh':
        return law(start_ns, known)
    target_ns = start_ns + step_ns // 2
    if known:
        previous = guess = tuple(known[-1][1])
    else:
        first = law(poses[-1][0], ())
        previous = guess = (first.output.tau_1, first.output.tau_2)
    for _ in range(MIDPOINT_PASSES):
        # The continuous law's torque over [t_a, t_a + dt/2] is about a ramp to the torque
        # sought, of slope (guess - previous) / dt: held at its mean, 3/4 guess + 1/4
        # previous, the model reaches the continuous loop's state at the midpoint to O(dt^3).
        ramp = tuple(0.75 * g + 0.25 * p for g, p in zip(guess, previous))
        result = law(target_ns, known + [(start_ns, ramp)])
        guess = (result.output.tau_1, result.output.tau_2)
    tau = hold_correction(guess, known, start_ns, step_ns, observer.model)
    return result._replace(output=result.output._replace(tau_1=tau[0], tau_2=tau[1]))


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
    previous = [item[1] for item in torques[-2:]]
    starts = [item[0] for item in torques[-2:]]
    expected = [start_ns - step_ns * (len(starts) - i) for i in range(len(starts))]
    if not previous or starts[-1] != expected[-1]:
        return tuple(tau)
    dt = step_ns / 1e9
    rate = [(a - b) / dt for a, b in zip(tau, previous[-1])]
    if len(previous) == 2 and starts == expected:
        curvature = [(a - 2.0 * b + c) / (dt * dt)
                     for a, b, c in zip(tau, previous[1], previous[0])]
    else:
        curvature = [0.0, 0.0]
    p = model.params
    # D M^-1 tau_dot, M^-1 = [[n11, n12], [n12, n11]].
    damped = (p.d11 * (model.n11 * rate[0] + model.n12 * rate[1]),
              p.d22 * (model.n12 * rate[0] + model.n11 * rate[1]))
    h2 = dt * dt
    return tuple(t + h2 * (c / 24.0 + d / 12.0) for t, c, d in zip(tau, curvature, damped))


def _law_at(t_ns, torques, poses, x_hat, reference, gains, observer, max_substep,
            time_origin_ns):
    """Return the law at ``t_ns`` on the state predicted to it, as a :class:`HeldTorque`."""
    eta, predicted = predict_state(t_ns, poses, x_hat, torques, observer, max_substep)
    _, _, v_hat, w_hat = velocity_estimate(eta[2], predicted, observer.model)
    t = (t_ns - time_origin_ns) / 1e9
    output = control_law(t, eta, v_hat, w_hat, reference(t), gains, observer.model)
    return HeldTorque(output, t_ns, eta, predicted, v_hat, w_hat)
