#!/usr/bin/env python3
"""
The paper's law against the baselines of ofc_robot/baselines.py (issue 11, part 3).

For each scenario (paper-1, paper-2, circle, figure-eight, parking) and each controller
(``paper``, ``state-feedback``, ``kanayama-pi``), all sampled at ``--rate`` Hz:

* a nominal run (``simulate_sampled``, the paper's law by the ``zoh`` scheme): the tracking
  error at 1, 5, 10 and 20 s and at the end, the final position and heading errors, the torque
  effort ``int (tau_1^2 + tau_2^2) dt`` and the peak torque;
* a seeded Monte Carlo study (``simulate_batch``, ``--runs`` runs): every plant parameter of
  ``MISMATCHED`` drawn uniformly within ``+-spread`` of its nominal value, the same draws for
  every controller; the observer and the controllers keep the nominal model. A run succeeds
  when it stays finite and its final error is below ``SUCCESS_ERROR``; it diverges when it
  becomes non-finite or ends with a larger error than it started with;
* the circle with Gaussian pose noise (``NOISE_STD``, nominal plant, ``--runs`` seeds): what
  differentiating a noisy pose does to the wheel loops, against the observer;
* the default study of ``ofc-study`` (``config/studies/paper_1_mismatch.yaml``: paper-1,
  +-20 % on ``m_c, I_c, d11, d22, a, r, b``, success when ``err_norm < 0.05`` at 29.9 s, before
  the impact) with each controller, ``--study-runs`` runs;
* the paper's law alone over a longer horizon (``LONG_HORIZONS``) where it regulates to a
  fixed pose, to show how slowly.

The error is ``sqrt(x_e^2 + y_e^2 + wrap(phi_e)^2)`` with the heading error wrapped to
(-pi, pi]: Kanayama's law sees the heading through sin and cos and may settle a whole turn
away, which is the same pose. The torque is held over each period, so the effort is the sum
of ``tau^2 dt`` over the periods, exactly.

Writes ``summary.json``, ``table.md`` and the plots ``nominal_<scenario>.png`` (error and
torque against time) and ``monte_carlo.png`` (median and 5-95 % of the error) into ``--out``.
Run from the repository root::

    nice -n 10 timeout 1500 .venv/bin/python bench/comparison.py --out results/comparison
    nice -n 10 timeout 300 .venv/bin/python bench/comparison.py --quick --out results/quick

"""

import argparse
from dataclasses import replace
import json
import math
from pathlib import Path
import sys
import time

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402, I100
import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_robot.baselines import CONTROLLERS, WheelSpeedPI  # noqa: E402
from ofc_robot.batch import BatchRun, simulate_batch  # noqa: E402
from ofc_robot.scenario import load_scenario  # noqa: E402
from ofc_robot.simulation import simulate_sampled  # noqa: E402
from ofc_robot.study import load_study, run_study, summarize  # noqa: E402

SCENARIOS = ('paper-1', 'paper-2', 'circle', 'figure-eight', 'parking')
TIMES = (1.0, 5.0, 10.0, 20.0)
# Parameters of model (1) drawn around their nominal values (issue 11: m, I, d11, d22, a, r, b).
MISMATCHED = ('m_c', 'm_w', 'I_c', 'I_w', 'I_m', 'a', 'd11', 'd22', 'r', 'b')
SUCCESS_ERROR = 0.1  # [m and rad combined]
RECORDED = ('x_e', 'y_e', 'phi_e', 'tau_1', 'tau_2')
# The paper's law sampled at t_k, as the baselines are sampled (simulate_batch and
# simulate_sampled are given it; a baseline ignores it).
SCHEME = 'zoh'
NOISE_STD = (1e-3, 1e-3, 1e-3)  # [m, m, rad]
LONG_HORIZONS = {'parking': (120.0, 300.0, 600.0), 'paper-1': (60.0, 120.0, 300.0),
                 'paper-2': (100.0, 200.0, 300.0)}


def build_parser():
    """Return the argument parser."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default='results/comparison', help='output folder')
    parser.add_argument('--rate', type=float, default=100.0, help='control rate [Hz]')
    parser.add_argument('--runs', type=int, default=100, help='Monte Carlo runs per case')
    parser.add_argument('--spread', type=float, default=0.2,
                        help='relative half-width of the uniform mismatch (0.2 is +-20 %%)')
    parser.add_argument('--seed', type=int, default=2004, help='seed of the mismatch draws')
    parser.add_argument('--study-runs', type=int, default=1000,
                        help='runs of the default study of ofc-study per controller')
    parser.add_argument('--quick', action='store_true',
                        help='8 Monte Carlo runs per case instead of --runs, 20 instead of '
                        '--study-runs (a smoke run)')
    return parser


def tracking_error(columns):
    """Return the error with the heading wrapped, and its position and heading parts."""
    position = np.hypot(columns['x_e'], columns['y_e'])
    heading = np.angle(np.exp(1j * np.asarray(columns['phi_e'])))
    return np.hypot(position, heading), position, np.abs(heading)


def effort_and_peak(columns, dt):
    """Return ``sum (tau_1^2 + tau_2^2) dt`` over the held periods [N^2 m^2 s] and the peak."""
    tau_1, tau_2 = np.asarray(columns['tau_1']), np.asarray(columns['tau_2'])
    held = (tau_1[..., :-1] ** 2 + tau_2[..., :-1] ** 2).sum(axis=-1) * dt
    peak = np.maximum(np.abs(tau_1).max(axis=-1), np.abs(tau_2).max(axis=-1))
    return held, peak


def nominal(scenario, controller, rate):
    """Run one nominal case; return its metrics and the curves to plot."""
    # A baseline takes no scheme: it computes its torque at t_k from the newest pose.
    scheme = {'scheme': SCHEME} if controller == 'paper' else {}
    result = simulate_sampled(scenario, rate_hz=rate, controller=controller, **scheme)
    columns = result.columns
    t = columns['t']
    error, position, heading = tracking_error(columns)
    effort, peak = effort_and_peak(columns, 1.0 / rate)
    metrics = {
        'error_at': {f'{time:g}': float(error[int(np.argmin(np.abs(t - time)))])
                     for time in TIMES if time <= t[-1]},
        'error_end': float(error[-1]),
        'position_error_end': float(position[-1]),
        'heading_error_end': float(heading[-1]),
        'effort': float(effort),
        'peak_torque': float(peak),
        'wall_time_s': result.wall_time,
    }
    curves = {'t': t, 'error': error,
              'torque': np.maximum(np.abs(columns['tau_1']), np.abs(columns['tau_2']))}
    return metrics, curves


def mismatched_plants(robot, count, spread, seed):
    """Return ``count`` plants with the fields of ``MISMATCHED`` scaled by U(1 - s, 1 + s)."""
    rng = np.random.default_rng(seed)
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(count, len(MISMATCHED)))
    return [replace(robot, **{name: getattr(robot, name) * float(f)
                              for name, f in zip(MISMATCHED, row)}) for row in factors]


def monte_carlo(scenario, controller, plants, rate):
    """Run the study of one case; return its metrics and the error percentiles."""
    runs = [BatchRun(scenario, plant_robot=plant) for plant in plants]
    started = time.perf_counter()
    batch = simulate_batch(runs, rate_hz=rate, record=RECORDED, on_non_finite='flag',
                           controller=controller, scheme=SCHEME)
    wall = time.perf_counter() - started
    error, _, _ = tracking_error(batch.columns)
    finite = np.all(np.isfinite(error), axis=1)
    final = np.where(finite, error[:, -1], np.inf)
    _, peak = effort_and_peak(batch.columns, 1.0 / rate)
    success = finite & (final < SUCCESS_ERROR)
    diverged = ~finite | (final > error[:, 0])
    # The smaller of the two wheels' damping ratios, plant over model, of each run.
    damping = np.array([min(p.d11 / scenario.robot.d11, p.d22 / scenario.robot.d22)
                        for p in plants])
    with np.errstate(all='ignore'):
        percentiles = np.nanpercentile(error, (5.0, 50.0, 95.0), axis=0)
    metrics = {
        'runs': len(runs),
        'success_rate': float(success.mean()),
        'diverged_rate': float(diverged.mean()),
        # The largest of those ratios among the diverged runs (None when none diverged).
        'diverged_damping_ratio_max': float(damping[diverged].max()) if diverged.any() else None,
        'converged_damping_ratio_min': float(damping[~diverged].min()) if not diverged.all()
        else None,
        'failed_runs': len(batch.failures),
        'final_error_median': float(np.median(final)),
        'final_error_p95': float(np.percentile(final, 95.0)),
        'peak_torque_p95': float(np.nanpercentile(peak, 95.0)),
        'over_torque_limit': float(np.mean(peak > WheelSpeedPI().torque_limit)),
        'wall_time_s': wall,
    }
    return metrics, {'t': batch.t, 'percentiles': percentiles}


def noise_study(scenario, controller, count, seed, rate):
    """Run the circle with pose noise; return the final error, the effort and the chatter."""
    runs = [BatchRun(scenario, pose_noise_std=NOISE_STD, noise_seed=seed + i)
            for i in range(count)]
    batch = simulate_batch(runs, rate_hz=rate, record=RECORDED, on_non_finite='flag',
                           controller=controller, scheme=SCHEME)
    error, _, _ = tracking_error(batch.columns)
    effort, _ = effort_and_peak(batch.columns, 1.0 / rate)
    steps = np.diff(batch.columns['tau_1'], axis=1)
    return {'runs': count, 'failed_runs': len(batch.failures),
            'final_error_median': float(np.median(error[:, -1])),
            'effort_median': float(np.median(effort)),
            # RMS change of tau_1 from one period to the next: how much the noise shakes it.
            'torque_step_rms_median': float(np.median(np.sqrt(np.mean(steps ** 2, axis=1))))}


def default_study(controller, runs):
    """Run the default study of ofc-study with one controller; return its summary."""
    study = load_study('paper-1-mismatch').with_changes(controller=controller, runs=runs)
    summary = summarize(run_study(study))
    return {key: summary[key] for key in ('study', 'controller', 'runs', 'seed', 'success',
                                          'success_error', 'final_error', 'peak_torque',
                                          'torque_effort')}


def plot_nominal(name, curves, path):
    """Error (log) and peak wheel torque against time, one line per controller."""
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for controller, curve in curves.items():
        # Dashed, so that state feedback does not hide the paper's law where they agree.
        style = {'linestyle': '--' if controller == 'state-feedback' else '-'}
        top.semilogy(curve['t'], np.maximum(curve['error'], 1e-12), label=controller, **style)
        bottom.plot(curve['t'], curve['torque'], label=controller, **style)
    top.set_ylabel('error (heading wrapped)')
    bottom.set_ylabel('max |tau_i| [N m]')
    bottom.set_xlabel('t [s]')
    top.legend()
    top.set_title(f'{name}: nominal plant')
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def plot_monte_carlo(envelopes, spread, path):
    """Median and 5-95 % of the error under mismatch, one panel per scenario."""
    figure, axes = plt.subplots(len(envelopes), 1, figsize=(8, 2.6 * len(envelopes)))
    for axis, (name, by_controller) in zip(np.atleast_1d(axes), envelopes.items()):
        for controller, envelope in by_controller.items():
            low, median, high = np.maximum(envelope['percentiles'], 1e-12)
            line, = axis.semilogy(envelope['t'], median, label=controller)
            axis.fill_between(envelope['t'], low, high, color=line.get_color(), alpha=0.2)
        axis.set_title(f'{name}: +-{100 * spread:g} % plant mismatch')
        axis.set_ylabel('error')
        axis.legend(fontsize='small')
    np.atleast_1d(axes)[-1].set_xlabel('t [s]')
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def markdown_table(summary):
    """Return the comparison table in Markdown."""
    header = (['scenario', 'controller'] + [f'e({t:g} s)' for t in TIMES]
              + ['e(end)', 'position end [m]', 'heading end [rad]', 'effort [N^2 m^2 s]',
                 'peak [N m]', 'success', 'diverged', 'final e median / p95'])
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for name, by_controller in summary['cases'].items():
        for controller, case in by_controller.items():
            n, mc = case['nominal'], case['monte_carlo']
            at = ' | '.join(f'{n["error_at"].get(f"{t:g}", math.nan):.3g}' for t in TIMES)
            lines.append(
                f'| {name} | {controller} | {at} | {n["error_end"]:.3g} | '
                f'{n["position_error_end"]:.3g} | {n["heading_error_end"]:.3g} | '
                f'{n["effort"]:.4g} | {n["peak_torque"]:.0f} | '
                f'{100 * mc["success_rate"]:.0f} % | {100 * mc["diverged_rate"]:.0f} % | '
                f'{mc["final_error_median"]:.3g} / {mc["final_error_p95"]:.3g} |')
    return '\n'.join(lines) + '\n'


def long_horizon(rate):
    """Return the paper's law's error at the times of ``LONG_HORIZONS``, by scenario."""
    errors = {}
    for name, times in LONG_HORIZONS.items():
        scenario = load_scenario(name).with_changes(duration=max(times))
        result = simulate_sampled(scenario, rate_hz=rate, scheme=SCHEME)
        error, _, _ = tracking_error(result.columns)
        t = result.columns['t']
        errors[name] = {f'{time:g}': float(error[int(np.argmin(np.abs(t - time)))])
                        for time in times}
        print(f'{name:13s} paper, long horizon: {errors[name]}', flush=True)
    return errors


def main(argv=None):
    """Run the comparison; return the exit code."""
    args = build_parser().parse_args(argv)
    runs = 8 if args.quick else args.runs
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {'rate_hz': args.rate, 'runs': runs, 'spread': args.spread, 'seed': args.seed,
               'mismatched': list(MISMATCHED), 'success_error': SUCCESS_ERROR,
               'command': ' '.join(['bench/comparison.py'] + list(sys.argv[1:] if argv is None
                                                                  else argv)),
               'cases': {}}
    envelopes = {}
    for name in SCENARIOS:
        scenario = load_scenario(name)
        plants = mismatched_plants(scenario.robot, runs, args.spread, args.seed)
        curves = {}
        envelopes[name] = {}
        summary['cases'][name] = {}
        for controller in CONTROLLERS:
            metrics, curves[controller] = nominal(scenario, controller, args.rate)
            study, envelopes[name][controller] = monte_carlo(scenario, controller, plants,
                                                             args.rate)
            summary['cases'][name][controller] = {'nominal': metrics, 'monte_carlo': study}
            print(f'{name:13s} {controller:15s} e(end) {metrics["error_end"]:.3g}  effort '
                  f'{metrics["effort"]:.4g}  peak {metrics["peak_torque"]:.0f} N m  success '
                  f'{100 * study["success_rate"]:.0f} % of {runs} '
                  f'({study["wall_time_s"]:.1f} s)', flush=True)
        plot_nominal(name, curves, out / f'nominal_{name}.png')
    plot_monte_carlo(envelopes, args.spread, out / 'monte_carlo.png')
    summary['paper_long_horizon'] = long_horizon(args.rate)
    study_runs = 20 if args.quick else args.study_runs
    summary['default_study'] = {}
    for controller in CONTROLLERS:
        case = default_study(controller, study_runs)
        summary['default_study'][controller] = case
        print(f'default study, {controller}: success {case["success"]}', flush=True)
    circle = load_scenario('circle')
    summary['pose_noise'] = {'std': list(NOISE_STD), 'scenario': 'circle', 'cases': {}}
    for controller in CONTROLLERS:
        case = noise_study(circle, controller, runs, args.seed, args.rate)
        summary['pose_noise']['cases'][controller] = case
        print(f'circle, pose noise {NOISE_STD}: {controller}: {case}', flush=True)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    table = markdown_table(summary)
    (out / 'table.md').write_text(table)
    print(table)
    return 0


if __name__ == '__main__':
    sys.exit(main())
