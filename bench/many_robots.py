#!/usr/bin/env python3
"""
How many robots fit on this machine in real time at 100 Hz with under 1 % missed periods.

Two ways to run each robot's four nodes (each robot in its own namespace, one DDS domain):

- ``processes``: one process per node, as ``ofc-loop`` starts them;
- ``composed``: one process per robot holding its four nodes in one executor (``ofc-compose``);
- ``packed``: ``--processes`` processes (default 2: one per core), each holding the nodes of
  an equal share of the robots in one executor (``ofc-compose --robots K``).

For each N it runs the robots for ``--seconds``, then reads every plant's timing line (missed
periods, pose-to-torque latency). Run from the repository root::

    .venv/bin/python bench/many_robots.py --json many.json
"""

import argparse
import json
from pathlib import Path
import re
import statistics
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_nodes.tools.loop import node_command, node_overrides, NODES  # noqa: E402
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup  # noqa: E402
from ofc_nodes.tools.processes import ros_environment  # noqa: E402
from ofc_robot.resources import resolve_config  # noqa: E402

TIMING = re.compile(r'realtime timing: (\d+) poses, latency p50 ([\d.]+) us p99 ([\d.]+) us, '
                    r'missed (\d+)')


def run(mode, robots, seconds, rate, scenario, processes=2):
    """Run ``robots`` robots and return the timing of every plant."""
    params = resolve_config(scenario)
    env = ros_environment(allocate_domain_id(f'many-{mode}-{robots}-{time.time()}'))
    overrides = node_overrides('realtime', rate, 0.0, recorded=False)
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=seconds * 4 + 300) as group:
            for index in range(robots):
                namespace = f'robot{index}'
                if mode == 'processes':
                    for node in NODES:
                        group.start(f'{namespace}-{node}',
                                    node_command(node, params, overrides[node], namespace,
                                                 logs))
                elif mode == 'composed':
                    group.start(namespace, compose_command(scenario, index, 1, rate))
            if mode == 'packed':
                shares = [len(range(i, robots, processes)) for i in range(processes)]
                first = 0
                for share in (s for s in shares if s):
                    group.start(f'robots{first}', compose_command(scenario, first, share, rate))
                    first += share
            # Start-up of many Python processes on two cores takes a while; timing counts
            # from each plant's first torque.
            time.sleep(seconds + 3.0 * robots)
        # One line per plant; a packed process logs several.
        plants = [m for p in Path(logs).glob('*.stderr.log')
                  for m in TIMING.finditer(p.read_text())]
    poses = [int(m[1]) for m in plants]
    missed = [int(m[4]) for m in plants]
    return {'robots': robots, 'plants_reporting': len(plants),
            'missed_percent': 100.0 * sum(missed) / max(sum(poses), 1),
            'worst_missed_percent': max((100.0 * m / max(p, 1) for m, p in zip(missed, poses)),
                                        default=100.0),
            'p50_us': statistics.median(float(m[2]) for m in plants) if plants else None,
            'p99_us': max(float(m[3]) for m in plants) if plants else None}


def compose_command(scenario, first, robots, rate):
    """Return the ``ofc-compose`` command for robots ``first`` .. ``first + robots - 1``."""
    return [sys.executable, '-m', 'ofc_nodes.tools.compose', '--scenario', scenario, '--robots',
            str(robots), '--first', str(first), '--rate', str(rate), '--clock', 'realtime',
            '--duration', '0']


def main(argv=None):
    """Sweep the number of robots in both modes and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=15.0)
    parser.add_argument('--rate', type=float, default=100.0)
    parser.add_argument('--scenario', default='circle')
    parser.add_argument('--counts', type=int, nargs='*', default=[1, 2, 3, 4, 6, 8, 10, 12])
    parser.add_argument('--modes', nargs='*', default=['processes', 'composed', 'packed'])
    parser.add_argument('--processes', type=int, default=2, help='processes in packed mode')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    results = {}
    for mode in args.modes:
        results[mode] = []
        for robots in args.counts:
            result = run(mode, robots, args.seconds, args.rate, args.scenario, args.processes)
            results[mode].append(result)
            print(json.dumps({mode: result}), flush=True)
            if result['plants_reporting'] < robots or result['worst_missed_percent'] >= 5.0:
                break
    print('| mode | N | plants reporting | missed (all) | worst robot | p50 | worst p99 |')
    print('|---|---:|---:|---:|---:|---:|---:|')
    for mode, rows in results.items():
        for r in rows:
            print(f'| {mode} | {r["robots"]} | {r["plants_reporting"]} | '
                  f'{r["missed_percent"]:.2f} % | {r["worst_missed_percent"]:.2f} % | '
                  f'{r["p50_us"] or 0:.0f} us | {r["p99_us"] or 0:.0f} us |')
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
