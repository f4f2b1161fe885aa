"""``ofc-study``: a Monte Carlo robustness study; runs.csv, summary.json and plots."""

import argparse
import contextlib
import sys

from ofc_robot.report import write_outputs
from ofc_robot.study import csv_columns, csv_rows, load_study, Progress, replay, run_study, \
    write_study


def build_parser():
    """Return the argument parser of ``ofc-study``."""
    parser = argparse.ArgumentParser(
        prog='ofc-study', description='Run a Monte Carlo robustness study of the '
        'output-feedback controller (a study file, see docs/robustness.md) and write '
        'runs.csv, summary.json and PNG plots.')
    parser.add_argument('study', help='a study file, or a name in config/studies '
                        '(paper-1-mismatch)')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--runs', type=int, default=None, help="number of runs (the file's)")
    parser.add_argument('--seed', type=int, default=None, help="study seed (the file's)")
    parser.add_argument('--chunk-size', type=int, default=None,
                        help="runs simulated together (the file's); the same chunks on any "
                        'executor')
    parser.add_argument('--map', default=None, metavar='A,B',
                        help='the two drawn parameters of the success map, e.g. '
                        "plant.m_c,plant.d11 (the file's)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--workers', type=int, default=None,
                       help='start a Dask LocalCluster of this many worker processes (one '
                       'thread each) and run the chunks on it')
    where.add_argument('--scheduler', default=None, metavar='ADDRESS',
                       help='run the chunks on an existing Dask distributed cluster, e.g. '
                       'tcp://10.0.0.5:8786')
    where.add_argument('--replay', type=int, default=None, metavar='SEED_OR_INDEX',
                       help='simulate one run again (a run index below the run count, else '
                       'a run seed from runs.csv) and write its trajectory and plots')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    return parser


@contextlib.contextmanager
def dask_client(workers=None, scheduler=None):
    """Yield a Dask client: on a new LocalCluster, on a scheduler, or ``None`` (local)."""
    if workers is None and scheduler is None:
        yield None
        return
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    if workers < 1:
        raise ValueError(f'--workers must be >= 1, got {workers}')
    # Processes, one thread each: a chunk is one long numpy loop that holds the GIL. Any free
    # port for the HTTP server: another cluster may hold the default one.
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=':0') as cluster, Client(cluster) as client:
        yield client


def main(argv=None):
    """Run ``ofc-study``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        study = load_study(args.study)
        changes = {name: value for name, value in (
            ('runs', args.runs), ('seed', args.seed), ('chunk_size', args.chunk_size))
            if value is not None}
        if args.map is not None:
            changes['success_map'] = tuple(args.map.split(','))
        study = study.with_changes(**changes)
        if args.replay is not None:
            return _replay(study, args)
        executor = ('local' if args.workers is None and args.scheduler is None else
                    f'dask LocalCluster({args.workers})' if args.workers else
                    f'dask {args.scheduler}')
        progress = Progress(len(study.chunks()), study.runs,
                            None if args.quiet else sys.stderr)
        with dask_client(args.workers, args.scheduler) as client:
            result = run_study(study, client, progress)
    except (ValueError, FileNotFoundError) as error:
        print(f'ofc-study: error: {error}', file=sys.stderr)
        return 2
    summary, files = write_study(result, args.out, executor)
    success = summary['success']
    print(f'{study.name}: {study.runs} runs of {study.scenario.name} in '
          f'{result.wall_time:.1f} s ({executor}); success {success["count"]}/{study.runs} '
          f'({100.0 * success["rate"]:.1f} %), {success["non_finite"]} non-finite')
    for entry in summary['worst'][:3]:
        print(f'  worst: run {entry["index"]}, error {entry["success_error"]:.3g} at '
              f'{study.success_time:g} s: '
              f'ofc-study {args.study} --out OUT --replay {entry["seed"]}')
    for path in files:
        print(f'  wrote {path}')
    return 0


def _replay(study, args):
    """Simulate one run again; write its trajectory, plots and runs.csv row."""
    index, seed, result, metrics = replay(study, args.replay)
    summary = write_outputs(result, args.out, {'study': study.name, 'run_index': index,
                                               'run_seed': seed})
    row = dict(zip(csv_columns(study), next(csv_rows(study, metrics))))
    if index is None:
        row['index'] = ''
    print(f'{study.name}: replayed run {"of seed" if index is None else index} {seed}: '
          f'error {row["success_error"]} at {study.success_time:g} s, success '
          f'{row["success"]}')
    for name, value in row.items():
        print(f'  {name} = {value}')
    for path in summary['files']:
        print(f'  wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
