#!/usr/bin/env python3
"""
Throughput of the batch simulator against looping the single-robot one (sampled mode).

Times, one process at a time:

* ``simulate_batch`` on ``--runs`` runs of ``paper-1`` (60 s simulated, sampled at
  ``--rate`` Hz, rk4-foh, 1 ms RK4 substeps, the impact at 30 s), whose initial poses are
  drawn around the paper's ``(-2, 2, -0.5)`` from ``--seed``; only ``--record`` is kept;
* ``simulate_sampled`` on the first ``--loop-runs`` of the same runs, one after the other: the
  time of a loop over all of them is extrapolated from the median time per run;
* with ``--scaling`` (the default), the batch on 1, 10, 100 and ``--runs`` runs of 5 s
  simulated (best of 3), to show where it starts to pay.

It checks that the batch gives the single-robot numbers on the runs of the loop, and prints
the machine and Markdown tables. Run from the repository root::

    timeout 900 .venv/bin/python bench/batch_bench.py

"""

import argparse
import os
from pathlib import Path
import resource
import statistics
import sys
import time

from machine_info import machine
import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_robot.batch import simulate_batch  # noqa: E402
from ofc_robot.scenario import load_scenario  # noqa: E402
from ofc_robot.simulation import simulate_sampled  # noqa: E402

COMMAND = 'timeout 900 .venv/bin/python bench/batch_bench.py'
# Spread of the initial poses around the paper's: x, y [m], yaw [rad].
POSE_SPREAD = (1.0, 1.0, 0.5)


def scenarios(count, seed, duration=None):
    """Return ``count`` variants of paper-1 that differ in their initial pose."""
    base = load_scenario('paper-1')
    if duration is not None:
        base = base.with_changes(duration=duration)
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-1.0, 1.0, size=(count, 3)) * POSE_SPREAD
    return [base.with_changes(initial_pose=tuple(float(v) for v in
                                                 np.add(base.initial_pose, offset)))
            for offset in offsets]


def peak_rss_mib():
    """Return the peak resident set size of this process [MiB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_batch(runs, rate, record):
    """Return the batch result, its wall time and its CPU time [s]."""
    started, cpu = time.perf_counter(), time.process_time()
    result = simulate_batch(runs, rate_hz=rate, record=record)
    return result, time.perf_counter() - started, time.process_time() - cpu


def time_loop(runs, rate):
    """Return the single-robot results of ``runs``, the wall and CPU times of each [s]."""
    results, walls, cpus = [], [], []
    for scenario in runs:
        started, cpu = time.perf_counter(), time.process_time()
        results.append(simulate_sampled(scenario, rate_hz=rate))
        walls.append(time.perf_counter() - started)
        cpus.append(time.process_time() - cpu)
        print(f'simulate_sampled: {walls[-1]:.2f} s', file=sys.stderr)
    return results, walls, cpus


def scaling(counts, seed, rate, repeats=3):
    """Return ``(runs, wall [s])`` of the batch on 5 s of paper-1, best of ``repeats``."""
    rows = []
    for count in counts:
        runs = scenarios(count, seed, duration=5.0)
        wall = min(time_batch(runs, rate, ('err_norm',))[1] for _ in range(repeats))
        rows.append((count, wall))
        print(f'scaling: {count} runs of 5 s in {wall:.2f} s', file=sys.stderr)
    return rows


def main(argv=None):
    """Run the benchmark and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=1000, help='runs of the batch')
    parser.add_argument('--loop-runs', type=int, default=3,
                        help='runs timed with simulate_sampled (>= 1)')
    parser.add_argument('--rate', type=float, default=200.0, help='control rate [Hz]')
    parser.add_argument('--seed', type=int, default=2004, help='seed of the initial poses')
    parser.add_argument('--record', default='err_norm',
                        help='comma-separated columns kept by the batch')
    parser.add_argument('--scaling', action=argparse.BooleanOptionalAction, default=True,
                        help='also time 1, 10, 100 runs of 5 s')
    args = parser.parse_args(argv)
    if args.runs < 1 or not 1 <= args.loop_runs <= args.runs:
        parser.error('need --runs >= 1 and 1 <= --loop-runs <= --runs')
    record = tuple(name for name in args.record.split(',') if name)
    out = ['Machine:', ''] + [f'- {line}' for line in machine()] + ['']
    runs = scenarios(args.runs, args.seed)
    rss_before = peak_rss_mib()
    batch, batch_wall, batch_cpu = time_batch(runs, args.rate, record)
    rss_batch = peak_rss_mib() - rss_before
    recorded = sum(values.nbytes for values in batch.columns.values()) + batch.t.nbytes
    steps = batch.t.size - 1
    print(f'batch: {args.runs} runs in {batch_wall:.2f} s', file=sys.stderr)
    singles, walls, cpus = time_loop(runs[:args.loop_runs], args.rate)
    per_run = statistics.median(walls)
    loop_total = per_run * args.runs
    loop_cpu = statistics.median(cpus) * args.runs
    worst = max(float(np.max(np.abs(batch.columns[name][i] - single.columns[name])))
                for i, single in enumerate(singles) for name in record)
    load_end = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    paper_1 = load_scenario('paper-1')
    out += [f'Command: `{COMMAND}`', '',
            f'paper-1, 60 s simulated, sampled at {args.rate:g} Hz ({steps} periods, rk4-foh, '
            f'{paper_1.max_substep * 1e3:g} ms RK4 substeps), {args.runs} runs whose '
            f'initial poses are drawn from seed {args.seed}; the batch records '
            f'{", ".join(record) or "nothing"}. The loop time for {args.runs} runs is '
            f'**extrapolated** from the median of {args.loop_runs} `simulate_sampled` runs '
            f'({", ".join(f"{w:.2f}" for w in walls)} s). On those runs the batch gives the '
            f'single-robot numbers to {worst:.1e} (largest absolute difference of the recorded '
            f'columns). Load average at the end: {load_end}. On a shared machine the wall '
            'time counts the time the process waited for a core; the CPU time does not.', '',
            '| simulator | runs | wall [s] | CPU [s] | runs/s (wall) | vs loop (wall) | '
            'vs loop (CPU) |', '|---|---:|---:|---:|---:|---:|---:|',
            f'| `simulate_sampled` in a loop (extrapolated) | {args.runs} | {loop_total:.0f} | '
            f'{loop_cpu:.0f} | {1.0 / per_run:.2f} | 1 | 1 |',
            f'| `simulate_batch` | {args.runs} | {batch_wall:.1f} | {batch_cpu:.1f} | '
            f'{args.runs / batch_wall:.1f} | {loop_total / batch_wall:.0f} | '
            f'{loop_cpu / batch_cpu:.0f} |', '',
            f'Batch: {batch_wall / steps * 1e3:.2f} ms of wall time and '
            f'{batch_cpu / steps * 1e3:.2f} ms of CPU time per period for all runs, i.e. '
            f'{batch_wall / steps / args.runs * 1e6:.2f} us per run and period. Memory: the '
            f'recorded columns take {recorded / 2 ** 20:.0f} MiB '
            f'(8 bytes x {args.runs} runs x {steps + 1} samples per column); the peak '
            f'resident set grew by {rss_batch:.0f} MiB during the batch.']
    if args.scaling:
        counts = sorted({1, 10, 100, args.runs})
        rows = scaling(counts, args.seed, args.rate)
        single_5s = per_run * 5.0 / paper_1.duration
        out += ['', f'Scaling: paper-1 for 5 s at {args.rate:g} Hz, recording err_norm, best of '
                '3; the loop column is the single-robot time per run above, scaled to 5 s.', '',
                '| runs | batch wall [s] | batch per run [ms] | loop per run [ms] | '
                'vs loop |', '|---:|---:|---:|---:|---:|']
        for count, wall in rows:
            out.append(f'| {count} | {wall:.2f} | {wall / count * 1e3:.1f} | '
                       f'{single_5s * 1e3:.0f} | {single_5s * count / wall:.1f} |')
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
