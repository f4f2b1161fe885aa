"""
Closed-loop signals of the design, as functions of the full state, for the identity tests.

The full state is ``z = (x, y, phi, omega_1, omega_2, x_hat, y_hat, phi_hat, X_hat_1,
X_hat_2, x_d, y_d, phi_d)``: plant (1), observer (12) and virtual robot (2). The time
derivative of any signal along the closed-loop vector field is taken by a fourth-order central
difference along the field, which is exact to about 1e-10 here.
"""

import math

import numpy as np

from ofc_robot import controller as law
from ofc_robot.controller import ReferenceSample
from ofc_robot.model import plant_derivative
from ofc_robot.observer import observer_derivative, velocity_estimate
from ofc_robot.reference import CallableProfile
from ofc_robot.transform import q_entries, q_inverse


def rich_profile():
    """Return a profile where every derivative that the law uses is non-zero, given exactly."""
    return CallableProfile(
        v_d=lambda t: 0.3 + 0.2 * math.sin(0.7 * t),
        w_d=lambda t: 0.1 * math.cos(0.4 * t) + 0.05,
        v_d_dot=lambda t: 0.14 * math.cos(0.7 * t),
        v_d_ddot=lambda t: -0.098 * math.sin(0.7 * t),
        w_d_dot=lambda t: -0.04 * math.sin(0.4 * t),
        v_d_max=0.5)


class ClosedLoop:
    """The closed loop of one scenario's parts, with its named signals."""

    def __init__(self, model, observer, gains, profile):
        self.model = model
        self.observer = observer
        self.gains = gains
        self.profile = profile

    def reference(self, t, z):
        """Virtual robot sample from the state."""
        v, v_dot, v_ddot, w, w_dot = self.profile.evaluate(t)
        return ReferenceSample(z[10], z[11], z[12], v, w, v_dot, v_ddot, w_dot)

    def control(self, t, z):
        """Return the controller output at the state."""
        _, _, v_hat, w_hat = velocity_estimate(z[2], z[5:10], self.model)
        return law.control_law(t, z[0:3], v_hat, w_hat, self.reference(t, z), self.gains,
                               self.model), v_hat, w_hat

    def field(self, t, z):
        """Closed-loop vector field."""
        output, _, _ = self.control(t, z)
        tau = (output.tau_1, output.tau_2)
        ref = self.reference(t, z)
        return np.array(
            plant_derivative(self.model, z[2], z[3], z[4], tau[0], tau[1])
            + observer_derivative(self.observer, z[5:10], z[0:3], tau)
            + (ref.v_d * math.cos(z[12]), ref.v_d * math.sin(z[12]), ref.w_d))

    def signals(self, t, z):
        """Every signal of the design at the state, by name."""
        output, v_hat, w_hat = self.control(t, z)
        v, w = self.model.wheel_to_body(z[3], z[4])
        q11, q12, q21, q22 = q_entries(z[2], self.model)
        big_x = (q11 * z[3] + q12 * z[4], q21 * z[3] + q22 * z[4])
        return {'x_e': output.x_e, 'y_e': output.y_e, 'phi_e': output.phi_e,
                'phibar_e': output.phibar_e, 'vbar': output.vbar, 'wbar': output.wbar,
                'v_hat': v_hat, 'w_hat': w_hat, 'v_tilde': v - v_hat, 'w_tilde': w - w_hat,
                'eta_tilde': np.array(z[0:3]) - np.array(z[5:8]),
                'X_tilde': np.array(big_x) - np.array(z[8:10]), 'output': output}

    def rate(self, name, t, z, h=1e-3):
        """Time derivative of a scalar signal along the closed-loop vector field."""
        f = self.field(t, z)

        def g(s):
            return self.signals(t + s, z + s * f)[name]

        return (-g(2 * h) + 8 * g(h) - 8 * g(-h) + g(-2 * h)) / (12 * h)


def random_state(rng, scale=1.0):
    """Return a random full state with moderate errors and velocities."""
    plant = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-4, 4, 1),
                            rng.uniform(-6, 6, 2)])
    estimate = plant + np.concatenate([rng.normal(scale=0.5 * scale, size=5)])
    reference = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-4, 4, 1)])
    return np.concatenate([plant, estimate, reference])


def omega_terms(loop, t, z):
    """``Omega`` of (21) from the true state."""
    s = loop.signals(t, z)
    model = loop.model
    b_matrix, b_inverse = model.B, np.linalg.inv(model.B)
    nu_hat = np.array([s['v_hat'], s['w_hat']])
    k02 = loop.observer.k02(z[2])
    return (b_inverse @ model.N_c @ b_matrix @ nu_hat * s['w_tilde']
            + b_inverse @ q_inverse(z[2], model) @ k02 @ s['eta_tilde'])
