#!/usr/bin/env python3
"""
Benchmark of the four-node loop, without a recorder: lockstep rate and real-time timing.

- lockstep: ``paper-1`` for ``--steps`` periods at 100 Hz; the plant reports steps per second.
- real time at each ``--rates``: ``paper-1`` for ``--seconds``; the plant reports the
  pose-to-torque latency (p50, p99) and the periods in which no torque arrived in time.

Each configuration runs ``--repeats`` times and the median is quoted. Run from the repository
root::

    .venv/bin/python bench/loop_bench.py --json loop.json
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

from ofc_nodes.loop import node_command, NODES  # noqa: E402
from ofc_nodes.processes import allocate_domain_id, ProcessGroup  # noqa: E402
from ofc_nodes.processes import ros_environment  # noqa: E402
from ofc_robot.resources import resolve_config  # noqa: E402

LOCKSTEP_PATTERN = re.compile(r'(\d+) steps in ([\d.]+) s wall, ([\d.]+) steps/s')
REALTIME_PATTERN = re.compile(r'realtime timing: (\d+) poses, latency p50 ([\d.]+) us p99 '
                              r'([\d.]+) us, missed (\d+)')


def overrides(clock, rate, duration, executor):
    """Return per-node parameters for a run without recorder."""
    shared = {'clock_mode': clock, 'rate_hz': float(rate), 'scenario.duration': float(duration)}
    if executor:
        shared['executor'] = executor
    sim_time = {'use_sim_time': clock == 'lockstep'}
    return {'plant_simulator': dict(shared, **{'expected_subscribers.pose': 2}),
            'observer': dict(shared, **sim_time,
                             **{'expected_subscribers.state_estimate': 1}),
            'controller': dict(shared, **sim_time, **{'expected_subscribers.wheel_torque': 2}),
            'reference': dict(shared, **sim_time, **({} if clock == 'lockstep' else {
                'preview_step': 0.02, 'horizon': 0.3}))}


def run_once(clock, rate, duration, executor, seed):
    """Run the four nodes once and return the plant's timing line, parsed."""
    params = resolve_config('paper_1')
    env = ros_environment(allocate_domain_id(f'loop-bench-{seed}', 100, 139))
    per_node = overrides(clock, rate, duration, executor)
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=duration * 20 + 120) as group:
            for node in NODES:
                group.start(node, node_command(node, params, per_node[node], ''))
            plant = group['plant_simulator']
            if clock == 'lockstep':
                plant.wait_for_output('steps/s', timeout=duration * 20 + 60, stream='stderr')
            else:
                time.sleep(duration + 3.0)
        text = Path(logs, 'plant_simulator.stderr.log').read_text()
    pattern = LOCKSTEP_PATTERN if clock == 'lockstep' else REALTIME_PATTERN
    match = pattern.search(text)
    if match is None:
        raise RuntimeError(f'no timing line in the plant log:\n{text[-2000:]}')
    if clock == 'lockstep':
        return {'steps': int(match[1]), 'wall_s': float(match[2]),
                'steps_per_s': float(match[3])}
    poses, missed = int(match[1]), int(match[4])
    return {'poses': poses, 'p50_us': float(match[2]), 'p99_us': float(match[3]),
            'missed': missed, 'missed_percent': 100.0 * missed / max(poses, 1)}


def median_of(runs):
    """Return the median of every numeric field over runs."""
    return {key: statistics.median(run[key] for run in runs) for key in runs[0]}


def main(argv=None):
    """Run the benchmark and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--steps', type=int, default=2000)
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--rates', type=float, nargs='*', default=[200.0, 500.0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--executor', default='', help='executor parameter of the nodes')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    results = {}
    seed = 0
    runs = []
    for _ in range(args.repeats):
        seed += 1
        runs.append(run_once('lockstep', 100.0, args.steps / 100.0, args.executor, seed))
    results['lockstep'] = median_of(runs)
    for rate in args.rates:
        runs = []
        for _ in range(args.repeats):
            seed += 1
            runs.append(run_once('realtime', rate, args.seconds, args.executor, seed))
        results[f'realtime_{rate:g}'] = median_of(runs)
    print(json.dumps(results, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
