"""
Goals and paths planned into references that the law tracks (issue #17).

The law (22)-(30) tracks a moving reference well and regulates a fixed pose slowly, so a goal
becomes a trajectory of the virtual robot (2) that starts at the reference's state and ends at
rest on the goal; the law only ever tracks.

A plan is a chain of segments driven in one direction each: septic Hermite curves (position,
heading, curvature and curvature rate given at both ends, so the chain is G3), straight lines,
and turns on the spot. Consecutive segments of opposite travel direction meet at a
cusp, where the reference stops (``v_d = 0``) with its heading continuous. A path's corners are
blended within a tolerance of it. Each run of one direction (a *drive*) is timed by
quintic velocity phases in time between rest-like states and cruises within each segment's
speed cap, so that ``v_d`` is C2 (``v_d_ddot`` continuous and bounded) and ends with
``v_d = v_d_dot = v_d_ddot = 0``. docs/planning.md describes the method and the API.

Written here rather than taken from a library, and why:

- Timing: ``ruckig`` is time-optimal with a jerk limit but its jerk is piecewise constant, so
  ``v_d`` would be only C1 (``v_d_ddot`` jumps, and the law feeds ``v_d_ddot`` into the
  torque); the quintic phases give a C2 ``v_d`` in closed form.
- Geometry: scipy's splines cannot impose a start curvature and its rate (needed so that
  ``w_d`` and ``w_d_dot`` are continuous at a replan) and an end heading at once; a septic
  Hermite segment does it in closed form. numpy's Gauss-Legendre nodes serve for the arc
  length, scipy for the time pieces (:class:`scipy.interpolate.PPoly`).

:class:`PlannedReference` is the timeline shared by ``ofc-sim`` and the reference node: it
holds the initial pose, takes goals, paths and cancels at given times, replans from its own
state at that time, and is a pure function of the calls made.
"""

import bisect
from dataclasses import dataclass, fields, replace
import functools
import math
from typing import NamedTuple

import numpy as np
from ofc_robot import conditions
from ofc_robot.controller import ReferenceSample
from ofc_robot.model import require_finite, require_finite_vector, require_positive
from ofc_robot.parameters import default

# Peak of h' and h'' of the quintic smoothstep h(u) = 10 u^3 - 15 u^4 + 6 u^5: a rest-to-rest
# velocity change dv over T has peak acceleration 1.875 dv / T and peak jerk 10/sqrt(3) dv / T^2.
_SMOOTHSTEP_SLOPE = 1.875
_SMOOTHSTEP_CURVE = 10.0 / math.sqrt(3.0)
# Below these the reference is at rest [m/s, m/s^2].
_REST_SPEED = 1e-9
_REST_ACCELERATION = 1e-9
# A base reference (a profile played before the first request) rests below this [m/s, rad/s].
_BASE_REST = 1e-6
# The bend (curvature, curvature rate) of a straight heading, or of a reference at rest.
_STRAIGHT = (0.0, 0.0)
# Gauss-Legendre nodes for the arc length of a segment, and its number of intervals.
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(6)
_LENGTH_INTERVALS = 128
# Grid of u on which a segment's curvature and heading are tabulated.
_TABLE_POINTS = 513
# Step of the grid on which a plan is checked (torque, Assumption 1) [s].
PLAN_CHECK_STEP = 0.01
# Each torque-driven slowdown scales time by this factor, at most this many times.
_SLOWDOWN_STEP = 0.85
_SLOWDOWN_TRIES = 30
# Tangent lengths of a goal's segment, in chords, that the planner tries.
_TANGENT_SCALES = (0.5, 0.8, 1.1, 1.5, 2.0)
# Distances of the via point of a two-segment plan, in chords (and at least 0.3 m).
_VIA_SCALES = (0.3, 0.6, 1.0, 1.6)
# Tangent lengths of a corner's blend, in its cut-back distance, that the planner tries.
_BLEND_SCALES = (1.0, 1.5)
# Run-on distances of a replan from a moving reference, in its braking distance.
_LEAD_SCALES = (1.0, 2.0)
# Fraction of the limits a phase from a moving start is held to on the grid of its check.
_START_MARGIN = 0.99

STATES = ('idle', 'tracking', 'arrived', 'cancelled')


def _require_non_negative(name, value):
    value = require_finite(name, value)
    if value < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return value


class Kinematics(NamedTuple):
    """
    Limits of the progress along one drive.

    Attributes
    ----------
    max_speed : float
        Speed cap [m/s, or rad/s for a spin].
    max_acceleration : float
        [m/s^2, or rad/s^2].
    max_jerk : float
        [m/s^3, or rad/s^3].

    """

    max_speed: float
    max_acceleration: float
    max_jerk: float


def _from_mapping(cls, mapping, what):
    """Build the dataclass ``cls`` from a mapping of some of its fields, naming unknown keys."""
    mapping = dict(mapping or {})
    known = {item.name for item in fields(cls)}
    unknown = sorted(set(mapping) - known)
    if unknown:
        raise ValueError(f'unknown {what} {unknown}; allowed: {sorted(known)}')
    return cls(**mapping)


@dataclass(frozen=True)
class PlanningLimits:
    """
    Limits that every plan respects.

    Attributes
    ----------
    max_speed : float
        Largest ``|v_d|`` [m/s]; ``lambda1 max_speed + lambda2 < 1`` is required (26).
    max_acceleration : float
        Largest ``|v_d_dot|`` [m/s^2].
    max_jerk : float
        Largest ``|v_d_ddot|`` [m/s^3].
    max_yaw_rate : float
        Largest ``|w_d|`` [rad/s].
    max_lateral_acceleration : float
        Largest ``|kappa| v_d^2`` [m/s^2].
    max_yaw_acceleration : float
        Largest ``|w_d_dot|`` of a turn on the spot [rad/s^2].
    max_yaw_jerk : float
        Largest ``|w_d_ddot|`` of a turn on the spot [rad/s^3].
    allow_reverse : bool
        Whether a plan may drive backwards (``v_d < 0``) where that is shorter.
    allow_spin : bool
        Whether a plan may turn on the spot (``v_d = 0``, ``w_d != 0``) where that is shorter.
    max_goal_distance : float
        Goals and path points further than this from the reference are refused [m].
    path_tolerance : float
        A path's points are simplified (Ramer-Douglas-Peucker) to within this [m] before
        they are smoothed, and its corners blended within it: a grid planner's 5 cm staircase
        becomes its diagonal.
    torque_limit : float
        Per-wheel torque that a plan may need on the nominal model [N m] (the inverse
        dynamics of ``ofc-check``); a plan that needs more is slowed down.

    The defaults, units and ranges are those of the schema's ``planning.*`` parameters
    (:mod:`ofc_robot.parameters`).

    """

    max_speed: float = default('planning.max_speed')
    max_acceleration: float = default('planning.max_acceleration')
    max_jerk: float = default('planning.max_jerk')
    max_yaw_rate: float = default('planning.max_yaw_rate')
    max_lateral_acceleration: float = default('planning.max_lateral_acceleration')
    max_yaw_acceleration: float = default('planning.max_yaw_acceleration')
    max_yaw_jerk: float = default('planning.max_yaw_jerk')
    allow_reverse: bool = default('planning.allow_reverse')
    allow_spin: bool = default('planning.allow_spin')
    max_goal_distance: float = default('planning.max_goal_distance')
    path_tolerance: float = default('planning.path_tolerance')
    torque_limit: float = default('planning.torque_limit')

    def __post_init__(self):
        """Validate: every limit finite and > 0, ``allow_reverse`` and ``allow_spin`` bools."""
        for item in fields(self):
            if item.name.startswith('allow_'):
                value = getattr(self, item.name)
                if not isinstance(value, bool):
                    raise ValueError(f'{item.name} must be true or false, got {value!r}')
                continue
            object.__setattr__(self, item.name, require_positive(item.name,
                                                                 getattr(self, item.name)))

    @classmethod
    def from_mapping(cls, mapping):
        """Build limits from a mapping of some of the fields (YAML), naming unknown keys."""
        return _from_mapping(cls, mapping, 'planning limit(s)')

    def time_scaled(self, factor):
        """
        Return the limits of the same plans run ``1 / factor`` times slower.

        Parameters
        ----------
        factor : float
            In ``(0, 1]``: speeds and yaw rate scale by it, accelerations by its square, jerk
            by its cube.

        Returns
        -------
        PlanningLimits
            The scaled limits.

        """
        return replace(
            self, max_speed=self.max_speed * factor,
            max_acceleration=self.max_acceleration * factor ** 2,
            max_jerk=self.max_jerk * factor ** 3, max_yaw_rate=self.max_yaw_rate * factor,
            max_lateral_acceleration=self.max_lateral_acceleration * factor ** 2,
            max_yaw_acceleration=self.max_yaw_acceleration * factor ** 2,
            max_yaw_jerk=self.max_yaw_jerk * factor ** 3)

    def kinematics(self, spin):
        """
        Return the limits of the progress along a drive: linear, or angular for a spin.

        Parameters
        ----------
        spin : bool
            Whether the drive turns on the spot (progress in radians).

        Returns
        -------
        Kinematics
            Speed cap, acceleration and jerk of the progress.

        """
        if spin:
            return Kinematics(self.max_yaw_rate, self.max_yaw_acceleration, self.max_yaw_jerk)
        return Kinematics(self.max_speed, self.max_acceleration, self.max_jerk)


@dataclass(frozen=True)
class RecoverySettings:
    """
    Recovery at rest: replan back to the goal when the robot is displaced from it.

    Attributes
    ----------
    enabled : bool
        False keeps the paper's pure regulation of the fixed pose.
    position_threshold : float
        Displacement from the goal that triggers a replan [m].
    yaw_threshold : float
        Heading error that triggers a replan [rad].
    settle_time : float
        The reference must have rested on its goal this long first [s], so that a robot
        still converging at the end of a plan is not replanned again and again.
    confirmations : int
        Consecutive displaced poses the reference node needs before a recovery (its filter
        of measured outliers, with the pose checks). :meth:`PlannedReference.observe` takes
        the poses of a simulation, which have no outliers, and recovers at the first.

    """

    enabled: bool = default('recovery.enabled')
    position_threshold: float = default('recovery.position_threshold')
    yaw_threshold: float = default('recovery.yaw_threshold')
    settle_time: float = default('recovery.settle_time')
    confirmations: int = default('recovery.confirmations')

    def __post_init__(self):
        """Validate the thresholds (> 0) and the settle time (>= 0)."""
        if not isinstance(self.enabled, bool):
            raise ValueError(f'recovery.enabled must be true or false, got {self.enabled!r}')
        for name in ('position_threshold', 'yaw_threshold'):
            object.__setattr__(self, name, require_positive(f'recovery.{name}',
                                                            getattr(self, name)))
        object.__setattr__(self, 'settle_time',
                           _require_non_negative('recovery.settle_time', self.settle_time))
        if isinstance(self.confirmations, bool) or not isinstance(self.confirmations, int) \
                or self.confirmations < 1:
            raise ValueError('recovery.confirmations must be a whole number >= 1, got '
                             f'{self.confirmations!r}')

    @classmethod
    def from_mapping(cls, mapping):
        """Build settings from a mapping of some of the fields (YAML), naming unknown keys."""
        return _from_mapping(cls, mapping, 'recovery field(s)')


class PlanOutcome(NamedTuple):
    """
    What became of a request (goal, path, cancel or recovery).

    Attributes
    ----------
    accepted : bool
        Whether a new plan runs from the request's time on.
    reason : str
        Why it was refused, or a short description of the plan.
    duration : float
        Duration of the new plan [s] (0 if refused).
    slowdown : float
        Time scale the torque check imposed: 1 if none, else the factor (< 1) by which the
        limits' speeds were scaled so that the plan needs at most ``torque_limit``.

    """

    accepted: bool
    reason: str
    duration: float = 0.0
    slowdown: float = 1.0


@dataclass(frozen=True)
class PlanStatus:
    """
    The timeline's state at one time, for a status topic and /diagnostics.

    Attributes
    ----------
    state : str
        One of ``STATES``: ``idle`` (no goal yet), ``tracking`` (a plan is moving),
        ``arrived`` (at rest on the goal), ``cancelled`` (stopping, or stopped, by cancel).
    goal : tuple or None
        The goal pose ``(x, y, yaw)`` of the plan [m, m, rad].
    time_to_arrival : float
        Time until the plan ends [s], 0 at rest.
    slowdown : float
        The plan's :attr:`PlanOutcome.slowdown`.
    last_refusal : str
        The reason of the most recent refused request, or ``''``.

    """

    state: str
    goal: object
    time_to_arrival: float
    slowdown: float = 1.0
    last_refusal: str = ''


class _Spin:
    """
    A turn on the spot: the yaw goes from ``yaw`` by ``turn``; progress is the angle turned.

    Parameters
    ----------
    position : sequence of float
        ``(x, y)`` [m].
    yaw : float
        Yaw at the start [rad].
    turn : float
        Signed angle to turn [rad].

    """

    direction = 0
    max_curvature = 0.0
    max_curvature_rate = 0.0
    valid = True

    def __init__(self, position, yaw, turn):
        self.position_xy = (float(position[0]), float(position[1]))
        self.sign = 1.0 if turn >= 0.0 else -1.0
        self.length = abs(float(turn))
        self.start_angle = float(yaw)
        self.end_angle = float(yaw) + float(turn)
        self.end = np.array(self.position_xy)

    def geometry(self, s):
        """Return ``(x, y, yaw, 0, 0)`` after turning ``s`` [rad], as ``_Segment.geometry``."""
        return (*self.position_xy, self.start_angle + self.sign * s, 0.0, 0.0)


def _horner(coefficients, u):
    """Return ``sum c_i u^i`` for one ``u`` (plain floats: numpy's overhead dominates)."""
    value = 0.0
    for coefficient in reversed(coefficients):
        value = value * u + coefficient
    return value


# P(1), P'(1), P''(1) and P'''(1) of u^4 ... u^7, to solve for the last four coefficients.
_SEPTIC_END = np.array([[1.0, 1.0, 1.0, 1.0], [4.0, 5.0, 6.0, 7.0],
                        [12.0, 20.0, 30.0, 42.0], [24.0, 60.0, 120.0, 210.0]])


class _Segment:
    """
    A septic Hermite curve ``P(u)``, ``u`` in ``[0, 1]``, driven in one direction.

    Position, direction of travel, curvature and curvature rate are given at both ends, so a
    chain of them is G3: the curvature and its rate are continuous, and so are ``w_d`` and
    ``w_d_dot`` at a replan that starts a segment with the reference's own.

    Parameters
    ----------
    start, end : sequence of float
        ``(x, y)`` [m].
    travel_start, travel_end : float
        Direction of travel at the ends [rad] (the heading, plus pi when reversing).
    curvature_start, curvature_end : float
        Curvature of the travelled curve at the ends [1/m].
    length_start, length_end : float
        Tangent lengths ``|P'(0)|``, ``|P'(1)|`` [m].
    direction : int
        +1 forward, -1 reverse.
    curvature_rate_start : float, optional
        Derivative of the curvature in arc length at the start [1/m^2]; 0 at the end.

    """

    def __init__(self, start, end, travel_start, travel_end, curvature_start, curvature_end,
                 length_start, length_end, direction, curvature_rate_start=0.0):
        p0, p1 = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        t0 = np.array([math.cos(travel_start), math.sin(travel_start)])
        t1 = np.array([math.cos(travel_end), math.sin(travel_end)])
        n0, n1 = np.array([-t0[1], t0[0]]), np.array([-t1[1], t1[0]])
        # With |P'| constant at the ends: P' = L t, P'' = L^2 kappa n and
        # P''' = L^3 (kappa_s n - kappa^2 t).
        d0, d1 = length_start * t0, length_end * t1
        dd0 = length_start ** 2 * curvature_start * n0
        dd1 = length_end ** 2 * curvature_end * n1
        ddd0 = length_start ** 3 * (curvature_rate_start * n0 - curvature_start ** 2 * t0)
        ddd1 = -length_end ** 3 * curvature_end ** 2 * t1
        c0, c1, c2, c3 = p0, d0, 0.5 * dd0, ddd0 / 6.0
        rest = np.array([p1 - (c0 + c1 + c2 + c3), d1 - (c1 + 2.0 * c2 + 3.0 * c3),
                         dd1 - (2.0 * c2 + 6.0 * c3), ddd1 - 6.0 * c3])
        high = np.linalg.solve(_SEPTIC_END, rest)
        self.coefficients = np.vstack([c0, c1, c2, c3, high])  # (8, 2), P = sum c_i u^i
        self._derivative_coefficients = []
        coefficients = self.coefficients
        for _ in range(3):
            powers = np.arange(len(coefficients), dtype=float)[:, None]
            coefficients = (coefficients * powers)[1:]
            self._derivative_coefficients.append(coefficients)
        self.end = p1
        self.direction = int(direction)
        edges = np.linspace(0.0, 1.0, _LENGTH_INTERVALS + 1)
        self._edges = edges
        half = 0.5 * np.diff(edges)
        nodes = (edges[:-1, None] + half[:, None] * (1.0 + _GAUSS_NODES[None, :]))
        speeds = self._speed(nodes)
        pieces = (speeds * _GAUSS_WEIGHTS[None, :]).sum(axis=1) * half
        self._cumulative = np.concatenate(([0.0], np.cumsum(pieces)))
        self.length = float(self._cumulative[-1])
        grid = np.linspace(0.0, 1.0, _TABLE_POINTS)
        d, dd, ddd = self._derivatives(grid)
        self._table_u = grid
        self._table_angle = np.unwrap(np.arctan2(d[..., 1], d[..., 0]))
        self.min_speed = float(np.hypot(d[..., 0], d[..., 1]).min())
        # A geometric cusp (P' passing through zero on a straight line) shows as a jump of
        # the tangent's angle between table points, not as a large tabulated curvature.
        self.largest_turn_step = float(np.abs(np.diff(self._table_angle)).max())
        self.max_curvature = float(np.abs(self._curvature(d, dd)).max())
        self.max_curvature_rate = float(np.abs(self._curvature_rate(d, dd, ddd)).max())
        self.start_angle = float(self._table_angle[0])
        self.end_angle = float(self._table_angle[-1])
        # No geometric cusp (|P'| = 0) inside.
        self.valid = self.length == 0.0 or (self.min_speed > 1e-3 * self.length
                                            and self.largest_turn_step < 0.2)
        # Plain floats for the per-sample path: numpy's overhead dominates on scalars.
        self._columns = tuple(tuple(float(v) for v in self.coefficients[:, axis])
                              for axis in (0, 1))
        self._derivative_columns = [
            tuple(tuple(float(v) for v in c[:, axis]) for axis in (0, 1))
            for c in self._derivative_coefficients]
        self._edge_list = [float(v) for v in edges]
        self._cumulative_list = [float(v) for v in self._cumulative]
        self._angle_list = [float(v) for v in self._table_angle]
        self._gauss = tuple(zip(_GAUSS_NODES.tolist(), _GAUSS_WEIGHTS.tolist()))

    def _derivatives(self, u):
        """Return ``P'(u)``, ``P''(u)`` and ``P'''(u)`` (arrays of shape u.shape + (2,))."""
        u = np.asarray(u, dtype=float)
        return tuple(np.moveaxis(np.polynomial.polynomial.polyval(u, c), 0, -1)
                     for c in self._derivative_coefficients)

    def _speed(self, u):
        d = self._derivatives(u)[0]
        return np.hypot(d[..., 0], d[..., 1])

    @staticmethod
    def _curvature(d, dd):
        cross = d[..., 0] * dd[..., 1] - d[..., 1] * dd[..., 0]
        return cross / np.hypot(d[..., 0], d[..., 1]) ** 3

    @staticmethod
    def _curvature_rate(d, dd, ddd):
        """Return the derivative of the curvature in arc length [1/m^2]."""
        speed = np.hypot(d[..., 0], d[..., 1])
        cross = d[..., 0] * dd[..., 1] - d[..., 1] * dd[..., 0]
        dot = d[..., 0] * dd[..., 0] + d[..., 1] * dd[..., 1]
        cross_3 = d[..., 0] * ddd[..., 1] - d[..., 1] * ddd[..., 0]
        return (cross_3 / speed ** 3 - 3.0 * cross * dot / speed ** 5) / speed

    def _scalar_derivatives(self, u):
        """Return the first three derivatives of ``P`` at one ``u`` as tuples (fast path)."""
        return tuple((_horner(x, u), _horner(y, u)) for x, y in self._derivative_columns)

    def _scalar_speed(self, u):
        x, y = self._derivative_columns[0]
        return math.hypot(_horner(x, u), _horner(y, u))

    def position(self, u):
        """Return ``P(u)`` as ``(x, y)``."""
        return tuple(_horner(c, u) for c in self._columns)

    def arc_length(self, u):
        """Return the arc length from 0 to ``u`` [m]."""
        index = min(int(u * _LENGTH_INTERVALS), _LENGTH_INTERVALS - 1)
        left = self._edge_list[index]
        half = 0.5 * (u - left)
        total = self._cumulative_list[index]
        if half <= 0.0:
            return total
        speed = self._scalar_speed
        return total + half * sum(w * speed(left + half * (1.0 + x))
                                  for x, w in self._gauss)

    def parameter(self, s):
        """Return the ``u`` at arc length ``s`` (Newton's method from the table)."""
        if s <= 0.0:
            return 0.0
        if s >= self.length:
            return 1.0
        index = bisect.bisect_left(self._cumulative_list, s) - 1
        index = min(max(index, 0), _LENGTH_INTERVALS - 1)
        low, high = self._cumulative_list[index], self._cumulative_list[index + 1]
        left, right = self._edge_list[index], self._edge_list[index + 1]
        u = left + (s - low) / (high - low) * (right - left)
        for _ in range(10):
            error = self.arc_length(u) - s
            if abs(error) < 1e-14 * max(1.0, self.length):
                break
            u = min(max(u - error / self._scalar_speed(u), 0.0), 1.0)
        return u

    def geometry(self, s):
        """
        Return the geometry at arc length ``s``.

        Returns
        -------
        tuple of float
            ``(x, y, travel_angle, curvature, curvature_rate)``: the travel angle unwrapped
            along the segment [rad], the signed curvature of the travelled curve [1/m] and its
            derivative in arc length [1/m^2].

        """
        u = self.parameter(s)
        x, y = self.position(u)
        d, dd, ddd = self._scalar_derivatives(u)
        speed = math.hypot(d[0], d[1])
        cross = d[0] * dd[1] - d[1] * dd[0]
        curvature = cross / speed ** 3
        dot = d[0] * dd[0] + d[1] * dd[1]
        d_curvature = ((d[0] * ddd[1] - d[1] * ddd[0]) / speed ** 3
                       - 3.0 * cross * dot / speed ** 5)
        angle = math.atan2(d[1], d[0])
        position = u * (_TABLE_POINTS - 1)
        index = min(int(position), _TABLE_POINTS - 2)
        table = self._angle_list
        guess = table[index] + (position - index) * (table[index + 1] - table[index])
        angle += 2.0 * math.pi * round((guess - angle) / (2.0 * math.pi))
        return x, y, angle, curvature, d_curvature / speed


def _velocity_phase(v0, a0, j0, v1, duration):
    """
    Return the coefficients (in ``tau``, lowest first) of the quintic velocity phase.

    It starts at ``(v0, a0, j0)`` and ends at ``(v1, 0, 0)`` after ``duration``.
    """
    T = duration
    r0 = v1 - (v0 + a0 * T + 0.5 * j0 * T * T)
    r1 = -(a0 * T + j0 * T * T)
    r2 = -j0 * T * T
    c3 = 10.0 * r0 - 4.0 * r1 + 0.5 * r2
    c4 = -15.0 * r0 + 7.0 * r1 - r2
    c5 = 6.0 * r0 - 3.0 * r1 + 0.5 * r2
    return np.array([v0, a0, 0.5 * j0, c3 / T ** 3, c4 / T ** 4, c5 / T ** 5])


def _phase_distance(v0, a0, j0, v1, duration):
    """Return the distance run during :func:`_velocity_phase` [m]."""
    T = duration
    return T * (v0 + v1) / 2.0 + T * T * a0 / 10.0 + T ** 3 * j0 / 120.0


def _phase_feasible(coefficients, duration, speed_cap, acceleration, jerk):
    """Check a velocity phase on a grid: ``0 <= v <= cap``, ``|a|``, ``|j|`` within limits."""
    tau = np.linspace(0.0, duration, 257)
    powers = tau[:, None] ** np.arange(6)[None, :]
    c = coefficients
    v = powers @ c
    a = powers[:, :5] @ (c[1:] * np.arange(1, 6))
    j = powers[:, :4] @ (c[2:] * np.arange(2, 6) * np.arange(1, 5))
    slack = 1.0 - 1e-9
    return (v.min() >= -1e-12 and v.max() <= speed_cap / slack
            and np.abs(a).max() <= acceleration and np.abs(j).max() <= jerk)


def _start_limits(v0, a0, j0, speed_cap, acceleration, jerk, margin=_START_MARGIN):
    """
    Return the limits ``(speed_cap, acceleration, jerk)`` a phase from a moving state is held to.

    ``margin`` of the limits (99 % for the grid of :func:`_phase_feasible`, so that the peaks
    between its points stay within them; 1 for :func:`_phase_within`, which checks the
    peaks themselves); the start may already be at or above a limit (a plan slowed down
    mid-motion), and a start still accelerating overshoots its speed before it can slow down:
    both are allowed.
    """
    acceleration = max(acceleration * margin, abs(a0) * (1.0 + 1e-9))
    jerk = max(jerk * margin, abs(j0) * (1.0 + 1e-9))
    return max(speed_cap, v0 + max(a0, 0.0) ** 2 / jerk), acceleration, jerk


def _phase_within(coefficients, duration, speed_cap, acceleration, jerk):
    """
    Check a velocity phase as :func:`_phase_feasible` does, at its peaks rather than on a grid.

    The peaks of the speed, acceleration and jerk are at the ends or where the next
    derivative vanishes: at the real parts of its roots, clipped to the phase (any extra point
    is a value the phase takes, so it can only make the check stricter), and on the grid of
    :func:`_phase_feasible` as well. The roots are found in ``u = tau / duration``, where the
    coefficients are all of the size of the speed: in ``tau`` a short phase's highest ones
    nearly cancel, and the roots came out wrong by more than the phase lasts.
    """
    scaled = np.asarray(coefficients, dtype=float) * duration ** np.arange(6)
    derivatives = [scaled]
    for _ in range(3):
        derivatives.append(np.polynomial.polynomial.polyder(derivatives[-1]))
    grid = np.linspace(0.0, 1.0, 257)

    def peak(order):
        # A leading coefficient at rounding level (a phase nearly of a lower degree) is
        # dropped: its huge spurious root cost the eigenvalue solver the digits of the others.
        slope = derivatives[order + 1]
        slope = np.polynomial.polynomial.polytrim(slope, 1e-9 * np.abs(slope).max())
        roots = np.polynomial.polynomial.polyroots(slope)
        values = np.polynomial.polynomial.polyval(
            np.concatenate((grid, np.clip(roots.real, 0.0, 1.0))), derivatives[order])
        return values / duration ** order

    v = peak(0)
    return (v.min() >= -1e-12 and v.max() <= speed_cap and np.abs(peak(1)).max()
            <= acceleration and np.abs(peak(2)).max() <= jerk)


def _shortest_from_start(v0, a0, j0, end_speed, speed_cap, acceleration, jerk):
    """
    Return the shortest duration of a phase from a moving start within the limits [s], or None.

    The phase runs from ``(v0, a0, j0)`` to ``(end_speed(T), 0, 0)`` in ``T``
    (:func:`_velocity_phase`), ``end_speed(T) >= 0``. It is searched (:func:`_shortest`)
    under 99 % of the limits on a grid first; if none passes, under the limits themselves
    checked at the phase's peaks. A start near peak acceleration whose jerk still raises it
    (the middle of a speedup at the acceleration limit) must overshoot its own acceleration a
    little before it can come down: under 99 % and held to its own acceleration, no phase
    passed, and a cancel there ran on to the goal. The durations that pass are then a narrow
    window (2.54-3.02 s for a stop from 0.23 m/s at 0.498 m/s^2), which the coarse grid of
    the first search steps over, so the second searches a finer one.
    """
    for margin, check, growth in ((_START_MARGIN, _phase_feasible, 1.25),
                                  (1.0, _phase_within, 1.02)):
        bounds = _start_limits(v0, a0, j0, speed_cap, acceleration, jerk, margin)
        duration = _shortest(_start_phase_test(v0, a0, j0, end_speed, check, bounds), growth)
        if duration is not None:
            return duration
    return None


def _start_phase_test(v0, a0, j0, end_speed, check, bounds):
    """Return the test of a duration for :func:`_shortest_from_start` under ``bounds``."""
    def feasible(duration):
        v1 = end_speed(duration)
        return v1 >= 0.0 and check(_velocity_phase(v0, a0, j0, v1, duration), duration,
                                   *bounds)
    return feasible


def _shortest(feasible, growth=1.25):
    """
    Return the shortest duration that ``feasible`` accepts [s], or None (none below 1e4 s).

    Searched on a geometric grid from 1 ms, each point ``growth`` times the one before,
    refined by bisection.
    """
    duration, previous = 1e-3, None
    while duration < 1e4:
        if feasible(duration):
            break
        previous, duration = duration, duration * growth
    else:
        return None
    if previous is None:
        return duration
    low, high = previous, duration
    for _ in range(30):
        middle = 0.5 * (low + high)
        if feasible(middle):
            high = middle
        else:
            low = middle
    return high


def _phase_duration(v0, a0, j0, v1, speed_cap, acceleration, jerk):
    """
    Return the shortest duration of a velocity phase within the limits [s], or None.

    From rest-like ends (``a0 = j0 = 0``) in closed form; otherwise searched
    (:func:`_shortest_from_start`).
    """
    if a0 == 0.0 and j0 == 0.0:
        return _rest_duration(abs(v1 - v0), acceleration, jerk)
    return _shortest_from_start(v0, a0, j0, lambda _: v1, speed_cap, acceleration, jerk)


# Every candidate chain of a request settles from the same start: searched once (the search
# under the limits themselves takes some 0.1 s, times the 100 or so candidates of a goal).
@functools.lru_cache(maxsize=64)
def _settling_phase(v0, a0, j0, limits):
    """
    Return ``(duration, end speed)`` of the phase that brings a moving start to a rest-like one.

    Its end speed is what the acceleration carries the speed to, ``v0 + a0 T / 2 + j0 T^2 / 12``
    (the integral of the cubic acceleration from ``(a0, j0)`` to ``(0, 0)``), so the phase does
    not depend on the speed the drive goes on at: it is searched once per drive, and the drive
    goes on from its end by closed-form phases. If the speed would fall below zero first, the
    phase stops instead (end speed 0). None if not even that is within the limits.
    """
    def end_speed(duration):
        return v0 + 0.5 * a0 * duration + j0 * duration * duration / 12.0

    duration = _shortest_from_start(v0, a0, j0, end_speed, limits.max_speed,
                                    limits.max_acceleration, limits.max_jerk)
    if duration is not None:
        return duration, end_speed(duration)
    duration = _phase_duration(v0, a0, j0, 0.0, limits.max_speed, limits.max_acceleration,
                               limits.max_jerk)
    return None if duration is None else (duration, 0.0)


class _Timing:
    """
    Distance along a plan against time: quintic velocity phases and cruises, as a PPoly.

    Parameters
    ----------
    breaks : list of float
        Times of the pieces [s], from 0.
    pieces : list of numpy.ndarray
        Velocity coefficients of each piece in local time, lowest first.

    """

    def __init__(self, breaks, pieces):
        self.breaks, self.pieces = list(breaks), list(pieces)
        self.duration = float(breaks[-1])
        if self.duration <= 0.0:
            self.total = 0.0
            return
        # Imported here: scipy.interpolate takes 0.6 s to import, and every node imports
        # this module through ofc_robot.scenario, while only the reference plans.
        from scipy.interpolate import PPoly
        coefficients = np.array([piece[::-1] for piece in pieces]).T
        speed = PPoly(coefficients, np.asarray(breaks, dtype=float), extrapolate=False)
        self.distance = speed.antiderivative()
        self.speed = speed
        self.acceleration = speed.derivative()
        self.jerk = speed.derivative(2)
        self.total = float(self.distance(self.duration))

    def until(self, time):
        """Return this timing cut at the first break at or after ``time`` (then at rest)."""
        count = bisect.bisect_left(self.breaks, time - 1e-12)
        count = min(max(count, 1), len(self.pieces))
        return _Timing(self.breaks[:count + 1], self.pieces[:count])

    @classmethod
    def rest(cls):
        """Return the timing of a plan that holds still."""
        return cls([0.0, 0.0], [np.zeros(6)])

    def state(self, t):
        """Return ``(s, s_dot, s_ddot, s_dddot)`` at ``t`` (at rest outside the pieces)."""
        if t >= self.duration:
            return self.total, 0.0, 0.0, 0.0
        if t <= 0.0:
            t = 0.0
        return (float(self.distance(t)), float(self.speed(t)), float(self.acceleration(t)),
                float(self.jerk(t)))


def _rest_duration(change, acceleration, jerk):
    """Return the shortest duration of a rest-like phase changing the speed by ``change`` [s]."""
    if change == 0.0:
        return 0.0
    return max(_SMOOTHSTEP_SLOPE * change / acceleration,
               math.sqrt(_SMOOTHSTEP_CURVE * change / jerk))


def _rest_phase(v0, v1, limits):
    """Return ``(duration, distance)`` of the rest-like phase from ``v0`` to ``v1``."""
    duration = _rest_duration(abs(v1 - v0), limits.max_acceleration, limits.max_jerk)
    return duration, 0.5 * duration * (v0 + v1)


class _DriveFit:
    """
    Cruise speeds of the segments of one drive, within their caps, with room for the phases.

    The drive cruises on each segment (or group of merged segments) at a speed within its cap
    and changes speed by quintic phases between rest-like states: a slowdown runs inside the
    faster segment before the slower one, a speedup inside the faster one after it, so that
    every segment is driven within its cap. The first segment also holds the phase from the
    drive's start state, the last one the phase to rest.

    Parameters
    ----------
    lengths, caps : list of float
        Length [m] and speed cap [m/s] of each group.
    start : tuple of float
        ``(v0, a0, j0)`` along the direction of travel.
    limits : Kinematics
        Acceleration and jerk limits of the drive's progress.
    settle : tuple of float, optional
        :func:`_settling_phase` of a start with ``a0`` or ``j0`` not zero.

    """

    def __init__(self, lengths, caps, start, limits, settle=None):
        self.lengths, self.caps, self.start, self.limits = lengths, caps, start, limits
        v0, a0, j0 = start
        # A moving start first settles (a0, j0 to zero), once for every speed tried.
        self.settle = None
        if a0 != 0.0 or j0 != 0.0:
            duration, speed = settle
            self.settle = (duration, speed, _phase_distance(v0, a0, j0, speed, duration))

    def start_phase(self, speed):
        """Return ``(duration, distance)`` from the start state to cruising at ``speed``."""
        if self.settle is None:
            return _rest_phase(self.start[0], speed, self.limits)
        duration, settled, distance = self.settle
        more, further = _rest_phase(settled, speed, self.limits)
        return duration + more, distance + further

    def entering(self, group, speeds):
        """Return the distance of the phase at the start of ``group`` [m] (inf if none fits)."""
        if group == 0:
            return self.start_phase(speeds[0])[1]
        if speeds[group] > speeds[group - 1]:
            return _rest_phase(speeds[group - 1], speeds[group], self.limits)[1]
        return 0.0

    def leaving(self, group, speeds):
        """Return the distance of the phase at the end of ``group`` [m]."""
        following = speeds[group + 1] if group + 1 < len(speeds) else 0.0
        if following < speeds[group]:
            return _rest_phase(speeds[group], following, self.limits)[1]
        return 0.0

    def fits(self, group, speeds):
        """Whether the phases inside ``group`` fit in its length."""
        need = self.entering(group, speeds) + self.leaving(group, speeds)
        return need <= self.lengths[group] * (1.0 + 1e-12)

    def _largest_fitting(self, group, speeds):
        """Return the largest speed of ``group`` at most its current one that fits, or None."""
        trial = list(speeds)
        high = speeds[group]
        fitting, failing = None, high
        # A scan down, then a bisection: the start phase's distance is not monotone in speed.
        for _ in range(60):
            failing, trial[group] = trial[group], trial[group] * 0.85
            if self.fits(group, trial):
                fitting = trial[group]
                break
        if fitting is None:
            return None
        for _ in range(30):
            trial[group] = 0.5 * (fitting + failing)
            if self.fits(group, trial):
                fitting = trial[group]
            else:
                failing = trial[group]
        return fitting

    def speeds(self):
        """
        Return the cruise speeds, or the index of a group that cannot fit (to be merged).

        Speeds only decrease from the caps, round after round, until every group fits.
        """
        speeds = list(self.caps)
        for _ in range(50):
            changed = False
            for group in range(len(speeds)):
                if self.fits(group, speeds):
                    continue
                speed = self._largest_fitting(group, speeds)
                if speed is None:
                    return group
                speeds[group], changed = speed, True
            if not changed:
                return speeds
        return 0

    def pieces(self, speeds):
        """Return the velocity pieces ``[(duration, coefficients), ...]`` for ``speeds``."""
        v0, a0, j0 = self.start
        pieces = []
        for group, speed in enumerate(speeds):
            if group == 0:
                settled = v0
                if self.settle is not None:
                    duration, settled, _ = self.settle
                    pieces.append((duration, _velocity_phase(v0, a0, j0, settled, duration)))
                pieces.append(self._rest_piece(settled, speed))
            elif speed > speeds[group - 1]:
                pieces.append(self._rest_piece(speeds[group - 1], speed))
            cruise = (self.lengths[group] - self.entering(group, speeds)
                      - self.leaving(group, speeds))
            if speed > 0.0 and cruise > 0.0:
                pieces.append((cruise / speed, np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0])))
            following = speeds[group + 1] if group + 1 < len(speeds) else 0.0
            if following < speed:
                pieces.append(self._rest_piece(speed, following))
        return [piece for piece in pieces if piece[0] > 0.0]

    def _rest_piece(self, v0, v1):
        """Return the piece of the rest-like phase from ``v0`` to ``v1`` (empty if equal)."""
        duration = _rest_phase(v0, v1, self.limits)[0]
        if duration == 0.0:
            return 0.0, None
        return duration, _velocity_phase(v0, 0.0, 0.0, v1, duration)


def _drive_pieces(lengths, caps, start, limits):
    """
    Return the velocity pieces ``[(duration, coefficients), ...]`` of one drive, or None.

    The drive runs over consecutive segments of the given lengths [m] and speed caps [m/s],
    from ``start = (v0, a0, j0)`` (along the direction of travel, ``v0 >= 0``) to rest
    (:class:`_DriveFit`). A segment too short for its phases is merged with a neighbour (the
    lower cap on both); all merged, it is one cruise between a start phase and a stop. None if
    even that does not fit (the start is too fast to stop in the drive's length).
    """
    v0, a0, j0 = start
    if sum(lengths) <= 0.0:
        return None if (v0 > 0.0 or a0 != 0.0) else []
    settle = None
    if a0 != 0.0 or j0 != 0.0:
        settle = _settling_phase(v0, a0, j0, limits)
        if settle is None:
            return None
    groups = [[index] for index in range(len(lengths))]
    while True:
        fit = _DriveFit([sum(lengths[i] for i in group) for group in groups],
                        [min(caps[i] for i in group) for group in groups], start, limits,
                        settle)
        speeds = fit.speeds()
        if isinstance(speeds, list):
            return fit.pieces(speeds)
        if len(groups) == 1:
            return None
        first = speeds if speeds + 1 < len(groups) else speeds - 1
        groups[first:first + 2] = [groups[first] + groups[first + 1]]


def _speed_cap(segment, limits):
    """
    Return the cruise speed on a segment within the limits [m/s].

    ``kappa v^2`` within ``max_lateral_acceleration``, ``kappa v`` within ``max_yaw_rate``,
    and ``w_d_dot = kappa_s v^2`` at a constant speed within ``max_yaw_acceleration``.
    """
    cap = limits.max_speed
    # 1 % above the tabulated peaks: the values between the table's points.
    curvature, rate = 1.01 * segment.max_curvature, 1.01 * segment.max_curvature_rate
    if curvature > 0.0:
        cap = min(cap, math.sqrt(limits.max_lateral_acceleration / curvature),
                  limits.max_yaw_rate / curvature)
    if rate > 0.0:
        cap = min(cap, math.sqrt(limits.max_yaw_acceleration / rate))
    return cap


class _Plan:
    """
    A timed chain of segments, starting at ``start_time`` from distance ``offset``.

    Parameters
    ----------
    segments : list of _Segment
        The geometry.
    start_heading : float
        Continuous yaw at the start of the first segment [rad].
    timing : _Timing
        Distance against time since ``start_time``.
    start_time : float
        When the plan starts [s].
    offset : float
        Distance along the chain at ``start_time`` [m].
    goal : tuple
        The pose the plan ends on.
    kind : str
        ``goal``, ``path``, ``cancel`` or ``recovery``.

    """

    def __init__(self, segments, start_heading, timing, start_time, offset, goal, kind,
                 slowdown=1.0, time_offset=0.0):
        self.segments = segments
        self.start_heading = start_heading
        self.timing = timing
        self.start_time = start_time
        self.offset = offset
        # The timing's time at start_time: a cancel that keeps a plan's own stop runs on.
        self.time_offset = time_offset
        self.goal = goal
        self.kind = kind
        self.slowdown = slowdown
        self.breaks = np.concatenate(([0.0], np.cumsum([s.length for s in segments])))
        self._break_list = self.breaks.tolist()
        # Yaw offsets so that the yaw is continuous from segment to segment.
        self._yaw_offsets = []
        heading = start_heading
        for segment in segments:
            flip = math.pi if segment.direction < 0 else 0.0
            self._yaw_offsets.append(heading - (segment.start_angle + flip))
            heading = segment.end_angle + flip + self._yaw_offsets[-1]

    @property
    def end_time(self):
        """Return when the plan comes to rest [s]."""
        return self.start_time + self.timing.duration - self.time_offset

    def progress(self, t):
        """Return the timing's ``(s, s_dot, s_ddot, s_dddot)`` at ``t`` (distance from 0)."""
        return self.timing.state(t - self.start_time + self.time_offset)

    def _locate(self, s):
        index = bisect.bisect_right(self._break_list, s) - 1
        index = min(max(index, 0), len(self.segments) - 1)
        return index, min(max(s - self.breaks[index], 0.0), self.segments[index].length)

    def state(self, t):
        """
        Return the reference at ``t`` and the bend of its heading.

        Returns
        -------
        tuple
            ``(ReferenceSample, (kappa, kappa_s))``: ``w_d = kappa v_d``, and ``kappa_s`` the
            derivative of ``kappa`` in the distance travelled [1/m, 1/m^2].

        """
        if not self.segments:
            x, y, yaw = self.goal
            return ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0), _STRAIGHT
        return self._at_progress(*self.progress(t))

    def samples(self, times):
        """Return :meth:`state`'s samples at many times, as an array of ReferenceSample rows."""
        if not self.segments:
            return np.array([self.state(t)[0] for t in times])
        local = np.asarray(times, dtype=float) - self.start_time + self.time_offset
        timing = self.timing
        rows = np.empty((len(local), len(ReferenceSample._fields)))
        inside = (local < timing.duration) if timing.duration > 0.0 else np.zeros(len(local), bool)
        clipped = np.maximum(local[inside], 0.0)
        progress = (np.zeros((4, 0)) if not inside.any() else
                    np.array([timing.distance(clipped), timing.speed(clipped),
                              timing.acceleration(clipped), timing.jerk(clipped)]))
        rows[inside] = [self._at_progress(*column)[0] for column in progress.T.tolist()]
        rows[~inside] = self._at_progress(timing.total, 0.0, 0.0, 0.0)[0]
        return rows

    def _at_progress(self, s, speed, acceleration, jerk):
        """Return :meth:`state` from the timing's progress and its derivatives."""
        index, local = self._locate(self.offset + s)
        segment = self.segments[index]
        x, y, angle, curvature, curvature_rate = segment.geometry(local)
        direction = segment.direction
        if direction == 0:
            # A spin: the progress is the yaw turned, and w_d its rate.
            sign = segment.sign
            sample = ReferenceSample(x, y, angle + self._yaw_offsets[index], 0.0,
                                     sign * speed, 0.0, 0.0, sign * acceleration)
            return sample, _STRAIGHT
        yaw = angle + (math.pi if direction < 0 else 0.0) + self._yaw_offsets[index]
        # Heading curvature: w_d = d phi / dt = curvature * ds/dt = (direction curvature) v_d.
        kappa = direction * curvature
        v = direction * speed
        v_dot = direction * acceleration
        w = kappa * v
        w_dot = curvature_rate * speed * speed + curvature * acceleration
        sample = ReferenceSample(x, y, yaw, v, w, v_dot, direction * jerk, w_dot)
        return sample, (kappa, direction * curvature_rate)


def _drives(segments):
    """Split a chain into runs of one direction: ``[(first, last + 1), ...]``."""
    runs, first = [], 0
    for index in range(1, len(segments) + 1):
        if index == len(segments) or segments[index].direction != segments[first].direction:
            runs.append((first, index))
            first = index
    return runs


def _exceeds_caps(chain, timing, limits):
    """Whether a timed chain runs above a segment's :func:`_speed_cap` (checked on a grid)."""
    if timing.duration <= 0.0 or not chain:
        return False
    times = np.linspace(0.0, timing.duration, 400)
    distance, speed = timing.distance(times), np.abs(timing.speed(times))
    breaks = np.cumsum([segment.length for segment in chain])
    index = np.minimum(np.searchsorted(breaks, distance), len(chain) - 1)
    caps = np.array([limits.max_yaw_rate if segment.direction == 0 else
                     _speed_cap(segment, limits) for segment in chain])
    return bool(np.any(speed > 1.02 * caps[index] + 1e-9))


def _drive_end_time(timing, distance):
    """Return the first break of a timing at which it has run ``distance`` and rests [s]."""
    for time in timing.breaks[1:]:
        if timing.state(time)[0] >= distance - 1e-9 and abs(timing.state(time)[1]) < 1e-12:
            return time
    return timing.duration


def _time_chain(segments, start, limits):
    """
    Time a chain from ``start = (speed, acceleration, jerk)`` along its first segment.

    Returns
    -------
    _Timing or None
        None if a drive cannot be timed (the start is too fast to stop in its length).

    """
    breaks, pieces = [0.0], []
    for number, (first, last) in enumerate(_drives(segments)):
        part = segments[first:last]
        kinematics = limits.kinematics(part[0].direction == 0)
        caps = ([kinematics.max_speed] * len(part) if part[0].direction == 0 else
                [_speed_cap(s, limits) for s in part])
        drive = _drive_pieces([s.length for s in part], caps,
                              start if number == 0 else (0.0, 0.0, 0.0), kinematics)
        if drive is None:
            return None
        for duration, coefficients in drive:
            breaks.append(breaks[-1] + duration)
            pieces.append(coefficients)
    if not pieces:
        return _Timing.rest()
    return _Timing(breaks, pieces)


def _hermite(start, start_heading, start_bend, end, end_heading, direction, scale_0,
             scale_1=None):
    """
    Return a segment from a pose to a pose, the tangents ``scale`` chords long.

    ``start_bend = (kappa, kappa_s)`` is the heading's curvature and its derivative in the
    distance travelled at the start (:meth:`_Plan.state`); the end is straight.
    """
    chord = math.hypot(end[0] - start[0], end[1] - start[1])
    flip = math.pi if direction < 0 else 0.0
    scale_1 = scale_0 if scale_1 is None else scale_1
    curvature, rate = start_bend
    return _Segment(start, end, start_heading + flip, end_heading + flip,
                    direction * curvature, 0.0, max(scale_0 * chord, 1e-6),
                    max(scale_1 * chord, 1e-6), direction, direction * rate)


def _straight(start, end, heading, direction):
    """Return a straight segment along ``heading`` from ``start`` to ``end``."""
    length = math.hypot(end[0] - start[0], end[1] - start[1])
    flip = math.pi if direction < 0 else 0.0
    return _Segment(start, end, heading + flip, heading + flip, 0.0, 0.0, length, length,
                    direction)


def _valid_chain(segments):
    """Whether no segment has a geometric cusp (``|P'| = 0``)."""
    return all(segment.valid for segment in segments)


def _goal_chains(start, yaw, bend, goal, directions, last_directions, at_rest, limits):
    """
    Return the candidate chains from a pose to a goal, for the planner to time and choose.

    Parameters
    ----------
    start : sequence of float
        ``(x, y)`` [m].
    yaw : float
        Heading at the start [rad].
    bend : tuple of float
        ``(kappa, kappa_s)`` of the heading at the start (:meth:`_Plan.state`).
    goal : sequence of float
        ``(x, y, yaw)``, the yaw on the branch nearest the start's [m, m, rad].
    directions : sequence of int
        Directions of travel allowed from the start (+1, -1).
    last_directions : sequence of int
        Directions allowed onto the goal.
    at_rest : bool
        Whether the chain starts at rest: then it may also begin with a straight along the
        heading, or turn on the spot.
    limits : PlanningLimits
        For ``allow_spin``.

    Returns
    -------
    list of list
        Chains of segments: one septic onto the goal with several tangent lengths; a
        septic to a via point on the goal's heading line, then straight onto the goal
        (forwards or backwards: a cusp when the directions differ); from rest, straight to a
        via point on the start's heading line, then a septic onto the goal; and the turns on
        the spot of :func:`_spin_candidates`.

    """
    pg, yawg = (goal[0], goal[1]), goal[2]
    chord = math.hypot(pg[0] - start[0], pg[1] - start[1])
    candidates = []
    if chord < 1e-9 and abs(_wrap(yawg - yaw)) < 1e-9 and at_rest:
        candidates.append([])
    for d in directions:
        for scale in _TANGENT_SCALES:
            candidates.append([_hermite(start, yaw, bend, pg, yawg, d, scale)])
        for via_scale in _VIA_SCALES:
            distance = max(via_scale * chord, 0.3)
            for last in last_directions:
                via = (pg[0] - last * distance * math.cos(yawg),
                       pg[1] - last * distance * math.sin(yawg))
                onto = _straight(via, pg, yawg, last)
                for scale in (0.8, 1.3):
                    candidates.append([_hermite(start, yaw, bend, via, yawg, d, scale), onto])
            if at_rest:
                via = (start[0] + d * distance * math.cos(yaw),
                       start[1] + d * distance * math.sin(yaw))
                ahead = _straight(start, via, yaw, d)
                for last in last_directions:
                    for scale in (0.8, 1.3):
                        candidates.append([ahead, _hermite(via, yaw, _STRAIGHT, pg, yawg, last,
                                                           scale)])
    if at_rest and limits.allow_spin:
        candidates += _spin_candidates(start, yaw, pg, yawg, last_directions)
    return candidates


def _spin_candidates(start, yaw, goal, goal_yaw, directions):
    """
    Return chains that turn on the spot: a spin alone, and spin-straight-spin.

    Parameters
    ----------
    start, goal : sequence of float
        ``(x, y)`` [m].
    yaw, goal_yaw : float
        Yaw at the start and on the goal, the goal's on the branch nearest the start [rad].
    directions : sequence of int
        Directions of travel allowed for the straight (+1, -1).

    Returns
    -------
    list of list
        The chains; zero-length parts are left for the caller to drop.

    """
    chord = math.hypot(goal[0] - start[0], goal[1] - start[1])
    if chord < 1e-9:
        return [[_Spin(start, yaw, goal_yaw - yaw)]]
    chains = []
    bearing = math.atan2(goal[1] - start[1], goal[0] - start[0])
    for direction in directions:
        heading = bearing + (math.pi if direction < 0 else 0.0)
        heading = yaw + _wrap(heading - yaw)
        chains.append([_Spin(start, yaw, heading - yaw),
                       _straight(start, goal, heading, direction),
                       _Spin(goal, heading, _wrap(goal_yaw - heading))])
    return chains


def _joining_point(points, start, heading, tolerance):
    """
    Return the index of a path's first point to drive to from ``start``, where the plan joins.

    A planner's path starts at the robot. In real time the plan starts ``replan_lead`` ahead
    along the current motion, so that start lies on the path's first stretch, not at its first
    point, and at rest the robot may stand a little behind or beside the reference. Driven
    from its first point, such a path went back first: refused while moving (a path is driven
    forwards), at rest two turns on the spot. So a path whose first point lies behind
    ``start`` (against ``heading``) is joined on the nearest edge of its leading stretch that
    runs along ``heading`` and passes within ``tolerance`` of ``start``: the edges that start
    within twice the first point's distance, plus ``tolerance``, along the path, so that a
    path that comes back near its start later is not cut short. Otherwise it is driven from
    its first point. Either way, the points within ``tolerance`` of ``start`` that follow are
    dropped too (all but the last).

    Parameters
    ----------
    points : numpy.ndarray
        ``(n, 2)`` vertices of the path, n >= 2, no repeated point [m].
    start : numpy.ndarray
        ``(2,)`` where the plan starts [m].
    heading : float
        The reference's yaw there [rad].
    tolerance : float
        ``path_tolerance`` [m].

    Returns
    -------
    int
        The index of the first point kept, below n.

    """
    direction = np.array([math.cos(heading), math.sin(heading)])
    first = 0
    if float(np.dot(points[0] - start, direction)) < 0.0:
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
        reach = 2.0 * float(np.hypot(*(points[0] - start))) + tolerance
        best = tolerance
        for edge in range(len(points) - 1):
            if along[edge] > reach:
                break
            distance = float(cross_track(points[edge:edge + 2], start[None])[0])
            runs_along = float(np.dot(points[edge + 1] - points[edge], direction)) > 0.0
            if runs_along and distance <= best:
                # The later of two edges as near (their shared vertex): it is passed already.
                first, best = edge + 1, distance
    while first < len(points) - 1 and np.hypot(*(points[first] - start)) <= tolerance:
        first += 1
    return first


def _rdp(points, tolerance):
    """
    Return the indices kept by Ramer-Douglas-Peucker simplification of a polyline.

    The distance of a point is to the chord as a segment, not to its line: a leg out and back
    along the line (out to ``(2, 0)`` and back to ``(1, 0.02)`` from the origin) lies on the
    line, and measured to it the far end was dropped and never driven to.
    """
    keep = {0, len(points) - 1}
    stack = [(0, len(points) - 1)]
    while stack:
        first, last = stack.pop()
        if last <= first + 1:
            continue
        distances = cross_track(points[[first, last]], points[first + 1:last])
        worst = int(np.argmax(distances))
        if distances[worst] > tolerance:
            middle = first + 1 + worst
            keep.add(middle)
            stack += [(first, middle), (middle, last)]
    return sorted(keep)


def cross_track(polyline, points):
    """
    Return the distance of each point to a polyline.

    Parameters
    ----------
    polyline : array_like
        ``(n, 2)`` vertices, n >= 2 [m].
    points : array_like
        ``(m, 2)`` points [m].

    Returns
    -------
    numpy.ndarray
        ``(m,)`` distances to the nearest edge [m].

    """
    polyline, points = np.asarray(polyline, dtype=float), np.asarray(points, dtype=float)
    a, b = polyline[:-1], polyline[1:]
    edge = b - a
    squared = np.maximum((edge * edge).sum(-1), 1e-300)
    along = np.clip(((points[:, None, :] - a[None]) * edge[None]).sum(-1) / squared, 0.0, 1.0)
    nearest = a[None] + along[..., None] * edge[None]
    return np.hypot(*(points[:, None, :] - nearest).transpose(2, 0, 1)).min(axis=1)


def _deviation(segment, polyline):
    """Return the largest distance of a segment (sampled) to a polyline [m]."""
    samples = np.array([segment.position(u) for u in np.linspace(0.0, 1.0, 33)])
    return float(cross_track(polyline, samples).max())


def _corner_blend(corner, heading_in, heading_out, cut, polyline, tolerance):
    """
    Return the blend of a corner: a septic from the incoming leg to the outgoing one.

    It leaves the incoming leg ``d`` before the corner and joins the outgoing one ``d`` after
    it, with the legs' headings and zero curvature and rate at both ends (so the chain stays
    G3 with the straight legs). ``d`` starts at ``cut`` and shrinks until the blend is within
    ``tolerance`` of the polyline; of the tangent lengths tried (in ``d``), the one with the
    smallest peak curvature wins.

    Returns
    -------
    _Segment or None
        The blend; None if none is valid (a turn nearly back along the incoming leg: its
        ends meet, and the septic between them has a cusp at every size).

    """
    unit_in = np.array([math.cos(heading_in), math.sin(heading_in)])
    unit_out = np.array([math.cos(heading_out), math.sin(heading_out)])
    distance = cut
    for _ in range(40):
        blends = [_Segment(corner - distance * unit_in, corner + distance * unit_out,
                           heading_in, heading_out, 0.0, 0.0, scale * distance,
                           scale * distance, 1) for scale in _BLEND_SCALES]
        blends = [blend for blend in blends if _valid_chain([blend])
                  and _deviation(blend, polyline) <= tolerance]
        if blends:
            return min(blends, key=lambda blend: blend.max_curvature)
        distance *= 0.8
    return None


class _Unplannable(ValueError):
    """A request that no candidate can serve, for a reason more telling than no timing."""


def _path_chain(kept, start, end_heading, polyline, limits, stop_at=()):
    """
    Return the forward chain that follows a simplified path: straight legs, blended corners.

    A corner that no blend within the tolerance can take (a turn nearly back along the
    incoming leg, :func:`_corner_blend`), or one in ``stop_at``, is a stop and a turn on the
    spot: the reference drives straight into it, stops, turns onto the next leg, and drives
    on from rest.

    Parameters
    ----------
    kept : numpy.ndarray
        ``(n, 2)`` simplified points, the first the reference's position [m].
    start : tuple
        ``(heading, bend)`` of the reference [rad, (1/m, 1/m^2)]: a join leaves the start with
        them onto the first leg, so that ``w_d`` and ``w_d_dot`` stay continuous.
    end_heading : float
        Heading on the last point [rad]; a join turns onto it when the last leg differs.
    polyline : numpy.ndarray
        The path as given, which blends stay within ``path_tolerance`` of [m].
    limits : PlanningLimits
        For ``path_tolerance`` (the largest distance of a blend to the polyline [m]) and
        ``allow_spin``.
    stop_at : collection of int, optional
        Indices in ``kept`` of the corners to stop and turn at on the spot.

    Returns
    -------
    list of _Segment
        The chain.

    Raises
    ------
    _Unplannable
        If a corner cannot be blended and ``allow_spin`` is false.

    """
    headings = [math.atan2(*(kept[i + 1] - kept[i])[::-1]) for i in range(len(kept) - 1)]
    legs = [float(np.hypot(*(kept[i + 1] - kept[i]))) for i in range(len(kept) - 1)]
    heading, bend = start
    tolerance = limits.path_tolerance
    # Each leg gives at most half its length to the corner, or join, at either of its ends.
    blends, spins = {}, {}
    for k in range(1, len(kept) - 1):
        turn = _wrap(headings[k] - headings[k - 1])
        if abs(turn) <= 1e-9:
            continue
        blend = None if k in stop_at else _corner_blend(
            kept[k], headings[k - 1], headings[k], 0.5 * min(legs[k - 1], legs[k]), polyline,
            tolerance)
        if blend is not None:
            blends[k] = blend
        elif not limits.allow_spin:
            raise _Unplannable(
                f'the path turns back by {math.degrees(abs(turn)):.0f} degrees at '
                f'({kept[k][0]:.4g}, {kept[k][1]:.4g}), too sharp a corner to blend within '
                f'path_tolerance = {tolerance:g} m; it needs a turn on the spot there, and '
                'allow_spin is false')
        else:
            spins[k] = turn
    chain = []
    position = kept[0]
    if abs(_wrap(headings[0] - heading)) > 1e-9 or max(map(abs, bend)) > 1e-12:
        join = kept[0] + 0.5 * legs[0] * np.array([math.cos(headings[0]),
                                                   math.sin(headings[0])])
        chain.append(_hermite(kept[0], heading, bend, join, headings[0], 1, 0.8))
        position = join
    for index, (leg_heading, leg) in enumerate(zip(headings, legs)):
        unit = np.array([math.cos(leg_heading), math.sin(leg_heading)])
        end = kept[index + 1]
        blend = blends.get(index + 1)
        last = index == len(legs) - 1
        turn_at_end = last and abs(_wrap(end_heading - leg_heading)) > 1e-9
        leg_end = (blend.coefficients[0] if blend is not None
                   else end - 0.5 * leg * unit if turn_at_end else end)
        if float(np.dot(leg_end - position, unit)) > 1e-9:
            chain.append(_straight(position, leg_end, leg_heading, 1))
            position = leg_end
        if blend is not None:
            chain.append(blend)
            position = blend.end
        elif index + 1 in spins:
            chain.append(_Spin(end, leg_heading, spins[index + 1]))
            position = end
        elif turn_at_end:
            chain.append(_hermite(position, leg_heading, _STRAIGHT, end, end_heading, 1, 0.8))
    return chain


def _path_candidates(kept, yaw, bend, end_yaw, polyline, limits, at_rest):
    """
    Return the chains that may follow a simplified path: driven all along, or with spins.

    Driven all along, a join that turns the reference nearly around onto the first leg (or
    onto the final yaw) is a loop of high curvature that its speed cap makes crawl: a 2 m
    path with one 90-degree corner, from a heading 170 degrees off its first leg, took
    1170 s to drive and 42 s to check. With ``allow_spin`` the candidates also turn on the
    spot onto the first leg (from rest only: a moving reference cannot spin) and onto the
    final yaw, as a goal's spin-straight-spin does; the fastest one that passes is kept.
    From a moving reference they also brake to a stop at the first corner and turn on the
    spot there: a corner too near to slow down for to its blend's speed cap (0.47 m to
    stop from 0.5 m/s) may still be far enough to stop at.

    Parameters
    ----------
    kept : numpy.ndarray
        ``(n, 2)`` simplified points, the first the reference's position [m].
    yaw : float
        The reference's heading [rad].
    bend : tuple of float
        Its curvature and curvature rate [1/m, 1/m^2].
    end_yaw : float
        Heading on the last point, on the branch nearest ``yaw`` [rad].
    polyline : numpy.ndarray
        The path as given [m].
    limits : PlanningLimits
        The limits (``allow_spin``, ``path_tolerance``).
    at_rest : bool
        Whether the reference is at rest.

    Returns
    -------
    list of list
        The chains.

    """
    candidates = [_path_chain(kept, (yaw, bend), end_yaw, polyline, limits)]
    if not limits.allow_spin:
        return candidates
    steps = np.diff(kept, axis=0)
    headings = np.arctan2(steps[:, 1], steps[:, 0])
    corners = [k for k in range(1, len(kept) - 1)
               if abs(_wrap(headings[k] - headings[k - 1])) > 1e-9]
    if not at_rest and corners:
        candidates.append(_path_chain(kept, (yaw, bend), end_yaw, polyline, limits,
                                      stop_at={corners[0]}))
    starts = [([], yaw, bend)]
    if at_rest:
        turn = _wrap(headings[0] - yaw)
        starts.append(([_Spin(kept[0], yaw, turn)], yaw + turn, _STRAIGHT))
    for prefix, heading, start_bend in starts:
        # The heading along the last leg, continuous from the start: the join's turn onto
        # the first leg, then each corner's.
        last = heading + _wrap(headings[0] - heading) + sum(
            _wrap(b - a) for a, b in zip(headings[:-1], headings[1:]))
        chain = _path_chain(kept, (heading, start_bend), last, polyline, limits)
        if prefix:
            candidates.append(prefix + _path_chain(kept, (heading, start_bend), end_yaw,
                                                   polyline, limits))
        candidates.append(prefix + chain + [_Spin(kept[-1], last,
                                                  _wrap(end_yaw - last))])
    return candidates


def _spinning(sample):
    """Whether a reference sample turns on the spot (``v_d = 0``, ``w_d`` or its rate not)."""
    return (abs(sample.v_d) <= _REST_SPEED and abs(sample.v_d_dot) <= _REST_ACCELERATION
            and (abs(sample.w_d) > _REST_SPEED or abs(sample.w_d_dot) > _REST_ACCELERATION))


def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class PlannedReference:
    """
    The reference's timeline: hold the initial pose, then follow goals, paths and cancels.

    Every request takes the time at which it applies (non-decreasing from call to call) and
    replans from the timeline's own state then, so ``v_d``, ``v_d_dot`` and ``w_d`` are
    continuous at the switch. The timeline is a pure function of the calls made: the same calls
    give the same samples, offline and online. A refused request keeps the current plan.

    Parameters
    ----------
    initial_pose : sequence of float
        ``(x, y, yaw)`` held before the first goal [m, m, rad].
    limits : PlanningLimits
        Limits of every plan, and the torque a plan may need.
    gains : ofc_robot.controller.ControllerGains
        The law's gains: ``lambda1 max_speed + lambda2 < 1`` is required here (26).
    model : ofc_robot.model.RobotModel
        The robot, for the torque check (the inverse dynamics of ``ofc-check``).
    recovery : RecoverySettings, optional
        Recovery at rest (off by default).
    base : object, optional
        A reference with ``sample(t)`` (for example a
        :class:`ofc_robot.reference.VirtualRobot`) played from ``t = 0`` until the first
        request, in place of holding the initial pose; ``initial_pose`` is then ignored.

    Attributes
    ----------
    history : list
        The accepted requests, ``(t, kind, what)``; :meth:`replay` applies them to a fresh
        timeline, which then gives the same samples.

    """

    def __init__(self, initial_pose, limits, gains, model, recovery=None, base=None):
        self.initial_pose = require_finite_vector('initial_pose', initial_pose, 3)
        if not isinstance(limits, PlanningLimits):
            raise ValueError(f'limits must be PlanningLimits, got {limits!r}')
        self.limits = limits
        self.gains = gains
        gains.check_k_bound(limits.max_speed)
        self.model = model
        self.recovery = recovery or RecoverySettings()
        self.base = base
        self._plans = []  # _Plan, by start time
        self._last_time = 0.0
        self._last_refusal = ''
        # Accepted requests, (t, kind, what): enough to rebuild the timeline (replay).
        self.history = []

    # -- sampling -------------------------------------------------------------------------

    @property
    def v_d_max(self):
        """Return the bound on ``|v_d|`` of every plan [m/s] (the limits' max speed)."""
        return self.limits.max_speed

    def _plan_at(self, t):
        index = bisect.bisect_right([plan.start_time for plan in self._plans], t) - 1
        return self._plans[index] if index >= 0 else None

    def _state(self, t):
        """Return ``(ReferenceSample, (kappa, kappa_s))`` at ``t`` (:meth:`_Plan.state`)."""
        plan = self._plan_at(t)
        if plan is not None:
            return plan.state(t)
        if self.base is not None:
            sample = self.base.sample(t)
            if abs(sample.v_d) <= 1e-6:
                return sample, _STRAIGHT
            # w_d = kappa v_d and w_d_dot = kappa_s v_d |v_d| + kappa v_d_dot.
            kappa = sample.w_d / sample.v_d
            rate = (sample.w_d_dot - kappa * sample.v_d_dot) / (sample.v_d * abs(sample.v_d))
            return sample, (kappa, rate)
        x, y, yaw = self.initial_pose
        return ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0), _STRAIGHT

    def sample(self, t):
        """
        Everything that the law needs at ``t``, as :meth:`VirtualRobot.sample`.

        Parameters
        ----------
        t : float
            Time [s], >= 0.

        Returns
        -------
        ReferenceSample
            Pose (continuous yaw), velocities and derivatives.

        """
        t = require_finite('t', t)
        if t < 0.0:
            raise ValueError(f't must be >= 0, got {t!r}')
        return self._state(t)[0]

    def pose(self, t):
        """Return ``(x_d, y_d, phi_d)`` at ``t``."""
        sample = self.sample(t)
        return sample.x_d, sample.y_d, sample.phi_d

    def planned_path(self, t, step=0.05):
        """
        Return the positions of the plan running at ``t``, from its start to its end.

        Parameters
        ----------
        t : float
            Time [s].
        step : float
            Time between points [s].

        Returns
        -------
        numpy.ndarray
            ``(n, 3)``: x, y, yaw; one row (the held pose) when no plan runs.

        """
        plan = self._plan_at(t)
        if plan is None:
            return np.array([self.pose(t)])
        times = np.arange(plan.start_time, plan.end_time, require_positive('step', step))
        times = np.append(times, plan.end_time)
        return np.array([[s.x_d, s.y_d, s.phi_d] for s in (plan.state(u)[0] for u in times)])

    def status(self, t):
        """
        Return the :class:`PlanStatus` at ``t``.

        Parameters
        ----------
        t : float
            Time [s].

        Returns
        -------
        PlanStatus
            State, goal, time to arrival, slowdown and the last refusal.

        """
        plan = self._plan_at(t)
        if plan is None:
            return PlanStatus('idle', None, 0.0, 1.0, self._last_refusal)
        remaining = max(plan.end_time - t, 0.0)
        if plan.kind == 'cancel':
            state = 'cancelled'
        else:
            state = 'tracking' if remaining > 0.0 else 'arrived'
        return PlanStatus(state, plan.goal, remaining, plan.slowdown, self._last_refusal)

    # -- requests -------------------------------------------------------------------------

    def _refuse(self, reason):
        self._last_refusal = reason
        return PlanOutcome(False, reason)

    def _check_time(self, t):
        if not (isinstance(t, (int, float)) and math.isfinite(t)) or t < self._last_time:
            return (f'request time {t!r} must be finite and not before the last request '
                    f'({self._last_time!r} s)')
        return None

    def goal(self, t, pose):
        """
        Plan from the reference's state at ``t`` to rest on ``pose``.

        Parameters
        ----------
        t : float
            When the goal applies [s].
        pose : sequence of float
            ``(x, y, yaw)`` [m, m, rad].

        Returns
        -------
        PlanOutcome
            Accepted, or refused with the reason (the current plan then goes on).

        """
        return self._request(t, 'goal', pose)

    def follow(self, t, poses):
        """
        Plan from the reference's state at ``t`` along a path, ending at rest on its last pose.

        Parameters
        ----------
        t : float
            When the path applies [s].
        poses : sequence
            At least two points ``(x, y)`` or ``(x, y, yaw)``: only the last yaw is used (the
            heading to end on); without it the path ends along its last chord.

        Returns
        -------
        PlanOutcome
            Accepted, or refused with the reason.

        """
        return self._request(t, 'path', poses)

    def cancel(self, t):
        """
        Stop smoothly, within the limits, along the current plan from ``t``.

        Returns
        -------
        PlanOutcome
            Accepted (also when already at rest: the reference then holds where it is).

        """
        return self._request(t, 'cancel', None)

    def observe(self, t, pose):
        """
        Give the measured pose; replan back to the goal if the robot was displaced at rest.

        Only when recovery is enabled, the plan has arrived (not cancelled) and rested for
        ``settle_time``, and the pose is beyond a threshold of the goal. The new plan starts
        at the measured pose, at rest (the reference moves onto the robot, whose error is
        then zero), and the yaw stays on the reference's branch.

        Parameters
        ----------
        t : float
            Time of the measurement [s].
        pose : sequence of float
            Measured ``(x, y, yaw)``, yaw on the reference's branch [m, m, rad].

        Returns
        -------
        PlanOutcome or None
            The outcome of a recovery replan, or None when none was needed.

        """
        goal = self.recovery_goal(t, pose)
        if goal is None:
            return None
        x, y, yaw = (float(value) for value in pose)
        held = ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0)
        return self._request(t, 'recovery', goal, start=(held, _STRAIGHT), record=(x, y, yaw))

    def recovery_goal(self, t, pose):
        """
        Return the goal that :meth:`observe` would plan back to, without planning.

        A cheap test (no plan is computed), for a caller that plans elsewhere (the reference
        node plans in a worker thread, not in the callback of the pose).

        Parameters
        ----------
        t : float
            Time of the measurement [s].
        pose : sequence of float
            Measured ``(x, y, yaw)``, yaw on the reference's branch [m, m, rad].

        Returns
        -------
        tuple of float or None
            ``(x, y, yaw)`` of the goal, or None when no recovery is needed (recovery off,
            not at rest on a goal for ``settle_time``, within the thresholds, a pose that is
            not finite, or ``t`` before the last request).

        """
        if not self.recovery.enabled or self._check_time(t):
            return None
        plan = self._plan_at(t)
        if plan is None:
            goal = self._resting_base_pose(t)
            if goal is None:
                return None
        elif plan.kind == 'cancel' or t < plan.end_time + self.recovery.settle_time:
            return None
        else:
            goal = plan.goal
        try:
            x, y, yaw = require_finite_vector('pose', pose, 3)
        except ValueError:
            return None
        gx, gy, gyaw = goal
        if (math.hypot(x - gx, y - gy) <= self.recovery.position_threshold
                and abs(_wrap(yaw - gyaw)) <= self.recovery.yaw_threshold):
            return None
        return goal

    def replay(self, history):
        """
        Apply accepted requests again, in order, as :attr:`history` holds them.

        Parameters
        ----------
        history : sequence
            ``(t, kind, what)``: ``goal`` with its pose, ``path`` with its points, ``cancel``
            with None, ``recovery`` with the measured pose. A node that latches them can
            rebuild, after a respawn, the plan that was running; the result equals the
            timeline they came from.

        Returns
        -------
        list of PlanOutcome
            One per request.

        """
        actions = {'goal': self.goal, 'path': self.follow, 'recovery': self.observe,
                   'cancel': lambda t, _: self.cancel(t)}
        outcomes = []
        for t, kind, what in history:
            if kind not in actions:
                raise ValueError(f'unknown request kind {kind!r}; one of {sorted(actions)}')
            outcomes.append(actions[kind](t, what))
        return outcomes

    def _resting_base_pose(self, t):
        """Return the base reference's pose if it has rested since ``t - settle_time``."""
        if self.base is None:
            return None
        for time_ in (t - self.recovery.settle_time, t):
            sample = self.base.sample(max(time_, 0.0))
            if abs(sample.v_d) > _BASE_REST or abs(sample.w_d) > _BASE_REST:
                return None
        return sample.x_d, sample.y_d, sample.phi_d

    def _request(self, t, kind, target, start=None, record=None):
        wrong_time = self._check_time(t)
        if wrong_time:
            return self._refuse(f'{kind} refused: {wrong_time}')
        t = float(t)
        sample, bend = start or self._state(t)
        prelude, plan_time = None, t
        if start is None and kind != 'cancel' and _spinning(sample):
            # Mid-spin the heading's curvature is undefined (v_d = 0): finish turning first,
            # the soonest stop of the spin, and plan from where it rests.
            prelude = self._plan_stop(t, self.limits)
            plan_time = prelude.end_time
            sample, bend = prelude.state(plan_time)
        try:
            if kind in ('goal', 'recovery'):
                goal = self._checked_goal(target, sample)
            elif kind == 'path':
                points, goal = self._checked_path(target, sample)
        except ValueError as error:
            return self._refuse(f'{kind} refused: {error}')
        if kind == 'path' and self._moving_direction(sample) < 0:
            return self._refuse('path refused: the reference is driving backwards, and a path '
                                'is driven forwards; send it again once it stops (or cancel '
                                'first)')
        plan, reason, slowdown = None, '', 1.0
        for attempt in range(_SLOWDOWN_TRIES):
            limits = self.limits.time_scaled(slowdown) if slowdown < 1.0 else self.limits
            try:
                if kind in ('goal', 'recovery'):
                    plan = self._plan_goal(plan_time, sample, bend, goal, limits, kind)
                elif kind == 'path':
                    plan = self._plan_path(plan_time, sample, bend, points, goal, limits)
                else:
                    plan = self._plan_stop(t, limits)
            except _Unplannable as error:
                return self._refuse(f'{kind} refused: {error}')
            if plan is None:
                return self._refuse(f'{kind} refused: no plan within the limits from the '
                                    f'current state ({self._no_plan_hint(sample)})')
            plan.slowdown = slowdown
            reason = self._check_plan(plan)
            if reason is None:
                break
            if not reason.startswith('torque'):
                return self._refuse(f'{kind} refused: {reason}')
            slowdown *= _SLOWDOWN_STEP
        else:
            return self._refuse(f'{kind} refused: {reason} even slowed down to '
                                f'{slowdown / _SLOWDOWN_STEP:.3g} of the limits')
        end = plan.state(plan.end_time)[0]
        plan.goal = (float(end.x_d), float(end.y_d), float(end.phi_d))
        added = [plan]
        if prelude is not None:
            prelude.kind, prelude.goal, prelude.slowdown = plan.kind, plan.goal, plan.slowdown
            added.insert(0, prelude)
        self._plans = [p for p in self._plans if p.start_time < t] + added
        self._last_time = t
        self.history.append((t, kind, record if kind == 'recovery' else target))
        duration = plan.end_time - t
        text = f'{kind} to ({", ".join(f"{v:.4g}" for v in plan.goal)}) in {duration:.3f} s'
        if slowdown < 1.0:
            text += f', slowed to {slowdown:.3g} of the limits by the torque check'
        return PlanOutcome(True, text, duration, slowdown)

    def _checked_goal(self, pose, sample):
        x, y, yaw = require_finite_vector('goal', pose, 3)
        distance = math.hypot(x - sample.x_d, y - sample.y_d)
        if distance > self.limits.max_goal_distance:
            raise ValueError(f'goal is {distance:.3g} m away, beyond max_goal_distance = '
                             f'{self.limits.max_goal_distance:g} m')
        # The goal's yaw on the branch nearest the reference's, so that it turns the short way.
        yaw = sample.phi_d + _wrap(yaw - sample.phi_d)
        return (x, y, yaw)

    def _checked_path(self, poses, sample):
        try:
            rows = [list(map(float, p)) for p in poses]
        except (TypeError, ValueError):
            raise ValueError('path must be a sequence of (x, y) or (x, y, yaw)') from None
        if len(rows) < 2:
            raise ValueError(f'path needs at least two points, got {len(rows)}')
        if any(len(r) not in (2, 3) for r in rows):
            raise ValueError('each path point must be (x, y) or (x, y, yaw)')
        points = np.array([r[:2] for r in rows])
        end_yaw = rows[-1][2] if len(rows[-1]) == 3 else 0.0
        if not np.all(np.isfinite(points)) or not math.isfinite(end_yaw):
            raise ValueError('path has a non-finite coordinate')
        steps = np.hypot(*np.diff(points, axis=0).T)
        if np.any(steps < 1e-6):
            raise ValueError(f'path repeats a point (point {int(np.argmax(steps < 1e-6)) + 1}'
                             ' equals the one before it)')
        far = np.hypot(points[:, 0] - sample.x_d, points[:, 1] - sample.y_d)
        if far.max() > self.limits.max_goal_distance:
            raise ValueError(f'path point {int(np.argmax(far))} is {far.max():.3g} m away, '
                             f'beyond max_goal_distance = {self.limits.max_goal_distance:g} m')
        yaw = rows[-1][2] if len(rows[-1]) == 3 else math.atan2(*(points[-1] - points[-2])[::-1])
        goal = self._checked_goal((points[-1][0], points[-1][1], yaw), sample)
        return points, goal

    # -- planners -------------------------------------------------------------------------

    def _no_plan_hint(self, sample):
        """Return the likely reason why no chain of segments reaches a target from ``sample``."""
        if self._moving_direction(sample):
            return 'too fast to stop before the target?'
        if not self.limits.allow_spin:
            # From rest the candidates include turns on the spot only with allow_spin.
            return ('from rest, the target needs a turn on the spot or a turn tighter than '
                    'max_yaw_rate and max_lateral_acceleration allow, and planning.allow_spin is '
                    'false')
        return 'from rest: no chain of segments onto it could be timed within the limits'

    def _moving_direction(self, sample):
        if abs(sample.v_d) > _REST_SPEED:
            return 1 if sample.v_d > 0.0 else -1
        if abs(sample.v_d_dot) > _REST_ACCELERATION:
            return 1 if sample.v_d_dot > 0.0 else -1
        return 0

    def _plan_goal(self, t, sample, bend, goal, limits, kind):
        p0 = (sample.x_d, sample.y_d)
        yaw0 = sample.phi_d
        moving = self._moving_direction(sample)
        start = (abs(sample.v_d), moving * sample.v_d_dot if moving else 0.0,
                 moving * sample.v_d_ddot if moving else 0.0)
        both = [1, -1] if limits.allow_reverse else [1]
        if not moving:
            candidates = _goal_chains(p0, yaw0, _STRAIGHT, goal, both, both, True, limits)
            return self._best(t, candidates, yaw0, start, limits, goal, kind)
        candidates = _goal_chains(p0, yaw0, bend, goal, [moving], both, False, limits)
        # Or run on along the current turn, straightening out, far enough to slow down
        # within the limits, then go on as from rest there (stopping only if the rest
        # reverses or turns on the spot): a goal behind a moving reference is reached by
        # braking first, not by a tight turn at speed.
        settle = _settling_phase(*start, limits.kinematics(False))
        if settle is None:
            return self._best(t, candidates, yaw0, start, limits, goal, kind)
        braking = (_phase_distance(*start, settle[1], settle[0])
                   + _rest_phase(settle[1], 0.0, limits)[1])
        for factor in _LEAD_SCALES:
            distance = factor * braking + 0.05
            yaw1 = yaw0 + 0.5 * moving * bend[0] * distance
            middle = 0.5 * (yaw0 + yaw1)
            p1 = (p0[0] + moving * distance * math.cos(middle),
                  p0[1] + moving * distance * math.sin(middle))
            lead = _hermite(p0, yaw0, bend, p1, yaw1, moving, 1.0)
            candidates += [[lead] + chain for chain in
                           _goal_chains(p1, yaw1, _STRAIGHT, goal, both, both, True, limits)]
        return self._best(t, candidates, yaw0, start, limits, goal, kind)

    def _best(self, t, candidates, heading, start, limits, goal, kind):
        """
        Return the plan of the fastest chain that can be timed within its caps, or None.

        Raises
        ------
        _Unplannable
            If every chain that could be timed runs above a segment's cap.

        """
        best, over_caps = None, False
        for chain in candidates:
            chain = [segment for segment in chain if segment.length > 1e-9]
            if not _valid_chain(chain):
                continue
            timing = _time_chain(chain, start, limits)
            if timing is None:
                continue
            # A chain driven above a segment's cap (a moving start that cannot slow down
            # before a tight turn) breaks max_yaw_rate or max_lateral_acceleration: it was
            # ranked last and then accepted when nothing else could be timed.
            # Against the robot's own limits: a retry slowed for the torque check (``limits``
            # scaled) starts at the reference's speed, above the scaled caps but within these.
            if _exceeds_caps(chain, timing, self.limits):
                over_caps = True
                continue
            if best is None or timing.duration < best[0]:
                best = (timing.duration, chain, timing)
        if best is None:
            if over_caps:
                raise _Unplannable(
                    'the reference moves too fast to slow down for the first turn within '
                    'max_yaw_rate and max_lateral_acceleration (and to stop before it); send '
                    'it again once slower, or cancel first')
            return None
        _, chain, timing = best
        return _Plan(chain, heading, timing, t, 0.0, goal, kind)

    def _plan_path(self, t, sample, bend, points, goal, limits):
        moving = self._moving_direction(sample)
        start = (abs(sample.v_d), sample.v_d_dot if moving else 0.0,
                 sample.v_d_ddot if moving else 0.0)
        p0 = np.array([sample.x_d, sample.y_d])
        first = _joining_point(points, p0, sample.phi_d, limits.path_tolerance)
        polyline = np.vstack([p0, points[first:]])
        kept = polyline[_rdp(polyline, limits.path_tolerance)]
        return self._best(t, _path_candidates(kept, sample.phi_d, bend, goal[2], polyline,
                                              limits, at_rest=not moving),
                          sample.phi_d, start, limits, goal, 'path')

    def _plan_stop(self, t, limits):
        """
        Return the soonest stop within the limits along the plan running at ``t``.

        A stopping phase from the current progress, speed, acceleration and jerk; if it would
        run past the end of the current drive (a cusp or the goal comes first), the plan's own
        stop there, which is sooner.
        """
        plan = self._plan_at(t)
        sample, _ = self._state(t)
        here = (sample.x_d, sample.y_d, sample.phi_d)
        if plan is None or t >= plan.end_time or not plan.segments:
            return _Plan([], sample.phi_d, _Timing.rest(), t, 0.0, here, 'cancel')
        s, speed, acceleration, jerk = plan.progress(t)
        distance = plan.offset + s
        index, _ = plan._locate(distance)
        drive_end = [last for first, last in _drives(plan.segments) if first <= index < last][0]
        end_of_drive = plan.breaks[drive_end]
        kinematics = limits.kinematics(plan.segments[index].direction == 0)
        duration = _phase_duration(speed, acceleration, jerk, 0.0, *kinematics)
        if duration == 0.0:
            # Already at rest (a plan's first instant): the stop is to hold here.
            return _Plan([], sample.phi_d, _Timing.rest(), t, 0.0, here, 'cancel')
        if duration is None or distance + _phase_distance(
                speed, acceleration, jerk, 0.0, duration) > end_of_drive + 1e-9:
            # The plan's own stop at the end of this drive, on the plan's own timing.
            local = t - plan.start_time + plan.time_offset
            stop_time = _drive_end_time(plan.timing, end_of_drive - plan.offset)
            timing = plan.timing.until(stop_time)
            stop = _Plan(plan.segments, plan.start_heading, timing, t, plan.offset, None,
                         'cancel', time_offset=local)
        else:
            timing = _Timing([0.0, duration], [_velocity_phase(speed, acceleration, jerk, 0.0,
                                                               duration)])
            stop = _Plan(plan.segments, plan.start_heading, timing, t, distance, None,
                         'cancel')
        end = stop.state(stop.end_time)[0]
        stop.goal = (float(end.x_d), float(end.y_d), float(end.phi_d))
        return stop

    def _check_plan(self, plan):
        """Return None if the plan passes the torque, k and Assumption 1 checks, else why."""
        duration = plan.end_time - plan.start_time
        # Twice the plan: the last windows of Assumption 1's check see it at rest, as it is.
        times = np.arange(0.0, 2.0 * duration + PLAN_CHECK_STEP, PLAN_CHECK_STEP)
        rows = plan.samples(plan.start_time + times)
        # ReferenceSample order: x, y, phi, v, w, v_dot, v_ddot, w_dot.
        grid = conditions.ReferenceGrid(times, rows[:, 3], rows[:, 5], rows[:, 6], rows[:, 4],
                                        rows[:, 7], self.limits.max_speed)
        if not grid.finite:
            return f'the plan is not finite ({grid.error})'
        checks = [conditions.k_bound_condition(self.gains, float(np.abs(grid.v_d).max()))]
        # A stop is never refused for the reference's conditions (Remark 2's excitation
        # fails on a brief start that stops at once): standing still is always safe.
        if duration > 0.0 and plan.kind != 'cancel':
            checks += conditions.reference_conditions(grid, bounded_by_definition=True)
        failed = [c for c in checks if not c.passed]
        if failed:
            return f'{failed[0].name} fails: {failed[0].explanation}'
        torque = conditions.torque_condition(self.model, grid, self.limits.torque_limit)
        if not torque.passed:
            return f'torque: {torque.explanation}'
        return None


@dataclass(frozen=True)
class GoalSchedule:
    """
    Goals and a path applied at given times, as a scenario's ``profile.type: goals`` holds.

    Attributes
    ----------
    goals : tuple
        ``(time, (x, y, yaw))`` in time order.
    path : tuple or None
        ``(time, ((x, y), ...))``: a path followed from its time, or None.

    """

    goals: tuple = ()
    path: object = None

    @classmethod
    def from_profile(cls, spec):
        """
        Parse the fields of a ``goals`` profile.

        Parameters
        ----------
        spec : dict
            ``goals: {time, x, y, yaw}`` (equal-length lists), optional ``path: {time, x, y,
            yaw}`` (``time`` one number, ``yaw`` optional: the heading at its last point).
            The limits are the scenario's ``planning`` (parameters ``reference.planning.*``).

        Returns
        -------
        GoalSchedule
            The schedule.

        """
        allowed = {'type', 'goals', 'path'}
        unknown = sorted(set(spec) - allowed)
        if unknown:
            raise ValueError(f'profile goals: unknown field(s) {unknown}; allowed: '
                             f'{sorted(allowed - {"type"})}')
        goals = spec.get('goals') or {}
        if not isinstance(goals, dict) or set(goals) - {'time', 'x', 'y', 'yaw'}:
            raise ValueError('profile.goals must be a mapping of equal-length lists time, x, '
                             'y and yaw')
        columns = [list(goals.get(key) or []) for key in ('time', 'x', 'y', 'yaw')]
        if len({len(column) for column in columns}) != 1:
            raise ValueError('profile.goals: time, x, y and yaw must have the same length')
        entries = []
        for t, x, y, yaw in zip(*columns):
            t = _require_non_negative('profile.goals.time', t)
            entries.append((t, tuple(require_finite_vector('profile.goals', (x, y, yaw), 3))))
        path = spec.get('path')
        if path:
            if not isinstance(path, dict) or set(path) - {'time', 'x', 'y', 'yaw'}:
                raise ValueError('profile.path must be a mapping: time, x and y lists, '
                                 'optional yaw')
            xs, ys = list(path.get('x') or []), list(path.get('y') or [])
            if len(xs) != len(ys):
                raise ValueError('profile.path: x and y must have the same length')
            points = [(float(x), float(y)) for x, y in zip(xs, ys)]
            if 'yaw' in path and points:
                points[-1] = points[-1] + (float(path['yaw']),)
            path = (_require_non_negative('profile.path.time', path.get('time', 0.0)),
                    tuple(points))
        return cls(tuple(sorted(entries, key=lambda entry: entry[0])), path or None)

    def requests(self):
        """Return ``[(time, kind, target), ...]`` in time order (a path after a goal)."""
        items = [(t, 0, 'goal', pose) for t, pose in self.goals]
        if self.path is not None:
            items.append((self.path[0], 1, 'path', self.path[1]))
        return [(t, kind, target) for t, _, kind, target in sorted(items, key=lambda i: i[:2])]

    def timeline(self, initial_pose, limits, gains, model, recovery=None):
        """
        Return a :class:`ScheduledReference` that applies the requests at their times.

        Parameters
        ----------
        initial_pose : sequence of float
            Held until the first request [m, m, rad].
        limits : PlanningLimits
            The limits of every plan.
        gains : ofc_robot.controller.ControllerGains
            The law's gains.
        model : ofc_robot.model.RobotModel
            The robot, for the torque check.
        recovery : RecoverySettings, optional
            Recovery at rest.

        Returns
        -------
        ScheduledReference
            The timeline with its schedule.

        """
        return ScheduledReference(PlannedReference(initial_pose, limits, gains, model,
                                                   recovery), self.requests())


class ScheduledReference:
    """
    A :class:`PlannedReference` whose requests come from a schedule, each at its time.

    A request is applied when a sample or an observation at or after its time is asked for;
    since it replans from the timeline's state at its own time, the samples do not depend on
    when that happens. Refused requests are kept in :attr:`outcomes`, as accepted ones.

    Parameters
    ----------
    timeline : PlannedReference
        The timeline.
    requests : list
        ``(time, kind, target)`` in time order; kind ``goal``, ``path`` or ``cancel``.

    """

    def __init__(self, timeline, requests):
        self.timeline = timeline
        self._pending = list(requests)
        self.outcomes = []
        # As a VirtualRobot's, for code that reads them (the batch's reference bank).
        self.initial_pose = timeline.initial_pose
        self.profile = ScheduledProfile(self)

    @property
    def v_d_max(self):
        """Return the timeline's bound on ``|v_d|`` [m/s]."""
        return self.timeline.v_d_max

    def _apply_until(self, t):
        while self._pending and self._pending[0][0] <= t:
            when, kind, target = self._pending.pop(0)
            if kind == 'goal':
                outcome = self.timeline.goal(when, target)
            elif kind == 'path':
                outcome = self.timeline.follow(when, target)
            else:
                outcome = self.timeline.cancel(when)
            self.outcomes.append((when, kind, outcome))

    def sample(self, t):
        """Return :meth:`PlannedReference.sample` after the requests due by ``t``."""
        self._apply_until(t)
        return self.timeline.sample(t)

    def pose(self, t):
        """Return :meth:`PlannedReference.pose` after the requests due by ``t``."""
        self._apply_until(t)
        return self.timeline.pose(t)

    def observe(self, t, pose):
        """Return :meth:`PlannedReference.observe` after the requests due by ``t``."""
        self._apply_until(t)
        outcome = self.timeline.observe(t, pose)
        if outcome is not None:
            self.outcomes.append((t, 'recovery', outcome))
        return outcome

    def recovery_goal(self, t, pose):
        """Return :meth:`PlannedReference.recovery_goal` after the requests due by ``t``."""
        self._apply_until(t)
        return self.timeline.recovery_goal(t, pose)

    def status(self, t):
        """Return :meth:`PlannedReference.status` after the requests due by ``t``."""
        self._apply_until(t)
        return self.timeline.status(t)


class ScheduledProfile:
    """
    The velocities of a :class:`ScheduledReference`, as a ``VelocityProfile`` for the checks.

    Parameters
    ----------
    reference : ScheduledReference
        The timeline with its schedule.

    """

    # Every plan is finite and ends at rest (v_d = w_d = 0 and their derivatives), and a
    # schedule holds finitely many: Assumption 1's bounds hold by construction.
    bounded_by_definition = True

    def __init__(self, reference):
        self.reference = reference
        self.v_d_max = reference.v_d_max

    def evaluate(self, t):
        """Return ``(v_d, v_d_dot, v_d_ddot, w_d, w_d_dot)`` at ``t``."""
        s = self.reference.sample(t)
        return (s.v_d, s.v_d_dot, s.v_d_ddot, s.w_d, s.w_d_dot)

    def pose(self, t, initial_pose):
        """Return the timeline's pose; ``initial_pose`` is ignored (it has its own)."""
        return self.reference.pose(t)
