"""
Disturbance torques of the plant beyond model (1): a slope and Coulomb friction, off by default.

Both enter (1) as an extra wheel torque, ``M omega_dot = tau + tau_dist(phi, omega) - C omega
- D omega``, so the plant's integrator adds them to the applied torque (derivation in
docs/derivations.md, section 17):

- **Slope**: the ground is a plane tilted by ``slope_angle`` [rad] that rises towards the
  odom-frame direction ``slope_direction`` [rad]. Gravity along the plane pulls the whole
  mass ``m = m_c + 2 m_w`` downhill; along the heading this is the force
  ``F = -m g sin(slope_angle) cos(phi - slope_direction)``, and across it, acting on the body's
  centre of mass ``a`` ahead of the axle, the yaw moment ``T = m_c g a sin(slope_angle)
  sin(phi - slope_direction)`` (the wheels' lateral force is taken by the no-slip
  constraint). Their virtual work on the wheel speeds, with ``v = r (omega_1 + omega_2) / 2``
  and ``phi_dot = r (omega_1 - omega_2) / (2 b)``, gives ``tau_dist_j = r F / 2 +- r T /
  (2 b)`` (``+`` for the right wheel 1).
- **A constant torque** ``bias_torque`` per wheel (a motor's offset).
- **Coulomb friction** of each wheel: ``-coulomb_torque_j tanh(omega_j / coulomb_speed)``, a
  smooth sign (width ``coulomb_speed`` [rad/s]) that the fixed-step RK4 of the plant can
  integrate: its slope ``coulomb_torque / coulomb_speed`` must stay well below ``1 / (n11
  h)`` for the substep ``h`` (40 N m s against 379 for the defaults, 2 N m and 1 ms).

ROS parameters of the ``plant_simulator`` section: ``disturbance.slope_angle``,
``disturbance.slope_direction``, ``disturbance.coulomb_torque`` (two values, right and left
wheel), ``disturbance.coulomb_speed`` and ``disturbance.bias_torque`` (two values); their
defaults, units and ranges are in the schema (:mod:`ofc_robot.parameters`).
"""

from dataclasses import dataclass, fields
import math

from ofc_robot.model import checked_keys, require_finite, require_finite_vector
from ofc_robot.model import require_positive
from ofc_robot.parameters import default

# Standard gravity [m/s^2].
GRAVITY = 9.80665


@dataclass(frozen=True)
class PlantDisturbance:
    """
    A slope and Coulomb friction acting on the plant (none by default).

    Attributes
    ----------
    slope_angle : float
        Tilt of the ground [rad], in ``[0, pi/2)``.
    slope_direction : float
        Odom-frame direction in which the ground rises [rad].
    coulomb_torque : tuple of float
        Coulomb friction torque of the right and left wheel [N m], >= 0.
    coulomb_speed : float
        Wheel speed over which the friction's sign goes smoothly from -1 to 1 [rad/s], > 0.
    bias_torque : tuple of float
        A constant torque on the right and left wheel [N m] (a motor offset, a cable's pull).

    """

    slope_angle: float = default('disturbance.slope_angle')
    slope_direction: float = default('disturbance.slope_direction')
    coulomb_torque: tuple = tuple(default('disturbance.coulomb_torque'))
    coulomb_speed: float = default('disturbance.coulomb_speed')
    bias_torque: tuple = tuple(default('disturbance.bias_torque'))

    def __post_init__(self):
        """Validate every field, naming the one that is wrong."""
        angle = require_finite('disturbance.slope_angle', self.slope_angle)
        if not 0.0 <= angle < 0.5 * math.pi:
            raise ValueError(f'disturbance.slope_angle must be in [0, pi/2) [rad], got {angle!r}')
        object.__setattr__(self, 'slope_angle', angle)
        object.__setattr__(self, 'slope_direction', require_finite(
            'disturbance.slope_direction', self.slope_direction))
        torque = require_finite_vector('disturbance.coulomb_torque', self.coulomb_torque, 2)
        if min(torque) < 0.0:
            raise ValueError(f'disturbance.coulomb_torque must be >= 0 [N m], got {torque!r}')
        object.__setattr__(self, 'coulomb_torque', torque)
        object.__setattr__(self, 'coulomb_speed', require_positive(
            'disturbance.coulomb_speed', self.coulomb_speed))
        object.__setattr__(self, 'bias_torque', require_finite_vector(
            'disturbance.bias_torque', self.bias_torque, 2))

    @classmethod
    def from_mapping(cls, mapping):
        """
        Build the disturbance from the ``plant_simulator.disturbance`` mapping.

        Parameters
        ----------
        mapping : dict or None
            Field names to values; missing fields take the defaults (no disturbance).

        Returns
        -------
        PlantDisturbance
            The disturbance (:attr:`active` false: the plant runs model (1) as it is).

        """
        return cls(**checked_keys(cls, mapping, 'plant_simulator.disturbance'))

    @property
    def active(self):
        """Whether any term is non-zero."""
        return self.slope_angle != 0.0 or any(self.coulomb_torque) or any(self.bias_torque)

    @property
    def acting(self):
        """Return the disturbance if it acts, else None: what the plant's integrator takes."""
        return self if self.active else None

    def as_dict(self):
        """Return the fields as plain data."""
        return {item.name: getattr(self, item.name) for item in fields(self)}

    def wheel_torques(self, model, phi, omega_1, omega_2, xp=math):
        """
        Return the disturbance torque on each wheel.

        Parameters
        ----------
        model : RobotModel
            The plant (its ``r``, ``b``, ``a``, ``m_c`` and total mass ``m``).
        phi : float or numpy.ndarray
            Yaw [rad].
        omega_1, omega_2 : float or numpy.ndarray
            Right and left wheel angular velocities [rad/s].
        xp : module
            ``math`` for floats, ``numpy`` for arrays (its ``cos``, ``sin`` and ``tanh``).

        Returns
        -------
        tuple
            ``(tau_dist_1, tau_dist_2)`` [N m].

        """
        p = model.params
        pull = GRAVITY * math.sin(self.slope_angle)
        relative = phi - self.slope_direction
        along = -0.5 * p.r * model.m * pull * xp.cos(relative)
        turning = 0.5 * p.r * p.m_c * p.a * pull * xp.sin(relative) / p.b
        friction_1, friction_2 = self.coulomb_torque
        speed = self.coulomb_speed
        bias_1, bias_2 = self.bias_torque
        return (along + turning - friction_1 * xp.tanh(omega_1 / speed) + bias_1,
                along - turning - friction_2 * xp.tanh(omega_2 / speed) + bias_2)
