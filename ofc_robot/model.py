"""
Robot model (1) of Do, Jiang and Pan (2004): a two-wheel differential-drive robot.

The state is ``(eta, omega)`` with ``eta = (x, y, phi)`` and ``omega = (omega_1, omega_2)`` the
wheel angular velocities. Wheel 1 is the **right** wheel and wheel 2 the **left** one: with
``phi_dot = r (omega_1 - omega_2) / (2 b)`` a faster right wheel turns the robot
counter-clockwise (REP 103). ``b`` is half the distance between the wheels. The inputs are the
wheel torques ``tau = (tau_1, tau_2)`` [N m].
"""

from dataclasses import dataclass, field, fields
import math

import numpy as np
from ofc_robot.compiled import flat_function
from ofc_robot.parameters import default


def require_finite(name, value):
    """
    Raise ``ValueError`` naming ``name`` unless ``value`` is a finite real number.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    value : float
        Value to check.

    Returns
    -------
    float
        ``value`` converted to float.

    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a real number, got {value!r}') from None
    if not math.isfinite(number):
        raise ValueError(f'{name} must be finite, got {number!r}')
    return number


def require_positive(name, value):
    """
    Raise ``ValueError`` naming ``name`` unless ``value`` is finite and strictly positive.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    value : float
        Value to check.

    Returns
    -------
    float
        ``value`` converted to float.

    """
    number = require_finite(name, value)
    if number <= 0.0:
        raise ValueError(f'{name} must be > 0, got {number!r}')
    return number


def require_finite_vector(name, values, size):
    """
    Return ``values`` as a tuple of ``size`` finite floats, or raise ``ValueError``.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    values : sequence of float
        Values to check.
    size : int
        Required length.

    Returns
    -------
    tuple of float
        The checked values.

    """
    try:
        items = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a sequence of {size} real numbers, '
                         f'got {values!r}') from None
    if len(items) != size:
        raise ValueError(f'{name} must have {size} elements, got {len(items)}')
    for index, item in enumerate(items):
        if not math.isfinite(item):
            raise ValueError(f'{name}[{index}] must be finite, got {item!r}')
    return tuple(items)


@dataclass(frozen=True)
class RobotParameters:
    """
    Physical parameters of model (1); the defaults are those of Section V (from Fierro-Lewis).

    Attributes
    ----------
    r : float
        Wheel radius [m].
    b : float
        Half the distance between the two wheels [m].
    a : float
        Distance from the wheel axle midpoint to the centre of mass, forward [m].
    m_c : float
        Mass of the body without wheels [kg].
    m_w : float
        Mass of one wheel with its motor [kg].
    I_c : float
        Moment of inertia of the body about the vertical axis through the centre of mass
        [kg m^2].
    I_w : float
        Moment of inertia of a wheel with its motor about the wheel axis [kg m^2].
    I_m : float
        Moment of inertia of a wheel with its motor about a wheel diameter [kg m^2].
    d11 : float
        Viscous damping of wheel 1 [N m s].
    d22 : float
        Viscous damping of wheel 2 [N m s].

    """

    r: float = default('robot.r')
    b: float = default('robot.b')
    a: float = default('robot.a')
    m_c: float = default('robot.m_c')
    m_w: float = default('robot.m_w')
    I_c: float = default('robot.I_c')
    I_w: float = default('robot.I_w')
    I_m: float = default('robot.I_m')
    d11: float = default('robot.d11')
    d22: float = default('robot.d22')

    def __post_init__(self):
        """Validate every field: all finite; lengths, masses, inertias and damping positive."""
        for item in fields(self):
            value = require_finite(item.name, getattr(self, item.name))
            object.__setattr__(self, item.name, value)
        for name in ('r', 'b', 'm_c', 'm_w', 'I_c', 'I_w', 'd11', 'd22'):
            require_positive(name, getattr(self, name))
        if self.I_m < 0.0:
            raise ValueError(f'I_m must be >= 0, got {self.I_m!r}')

    @classmethod
    def from_mapping(cls, mapping):
        """
        Build parameters from a mapping, rejecting unknown keys by name.

        Parameters
        ----------
        mapping : dict
            Field names to values; missing fields take the Section V defaults.

        Returns
        -------
        RobotParameters
            The validated parameters.

        """
        return cls(**checked_keys(cls, mapping, 'robot'))


def checked_keys(dataclass_type, mapping, section):
    """
    Return ``mapping`` as a dict after checking that every key names a field of the dataclass.

    Parameters
    ----------
    dataclass_type : type
        The dataclass whose fields are allowed.
    mapping : dict or None
        Mapping to check.
    section : str
        Name of the section, used in the error message.

    Returns
    -------
    dict
        A copy of the mapping.

    """
    if mapping is None:
        return {}
    if not isinstance(mapping, dict):
        raise ValueError(f'{section} must be a mapping, got {type(mapping).__name__}')
    allowed = [item.name for item in fields(dataclass_type) if item.init]
    unknown = sorted(set(mapping) - set(allowed))
    if unknown:
        raise ValueError(f'unknown {section} field(s) {unknown}; allowed: {allowed}')
    return dict(mapping)


@dataclass(frozen=True)
class RobotModel:
    """
    Derived quantities of model (1) for one set of parameters.

    Attributes
    ----------
    params : RobotParameters
        The physical parameters.
    m, I : float
        Total mass [kg] and total inertia about the vertical axis [kg m^2].
    m11, m12 : float
        Entries of the wheel-space inertia matrix ``M`` [kg m^2].
    c : float
        Coriolis coefficient of ``C(eta_dot)`` [kg m^2].
    n11, n12 : float
        Entries of ``M^-1 = [[n11, n12], [n12, n11]]`` [1/(kg m^2)].
    delta : float
        ``sqrt(n11^2 - n12^2)`` [1/(kg m^2)].
    q_rate : float
        ``c * delta``, the rate [1/rad] at which ``Q(eta)`` of (10) rotates with the yaw.

    """

    params: RobotParameters = field(default_factory=RobotParameters)
    m: float = field(init=False)
    I: float = field(init=False)
    m11: float = field(init=False)
    m12: float = field(init=False)
    c: float = field(init=False)
    n11: float = field(init=False)
    n12: float = field(init=False)
    delta: float = field(init=False)
    q_rate: float = field(init=False)

    def __post_init__(self):
        """Compute the derived quantities of (1) and (9)."""
        p = self.params
        m = p.m_c + 2.0 * p.m_w
        inertia = p.m_c * p.a ** 2 + 2.0 * p.m_w * p.b ** 2 + p.I_c + 2.0 * p.I_m
        scale = 0.25 * p.r ** 2 / p.b ** 2
        m11 = scale * (m * p.b ** 2 + inertia) + p.I_w
        m12 = scale * (m * p.b ** 2 - inertia)
        determinant = m11 ** 2 - m12 ** 2
        n11 = m11 / determinant
        n12 = -m12 / determinant
        delta = math.sqrt(n11 ** 2 - n12 ** 2)
        c = 0.5 * p.r ** 2 * p.m_c * p.a / p.b
        values = {'m': m, 'I': inertia, 'm11': m11, 'm12': m12, 'c': c, 'n11': n11,
                  'n12': n12, 'delta': delta, 'q_rate': c * delta}
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def M(self):
        """Inertia matrix ``M`` of (1) [kg m^2]."""
        return np.array([[self.m11, self.m12], [self.m12, self.m11]])

    @property
    def M_inv(self):
        """Inverse inertia matrix ``M^-1`` [1/(kg m^2)]."""
        return np.array([[self.n11, self.n12], [self.n12, self.n11]])

    @property
    def D(self):
        """Damping matrix ``D`` of (1) [N m s]."""
        return np.diag([self.params.d11, self.params.d22])

    @property
    def B(self):
        """Map of (18) from body velocities ``(v, w)`` to wheel speeds ``omega``."""
        p = self.params
        return np.array([[1.0, p.b], [1.0, -p.b]]) / p.r

    @property
    def N_c(self):
        """Matrix ``N_c`` of (21) [1/(kg m^2) * kg m^2 = 1]."""
        return self.c * np.array([[self.n12, -self.n11], [self.n11, -self.n12]])

    def C(self, phi_dot):
        """
        Return the Coriolis matrix of (1) for a yaw rate.

        Parameters
        ----------
        phi_dot : float
            Yaw rate [rad/s].

        Returns
        -------
        numpy.ndarray
            The 2x2 matrix [N m s].

        """
        return self.c * phi_dot * np.array([[0.0, 1.0], [-1.0, 0.0]])

    def J(self, phi):
        """
        Return the kinematic matrix of (1), ``eta_dot = J omega``.

        Parameters
        ----------
        phi : float
            Yaw [rad].

        Returns
        -------
        numpy.ndarray
            The 3x2 matrix [m].

        """
        p = self.params
        half_r = 0.5 * p.r
        return half_r * np.array([[math.cos(phi), math.cos(phi)],
                                  [math.sin(phi), math.sin(phi)],
                                  [1.0 / p.b, -1.0 / p.b]])

    def wheel_to_body(self, omega_1, omega_2):
        """
        Convert wheel speeds to body velocities, (18) inverted.

        Parameters
        ----------
        omega_1 : float
            Right wheel angular velocity [rad/s].
        omega_2 : float
            Left wheel angular velocity [rad/s].

        Returns
        -------
        tuple of float
            Linear velocity ``v`` [m/s] and yaw rate ``w`` [rad/s].

        """
        p = self.params
        return (0.5 * p.r * (omega_1 + omega_2), 0.5 * p.r * (omega_1 - omega_2) / p.b)

    def body_to_wheel(self, v, w):
        """
        Convert body velocities to wheel speeds, (18).

        Parameters
        ----------
        v : float
            Linear velocity [m/s].
        w : float
            Yaw rate [rad/s].

        Returns
        -------
        tuple of float
            ``(omega_1, omega_2)``, right and left wheel angular velocities [rad/s].

        """
        p = self.params
        return ((v + p.b * w) / p.r, (v - p.b * w) / p.r)


def plant_rhs(t, x, u, params):
    """
    Right-hand side of model (1).

    Parameters
    ----------
    t : float
        Time [s] (the model is time invariant).
    x : sequence of float
        State ``(x, y, phi, omega_1, omega_2)`` [m, m, rad, rad/s, rad/s].
    u : sequence of float
        Wheel torques ``(tau_1, tau_2)`` [N m].
    params : RobotModel
        The robot.

    Returns
    -------
    numpy.ndarray
        The state derivative.

    """
    return np.array(plant_derivative(params, x[2], x[3], x[4], u[0], u[1]))


def plant_derivative(model, phi, omega_1, omega_2, tau_1, tau_2, xp=math):
    """
    Model (1) in components: the one implementation, for floats and for numpy arrays.

    Parameters
    ----------
    model : RobotModel
        The robot (or an object with the same attributes holding arrays, one entry per robot).
    phi : float or numpy.ndarray
        Yaw [rad].
    omega_1, omega_2 : float or numpy.ndarray
        Right and left wheel angular velocities [rad/s].
    tau_1, tau_2 : float or numpy.ndarray
        Right and left wheel torques [N m].
    xp : module
        ``math`` for floats, ``numpy`` for arrays: only its ``cos`` and ``sin`` are used.

    Returns
    -------
    tuple
        ``(x_dot, y_dot, phi_dot, omega_1_dot, omega_2_dot)``.

    """
    p = model.params
    v, phi_dot = model.wheel_to_body(omega_1, omega_2)
    coriolis = model.c * phi_dot
    # M omega_dot = tau - C(eta_dot) omega - D omega, with C = c phi_dot [[0, 1], [-1, 0]].
    f_1 = tau_1 - coriolis * omega_2 - p.d11 * omega_1
    f_2 = tau_2 + coriolis * omega_1 - p.d22 * omega_2
    return (xp.cos(phi) * v, xp.sin(phi) * v, phi_dot,
            model.n11 * f_1 + model.n12 * f_2, model.n12 * f_1 + model.n11 * f_2)


# The library's own, for rk4_substeps to tell it from a replacement.
_PLANT_DERIVATIVE = plant_derivative


def substep_count(dt, max_substep):
    """
    Return how many equal substeps of at most ``max_substep`` cover ``dt``.

    Parameters
    ----------
    dt : float
        Interval [s], > 0.
    max_substep : float
        Largest substep [s], > 0.

    Returns
    -------
    int
        The number of substeps, at least 1.

    """
    require_positive('dt', dt)
    require_positive('max_substep', max_substep)
    # The tolerance keeps 0.01 / 0.001 from becoming 11 substeps through round-off.
    return max(1, math.ceil(dt / max_substep - 1e-9))


def plant_step(t, x, u, dt, params, max_substep=1e-3, disturbance=None):
    """
    Advance model (1) by ``dt`` under constant torque, with classical RK4 substeps.

    Parameters
    ----------
    t : float
        Time at the start of the step [s].
    x : sequence of float
        State ``(x, y, phi, omega_1, omega_2)``.
    u : sequence of float
        Wheel torques ``(tau_1, tau_2)`` [N m], held over the step (zero-order hold).
    dt : float
        Step [s].
    params : RobotModel
        The robot.
    max_substep : float
        Largest RK4 substep [s].
    disturbance : PlantDisturbance, optional
        Slope and Coulomb friction (:mod:`ofc_robot.disturbance`) added to the torque; none
        by default.

    Returns
    -------
    tuple of float
        The state at ``t + dt``.

    """
    count = substep_count(dt, max_substep)
    s = rk4_substeps(params, tuple(map(float, x)), float(u[0]), float(u[1]), dt / count, count,
                     disturbance=disturbance)
    if not all(map(math.isfinite, s)):
        check_state('plant state', x, PLANT_STATE_NAMES)
        check_state('torque', u, ('tau_1', 'tau_2'))
        raise ValueError(f'plant state became non-finite over dt={dt!r} from x={tuple(x)!r} '
                         f'under tau={tuple(u)!r}')
    return s


def rk4_substeps(model, state, tau_1, tau_2, h, count, xp=math, disturbance=None):
    """
    Advance model (1) by ``count`` classical RK4 substeps of ``h`` under a held torque.

    Parameters
    ----------
    model : RobotModel
        The robot (or the same attributes as arrays, one entry per robot).
    state : sequence
        ``(x, y, phi, omega_1, omega_2)``: floats, or arrays of one entry per robot.
    tau_1, tau_2 : float or numpy.ndarray
        Right and left wheel torques [N m].
    h : float
        Substep [s].
    count : int
        Number of substeps.
    xp : module
        ``math`` or ``numpy``, as for :func:`plant_derivative`.
    disturbance : PlantDisturbance, optional
        Torque added at each stage from the stage's yaw and wheel speeds; none by default.

    Returns
    -------
    tuple
        The state after ``count h``.

    """
    if xp is math and disturbance is None and plant_derivative is _PLANT_DERIVATIVE:
        # Floats, the loop's case: the same steps written out (compiled if they can be), equal
        # bit for bit. A plant_derivative replaced at run time (a test's patch, an extension)
        # is followed through the generic step instead.
        return plant_substeps(plant_constants(model), *state, tau_1, tau_2, h, count)
    derivative = plant_derivative if disturbance is None else disturbance_derivative(disturbance)

    def rates(_, x):
        return derivative(model, x[2], x[3], x[4], tau_1, tau_2, xp)

    state = tuple(state)
    for index in range(count):
        state = rk4_step(rates, index * h, state, h)
    return state


def plant_constants(model):
    """
    Return the constants of :func:`plant_substeps` for ``model``, in the order it takes them.

    Parameters
    ----------
    model : RobotModel
        The robot.

    Returns
    -------
    tuple of float
        ``(half_r, b, c, d11, d22, n11, n12)``.

    """
    p = model.params
    return (0.5 * p.r, float(p.b), float(model.c), float(p.d11), float(p.d22),
            float(model.n11), float(model.n12))


@flat_function(((0.05, 0.25, 1.0, 5.0, 5.0, 1.0, 0.1), 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0,
                1e-3, 1))
def plant_substeps(constants, x, y, phi, omega_1, omega_2, tau_1, tau_2, h, count):
    """
    :func:`rk4_substeps` on floats without a disturbance, as one flat function.

    :func:`plant_derivative` (with ``RobotModel.wheel_to_body``) in each stage of
    :func:`rk4_step`, written out: the same floating-point operations in the same order, so
    the results are the same bit for bit (test/test_compiled.py compares them), and numba
    can compile it (:mod:`ofc_robot.compiled`). The plant runs it for every period: as
    Python, ten substeps cost about 50 us through the generic step, most of it in calls
    (``bench/compiled_bench.py``).

    Parameters
    ----------
    constants : tuple of float
        :func:`plant_constants` of the robot.
    x, y, phi, omega_1, omega_2 : float
        The state [m, m, rad, rad/s, rad/s].
    tau_1, tau_2 : float
        Wheel torques held over the substeps [N m].
    h : float
        Substep [s].
    count : int
        Number of substeps.

    Returns
    -------
    tuple of float
        The state after ``count h``.

    """
    half_r, b, c, d11, d22, n11, n12 = constants

    def rates(phi, omega_1, omega_2):
        v = half_r * (omega_1 + omega_2)
        phi_dot = half_r * (omega_1 - omega_2) / b
        coriolis = c * phi_dot
        f_1 = tau_1 - coriolis * omega_2 - d11 * omega_1
        f_2 = tau_2 + coriolis * omega_1 - d22 * omega_2
        return (math.cos(phi) * v, math.sin(phi) * v, phi_dot, n11 * f_1 + n12 * f_2,
                n12 * f_1 + n11 * f_2)

    half_h = 0.5 * h
    sixth_h = h / 6.0
    for _ in range(count):
        # The position does not enter the rates: only its stages' sum is needed.
        a_0, a_1, a_2, a_3, a_4 = rates(phi, omega_1, omega_2)
        b_0, b_1, b_2, b_3, b_4 = rates(phi + half_h * a_2, omega_1 + half_h * a_3,
                                        omega_2 + half_h * a_4)
        c_0, c_1, c_2, c_3, c_4 = rates(phi + half_h * b_2, omega_1 + half_h * b_3,
                                        omega_2 + half_h * b_4)
        d_0, d_1, d_2, d_3, d_4 = rates(phi + h * c_2, omega_1 + h * c_3, omega_2 + h * c_4)
        x = x + sixth_h * (a_0 + 2.0 * b_0 + 2.0 * c_0 + d_0)
        y = y + sixth_h * (a_1 + 2.0 * b_1 + 2.0 * c_1 + d_1)
        phi = phi + sixth_h * (a_2 + 2.0 * b_2 + 2.0 * c_2 + d_2)
        omega_1 = omega_1 + sixth_h * (a_3 + 2.0 * b_3 + 2.0 * c_3 + d_3)
        omega_2 = omega_2 + sixth_h * (a_4 + 2.0 * b_4 + 2.0 * c_4 + d_4)
    return (x, y, phi, omega_1, omega_2)


def rk4_step(f, t, x, h):
    """
    Take one classical Runge-Kutta (RK4) step of ``dx/dt = f(t, x)``.

    The one RK4 of the library: the plant, the observer and the virtual robot step with it;
    the plant's floats (:func:`plant_substeps`) and the predictor of the midpoint torque
    (``ofc_robot.sampled._model_step``) are it written out, equal to it bit for bit.
    Written here rather than taken from SciPy, whose integrators are adaptive: the sampled loop
    needs fixed steps, the same in ``ofc-sim`` and in the nodes.

    Parameters
    ----------
    f : callable
        ``f(t, x) -> sequence``, the derivative at time ``t``; evaluated at ``t``,
        ``t + h / 2`` (twice) and ``t + h``.
    t : float
        Time at the start of the step [s].
    x : sequence
        State at ``t``: floats, or arrays of one entry per robot.
    h : float
        Step [s].

    Returns
    -------
    tuple
        The state at ``t + h``.

    """
    # List comprehensions: about twice as fast as generators for these few entries.
    half_h = 0.5 * h
    k_1 = f(t, x)
    k_2 = f(t + half_h, [s + half_h * k for s, k in zip(x, k_1)])
    k_3 = f(t + half_h, [s + half_h * k for s, k in zip(x, k_2)])
    k_4 = f(t + h, [s + h * k for s, k in zip(x, k_3)])
    sixth_h = h / 6.0
    return tuple([s + sixth_h * (a + 2.0 * b + 2.0 * c + d)
                  for s, a, b, c, d in zip(x, k_1, k_2, k_3, k_4)])


def disturbance_derivative(disturbance):
    """Return :func:`plant_derivative` with the disturbance's torque added to the applied one."""
    def derivative(model, phi, omega_1, omega_2, tau_1, tau_2, xp=math):
        extra_1, extra_2 = disturbance.wheel_torques(model, phi, omega_1, omega_2, xp)
        return plant_derivative(model, phi, omega_1, omega_2, tau_1 + extra_1, tau_2 + extra_2,
                                xp)
    return derivative


PLANT_STATE_NAMES = ('x', 'y', 'phi', 'omega_1', 'omega_2')


def check_state(what, values, names):
    """
    Raise ``ValueError`` naming the first non-finite entry of ``values``.

    Parameters
    ----------
    what : str
        What the values are, for the message.
    values : sequence of float
        Values to check.
    names : sequence of str
        Name of each entry.

    """
    for name, value in zip(names, values):
        if not math.isfinite(value):
            raise ValueError(f'{what}: {name} is not finite ({value!r})')
