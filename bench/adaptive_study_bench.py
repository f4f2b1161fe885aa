#!/usr/bin/env python3
"""
Studies with and without the adaptation extension, through ofc-study's batch (issue 18).

Each pair is a study file and its ``*_adaptive`` twin in ``config/studies/`` (the same seed,
distributions and so plants, run ``i`` of one against run ``i`` of the other): by default the
default study, ``paper_1_mismatch`` (paper-1, +-20 % on ``m_c, I_c, d11, d22, a, r, b``,
``midpoint`` at 100 Hz, success ``err_norm < 0.05`` at 29.9 s), against
``paper_1_mismatch_adaptive``. Every study runs its first ``--runs`` runs (the file's count
when smaller) with :func:`ofc_robot.study.run_study` in this process, one chunk after the
other, as ``ofc-study`` does, and writes what ``ofc-study`` writes (runs.csv, summary.json,
the plots) into ``--out/<study>/``.

Prints a Markdown table (runs, success, non-finite, err_norm at the success time, the runs
that succeed with the extension and not without, and the reverse, wall time) and writes it
with the machine and the command into ``--out/comparison.json``. Run from the repository
root (``OUT`` a folder; the second runs the other pairs of issue 18)::

    nice -n 10 .venv/bin/python bench/adaptive_study_bench.py --runs 10000 --out OUT
    PAIRS=circle_mismatch,figure_eight_mismatch,parking_mismatch,paper_1_slope,paper_1_coulomb
    nice -n 10 .venv/bin/python bench/adaptive_study_bench.py --runs 200 --pairs $PAIRS --out OUT

"""

import argparse
import json
from pathlib import Path
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from machine_info import machine  # noqa: E402, I100
from ofc_robot.study import load_study, Progress, run_study, write_study  # noqa: E402


def run_one(name, runs, chunk_size, out, quiet):
    """Run the first ``runs`` runs of study ``name``; write its files; return its result."""
    study = load_study(name.replace('_', '-'))
    changes = {'runs': min(runs, study.runs)}
    if chunk_size:
        changes['chunk_size'] = chunk_size
    study = study.with_changes(**changes)
    progress = None if quiet else Progress(len(study.chunks()), study.runs)
    result = run_study(study, progress=progress)
    write_study(result, out / name)
    return result


def row(name, result, other=None):
    """Return the table's entries of one study; ``other`` is the study it is compared with."""
    table = result.table
    finite = table['finite']
    judged = table['success_error'][finite]
    entry = {'study': name, 'runs': int(len(finite)),
             'success_rate': float(np.mean(table['success'])),
             'success_count': int(np.sum(table['success'])),
             'non_finite': int(np.sum(~finite)),
             'success_error_median': float(np.median(judged)) if judged.size else None,
             'success_error_p95': float(np.percentile(judged, 95)) if judged.size else None,
             'wall_time_s': result.wall_time}
    if other is not None:
        assert (table['seed'] == other.table['seed']).all(), 'the pair must share its runs'
        entry['only_this'] = int(np.sum(table['success'] & ~other.table['success']))
        entry['only_the_other'] = int(np.sum(~table['success'] & other.table['success']))
    return entry


def markdown(rows):
    """Return the comparison as a Markdown table."""
    lines = ['| study | runs | success | non-finite | err_norm when judged: median / p95 | '
             'succeed only with / only without the extension | wall [s] |',
             '|---|---:|---:|---:|---|---|---:|']
    for entry in rows:
        pair = (f"{entry['only_this']} / {entry['only_the_other']}" if 'only_this' in entry
                else '')
        median, p95 = entry['success_error_median'], entry['success_error_p95']
        errors = '-' if median is None else f'{median:.3g} / {p95:.3g}'
        lines.append(f"| `{entry['study']}` | {entry['runs']} | "
                     f"{100.0 * entry['success_rate']:.1f} % ({entry['success_count']}) | "
                     f"{entry['non_finite']} | {errors} | {pair} | {entry['wall_time_s']:.0f} |")
    return '\n'.join(lines)


def main(argv=None):
    """Run the pairs, print the table, write comparison.json."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--pairs', default='paper_1_mismatch',
                        help='study files (config/studies, without .yaml) whose _adaptive '
                             'twins run beside them, comma-separated')
    parser.add_argument('--runs', type=int, default=10000,
                        help="runs of each study (at most the file's)")
    parser.add_argument('--chunk-size', type=int, default=1000,
                        help='runs per batch (the same draws and numbers to round-off)')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    host = machine()  # the load before the runs
    started = time.perf_counter()
    for name in args.pairs.split(','):
        adaptive = run_one(f'{name}_adaptive', args.runs, args.chunk_size, out, args.quiet)
        plain = run_one(name, args.runs, args.chunk_size, out, args.quiet)
        rows += [row(name, plain), row(f'{name}_adaptive', adaptive, plain)]
    text = markdown(rows)
    print(text)
    (out / 'comparison.json').write_text(json.dumps(
        {'machine': host, 'command': sys.argv, 'wall_time_s': time.perf_counter() - started,
         'rows': rows, 'markdown': text}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
