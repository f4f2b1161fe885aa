"""
The conditions of Theorem 1, Assumption 1 and the observer design, checked for one scenario.

Each check returns a :class:`ConditionResult`: a name, the equation of the paper, the numbers,
PASS or FAIL and one line that says why. The reference conditions are evaluated numerically
on a grid over the scenario's horizon ``[0, duration]``: a finite horizon cannot prove a bound
or a limit for every ``t``, so they say what holds on it. docs/derivations.md, section 13,
derives each condition. The pieces are separate functions because each node knows only some of
the inputs (the controller its gains, the observer its gains, the reference node its profile):
``ofc_nodes/node_checks.py`` picks each node's share; :func:`check_scenario` runs them all.
"""

from dataclasses import dataclass
import functools
import math

import numpy as np

from ofc_robot.controller import k_of_t
from ofc_robot.observer import PassiveObserver, q02_smallest_eigenvalue
from ofc_robot.parameters import default

# Grid step of the reference over the horizon [s]: ofc-check's default (the nodes check on a
# coarser one, ofc_nodes/node_checks.py).
CHECK_STEP = 0.01
# Length of the windows over which Assumption 1 is read, by default: this fraction of the
# horizon (a given window may be up to half the horizon, so that there are two windows).
WINDOW_FRACTION = 0.25
# The observer's bound (15) must fall to this fraction of its start within the horizon.
OBSERVER_SETTLED = 0.01
# Relative tolerances: a window is "at rest" when it holds at most this fraction of the
# integral over the horizon; a signal "still grows" when its largest value in the last window
# exceeds the largest before it by more than this fraction.
AT_REST = 1e-3
GROWTH = 1e-3
# Smallest window mean of v_d^2 that counts as persistently exciting [m^2/s^2].
PE_FLOOR = 1e-12
REFERENCE_SIGNALS = ('v_d', 'v_d_dot', 'v_d_ddot', 'w_d', 'w_d_dot')
# The conditions, in the order of check_scenario, and where the paper states them.
REFERENCES = {'k_bound': '(26), Theorem 1', 'k_horizon': '(26), (28)',
              'q02_positive_definite': '(13)', 'observer_decay': '(15)',
              'bounded_reference': 'Assumption 1', 'excitation': 'Assumption 1, (3)-(5)',
              'theorem_1_lambdas': 'Theorem 1, (43), (46)', 'torque': '(1), torque_limit'}


@dataclass(frozen=True)
class ConditionResult:
    """
    One condition, evaluated.

    Attributes
    ----------
    name : str
        Short name, a key in /diagnostics (``k_bound``, ``torque``, ...).
    reference : str
        Where the paper states it, e.g. ``(26), Theorem 1``.
    values : dict
        The numbers, by name with unit.
    passed : bool
        Whether it holds.
    explanation : str
        One line: what was computed and what it means.
    decided : bool
        False where the evidence cannot decide (a numerical look at a finite horizon that
        neither shows the bound nor rules it out): then ``passed`` is False and the status is
        ``UNDECIDED``, which the nodes report as a WARN, never an ERROR.

    """

    name: str
    reference: str
    values: dict
    passed: bool
    explanation: str
    decided: bool = True

    @property
    def status(self):
        """Return ``PASS``, ``FAIL`` or ``UNDECIDED``."""
        return 'PASS' if self.passed else 'FAIL' if self.decided else 'UNDECIDED'

    def to_dict(self):
        """Return the result as plain data, for ``ofc-check --json``."""
        return {'name': self.name, 'reference': self.reference, 'status': self.status,
                'values': dict(self.values), 'explanation': self.explanation}


@dataclass(frozen=True)
class ReferenceGrid:
    """
    The reference velocities and their derivatives on a grid over the horizon.

    Attributes
    ----------
    t : numpy.ndarray
        Times [s], from 0 to the horizon.
    v_d, v_d_dot, v_d_ddot, w_d, w_d_dot : numpy.ndarray
        The samples [m/s, m/s^2, m/s^3, rad/s, rad/s^2]; NaN where the profile failed.
    v_d_max : float
        The profile's declared bound on ``|v_d|`` [m/s].
    error : str or None
        The first evaluation error, if any.

    """

    t: np.ndarray
    v_d: np.ndarray
    v_d_dot: np.ndarray
    v_d_ddot: np.ndarray
    w_d: np.ndarray
    w_d_dot: np.ndarray
    v_d_max: float
    error: object = None

    @property
    def finite(self):
        """Whether every sample is finite."""
        return self.error is None


def sample_reference(profile, horizon, step=CHECK_STEP):
    """
    Evaluate a profile on a grid over ``[0, horizon]``.

    Parameters
    ----------
    profile : ofc_robot.reference.VelocityProfile
        The reference.
    horizon : float
        End of the grid [s], > 0.
    step : float
        Grid step [s], > 0 (the last step may be shorter).

    Returns
    -------
    ReferenceGrid
        The samples.

    """
    if not (horizon > 0.0 and step > 0.0 and math.isfinite(horizon)):
        raise ValueError(f'horizon and step must be finite and > 0, got {horizon!r}, {step!r}')
    times = np.linspace(0.0, horizon, int(math.ceil(horizon / step)) + 1)
    values = np.full((times.size, len(REFERENCE_SIGNALS)), np.nan)
    error = None
    for index, t in enumerate(times):
        try:
            values[index] = profile.evaluate(float(t))
        except ValueError as failure:
            error = error or str(failure)
    if error is None and not np.all(np.isfinite(values)):
        row, column = np.argwhere(~np.isfinite(values))[0]
        error = f'{REFERENCE_SIGNALS[column]} is not finite at t = {times[row]:g} s'
    return ReferenceGrid(times, *values.T, profile.v_d_max, error)


def _on_the_grid(name):
    """Return a decorator: the condition ``name`` FAILs, saying why, on a non-finite grid."""
    def decorate(check):
        @functools.wraps(check)
        def checked(*args, **kwargs):
            grid = next(v for v in (*args, *kwargs.values()) if isinstance(v, ReferenceGrid))
            if not grid.finite:
                return ConditionResult(name, REFERENCES[name], {}, False, 'cannot be evaluated: '
                                       f'the reference is not finite ({grid.error})')
            return check(*args, **kwargs)
        return checked
    return decorate


def _integral(values, t):
    """Return the running trapezoid integral of samples, starting at 0."""
    steps = np.diff(t) * 0.5 * (values[1:] + values[:-1])
    return np.concatenate(([0.0], np.cumsum(steps)))


def k_bound_condition(gains, v_d_max):
    """
    Check ``k* = lambda1 v_d,max + lambda2 < 1`` (26), the bound on ``|k(t)|`` for any v_d.

    Parameters
    ----------
    gains : ofc_robot.controller.ControllerGains
        The gains.
    v_d_max : float
        Bound on ``|v_d|`` [m/s].

    Returns
    -------
    ConditionResult
        ``k_bound``.

    """
    bound = gains.k_bound(v_d_max)
    return ConditionResult(
        'k_bound', REFERENCES['k_bound'],
        {'lambda1': gains.lambda1, 'v_d_max [m/s]': abs(v_d_max), 'lambda2': gains.lambda2,
         'k*': bound}, bound < 1.0,
        f'k* = lambda1 v_d,max + lambda2 = {gains.lambda1:g} * {abs(v_d_max):g} + '
        f'{gains.lambda2:g} = {bound:.4g} {"<" if bound < 1.0 else ">="} 1')


@_on_the_grid('k_horizon')
def k_horizon_condition(gains, grid):
    """
    Check ``|k(t)| < 1`` on the grid, ``k(t) = lambda1 v_d(t) + lambda2 cos(lambda3 t)``.

    Parameters
    ----------
    gains : ofc_robot.controller.ControllerGains
        The gains.
    grid : ReferenceGrid
        The reference over the horizon.

    Returns
    -------
    ConditionResult
        ``k_horizon``.

    """
    k = k_of_t(grid.t, grid.v_d, gains, np)
    index = int(np.argmax(np.abs(k)))
    peak = float(abs(k[index]))
    return ConditionResult(
        'k_horizon', REFERENCES['k_horizon'],
        {'max |k(t)|': peak, 'at t [s]': float(grid.t[index])}, peak < 1.0,
        f'max |k(t)| = {peak:.4g} at t = {grid.t[index]:g} s on [0, {grid.t[-1]:g}] s;'
        ' alpha_phi_e = -asin(k y_e / varpi_1) and (28) need |k| < 1')


def q02_condition(model, observer_gains):
    """
    Check that ``Q02 = D_eta^T P02 + P02 D_eta`` of (13) is positive definite for every yaw.

    Parameters
    ----------
    model : ofc_robot.model.RobotModel
        The robot.
    observer_gains : ofc_robot.observer.ObserverGains
        The gains.

    Returns
    -------
    ConditionResult
        ``q02_positive_definite``.

    """
    smallest = q02_smallest_eigenvalue(model, observer_gains.p02)
    period = 2.0 * math.pi / model.q_rate
    return ConditionResult(
        'q02_positive_definite', REFERENCES['q02_positive_definite'],
        {'min eigenvalue of Q02 [1/s]': smallest, 'yaw period of Q [rad]': period},
        smallest > 0.0, f'smallest eigenvalue of Q02 over phi in [0, 2 pi / (c Delta)] = '
        f'[0, {period:.4g}] rad: {smallest:.4g}; (14) decays only if it is > 0')


def observer_decay_condition(model, observer_gains, horizon):
    """
    Give the decay rate ``sigma_0`` of (15); check that the bound settles in the horizon.

    Parameters
    ----------
    model : ofc_robot.model.RobotModel
        The robot.
    observer_gains : ofc_robot.observer.ObserverGains
        The gains.
    horizon : float
        The scenario's duration [s].

    Returns
    -------
    ConditionResult
        ``observer_decay``: PASS if ``kappa exp(-sigma_0 t)`` falls to ``OBSERVER_SETTLED``
        before the horizon ends.

    """
    reference = REFERENCES['observer_decay']
    try:
        observer = PassiveObserver(model, observer_gains)
    except ValueError as error:
        return ConditionResult('observer_decay', reference, {}, False,
                               f'no decay rate: {error}')
    rate, kappa = observer.decay_rate, observer.overshoot
    settle = math.log(kappa / OBSERVER_SETTLED) / rate
    return ConditionResult(
        'observer_decay', reference,
        {'sigma_0 [1/s]': rate, 'kappa': kappa, 'settling time [s]': settle,
         'horizon [s]': horizon}, settle < horizon,
        f'||error|| <= {kappa:.3g} ||error(0)|| exp(-{rate:.4g} t): down to '
        f'{OBSERVER_SETTLED:g} at t = {settle:.3g} s, {"within" if settle < horizon else "after"}'
        f' the {horizon:g} s horizon')


@_on_the_grid('bounded_reference')
def bounded_reference_condition(grid, window=None, bounded_by_definition=False):
    """
    Check Assumption 1: ``v_d``, its two derivatives, ``w_d`` and its derivative bounded.

    A profile whose formulas bound them for every ``t`` (``bounded_by_definition``, e.g.
    ``tanh_stop``) is judged on that definition: PASS once the grid is finite. Any other is
    judged numerically: finite on the grid, and none still growing in the last window (its
    largest magnitude there at most ``GROWTH`` above the largest before it). A finite horizon
    cannot prove a signal unbounded, so growth is ``UNDECIDED``, not FAIL.

    Parameters
    ----------
    grid : ReferenceGrid
        The reference over the horizon.
    window : float, optional
        Length of the last window [s]; by default a quarter of the horizon.
    bounded_by_definition : bool
        Whether the profile's definition bounds every signal
        (``VelocityProfile.bounded_by_definition``).

    Returns
    -------
    ConditionResult
        ``bounded_reference``.

    """
    start = grid.t[-1] - _window_length(grid, window)
    last = grid.t >= start
    values, growing = {}, []
    for name in REFERENCE_SIGNALS:
        magnitude = np.abs(getattr(grid, name))
        values[f'max |{name}|'] = float(magnitude.max())
        before, after = float(magnitude[~last].max()), float(magnitude[last].max())
        if after > before * (1.0 + GROWTH) + 1e-12:
            growing.append(name)
    if bounded_by_definition:
        return ConditionResult('bounded_reference', REFERENCES['bounded_reference'], values,
                               True, "bounded for every t by the profile's definition; "
                               f'finite on [0, {grid.t[-1]:g}] s')
    text = (f'cannot judge yet: {", ".join(growing)} still grow(s) in the last window '
            f'[{start:g}, {grid.t[-1]:g}] s of a profile known only numerically' if growing else
            f'finite on [0, {grid.t[-1]:g}] s and not growing in the last window')
    return ConditionResult('bounded_reference', REFERENCES['bounded_reference'], values,
                           not growing, text, decided=not growing)


def _window_length(grid, window):
    """Return the window [s]: ``WINDOW_FRACTION`` of the horizon, or the given one (<= half)."""
    horizon = float(grid.t[-1])
    if window is None:
        return WINDOW_FRACTION * horizon
    if not window > 0.0:
        raise ValueError(f'window must be > 0, got {window!r}')
    if not window <= 0.5 * horizon:
        raise ValueError(f'window must be at most half the horizon ({0.5 * horizon:g} s of '
                         f'{horizon:g} s), got {window!r} s: the last window is compared with '
                         'what comes before it')
    return float(window)


@dataclass(frozen=True)
class ExcitationCase:
    """
    Which case of Assumption 1 holds at the end of the horizon, and its constants.

    Attributes
    ----------
    case : str
        ``C1``, ``C2``, ``C3`` or ``none``: the case of the last window.
    since : float
        Start of the run of windows, up to the last one, in that case [s].
    mu11 : float
        ``int_0^H (|v_d| + |w_d|) dt`` [m + rad].
    mu21 : float
        ``int_0^H |v_d| dt`` [m].
    mu22 : float
        Smallest ``|w_d|`` over that run (C2) [rad/s], else NaN. "That run": the windows, up
        to the last one, in that case and in the second half of the horizon.
    mu31 : float
        Smallest window mean of ``v_d^2`` over that run (C3) [m^2/s^2], else NaN.
    mu32 : float
        Smallest ``mu32`` of (5) with that ``mu31`` on ``[since, H]`` (C3) [m^2/s], else NaN.
    v_d_max : float
        Largest ``|v_d|`` over that run [m/s].
    window : float, optional
        Window length [s]; by default a quarter of the horizon.

    """

    case: str
    since: float
    mu11: float
    mu21: float
    mu22: float
    mu31: float
    mu32: float
    v_d_max: float
    window: float


def excitation_case(grid, window=None):
    """
    Read Assumption 1 on windows of the horizon (docs/derivations.md, section 13).

    A window ``[s, s + T]`` is C1 when it holds at most ``AT_REST`` of
    ``int_0^H (|v_d| + |w_d|)`` (the reference has come to rest: (3)); C2 when that holds for
    ``|v_d|`` alone and ``w_d`` keeps one sign away from zero ((4)); C3 when the mean of
    ``v_d^2`` over it exceeds ``PE_FLOOR`` ((5)). The verdict is the case of the last window.

    Parameters
    ----------
    grid : ReferenceGrid
        The reference over the horizon, finite.
    window : float, optional
        Window length ``T`` [s]; by default a quarter of the horizon, at most half of it.

    Returns
    -------
    ExcitationCase
        The case of the last window and its constants.

    """
    length = _window_length(grid, window)
    t, v, w = grid.t, grid.v_d, grid.w_d
    speed, turn = _integral(np.abs(v), t), _integral(np.abs(v) + np.abs(w), t)
    energy = _integral(v * v, t)
    starts = np.flatnonzero(t <= t[-1] - length + 1e-9)
    ends = np.searchsorted(t, t[starts] + length - 1e-9)
    rest = turn[ends] - turn[starts] <= AT_REST * turn[-1] + 1e-12
    still = speed[ends] - speed[starts] <= AT_REST * speed[-1] + 1e-12
    # Smallest |w_d| in each window, 0 if w_d changes sign in it.
    sign_changes = np.concatenate(([0], np.cumsum(np.sign(w[1:]) != np.sign(w[:-1]))))
    smallest_turn = np.array([0.0 if sign_changes[e] > sign_changes[s] else
                              float(np.abs(w[s:e + 1]).min()) for s, e in zip(starts, ends)])
    mean_square = (energy[ends] - energy[starts]) / (t[ends] - t[starts])
    cases = np.where(rest, 'C1', np.where(still & (smallest_turn > 0.0), 'C2',
                                          np.where(mean_square > PE_FLOOR, 'C3', 'none')))
    last = cases[-1]
    first = len(cases) - 1
    while first > 0 and cases[first - 1] == last:
        first -= 1
    since = float(t[starts[first]])
    # The constants are read on the windows of the run in the second half of the horizon, the
    # asymptotic regime; what the run lacks before goes into mu32, as (5) allows.
    run = (np.arange(len(cases)) >= first) & (t[starts] >= max(since, 0.5 * t[-1]) - 1e-9)
    run[-1] = True
    span = slice(starts[run][0], ends[-1] + 1)
    mu31 = float(mean_square[run].min()) if last == 'C3' else math.nan
    mu32 = math.nan
    if last == 'C3':
        deficit = energy[starts[first]:] - mu31 * t[starts[first]:]
        mu32 = float((np.maximum.accumulate(deficit) - deficit).max())
    return ExcitationCase(
        case=str(last), since=since, mu11=float(turn[-1]), mu21=float(speed[-1]),
        mu22=float(smallest_turn[run].min()) if last == 'C2' else math.nan, mu31=mu31,
        mu32=mu32, v_d_max=float(np.abs(v[span]).max()), window=length)


@_on_the_grid('excitation')
def excitation_condition(grid, window=None):
    """
    Check Assumption 1 (3)-(5): the reference rests, turns, or excites ``y_e`` through v_d.

    Parameters
    ----------
    grid : ReferenceGrid
        The reference over the horizon.
    window : float, optional
        Window length [s]; by default a quarter of the horizon.

    Returns
    -------
    ConditionResult
        ``excitation``: PASS if the last window is in one of C1, C2, C3.

    """
    found = excitation_case(grid, window)
    values = {'case': found.case, 'since t [s]': found.since, 'window [s]': found.window,
              'mu11 = int(|v_d| + |w_d|) on [0, H]': found.mu11}
    if found.case == 'C2':
        values['mu22 = min |w_d| [rad/s]'] = found.mu22
    if found.case == 'C3':
        values['mu31 = min window mean of v_d^2 [m^2/s^2]'] = found.mu31
        values['mu32 [m^2/s]'] = found.mu32
    texts = {
        'C1': 'the reference has come to rest (3): parking, k(t) excites y_e',
        'C2': f'v_d has come to rest and |w_d| >= {found.mu22:.3g} rad/s (4)',
        'C3': f'v_d is persistently exciting (5), mu31 = {found.mu31:.3g} m^2/s^2 on '
              f'{found.window:g} s windows, mu32 = {found.mu32:.3g} m^2/s',
        'none': 'no case holds in the last window: v_d is not exciting and the reference '
                'neither rests nor turns one way (Remark 2)'}
    return ConditionResult('excitation', REFERENCES['excitation'], values, found.case != 'none',
                           f'{found.case} from t = {found.since:g} s to the end: '
                           f'{texts[found.case]}')


@_on_the_grid('theorem_1_lambdas')
def theorem_gain_condition(gains, grid, window=None):
    """
    Check Theorem 1's choice of ``lambda_i`` for the case that holds: (43) in C2, (46) in C3.

    Parameters
    ----------
    gains : ofc_robot.controller.ControllerGains
        The gains.
    grid : ReferenceGrid
        The reference over the horizon.
    window : float, optional
        Window length [s]; by default a quarter of the horizon.

    Returns
    -------
    ConditionResult
        ``theorem_1_lambdas``.

    """
    name = 'theorem_1_lambdas'
    found = excitation_case(grid, window)
    l1, l2, l3 = gains.lambda1, gains.lambda2, gains.lambda3
    if found.case == 'C1':
        return ConditionResult(name, REFERENCES[name], {'case': 'C1'}, True,
                               'C1: lambda_i != 0 suffices, (43) and (46) are not needed')
    if found.case == 'C2':
        bound = gains.k_bound(found.v_d_max)
        left = l2 * l3 / math.sqrt(1.0 - bound ** 2) if bound < 1.0 else math.inf
        return ConditionResult(
            name, '(43)', {'case': 'C2', 'k*': bound,
                           'lambda2 lambda3 / sqrt(1 - k*^2)': left, 'mu22 [rad/s]': found.mu22},
            left < found.mu22, f'(43): lambda2 lambda3 / sqrt(1 - k*^2) = {left:.4g} '
            f'{"<" if left < found.mu22 else ">="} mu22 = {found.mu22:.4g} rad/s')
    if found.case == 'C3':
        v_d_max = max(grid.v_d_max, float(np.abs(grid.v_d).max()))
        margin = l1 * found.mu31 - l2 * v_d_max
        return ConditionResult(
            name, '(46)', {'case': 'C3', 'mu31 [m^2/s^2]': found.mu31,
                           'v_d_max [m/s]': v_d_max, 'lambda1 mu31 - lambda2 v_d_max': margin},
            margin > 0.0, f'(46): lambda1 mu31 - lambda2 v_d,max = {l1:g} * {found.mu31:.4g} '
            f'- {l2:g} * {v_d_max:.4g} = {margin:.4g} {">" if margin > 0.0 else "<="} 0')
    return ConditionResult(name, REFERENCES[name], {'case': 'none'}, False,
                           'no case of Assumption 1 holds, so no lambda_i satisfy Theorem 1')


def reference_torques(model, grid):
    """
    Return the wheel torques that keep the robot (1) exactly on the reference.

    With ``nu = (v_d, w_d)``, ``omega = B nu`` (18) and ``phi_dot = w_d``:
    ``tau_d = M B nu_dot + C(phi_dot) B nu + D B nu``.

    Parameters
    ----------
    model : ofc_robot.model.RobotModel
        The robot.
    grid : ReferenceGrid
        The reference over the horizon.

    Returns
    -------
    numpy.ndarray
        ``(tau_1, tau_2)`` at each grid time, shape ``(n, 2)`` [N m].

    """
    wheels = model.B @ np.vstack([grid.v_d, grid.w_d])
    accelerations = model.B @ np.vstack([grid.v_d_dot, grid.w_d_dot])
    coriolis = model.c * grid.w_d * np.vstack([wheels[1], -wheels[0]])
    return (model.M @ accelerations + coriolis + model.D @ wheels).T


@_on_the_grid('torque')
def torque_condition(model, grid, torque_limit):
    """
    Check the largest torque that the reference needs against the per-wheel limit.

    Parameters
    ----------
    model : ofc_robot.model.RobotModel
        The robot.
    grid : ReferenceGrid
        The reference over the horizon.
    torque_limit : float
        Per-wheel torque limit [N m].

    Returns
    -------
    ConditionResult
        ``torque``: PASS if the largest ``|tau_d|`` is at most the limit.

    """
    torques = np.abs(reference_torques(model, grid))
    index, wheel = np.unravel_index(int(np.argmax(torques)), torques.shape)
    peak = float(torques[index, wheel])
    passed = peak <= torque_limit
    return ConditionResult(
        'torque', REFERENCES['torque'],
        {'max |tau_d| [N m]': peak, 'at t [s]': float(grid.t[index]), 'wheel': int(wheel) + 1,
         'torque_limit [N m]': torque_limit}, passed,
        f'the reference alone needs {peak:.4g} N m (wheel {wheel + 1}, t = '
        f'{grid.t[index]:g} s, v_d = {grid.v_d[index]:.3g} m/s) '
        f'{"within" if passed else "above"} torque_limit = {torque_limit:g} N m; correcting '
        'errors needs more')


def observer_conditions(model, observer_gains, horizon):
    """Return the observer's conditions (13) and (15)."""
    return [q02_condition(model, observer_gains),
            observer_decay_condition(model, observer_gains, horizon)]


def reference_conditions(grid, window=None, bounded_by_definition=False):
    """Return the conditions on the reference alone (Assumption 1)."""
    return [bounded_reference_condition(grid, window, bounded_by_definition),
            excitation_condition(grid, window)]


def check_scenario(scenario, torque_limit=default('torque_limit'), step=CHECK_STEP,
                   window=None):
    """
    Evaluate every condition for a scenario.

    Parameters
    ----------
    scenario : ofc_robot.scenario.Scenario
        The scenario (built with ``check_k_bound=False`` to see a failing ``k_bound``).
    torque_limit : float
        Per-wheel torque limit [N m].
    step : float
        Grid step of the reference [s].
    window : float, optional
        Window length of Assumption 1 [s]; by default a quarter of the horizon. At most half
        the horizon, and above ``step`` (``ValueError`` otherwise).

    Returns
    -------
    list of ConditionResult
        ``k_bound``, ``k_horizon``, ``q02_positive_definite``, ``observer_decay``,
        ``bounded_reference``, ``excitation``, ``theorem_1_lambdas``, ``torque``.

    """
    profile = scenario.make_profile()
    grid = sample_reference(profile, scenario.duration, step)
    length = _window_length(grid, window)
    if not step < length:
        raise ValueError(f'step must be below the window ({length:g} s), got {step!r} s: a '
                         'window must hold several samples of the reference')
    v_d_max = max(profile.v_d_max, float(np.nanmax(np.abs(grid.v_d), initial=0.0)))
    model = scenario.make_model()
    gains = scenario.controller_gains
    return ([k_bound_condition(gains, v_d_max), k_horizon_condition(gains, grid)]
            + observer_conditions(model, scenario.observer_gains, scenario.duration)
            + reference_conditions(grid, window, profile.bounded_by_definition)
            + [theorem_gain_condition(gains, grid, window),
               torque_condition(model, grid, torque_limit)])
