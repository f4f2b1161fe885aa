#!/usr/bin/env python3
"""
The library's costs at a base revision and in the working tree, measured in the same run.

The base revision is exported with ``git archive`` into a temporary directory. Each round
measures both trees, in an order that alternates from round to round, each in a fresh
process that imports ``ofc_robot`` from its tree; every measurement uses the public API
only (``control_law``, ``observer_step``, ``velocity_estimate``, ``plant_step``,
``simulate_sampled``, ``simulate_batch``), so the same code times both trees:

* per call, with ``timeit`` on CPU time (median of 7 repeats): ``control_law``,
  ``observer_step`` (rk4-foh and euler), ``velocity_estimate`` and a 10 ms ``plant_step``,
  at the state of ``bench_library.py``;
* the CPU time of ``simulate_sampled`` on paper-1 at 200 Hz (60 s simulated);
* the CPU and wall time of ``simulate_batch`` on ``--runs`` runs of paper-1 at 200 Hz
  (``batch_bench.py``'s runs, recording err_norm).

CPU time rather than wall time: on a shared machine it does not count the time a process
waited for a core. Prints the machine and a Markdown table of medians over the rounds and
their ratio. Run from the repository root::

    timeout 1800 .venv/bin/python bench/compare_revisions.py --base d59a814

"""

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

from machine_info import machine

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent

MEASURE = r"""
import json, sys, time, timeit
tree, bench, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path[:0] = [tree, bench]
# ofc_robot first, from the tree under test: batch_bench puts its own root on sys.path.
import ofc_robot
from ofc_robot.batch import simulate_batch
from ofc_robot.controller import control_law
from ofc_robot.model import plant_step
from ofc_robot.observer import observer_step, velocity_estimate
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_sampled
import batch_bench
import bench_library
assert ofc_robot.__file__.startswith(tree), ofc_robot.__file__


def per_call_us(function):
    timer = timeit.Timer(function, timer=time.process_time)
    number, _ = timer.autorange()
    times = timer.repeat(repeat=7, number=number)
    return sorted(times)[3] / number * 1e6


i = bench_library.bench_inputs()
model, observer, gains = i['model'], i['observer'], i['scenario'].controller_gains
t, ref, eta, x_hat, tau = i['t'], i['ref'], i['eta'], i['x_hat'], i['tau']
eta_next, plant = i['eta_next'], i['plant']
v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)[2:4]
out = {
    'control_law': per_call_us(lambda: control_law(t, eta, v_hat, w_hat, ref, gains, model)),
    'observer_step rk4-foh': per_call_us(
        lambda: observer_step(x_hat, eta, eta_next, tau, 0.01, observer, 'rk4-foh')),
    'observer_step euler': per_call_us(
        lambda: observer_step(x_hat, eta, eta_next, tau, 0.01, observer, 'euler')),
    'velocity_estimate': per_call_us(lambda: velocity_estimate(eta[2], x_hat, model)),
    'plant_step 10 ms': per_call_us(lambda: plant_step(0.0, plant, tau, 0.01, model, 1e-3)),
}
cpu = time.process_time()
simulate_sampled(load_scenario('paper-1'), rate_hz=200.0)
out['simulate_sampled paper-1 200 Hz'] = time.process_time() - cpu
scenarios = batch_bench.scenarios(runs, 2004)
cpu, wall = time.process_time(), time.perf_counter()
simulate_batch(scenarios, rate_hz=200.0, record=('err_norm',))
out['simulate_batch CPU'] = time.process_time() - cpu
out['simulate_batch wall'] = time.perf_counter() - wall
print(json.dumps(out))
"""

UNITS = {'simulate_sampled paper-1 200 Hz': 's', 'simulate_batch CPU': 's',
         'simulate_batch wall': 's'}


def export(revision, directory):
    """Write the tree of ``revision`` into ``directory`` with ``git archive``."""
    archive = subprocess.run(['git', 'archive', revision], cwd=REPO_ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(directory)], input=archive, check=True)


def measure(tree, runs):
    """Return the measurements of one tree, from a fresh process."""
    environment = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    result = subprocess.run([sys.executable, '-c', MEASURE, str(tree), str(BENCH_DIR),
                             str(runs)], check=True, capture_output=True, text=True,
                            timeout=900, env=environment)
    return json.loads(result.stdout.strip().splitlines()[-1])


def main(argv=None):
    """Run the comparison and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--base', required=True, help='git revision to compare against')
    parser.add_argument('--rounds', type=int, default=3, help='rounds (each tree once)')
    parser.add_argument('--runs', type=int, default=1000, help='runs of the batch')
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.runs < 1:
        parser.error('--rounds and --runs must be at least 1')
    base_commit = subprocess.run(['git', 'rev-parse', '--short', args.base], cwd=REPO_ROOT,
                                 check=True, capture_output=True, text=True).stdout.strip()
    results = {'base': [], 'tree': []}
    with tempfile.TemporaryDirectory() as directory:
        export(args.base, directory)
        trees = {'base': Path(directory), 'tree': REPO_ROOT}
        for index in range(args.rounds):
            order = ('base', 'tree') if index % 2 == 0 else ('tree', 'base')
            for name in order:
                results[name].append(measure(trees[name], args.runs))
                print(f'round {index}: {name} {results[name][-1]}', file=sys.stderr)
    out = ['Machine:', ''] + [f'- {line}' for line in machine()]
    out += ['', f'Command: `timeout 1800 .venv/bin/python bench/compare_revisions.py --base '
            f'{args.base}` (base {base_commit}, {args.rounds} rounds, batch of {args.runs} '
            'runs). Medians over the rounds; per-call times are CPU time, median of 7 timeit '
            'repeats in each round.', '',
            f'| measurement | base {base_commit} | this tree | this tree / base |',
            '|---|---:|---:|---:|']
    for key in results['base'][0]:
        base = statistics.median(r[key] for r in results['base'])
        tree = statistics.median(r[key] for r in results['tree'])
        unit = UNITS.get(key, 'us')
        out.append(f'| {key} [{unit}] | {base:.2f} | {tree:.2f} | {tree / base:.2f} |')
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
