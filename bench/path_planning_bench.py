#!/usr/bin/env python3
"""
Time to plan a 2 m path with one 90-degree corner, from rest at headings all around.

Each case is ``PlannedReference.follow`` from rest at the origin along ``(0, 0) -> (1, 0) ->
(1, +-1)``, the reference's heading ``offset`` off the first leg, with the schema's limits and
robot (the reference node's defaults). It prints, for this tree and a base revision side by
side (``--base REV``, run in a subprocess on ``git archive REV``, interleaved), the wall time
to plan each case (median of ``--repeats``), the plan's duration and the ratios.

Run from the repository root::

    timeout 1800 .venv/bin/python bench/path_planning_bench.py --base main
"""

import argparse
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
# Heading of the reference off the first leg [degrees]: a join that turns nearly around was
# the slow case (issue #17: 18.9 s in the reference node).
OFFSETS = (0, 45, 90, 135, 170, 180, -45, -90, -135, -170)
TURNS = (1, -1)


def measure(repeats):
    """Return ``{case: (median wall time [s], plan duration [s] or None)}`` in this process."""
    from ofc_robot.scenario import scenario_from_parameters

    results = {}
    for turn in TURNS:
        for offset in OFFSETS:
            path = [(0.0, 0.0), (1.0, 0.0), (1.0, float(turn))]
            document = {'/**/reference': {'ros__parameters': {
                'profile': {'type': 'goals'}, 'initial_pose': [0.0, 0.0, math.radians(offset)]}}}
            walls, duration = [], None
            for _ in range(repeats):
                timeline = scenario_from_parameters(document).make_reference().timeline
                began = time.perf_counter()
                outcome = timeline.follow(0.0, path)
                walls.append(time.perf_counter() - began)
                duration = outcome.duration if outcome.accepted else None
            results[f'turn {"left" if turn > 0 else "right"}, heading {offset:+d} deg'] = (
                statistics.median(walls), duration)
    return results


def run_tree(tree, repeats):
    """Run :func:`measure` in a subprocess on ``tree``; return its result."""
    command = [sys.executable, str(BENCH_DIR / 'path_planning_bench.py'), '--child',
               '--repeats', str(repeats)]
    # The child imports the tree's ofc_robot; a parent venv's rclpy bootstrap is not needed.
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(command, env=env, cwd=str(tree), capture_output=True, text=True,
                          timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(f'{tree}: {done.stderr[-3000:]}')
    return json.loads(done.stdout.strip().splitlines()[-1])


def cell(value, digits=3):
    """Format a number, or the refusal of a plan."""
    return 'refused' if value is None else f'{value:.{digits}f}'


def main(argv=None):
    """Print the table (this tree, and a base revision side by side)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=1, help='plans per case (median)')
    parser.add_argument('--base', default=None, help='git revision to compare against')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.repeats)))
        return 0
    sys.path.insert(0, str(REPO_ROOT))
    from bench.machine_info import export_revision, machine

    with tempfile.TemporaryDirectory() as base_dir:
        trees = {'this tree': REPO_ROOT}
        if args.base:
            export_revision(args.base, base_dir)
            trees = {f'base {args.base}': Path(base_dir), **trees}
        runs = {name: run_tree(tree, args.repeats) for name, tree in trees.items()}
    names = list(trees)
    flags = ' '.join(argv if argv is not None else sys.argv[1:])
    lines = ['Machine:', ''] + [f'- {line}' for line in machine()] + [
        '', f'Command: `bench/path_planning_bench.py {flags}`; load average at the end '
        f'{os.getloadavg()[0]:.2f}.', '',
        '| case | ' + ' | '.join(f'plan time [s], {n}' for n in names)
        + ' | ' + ' | '.join(f'plan duration [s], {n}' for n in names)
        + (' | base / this tree (plan time) |' if args.base else ' |'),
        '|---|' + '---:|' * (2 * len(names) + bool(args.base))]
    for case in runs['this tree']:
        walls = [runs[name][case][0] for name in names]
        durations = [runs[name][case][1] for name in names]
        ratio = f' | {walls[0] / walls[-1]:.1f}' if args.base else ''
        lines.append(f'| {case} | ' + ' | '.join(cell(w) for w in walls) + ' | '
                     + ' | '.join(cell(d, 1) for d in durations) + ratio + ' |')
    for label, pick in (('median', statistics.median), ('largest', max)):
        walls = [pick(value[0] for value in runs[name].values()) for name in names]
        ratio = f' | {walls[0] / walls[-1]:.1f}' if args.base else ''
        lines.append(f'| {label} | ' + ' | '.join(cell(w) for w in walls) + ' | '
                     + ' | '.join('' for _ in names) + ratio + ' |')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
