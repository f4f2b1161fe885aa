#!/usr/bin/env python3
"""
Study the sampled loop against the continuous one (issue 10): rate scaling, lowest rate, latency.

Three studies, every number printed as Markdown on stdout and written to ``--out`` as JSON and
CSV, with PNG plots:

* **rate scaling**: ``max_t |err_norm(sampled) - err_norm(continuous)|`` at each rate, for each
  sampled-data variant (the old default: rk4-foh observer and zero-order hold; the Euler
  observer; the new scheme when the library has one), and the order fitted to it
  (least-squares slope of ``log deviation`` against ``log dt`` over ``FIT_RATES``);
* **lowest rate**: the lowest rate at which each scenario still converges (final ``err_norm``
  at most twice the continuous one), for each variant: a downward scan of ``SCAN_RATES`` to the
  last rate before the first failure, then a geometric bisection between it and the failing
  rate below it, to within ``BISECTION_RATIO`` (so rates above a failure are not all tried; the
  runs of the rate-scaling study are reused);
* **latency**: final and peak ``err_norm``, and the largest deviation from the continuous run,
  against the pose latency at 100 Hz, with and without the latency compensation, for the old
  default and the new scheme (when the library has them), and with a computation delay of one
  period at ``DELAY_LATENCIES_MS``.

The continuous run (DOP853, ``rtol = atol = 1e-10``) is logged every millisecond, and the
deviation is taken at the times of the sampled rows (every rate of the rate-scaling study has a
period that is a whole number of milliseconds, so no interpolation is needed; a rate whose rows
fall between the continuous rows is compared by linear interpolation and flagged). A run that
raises an arithmetic error or produces a non-finite value is reported as ``diverged``.

Run from the repository root::

    nice -n 10 timeout 1500 .venv/bin/python bench/sampled_study.py --out results/sampled_study

``--quick`` is a smoke mode (three rates, 3 s runs, a coarse scan and bisection);
``--scenarios`` picks scenarios; ``--figures DIR`` also writes the plots there; ``--jobs 2`` runs
two simulations at a time; ``--skip`` leaves studies out; ``--replot`` redraws a finished
study from its study.json.
"""

import argparse
import csv
import inspect
import json
import math
import multiprocessing
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
from ofc_robot import observer
from ofc_robot.observer import OBSERVER_METHODS
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_continuous, simulate_sampled

PAPER_SCENARIOS = ('paper-1', 'paper-2')
CONFIG_SCENARIOS = ('circle', 'figure_eight', 'parking')
RATES = (10.0, 20.0, 50.0, 100.0, 200.0, 1000.0)
FIT_RATES = (100.0, 200.0, 1000.0)
SCAN_RATES = (1000.0, 300.0, 200.0, 150.0, 100.0, 70.0, 50.0, 30.0, 20.0, 15.0, 10.0, 7.0,
              5.0, 3.0, 2.0, 1.0)
BISECTION_RATIO = 1.02
CONVERGENCE_FACTOR = 2.0
LATENCY_RATE = 100.0
LATENCIES_MS = (0.0, 5.0, 10.0, 20.0, 50.0)
LATE_T = 10.0  # the latency table also gives the deviation from here on, observer converged [s]
DELAY_LATENCIES_MS = (0.0, 20.0)  # latencies also run with a computation delay of one period
GOAL_RATE, GOAL_DEVIATION = 100.0, 1e-3  # issue 10: at most 1e-3 at 100 Hz
CONTINUOUS_STEP = 1e-3  # spacing of the continuous rows [s]

QUICK_RATES = (50.0, 100.0, 200.0)
QUICK_FIT_RATES = (50.0, 100.0, 200.0)
QUICK_SCAN_RATES = (200.0, 50.0, 10.0)
QUICK_BISECTION_RATIO = 1.1
QUICK_LATENCIES_MS = (0.0, 20.0)
QUICK_DELAY_LATENCIES_MS = (20.0,)
QUICK_DURATION = 3.0  # paper-1's largest deviations are at t = 1.2-1.3 s

OLD = 'rk4-foh + zoh'
EULER = 'euler + zoh'
SUBSTEPS = 'rk4-foh-substeps'
# simulate_sampled's latency options, set explicitly so that the scenario's do not leak in
NO_LATENCY = {'pose_latency': 0.0, 'pose_latency_jitter': 0.0, 'computation_delay': False,
              'latency_compensation': False}

ARITHMETIC_ERRORS = (ArithmeticError, ValueError, FloatingPointError)


def log(message):
    """Print progress to stderr, so that stdout holds only the Markdown."""
    print(message, file=sys.stderr, flush=True)


def sampled_parameters():
    """Return the names of the keyword arguments of ``simulate_sampled``."""
    return set(inspect.signature(simulate_sampled).parameters)


def variants():
    """
    Return the sampled-data variants this library offers, as keyword arguments.

    Returns
    -------
    dict
        Variant name to the keyword arguments of ``simulate_sampled``: the old default
        (``OLD``), the Euler observer (``EULER``) and, when ``simulate_sampled`` takes a
        ``scheme``, the library's default scheme with the rk4-foh observer (named
        ``<scheme> + rk4-foh (new)``) and, when the library has it, with the
        ``rk4-foh-substeps`` observer; each without latency, delay or compensation.

    """
    found = {OLD: {'observer_method': 'rk4-foh'}, EULER: {'observer_method': 'euler'}}
    names = sampled_parameters()
    if 'scheme' in names:
        from ofc_robot.sampled import DEFAULT_SAMPLING_SCHEME
        found[OLD]['scheme'] = found[EULER]['scheme'] = 'zoh'
        for method in ('rk4-foh', SUBSTEPS):
            if method in OBSERVER_METHODS:
                found[f'{DEFAULT_SAMPLING_SCHEME} + {method} (new)'] = {
                    'observer_method': method, 'scheme': DEFAULT_SAMPLING_SCHEME}
    for options in found.values():
        options.update({name: value for name, value in NO_LATENCY.items() if name in names})
    return found


def new_variant(variant_options):
    """Return the name of the new scheme's variant, or None when the library has none."""
    return next((name for name in variant_options if name not in (OLD, EULER)), None)


def latency_settings(variant_options):
    """
    Return the settings of the latency study: variant name and compensation.

    Returns
    -------
    list of tuple
        ``(variant, compensated)`` for the old default and the new scheme, each with and
        without the latency compensation; empty when the library has no latency setting.

    """
    if not {'pose_latency', 'latency_compensation'} <= sampled_parameters():
        return []
    chosen = [name for name in (OLD, new_variant(variant_options)) if name is not None]
    return [(variant, compensated) for variant in chosen for compensated in (False, True)]


_SCENARIOS = {}


def scenario_named(name):
    """Load a scenario once per process."""
    if name not in _SCENARIOS:
        _SCENARIOS[name] = load_scenario(name)
    return _SCENARIOS[name]


def run_continuous(task):
    """
    Run the continuous loop of one scenario; return its logged times and ``err_norm``.

    Parameters
    ----------
    task : tuple
        ``(scenario name, duration [s])``.

    Returns
    -------
    dict
        ``t``, ``err_norm`` (arrays) and ``wall_time`` [s].

    """
    name, duration = task
    result = simulate_continuous(scenario_named(name), duration=duration,
                                 output_step=CONTINUOUS_STEP)
    return {'t': result.columns['t'], 'err_norm': result.columns['err_norm'],
            'wall_time': result.wall_time}


def run_sampled(task):
    """
    Run one sampled loop; report divergence instead of raising.

    Parameters
    ----------
    task : tuple
        ``(scenario name, rate [Hz], options of simulate_sampled, duration [s])``.

    Returns
    -------
    dict
        ``status`` (``ok`` or ``diverged``), ``t`` and ``err_norm`` (arrays, when ok),
        ``reason`` (when diverged), ``wall_time`` [s].

    """
    name, rate, options, duration = task
    started = time.perf_counter()
    try:
        with np.errstate(over='raise', divide='raise', invalid='raise'):
            result = simulate_sampled(scenario_named(name), rate, duration=duration, **options)
    except ARITHMETIC_ERRORS as error:
        return {'status': 'diverged', 'reason': f'{type(error).__name__}: {error}',
                'wall_time': time.perf_counter() - started}
    columns = result.columns
    wall = time.perf_counter() - started
    if not all(np.all(np.isfinite(values)) for values in columns.values()):
        return {'status': 'diverged', 'reason': 'non-finite value', 'wall_time': wall}
    return {'status': 'ok', 't': columns['t'], 'err_norm': columns['err_norm'],
            'wall_time': wall}


def deviation(continuous, sampled, after=0.0):
    """
    Return the largest ``|err_norm(sampled) - err_norm(continuous)|`` at the sampled times.

    Parameters
    ----------
    continuous, sampled : dict
        Outputs of :func:`run_continuous` and :func:`run_sampled` (status ``ok``).
    after : float
        Only the sampled times ``t >= after`` count [s].

    Returns
    -------
    tuple
        ``(deviation, time of it [s], interpolated)``; ``interpolated`` is True when some
        sampled time is not a continuous row and the continuous run was interpolated; all None
        when no sampled time is late enough.

    """
    late = sampled['t'] >= after
    if not late.any():
        return None, None, None
    t = sampled['t'][late]
    index = np.rint(t / CONTINUOUS_STEP).astype(int)
    index = np.clip(index, 0, continuous['t'].size - 1)
    exact = np.abs(continuous['t'][index] - t) < 1e-9
    if exact.all():
        reference = continuous['err_norm'][index]
    else:
        reference = np.interp(t, continuous['t'], continuous['err_norm'])
    difference = np.abs(sampled['err_norm'][late] - reference)
    worst = int(np.argmax(difference))
    return float(difference[worst]), float(t[worst]), not bool(exact.all())


def fitted_order(rates, deviations):
    """
    Fit the order: the least-squares slope of ``log deviation`` against ``log dt``.

    Parameters
    ----------
    rates, deviations : sequence of float
        Rates [Hz] and deviations; entries that are None or not positive are left out.

    Returns
    -------
    float or None
        The order, or None with fewer than two usable points.

    """
    points = [(math.log(1.0 / r), math.log(d)) for r, d in zip(rates, deviations)
              if d is not None and d > 0.0]
    if len(points) < 2:
        return None
    x, y = np.array(points).T
    return float(np.polyfit(x, y, 1)[0])


class Runner:
    """Run tasks serially or on a pool of at most two processes."""

    def __init__(self, jobs):
        """Start the pool when ``jobs > 1``."""
        if not 1 <= jobs <= 2:
            raise ValueError(f'jobs must be 1 or 2 (two cores shared), got {jobs}')
        self.pool = multiprocessing.Pool(jobs) if jobs > 1 else None

    def run_all(self, function, tasks):
        """Return ``[function(task) for task in tasks]``."""
        if self.pool is None:
            return [function(task) for task in tasks]
        return self.pool.map(function, tasks, chunksize=1)

    def close(self):
        """Wait for the pool's processes to end."""
        if self.pool is not None:
            self.pool.close()
            self.pool.join()

    def terminate(self):
        """Stop the pool's processes now (on an error or an interrupt)."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()


def single_substep_rate():
    """Return the rate [Hz] from which ``rk4-foh-substeps`` is ``rk4-foh`` (one substep)."""
    return 1.0 / observer.OBSERVER_SUBSTEP


def shared_runs(variant_options, rates):
    """
    Return the runs that one variant shares with another, by construction of the library.

    ``rk4-foh-substeps`` takes one substep, hence is ``rk4-foh`` exactly, from
    :func:`single_substep_rate` up: its runs at the rates above the lowest such one are taken
    from the rk4-foh variant of the same scheme, once the lowest one has been checked equal.

    Returns
    -------
    dict
        ``(variant, rate)`` to ``(variant it equals, rate checked)``.

    """
    shared = {}
    for variant, options in variant_options.items():
        if options.get('observer_method') != SUBSTEPS:
            continue
        twin = next(name for name, other in variant_options.items()
                    if other == {**options, 'observer_method': 'rk4-foh'})
        single = sorted(rate for rate in rates if rate >= single_substep_rate())
        for rate in single[1:]:
            shared[(variant, rate)] = (twin, single[0])
    return shared


def rate_scaling(runner, scenarios, variant_options, rates, durations, continuous):
    """
    Measure the deviation from the continuous run at every rate, for every variant.

    Returns
    -------
    list of dict
        One row per scenario, variant and rate. A row of :func:`shared_runs` is a copy
        (``same_as`` names the variant), made only if the checked rate gave the same
        deviation bit for bit; otherwise the run is made.

    """
    shared = shared_runs(variant_options, rates)
    keys = [(name, variant, rate) for name in scenarios for variant in variant_options
            for rate in rates]
    done = {}
    for attempt in ('first', 'unshared'):
        todo = [key for key in keys if key not in done and (
            attempt == 'unshared' or (key[1], key[2]) not in shared)]
        tasks = [(name, rate, variant_options[variant], durations[name])
                 for name, variant, rate in todo]
        for key, outcome in zip(todo, runner.run_all(run_sampled, tasks)):
            done[key] = sampled_row(key, outcome, durations, continuous)
        for name, variant, rate in keys:
            if (name, variant, rate) in done or (variant, rate) not in shared:
                continue
            twin, checked = shared[(variant, rate)]
            if done[(name, variant, checked)]['max_deviation'] == done[
                    (name, twin, checked)]['max_deviation']:
                done[(name, variant, rate)] = {**done[(name, twin, rate)], 'variant': variant,
                                               'same_as': twin, 'wall_time': 0.0}
    return [done[key] for key in keys]


def sampled_row(key, outcome, durations, continuous):
    """Return the rate-scaling row of one sampled run."""
    name, variant, rate = key
    row = {'scenario': name, 'variant': variant, 'rate_hz': rate, 'duration': durations[name],
           'status': outcome['status'], 'max_deviation': None, 'at_t': None,
           'interpolated': None, 'final_err_norm': None, 'peak_err_norm': None,
           'continuous_final_err_norm': float(continuous[name]['err_norm'][-1]),
           'reason': outcome.get('reason'), 'wall_time': outcome['wall_time'], 'same_as': None}
    if outcome['status'] == 'ok':
        value, at, interpolated = deviation(continuous[name], outcome)
        row.update(max_deviation=value, at_t=at, interpolated=interpolated,
                   final_err_norm=float(outcome['err_norm'][-1]),
                   peak_err_norm=float(np.max(outcome['err_norm'])))
    log(f'{name} {variant} {rate:g} Hz: {row["status"]} {row["max_deviation"]} '
        f'({row["wall_time"]:.2f} s)')
    return row


def orders(rows, fit_rates):
    """Return the fitted order of every scenario and variant of the rate-scaling rows."""
    fitted = []
    groups = {}
    for row in rows:
        groups.setdefault((row['scenario'], row['variant']), []).append(row)
    for (name, variant), group in groups.items():
        chosen = [row for row in group if row['rate_hz'] in fit_rates]
        fitted.append({'scenario': name, 'variant': variant,
                       'fit_rates_hz': [row['rate_hz'] for row in chosen],
                       'order': fitted_order([row['rate_hz'] for row in chosen],
                                             [row['max_deviation'] for row in chosen])})
    return fitted


def lowest_rate(name, variant, options, duration, continuous, scan_rates, bisection_ratio,
                known=()):
    """
    Find the lowest rate at which a scenario still converges: scan down, then bisect.

    Parameters
    ----------
    name : str
        Scenario.
    variant : str
        Variant name (for the report).
    options : dict
        Keyword arguments of ``simulate_sampled``.
    duration : float
        Simulated time [s].
    continuous : dict
        Output of :func:`run_continuous` for the scenario.
    scan_rates : sequence of float
        Rates scanned, highest first [Hz].
    bisection_ratio : float
        The bisection stops when the passing and the failing rate are closer than this
        ratio.
    known : sequence of dict
        Rows of :func:`rate_scaling` for this scenario and variant (same duration): their
        rates are not run again.

    Returns
    -------
    dict
        ``lowest_rate_hz`` (None when the highest scanned rate fails), ``failing_rate_hz``
        (the rate just below it found not to converge, None when every scanned rate
        converges), the deviation from the continuous run at the lowest rate, the rates
        checked and their final errors (``diverged`` for a run that diverged).

    """
    continuous_final = float(continuous['err_norm'][-1])
    limit = CONVERGENCE_FACTOR * continuous_final
    known = {row['rate_hz']: row for row in known}
    finals, deviations = {}, {}

    def check(rate):
        if rate in known:
            row = known[rate]
            finals[rate] = row['status'] if row['status'] != 'ok' else row['final_err_norm']
            deviations[rate] = (row['max_deviation'], row['at_t'], row['interpolated'])
        else:
            outcome = run_sampled((name, rate, options, duration))
            finals[rate] = outcome['status']
            if outcome['status'] == 'ok':
                finals[rate] = float(outcome['err_norm'][-1])
                deviations[rate] = deviation(continuous, outcome)
        return finals[rate] != 'diverged' and finals[rate] <= limit

    passing = failing = None
    for rate in scan_rates:
        if not check(rate):
            failing = rate
            break
        passing = rate
    if passing is not None and failing is not None:
        while passing / failing > bisection_ratio:
            middle = math.sqrt(passing * failing)
            if check(middle):
                passing = middle
            else:
                failing = middle
    log(f'{name} {variant}: lowest converging rate {passing}, fails at {failing}')
    worst = (None, None, None) if passing is None else deviations[passing]
    return {'scenario': name, 'variant': variant, 'duration': duration,
            'continuous_final_err_norm': continuous_final, 'lowest_rate_hz': passing,
            'failing_rate_hz': failing, 'max_deviation': worst[0], 'at_t': worst[1],
            'interpolated': worst[2], 'scan_rates_hz': list(scan_rates),
            'runs': [{'rate_hz': rate, 'final_err_norm': final}
                     for rate, final in sorted(finals.items())]}


def lowest_rate_task(task):
    """Run :func:`lowest_rate` on a tuple of its arguments (for the pool)."""
    return lowest_rate(*task)


def latency_study(runner, scenarios, latencies_ms, delay_latencies_ms, durations, continuous,
                  variant_options):
    """
    Measure the final and peak error and the deviation against the pose latency.

    Returns
    -------
    list of dict
        One row per scenario, setting of :func:`latency_settings` and latency, and, for the
        latencies of ``delay_latencies_ms``, with a computation delay of one period; empty
        when the library has no latency setting. ``final_ratio`` and ``deviation_ratio``
        divide by the same setting's run without latency nor delay.

    """
    tasks, keys = [], []
    cases = [(latency, False) for latency in latencies_ms] + [
        (latency, True) for latency in delay_latencies_ms]
    for name in scenarios:
        for variant, compensated in latency_settings(variant_options):
            for latency, delayed in cases:
                options = {**variant_options[variant], 'pose_latency': latency / 1000.0,
                           'latency_compensation': compensated, 'computation_delay': delayed}
                tasks.append((name, LATENCY_RATE, options, durations[name]))
                keys.append((name, variant, compensated, latency, delayed))
    rows = []
    for key, outcome in zip(keys, runner.run_all(run_sampled, tasks)):
        name, variant, compensated, latency, delayed = key
        row = {'scenario': name, 'variant': variant, 'compensated': compensated,
               'rate_hz': LATENCY_RATE, 'latency_ms': latency, 'computation_delay': delayed,
               'status': outcome['status'],
               'final_err_norm': None, 'peak_err_norm': None, 'max_deviation': None,
               'at_t': None, 'late_deviation': None, 'final_ratio': None,
               'deviation_ratio': None,
               'continuous_final_err_norm': float(continuous[name]['err_norm'][-1]),
               'reason': outcome.get('reason'), 'wall_time': outcome['wall_time']}
        if outcome['status'] == 'ok':
            value, at, _ = deviation(continuous[name], outcome)
            row.update(final_err_norm=float(outcome['err_norm'][-1]),
                       peak_err_norm=float(np.max(outcome['err_norm'])),
                       max_deviation=value, at_t=at,
                       late_deviation=deviation(continuous[name], outcome, LATE_T)[0])
        log(f'{name} {variant} latency {latency:g} ms delay={delayed} '
            f'compensated={compensated}: {row["status"]} final {row["final_err_norm"]}')
        rows.append(row)
    for row in rows:
        base = [other for other in rows if other['latency_ms'] == 0.0
                and not other['computation_delay'] and all(
            other[field] == row[field] for field in ('scenario', 'variant', 'compensated'))]
        if base and base[0]['status'] == row['status'] == 'ok':
            row['final_ratio'] = row['final_err_norm'] / base[0]['final_err_norm']
            if base[0]['max_deviation'] > 0.0:
                row['deviation_ratio'] = row['max_deviation'] / base[0]['max_deviation']
    return rows


def number(value, digits=3):
    """Format a number for a table: ``-`` for None, ``g`` with ``digits`` digits."""
    if value is None:
        return '-'
    if isinstance(value, str):
        return value
    return f'{value:.{digits}g}'


def markdown_table(header, rows, text_columns=1):
    """Return a Markdown table; the first ``text_columns`` left-aligned, the others right."""
    lines = ['| ' + ' | '.join(header) + ' |',
             '|' + '|'.join(['---'] * text_columns + ['---:'] * (len(header) - text_columns))
             + '|']
    lines += ['| ' + ' | '.join(str(cell) for cell in row) + ' |' for row in rows]
    return '\n'.join(lines)


def rate_table(rows, fitted, scenario, rates):
    """Markdown table of the deviations of one scenario: a row per variant."""
    header = ['variant'] + [f'{rate:g} Hz' for rate in rates] + ['fitted order']
    body = []
    for entry in fitted:
        if entry['scenario'] != scenario:
            continue
        cells = [entry['variant']]
        for rate in rates:
            match = [row for row in rows if row['scenario'] == scenario
                     and row['variant'] == entry['variant'] and row['rate_hz'] == rate]
            row = match[0]
            cell = 'diverged' if row['status'] == 'diverged' else number(row['max_deviation'])
            cells.append(cell + ' (=)' if row.get('same_as') else cell)
        cells.append(number(entry['order'], 2))
        body.append(cells)
    return markdown_table(header, body)


def lowest_rate_cell(entry):
    """Return the lowest converging rate for a table, saying when the scan hit its end."""
    lowest = entry['lowest_rate_hz']
    if lowest is None:
        return f'none up to {entry["scan_rates_hz"][0]:g}'
    if entry['failing_rate_hz'] is None:
        return f'{lowest:.3g} or lower (lowest scanned)'
    return f'{lowest:.3g}'


def lowest_rate_table(results):
    """Markdown table of the lowest converging rates."""
    body = []
    for entry in results:
        body.append([entry['scenario'], entry['variant'],
                     number(entry['continuous_final_err_norm']),
                     lowest_rate_cell(entry),
                     number(entry['failing_rate_hz']), number(entry['max_deviation']),
                     number(entry['at_t'])])
    return markdown_table(['scenario', 'variant', 'continuous final err_norm',
                           'lowest converging rate [Hz]', 'fails at [Hz]',
                           'max deviation at the lowest rate', 'at t [s]'], body, 2)


def latency_case(row):
    """Return the column name of a latency row: its latency, and the delay if any."""
    label = f'{row["latency_ms"]:g} ms'
    return label + ' + delay' if row['computation_delay'] else label


def latency_table(rows, scenario):
    """
    Markdown table of the latency study of one scenario.

    A row per variant, compensation and quantity (final ``err_norm``, largest deviation from
    the continuous run, the same from ``LATE_T`` on, peak ``err_norm``), a column per latency
    (``+ delay``: with a computation delay of one period).
    """
    rows = [row for row in rows if row['scenario'] == scenario]
    cases = list(dict.fromkeys(latency_case(row) for row in rows))
    settings = dict.fromkeys((row['variant'], row['compensated']) for row in rows)
    quantities = (('final err_norm', 'final_err_norm'), ('max deviation', 'max_deviation'),
                  (f'max deviation, t >= {LATE_T:g} s', 'late_deviation'),
                  ('peak err_norm', 'peak_err_norm'))
    body = []
    for variant, compensated in settings:
        chosen = {latency_case(row): row for row in rows
                  if row['variant'] == variant and row['compensated'] == compensated}
        for label, field in quantities:
            body.append([variant, 'yes' if compensated else 'no', label] + [
                'diverged' if chosen[case]['status'] == 'diverged'
                else number(chosen[case][field]) for case in cases])
    return markdown_table(['scheme', 'compensated', 'quantity'] + cases, body, 3)


def goals(study):
    """
    Return the goals of issue 10 as Markdown lines: deviation at 100 Hz, latency of 20 ms.

    Returns
    -------
    list of str
        One line per goal and scenario that the study has numbers for.

    """
    lines = []
    new = new_variant(study['variants'])
    for row in study.get('rate_scaling', []):
        if row['variant'] == new and row['rate_hz'] == GOAL_RATE:
            met = row['status'] == 'ok' and row['max_deviation'] <= GOAL_DEVIATION
            lines.append(f'- {row["scenario"]}, {new}, {GOAL_RATE:g} Hz: max deviation '
                         f'{number(row["max_deviation"])} (goal <= {GOAL_DEVIATION:g}: '
                         f'{"met" if met else "not met"})')
    for row in study.get('latency', []):
        if (row['variant'] == new and row['compensated'] and row['latency_ms'] == 20.0
                and not row['computation_delay']):
            met = row['final_ratio'] is not None and row['final_ratio'] <= 2.0
            lines.append(f'- {row["scenario"]}, {new}, compensated, 20 ms: final err_norm '
                         f'{number(row["final_ratio"])} x the latency-free one (goal <= 2: '
                         f'{"met" if met else "not met"}), max deviation '
                         f'{number(row["deviation_ratio"])} x')
    return lines


def plot_rate_scaling(rows, scenarios, path):
    """Log-log plot of the deviation against the rate, one panel per scenario."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(scenarios), figsize=(4.2 * len(scenarios), 3.6),
                                squeeze=False)
    for ax, name in zip(axes[0], scenarios):
        for variant in dict.fromkeys(row['variant'] for row in rows):
            points = [(row['rate_hz'], row['max_deviation']) for row in rows
                      if row['scenario'] == name and row['variant'] == variant
                      and row['status'] == 'ok' and row['max_deviation'] > 0.0]
            if points:
                x, y = np.array(points).T
                ax.loglog(x, y, 'o-', label=variant)
        if name in PAPER_SCENARIOS:
            ax.loglog([GOAL_RATE], [GOAL_DEVIATION], 'k*', markersize=10,
                      label='goal of issue 10')
        ax.set_title(name)
        ax.set_xlabel('rate [Hz]')
        ax.grid(True, which='both', alpha=0.3)
    axes[0][0].set_ylabel('max |err_norm sampled - continuous|')
    axes[0][0].legend(fontsize='small')
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)


def plot_latency(rows, scenarios, path):
    """Plot final error and deviation against the pose latency: a column per scenario."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, len(scenarios), figsize=(3.3 * len(scenarios), 5.6),
                                squeeze=False, sharex=True)
    settings = dict.fromkeys((row['variant'], row['compensated']) for row in rows)
    for column, name in enumerate(scenarios):
        for variant, compensated in settings:
            points = [(row['latency_ms'], row['final_err_norm'], row['max_deviation'])
                      for row in rows if row['scenario'] == name and row['variant'] == variant
                      and row['compensated'] == compensated and row['status'] == 'ok'
                      and not row['computation_delay']]
            if not points:
                continue
            x, final, worst = np.array(points).T
            label = f'{variant}, {"compensated" if compensated else "not compensated"}'
            axes[0][column].semilogy(x, final, 'o-', label=label)
            axes[1][column].semilogy(x, worst, 's-', label=label)
        axes[0][column].set_title(f'{name}, {LATENCY_RATE:g} Hz')
        axes[1][column].set_xlabel('pose latency [ms]')
        for ax in axes[:, column]:
            ax.grid(True, which='both', alpha=0.3)
    axes[0][0].set_ylabel('final err_norm')
    axes[1][0].set_ylabel('max |err_norm sampled - continuous|')
    axes[0][0].legend(fontsize='x-small')
    figure.tight_layout()
    figure.savefig(path, dpi=64)
    plt.close(figure)


def write_csv(path, rows, fields):
    """Write rows (dicts) as CSV with the given columns."""
    with open(path, 'w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=fields, extrasaction='ignore')
        writer.writeheader()
        writer.writerows(rows)


def git_commit():
    """Return the commit of the working tree, ``+dirty`` when it has changes, or None."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=root, capture_output=True,
                                text=True, timeout=30, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=root, capture_output=True, text=True, timeout=30,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ('+dirty' if dirty else '')


def build_parser():
    """Return the argument parser."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', required=True, help='output folder (JSON, CSV, PNG)')
    parser.add_argument('--figures', default=None,
                        help='also write the PNG plots into this folder')
    parser.add_argument('--scenarios', nargs='+', default=None,
                        help='scenarios (default: paper-1 paper-2 circle figure_eight '
                        'parking)')
    parser.add_argument('--quick', action='store_true',
                        help='smoke mode: rates 50, 100, 200 Hz, 3 s runs, coarse scan')
    parser.add_argument('--skip', nargs='*', default=(),
                        choices=('rates', 'lowest', 'latency'), help='studies to leave out')
    parser.add_argument('--replot', action='store_true',
                        help='simulate nothing: rewrite the CSV files and plots and reprint the '
                        'tables from the study.json in --out')
    parser.add_argument('--jobs', type=int, default=1,
                        help='simulations at a time, 1 or 2 (default 1)')
    return parser


def main(argv=None):
    """Run the studies; return the exit code."""
    args = build_parser().parse_args(argv)
    if args.replot:
        return replot(Path(args.out), args.figures)
    scenarios = tuple(args.scenarios or PAPER_SCENARIOS + CONFIG_SCENARIOS)
    rates = QUICK_RATES if args.quick else RATES
    fit_rates = QUICK_FIT_RATES if args.quick else FIT_RATES
    scan_rates = QUICK_SCAN_RATES if args.quick else SCAN_RATES
    latencies = QUICK_LATENCIES_MS if args.quick else LATENCIES_MS
    delay_latencies = QUICK_DELAY_LATENCIES_MS if args.quick else DELAY_LATENCIES_MS
    bisection_ratio = QUICK_BISECTION_RATIO if args.quick else BISECTION_RATIO
    durations = {name: QUICK_DURATION if args.quick else scenario_named(name).duration
                 for name in scenarios}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure_dirs = [out] + ([Path(args.figures)] if args.figures else [])
    for folder in figure_dirs:
        folder.mkdir(parents=True, exist_ok=True)
    variant_options = variants()
    started = time.perf_counter()
    runner = Runner(args.jobs)
    try:
        outcomes = runner.run_all(run_continuous, [(name, durations[name]) for name in scenarios])
        continuous = dict(zip(scenarios, outcomes))
        study = {'command': ' '.join(['bench/sampled_study.py'] + sys.argv[1:]),
                 'commit': git_commit(), 'quick': args.quick, 'scenarios': list(scenarios),
                 'durations': durations, 'variants': variant_options,
                 'continuous': {'method': 'DOP853', 'rtol': 1e-10, 'atol': 1e-10,
                                'output_step': CONTINUOUS_STEP},
                 'fit_rates_hz': list(fit_rates), 'scan_rates_hz': list(scan_rates),
                 'bisection_ratio': bisection_ratio,
                 'convergence_factor': CONVERGENCE_FACTOR}
        if 'rates' not in args.skip:
            study['rate_scaling'] = rate_scaling(runner, scenarios, variant_options, rates,
                                                 durations, continuous)
            study['orders'] = orders(study['rate_scaling'], fit_rates)
        if 'lowest' not in args.skip:
            known = study.get('rate_scaling', [])
            tasks = [(name, variant, variant_options[variant], durations[name],
                      continuous[name], scan_rates, bisection_ratio,
                      [row for row in known if row['scenario'] == name
                       and row['variant'] == variant])
                     for name in scenarios for variant in variant_options]
            study['lowest_rate'] = runner.run_all(lowest_rate_task, tasks)
        if 'latency' not in args.skip:
            study['latency'] = latency_study(runner, scenarios, latencies, delay_latencies,
                                             durations, continuous, variant_options)
    except BaseException:
        runner.terminate()
        raise
    runner.close()
    study['wall_time'] = time.perf_counter() - started
    write_outputs(study, out, figure_dirs, scenarios, rates)
    print_markdown(study, scenarios, rates)
    return 0


def replot(out, figures):
    """Rewrite the CSV files and plots and reprint the tables of a finished study."""
    study = json.loads((out / 'study.json').read_text())
    figure_dirs = [out] + ([Path(figures)] if figures else [])
    for folder in figure_dirs:
        folder.mkdir(parents=True, exist_ok=True)
    rates = sorted({row['rate_hz'] for row in study.get('rate_scaling', [])})
    write_outputs(study, out, figure_dirs, study['scenarios'], rates)
    print_markdown(study, study['scenarios'], rates)
    return 0


def write_outputs(study, out, figure_dirs, scenarios, rates):
    """Write study.json, the CSV files and the plots."""
    (out / 'study.json').write_text(json.dumps(study, indent=1, default=float) + '\n')
    if 'rate_scaling' in study:
        write_csv(out / 'rate_scaling.csv', study['rate_scaling'],
                  ['scenario', 'variant', 'rate_hz', 'status', 'max_deviation', 'at_t',
                   'final_err_norm', 'peak_err_norm', 'continuous_final_err_norm',
                   'same_as', 'wall_time'])
        write_csv(out / 'orders.csv', study['orders'], ['scenario', 'variant', 'order'])
        papers = [name for name in scenarios if name in PAPER_SCENARIOS]
        others = [name for name in scenarios if name not in PAPER_SCENARIOS]
        for folder in figure_dirs:
            for names, file_name in ((papers, 'rate_scaling_paper.png'),
                                     (others, 'rate_scaling_configs.png')):
                if names:
                    plot_rate_scaling(study['rate_scaling'], names, folder / file_name)
    if 'lowest_rate' in study:
        write_csv(out / 'lowest_rate.csv', study['lowest_rate'],
                  ['scenario', 'variant', 'continuous_final_err_norm', 'lowest_rate_hz',
                   'failing_rate_hz', 'max_deviation', 'at_t', 'interpolated'])
    if study.get('latency'):
        write_csv(out / 'latency.csv', study['latency'],
                  ['scenario', 'variant', 'compensated', 'rate_hz', 'latency_ms',
                   'computation_delay', 'status',
                   'final_err_norm', 'final_ratio', 'peak_err_norm', 'max_deviation',
                   'deviation_ratio', 'at_t', 'late_deviation'])
        for folder in figure_dirs:
            plot_latency(study['latency'], scenarios, folder / 'latency.png')


def print_markdown(study, scenarios, rates):
    """Print the tables of the study as Markdown."""
    print(f'Output of `{study["command"]}` at commit {study["commit"]}, '
          f'{study["wall_time"]:.0f} s.\n')
    if 'rate_scaling' in study:
        print('### Rate scaling: max |err_norm sampled - err_norm continuous|\n')
        for name in scenarios:
            print(f'{name} ({study["durations"][name]:g} s; order fitted over '
                  f'{", ".join(f"{r:g}" for r in study["fit_rates_hz"])} Hz):\n')
            print(rate_table(study['rate_scaling'], study['orders'], name, rates) + '\n')
        if any(row.get('same_as') for row in study['rate_scaling']):
            print(f'(=): the run of the same scheme with rk4-foh, which {SUBSTEPS} is exactly '
                  f'from {single_substep_rate():g} Hz up (one substep; equal at the lowest '
                  'such rate in this run).\n')
    if 'lowest_rate' in study:
        print('### Lowest converging rate (final err_norm <= '
              f'{CONVERGENCE_FACTOR:g} x continuous)\n')
        print(lowest_rate_table(study['lowest_rate']) + '\n')
    if 'latency' in study:
        print(f'### Pose latency at {LATENCY_RATE:g} Hz\n')
        if not study['latency']:
            print('The library has no pose-latency setting yet.\n')
        for name in scenarios:
            if any(row['scenario'] == name for row in study['latency']):
                print(f'{name}:\n')
                print(latency_table(study['latency'], name) + '\n')
    lines = goals(study)
    if lines:
        print('### Goals of issue 10\n')
        print('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
