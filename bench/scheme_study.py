#!/usr/bin/env python3
"""
The default study under both sampled-data schemes: success rates and wall time side by side.

Runs the study ``--study`` (paper-1-mismatch by default: paper-1, 60 s at 100 Hz, +-20 %
plant mismatch, noise-free pose) with ``sampling_scheme: midpoint`` (the nodes' default) and
``sampling_scheme: zoh`` (the law sampled at t_k), ``--runs`` runs each (the file's 10 000
by default), the same draws for both, in this process. Prints the machine and one Markdown
table: success rate and count, non-finite runs, err_norm at the success time (median and
95th percentile), wall time and runs per second. With ``--out DIR`` each scheme's runs.csv,
summary.json and plots go to ``DIR/midpoint`` and ``DIR/zoh``, the files that
``ofc-study STUDY --out DIR`` writes with the scheme set in the study file.

Run from the repository root::

    nice -n 10 timeout 7200 .venv/bin/python bench/scheme_study.py --out study_out/schemes

"""

import argparse
from pathlib import Path
import sys
import time

from machine_info import machine
import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_robot.sampled import SAMPLING_SCHEMES  # noqa: E402
from ofc_robot.study import load_study, Progress, run_study, write_study  # noqa: E402

COMMAND = 'nice -n 10 timeout 7200 .venv/bin/python bench/scheme_study.py'
# midpoint first: the scheme that ships.
SCHEMES = tuple(sorted(SAMPLING_SCHEMES, key=lambda scheme: scheme != 'midpoint'))


def scheme_row(scheme, result, wall):
    """Return the Markdown row of one scheme's study."""
    table, study = result.table, result.study
    success = table['success']
    finite = table['finite']
    judged = table['success_error'][finite]
    median, p95 = (np.percentile(judged, (50, 95)) if judged.size else (np.nan, np.nan))
    return (f'| {scheme} | {study.runs} | {100.0 * np.mean(success):.1f} % '
            f'({int(np.sum(success))}) | {int(np.sum(~finite))} | {median:.4f} | {p95:.4f} | '
            f'{wall:.0f} | {study.runs / wall:.1f} |')


def main(argv=None):
    """Run the study under each scheme and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--study', default='paper-1-mismatch', help='study file or name')
    parser.add_argument('--runs', type=int, default=None, help="runs (the file's by default)")
    parser.add_argument('--chunk-size', type=int, default=None,
                        help="runs per batch (the file's by default); larger chunks pay less "
                             'per-step overhead per run')
    parser.add_argument('--out', default=None, help="write each scheme's outputs here")
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    args = parser.parse_args(argv)
    base = load_study(args.study)
    if args.runs is not None:
        base = base.with_changes(runs=args.runs)
    if args.chunk_size is not None:
        base = base.with_changes(chunk_size=args.chunk_size)
    out = ['Machine:', ''] + [f'- {line}' for line in machine()] + ['']
    rows = []
    for scheme in SCHEMES:
        study = base.with_changes(scenario=base.scenario.with_changes(sampling_scheme=scheme))
        progress = None if args.quiet else Progress(len(study.chunks()), study.runs)
        started = time.perf_counter()
        result = run_study(study, None, progress)
        wall = time.perf_counter() - started
        if args.out is not None:
            write_study(result, Path(args.out) / scheme)
        rows.append(scheme_row(scheme, result, wall))
    command = ' '.join([COMMAND] + list(sys.argv[1:] if argv is None else argv))
    out += [f'Command: `{command}`', '',
            f'Study {base.name} ({base.scenario_source}, {base.duration:g} s at '
            f'{base.rate_hz:g} Hz, {len(base.drawn())} drawn parameters, seed {base.seed}), the '
            f'same {base.runs} draws under each scheme, in this process, chunks of '
            f'{base.chunk_size}. Success: finite and err_norm < {base.success_error:g} at '
            f't = {base.success_time:g} s.', '',
            f'| scheme | runs | success | non-finite | err_norm at {base.success_time:g} s '
            '(median) | (95 %) | wall [s] | runs/s |',
            '|---|---:|---:|---:|---:|---:|---:|---:|'] + rows
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
