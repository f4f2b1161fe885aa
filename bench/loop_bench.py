#!/usr/bin/env python3
"""
Benchmark of the four-node loop, without a recorder: lockstep rate and real-time timing.

- lockstep: ``paper-1`` for ``--steps`` periods at 100 Hz; the plant reports steps per second.
- real time at each ``--rates``: ``paper-1`` for ``--seconds``; the plant reports the
  pose-to-torque latency (p50, p99) and the periods in which no torque arrived in time.

Each configuration runs ``--repeats`` times and the median is quoted. With ``--ring`` each
repeat also runs the bare ring of ``bench/ring.py`` (EventsExecutor driven by ``spin_once``, the
nodes' executor) at the same rates, interleaved with the loop runs, and the ratios are taken
against it. With ``--composed`` the four nodes run in one process (``ofc-compose``) instead of
four. Run from the repository root::

    .venv/bin/python bench/loop_bench.py --ring --json loop.json
"""

import argparse
import json
from pathlib import Path
import re
import signal
import statistics
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from bench import ring  # noqa: E402
from ofc_nodes.tools.loop import node_command, NODES  # noqa: E402
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup  # noqa: E402
from ofc_nodes.tools.processes import clean_shared_memory, ros_environment  # noqa: E402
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


def run_once(clock, rate, duration, executor, seed, composed=False):
    """Run the four nodes once and return the plant's timing line, parsed."""
    params = resolve_config('paper_1')
    env = ros_environment(allocate_domain_id(f'loop-bench-{seed}', 100, 139))
    per_node = overrides(clock, rate, duration, executor)
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=duration * 20 + 120) as group:
            if composed:
                plant = group.start('composed', [
                    sys.executable, '-m', 'ofc_nodes.tools.compose', '--scenario', 'paper_1',
                    '--clock', clock, '--rate', str(rate), '--duration', str(duration)])
            else:
                for node in NODES:
                    group.start(node, node_command(node, params, per_node[node], '', logs))
                plant = group['plant_simulator']
            if clock == 'lockstep':
                plant.wait_for_output('steps/s', timeout=duration * 20 + 60, stream='stderr')
            else:
                time.sleep(duration + 3.0)
        text = Path(logs, f'{plant.name}.stderr.log').read_text()
    clean_shared_memory()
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


def ring_once(rates, seed):
    """Run the bare ring once with the nodes' executor; return its summary by phase."""
    args = ring.parse_args(['--round-trips', '1000', '--rates', *[str(r) for r in rates]])
    with tempfile.TemporaryDirectory() as logs:
        result = ring.ring_run(args, 'events_once', signal.SIGINT,
                               allocate_domain_id(f'loop-bench-ring-{seed}', 100, 139), logs)
    if 'error' in result:
        raise RuntimeError(f'ring: {result["error"]}')
    summary = {'lockstep': {'steps_per_s': result['sequential']['round_trips_per_s'],
                            'p50_us': result['sequential']['p50_us'],
                            'p99_us': result['sequential']['p99_us']}}
    for rate in rates:
        phase = result[f'rate_{int(rate)}hz']
        # The ring's counterpart of a missed period: a reply later than one period.
        summary[f'realtime_{rate:g}'] = {
            'p50_us': phase['p50_us'], 'p99_us': phase['p99_us'],
            'missed_percent': 100.0 * phase['replies_later_than_period'] / max(phase['ticks'],
                                                                               1)}
    return summary


def main(argv=None):
    """Run the benchmark and print the medians (and ratios to the ring) as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--steps', type=int, default=2000)
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--rates', type=float, nargs='*', default=[200.0, 500.0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--executor', default='', help='executor parameter of the nodes')
    parser.add_argument('--composed', action='store_true', help='the nodes in one process')
    parser.add_argument('--ring', action='store_true', help='measure the bare ring too')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    loop_runs, ring_runs = {}, []
    seed = 0
    for _ in range(args.repeats):
        if args.ring:
            seed += 1
            ring_runs.append(ring_once(args.rates, seed))
        seed += 1
        loop_runs.setdefault('lockstep', []).append(
            run_once('lockstep', 100.0, args.steps / 100.0, args.executor, seed, args.composed))
        for rate in args.rates:
            seed += 1
            loop_runs.setdefault(f'realtime_{rate:g}', []).append(
                run_once('realtime', rate, args.seconds, args.executor, seed, args.composed))
    results = {'loop': {name: median_of(runs) for name, runs in loop_runs.items()},
               'loop_runs': loop_runs}
    if ring_runs:
        ring_median = {name: median_of([run[name] for run in ring_runs])
                       for name in ring_runs[0]}
        results['ring'] = ring_median
        results['ring_runs'] = ring_runs
        results['ratio'] = {
            'lockstep_rate': results['loop']['lockstep']['steps_per_s']
            / ring_median['lockstep']['steps_per_s'],
            **{f'{name}_p99': results['loop'][name]['p99_us'] / ring_median[name]['p99_us']
               for name in ring_median if name != 'lockstep'}}
    print(json.dumps({key: results[key] for key in ('loop', 'ring', 'ratio') if key in results},
                     indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
