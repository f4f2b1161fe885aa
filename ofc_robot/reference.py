"""
Reference generators: the virtual robot (2) driven by ``v_d(t)`` and ``w_d(t)``.

A *profile* gives the velocities and the derivatives that the law needs; a
:class:`VirtualRobot` integrates (2) for the pose. Profiles with a closed-form pose give it
directly; the others are integrated by RK4 on a fixed grid, so that the pose at a time depends
on that time only, never on the order of the queries.
"""

import logging
import math
import re

import numpy
from ofc_robot.controller import ReferenceSample
from ofc_robot.model import (require_finite, require_finite_vector, require_positive,
                             rk4_step)
from ofc_robot.parameters import (OPTIONAL, profile_default, profile_defaults, profile_fields,
                                  PROFILE_TYPES, REQUIRED)
from ofc_robot.transform import reference_yaw_branch

_LOG = logging.getLogger(__name__)

# First zero of the Bessel function J0: a heading A sin(W t) with this amplitude closes the path.
BESSEL_J0_FIRST_ZERO = 2.404825557695773


def log_cosh(z, xp=math):
    """
    Return ``log(cosh(z))`` without overflow.

    Parameters
    ----------
    z : float or numpy.ndarray
        Argument.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    float
        ``log(cosh(z))``.

    """
    z = abs(z)
    return z + xp.log1p(xp.exp(-2.0 * z)) - math.log(2.0)


class VelocityProfile:
    """
    Base class: reference velocities ``v_d(t)``, ``w_d(t)`` and their derivatives.

    Subclasses set ``v_d_max`` (a bound on ``|v_d|`` [m/s], for the check ``|k(t)| < 1``) and
    implement :meth:`evaluate`. They may implement :meth:`pose` in closed form.
    """

    v_d_max = 0.0
    # True where the formulas bound v_d, w_d and their derivatives for every t (Assumption 1
    # holds by construction); False where only a numerical look can judge (expressions,
    # callables).
    bounded_by_definition = False

    def evaluate(self, t):
        """
        Velocities at ``t``.

        Parameters
        ----------
        t : float
            Time since the start of the reference [s].

        Returns
        -------
        tuple of float
            ``(v_d, v_d_dot, v_d_ddot, w_d, w_d_dot)`` [m/s, m/s^2, m/s^3, rad/s, rad/s^2].

        """
        raise NotImplementedError

    def pose(self, t, initial_pose):
        """
        Closed-form pose of (2), or ``None`` when it has to be integrated.

        Parameters
        ----------
        t : float
            Time since the start [s].
        initial_pose : tuple of float
            ``(x_d, y_d, phi_d)`` at ``t = 0``.

        Returns
        -------
        tuple of float or None
            ``(x_d, y_d, phi_d)`` at ``t``.

        """
        return None


class TanhStop(VelocityProfile):
    """
    First simulation of Section V: ``v_d = speed (tanh(t_s - t) + 1)``, ``w_d = 0``.

    The reference drives straight, then parks: (5) holds before ``t_s`` and (3) after it.

    Parameters
    ----------
    speed : float
        Half the initial speed [m/s] (0.5 in the paper).
    t_s : float
        Time at which it slows down [s].

    """

    bounded_by_definition = True  # tanh and its derivatives are bounded

    def __init__(self, speed=profile_default('tanh_stop', 'speed'),
                 t_s=profile_default('tanh_stop', 't_s')):
        self.speed = require_finite('speed', speed)
        self.t_s = require_finite('t_s', t_s)
        self.v_d_max = 2.0 * abs(self.speed)

    def evaluate(self, t):
        """Velocities at ``t``; see :meth:`VelocityProfile.evaluate`."""
        return tanh_stop_velocities(self.speed, self.t_s, t)

    def pose(self, t, initial_pose):
        """Closed-form pose; see :meth:`VelocityProfile.pose`."""
        return tanh_stop_pose(self.speed, self.t_s, t, initial_pose)


def tanh_stop_velocities(speed, t_s, t, xp=math):
    """
    :meth:`TanhStop.evaluate` for floats, or for arrays of profiles (one entry each).

    Parameters
    ----------
    speed, t_s : float or numpy.ndarray
        Parameters of :class:`TanhStop` [m/s, s].
    t : float
        Time since the start [s].
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(v_d, v_d_dot, v_d_ddot, w_d, w_d_dot)``.

    """
    tanh = xp.tanh(t_s - t)
    sech_sq = 1.0 - tanh * tanh
    return (speed * (tanh + 1.0), -speed * sech_sq, -2.0 * speed * tanh * sech_sq, 0.0, 0.0)


def tanh_stop_pose(speed, t_s, t, initial_pose, xp=math):
    """
    :meth:`TanhStop.pose` for floats, or for arrays of profiles and initial poses.

    Parameters
    ----------
    speed, t_s : float or numpy.ndarray
        Parameters of :class:`TanhStop` [m/s, s].
    t : float
        Time since the start [s].
    initial_pose : tuple
        ``(x_d, y_d, phi_d)`` at ``t = 0``.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(x_d, y_d, phi_d)`` at ``t``.

    """
    x0, y0, phi0 = initial_pose
    # integral of tanh(t_s - u) du from 0 to t = log cosh(t_s) - log cosh(t_s - t).
    distance = speed * (t + log_cosh(t_s, xp) - log_cosh(t_s - t, xp))
    return (x0 + distance * xp.cos(phi0), y0 + distance * xp.sin(phi0), phi0)


class ConstantTwist(VelocityProfile):
    """
    Constant ``v_d`` and ``w_d``: a straight line, a circle, a turn on the spot or parking.

    Parameters
    ----------
    v_d : float
        Linear velocity [m/s].
    w_d : float
        Yaw rate [rad/s].

    """

    bounded_by_definition = True  # constant velocities

    def __init__(self, v_d=0.0, w_d=0.0):
        self.v_d = require_finite('v_d', v_d)
        self.w_d = require_finite('w_d', w_d)
        self.v_d_max = abs(self.v_d)

    def evaluate(self, t):
        """Velocities at ``t``; see :meth:`VelocityProfile.evaluate`."""
        return (self.v_d, 0.0, 0.0, self.w_d, 0.0)

    def pose(self, t, initial_pose):
        """Closed-form pose; see :meth:`VelocityProfile.pose`."""
        return constant_twist_pose(self.v_d, self.w_d, t, initial_pose, self.w_d == 0.0)


def constant_twist_pose(v_d, w_d, t, initial_pose, straight, xp=math):
    """
    :meth:`ConstantTwist.pose` for floats, or for arrays of profiles and initial poses.

    Parameters
    ----------
    v_d, w_d : float or numpy.ndarray
        Parameters of :class:`ConstantTwist` [m/s, rad/s].
    t : float
        Time since the start [s].
    initial_pose : tuple
        ``(x_d, y_d, phi_d)`` at ``t = 0``.
    straight : bool
        Whether ``w_d`` is zero (for every profile of the arrays).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        ``(x_d, y_d, phi_d)`` at ``t``.

    """
    x0, y0, phi0 = initial_pose
    phi = phi0 + w_d * t
    if straight:
        return (x0 + v_d * t * xp.cos(phi0), y0 + v_d * t * xp.sin(phi0), phi)
    radius = v_d / w_d
    return (x0 + radius * (xp.sin(phi) - xp.sin(phi0)),
            y0 - radius * (xp.cos(phi) - xp.cos(phi0)), phi)


class FigureEight(VelocityProfile):
    """
    A figure-eight at constant speed: heading ``A sin(2 pi t / period)``.

    With ``A`` the first zero of ``J0`` the mean velocity over a period is zero, so the path
    closes after each period into two symmetric lobes.

    Parameters
    ----------
    speed : float
        Linear velocity [m/s].
    period : float
        Time to run the whole eight [s].

    """

    bounded_by_definition = True  # sines of t with constant amplitudes

    def __init__(self, speed=profile_default('figure_eight', 'speed'),
                 period=profile_default('figure_eight', 'period')):
        self.speed = require_finite('speed', speed)
        self.period = require_positive('period', period)
        self.frequency = 2.0 * math.pi / self.period
        self.v_d_max = abs(self.speed)

    def evaluate(self, t):
        """Velocities at ``t``; see :meth:`VelocityProfile.evaluate`."""
        f = self.frequency
        amplitude = BESSEL_J0_FIRST_ZERO * f
        return (self.speed, 0.0, 0.0, amplitude * math.cos(f * t),
                -amplitude * f * math.sin(f * t))


class CallableProfile(VelocityProfile):
    """
    A profile from Python callables of time.

    Derivatives that are not given are estimated by central differences (and a warning says
    so); give them whenever they are known.

    Parameters
    ----------
    v_d, w_d : callable
        ``f(t) -> float`` [m/s, rad/s].
    v_d_dot, v_d_ddot, w_d_dot : callable, optional
        Their derivatives.
    v_d_max : float
        Bound on ``|v_d(t)|`` [m/s].
    step : float
        Step of the central differences [s].

    """

    def __init__(self, v_d, w_d, v_d_dot=None, v_d_ddot=None, w_d_dot=None, *, v_d_max,
                 step=1e-4):
        for name, function in (('v_d', v_d), ('w_d', w_d)):
            if not callable(function):
                raise ValueError(f'{name} must be callable, got {function!r}')
        self.v_d_max = abs(require_finite('v_d_max', v_d_max))
        h = require_positive('step', step)
        missing = [name for name, f in (('v_d_dot', v_d_dot), ('v_d_ddot', v_d_ddot),
                                        ('w_d_dot', w_d_dot)) if f is None]
        if missing:
            _LOG.warning('reference derivatives %s not given: estimated by central '
                         'differences with step %g s', missing, h)
        self._functions = (
            v_d,
            v_d_dot or (lambda t: (v_d(t + h) - v_d(t - h)) / (2.0 * h)),
            v_d_ddot or (lambda t: (v_d(t + h) - 2.0 * v_d(t) + v_d(t - h)) / (h * h)),
            w_d,
            w_d_dot or (lambda t: (w_d(t + h) - w_d(t - h)) / (2.0 * h)))

    def evaluate(self, t):
        """Velocities at ``t``; see :meth:`VelocityProfile.evaluate`."""
        return tuple(float(f(t)) for f in self._functions)


_ALLOWED_NAMES = {'t', 'pi', 'E', 'sin', 'cos', 'tan', 'tanh', 'sinh', 'cosh', 'exp', 'log',
                  'sqrt', 'atan', 'Abs', 'Min', 'Max', 'Piecewise', 'sign'}


class ExpressionProfile(VelocityProfile):
    """
    A profile from two formulas in ``t``, differentiated symbolically (sympy).

    Parameters
    ----------
    v_d, w_d : str
        Formulas, for example ``'0.5*(tanh(20 - t) + 1)'``. Allowed names: ``t``, ``pi``,
        ``E`` and the functions sin, cos, tan, tanh, sinh, cosh, exp, log, sqrt, atan, Abs,
        Min, Max, sign.
    v_d_max : float, optional
        Bound on ``|v_d|`` [m/s]; by default the largest value on a 1 ms grid over
        ``[0, horizon]``.
    horizon : float
        Span over which ``v_d_max`` is estimated [s].

    """

    def __init__(self, v_d, w_d, v_d_max=None, horizon=600.0):
        # Imported here on purpose: sympy takes about a second to import, and only formula
        # references need it (the nodes and ofc-sim import this module for every profile).
        import sympy

        t = sympy.Symbol('t', real=True)
        expressions = {}
        for name, text in (('v_d', v_d), ('w_d', w_d)):
            expressions[name] = _parse_expression(name, text, t, sympy)
        dv = sympy.diff(expressions['v_d'], t)
        parts = (expressions['v_d'], dv, sympy.diff(dv, t), expressions['w_d'],
                 sympy.diff(expressions['w_d'], t))
        self._function = sympy.lambdify(t, parts, modules='math')
        self.formulas = {'v_d': str(v_d), 'w_d': str(w_d)}
        self.evaluate(0.0)
        if v_d_max is None:
            v_d_max = _largest_on_grid(sympy.lambdify(t, expressions['v_d'], modules='numpy'),
                                       require_positive('horizon', horizon))
        self.v_d_max = abs(require_finite('v_d_max', v_d_max))

    def evaluate(self, t):
        """Velocities at ``t``; see :meth:`VelocityProfile.evaluate`."""
        try:
            values = tuple(float(v) for v in self._function(t))
        except (ValueError, ZeroDivisionError, OverflowError, TypeError) as error:
            raise ValueError(f'reference formulas {self.formulas} fail at t={t!r}: '
                             f'{error}') from None
        for name, value in zip(('v_d', 'v_d_dot', 'v_d_ddot', 'w_d', 'w_d_dot'), values):
            if not math.isfinite(value):
                raise ValueError(f'reference {name} is not finite at t={t!r} '
                                 f'(formulas {self.formulas})')
        return values


def _largest_on_grid(function, horizon):
    """Return the largest ``|function(t)|`` on a 1 ms grid over ``[0, horizon]``, vectorized."""
    grid = numpy.arange(int(horizon * 1000.0) + 1) * 1e-3
    with numpy.errstate(all='ignore'):
        values = numpy.broadcast_to(numpy.asarray(function(grid), dtype=float), grid.shape)
    if not numpy.all(numpy.isfinite(values)):
        bad = float(grid[~numpy.isfinite(values)][0])
        raise ValueError(f'reference v_d is not finite at t={bad!r}')
    return float(numpy.abs(values).max())


def _parse_expression(name, text, symbol, sympy):
    """Parse one formula of :class:`ExpressionProfile`, allowing only known names."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        text = repr(float(text))
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f'{name} must be a formula in t, got {text!r}')
    unknown = set(re.findall(r'[A-Za-z_][A-Za-z_0-9]*', text)) - _ALLOWED_NAMES
    if unknown or '__' in text:
        raise ValueError(f'{name}: unknown name(s) {sorted(unknown)} in {text!r}; allowed: '
                         f'{sorted(_ALLOWED_NAMES)}')
    namespace = {n: getattr(sympy, n) for n in _ALLOWED_NAMES if n != 't'}
    namespace['t'] = symbol
    try:
        expression = sympy.sympify(text, locals=namespace)
    except (sympy.SympifyError, SyntaxError, TypeError) as error:
        raise ValueError(f'{name}: cannot parse {text!r}: {error}') from None
    if expression.free_symbols - {symbol}:
        raise ValueError(f'{name}: {text!r} may depend on t only')
    return expression


# The parameters that each profile type takes, besides its type (the reference node declares
# them as profile.NAME), with their defaults, are in the parameter schema (ofc_robot.parameters).
PROFILE_FIELDS = profile_fields()


def make_profile(spec):
    """
    Build a profile from a mapping, as found in YAML.

    Parameters
    ----------
    spec : dict
        ``type`` is one of ``PROFILE_TYPES``; the other keys are its parameters:
        ``tanh_stop``: speed, t_s; ``line``: speed; ``circle``: speed, radius (> 0 turns
        left, < 0 right); ``spin``: yaw_rate; ``parking``: none; ``figure_eight``: speed,
        period; ``expression``: v_d, w_d (formulas in t, needed), optional v_d_max. A field
        left out takes its type's default from the parameter schema.

    Returns
    -------
    VelocityProfile
        The profile.

    """
    if not isinstance(spec, dict) or 'type' not in spec:
        raise ValueError(f'profile must be a mapping with a type, one of {PROFILE_TYPES}; '
                         f'got {spec!r}')
    kind = spec['type']
    if kind not in PROFILE_TYPES:
        raise ValueError(f'profile.type must be one of {PROFILE_TYPES}, got {kind!r}')
    if kind == 'goals':
        raise ValueError('profile goals is planned, not a velocity profile: '
                         'ofc_robot.scenario.make_reference builds it')
    defaults = profile_defaults(kind)
    given = {k: v for k, v in spec.items() if k != 'type'}
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ValueError(f'profile {kind!r}: unknown field(s) {unknown}; '
                         f'allowed: {sorted(defaults)}')
    options = {**{k: v for k, v in defaults.items() if k not in given}, **given}
    missing = [k for k, v in options.items() if v == REQUIRED]
    if missing:
        raise ValueError(f'profile {kind} needs {", ".join(missing)} (no default)')
    options = {k: v for k, v in options.items() if v != OPTIONAL}
    if kind == 'tanh_stop':
        return TanhStop(**options)
    if kind == 'line':
        return ConstantTwist(v_d=options['speed'])
    if kind == 'circle':
        speed = require_finite('profile.speed', options['speed'])
        radius = require_finite('profile.radius', options['radius'])
        if radius == 0.0:
            raise ValueError('profile.radius must be non-zero; use spin to turn on the spot')
        return ConstantTwist(v_d=speed, w_d=speed / radius)
    if kind == 'spin':
        return ConstantTwist(v_d=0.0, w_d=options['yaw_rate'])
    if kind == 'parking':
        return ConstantTwist(0.0, 0.0)
    if kind == 'figure_eight':
        return FigureEight(**options)
    return ExpressionProfile(**options)


class VirtualRobot:
    """
    The virtual robot (2): a profile plus an initial pose.

    Parameters
    ----------
    profile : VelocityProfile
        Velocities.
    initial_pose : sequence of float
        ``(x_d, y_d, phi_d)`` at ``t = 0`` [m, m, rad].
    step : float
        Grid step of the RK4 integration of (2) when there is no closed form [s].

    """

    _CHECKPOINT_EVERY = 1000

    def __init__(self, profile, initial_pose=(0.0, 0.0, 0.0), step=1e-3):
        if not isinstance(profile, VelocityProfile):
            raise ValueError(f'profile must be a VelocityProfile, got {profile!r}')
        self.profile = profile
        self.initial_pose = require_finite_vector('initial_pose', initial_pose, 3)
        self.step = require_positive('step', step)
        # Every grid pose is the same chain p[i + 1] = RK4(p[i]), walked from p[0] = the initial
        # pose, so a pose depends on its index only, whatever the order of the queries. Kept:
        # p at every _CHECKPOINT_EVERY points, and the latest walked points (1 to 2 checkpoint
        # spans). An ODE solver asks again and again for times a little before its newest
        # (each step's stages, every rejected step): those are in the window, not re-walked.
        self._checkpoints = [self.initial_pose]
        self._window_start = 0
        self._window = [self.initial_pose]

    def _rk4(self, t, pose, h):
        """Advance (2) by one RK4 step of size ``h`` from ``pose`` at ``t``."""
        evaluate = self.profile.evaluate

        def rate(time, state):
            v, _, _, w, _ = evaluate(time)
            return (v * math.cos(state[2]), v * math.sin(state[2]), w)

        return rk4_step(rate, t, pose, h)

    def _grid_pose(self, index):
        """Pose at grid point ``index``: from the window, or walked from the nearest before."""
        every = self._CHECKPOINT_EVERY
        offset = index - self._window_start
        if 0 <= offset < len(self._window):
            return self._window[offset]
        if offset < 0:
            # Further back than the window: restart it at the checkpoint before the index.
            checkpoint = index // every
            self._window_start = checkpoint * every
            self._window = [self._checkpoints[checkpoint]]
        window = self._window
        position = self._window_start + len(window) - 1
        pose = window[-1]
        while position < index:
            pose = self._rk4(position * self.step, pose, self.step)
            position += 1
            window.append(pose)
            if position % every == 0 and position // every == len(self._checkpoints):
                self._checkpoints.append(pose)
            if len(window) > 2 * every:
                del window[:every]
                self._window_start += every
        return pose

    def pose(self, t):
        """
        Pose of the virtual robot.

        Parameters
        ----------
        t : float
            Time since the start [s], >= 0.

        Returns
        -------
        tuple of float
            ``(x_d, y_d, phi_d)``, continuous yaw.

        """
        t = require_finite('t', t)
        if t < 0.0:
            raise ValueError(f't must be >= 0, got {t!r}')
        closed = self.profile.pose(t, self.initial_pose)
        if closed is not None:
            return closed
        index = int(t / self.step)
        base = self._grid_pose(index)
        rest = t - index * self.step
        return base if rest <= 0.0 else self._rk4(index * self.step, base, rest)

    def sample(self, t):
        """
        Everything that the control law needs at ``t``.

        Parameters
        ----------
        t : float
            Time since the start [s], >= 0.

        Returns
        -------
        ReferenceSample
            Pose, velocities and derivatives.

        """
        x_d, y_d, phi_d = self.pose(t)
        v, v_dot, v_ddot, w, w_dot = self.profile.evaluate(t)
        return ReferenceSample(x_d, y_d, phi_d, v, w, v_dot, v_ddot, w_dot)


class NearestBranch:
    """
    The virtual robot with its yaw moved by whole turns to the branch nearest the robot's.

    The offset is :func:`ofc_robot.transform.reference_yaw_branch`, the rule that the nodes
    follow too, so that ``|phi_e(0)| <= pi``.

    Parameters
    ----------
    robot : VirtualRobot
        The virtual robot.
    yaw : float
        The robot's initial yaw [rad].

    """

    def __init__(self, robot, yaw):
        self.robot = robot
        self.offset = reference_yaw_branch(yaw, robot.pose(0.0)[2])

    def sample(self, t):
        """Return :meth:`VirtualRobot.sample` on the chosen branch."""
        sample = self.robot.sample(t)
        return sample._replace(phi_d=sample.phi_d + self.offset) if self.offset else sample

    def observe(self, t, pose):
        """
        Pass a measured pose to a planned reference's recovery, on the reference's own branch.

        Returns
        -------
        object
            What the planned reference's ``observe`` returns; None for a reference without it.

        """
        observe = getattr(self.robot, 'observe', None)
        if observe is None:
            return None
        return observe(t, (pose[0], pose[1], pose[2] - self.offset))
