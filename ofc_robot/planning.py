"""
Goals and paths planned into references that the law tracks (issue #17).

The law (22)-(30) tracks a moving reference well and regulates a fixed pose slowly, so a goal
becomes a trajectory of the virtual robot (2) that starts at the reference's state and ends at
rest on the goal; the law only ever tracks.

A plan is a chain of quintic Hermite segments (position, tangent and curvature given at both
ends, so the chain is curvature-continuous, G2, and the curvature is continuous in arc length
inside each segment). Consecutive segments of opposite travel direction meet at a cusp, where
the reference stops (``v_d = 0``) with its heading continuous. Each run of one direction (a
*drive*) is timed by piecewise quintic velocity profiles in time, so that ``v_d`` is C2 (its
jerk ``v_d_ddot`` is continuous and bounded) and ends with ``v_d = v_d_dot = v_d_ddot = 0``.

Written here rather than taken from a library, and why:

- Timing: ``ruckig`` is time-optimal with a jerk limit but its jerk is piecewise constant, so
  ``v_d`` would be only C1 (``v_d_ddot`` jumps, and the law feeds ``v_d_ddot`` into the
  torque); the quintic phases give a C2 ``v_d`` in closed form.
- Geometry: scipy's splines cannot impose a start curvature (needed so that ``w_d`` is
  continuous at a replan) and an end heading at once; a quintic Hermite segment does it in
  closed form. scipy serves for the arc length (Gauss-Legendre nodes) and the time pieces
  (:class:`scipy.interpolate.PPoly`).

:class:`PlannedReference` is the timeline shared by ``ofc-sim`` and the reference node: it
holds the initial pose, takes goals, paths and cancels at given times, replans from its own
state at that time, and is a pure function of the calls made.
"""

import bisect
from dataclasses import dataclass, field, fields
import math
from typing import NamedTuple

import numpy as np
from ofc_robot import conditions
from ofc_robot.controller import ReferenceSample
from ofc_robot.model import require_finite, require_finite_vector, require_positive
from ofc_robot.parameters import default, profile_default
from scipy.interpolate import PPoly

# Peak of h' and h'' of the quintic smoothstep h(u) = 10 u^3 - 15 u^4 + 6 u^5: a rest-to-rest
# velocity change dv over T has peak acceleration 1.875 dv / T and peak jerk 10/sqrt(3) dv / T^2.
_SMOOTHSTEP_SLOPE = 1.875
_SMOOTHSTEP_CURVE = 10.0 / math.sqrt(3.0)
# Below these the reference is at rest [m/s, m/s^2].
_REST_SPEED = 1e-9
_REST_ACCELERATION = 1e-9
# A base reference (a profile played before the first request) rests below this [m/s, rad/s].
_BASE_REST = 1e-6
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

STATES = ('idle', 'tracking', 'arrived', 'cancelled')


def _require_non_negative(name, value):
    value = require_finite(name, value)
    if value < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return value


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
    allow_reverse : bool
        Whether a plan may drive backwards (``v_d < 0``) where that is shorter.
    max_goal_distance : float
        Goals and path points further than this from the reference are refused [m].
    path_tolerance : float
        A path's points are simplified (Ramer-Douglas-Peucker) to within this [m] before
        they are smoothed: a grid planner's 5 cm staircase becomes its diagonal.

    """

    max_speed: float = profile_default('goals', 'limits.max_speed')
    max_acceleration: float = profile_default('goals', 'limits.max_acceleration')
    max_jerk: float = profile_default('goals', 'limits.max_jerk')
    max_yaw_rate: float = profile_default('goals', 'limits.max_yaw_rate')
    max_lateral_acceleration: float = profile_default('goals',
                                                      'limits.max_lateral_acceleration')
    allow_reverse: bool = profile_default('goals', 'limits.allow_reverse')
    max_goal_distance: float = profile_default('goals', 'limits.max_goal_distance')
    path_tolerance: float = profile_default('goals', 'limits.path_tolerance')

    def __post_init__(self):
        """Validate: every limit finite and > 0, ``allow_reverse`` a bool."""
        for item in fields(self):
            if item.name == 'allow_reverse':
                if not isinstance(self.allow_reverse, bool):
                    raise ValueError('allow_reverse must be true or false, got '
                                     f'{self.allow_reverse!r}')
                continue
            object.__setattr__(self, item.name, require_positive(item.name,
                                                                 getattr(self, item.name)))

    @classmethod
    def from_mapping(cls, mapping):
        """Build limits from a mapping of some of the fields (YAML), naming unknown keys."""
        mapping = dict(mapping or {})
        known = {item.name for item in fields(cls)}
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ValueError(f'unknown planning limit(s) {unknown}; allowed: {sorted(known)}')
        return cls(**mapping)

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
        return PlanningLimits(
            self.max_speed * factor, self.max_acceleration * factor ** 2,
            self.max_jerk * factor ** 3, self.max_yaw_rate * factor,
            self.max_lateral_acceleration * factor ** 2, self.allow_reverse,
            self.max_goal_distance, self.path_tolerance)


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

    """

    enabled: bool = default('recovery.enabled')
    position_threshold: float = default('recovery.position_threshold')
    yaw_threshold: float = default('recovery.yaw_threshold')
    settle_time: float = default('recovery.settle_time')

    def __post_init__(self):
        """Validate the thresholds (> 0) and the settle time (>= 0)."""
        if not isinstance(self.enabled, bool):
            raise ValueError(f'recovery.enabled must be true or false, got {self.enabled!r}')
        for name in ('position_threshold', 'yaw_threshold'):
            object.__setattr__(self, name, require_positive(f'recovery.{name}',
                                                            getattr(self, name)))
        object.__setattr__(self, 'settle_time',
                           _require_non_negative('recovery.settle_time', self.settle_time))

    @classmethod
    def from_mapping(cls, mapping):
        """Build settings from a mapping of some of the fields (YAML), naming unknown keys."""
        mapping = dict(mapping or {})
        known = {item.name for item in fields(cls)}
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ValueError(f'unknown recovery field(s) {unknown}; allowed: {sorted(known)}')
        return cls(**mapping)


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


class _Segment:
    """
    A quintic Hermite curve ``P(u)``, ``u`` in ``[0, 1]``, driven in one direction.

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

    """

    def __init__(self, start, end, travel_start, travel_end, curvature_start, curvature_end,
                 length_start, length_end, direction):
        p0, p1 = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        t0 = np.array([math.cos(travel_start), math.sin(travel_start)])
        t1 = np.array([math.cos(travel_end), math.sin(travel_end)])
        n0, n1 = np.array([-t0[1], t0[0]]), np.array([-t1[1], t1[0]])
        d0, d1 = length_start * t0, length_end * t1
        dd0 = length_start ** 2 * curvature_start * n0
        dd1 = length_end ** 2 * curvature_end * n1
        c0, c1, c2 = p0, d0, 0.5 * dd0
        r0, r1, r2 = p1 - (c0 + c1 + c2), d1 - (c1 + 2.0 * c2), dd1 - 2.0 * c2
        c3 = 10.0 * r0 - 4.0 * r1 + 0.5 * r2
        c4 = -15.0 * r0 + 7.0 * r1 - r2
        c5 = 6.0 * r0 - 3.0 * r1 + 0.5 * r2
        self.coefficients = np.array([c0, c1, c2, c3, c4, c5])  # (6, 2), P = sum c_i u^i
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
        d, dd, _ = self._derivatives(grid)
        self._table_u = grid
        self._table_angle = np.unwrap(np.arctan2(d[..., 1], d[..., 0]))
        self.min_speed = float(np.hypot(d[..., 0], d[..., 1]).min())
        # A geometric cusp (P' passing through zero on a straight line) shows as a jump of
        # the tangent's angle between table points, not as a large tabulated curvature.
        self.largest_turn_step = float(np.abs(np.diff(self._table_angle)).max())
        self.max_curvature = float(np.abs(self._curvature(d, dd)).max())
        # Plain floats for the per-sample path: numpy's overhead dominates on scalars.
        self._columns = tuple(tuple(float(v) for v in self.coefficients[:, axis])
                              for axis in (0, 1))
        self._edge_list = [float(v) for v in edges]
        self._cumulative_list = [float(v) for v in self._cumulative]
        self._angle_list = [float(v) for v in self._table_angle]
        self._gauss = tuple(zip(_GAUSS_NODES.tolist(), _GAUSS_WEIGHTS.tolist()))

    def _derivatives(self, u):
        """Return ``P'(u)``, ``P''(u)`` and ``P'''(u)`` (arrays of shape u.shape + (2,))."""
        c = self.coefficients
        u = np.asarray(u, dtype=float)[..., None]
        d = c[1] + u * (2 * c[2] + u * (3 * c[3] + u * (4 * c[4] + u * 5 * c[5])))
        dd = 2 * c[2] + u * (6 * c[3] + u * (12 * c[4] + u * 20 * c[5]))
        ddd = 6 * c[3] + u * (24 * c[4] + u * 60 * c[5])
        return d, dd, ddd

    def _speed(self, u):
        d = self._derivatives(u)[0]
        return np.hypot(d[..., 0], d[..., 1])

    @staticmethod
    def _curvature(d, dd):
        cross = d[..., 0] * dd[..., 1] - d[..., 1] * dd[..., 0]
        return cross / np.hypot(d[..., 0], d[..., 1]) ** 3

    def _scalar_derivatives(self, u):
        """Return the first three derivatives of ``P`` at one ``u`` as tuples (fast path)."""
        out = []
        for c in self._columns:
            d = c[1] + u * (2 * c[2] + u * (3 * c[3] + u * (4 * c[4] + u * 5 * c[5])))
            dd = 2 * c[2] + u * (6 * c[3] + u * (12 * c[4] + u * 20 * c[5]))
            ddd = 6 * c[3] + u * (24 * c[4] + u * 60 * c[5])
            out.append((d, dd, ddd))
        (dx, ddx, dddx), (dy, ddy, dddy) = out
        return (dx, dy), (ddx, ddy), (dddx, dddy)

    def _scalar_speed(self, u):
        cx, cy = self._columns
        dx = cx[1] + u * (2 * cx[2] + u * (3 * cx[3] + u * (4 * cx[4] + u * 5 * cx[5])))
        dy = cy[1] + u * (2 * cy[2] + u * (3 * cy[3] + u * (4 * cy[4] + u * 5 * cy[5])))
        return math.hypot(dx, dy)

    def position(self, u):
        """Return ``P(u)`` as ``(x, y)``."""
        return tuple(c[0] + u * (c[1] + u * (c[2] + u * (c[3] + u * (c[4] + u * c[5]))))
                     for c in self._columns)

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


def _phase_duration(v0, a0, j0, v1, speed_cap, acceleration, jerk):
    """
    Return the shortest duration of a velocity phase within the limits [s], or None.

    From rest-like ends (``a0 = j0 = 0``) in closed form; otherwise searched on a geometric
    grid and refined by bisection, with the grid check at 99 % of the limits so that the
    peaks between grid points stay within them.
    """
    change = abs(v1 - v0)
    if a0 == 0.0 and j0 == 0.0:
        if change == 0.0:
            return 0.0
        return max(_SMOOTHSTEP_SLOPE * change / acceleration,
                   math.sqrt(_SMOOTHSTEP_CURVE * change / jerk))
    # The start may already exceed a limit (a plan slowed down mid-motion): allow it.
    acceleration = max(acceleration, abs(a0)) * 0.99
    jerk = max(jerk, abs(j0)) * 0.99
    speed_cap = max(speed_cap, v0)

    def feasible(duration):
        return _phase_feasible(_velocity_phase(v0, a0, j0, v1, duration), duration,
                               speed_cap, acceleration, jerk)

    duration, previous = 1e-3, None
    while duration < 1e4:
        if feasible(duration):
            break
        previous, duration = duration, duration * 1.25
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
        self.duration = float(breaks[-1])
        if self.duration <= 0.0:
            self.total = 0.0
            return
        coefficients = np.array([piece[::-1] for piece in pieces]).T
        speed = PPoly(coefficients, np.asarray(breaks, dtype=float), extrapolate=False)
        self.distance = speed.antiderivative()
        self.speed = speed
        self.acceleration = speed.derivative()
        self.jerk = speed.derivative(2)
        self.total = float(self.distance(self.duration))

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


def _drive_pieces(length, start, speed_cap, limits):
    """
    Return the velocity pieces ``[(duration, coefficients), ...]`` of one drive, or None.

    The drive runs ``length`` metres from ``start = (v0, a0, j0)`` (in the direction of travel,
    ``v0 >= 0``) to rest: a phase to the cruise speed, a cruise, a phase to rest.
    """
    v0, a0, j0 = start
    acceleration, jerk = limits.max_acceleration, limits.max_jerk
    if length <= 0.0:
        return None if (v0 > 0.0 or a0 != 0.0) else []

    def phases(cruise):
        first = _phase_duration(v0, a0, j0, cruise, speed_cap, acceleration, jerk)
        last = _phase_duration(cruise, 0.0, 0.0, 0.0, speed_cap, acceleration, jerk)
        if first is None:
            return None
        used = (_phase_distance(v0, a0, j0, cruise, first)
                + _phase_distance(cruise, 0.0, 0.0, 0.0, last))
        return first, last, used

    cruise = speed_cap
    found = phases(cruise)
    if found is None or found[2] > length:
        if v0 == 0.0 and a0 == 0.0 and j0 == 0.0:
            # Rest to rest: the distance T(v) v is increasing in v, solved in closed form.
            cruise = min(speed_cap, math.sqrt(length * acceleration / _SMOOTHSTEP_SLOPE),
                         (length / math.sqrt(_SMOOTHSTEP_CURVE / jerk)) ** (2.0 / 3.0))
            found = phases(cruise)
        else:
            low, high = 0.0, speed_cap
            best = None
            for _ in range(40):
                middle = 0.5 * (low + high)
                trial = phases(middle)
                if trial is not None and trial[2] <= length:
                    best, low = (middle, trial), middle
                else:
                    high = middle
            if best is None:
                return None
            cruise, found = best
    first, last, used = found
    pieces = []
    if first > 0.0:
        pieces.append((first, _velocity_phase(v0, a0, j0, cruise, first)))
    rest = max(length - used, 0.0)
    if cruise > 0.0 and rest > 0.0:
        pieces.append((rest / cruise, np.array([cruise, 0.0, 0.0, 0.0, 0.0, 0.0])))
    if last > 0.0:
        pieces.append((last, _velocity_phase(cruise, 0.0, 0.0, 0.0, last)))
    return pieces


def _speed_cap(max_curvature, limits):
    """Return the cruise speed that keeps ``kappa v^2`` and ``kappa v`` within the limits."""
    cap = limits.max_speed
    # 1 % above the tabulated peak: the curvature between the table's points.
    max_curvature *= 1.01
    if max_curvature > 0.0:
        cap = min(cap, math.sqrt(limits.max_lateral_acceleration / max_curvature),
                  limits.max_yaw_rate / max_curvature)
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
                 slowdown=1.0):
        self.segments = segments
        self.start_heading = start_heading
        self.timing = timing
        self.start_time = start_time
        self.offset = offset
        self.goal = goal
        self.kind = kind
        self.slowdown = slowdown
        self.breaks = np.concatenate(([0.0], np.cumsum([s.length for s in segments])))
        # Yaw offsets so that the yaw is continuous from segment to segment.
        self._yaw_offsets = []
        heading = start_heading
        for segment in segments:
            angle = segment._table_angle[0] + (math.pi if segment.direction < 0 else 0.0)
            self._yaw_offsets.append(heading - angle)
            heading = segment._table_angle[-1] + (math.pi if segment.direction < 0 else 0.0) \
                + self._yaw_offsets[-1]

    @property
    def end_time(self):
        """Return when the plan comes to rest [s]."""
        return self.start_time + self.timing.duration

    def _locate(self, s):
        index = int(np.searchsorted(self.breaks, s, side='right')) - 1
        index = min(max(index, 0), len(self.segments) - 1)
        return index, min(max(s - self.breaks[index], 0.0), self.segments[index].length)

    def state(self, t):
        """
        Return the reference at ``t`` and the curvature of its heading.

        Returns
        -------
        tuple
            ``(ReferenceSample, kappa, s_dddot)``: ``w_d = kappa v_d``.

        """
        if not self.segments:
            x, y, yaw = self.goal
            return ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0
        s, speed, acceleration, jerk = self.timing.state(t - self.start_time)
        index, local = self._locate(self.offset + s)
        segment = self.segments[index]
        x, y, angle, curvature, curvature_rate = segment.geometry(local)
        direction = segment.direction
        yaw = angle + (math.pi if direction < 0 else 0.0) + self._yaw_offsets[index]
        # Heading curvature: w_d = d phi / dt = curvature * ds/dt = (direction curvature) v_d.
        kappa = direction * curvature
        v = direction * speed
        v_dot = direction * acceleration
        w = kappa * v
        w_dot = curvature_rate * speed * speed + curvature * acceleration
        sample = ReferenceSample(x, y, yaw, v, w, v_dot, direction * jerk, w_dot)
        return sample, kappa


def _drives(segments):
    """Split a chain into runs of one direction: ``[(first, last + 1), ...]``."""
    runs, first = [], 0
    for index in range(1, len(segments) + 1):
        if index == len(segments) or segments[index].direction != segments[first].direction:
            runs.append((first, index))
            first = index
    return runs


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
        cap = _speed_cap(max(s.max_curvature for s in part), limits)
        drive = _drive_pieces(sum(s.length for s in part),
                              start if number == 0 else (0.0, 0.0, 0.0), cap, limits)
        if drive is None:
            return None
        for duration, coefficients in drive:
            breaks.append(breaks[-1] + duration)
            pieces.append(coefficients)
    if not pieces:
        return _Timing.rest()
    return _Timing(breaks, pieces)


def _hermite(start, start_heading, start_curvature, end, end_heading, direction, scale_0,
             scale_1=None):
    """Return a segment from a pose to a pose, the tangents ``scale`` chords long."""
    chord = math.hypot(end[0] - start[0], end[1] - start[1])
    flip = math.pi if direction < 0 else 0.0
    scale_1 = scale_0 if scale_1 is None else scale_1
    return _Segment(start, end, start_heading + flip, end_heading + flip,
                    direction * start_curvature, 0.0, max(scale_0 * chord, 1e-6),
                    max(scale_1 * chord, 1e-6), direction)


def _straight(start, end, heading, direction):
    """Return a straight segment along ``heading`` from ``start`` to ``end``."""
    length = math.hypot(end[0] - start[0], end[1] - start[1])
    flip = math.pi if direction < 0 else 0.0
    return _Segment(start, end, heading + flip, heading + flip, 0.0, 0.0, length, length,
                    direction)


def _valid_chain(segments):
    """Whether no segment has a geometric cusp (``|P'| = 0``)."""
    return all(segment.length == 0.0 or (segment.min_speed > 1e-3 * segment.length
                                         and segment.largest_turn_step < 0.2)
               for segment in segments)


def _rdp(points, tolerance):
    """Return the indices kept by Ramer-Douglas-Peucker simplification of a polyline."""
    keep = {0, len(points) - 1}
    stack = [(0, len(points) - 1)]
    while stack:
        first, last = stack.pop()
        if last <= first + 1:
            continue
        a, b = points[first], points[last]
        chord = b - a
        norm = math.hypot(*chord)
        inner = points[first + 1:last] - a
        if norm == 0.0:
            distances = np.hypot(inner[:, 0], inner[:, 1])
        else:
            distances = np.abs(chord[0] * inner[:, 1] - chord[1] * inner[:, 0]) / norm
        worst = int(np.argmax(distances))
        if distances[worst] > tolerance:
            middle = first + 1 + worst
            keep.add(middle)
            stack += [(first, middle), (middle, last)]
    return sorted(keep)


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
        Kinematic limits of every plan.
    gains : ofc_robot.controller.ControllerGains
        The law's gains: ``lambda1 max_speed + lambda2 < 1`` is required here (26).
    model : ofc_robot.model.RobotModel
        The robot, for the torque check (the inverse dynamics of ``ofc-check``).
    torque_limit : float
        Per-wheel torque limit [N m]; a plan that needs more is slowed down.
    recovery : RecoverySettings, optional
        Recovery at rest (off by default).
    base : object, optional
        A reference with ``sample(t)`` (for example a
        :class:`ofc_robot.reference.VirtualRobot`) played from ``t = 0`` until the first
        request, in place of holding the initial pose; ``initial_pose`` is then ignored.

    """

    def __init__(self, initial_pose, limits, gains, model, torque_limit, recovery=None,
                 base=None):
        self.initial_pose = require_finite_vector('initial_pose', initial_pose, 3)
        if not isinstance(limits, PlanningLimits):
            raise ValueError(f'limits must be PlanningLimits, got {limits!r}')
        self.limits = limits
        self.gains = gains
        gains.check_k_bound(limits.max_speed)
        self.model = model
        self.torque_limit = require_positive('torque_limit', torque_limit)
        self.recovery = recovery or RecoverySettings()
        self.base = base
        self._plans = []  # _Plan, by start time
        self._last_time = 0.0
        self._last_refusal = ''
        self._rest_since = None

    # -- sampling -------------------------------------------------------------------------

    @property
    def v_d_max(self):
        """Return the bound on ``|v_d|`` of every plan [m/s] (the limits' max speed)."""
        return self.limits.max_speed

    def _plan_at(self, t):
        index = bisect.bisect_right([plan.start_time for plan in self._plans], t) - 1
        return self._plans[index] if index >= 0 else None

    def _state(self, t):
        """Return ``(ReferenceSample, kappa)`` at ``t``."""
        plan = self._plan_at(t)
        if plan is not None:
            return plan.state(t)
        if self.base is not None:
            sample = self.base.sample(t)
            kappa = sample.w_d / sample.v_d if abs(sample.v_d) > 1e-6 else 0.0
            return sample, kappa
        x, y, yaw = self.initial_pose
        return ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0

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
        held = ReferenceSample(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 0.0)
        return self._request(t, 'recovery', goal, start=(held, 0.0))

    def _resting_base_pose(self, t):
        """Return the base reference's pose if it has rested since ``t - settle_time``."""
        if self.base is None:
            return None
        for time_ in (t - self.recovery.settle_time, t):
            sample = self.base.sample(max(time_, 0.0))
            if abs(sample.v_d) > _BASE_REST or abs(sample.w_d) > _BASE_REST:
                return None
        return sample.x_d, sample.y_d, sample.phi_d

    def _request(self, t, kind, target, start=None):
        wrong_time = self._check_time(t)
        if wrong_time:
            return self._refuse(f'{kind} refused: {wrong_time}')
        t = float(t)
        sample, kappa = start or self._state(t)
        try:
            if kind in ('goal', 'recovery'):
                goal = self._checked_goal(target, sample)
            elif kind == 'path':
                points, goal = self._checked_path(target, sample)
        except ValueError as error:
            return self._refuse(f'{kind} refused: {error}')
        plan, reason, slowdown = None, '', 1.0
        for attempt in range(_SLOWDOWN_TRIES):
            limits = self.limits.time_scaled(slowdown) if slowdown < 1.0 else self.limits
            if kind in ('goal', 'recovery'):
                plan = self._plan_goal(t, sample, kappa, goal, limits, kind)
            elif kind == 'path':
                plan = self._plan_path(t, sample, kappa, points, goal, limits)
            else:
                plan = self._plan_stop(t, limits)
            if plan is None:
                return self._refuse(f'{kind} refused: no plan within the limits from the '
                                    'current state (too fast to stop before the target?)')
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
        self._plans = [p for p in self._plans if p.start_time < t] + [plan]
        self._last_time = t
        text = f'{kind} to ({", ".join(f"{v:.4g}" for v in plan.goal)}) in ' \
               f'{plan.timing.duration:.3f} s'
        if slowdown < 1.0:
            text += f', slowed to {slowdown:.3g} of the limits by the torque check'
        return PlanOutcome(True, text, plan.timing.duration, slowdown)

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
        if not np.all(np.isfinite(points)) or (len(rows[-1]) == 3
                                                and not math.isfinite(rows[-1][2])):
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

    def _moving_direction(self, sample):
        if abs(sample.v_d) > _REST_SPEED:
            return 1 if sample.v_d > 0.0 else -1
        if abs(sample.v_d_dot) > _REST_ACCELERATION:
            return 1 if sample.v_d_dot > 0.0 else -1
        return 0

    def _plan_goal(self, t, sample, kappa, goal, limits, kind):
        p0 = (sample.x_d, sample.y_d)
        yaw0 = sample.phi_d
        pg, yawg = (goal[0], goal[1]), goal[2]
        moving = self._moving_direction(sample)
        start = (abs(sample.v_d), moving * sample.v_d_dot if moving else 0.0,
                 moving * sample.v_d_ddot if moving else 0.0)
        directions = [moving] if moving else ([1, -1] if limits.allow_reverse else [1])
        last_directions = [1, -1] if limits.allow_reverse else [1]
        chord = math.hypot(pg[0] - p0[0], pg[1] - p0[1])
        candidates = []
        if chord < 1e-9 and abs(_wrap(yawg - yaw0)) < 1e-9 and not moving:
            candidates.append([])
        for d in directions:
            for scale in _TANGENT_SCALES:
                candidates.append([_hermite(p0, yaw0, kappa, pg, yawg, d, scale)])
            # A via point on the goal's heading line: drive there, then straight onto the
            # goal, forwards or backwards (a cusp when the directions differ).
            for via_scale in _VIA_SCALES:
                for last in last_directions:
                    distance = max(via_scale * chord, 0.3)
                    via = (pg[0] - last * distance * math.cos(yawg),
                           pg[1] - last * distance * math.sin(yawg))
                    for scale in (0.8, 1.3):
                        candidates.append([_hermite(p0, yaw0, kappa, via, yawg, d, scale),
                                           _straight(via, pg, yawg, last)])
            if not moving:
                # A via point on the start's heading line: straight there, then to the goal.
                for via_scale in _VIA_SCALES:
                    distance = max(via_scale * chord, 0.3)
                    via = (p0[0] + d * distance * math.cos(yaw0),
                           p0[1] + d * distance * math.sin(yaw0))
                    for last in last_directions:
                        for scale in (0.8, 1.3):
                            candidates.append([_straight(p0, via, yaw0, d),
                                               _hermite(via, yaw0, 0.0, pg, yawg, last,
                                                        scale)])
        return self._best(t, candidates, sample.phi_d, start, limits, goal, kind)

    def _best(self, t, candidates, heading, start, limits, goal, kind):
        best = None
        for chain in candidates:
            chain = [segment for segment in chain if segment.length > 1e-9]
            if not _valid_chain(chain):
                continue
            timing = _time_chain(chain, start, limits)
            if timing is None:
                continue
            if best is None or timing.duration < best[1].duration - 1e-9:
                best = (chain, timing)
        if best is None:
            return None
        chain, timing = best
        return _Plan(chain, heading, timing, t, 0.0, goal, kind)

    def _plan_path(self, t, sample, kappa, points, goal, limits):
        moving = self._moving_direction(sample)
        if moving < 0:
            return None
        start = (abs(sample.v_d), sample.v_d_dot if moving else 0.0,
                 sample.v_d_ddot if moving else 0.0)
        p0 = np.array([sample.x_d, sample.y_d])
        # Drop the path's leading points within a tolerance of the reference (a planner's path
        # starts at the robot), then simplify the rest.
        near = np.hypot(*(points - p0).T) <= limits.path_tolerance
        first = int(np.argmin(near)) if not near.all() else len(points) - 1
        polyline = np.vstack([p0, points[first:]])
        kept = polyline[_rdp(polyline, limits.path_tolerance)]
        headings = [sample.phi_d]
        for index in range(1, len(kept) - 1):
            before = kept[index] - kept[index - 1]
            after = kept[index + 1] - kept[index]
            mean = (before / np.hypot(*before) + after / np.hypot(*after))
            headings.append(math.atan2(mean[1], mean[0]))
        headings.append(goal[2])
        for index in range(1, len(headings)):
            headings[index] = headings[index - 1] + _wrap(headings[index] - headings[index - 1])
        candidates = []
        for scale in (0.6, 0.8, 1.0):
            chain = []
            for index in range(len(kept) - 1):
                chain.append(_hermite(kept[index], headings[index],
                                      kappa if index == 0 else 0.0, kept[index + 1],
                                      headings[index + 1], 1, scale))
            candidates.append(chain)
        return self._best(t, candidates, sample.phi_d, start, limits, goal, 'path')

    def _plan_stop(self, t, limits):
        plan = self._plan_at(t)
        sample, _ = self._state(t)
        here = (sample.x_d, sample.y_d, sample.phi_d)
        if plan is None or t >= plan.end_time or not plan.segments:
            return _Plan([], sample.phi_d, _Timing.rest(), t, 0.0, here, 'cancel')
        s, speed, acceleration, jerk = plan.timing.state(t - plan.start_time)
        distance = plan.offset + s
        index, _ = plan._locate(distance)
        end_of_drive = plan.breaks[[last for first, last in _drives(plan.segments)
                                    if first <= index < last][0]]
        duration = _phase_duration(speed, acceleration, jerk, 0.0, limits.max_speed,
                                   limits.max_acceleration, limits.max_jerk)
        if duration is None or distance + _phase_distance(
                speed, acceleration, jerk, 0.0, duration) > end_of_drive + 1e-9:
            # No shorter stop within the limits: the plan's own stop at the end of this drive
            # is the soonest, and the request is refused (the plan goes on to it).
            return None
        timing = _Timing([0.0, duration], [_velocity_phase(speed, acceleration, jerk, 0.0,
                                                           duration)])
        stop = _Plan(plan.segments, plan.start_heading, timing, t, distance, None, 'cancel')
        end = stop.state(t + duration)[0]
        stop.goal = (end.x_d, end.y_d, end.phi_d)
        return stop

    def _check_plan(self, plan):
        """Return None if the plan passes the torque, k and Assumption 1 checks, else why."""
        duration = plan.timing.duration
        times = np.arange(0.0, 2.0 * duration + PLAN_CHECK_STEP, PLAN_CHECK_STEP)
        rows = np.array([plan.state(plan.start_time + u)[0] for u in times])
        # ReferenceSample order: x, y, phi, v, w, v_dot, v_ddot, w_dot.
        grid = conditions.ReferenceGrid(times, rows[:, 3], rows[:, 5], rows[:, 6], rows[:, 4],
                                        rows[:, 7], self.limits.max_speed)
        if not grid.finite:
            return f'the plan is not finite ({grid.error})'
        checks = [conditions.k_bound_condition(self.gains, float(np.abs(grid.v_d).max()))]
        if duration > 0.0:
            checks += conditions.reference_conditions(grid)
        failed = [c for c in checks if not c.passed]
        if failed:
            return f'{failed[0].name} fails: {failed[0].explanation}'
        torque = conditions.torque_condition(self.model, grid, self.torque_limit)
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
    limits : PlanningLimits
        The planning limits.
    torque_limit : float
        Per-wheel torque limit of the torque check [N m].

    """

    goals: tuple = ()
    path: object = None
    limits: PlanningLimits = field(default_factory=PlanningLimits)
    torque_limit: float = profile_default('goals', 'torque_limit')

    @classmethod
    def from_profile(cls, spec):
        """
        Parse the fields of a ``goals`` profile.

        Parameters
        ----------
        spec : dict
            ``goals: {time, x, y, yaw}`` (equal-length lists), optional ``path: {time, x, y,
            yaw}`` (``time`` one number, ``yaw`` optional: the heading at its last point),
            ``limits`` (fields of :class:`PlanningLimits`) and ``torque_limit`` [N m].

        Returns
        -------
        GoalSchedule
            The schedule.

        """
        allowed = {'type', 'goals', 'path', 'limits', 'torque_limit'}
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
        torque_limit = spec.get('torque_limit', profile_default('goals', 'torque_limit'))
        return cls(tuple(sorted(entries, key=lambda entry: entry[0])), path or None,
                   PlanningLimits.from_mapping(spec.get('limits')),
                   require_positive('profile.torque_limit', torque_limit))

    def requests(self):
        """Return ``[(time, kind, target), ...]`` in time order (a path after a goal)."""
        items = [(t, 0, 'goal', pose) for t, pose in self.goals]
        if self.path is not None:
            items.append((self.path[0], 1, 'path', self.path[1]))
        return [(t, kind, target) for t, _, kind, target in sorted(items, key=lambda i: i[:2])]

    def timeline(self, initial_pose, gains, model, recovery=None):
        """Return a :class:`ScheduledReference` that applies the requests at their times."""
        return ScheduledReference(PlannedReference(initial_pose, self.limits, gains, model,
                                                   self.torque_limit, recovery),
                                  self.requests())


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

    # Every plan is checked within the limits and ends at rest (Assumption 1 holds on it).
    bounded_by_definition = True

    def __init__(self, reference):
        self.reference = reference
        self.v_d_max = reference.v_d_max

    def evaluate(self, t):
        """Return ``(v_d, v_d_dot, v_d_ddot, w_d, w_d_dot)`` at ``t``."""
        s = self.reference.sample(t)
        return (s.v_d, s.v_d_dot, s.v_d_ddot, s.w_d, s.w_d_dot)

    def pose(self, t, initial_pose):
        """Return the timeline's pose (it has its own initial pose)."""
        return self.reference.pose(t)
