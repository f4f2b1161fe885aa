#!/usr/bin/env python3
"""
Compute every number of docs/results.md and print them as Markdown.

Runs the two simulations of Section V (``paper-1`` and ``paper-2``) in continuous time and in
the sampled loop, one simulation at a time, and prints:

* the tracking error norm ``sqrt(x_e^2 + y_e^2 + phi_e^2)`` and the observer error norm
  ``||(eta~, X~)||`` at the report times, continuous and sampled (rk4-foh) at 100, 200 and
  1000 Hz;
* for each observer discretization (euler, rk4-zoh, rk4-foh) at 100 and 200 Hz, the largest
  ``|err_norm(sampled) - err_norm(continuous)|`` over the run and the final ``err_norm``;
* the zero-order-hold analysis of the gap between the sampled and the continuous ``paper-1``:
  where it occurs, a model of it near ``t_s = 20``, its scaling with the wheel damping, and
  what is left of it when the torque cancels the damping at the middle of the held period;
* what a wrapped yaw (in the observer, in the controller) or a wrapped heading error does to
  ``paper-2``;
* with ``--long``, ``paper-1`` continued to t = 630 s (the slow regulation after the impact).

Run from the repository root::

    timeout 900 .venv/bin/python bench/paper_results.py --long

"""

import argparse
import contextlib
import math
import sys
import time

import numpy as np
from ofc_robot import sampled
from ofc_robot.controller import control_law
from ofc_robot.model import RobotParameters
from ofc_robot.observer import observer_step, velocity_estimate
from ofc_robot.report import CHECKPOINTS
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import (advance_plant, apply_initial_events, ns_to_s, period_ns,
                                  simulate, simulate_sampled)
from ofc_robot.transform import wrap_angle
from scipy.integrate import solve_ivp

SCENARIOS = ('paper-1', 'paper-2')
RATES = (100.0, 200.0, 1000.0)
METHOD_RATES = (100.0, 200.0)
METHODS = ('euler', 'rk4-zoh', 'rk4-foh')
LOG_STEP = 0.01  # spacing of the continuous run's rows [s]
# These tables study the paper's law as printed: evaluated at each sample and held. The
# midpoint scheme of issue 10 (the default since) is in bench/sampled_study.py.
SCHEME = 'zoh'


def log(message):
    """Print progress to stderr, so that stdout holds only the Markdown."""
    print(message, file=sys.stderr, flush=True)


def on_continuous_grid(sampled):
    """
    Return the sampled columns at the times of the continuous run's rows.

    Parameters
    ----------
    sampled : SimulationResult
        A sampled run whose rate is a multiple of 100 Hz.

    Returns
    -------
    dict of numpy.ndarray
        The columns, one row every ``LOG_STEP``.

    """
    stride = int(round(sampled.rate_hz * LOG_STEP))
    if not math.isclose(stride, sampled.rate_hz * LOG_STEP):
        raise ValueError(f'rate {sampled.rate_hz} Hz is not a multiple of 100 Hz')
    return {name: values[::stride] for name, values in sampled.columns.items()}


def gap(continuous, sampled, name='err_norm', window=None):
    """
    Largest ``|sampled - continuous|`` of a column on the common 10 ms grid.

    Rows are compared at equal times, never interpolated, so the jump of the impact at
    ``t = 30`` (both runs log the perturbed pose at 30) does not count as a gap.

    Parameters
    ----------
    continuous, sampled : SimulationResult
        The two runs of one scenario.
    name : str
        Column.
    window : tuple of float, optional
        ``(start, end)`` to restrict the comparison to ``start <= t < end``.

    Returns
    -------
    tuple of float
        ``(largest difference, time at which it occurs)``.

    """
    grid = on_continuous_grid(sampled)
    count = min(grid['t'].size, continuous.columns['t'].size)
    times = continuous.columns['t'][:count]
    if not np.allclose(grid['t'][:count], times, atol=1e-9):
        raise ValueError('the runs are not logged at the same times')
    difference = np.abs(grid[name][:count] - continuous.columns[name][:count])
    if window is not None:
        mask = (times >= window[0]) & (times < window[1])
        difference, times = difference[mask], times[mask]
    index = int(np.argmax(difference))
    return float(difference[index]), float(times[index])


def run_scenario(name):
    """
    Run one scenario in every configuration of the report, one run at a time.

    Parameters
    ----------
    name : str
        ``paper-1`` or ``paper-2``.

    Returns
    -------
    dict
        ``continuous`` and ``(method, rate)`` keys to :class:`SimulationResult`.

    """
    scenario = load_scenario(name)
    runs = {}
    started = time.perf_counter()
    runs['continuous'] = simulate(scenario, 'continuous')
    log(f'{name}: continuous in {time.perf_counter() - started:.1f} s')
    configurations = [('rk4-foh', rate) for rate in RATES] + [
        (method, rate) for method in METHODS if method != 'rk4-foh' for rate in METHOD_RATES]
    for method, rate in configurations:
        started = time.perf_counter()
        runs[(method, rate)] = simulate_sampled(scenario, rate, method, scheme=SCHEME)
        log(f'{name}: sampled {method} {rate:g} Hz in {time.perf_counter() - started:.1f} s')
    return runs


def number(value):
    """Format a norm with four significant digits."""
    return f'{value:.4g}'


def checkpoint_table(name, runs, column):
    """Return the Markdown table of one column at the report times of a scenario."""
    labels = ['continuous'] + [f'sampled {rate:g} Hz' for rate in RATES]
    keys = ['continuous'] + [('rk4-foh', rate) for rate in RATES]
    lines = ['| t [s] | ' + ' | '.join(labels) + ' |',
             '|---:|' + '---:|' * len(labels)]
    for t in CHECKPOINTS[name]:
        cells = [number(runs[key].value_at(column, t)) for key in keys]
        lines.append(f'| {t:g} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def method_table(results):
    """Return the Markdown table of the observer discretizations, both scenarios."""
    lines = ['| scenario | method | rate [Hz] | max abs err_norm gap vs continuous (at t) '
             '| final err_norm |', '|---|---|---:|---:|---:|']
    for name, runs in results.items():
        final = runs['continuous'].columns['err_norm'][-1]
        lines.append(f'| {name} | continuous | - | 0 | {number(final)} |')
        for method in METHODS:
            for rate in METHOD_RATES:
                run = runs[(method, rate)]
                largest, when = gap(runs['continuous'], run)
                lines.append(f'| {name} | {method} | {rate:g} | {largest:.3g} (t = {when:g}) '
                             f'| {number(run.columns["err_norm"][-1])} |')
    return '\n'.join(lines)


def method_state_table(runs, t=20.0, rate=100.0):
    """Return the state of the sampled paper-1 at one time for each observer method."""
    continuous = runs['continuous']
    lines = [f'| method ({rate:g} Hz, t = {t:g}) | observer error | v - v_hat [m/s] '
             '| vbar [m/s] | x_e [m] |', '|---|---:|---:|---:|---:|']
    for method in ('continuous',) + METHODS:
        run = continuous if method == 'continuous' else runs[(method, rate)]
        v_error = run.value_at('v', t) - run.value_at('v_hat', t)
        lines.append(f'| {method} | {run.value_at("obs_err_norm", t):.3g} | {v_error:.3g} | '
                     f'{run.value_at("vbar", t):.3g} | {run.value_at("x_e", t):.3g} |')
    profile = load_scenario('paper-1').make_profile()
    lines += ['', f'`v_d_dot dt / 2` at t = {t:g}: {profile.evaluate(t)[1] / rate / 2.0:.3g} m/s.']
    return '\n'.join(lines)


def long_regulation(duration=630.0):
    """Return paper-1 run to ``duration`` (continuous): the slow regulation after t = 30."""
    run = simulate(load_scenario('paper-1').with_changes(duration=duration), 'continuous')
    times = [t for t in (30.1, 60.0, 90.0, 120.0, 180.0, 240.0, 330.0, 480.0, 630.0)
             if t <= duration]
    lines = ['| t [s] | ' + ' | '.join(f'{t:g}' for t in times) + ' |',
             '|---|' + '---:|' * len(times),
             '| err_norm | ' + ' | '.join(number(run.value_at('err_norm', t)) for t in times)
             + ' |',
             '| y_e [m] | ' + ' | '.join(number(run.value_at('y_e', t)) for t in times) + ' |']
    return '\n'.join(lines)


def window_table(runs):
    """Return where the sampled (rk4-foh) ``paper-1`` runs leave the continuous one."""
    windows = ((0.0, 5.0), (5.0, 15.0), (15.0, 25.0), (25.0, 30.0), (30.0, 60.01))
    lines = ['| rate [Hz] | ' + ' | '.join(f't in [{a:g}, {min(b, 60):g})' for a, b in windows)
             + ' |', '|---:|' + '---:|' * len(windows)]
    for rate in RATES:
        cells = []
        for window in windows:
            largest, when = gap(runs['continuous'], runs[('rk4-foh', rate)], window=window)
            cells.append(f'{largest:.3g} (t = {when:g})')
        lines.append(f'| {rate:g} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def hold_model(scenario, rate):
    """
    Predict ``vbar`` and ``x_e`` near ``t_s`` from the zero-order hold of the damping term.

    Over a held period the torque's ``D omega_hat(t_k)`` no longer cancels the damping
    ``D omega(t)``; on average the plant lacks ``B^-1 M^-1 D B nu_dot dt / 2``, i.e. a linear
    acceleration ``eps = -d (n11 + n12) v_dot dt / 2`` with ``v_dot ~ v_d_dot``. Then
    ``vbar_dot = -c3 vbar + eps`` and ``x_e_dot = -c1 x_e / varpi_1 + vbar`` (``varpi_1 ~ 1``).

    Parameters
    ----------
    scenario : Scenario
        ``paper-1`` (equal wheel damping).
    rate : float
        Control rate [Hz].

    Returns
    -------
    callable
        ``t -> (vbar, x_e)`` on ``[10, 30]``.

    """
    model = scenario.make_model()
    gains = scenario.controller_gains
    profile = scenario.make_profile()
    rate_v = scenario.robot.d11 * (model.n11 + model.n12)
    dt = 1.0 / rate

    def field(t, z):
        v_d_dot = profile.evaluate(t)[1]
        eps = -rate_v * v_d_dot * dt / 2.0
        return (-gains.c3 * z[0] + eps, -gains.c1 * z[1] + z[0])

    solution = solve_ivp(field, (10.0, 30.0), (0.0, 0.0), rtol=1e-10, atol=1e-12,
                         dense_output=True)
    return solution.sol


def hold_tables(runs):
    """Return the tables that check the zero-order-hold explanation of the gap at t_s."""
    scenario = load_scenario('paper-1')
    model = scenario.make_model()
    rate_v = scenario.robot.d11 * (model.n11 + model.n12)
    lines = [f'Velocity damping rate `d (n11 + n12)` = {rate_v:.4g} 1/s (linear), '
             f'`d (n11 - n12)` = {scenario.robot.d11 * (model.n11 - model.n12):.4g} 1/s '
             '(yaw).\nQuasi-static estimate at t = 20 (`v_d_dot = -0.5`): '
             '`vbar ~ d (n11 + n12) |v_d_dot| dt / (2 c3)` = '
             + ', '.join(f'{rate_v * 0.5 / rate / (2 * scenario.controller_gains.c3):.3g} '
                         f'({rate:g} Hz)' for rate in RATES) + '.', '',
             '| rate [Hz] | t [s] | vbar model | vbar sampled | x_e model | x_e sampled '
             '| x_e continuous |', '|---:|---:|---:|---:|---:|---:|---:|']
    for rate in RATES:
        predict = hold_model(scenario, rate)
        sampled = runs[('rk4-foh', rate)]
        for t in (19.0, 20.0, 20.5, 21.0, 22.0):
            vbar, x_e = predict(t)
            lines.append(f'| {rate:g} | {t:g} | {vbar:.3g} | '
                         f'{sampled.value_at("vbar", t):.3g} | {x_e:.3g} | '
                         f'{sampled.value_at("x_e", t):.3g} | '
                         f'{runs["continuous"].value_at("x_e", t):.2g} |')
    return '\n'.join(lines)


def damping_table():
    """Return the gap near t_s at 100 Hz for the paper's damping and for a tenth of it."""
    lines = ['| d11 = d22 [N m s] | max abs err_norm gap, t in [15, 25) | at t [s] |',
             '|---:|---:|---:|']
    for damping in (10.0, 1.0):
        robot = RobotParameters(d11=damping, d22=damping)
        scenario = load_scenario('paper-1').with_changes(robot=robot, duration=25.0)
        continuous = simulate(scenario, 'continuous')
        held = simulate_sampled(scenario, 100.0, scheme=SCHEME)
        largest, when = gap(continuous, held, window=(15.0, 25.0))
        lines.append(f'| {damping:g} | {largest:.3g} | {when:g} |')
        log(f'damping {damping:g}: done')
    return '\n'.join(lines)


@contextlib.contextmanager
def half_period_damping_compensation(rate):
    """
    Make the sampled loop add ``D B tau_c dt / 2`` to the torque of (22), then restore it.

    This cancels the damping at the middle of the held period instead of at its start: the
    first-order term of the zero-order-hold deficit. It is an experiment on the cause of the
    gap, not the paper's law.

    Parameters
    ----------
    rate : float
        Control rate [Hz].

    """
    dt = 1.0 / rate

    def law(t, eta, v_hat, w_hat, ref, gains, model):
        output = control_law(t, eta, v_hat, w_hat, ref, gains, model)
        accel_1, accel_2 = model.body_to_wheel(output.tau_vc, output.tau_wc)
        return output._replace(tau_1=output.tau_1 + model.params.d11 * accel_1 * dt / 2.0,
                               tau_2=output.tau_2 + model.params.d22 * accel_2 * dt / 2.0)

    original = sampled.control_law
    sampled.control_law = law
    try:
        yield
    finally:
        sampled.control_law = original


def compensation_table(runs):
    """Return the gap of paper-1 with and without the half-period damping compensation."""
    scenario = load_scenario('paper-1')
    lines = ['| rate [Hz] | observer | torque | max abs err_norm gap (at t) '
             '| gap in [15, 25) |', '|---:|---|---|---:|---:|']
    for rate in METHOD_RATES:
        for method in ('rk4-foh', 'euler'):
            for compensated in (False, True):
                if compensated:
                    with half_period_damping_compensation(rate):
                        run = simulate_sampled(scenario, rate, method, scheme=SCHEME)
                else:
                    run = runs[(method, rate)]
                largest, when = gap(runs['continuous'], run)
                near, _ = gap(runs['continuous'], run, window=(15.0, 25.0))
                label = '(22) + D B tau_c dt/2' if compensated else '(22)'
                lines.append(f'| {rate:g} | {method} | {label} | {largest:.3g} (t = {when:g}) '
                             f'| {near:.3g} |')
        log(f'compensation {rate:g} Hz: done')
    return '\n'.join(lines)


def yaw_loop(scenario, rate, observer_yaw, controller_yaw):
    """
    Run the sampled loop of :func:`simulate_sampled` with the yaw that each part sees changed.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    rate : float
        Control rate [Hz].
    observer_yaw, controller_yaw : callable
        ``(phi, phi_d) -> yaw`` given to the observer (and ``Q``), and to the controller.

    Returns
    -------
    dict of numpy.ndarray
        ``t``, ``phi``, ``phi_d`` and ``position_error`` (``sqrt(x_e^2 + y_e^2)``) per sample.

    """
    step_ns = period_ns(rate)
    steps = int(round(scenario.duration * 1e9 / step_ns))
    model = scenario.make_model()
    observer = scenario.make_observer()
    reference = scenario.make_reference()
    plant = apply_initial_events(scenario.initial_pose + scenario.initial_wheel_speeds,
                                 scenario.events)
    x_hat = scenario.initial_estimate
    dt = ns_to_s(step_ns)
    rows = []
    eta_prev = tau = None
    for k in range(steps + 1):
        t = ns_to_s(k * step_ns)
        ref = reference.sample(t)
        x, y, phi = plant[0:3]
        eta = (x, y, observer_yaw(phi, ref.phi_d))
        if k > 0:
            x_hat = observer_step(x_hat, eta_prev, eta, tau, dt, observer, 'rk4-foh')
        _, _, v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)
        output = control_law(t, (x, y, controller_yaw(phi, ref.phi_d)), v_hat, w_hat, ref,
                             scenario.controller_gains, model)
        tau = (output.tau_1, output.tau_2)
        eta_prev = eta
        rows.append((t, phi, ref.phi_d, math.hypot(x - ref.x_d, y - ref.y_d)))
        if k < steps:
            plant = advance_plant(plant, tau, k * step_ns, (k + 1) * step_ns, model,
                                  scenario.events, scenario.max_substep)
    data = np.array(rows)
    return {name: data[:, i] for i, name in enumerate(('t', 'phi', 'phi_d', 'position_error'))}


def yaw_table(rate=100.0):
    """Return what feeding a wrapped yaw, or a wrapped heading error, does to the loop."""
    def reals(phi, phi_d):
        return phi

    def wrapped(phi, phi_d):
        return wrap_angle(phi)

    def wrapped_difference(phi, phi_d):
        return phi_d + wrap_angle(phi - phi_d)

    variants = (('continuous yaw, phi_e on R (the raw law, phi_d not moved to the nearest '
                 'branch)', reals, reals),
                ('wrapped yaw to the observer (Q) only', wrapped, reals),
                ('wrapped yaw to the controller only', reals, wrapped),
                ('wrapped yaw everywhere', wrapped, wrapped),
                ('phi_e = wrap(phi - phi_d) in the controller', reals, wrapped_difference))
    start = 2.0 * math.pi - 0.5
    cases = (('paper-2', load_scenario('paper-2')),
             (f'paper-2, phi(0) = 2 pi - 0.5 = {start:.3f}',
              load_scenario('paper-2').with_changes(initial_pose=(-2.0, 2.0, start))),
             (f'paper-1 to t = 29, phi(0) = {start:.3f}',
              load_scenario('paper-1').with_changes(initial_pose=(-2.0, 2.0, start),
                                                    duration=29.0)))
    times = (10.0, 20.0, 30.0, 60.0, 100.0)
    lines = [f'Sampled loop at {rate:g} Hz, rk4-foh. Position error = sqrt(x_e^2 + y_e^2).',
             '', '| case | yaw handling | phi(0) -> phi(end) [rad] | phi_d(end) | '
             + ' | '.join(f'position error t = {t:g}' for t in times)
             + ' | abs wrap(phi - phi_d) at end |', '|---|---|---:|---:|' + '---:|' * (
                 len(times) + 1)]
    for case, scenario in cases:
        for label, observer_yaw, controller_yaw in variants:
            run = yaw_loop(scenario, rate, observer_yaw, controller_yaw)
            picks = [int(round(t * rate)) for t in times]
            errors = [f'{run["position_error"][i]:.3g}' if i < run['t'].size else '-'
                      for i in picks]
            heading = abs(wrap_angle(run['phi'][-1] - run['phi_d'][-1]))
            lines.append(f'| {case} | {label} | {run["phi"][0]:.2f} -> {run["phi"][-1]:.2f} | '
                         f'{run["phi_d"][-1]:.2f} | ' + ' | '.join(errors)
                         + f' | {heading:.3g} |')
        log(f'yaw handling, {case}: done')
    return '\n'.join(lines)


def main(argv=None):
    """Run everything and print the Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--long', action='store_true',
                        help='also run paper-1 to t = 630 s (continuous, about 40 s more)')
    args = parser.parse_args(argv)
    results = {name: run_scenario(name) for name in SCENARIOS}
    out = []
    for name, runs in results.items():
        out += [f'### {name}: tracking error norm sqrt(x_e^2 + y_e^2 + phi_e^2)', '',
                checkpoint_table(name, runs, 'err_norm'), '',
                f'### {name}: observer error norm ||(eta~, X~)||', '',
                checkpoint_table(name, runs, 'obs_err_norm'), '']
    out += ['### Observer discretizations in the sampled loop', '', method_table(results), '',
            '### paper-1: observer methods at t = 20 (100 Hz)', '',
            method_state_table(results['paper-1']), '',
            '### paper-1: where the sampled loop (rk4-foh) leaves the continuous one', '',
            window_table(results['paper-1']), '',
            '### paper-1: zero-order-hold model of the gap near t_s = 20', '',
            hold_tables(results['paper-1']), '',
            '### paper-1: the gap near t_s scales with the wheel damping (100 Hz)', '',
            damping_table(), '',
            '### paper-1: half-period damping compensation (an experiment, not the paper)', '',
            compensation_table(results['paper-1']), '',
            '### Continuous yaw, wrapped yaw and wrapped heading error', '',
            yaw_table(), '']
    if args.long:
        out += ['### paper-1 continued to t = 630 s (continuous): regulation after the impact', '',
                long_regulation(), '']
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
