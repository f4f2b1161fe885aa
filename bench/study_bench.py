#!/usr/bin/env python3
"""
Throughput of ofc-study: runs per second in this process against a Dask LocalCluster.

Times, in one invocation:

* the study ``--study`` (paper-1-mismatch by default: paper-1, 60 s at 100 Hz, +-20 % plant
  mismatch, noise-free pose) with ``--runs`` runs in chunks of ``--chunk-size``, run
  ``--repeats`` times in this process and ``--repeats`` times on a LocalCluster of
  ``--workers`` processes (one thread each); the cluster is started once, before the timings,
  and its start-up time is reported apart. Medians, and the ratio in the same run. The two
  executors' run tables are checked to be equal;
* with ``--target``, the whole study as its file says (10 000 runs, or ``--target-runs``),
  once, on the cluster:
  the issue's target is under 5 minutes on a 2-core machine. With ``--out DIR`` its runs.csv,
  summary.json and plots are written there, the files that ``ofc-study STUDY --workers 2
  --out DIR`` writes.

Prints the machine and Markdown. Run from the repository root::

    nice -n 10 timeout 1800 .venv/bin/python bench/study_bench.py --target --out study_out

"""

import argparse
import os
from pathlib import Path
import statistics
import sys
import time

from machine_info import machine
import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_robot.study import load_study, Progress, run_study, write_study  # noqa: E402
from ofc_robot.study_cli import dask_client  # noqa: E402

COMMAND = 'nice -n 10 timeout 1800 .venv/bin/python bench/study_bench.py'


def timed(study, client, repeats):
    """Return the wall times [s] of ``repeats`` runs of a study, and the last result."""
    walls = []
    for repeat in range(repeats):
        started = time.perf_counter()
        result = run_study(study, client)
        walls.append(time.perf_counter() - started)
        where = 'local' if client is None else 'cluster'
        print(f'study_bench: {where} repeat {repeat + 1}: {study.runs} runs in '
              f'{walls[-1]:.1f} s', file=sys.stderr)
    return walls, result


def same_tables(first, second):
    """Return True when two study results hold the same runs, bit for bit."""
    return all(np.array_equal(first.table[name], second.table[name], equal_nan=True)
               if name != 'failure' else first.table[name] == second.table[name]
               for name in first.table)


def main(argv=None):
    """Run the benchmark and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--study', default='paper-1-mismatch', help='study file or name')
    parser.add_argument('--runs', type=int, default=400, help='runs of the timed studies')
    parser.add_argument('--chunk-size', type=int, default=100, help='runs per chunk')
    parser.add_argument('--repeats', type=int, default=3, help='timings per executor')
    parser.add_argument('--workers', type=int, default=2, help='LocalCluster processes')
    parser.add_argument('--target', action='store_true',
                        help="also run the study's own run count once on the cluster")
    parser.add_argument('--target-runs', type=int, default=None,
                        help="runs of the target (the study file's by default)")
    parser.add_argument('--out', default=None, help="write the target's outputs here")
    args = parser.parse_args(argv)
    full = load_study(args.study)
    if args.target_runs is not None:
        full = full.with_changes(runs=args.target_runs)
    study = full.with_changes(runs=args.runs, chunk_size=args.chunk_size)
    out = ['Machine:', ''] + [f'- {line}' for line in machine()] + ['']
    local_walls, local = timed(study, None, args.repeats)
    started = time.perf_counter()
    with dask_client(workers=args.workers) as client:
        startup = time.perf_counter() - started
        cluster_walls, cluster = timed(study, client, args.repeats)
        target = None
        if args.target:
            started = time.perf_counter()
            result = run_study(full, client, Progress(len(full.chunks()), full.runs))
            target = (time.perf_counter() - started, result)
    local_median = statistics.median(local_walls)
    cluster_median = statistics.median(cluster_walls)
    load_end = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    command = ' '.join([COMMAND] + list(sys.argv[1:] if argv is None else argv))
    out += [f'Command: `{command}`', '',
            f'Study {full.name} ({full.scenario_source}, {full.duration:g} s at '
            f'{full.rate_hz:g} Hz, {len(full.drawn())} drawn parameters), {args.runs} runs in '
            f'chunks of {args.chunk_size}; medians of {args.repeats}. The LocalCluster of '
            f'{args.workers} processes (1 thread each) took {startup:.1f} s to start, not '
            f'counted. Run tables of the two executors equal: {same_tables(local, cluster)}. '
            f'Load average at the end: {load_end}.', '',
            '| executor | runs | wall [s] (median) | runs/s | vs local |',
            '|---|---:|---:|---:|---:|',
            f'| this process | {args.runs} | {local_median:.1f} | '
            f'{args.runs / local_median:.1f} | 1 |',
            f'| LocalCluster({args.workers}) | {args.runs} | {cluster_median:.1f} | '
            f'{args.runs / cluster_median:.1f} | {local_median / cluster_median:.2f} |']
    if target is not None:
        wall, result = target
        success = float(np.mean(result.table['success']))
        if args.out is not None:
            write_study(result, args.out, f'dask LocalCluster({args.workers})')
        out += ['', f'Target: {full.runs} runs of {full.name} in chunks of {full.chunk_size} '
                f'on LocalCluster({args.workers}): {wall:.0f} s ({full.runs / wall:.1f} runs/s; '
                f'the target is under 300 s); success rate {100.0 * success:.1f} %.']
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
