#!/usr/bin/env python3
"""
The loop with and without the compiled hot loops: one tree, ``OFC_NUMBA=0`` against numba.

Runs ``bench/loop_bench.py``'s ``run_once`` (paper-1 in real time, or paper-2 in lockstep)
``--repeats`` times with ``OFC_NUMBA=0`` (the flat loops as Python) and with numba,
alternating which goes first, and prints each run and the medians. The same tree both ways, so
only the compilation differs. From the repository root::

    timeout 900 .venv/bin/python bench/compiled_ab.py --layout processes --rate 1000 --repeats 5
    timeout 900 .venv/bin/python bench/compiled_ab.py --clock lockstep --repeats 5
"""

import argparse
import os
import statistics
import sys

from loop_bench import LAYOUTS, run_once
from machine_info import machine
from ofc_robot.compiled import ENABLE_VARIABLE


def main(argv=None):
    """Run the pairs; print the runs and the medians."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--layout', choices=LAYOUTS, default='processes')
    parser.add_argument('--clock', choices=('realtime', 'lockstep'), default='realtime')
    parser.add_argument('--rate', type=float, default=1000.0, help='real time: rate [Hz]')
    parser.add_argument('--seconds', type=float, default=10.0, help='real time: run length')
    parser.add_argument('--repeats', type=int, default=5)
    args = parser.parse_args(argv)
    scenario, rate, seconds = (('paper_1', args.rate, args.seconds) if args.clock == 'realtime'
                               else ('paper_2', 100.0, 30.0))
    runs = {'0': [], '1': []}
    for repeat in range(args.repeats):
        for flag in ('0', '1') if repeat % 2 == 0 else ('1', '0'):
            os.environ[ENABLE_VARIABLE] = flag
            result = run_once(args.layout, scenario, args.clock, rate, seconds, 700 + repeat)
            runs[flag].append(result)
            print(f'repeat {repeat} {ENABLE_VARIABLE}={flag}: {result}', flush=True)
    for line in machine():
        print(f'- {line}')
    keys = ('steps_per_s',) if args.clock == 'lockstep' else ('missed_percent', 'p99_us')
    for flag, name in (('0', 'as Python (OFC_NUMBA=0)'), ('1', 'compiled by numba')):
        medians = ', '.join(f'{key} {statistics.median(r[key] for r in runs[flag]):g}'
                            for key in keys)
        spread = ', '.join(f'{key} {min(r[key] for r in runs[flag]):g}-'
                           f'{max(r[key] for r in runs[flag]):g}' for key in keys)
        print(f'{name}: medians {medians}; runs {spread}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
