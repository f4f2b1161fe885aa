"""
Adaptation of the observer (12) and the torque (22) to the wheel damping and a torque bias.

Model (1) with the disturbance of a slope or of Coulomb friction (:mod:`ofc_robot.disturbance`)
is, with a constant torque bias ``beta`` per wheel standing for what does not depend on the
speed, ``M omega_dot = tau + beta - C omega - D omega = tau - C omega + Y(omega) theta`` with
``theta = (d11, d22, beta_1, beta_2)`` and the regressor ``Y(omega) = [[-omega_1, 0, 1, 0],
[0, -omega_2, 0, 1]]``. The extension runs the observer (12) with the estimate ``theta_hat``
in place of the model's ``D`` and with ``tau + beta_hat`` as its torque, and updates

    theta_hat_dot = Proj(Gamma Y(omega_hat)^T M^-1 J(eta)^T P01 eta~ / (1 + |eta~|^2 / e0^2)),

``eta~ = eta - eta_hat`` the observer's innovation and ``Proj`` the box of physical bounds. The
innovation is the only output error there is: ``M^-1 J^T P01 eta~`` is what
``(Q M^-1)^T P02 K02 eta~`` reduces to with the gain (13) (docs/derivations.md, section 16).
The normalisation by ``e0`` keeps the large innovation of the observer's start-up from
driving the estimates. The torque (22) then cancels the estimated terms: ``tau = M B tau_c -
M N_c omega_hat w_hat + D_hat omega_hat - beta_hat``.

Methods (``ADAPTATION_METHODS``):

- ``off`` (the default): the paper's observer and law, bit for bit;
- ``regressor``: the law above, with ``d11``, ``d22`` and both biases;
- ``disturbance-observer``: the biases only (``D`` stays the model's), an extended-state
  observer of one lumped torque disturbance per wheel, which absorbs the damping error as a
  speed-dependent bias.

For a batch of runs (one entry per run, arrays of shape ``(n,)``): :func:`updated_estimate`
(with :func:`adaptation_rate` and :func:`project`) takes ``xp=numpy``; the observer (12)
and the torque (22) take ``D_hat`` through a model whose ``params.d11`` and ``params.d22`` are
arrays
(:func:`ofc_robot.observer.derivative_from_terms` and :func:`ofc_robot.controller.control_law`
read only these of ``D``), with ``tau + beta_hat`` as the observer's torque and ``beta_hat``
taken off the law's torque, as :meth:`AdaptiveExtension.advance` and
:meth:`AdaptiveExtension.held_torque` do for one run.

Discretisation: over each sample period the observer runs with ``theta_hat`` held, then
``theta_hat`` takes one explicit Euler step on the innovation at the period's end and is
clipped to the box (for a diagonal ``Gamma`` the exact projection of that step).

ROS parameters: ``adaptation.*`` of the ``/**`` section, one value that the observer and the
controller both read (``method``, ``damping_rate``, ``bias_rate``, ``innovation_scale``,
``damping_min``, ``damping_max``, ``bias_max`` and ``start_delay``, the fields of
:class:`AdaptationSettings`); names, defaults, units and ranges in the schema
(:mod:`ofc_robot.parameters`).
"""

from dataclasses import dataclass, fields, replace
import math
from typing import NamedTuple

from ofc_robot.model import checked_keys, require_finite, require_positive, RobotModel
from ofc_robot.observer import pose_terms, wheel_estimate
from ofc_robot.parameters import ADAPTATION_METHODS, default
from ofc_robot.sampled import advance_observer, DEFAULT_SAMPLING_SCHEME, held_torque

# Order of theta_hat.
ESTIMATE_NAMES = ('d11', 'd22', 'bias_1', 'bias_2')


@dataclass(frozen=True)
class AdaptationSettings:
    """
    Settings of the adaptation extension (off by default).

    Attributes
    ----------
    method : str
        One of ``ADAPTATION_METHODS``.
    damping_rate : float
        Adaptation gain of ``d11`` and ``d22`` [N m s^2 kg / rad], >= 0: ``d_hat_j`` moves at
        ``-damping_rate w g_j omega_hat_j`` [N m s / s], with ``g = M^-1 J^T P01 eta~``
        [1/kg] and ``w`` the normalisation (unitless).
    bias_rate : float
        Adaptation gain of the torque biases [N m kg / s], >= 0: ``bias_j`` moves at
        ``bias_rate w g_j`` [N m / s].
    innovation_scale : float
        ``e0`` of the normalisation [m], > 0: innovations well above it adapt at the rate of
        ``e0``.
    damping_min, damping_max : float
        Bounds of ``d11`` and ``d22`` [N m s], ``0 < min <= max``.
    bias_max : float
        Bound of ``|bias_j|`` [N m], >= 0.
    start_delay : float
        Time from the first pose before the estimates move [s], >= 0: the observer's own
        start-up transient (its initial estimate is not the robot's state) is an innovation
        that no parameter explains.

    """

    method: str = default('adaptation.method')
    damping_rate: float = default('adaptation.damping_rate')
    bias_rate: float = default('adaptation.bias_rate')
    innovation_scale: float = default('adaptation.innovation_scale')
    damping_min: float = default('adaptation.damping_min')
    damping_max: float = default('adaptation.damping_max')
    bias_max: float = default('adaptation.bias_max')
    start_delay: float = default('adaptation.start_delay')

    def __post_init__(self):
        """Validate every field, naming the one that is wrong."""
        if self.method not in ADAPTATION_METHODS:
            raise ValueError(f'adaptation.method must be one of {ADAPTATION_METHODS}, '
                             f'got {self.method!r}')
        for name in ('damping_rate', 'bias_rate', 'bias_max', 'start_delay'):
            value = require_finite(f'adaptation.{name}', getattr(self, name))
            if value < 0.0:
                raise ValueError(f'adaptation.{name} must be >= 0, got {value!r}')
            object.__setattr__(self, name, value)
        for name in ('innovation_scale', 'damping_min', 'damping_max'):
            object.__setattr__(self, name, require_positive(f'adaptation.{name}',
                                                            getattr(self, name)))
        if self.damping_min > self.damping_max:
            raise ValueError(f'adaptation.damping_min ({self.damping_min!r}) must be <= '
                             f'adaptation.damping_max ({self.damping_max!r})')

    @classmethod
    def from_mapping(cls, mapping):
        """Build the settings from the ``adaptation`` mapping, rejecting unknown keys."""
        return cls(**checked_keys(cls, mapping, 'adaptation'))

    @property
    def enabled(self):
        """Whether the extension runs."""
        return self.method != 'off'

    def as_dict(self):
        """Return the fields as plain data."""
        return {item.name: getattr(self, item.name) for item in fields(self)}

    def bounds(self):
        """Return ``(low, high)`` of each entry of ``theta_hat``, in ``ESTIMATE_NAMES`` order."""
        damping = (self.damping_min, self.damping_max)
        bias = (-self.bias_max, self.bias_max)
        return (damping, damping, bias, bias)


class AdaptedObserver(NamedTuple):
    """The observer's model with ``D = diag(d11_hat, d22_hat)``, and its gains."""

    model: RobotModel
    gains: object


@dataclass(frozen=True)
class AdaptiveExtension:
    """
    The extension for one observer (its model is the nominal robot) and one set of settings.

    Attributes
    ----------
    observer : PassiveObserver
        The paper's observer, with the nominal model.
    settings : AdaptationSettings
        The settings; ``settings.enabled`` must be true.

    """

    observer: object
    settings: AdaptationSettings

    def __post_init__(self):
        """Refuse settings that switch it off, and a model outside the bounds."""
        if not self.settings.enabled:
            raise ValueError('AdaptiveExtension needs adaptation.method other than off')
        p = self.observer.model.params
        low, high = self.settings.damping_min, self.settings.damping_max
        for name in ('d11', 'd22'):
            if not low <= getattr(p, name) <= high:
                raise ValueError(f'robot.{name} = {getattr(p, name)!r} is outside '
                                 f'[adaptation.damping_min, adaptation.damping_max] = '
                                 f'[{low!r}, {high!r}]: the model must lie within the bounds')

    def initial_estimate(self):
        """Return ``theta_hat(0)``: the model's damping and no bias, within the bounds."""
        p = self.observer.model.params
        return self.project((p.d11, p.d22, 0.0, 0.0))

    def project(self, theta):
        """Return ``theta`` clipped to :meth:`AdaptationSettings.bounds`."""
        return project(theta, self.settings.bounds())

    def adapted_observer(self, theta):
        """Return the observer with the estimated damping ``theta[0:2]``."""
        model = self.observer.model
        params = replace(model.params, d11=theta[0], d22=theta[1])
        return AdaptedObserver(RobotModel(params), self.observer.gains)

    @staticmethod
    def shifted(torques, theta):
        """Return the torque schedule with the estimated bias added: what the observer sees."""
        return [(start, (tau[0] + theta[2], tau[1] + theta[3])) for start, tau in torques]

    def update(self, theta, x_hat, eta, dt):
        """Return ``theta_hat`` after one projected Euler step of ``dt`` [s]."""
        return updated_estimate(self.observer, self.settings, theta, x_hat, eta, dt)

    def advance(self, x_hat, theta, start, end, torques, method='rk4-foh', origin_ns=0):
        """
        Advance the observer between two poses with ``theta_hat`` held, then update it.

        Parameters
        ----------
        x_hat : sequence of float
            Observer state at ``start``.
        theta : tuple of float
            ``theta_hat`` at ``start``.
        start, end : (int, tuple of float)
            ``(stamp_ns, eta)`` at both ends (:func:`ofc_robot.sampled.advance_observer`).
        torques : sequence of (int, tuple of float)
            The torques sent (without the bias).
        method : str
            Observer discretisation.
        origin_ns : int
            Stamp of the first pose [ns]: ``theta_hat`` stays until ``origin_ns +
            start_delay``.

        Returns
        -------
        tuple
            ``(x_hat, theta_hat)`` at ``end``.

        """
        estimate = advance_observer(x_hat, start, end, self.shifted(torques, theta),
                                    self.adapted_observer(theta), method)
        if end[0] - origin_ns < self.settings.start_delay * 1e9:
            return estimate, tuple(theta)
        return estimate, self.update(theta, estimate, end[1], (end[0] - start[0]) / 1e9)

    def held_torque(self, theta, start_ns, step_ns, poses, x_hat, torques, reference, gains,
                    scheme=DEFAULT_SAMPLING_SCHEME, time_origin_ns=0):
        """
        Return :func:`ofc_robot.sampled.held_torque` with the estimates, the bias compensated.

        The prediction and the law run on the adapted model with the bias added to every
        torque sent; the torque to send is the law's minus ``beta_hat``.

        Parameters
        ----------
        theta : tuple of float
            ``theta_hat`` at the newest stamp.
        start_ns, step_ns, poses, x_hat, torques, reference, gains, scheme, time_origin_ns
            As :func:`ofc_robot.sampled.held_torque`.

        Returns
        -------
        HeldTorque
            The torque to send and the predicted state it came from.

        """
        result = held_torque(start_ns, step_ns, poses, x_hat, self.shifted(torques, theta),
                             reference, gains, self.adapted_observer(theta), scheme,
                             time_origin_ns=time_origin_ns)
        output = result.output._replace(tau_1=result.output.tau_1 - theta[2],
                                        tau_2=result.output.tau_2 - theta[3])
        return result._replace(output=output)


def project(theta, bounds, xp=math):
    """
    Return ``theta`` clipped to its box: the projection of the update law.

    Parameters
    ----------
    theta : sequence
        ``theta_hat`` in ``ESTIMATE_NAMES`` order: floats, or arrays of one shape (one entry
        per run).
    bounds : sequence of (float, float)
        ``(low, high)`` of each entry (:meth:`AdaptationSettings.bounds`).
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        The clipped entries.

    """
    if xp is math:
        return tuple(min(max(value, low), high) for value, (low, high) in zip(theta, bounds))
    return tuple(xp.clip(value, low, high) for value, (low, high) in zip(theta, bounds))


def updated_estimate(observer, settings, theta, x_hat, eta, dt, xp=math):
    """
    Return ``theta_hat`` after one projected Euler step of the update law.

    The step of :meth:`AdaptiveExtension.update` and of the batch simulator: ``theta + dt
    theta_dot`` (:func:`adaptation_rate`), clipped to the bounds (:func:`project`).

    Parameters
    ----------
    observer : PassiveObserver
        The paper's observer (nominal model and gains).
    settings : AdaptationSettings
        The gains and bounds.
    theta : sequence
        ``theta_hat`` before the step, in ``ESTIMATE_NAMES`` order (floats, or arrays).
    x_hat, eta : sequence
        Observer state and measured pose at the end of the step.
    dt : float
        The step [s].
    xp : module
        ``math`` for floats, ``numpy`` for arrays (one entry per run).

    Returns
    -------
    tuple
        ``theta_hat`` after the step.

    """
    rate = adaptation_rate(observer, settings, x_hat, eta, xp)
    return project(tuple(value + dt * change for value, change in zip(theta, rate)),
                   settings.bounds(), xp)


def adaptation_rate(observer, settings, x_hat, eta, xp=math):
    """
    Return ``theta_hat_dot`` of the update law before the projection.

    ``Y(omega_hat)^T M^-1 J(eta)^T P01 eta~``, scaled by the gains and the normalisation
    ``1 / (1 + |eta~|^2 / e0^2)``. Nothing here depends on ``theta_hat``: ``J``, ``Q`` and
    ``M`` do not involve ``D``, so the nominal observer serves every estimate.

    Parameters
    ----------
    observer : PassiveObserver
        The paper's observer (nominal model and gains).
    settings : AdaptationSettings
        Method, gains and normalisation.
    x_hat : sequence
        Observer state at the time of ``eta``: floats, or arrays of one shape (n,) (one
        entry per run, broadcasting).
    eta : sequence
        Measured pose [m, m, rad], continuous yaw, floats or arrays as ``x_hat``.
    xp : module
        ``math`` for floats, ``numpy`` for arrays.

    Returns
    -------
    tuple
        The rate of each entry of ``ESTIMATE_NAMES`` [N m s / s, N m s / s, N m / s, N m / s].

    """
    model = observer.model
    p = model.params
    terms = pose_terms(observer, eta, xp)
    omega_1, omega_2 = wheel_estimate(*terms[5:9], x_hat)
    e_x, e_y, e_phi = eta[0] - x_hat[0], eta[1] - x_hat[1], eta[2] - x_hat[2]
    # J^T P01 eta~, then M^-1 of it: the innovation as a wheel acceleration.
    planar = terms[13] * e_x + terms[14] * e_y
    turning = observer.gains.p01[2] * e_phi / p.b
    j_1, j_2 = 0.5 * p.r * (planar + turning), 0.5 * p.r * (planar - turning)
    g_1 = model.n11 * j_1 + model.n12 * j_2
    g_2 = model.n12 * j_1 + model.n11 * j_2
    weight = 1.0 / (1.0 + (e_x * e_x + e_y * e_y + e_phi * e_phi)
                    / settings.innovation_scale ** 2)
    damping = settings.damping_rate * weight if settings.method == 'regressor' else 0.0
    bias = settings.bias_rate * weight
    return (-damping * omega_1 * g_1, -damping * omega_2 * g_2, bias * g_1, bias * g_2)


def make_extension(observer, settings):
    """Return the :class:`AdaptiveExtension`, or None when ``settings`` switch it off."""
    return AdaptiveExtension(observer, settings) if settings.enabled else None


def check_estimate(theta):
    """Raise ``ValueError`` unless ``theta`` has four finite entries."""
    for name, value in zip(ESTIMATE_NAMES, theta):
        if not math.isfinite(value):
            raise ValueError(f'adaptation estimate {name} is not finite ({value!r})')
    return tuple(theta)


# -- the estimates on the wire (the observer node's ``adaptation`` topic) ---------------------
# A std_msgs/Float64MultiArray: theta_hat, its lower and upper bounds, and the stamp of the pose
# it belongs to.
REPORT_LABELS = (ESTIMATE_NAMES + tuple(f'{name}_min' for name in ESTIMATE_NAMES)
                 + tuple(f'{name}_max' for name in ESTIMATE_NAMES)
                 + ('stamp_sec', 'stamp_nanosec'))


def report_values(stamp_ns, theta, settings):
    """
    Return the values of one report: ``theta_hat``, its bounds and the stamp, as floats.

    Parameters
    ----------
    stamp_ns : int
        Stamp of the pose at which ``theta_hat`` holds [ns].
    theta : sequence of float
        ``theta_hat`` (``ESTIMATE_NAMES``).
    settings : AdaptationSettings
        Its bounds.

    Returns
    -------
    list of float
        In ``REPORT_LABELS`` order.

    """
    bounds = settings.bounds()
    return ([float(value) for value in check_estimate(theta)]
            + [float(low) for low, _ in bounds] + [float(high) for _, high in bounds]
            + [float(value) for value in divmod(int(stamp_ns), 1_000_000_000)])


def read_report(values, settings):
    """
    Return ``(stamp_ns, theta_hat)`` of a report, checked against the receiver's bounds.

    Parameters
    ----------
    values : sequence of float
        A report (:func:`report_values`).
    settings : AdaptationSettings
        The receiver's settings: the report's bounds must be its own (both nodes run one
        extension).

    Returns
    -------
    tuple
        ``(stamp_ns, theta_hat)``.

    Raises
    ------
    ValueError
        A report of the wrong length, with a non-finite or out-of-bounds estimate, or with
        other bounds than ``settings``.

    """
    values = list(values)
    if len(values) != len(REPORT_LABELS):
        raise ValueError(f'adaptation report of {len(values)} values, expected '
                         f'{len(REPORT_LABELS)} ({",".join(REPORT_LABELS)})')
    count = len(ESTIMATE_NAMES)
    theta = check_estimate(values[:count])
    bounds = tuple(zip(values[count:2 * count], values[2 * count:3 * count]))
    if bounds != settings.bounds():
        raise ValueError(f'adaptation report with bounds {bounds}, this node runs '
                         f'{settings.bounds()}: adaptation.* differ between the nodes')
    if project(theta, bounds) != theta:
        raise ValueError(f'adaptation estimate {theta} outside its bounds {bounds}')
    seconds, nanoseconds = values[-2:]
    return int(seconds) * 1_000_000_000 + int(nanoseconds), theta


class EstimateHistory:
    """
    The newest ``theta_hat`` by pose stamp, as the controller node receives them.

    Parameters
    ----------
    initial : tuple of float
        ``theta_hat`` before any report (:meth:`AdaptiveExtension.initial_estimate`).
    size : int
        Reports kept.

    """

    def __init__(self, initial, size=64):
        self.initial = tuple(initial)
        self.size = size
        self.reports = []  # (stamp_ns, theta), sorted by stamp

    def add(self, stamp_ns, theta):
        """Keep one report (a repeated stamp replaces the one before)."""
        self.reports = [item for item in self.reports if item[0] != stamp_ns]
        self.reports.append((stamp_ns, tuple(theta)))
        self.reports.sort()
        del self.reports[:-self.size]

    def at(self, stamp_ns):
        """
        Return ``(theta_hat, exact)`` for the pose at ``stamp_ns``.

        ``theta_hat`` is the report of that stamp when it has come (``exact`` true), else the
        newest one before it, else the initial estimate.
        """
        before = [item for item in self.reports if item[0] <= stamp_ns]
        if not before:
            return self.initial, False
        return before[-1][1], before[-1][0] == stamp_ns
