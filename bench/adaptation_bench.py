#!/usr/bin/env python3
"""
The adaptation extension against the paper's law (issue 18, part 2), through simulate_sampled.

Every run is ``simulate_sampled`` with the scheme that ships (``midpoint``, the scenario's
100 Hz), once per adaptation method (``--methods``, ``off`` being the paper's law):

* **mismatch**: the default study's plants (``config/studies/paper_1_mismatch.yaml``: paper-1,
  +-20 % uniform on ``m_c, I_c, d11, d22, a, r, b``, seed 2004; run ``i`` draws what run ``i``
  of ``ofc-study`` draws), the first ``--runs`` of them; success when the run stays finite and
  ``err_norm < 0.05`` at 29.9 s, as in the study;
* **other scenarios**: the same for the circle and the figure-eight (the same +-20 %
  distributions around their robots, seed 2004), ``--scenario-runs`` runs each, judged at the
  scenario's end (60 and 80 s);
* **nominal**: paper-1 on the model's own plant; ``err_norm`` at 5, 10 and 29.9 s and its
  relative difference from the paper's law;
* **pose noise**: the circle with Gaussian noise of 1 mm, 1 mm and 1 mrad on the measured pose
  (``--noise-seeds`` seeds, as bench/comparison.py): the median over the seeds of the RMS
  change of ``tau_1`` from one period to the next [N m];
* **parking**: config/parking.yaml, ``err_norm`` at 60 s and at its end (120 s);
* **disturbances**: paper-1 on the nominal robot with a 5 degree slope rising along the odom
  x axis, and with 2 N m of Coulomb friction on each wheel; ``err_norm`` at 29.9 s.

Prints Markdown tables and writes ``summary.json`` (with the machine) into ``--out``. Run from
the repository root::

    nice -n 10 timeout 3000 .venv/bin/python bench/adaptation_bench.py --out results/adaptation
    nice -n 10 timeout 300 .venv/bin/python bench/adaptation_bench.py --quick --out results/q

"""

import argparse
import json
import math
import multiprocessing
from pathlib import Path
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from machine_info import machine  # noqa: E402, I100
from ofc_robot.adaptation import AdaptationSettings  # noqa: E402
from ofc_robot.disturbance import PlantDisturbance  # noqa: E402
from ofc_robot.parameters import ADAPTATION_METHODS  # noqa: E402
from ofc_robot.scenario import load_scenario  # noqa: E402
from ofc_robot.simulation import simulate_sampled  # noqa: E402
from ofc_robot.study import batch_run, draw, load_study, run_seed  # noqa: E402

STUDY = 'paper-1-mismatch'
SUCCESS_ERROR = 0.05
SUCCESS_TIME = 29.9  # [s], before paper-1's impact at 30 s
NOMINAL_TIMES = (5.0, 10.0, 29.9)
NOISE_STD = (1e-3, 1e-3, 1e-3)  # [m, m, rad]
OTHER_SCENARIOS = ('circle', 'figure-eight')
SLOPE = math.radians(5.0)
COULOMB = 2.0  # [N m]
PARTS = ('mismatch', 'scenarios', 'cases', 'noise')


def build_parser():
    """Return the argument parser."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default='results/adaptation', help='output folder')
    parser.add_argument('--runs', type=int, default=1000, help='runs of the paper-1 study')
    parser.add_argument('--scenario-runs', type=int, default=100,
                        help='runs of the circle and figure-eight studies')
    parser.add_argument('--noise-seeds', type=int, default=20, help='seeds of the noise case')
    parser.add_argument('--methods', default=','.join(ADAPTATION_METHODS),
                        help="adaptation methods, comma-separated (off: the paper's law)")
    parser.add_argument('--jobs', type=int, default=1, help='simulations at a time')
    parser.add_argument('--parts', default=','.join(PARTS),
                        help=f'parts to run, comma-separated, of {",".join(PARTS)}')
    parser.add_argument('--quick', action='store_true',
                        help='a smoke run: 10 study runs, 4 per scenario, 2 noise seeds')
    return parser


def error_at(result, t):
    """Return ``err_norm`` at the row nearest ``t`` [s]."""
    columns = result.columns
    return float(columns['err_norm'][int(np.argmin(np.abs(columns['t'] - t)))])


def mismatch_run(job):
    """Simulate one drawn plant; return ``(index, finite, error at SUCCESS_TIME)``."""
    scenario_name, index, method = job
    study = load_study(STUDY).with_changes(scenario=load_scenario(scenario_name))
    values, noise_seed = draw(study, run_seed(study.seed, index))
    plant = batch_run(study, values, noise_seed).plant_robot
    scenario = study.scenario.with_changes(plant_robot=plant,
                                           adaptation=AdaptationSettings(method=method))
    judged = SUCCESS_TIME if scenario_name == 'paper-1' else scenario.duration
    try:
        result = simulate_sampled(scenario, duration=min(judged + 0.1, scenario.duration))
    except (ArithmeticError, ValueError):
        return index, False, math.inf
    error = error_at(result, judged)
    return index, math.isfinite(error), error


def mismatch_case(pool, scenario_name, runs, method):
    """Return the success rate and error statistics of ``runs`` drawn plants."""
    started = time.perf_counter()
    results = pool.map(mismatch_run, [(scenario_name, i, method) for i in range(runs)])
    errors = np.array([item[2] for item in results])
    finite = np.array([item[1] for item in results])
    success = finite & (errors < SUCCESS_ERROR)
    return {'runs': runs, 'success_rate': float(success.mean()),
            'non_finite': int((~finite).sum()),
            'error_median': float(np.median(errors[finite])) if finite.any() else None,
            'error_p95': float(np.percentile(errors[finite], 95)) if finite.any() else None,
            'failed_indices': [int(i) for i in np.flatnonzero(~success)][:20],
            'wall_time_s': time.perf_counter() - started}


def noise_run(job):
    """Run the circle with pose noise; return the RMS change of ``tau_1`` per period [N m]."""
    seed, method = job
    rng = np.random.default_rng(seed)
    scenario = load_scenario('circle').with_changes(
        adaptation=AdaptationSettings(method=method))

    def measure(t, eta):
        return tuple(value + rng.normal(0.0, std) for value, std in zip(eta, NOISE_STD))

    result = simulate_sampled(scenario, measure=measure)
    steps = np.diff(result.columns['tau_1'])
    return float(np.sqrt(np.mean(steps ** 2)))


def single_run(job):
    """Run one named case; return ``err_norm`` at the given times and the final estimates."""
    scenario_name, method, disturbance, times = job
    scenario = load_scenario(scenario_name).with_changes(
        adaptation=AdaptationSettings(method=method), disturbance=disturbance)
    result = simulate_sampled(scenario, duration=min(max(times) + 0.1, scenario.duration))
    estimates = ({name: float(values[-1]) for name, values in result.estimates.items()}
                 if result.estimates else None)
    return {'error_at': {f'{t:g}': error_at(result, t) for t in times},
            'estimates': estimates}


def main(argv=None):
    """Run the benchmark."""
    args = build_parser().parse_args(argv)
    if args.quick:
        args.runs, args.scenario_runs, args.noise_seeds = 10, 4, 2
    methods = [item for item in args.methods.split(',') if item]
    for method in methods:
        AdaptationSettings(method=method)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {'machine': machine(), 'command': sys.argv, 'scheme': 'midpoint',
               'rate_hz': 100.0, 'study': STUDY, 'success': {'error_below': SUCCESS_ERROR,
                                                             'at': SUCCESS_TIME}}
    disturbances = {'slope 5 deg': PlantDisturbance(slope_angle=SLOPE),
                    'Coulomb 2 N m': PlantDisturbance(coulomb_torque=(COULOMB, COULOMB))}
    parts = [item for item in args.parts.split(',') if item]
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise SystemExit(f'adaptation_bench: unknown parts {sorted(unknown)}; of {PARTS}')
    with multiprocessing.Pool(args.jobs) as pool:
        summary['mismatch'] = {}
        names = (('paper-1',) if 'mismatch' in parts else ()) + (
            OTHER_SCENARIOS if 'scenarios' in parts else ())
        for scenario_name in names:
            runs = args.runs if scenario_name == 'paper-1' else args.scenario_runs
            summary['mismatch'][scenario_name] = {}
            for method in methods:
                case = mismatch_case(pool, scenario_name, runs, method)
                summary['mismatch'][scenario_name][method] = case
                print(f'{scenario_name} {method}: {json.dumps(case)}', file=sys.stderr,
                      flush=True)
        if 'cases' in parts:
            jobs = [('paper-1', method, PlantDisturbance(), NOMINAL_TIMES) for method in methods]
            jobs += [('parking', method, PlantDisturbance(), (60.0, 120.0)) for method in methods]
            jobs += [('paper-1', method, disturbance, (SUCCESS_TIME,))
                     for disturbance in disturbances.values() for method in methods]
            singles = pool.map(single_run, jobs)
            count = len(methods)
            summary['nominal'] = dict(zip(methods, singles[:count]))
            summary['parking'] = dict(zip(methods, singles[count:2 * count]))
            summary['disturbance'] = {
                name: dict(zip(methods, singles[(2 + i) * count:(3 + i) * count]))
                for i, name in enumerate(disturbances)}
        if 'noise' in parts:
            summary['pose_noise'] = {'std': list(NOISE_STD), 'scenario': 'circle',
                                     'seeds': args.noise_seeds}
            for method in methods:
                rms = pool.map(noise_run, [(seed, method) for seed in range(args.noise_seeds)])
                summary['pose_noise'][method] = {
                    'torque_step_rms_median': float(np.median(rms)),
                    'torque_step_rms_max': float(np.max(rms))}
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    print_tables(summary, methods)
    return 0


def print_tables(summary, methods):
    """Print the summary as Markdown tables."""
    print('\n| scenario | runs | ' + ' | '.join(f'{m}: success / non-finite' for m in methods)
          + ' |')
    print('|---|---|' + '---|' * len(methods))
    for name, cases in summary['mismatch'].items():
        cells = [f"{100 * cases[m]['success_rate']:.1f} % / {cases[m]['non_finite']}"
                 for m in methods]
        print(f"| {name} | {cases[methods[0]]['runs']} | " + ' | '.join(cells) + ' |')
    print('\n| case | ' + ' | '.join(methods) + ' |')
    print('|---|' + '---|' * len(methods))
    if 'pose_noise' in summary:
        cells = [f"{summary['pose_noise'][m]['torque_step_rms_median']:.3g}" for m in methods]
        print('| circle, 1 mm noise, RMS change of tau_1 per period [N m] | '
              + ' | '.join(cells) + ' |')
    if 'nominal' not in summary:
        return
    base = summary['nominal'][methods[0]]['error_at']
    for t in base:
        cells = []
        for m in methods:
            value = summary['nominal'][m]['error_at'][t]
            cells.append(f'{value:.4g} ({100 * (value / base[t] - 1):+.2f} %)')
        print(f'| nominal paper-1, err_norm at {t} s | ' + ' | '.join(cells) + ' |')
    for t in ('60', '120'):
        cells = [f"{summary['parking'][m]['error_at'][t]:.4g}" for m in methods]
        print(f'| parking, err_norm at {t} s | ' + ' | '.join(cells) + ' |')
    for name, cases in summary['disturbance'].items():
        cells = [f"{cases[m]['error_at']['29.9']:.4g}" for m in methods]
        print(f'| paper-1, {name}, err_norm at 29.9 s | ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    sys.exit(main())
