#!/usr/bin/env python3
"""
Cost of a formula reference in ``ofc-sim``: a figure-eight as an ``expression`` profile.

Runs ``ofc-sim --mode continuous`` (``ofc_robot.cli.main``, outputs and plots included) on
``config/figure_eight.yaml`` (``figure_eight`` profile: velocities in closed form, the pose
integrated on the reference's 1 ms grid) and on the same file with the profile written as
formulas in t (``expression``, differentiated by sympy), alternately, median of ``--runs``.
Then the expression once more with ``VirtualRobot``'s grid walk as it was before the window
of recent grid poses (every step back restarted from the last checkpoint, up to 1 s back).

Prints the machine and a Markdown table. Run from the repository root::

    timeout 900 .venv/bin/python bench/bench_reference.py

"""

import argparse
import contextlib
import io
import math
import pathlib
import statistics
import sys
import tempfile
import time

from machine_info import machine
from ofc_robot import cli
from ofc_robot.reference import BESSEL_J0_FIRST_ZERO, VirtualRobot
from ofc_robot.resources import config_dir

COMMAND = 'timeout 900 .venv/bin/python bench/bench_reference.py'


def expression_file(folder):
    """Write figure_eight.yaml with its profile as formulas in t; return the path."""
    text = (config_dir() / 'figure_eight.yaml').read_text()
    frequency = 2.0 * math.pi / 40.0
    old = '      type: figure_eight\n      speed: 0.3\n      period: 40.0\n'
    assert old in text, 'config/figure_eight.yaml changed: update this benchmark'
    new = ("      type: expression\n      v_d: '0.3'\n"
           f"      w_d: '{BESSEL_J0_FIRST_ZERO * frequency!r}*cos({frequency!r}*t)'\n")
    path = pathlib.Path(folder) / 'figure_eight_expression.yaml'
    path.write_text(text.replace(old, new))
    return path


def old_grid_pose(self, index):
    """``VirtualRobot._grid_pose`` before the window: walk from the last point or checkpoint."""
    every = self._CHECKPOINT_EVERY
    cursor_index, cursor_pose = getattr(self, '_old_cursor', (0, self.initial_pose))
    checkpoint = min(index // every, len(self._checkpoints) - 1)
    if cursor_index <= index and cursor_index >= checkpoint * every:
        position, pose = cursor_index, cursor_pose
    else:
        position, pose = checkpoint * every, self._checkpoints[checkpoint]
    while position < index:
        pose = self._rk4(position * self.step, pose, self.step)
        position += 1
        if position % every == 0 and position // every == len(self._checkpoints):
            self._checkpoints.append(pose)
    self._old_cursor = (position, pose)
    return pose


def run_ofc_sim(scenario, folder):
    """Run ``ofc-sim`` continuous (its output lines dropped); return the wall time [s]."""
    started = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(['--scenario', str(scenario), '--out', str(folder)])
    wall = time.perf_counter() - started
    if code != 0:
        raise RuntimeError(f'ofc-sim failed on {scenario}')
    return wall


def main(argv=None):
    """Run the benchmark and print Markdown; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=3, help='runs of each case')
    args = parser.parse_args(argv)
    out = ['Machine:', ''] + [f'- {line}' for line in machine()] + ['']
    with tempfile.TemporaryDirectory(prefix='bench-reference-') as folder:
        expression = expression_file(folder)
        cases = {'figure_eight (closed-form velocities)': config_dir() / 'figure_eight.yaml',
                 'expression (the same figure-eight as formulas)': expression}
        walls = {label: [] for label in cases}
        for _ in range(args.runs):
            for label, scenario in cases.items():
                walls[label].append(run_ofc_sim(scenario, pathlib.Path(folder) / 'out'))
                print(f'{label}: {walls[label][-1]:.2f} s', file=sys.stderr)
        new_grid_pose = VirtualRobot._grid_pose
        VirtualRobot._grid_pose = old_grid_pose
        try:
            old = run_ofc_sim(expression, pathlib.Path(folder) / 'out')
        finally:
            VirtualRobot._grid_pose = new_grid_pose
    base = statistics.median(walls['figure_eight (closed-form velocities)'])
    out += [f'Command: `{COMMAND}`', '',
            f'`ofc-sim --mode continuous` on config/figure_eight.yaml (80 s simulated, '
            f'8001 rows, outputs and plots included), median of {args.runs} runs, '
            'alternated; the last row is one run.', '',
            '| reference | wall [s] | / figure_eight |', '|---|---:|---:|']
    for label, values in walls.items():
        median = statistics.median(values)
        out.append(f'| {label} | {median:.2f} | {median / base:.2f} |')
    out.append(f'| expression, grid walk before the window (one run) | {old:.2f} | '
               f'{old / base:.2f} |')
    print('\n'.join(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
