#!/usr/bin/env python3
"""
Micro-benchmarks of the ofc_robot library against a straightforward numpy implementation.

Times, with ``timeit`` (median of ``--repeat`` repeats, at least 7):

* one ``control_law`` call, one ``observer_step`` for each method, one ``velocity_estimate``,
  one ``plant_step`` of 10 ms with 1 ms RK4 substeps (a 100 Hz period);
* the same controller (22)-(30) and observer step (rk4-foh) written the obvious way with numpy
  (``np.array`` matrices, ``np.linalg.inv``, the partial derivatives of ``alpha_w`` as numpy
  gradient vectors), after checking that they give the library's numbers;
* the wall time of ``paper-1`` in continuous mode and in sampled mode at 100, 200 and 1000 Hz
  (median of ``--runs`` runs, one at a time).

Prints the machine and a Markdown table. Run from the repository root::

    timeout 900 .venv/bin/python bench/bench_library.py

"""

import argparse
import statistics
import sys
import time
import timeit

from machine_info import machine
import numpy as np
from ofc_robot.controller import control_law
from ofc_robot.model import plant_step
from ofc_robot.observer import OBSERVER_METHODS, observer_step, velocity_estimate
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate

TORQUE_TOLERANCE = 1e-9


class NumpyLoop:
    """
    Controller (22)-(30) and observer (12) as a plain numpy transcription of the equations.

    Constant matrices are built once; everything that depends on the state is built per call
    with ``np.array`` and ``np.linalg.inv``, as one would write it from the paper.
    """

    def __init__(self, model, observer_gains, gains):
        p = model.params
        self.model = model
        self.gains = gains
        self.r, self.b = p.r, p.b
        self.n11, self.n12, self.delta, self.c = model.n11, model.n12, model.delta, model.c
        self.M = np.array([[model.m11, model.m12], [model.m12, model.m11]])
        self.M_inv = np.linalg.inv(self.M)
        self.D = np.diag([p.d11, p.d22])
        self.B = np.array([[1.0, p.b], [1.0, -p.b]]) / p.r
        self.B_inv = np.linalg.inv(self.B)
        self.N_c = model.c * np.array([[model.n12, -model.n11], [model.n11, -model.n12]])
        self.K01 = np.diag(observer_gains.k01)
        self.P01 = np.diag(observer_gains.p01)
        self.P02_inv = np.linalg.inv(np.diag(observer_gains.p02))

    def Q(self, phi):
        """Return the matrix of (10) at a yaw, with the argument ``c delta phi``."""
        a = self.c * self.delta * phi
        n11, n12, d = self.n11, self.n12, self.delta
        return np.array([[n11 * np.cos(a), d * np.sin(a) - n12 * np.cos(a)],
                         [n11 * np.sin(a), -n12 * np.sin(a) - d * np.cos(a)]])

    def J(self, phi):
        """Return the kinematic matrix of (1) at a yaw."""
        return 0.5 * self.r * np.array([[np.cos(phi), np.cos(phi)],
                                        [np.sin(phi), np.sin(phi)],
                                        [1.0 / self.b, -1.0 / self.b]])

    def observer_rhs(self, state, eta, tau):
        """Right-hand side of (12) in matrix form."""
        phi = eta[2]
        q = self.Q(phi)
        q_inv = np.linalg.inv(q)
        jq = self.J(phi) @ q_inv
        k02 = self.P02_inv @ jq.T @ self.P01
        d_eta = q @ self.M_inv @ self.D @ q_inv
        error = eta - state[0:3]
        x_hat = state[3:5]
        return np.concatenate([jq @ x_hat + self.K01 @ error,
                               -d_eta @ x_hat + q @ self.M_inv @ tau + k02 @ error])

    def observer_step(self, state, eta_prev, eta_now, tau, dt):
        """One RK4 step of (12), pose interpolated linearly over the period (rk4-foh)."""
        state = np.asarray(state, dtype=float)
        eta_prev = np.asarray(eta_prev, dtype=float)
        eta_now = np.asarray(eta_now, dtype=float)
        tau = np.asarray(tau, dtype=float)
        eta_mid = 0.5 * (eta_prev + eta_now)
        k1 = self.observer_rhs(state, eta_prev, tau)
        k2 = self.observer_rhs(state + 0.5 * dt * k1, eta_mid, tau)
        k3 = self.observer_rhs(state + 0.5 * dt * k2, eta_mid, tau)
        k4 = self.observer_rhs(state + dt * k3, eta_now, tau)
        return state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def velocity_estimate(self, phi, state):
        """Return ``(v_hat, w_hat)`` of (16), (18)."""
        return self.B_inv @ np.linalg.inv(self.Q(phi)) @ np.asarray(state[3:5], dtype=float)

    def alpha_v(self, e, v_d):
        """Return ``alpha_v`` of (26) and its gradient in ``(x_e, y_e, phi_e, v_d)``."""
        x_e, y_e, phi_e = e
        c1 = self.gains.c1
        w1 = np.sqrt(1.0 + x_e ** 2 + y_e ** 2)
        value = -c1 * x_e / w1 + v_d * np.cos(phi_e)
        grad = np.array([-c1 / w1 + c1 * x_e ** 2 / w1 ** 3, c1 * x_e * y_e / w1 ** 3,
                         -v_d * np.sin(phi_e), np.cos(phi_e)])
        return value, grad

    def alpha_w(self, t, e, v_d, v_d_dot, w_d):
        """
        Return ``alpha_w`` of (28) with ``sqrt(1 + phibar_e^2)`` and its gradient.

        The gradient is in ``(x_e, y_e, phi_e, v_d, v_d_dot, w_d, t)``, carried through every
        subexpression as a numpy vector of partial derivatives.
        """
        g = self.gains
        x_e, y_e, phi_e = e
        unit = np.eye(7)
        d_x, d_y, d_p, d_vd, d_vdd, d_wd, d_t = unit
        lam_t = g.lambda3 * t
        k = g.lambda1 * v_d + g.lambda2 * np.cos(lam_t)
        d_k = g.lambda1 * d_vd - g.lambda2 * g.lambda3 * np.sin(lam_t) * d_t
        k_dot = g.lambda1 * v_d_dot - g.lambda2 * g.lambda3 * np.sin(lam_t)
        d_k_dot = g.lambda1 * d_vdd - g.lambda2 * g.lambda3 ** 2 * np.cos(lam_t) * d_t
        w1 = np.sqrt(1.0 + x_e ** 2 + y_e ** 2)
        d_w1 = (x_e * d_x + y_e * d_y) / w1
        w2 = np.sqrt(1.0 + x_e ** 2 + (1.0 - k ** 2) * y_e ** 2)
        d_w2 = (x_e * d_x + (1.0 - k ** 2) * y_e * d_y - k * y_e ** 2 * d_k) / w2
        s = k * y_e / w1
        d_s = (y_e * d_k + k * d_y) / w1 - s * d_w1 / w1
        phibar = phi_e + np.arcsin(s)
        d_phibar = d_p + d_s / np.sqrt(1.0 - s ** 2)
        root = np.sqrt(1.0 + phibar ** 2)
        damping = g.c2 * phibar / root
        d_damping = g.c2 * d_phibar / root ** 3
        f = (k_dot * y_e + k * g.c1 * x_e ** 2 * y_e / w1 ** 3
             + k * v_d * (1.0 + x_e ** 2) * np.sin(phi_e) / w1 ** 2)
        d_f = (d_k_dot * y_e + k_dot * d_y
               + g.c1 * (d_k * x_e ** 2 * y_e + 2.0 * k * x_e * y_e * d_x + k * x_e ** 2 * d_y)
               / w1 ** 3 - 3.0 * k * g.c1 * x_e ** 2 * y_e * d_w1 / w1 ** 4
               + (d_k * v_d + k * d_vd) * (1.0 + x_e ** 2) * np.sin(phi_e) / w1 ** 2
               + k * v_d * (2.0 * x_e * d_x * np.sin(phi_e)
                            + (1.0 + x_e ** 2) * np.cos(phi_e) * d_p) / w1 ** 2
               - 2.0 * k * v_d * (1.0 + x_e ** 2) * np.sin(phi_e) * d_w1 / w1 ** 3)
        numerator = -damping + w_d - f / w2
        d_numerator = -d_damping + d_wd - d_f / w2 + f * d_w2 / w2 ** 2
        denominator = 1.0 - k * x_e / w2
        d_denominator = -(x_e * d_k + k * d_x) / w2 + k * x_e * d_w2 / w2 ** 2
        value = numerator / denominator
        grad = (d_numerator - value * d_denominator) / denominator
        return value, grad, k, w1, w2, phibar

    def control_law(self, t, eta, v_hat, w_hat, ref):
        """Return the torque ``tau`` of (22), corrected, with the inputs (30)."""
        g = self.gains
        eta = np.asarray(eta, dtype=float)
        phi = eta[2]
        rotation = np.array([[np.cos(phi), np.sin(phi), 0.0],
                             [-np.sin(phi), np.cos(phi), 0.0], [0.0, 0.0, 1.0]])
        e = rotation @ (eta - np.array([ref.x_d, ref.y_d, ref.phi_d]))
        x_e, y_e, phi_e = e
        known = np.array([v_hat - ref.v_d * np.cos(phi_e) + y_e * w_hat,
                          ref.v_d * np.sin(phi_e) - x_e * w_hat, w_hat - ref.w_d,
                          ref.v_d_dot, ref.v_d_ddot, ref.w_d_dot, 1.0])
        alpha_v, grad_v = self.alpha_v(e, ref.v_d)
        alpha_w, grad_w, k, w1, w2, phibar = self.alpha_w(
            t, e, ref.v_d, ref.v_d_dot, ref.w_d)
        vbar = v_hat - alpha_v
        wbar = w_hat - alpha_w
        speed_sq = v_hat ** 2 + w_hat ** 2
        tau_vc = (-g.c3 * vbar + grad_v @ known[0:4] - g.delta_v * speed_sq * vbar
                  + k * x_e * y_e * phibar / (w2 * w1 ** 2))
        tau_wc = (-g.c4 * wbar + grad_w @ known - (1.0 - k * x_e / w2) * phibar
                  - g.delta_w * speed_sq * wbar)
        nu_hat = np.array([v_hat, w_hat])
        tau_c = np.array([tau_vc, tau_wc])
        inner = (tau_c - self.B_inv @ self.N_c @ self.B @ nu_hat * w_hat
                 + self.B_inv @ self.M_inv @ self.D @ self.B @ nu_hat)
        return self.M @ self.B @ inner


def per_call_us(function, repeat):
    """
    Median time of one call [us] over ``repeat`` timeit repeats.

    Parameters
    ----------
    function : callable
        Called without arguments.
    repeat : int
        Number of repeats; each one runs enough calls to last about 0.2 s.

    Returns
    -------
    float
        Median microseconds per call.

    """
    timer = timeit.Timer(function)
    number, _ = timer.autorange()
    times = timer.repeat(repeat=repeat, number=number)
    return statistics.median(times) / number * 1e6


def bench_inputs():
    """Return a representative state of paper-1 near t_s (every derivative non-zero)."""
    scenario = load_scenario('paper-1')
    model = scenario.make_model()
    observer = scenario.make_observer()
    reference = scenario.make_reference()
    t = 19.5
    ref = reference.sample(t)
    eta = (ref.x_d - 0.3, ref.y_d + 0.4, ref.phi_d - 0.2)
    eta_next = (eta[0] + 0.006, eta[1] - 0.001, eta[2] + 0.002)
    x_hat = (eta[0] + 0.05, eta[1] - 0.02, eta[2] + 0.01, 9.0, -9.5)
    tau = (40.0, 35.0)
    plant = eta + (4.0, 3.5)
    return {'scenario': scenario, 'model': model, 'observer': observer, 't': t, 'ref': ref,
            'eta': eta, 'eta_next': eta_next, 'x_hat': x_hat, 'tau': tau, 'plant': plant}


def check_baseline(baseline, inputs):
    """Raise ``AssertionError`` unless the numpy baseline reproduces the library."""
    model, observer, gains = inputs['model'], inputs['observer'], baseline.gains
    rng = np.random.default_rng(1)
    ref = inputs['ref']
    worst = {'torque': 0.0, 'observer': 0.0}
    for index in range(50):
        t = inputs['t'] + rng.uniform(-5.0, 5.0)
        eta = np.array(inputs['eta']) + rng.normal(scale=[0.5, 0.5, 0.8])
        v_hat, w_hat = rng.normal(scale=[1.0, 0.5])
        library = control_law(t, tuple(eta), v_hat, w_hat, ref, gains, model)
        numpy_tau = baseline.control_law(t, eta, v_hat, w_hat, ref)
        scale = max(1.0, abs(library.tau_1), abs(library.tau_2))
        worst['torque'] = max(worst['torque'],
                              np.abs(numpy_tau - (library.tau_1, library.tau_2)).max() / scale)
        x_hat = np.array(inputs['x_hat']) + rng.normal(size=5)
        eta_next = eta + rng.normal(scale=0.01, size=3)
        tau = rng.normal(scale=20.0, size=2)
        library_step = observer_step(tuple(x_hat), tuple(eta), tuple(eta_next), tuple(tau),
                                     0.01, observer, 'rk4-foh')
        numpy_step = baseline.observer_step(x_hat, eta, eta_next, tau, 0.01)
        scale = max(1.0, np.abs(library_step).max())
        worst['observer'] = max(worst['observer'],
                                np.abs(numpy_step - library_step).max() / scale)
        v_lib = velocity_estimate(eta[2], x_hat, model)[2:4]
        assert np.allclose(baseline.velocity_estimate(eta[2], x_hat), v_lib, atol=1e-12), index
    for name, value in worst.items():
        assert value < TORQUE_TOLERANCE, f'numpy baseline differs: {name} {value:.3g}'
    return worst


def micro_benchmarks(repeat):
    """Return rows ``(operation, library us, numpy us or None)``."""
    inputs = bench_inputs()
    model, observer = inputs['model'], inputs['observer']
    gains = inputs['scenario'].controller_gains
    baseline = NumpyLoop(model, inputs['scenario'].observer_gains, gains)
    worst = check_baseline(baseline, inputs)
    t, ref, eta, x_hat, tau = (inputs[k] for k in ('t', 'ref', 'eta', 'x_hat', 'tau'))
    eta_next, plant = inputs['eta_next'], inputs['plant']
    v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)[2:4]
    rows = [('control_law (22)-(30)',
             per_call_us(lambda: control_law(t, eta, v_hat, w_hat, ref, gains, model), repeat),
             per_call_us(lambda: baseline.control_law(t, eta, v_hat, w_hat, ref), repeat))]
    for method in OBSERVER_METHODS:
        library = per_call_us(lambda method=method: observer_step(
            x_hat, eta, eta_next, tau, 0.01, observer, method), repeat)
        numpy_time = None
        if method == 'rk4-foh':
            numpy_time = per_call_us(
                lambda: baseline.observer_step(x_hat, eta, eta_next, tau, 0.01), repeat)
        rows.append((f'observer_step {method}', library, numpy_time))
    rows.append(('velocity_estimate',
                 per_call_us(lambda: velocity_estimate(eta[2], x_hat, model), repeat), None))
    rows.append(('plant_step 10 ms, 1 ms RK4 substeps',
                 per_call_us(lambda: plant_step(0.0, plant, tau, 0.01, model, 1e-3), repeat),
                 None))
    return rows, worst


def simulation_walls(runs):
    """Return rows ``(mode, median total wall s, median integration wall s)`` for paper-1."""
    scenario = load_scenario('paper-1')
    rows = []
    for label, mode, rate in (('continuous (DOP853, rtol 1e-10)', 'continuous', None),
                              ('sampled 100 Hz', 'sampled', 100.0),
                              ('sampled 200 Hz', 'sampled', 200.0),
                              ('sampled 1000 Hz', 'sampled', 1000.0)):
        totals, loops = [], []
        for _ in range(runs):
            started = time.perf_counter()
            result = simulate(scenario, mode, rate)
            totals.append(time.perf_counter() - started)
            loops.append(result.wall_time)
        rows.append((label, statistics.median(totals), statistics.median(loops)))
        print(f'paper-1 {label}: {statistics.median(totals):.2f} s', file=sys.stderr)
    return rows


def main(argv=None):
    """Run the benchmarks and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeat', type=int, default=7, help='timeit repeats (>= 7)')
    parser.add_argument('--runs', type=int, default=3, help='runs of each simulation')
    args = parser.parse_args(argv)
    if args.repeat < 7:
        parser.error('--repeat must be at least 7')
    if args.runs < 1:
        parser.error('--runs must be at least 1')
    out = ['Machine:', ''] + [f'- {line}' for line in machine()] + ['']
    rows, worst = micro_benchmarks(args.repeat)
    out += [f'Median of {args.repeat} timeit repeats, microseconds per call. The numpy '
            'baseline matches the library to a relative '
            f'{worst["torque"]:.1e} (torque) and {worst["observer"]:.1e} (observer step) '
            'over 50 random states.', '',
            '| operation | ofc_robot [us] | numpy baseline [us] | numpy / ofc_robot |',
            '|---|---:|---:|---:|']
    for name, library, numpy_time in rows:
        if numpy_time is None:
            out.append(f'| {name} | {library:.1f} | - | - |')
        else:
            out.append(f'| {name} | {library:.1f} | {numpy_time:.1f} | '
                       f'{numpy_time / library:.1f} |')
    walls = simulation_walls(args.runs)
    continuous = walls[0][1]
    out += ['', f'paper-1 (60 s simulated), median of {args.runs} runs, one at a time. '
            '"total" is the whole `simulate` call (for the continuous mode it includes '
            'evaluating the law again at the 6001 logged rows); "loop" is '
            '`SimulationResult.wall_time` (the integration only).', '',
            '| mode | total [s] | loop [s] | total / continuous |', '|---|---:|---:|---:|']
    for label, total, loop in walls:
        out.append(f'| {label} | {total:.2f} | {loop:.2f} | {total / continuous:.2f} |')
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
