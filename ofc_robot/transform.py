"""
Coordinate change (6)-(10): ``X = Q(eta) omega`` removes the quadratic velocity terms of (1).

Derivation (docs/derivations.md): with ``Q`` a function of the yaw only, the bracket of (7) is
``phi_dot (Q'(phi) - c Q N) omega`` with ``M^-1 C(eta_dot) = c phi_dot N`` and
``N = [[-n12, n11], [-n11, n12]]``. So ``Q(phi) = Q0 expm(c N phi)``, and since
``N^2 = -delta^2 I`` the exponential is ``cos(c delta phi) I + sin(c delta phi) N / delta``.
The paper prints ``a delta phi`` in (10); the argument is ``c delta phi``.

``Q`` is **not** 2 pi periodic in the yaw (its period is ``2 pi / (c delta)``): it must be fed a
continuous (unwrapped) yaw. See :func:`unwrap_angle`.
"""

import math

import numpy as np


def q_entries(phi, model, xp=math):
    """
    Entries of ``Q(eta)`` of (10), with the argument ``c delta phi``.

    Parameters
    ----------
    phi : float or numpy.ndarray
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot (or the same attributes as arrays, one entry per robot).
    xp : module
        ``math`` for floats, ``numpy`` for arrays (its ``cos`` and ``sin``).

    Returns
    -------
    tuple of float
        ``(q11, q12, q21, q22)``.

    """
    angle = model.q_rate * phi
    cos_a = xp.cos(angle)
    sin_a = xp.sin(angle)
    n11, n12, delta = model.n11, model.n12, model.delta
    return (n11 * cos_a, delta * sin_a - n12 * cos_a,
            n11 * sin_a, -n12 * sin_a - delta * cos_a)


def q_inverse_entries(phi, model, xp=math):
    """
    Entries of ``Q(eta)^-1``; ``det Q = -n11 delta`` for every yaw.

    Parameters
    ----------
    phi : float or numpy.ndarray
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot (or the same attributes as arrays, one entry per robot).
    xp : module
        ``math`` or ``numpy``, as for :func:`q_entries`.

    Returns
    -------
    tuple of float
        ``(p11, p12, p21, p22)`` of the inverse.

    """
    q11, q12, q21, q22 = q_entries(phi, model, xp)
    inv_det = -1.0 / (model.n11 * model.delta)
    return (q22 * inv_det, -q12 * inv_det, -q21 * inv_det, q11 * inv_det)


def q_matrix(phi, model):
    """
    ``Q(eta)`` of (10) as a 2x2 array.

    Parameters
    ----------
    phi : float
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot.

    Returns
    -------
    numpy.ndarray
        The matrix [1/(kg m^2)].

    """
    return np.array(q_entries(phi, model)).reshape(2, 2)


def q_inverse(phi, model):
    """
    ``Q(eta)^-1`` as a 2x2 array.

    Parameters
    ----------
    phi : float
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot.

    Returns
    -------
    numpy.ndarray
        The matrix [kg m^2].

    """
    return np.array(q_inverse_entries(phi, model)).reshape(2, 2)


def q_derivative(phi, model):
    """
    ``dQ/dphi = c Q N`` in closed form.

    Parameters
    ----------
    phi : float
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot.

    Returns
    -------
    numpy.ndarray
        The 2x2 derivative [1/(kg m^2 rad)].

    """
    angle = model.q_rate * phi
    rate = model.q_rate
    n11, n12, delta = model.n11, model.n12, model.delta
    cos_a, sin_a = math.cos(angle), math.sin(angle)
    return rate * np.array([[-n11 * sin_a, delta * cos_a + n12 * sin_a],
                            [n11 * cos_a, -n12 * cos_a + delta * sin_a]])


def d_eta(phi, model):
    """
    ``D_eta(eta) = Q M^-1 D Q^-1`` of (11).

    Parameters
    ----------
    phi : float
        Continuous (unwrapped) yaw [rad].
    model : RobotModel
        The robot.

    Returns
    -------
    numpy.ndarray
        The 2x2 matrix [1/s].

    """
    return q_matrix(phi, model) @ model.M_inv @ model.D @ q_inverse(phi, model)


def wrap_angle(angle):
    """
    Wrap an angle to ``(-pi, pi]``.

    Parameters
    ----------
    angle : float
        Angle [rad].

    Returns
    -------
    float
        The wrapped angle [rad].

    """
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def yaw_of_quaternion(x, y, z, w):
    """
    Return the yaw (REP 103: about z) of an orientation quaternion, which need not be unit.

    Parameters
    ----------
    x, y, z, w : float
        The quaternion.

    Returns
    -------
    float
        The yaw in ``(-pi, pi]`` [rad].

    Raises
    ------
    ValueError
        If the quaternion is not finite or has (nearly) zero norm.

    """
    norm_sq = x * x + y * y + z * z + w * w
    if not math.isfinite(norm_sq) or norm_sq < 1e-12:
        raise ValueError(f'orientation quaternion ({x}, {y}, {z}, {w}) is not a rotation')
    return math.atan2(2.0 * (w * z + x * y), norm_sq - 2.0 * (y * y + z * z))


def unwrap_angle(previous, wrapped):
    """
    Continue a continuous yaw from a new wrapped measurement.

    The step between two measurements must be below pi in magnitude, which holds for any
    sensible sample rate.

    Parameters
    ----------
    previous : float
        Previous continuous yaw [rad].
    wrapped : float
        New yaw measurement, on any branch [rad].

    Returns
    -------
    float
        The continuous yaw nearest to ``previous`` that equals ``wrapped`` modulo 2 pi [rad].

    """
    return previous + math.remainder(wrapped - previous, 2.0 * math.pi)


def nearest_branch_offset(angle, toward):
    """
    Return the whole turns ``2 pi k`` that move ``angle`` to the branch nearest ``toward``.

    Parameters
    ----------
    angle : float
        Angle to move [rad].
    toward : float
        Angle whose branch is wanted [rad].

    Returns
    -------
    float
        ``2 pi k``, with ``|angle + 2 pi k - toward| <= pi`` [rad].

    """
    return 2.0 * math.pi * round((toward - angle) / (2.0 * math.pi))


def reference_yaw_branch(robot_yaw, reference_yaw):
    """
    Return the whole turns to add to every reference yaw: the rule of the reference's branch.

    The law lives on R: started with ``phi(0) - phi_d(0) = 2 pi - 0.5`` it would unwind a whole
    turn. The reference is taken on the branch nearest the robot's yaw at the first sample, so
    that ``|phi_e| <= pi`` there, and kept continuous from then on. Every simulator, the
    controller node and the recorder follow this one rule (directly, or through
    :class:`ReferenceYawTracker` for wrapped yaws).

    Parameters
    ----------
    robot_yaw : float
        The robot's yaw at the first sample [rad].
    reference_yaw : float
        The reference's yaw at the first sample [rad].

    Returns
    -------
    float
        The offset ``2 pi k`` [rad].

    """
    return nearest_branch_offset(reference_yaw, robot_yaw)


class ReferenceYawTracker:
    """
    The reference's continuous yaw from wrapped samples (as on the wire), by the rule above.

    The first sample is put on the branch of :func:`reference_yaw_branch`; each later one is
    unwrapped from the previous (:func:`unwrap_angle`).
    """

    def __init__(self):
        self.phi_d = None

    def follow(self, robot_yaw, reference_yaw):
        """
        Return the continuous reference yaw for a new sample.

        Parameters
        ----------
        robot_yaw : float
            The robot's continuous yaw at this sample (used at the first one only) [rad].
        reference_yaw : float
            The reference's yaw, on any branch [rad].

        Returns
        -------
        float
            The continuous reference yaw [rad].

        """
        if self.phi_d is None:
            self.phi_d = reference_yaw + reference_yaw_branch(robot_yaw, reference_yaw)
        else:
            self.phi_d = unwrap_angle(self.phi_d, reference_yaw)
        return self.phi_d
