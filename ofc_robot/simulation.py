"""
Offline closed-loop simulation: plant (1), observer (12) and controller (22)-(30).

Two modes:

- ``continuous``: plant, observer and controller as one ODE, solved by DOP853 (tolerances
  ``rtol = atol = 1e-10`` by default); the observer sees the pose continuously and the torque
  is continuous.
- ``sampled``: what a ROS loop does. At each sample ``t_k`` the pose is measured, the observer
  is advanced from ``t_(k-1)`` with the torque held over that period, the controller computes
  ``tau_k`` by a sampled-data scheme (:mod:`ofc_robot.sampled`: ``midpoint`` by default,
  ``zoh`` for the law sampled at ``t_k``), and the plant integrates (RK4 substeps) under
  ``tau_k`` held until ``t_(k+1)``. Optionally the pose arrives late (a fixed latency and a
  seeded jitter) and the torque acts one period late (computation delay); the controller then
  predicts from the pose's stamp to the time its torque acts.

Times of the sampled loop are integer nanoseconds (``t_k = k dt_ns``), as on a ROS clock, so
that the ROS nodes, which call the same functions, reproduce this loop to round-off.
"""

from dataclasses import dataclass
import math
import time

import numpy as np
from ofc_robot.adaptation import ESTIMATE_NAMES, make_extension
from ofc_robot.baselines import make_baseline
from ofc_robot.controller import control_law, ControlOutput, tracking_errors
from ofc_robot.model import disturbance_derivative, plant_derivative, plant_step
from ofc_robot.model import require_positive, RobotModel
from ofc_robot.observer import observer_derivative, velocity_estimate
from ofc_robot.reference import NearestBranch
from ofc_robot.sampled import advance_observer, torque_at
from ofc_robot.sampled_loop import PoseDelayLine, SampledLaw
from ofc_robot.transform import q_entries

TRAJECTORY_COLUMNS = (
    't', 'x', 'y', 'phi', 'x_d', 'y_d', 'phi_d', 'x_e', 'y_e', 'phi_e', 'err_norm',
    'obs_err_norm', 'v', 'w', 'v_hat', 'w_hat', 'tau_1', 'tau_2', 'omega_1', 'omega_2',
    'x_hat', 'y_hat', 'phi_hat', 'X_hat_1', 'X_hat_2', 'phibar_e', 'vbar', 'wbar', 'k')

MODES = ('continuous', 'sampled')


def period_ns(rate_hz):
    """
    Return the sample period in integer nanoseconds.

    Parameters
    ----------
    rate_hz : float
        Rate [Hz], > 0.

    Returns
    -------
    int
        The period [ns].

    """
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f'rate_hz must be a finite positive number, got {rate_hz!r}')
    return int(round(1e9 / rate_hz))


def ns_to_s(nanoseconds):
    """Convert integer nanoseconds to seconds, as ``rclpy.time.Time.nanoseconds / 1e9``."""
    return nanoseconds / 1e9


def advance_plant(state, tau, start_ns, end_ns, model, events, max_substep, disturbance=None):
    """
    Integrate the plant from ``start_ns`` to ``end_ns`` under a held torque, with events.

    An event at ``t_e`` with ``start < t_e <= end`` splits the step and is applied at
    ``t_e``, so a measurement at ``t_e`` sees the perturbed pose.

    Parameters
    ----------
    state : sequence of float
        ``(x, y, phi, omega_1, omega_2)`` at ``start_ns``.
    tau : sequence of float
        Wheel torques held over the step [N m].
    start_ns, end_ns : int
        Times [ns].
    model : RobotModel
        The robot.
    events : sequence of PoseEvent
        Perturbations, sorted by time.
    max_substep : float
        Largest RK4 substep [s].
    disturbance : PlantDisturbance, optional
        Slope and Coulomb friction on the plant; none by default.

    Returns
    -------
    tuple of float
        State at ``end_ns``.

    """
    position = start_ns
    for event in events:
        event_ns = int(round(event.time * 1e9))
        if start_ns < event_ns <= end_ns:
            if event_ns > position:  # two events at one instant need no step between them
                state = plant_step(ns_to_s(position), state, tau,
                                   ns_to_s(event_ns - position), model, max_substep,
                                   disturbance)
            state = event.apply(state)
            position = event_ns
    if position < end_ns:
        state = plant_step(ns_to_s(position), state, tau, ns_to_s(end_ns - position), model,
                           max_substep, disturbance)
    return tuple(state)


def apply_events(state, events, when):
    """
    Return the plant state after the events for which ``when(event)`` holds, in their order.

    Parameters
    ----------
    state : sequence of float
        ``(x, y, phi, omega_1, omega_2)``.
    events : sequence of PoseEvent
        The perturbations, sorted by time.
    when : callable
        ``when(event) -> bool``: which of them apply now.

    Returns
    -------
    tuple of float
        The perturbed state.

    """
    for event in events:
        if when(event):
            state = event.apply(state)
    return tuple(state)


def apply_initial_events(state, events):
    """Apply the events scheduled at or before time zero."""
    return apply_events(state, events, lambda event: event.time <= 0.0)


@dataclass
class SimulationResult:
    """
    A simulated run.

    Attributes
    ----------
    scenario : Scenario
        What was simulated.
    mode : str
        ``continuous`` or ``sampled``.
    rate_hz : float or None
        Control rate of a sampled run [Hz].
    columns : dict of numpy.ndarray
        One array per name of ``TRAJECTORY_COLUMNS``.
    wall_time : float
        Wall-clock time of the simulation [s].
    solver : dict or None
        Settings of the continuous mode's solver (``rtol``, ``atol``, ``output_step``).
    estimates : dict of numpy.ndarray or None
        With the adaptation extension on (sampled mode), ``theta_hat`` at each row: one
        array per name of ``ofc_robot.adaptation.ESTIMATE_NAMES``.

    """

    scenario: object
    mode: str
    rate_hz: object
    columns: dict
    wall_time: float
    solver: dict = None
    estimates: dict = None

    def value_at(self, name, t):
        """
        Value of a column at the logged time nearest to ``t``.

        Parameters
        ----------
        name : str
            Column name.
        t : float
            Time [s].

        Returns
        -------
        float
            The value.

        """
        index = int(np.argmin(np.abs(self.columns['t'] - t)))
        return float(self.columns[name][index])

    def write_csv(self, path):
        """
        Write the trajectory as CSV with a header row.

        Parameters
        ----------
        path : str or pathlib.Path
            Output file.

        """
        data = np.column_stack([self.columns[name] for name in TRAJECTORY_COLUMNS])
        np.savetxt(path, data, delimiter=',', header=','.join(TRAJECTORY_COLUMNS),
                   comments='', fmt='%.17g')


def read_csv(path):
    """
    Read a trajectory CSV written by :meth:`SimulationResult.write_csv`.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    dict of numpy.ndarray
        One array per column.

    """
    data = np.genfromtxt(path, delimiter=',', names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}


def trajectory_row(t, plant, x_hat, ref, output, v_hat, w_hat, model, xp=math):
    """
    Return one logged row, in the order of ``TRAJECTORY_COLUMNS``.

    Parameters
    ----------
    t : float
        Time [s].
    plant : sequence of float
        True state ``(x, y, phi, omega_1, omega_2)``.
    x_hat : sequence of float
        Observer state.
    ref : ReferenceSample
        Reference at ``t``.
    output : ControlOutput
        Controller output at ``t``.
    v_hat, w_hat : float
        Velocity estimates [m/s, rad/s].
    model : RobotModel
        The robot.
    xp : module
        ``math`` for floats, ``numpy`` for arrays of one entry per robot (the batch).

    Returns
    -------
    tuple of float
        The row.

    """
    x, y, phi, omega_1, omega_2 = plant
    v, w = model.wheel_to_body(omega_1, omega_2)
    # Errors of the true pose: in sampled mode the controller's own come from the measurement.
    x_e, y_e, phi_e = tracking_errors(plant, ref, xp)
    return (t, x, y, phi, ref.x_d, ref.y_d, ref.phi_d, x_e, y_e, phi_e,
            xp.sqrt(x_e * x_e + y_e * y_e + phi_e * phi_e),
            observation_error_norm(plant, x_hat, model, xp), v, w, v_hat, w_hat,
            output.tau_1, output.tau_2, omega_1, omega_2) + tuple(x_hat) + (
            output.phibar_e, output.vbar, output.wbar, output.k)


def observation_error_norm(plant, x_hat, model, xp=math):
    """
    Return the norm of the observer error ``(eta - eta_hat, Q(phi) omega - X_hat)``.

    Parameters
    ----------
    plant : sequence
        True state ``(x, y, phi, omega_1, omega_2)``: floats, or arrays of one entry per
        robot.
    x_hat : sequence
        Observer state.
    model : RobotModel
        The robot whose ``Q`` the observer uses (or the same attributes as arrays).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    float or numpy.ndarray
        The norm.

    """
    x, y, phi, omega_1, omega_2 = plant
    q11, q12, q21, q22 = q_entries(phi, model, xp)
    big_x_1 = q11 * omega_1 + q12 * omega_2
    big_x_2 = q21 * omega_1 + q22 * omega_2
    return xp.sqrt((x - x_hat[0]) ** 2 + (y - x_hat[1]) ** 2 + (phi - x_hat[2]) ** 2
                   + (big_x_1 - x_hat[3]) ** 2 + (big_x_2 - x_hat[4]) ** 2)


def trajectory_columns(rows):
    """Turn rows of :func:`trajectory_row` into named columns."""
    data = np.array(rows, dtype=float)
    return {name: data[:, i] for i, name in enumerate(TRAJECTORY_COLUMNS)}


def check_pose_latency(pose_latency, steps, step_ns):
    """
    Refuse a pose latency at or above the duration: no pose would arrive in time.

    Parameters
    ----------
    pose_latency : float
        The latency [s].
    steps : int
        Control periods of the run.
    step_ns : int
        Control period [ns].

    Raises
    ------
    ValueError
        If ``steps > 0`` and the latency, rounded to the nanosecond, is not below
        ``steps * step_ns``: the torque would be zero throughout.

    """
    if steps > 0 and int(round(pose_latency * 1e9)) >= steps * step_ns:
        raise ValueError(f'pose_latency ({pose_latency!r} s) must be below the duration '
                         f'({ns_to_s(steps * step_ns)!r} s): no pose would arrive in time, and '
                         'the torque would be zero throughout')


def simulate_sampled(scenario, rate_hz=None, observer_method=None, duration=None,
                     measure=None, scheme=None, pose_latency=None, pose_latency_jitter=None,
                     computation_delay=None, latency_compensation=None, latency_seed=None,
                     controller='paper', plant_robot=None):
    """
    Simulate the sampled loop: torque held over each period, as a ROS loop.

    At each sample ``t_k = k dt`` the sensor measures the pose; it reaches the loop after the
    pose latency. The observer advances from the previous pose it used to the newest one
    available, with the torques applied in between; the controller computes the torque by
    :func:`ofc_robot.sampled.held_torque`, and the plant integrates (RK4 substeps) under it,
    from ``t_k`` (or from ``t_(k+1)`` with a computation delay) for one period.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    rate_hz : float, optional
        Control rate [Hz]; the scenario's by default. The sensor samples at the same times.
    observer_method : str, optional
        Observer discretization; the scenario's by default.
    duration : float, optional
        Simulated time [s]; the scenario's by default.
    measure : callable, optional
        ``measure(t, eta) -> eta_measured``, what the sensor reports for the true pose
        (noise, wrapping the yaw and unwrapping it again, ...). The identity by default.
    scheme : str, optional
        Sampled-data scheme, one of ``ofc_robot.sampled.SAMPLING_SCHEMES``; the scenario's
        ``sampling_scheme`` by default. ``zoh`` without latency nor delay is the paper's law
        sampled at ``t_k``.
    pose_latency : float, optional
        Fixed delay between a pose's stamp and its arrival [s], >= 0 and below the duration
        (``ValueError`` otherwise: no pose would arrive); the scenario's by default.
    pose_latency_jitter : float, optional
        Extra delay of each pose, uniform in ``[0, jitter]`` [s], >= 0; the scenario's by
        default. Poses may then arrive out of order: the loop uses the newest stamp.
    computation_delay : bool, optional
        Apply the torque computed at ``t_k`` from ``t_(k+1)``; the scenario's by default.
    latency_compensation : bool, optional
        Predict from the pose's stamp to the time the torque acts (True), or treat the newest
        pose as taken when the torque starts to act (False); the scenario's by default.
    latency_seed : int, optional
        Seed of the jitter; the scenario's by default.
    controller : str
        ``paper`` (the default), or a baseline of :mod:`ofc_robot.baselines` run in place of
        the law: ``state-feedback`` or ``kanayama-pi``. A baseline computes its torque at
        ``t_k`` from the newest pose: ``scheme`` and ``latency_compensation`` do not apply to
        it, and giving either raises ``ValueError``; it needs one new pose per period, so no
        latency jitter. The observer runs in every case; for a baseline,
        ``v_hat`` and ``w_hat`` log the velocities that it used (true, or finite
        differences).
    plant_robot : RobotParameters, optional
        The robot that the plant integrates, when it differs from the scenario's robot that
        the observer and the law use (a model mismatch); the scenario's by default.

    Returns
    -------
    SimulationResult
        One row per control period. ``x_hat`` is the observer's estimate at the newest pose
        used; ``tau`` the torque computed at ``t_k``, the other law columns where it was
        evaluated (all zero before the first pose arrives, when the torque is zero).

    """
    rate_hz = scenario.rate_hz if rate_hz is None else rate_hz
    method = observer_method or scenario.observer_method
    duration = scenario.duration if duration is None else duration
    given = {'observer_method': method, 'sampling_scheme': scheme, 'pose_latency': pose_latency,
             'pose_latency_jitter': pose_latency_jitter, 'computation_delay': computation_delay,
             'latency_compensation': latency_compensation, 'latency_seed': latency_seed}
    # The scenario validates them, and the result records what ran.
    scenario = scenario.with_changes(**{name: value for name, value in given.items()
                                        if value is not None})
    step_ns = period_ns(rate_hz)
    steps = int(round(duration * 1e9 / step_ns))
    model = scenario.make_model()
    # The argument (the batch's equality tests), else the scenario's plant_simulator robot.
    plant_model = scenario.make_plant_model() if plant_robot is None else RobotModel(plant_robot)
    observer = scenario.make_observer()
    extension = make_extension(observer, scenario.adaptation)
    # Passed only when present: tests substitute advance_plant with the older signature.
    acting = scenario.disturbance.acting
    disturbance = {} if acting is None else {'disturbance': acting}
    gains = scenario.controller_gains
    events = scenario.events
    plant = apply_initial_events(scenario.initial_pose + scenario.initial_wheel_speeds, events)
    reference = NearestBranch(scenario.make_reference(), plant[2])
    x_hat = scenario.initial_estimate
    check_pose_latency(scenario.pose_latency, steps, step_ns)
    delay_ns = step_ns if scenario.computation_delay else 0
    baseline = make_baseline(controller, model, gains, ns_to_s(step_ns))
    not_for_baselines = {name: value for name, value in (
        ('scheme', scheme), ('latency_compensation', latency_compensation)) if value is not None}
    if baseline is not None and not_for_baselines:
        given_text = ', '.join(f'{name}={value!r}' for name, value in not_for_baselines.items())
        raise ValueError(f'controller {controller!r} computes its torque at t_k from the newest '
                         'pose: scheme and latency_compensation (--scheme, '
                         f'--no-latency-compensation) do not apply to it, got {given_text}')
    if baseline is not None and extension is not None:
        raise ValueError(f'controller {controller!r} has no adaptation extension: set '
                         'adaptation.method to off')
    if baseline is not None and scenario.pose_latency_jitter > 0.0:
        raise ValueError(f'controller {controller!r} needs one new pose per period: no '
                         'pose_latency_jitter')
    rows = []
    estimates = []  # theta_hat of each row, with the extension
    started = time.perf_counter()
    delay_line = PoseDelayLine(scenario.latency_seed)
    law = SampledLaw(observer, gains, scenario.sampling_scheme, step_ns,
                     scenario.latency_compensation, delay_ns, extension=extension)
    for k in range(steps + 1):
        t_ns = k * step_ns
        t = ns_to_s(t_ns)
        eta = plant[0:3] if measure is None else tuple(measure(t, plant[0:3]))
        delay_line.add(t_ns, eta, scenario.pose_latency, scenario.pose_latency_jitter)
        delay_line.due(t_ns)
        newest = delay_line.newest
        if newest is not None and (law.newest_stamp is None or newest[0] > law.newest_stamp):
            if law.poses and extension is not None:
                x_hat, law.theta = extension.advance(x_hat, law.theta, law.poses[-1], newest,
                                                     law.torques, method)
            elif law.poses:
                x_hat = advance_observer(x_hat, law.poses[-1], newest, law.torques, observer,
                                         method)
            law.use_pose(newest[0], newest[1], x_hat)
        if law.poses:
            # Recovery hook of a planned reference (ofc_robot.planning): it may replan from the
            # newest measured pose when the robot was displaced at rest; others ignore it.
            reference.observe(t, law.poses[-1][1])
        ref = reference.sample(t)
        if law.poses and baseline is not None:
            output, v_hat, w_hat = baseline.step(t, law.poses[-1][1], plant, ref)
            law.sent(law.acting_time(t_ns), (output.tau_1, output.tau_2))
        elif law.poses:
            output = law.compute(t_ns, 0, reference.sample).output
            law.sent(law.acting_time(t_ns), (output.tau_1, output.tau_2))
            _, _, v_hat, w_hat = velocity_estimate(law.poses[-1][1][2], x_hat, model)
        else:
            output = ControlOutput(*([0.0] * len(ControlOutput._fields)))
            v_hat, w_hat = velocity_estimate(plant[2], x_hat, model)[2:]
        rows.append(trajectory_row(t, plant, x_hat, ref, output, v_hat, w_hat, model))
        if scenario.plant_robot is not None:
            rows[-1] = true_velocities(rows[-1], plant, plant_model)
        if extension is not None:
            estimates.append(law.theta)
        if k < steps:
            plant = advance_plant(plant, torque_at(law.torques, t_ns), t_ns, t_ns + step_ns,
                                  plant_model, events, scenario.max_substep, **disturbance)
    return SimulationResult(scenario, 'sampled', rate_hz, trajectory_columns(rows),
                            time.perf_counter() - started,
                            estimates=estimate_columns(estimates) if extension else None)


def true_velocities(row, plant, plant_model):
    """Return ``row`` with ``v`` and ``w`` of the simulated robot (under a mismatch)."""
    index = TRAJECTORY_COLUMNS.index('v')
    return row[:index] + plant_model.wheel_to_body(plant[3], plant[4]) + row[index + 2:]


def estimate_columns(estimates):
    """Turn the ``theta_hat`` of each row into named columns."""
    data = np.array(estimates, dtype=float).reshape(-1, len(ESTIMATE_NAMES))
    return {name: data[:, i] for i, name in enumerate(ESTIMATE_NAMES)}


def closed_loop_rhs(t, z, u, params):
    """
    Right-hand side of the continuous closed loop: plant (1), observer (12), law (22)-(30).

    Parameters
    ----------
    t : float
        Time [s].
    z : sequence of float
        ``(x, y, phi, omega_1, omega_2, x_hat, y_hat, phi_hat, X_hat_1, X_hat_2)``.
    u : None
        No external input (the reference is part of ``params``).
    params : tuple
        ``(model, observer, gains, reference)``, optionally followed by the simulated
        robot's model and its :class:`ofc_robot.disturbance.PlantDisturbance` (or None).

    Returns
    -------
    numpy.ndarray
        The derivative.

    """
    model, observer, gains, reference = params[0:4]
    # Optional: the simulated robot and its disturbance, when they differ from the model.
    plant_model, disturbance = params[4:6] if len(params) > 4 else (model, None)
    plant = plant_derivative if disturbance is None else disturbance_derivative(disturbance)
    eta = (z[0], z[1], z[2])
    x_hat = (z[5], z[6], z[7], z[8], z[9])
    _, _, v_hat, w_hat = velocity_estimate(z[2], x_hat, model)
    output = control_law(t, eta, v_hat, w_hat, reference.sample(t), gains, model)
    tau = (output.tau_1, output.tau_2)
    return np.array(plant(plant_model, z[2], z[3], z[4], tau[0], tau[1])
                    + observer_derivative(observer, x_hat, eta, tau))


def simulate_continuous(scenario, duration=None, output_step=0.01, rtol=1e-10, atol=1e-10):
    """
    Simulate the continuous closed loop with a tight adaptive solver (DOP853).

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    duration : float, optional
        Simulated time [s]; the scenario's by default.
    output_step : float
        Spacing of the logged rows [s].
    rtol, atol : float
        Solver tolerances, > 0. The observer error cannot be read below about ``atol``.

    Returns
    -------
    SimulationResult
        One row every ``output_step``.

    """
    # Imported here: scipy.integrate takes a second to import on a loaded machine, and every
    # node imports this module (period_ns, advance_plant) without needing it.
    from scipy.integrate import solve_ivp

    duration = scenario.duration if duration is None else duration
    output_step = require_positive('output_step', output_step)
    rtol = require_positive('rtol', rtol)
    atol = require_positive('atol', atol)
    if scenario.adaptation.enabled:
        raise ValueError('the adaptation extension runs in the sampled mode only: set '
                         'adaptation.method to off for the continuous mode')
    model = scenario.make_model()
    observer = scenario.make_observer()
    gains = scenario.controller_gains
    count = int(round(duration / output_step))
    grid = np.arange(count + 1) * output_step
    plant = apply_initial_events(scenario.initial_pose + scenario.initial_wheel_speeds,
                                 scenario.events)
    reference = NearestBranch(scenario.make_reference(), plant[2])
    params = (model, observer, gains, reference)
    if scenario.plant_robot is not None or scenario.disturbance.active:
        params += (scenario.make_plant_model(), scenario.disturbance.acting)
    z = np.array(plant + scenario.initial_estimate)
    cuts = sorted({e.time for e in scenario.events if 0.0 < e.time < duration})
    bounds = [0.0] + cuts + [duration]
    states = np.empty((count + 1, 10))
    started = time.perf_counter()
    for start, end in zip(bounds[:-1], bounds[1:]):
        last = end == duration
        mask = (grid >= start) & ((grid <= end) if last else (grid < end))
        logged = int(mask.sum())
        t_eval = grid[mask] if last else np.append(grid[mask], end)
        solution = solve_ivp(closed_loop_rhs, (start, end), z, method='DOP853', t_eval=t_eval,
                             rtol=rtol, atol=atol, args=(None, params))
        if not solution.success:
            raise RuntimeError(f'{scenario.name}: solver failed at t={solution.t[-1]}: '
                               f'{solution.message}')
        states[mask] = solution.y[:, :logged].T
        if not last:
            plant = apply_events(solution.y[0:5, -1], scenario.events,
                                 lambda event: event.time == end)
            z = np.concatenate([plant, solution.y[5:10, -1]])
    wall = time.perf_counter() - started
    rows = []
    for t, state in zip(grid, states):
        eta = tuple(state[0:3])
        x_hat = tuple(state[5:10])
        _, _, v_hat, w_hat = velocity_estimate(state[2], x_hat, model)
        ref = reference.sample(float(t))
        output = control_law(float(t), eta, v_hat, w_hat, ref, gains, model)
        rows.append(trajectory_row(float(t), tuple(state[0:5]), x_hat, ref, output, v_hat,
                                   w_hat, model))
    return SimulationResult(scenario, 'continuous', None, trajectory_columns(rows), wall,
                            {'method': 'DOP853', 'rtol': rtol, 'atol': atol,
                             'output_step': output_step})


SAMPLED_OPTIONS = ('scheme', 'pose_latency', 'pose_latency_jitter', 'computation_delay',
                   'latency_compensation', 'latency_seed', 'controller')
CONTINUOUS_OPTIONS = ('output_step', 'rtol', 'atol')


def simulate(scenario, mode='continuous', rate_hz=None, observer_method=None, duration=None,
             **options):
    """
    Simulate a scenario in either mode.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    mode : str
        ``continuous`` or ``sampled``.
    rate_hz : float, optional
        Control rate of the sampled mode [Hz].
    observer_method : str, optional
        Observer discretization of the sampled mode.
    duration : float, optional
        Simulated time [s].
    **options
        ``output_step``, ``rtol`` and ``atol`` of :func:`simulate_continuous` (continuous
        mode only); ``scheme``, ``pose_latency``, ``pose_latency_jitter``,
        ``computation_delay``, ``latency_compensation`` and ``latency_seed`` of
        :func:`simulate_sampled` (sampled mode only).

    Returns
    -------
    SimulationResult
        The run.

    """
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    allowed = CONTINUOUS_OPTIONS if mode == 'continuous' else SAMPLED_OPTIONS
    wrong = sorted(set(options) - set(allowed))
    if wrong:
        raise ValueError(f'{wrong} do not apply to the {mode} mode; it takes {list(allowed)}')
    if mode == 'continuous':
        return simulate_continuous(scenario, duration=duration, **options)
    return simulate_sampled(scenario, rate_hz, observer_method, duration, **options)
