#!/usr/bin/env python3
r"""
The loop per layout, without a recorder (but ``ofc-loop``): lockstep rate, real-time timing.

- lockstep: ``--lockstep-scenario`` (paper-2, the user's main job) for ``--steps`` periods at
  the scenario's rate; the plant reports steps per second.
- real time at each ``--rates``: ``--realtime-scenario`` (paper-1) for ``--seconds``; the
  plant reports the pose-to-torque latency (p50, p99), the periods in which no new torque
  arrived (missed) and the torques later than one period (late).

Layouts (``--layouts``, several are measured side by side, interleaved):

- ``processes``: the four nodes in four processes, as ``ofc-loop`` starts them;
- ``robot``: the plant in one process, the reference, observer and controller in another
  (``ofc-robot``, the composed bring-up a user picks for a fast loop);
- ``compose``: all four in one process (``ofc-compose``);
- ``ofc-loop``: lockstep only, the user's job as the README runs it: ``ofc-loop --scenario
  SCENARIO`` of the tree, its whole duration (``--steps`` does not apply), recorder and all.
  The figure is the plant's (the loop from its first step to its last); beside it the whole
  run's (start-up and recording included, ofc-loop's own figure), and, from ofc-loop's start
  to its exit (the comparison with the library and the plots included), the wall time outside
  the loop and the CPU time of ofc-loop and its nodes (every process, their middleware's
  threads too: the children's rusage).
- ``ofc-loop-robot``: the same with ``ofc-loop --layout robot``, the plant beside
  ``ofc-robot`` (the reference, observer and controller in one process).

Each configuration runs ``--repeats`` times and the median is quoted. With ``--base REV`` the
tree of ``REV`` (``git archive``) runs too, interleaved, for the ratios of this tree to it;
its nodes get this tree's per-node overrides (``node_overrides``), so ``REV`` must accept them:
2026aa1 (the state issue 19 measured) and later do, an older tree refuses an override it does
not declare (``expected_subscribers.clock``) and the run stops with the plant's error.
With ``--ring`` each repeat also runs the bare ring of ``bench/ring.py`` (three rclpy
processes, EventsExecutor driven by ``spin_once``, the nodes' executor) at the same rates,
interleaved with the loop runs, and the ratios are taken against it. The load average is
recorded before and after each run. ``--realtime-priority 0 50`` runs every configuration
(and the ring) twice, interleaved: on the ordinary scheduler and under SCHED_FIFO at 50 (the
nodes' ``realtime_priority``; a run whose log does not show it granted stops the benchmark);
``50/60`` gives the plant 60 and the other nodes 50 (the ring runs at 50). A ``+lock`` suffix
(``0 0+lock``) also sets every node's ``lock_memory`` (``processes`` and ``robot`` only; a run
whose nodes do not log their memory locked stops the benchmark).
Run from the repository root (``--quick``: one repeat of short runs, about 5 minutes per
tree)::

    timeout 3600 .venv/bin/python bench/loop_bench.py --ring --base main \
        --layouts processes robot --rates 500 1000 --json loop.json
    timeout 900 .venv/bin/python bench/loop_bench.py --quick --ring --layouts processes robot \
        --rates 500 1000
    timeout 2400 .venv/bin/python bench/loop_bench.py --ring --layouts processes robot \
        --rates 500 1000 --seconds 10 --realtime-priority 0 50
"""

import argparse
import json
import os
from pathlib import Path
import re
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from bench import ring  # noqa: E402
from bench.machine_info import export_revision, machine  # noqa: E402
from ofc_nodes.tools.loop import (node_command, node_overrides, NODES,  # noqa: E402
                                  robot_command, ROBOT_NODES)
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup  # noqa: E402
from ofc_nodes.tools.processes import clean_shared_memory, ros_environment  # noqa: E402
from ofc_robot.resources import resolve_config  # noqa: E402
from ofc_robot.scenario import load_scenario  # noqa: E402

LOCKSTEP_PATTERN = re.compile(r'(\d+) steps in ([\d.]+) s wall, ([\d.]+) steps/s')
REALTIME_PATTERN = re.compile(
    r'realtime timing: (\d+) poses, latency p50 ([\d.]+) us p99 ([\d.]+) us, missed (\d+) '
    r'\(([\d.]+) %\) periods without a new torque, late (\d+) \(([\d.]+) %\)')
# ofc-loop's own --layout of each of the user's-job layouts.
OFC_LOOP_LAYOUTS = {'ofc-loop': 'processes', 'ofc-loop-robot': 'robot'}
LAYOUTS = ('processes', 'robot', 'compose') + tuple(OFC_LOOP_LAYOUTS)
# The variant suffix that locks the nodes' memory, and what their log says then.
LOCK_SUFFIX = '+lock'
LOCKABLE_LAYOUTS = ('processes', 'robot')
MEMORY_LOCKED = 'memory locked (mlockall MCL_CURRENT | MCL_FUTURE)'


def start_layout(group, layout, scenario, clock, rate, duration, logs, tree=REPO_ROOT,
                 priority=0, plant_priority=None, lock=False):
    """Start the nodes of one layout of ``tree`` in ``group``; return the plant's process."""
    # In ``tree``'s folder: ``python -m`` puts the working folder first on sys.path, before
    # PYTHONPATH, so from anywhere else a node would import that folder's ofc_nodes.
    cwd = str(tree)
    params = Path(tree) / 'config' / resolve_config(scenario).name
    # A tree from before the realtime_priority parameter runs under chrt: the same policy
    # for every thread of its processes.
    own = (Path(tree) / 'ofc_nodes' / 'realtime.py').exists()

    def chrt(name):
        level = process_priority(name, priority, plant_priority)
        return ['chrt', '--fifo', str(level)] if level and not own else []
    # Given, 0 too: a parameter file's realtime_priority does not decide a variant.
    per_node = node_overrides(clock, rate, duration, recorded=False,
                              realtime_priority=priority if own else None)
    if own:
        per_node['plant_simulator']['realtime_priority'] = process_priority(
            'plant_simulator', priority, plant_priority)
    if lock:
        if layout not in LOCKABLE_LAYOUTS:
            raise ValueError(f'+lock is for the processes and robot layouts, not {layout}')
        for overrides in per_node.values():
            overrides['lock_memory'] = True
    if layout == 'compose':
        top = process_priority('composed', priority, plant_priority)
        return group.start('composed', chrt('composed') + [
            sys.executable, '-m', 'ofc_nodes.tools.compose', '--scenario', str(params),
            '--clock', clock, '--rate', str(rate), '--duration', str(duration)]
            + (['--realtime-priority', str(top)] if own else []), cwd=cwd)
    hosted = ROBOT_NODES if layout == 'robot' else ()
    for node in NODES:
        if node not in hosted:
            command = node_command(node, params, per_node[node], '', logs)
            group.start(node, chrt(node) + command, cwd=cwd)
    if hosted:
        # ofc-loop --layout robot's command, each node's overrides after the scenario.
        group.start('robot_nodes', chrt('robot_nodes') + robot_command(params, per_node, '',
                                                                       logs), cwd=cwd)
    return group['plant_simulator']


def has_layout(tree, layout):
    """Return whether ``tree`` (a base revision's, maybe older) has ``layout``."""
    if layout == 'robot':
        return (tree / 'ofc_nodes' / 'robot.py').exists()  # ofc-robot came with issue 19
    if layout == 'ofc-loop-robot':
        return "'--layout'" in (tree / 'ofc_nodes' / 'tools' / 'loop.py').read_text()
    return True


def process_priority(name, priority, plant_priority=None):
    """Return the SCHED_FIFO priority of the layout's process ``name`` (0: none)."""
    plant = priority if plant_priority is None else plant_priority
    if name == 'plant_simulator':
        return plant
    # One process of every node: the highest asked, as ofc_nodes.spinning gives it.
    return max(priority, plant) if name == 'composed' else priority


def require_granted(name, log, level):
    """Raise unless a node process's ``log`` says it runs under SCHED_FIFO at ``level``."""
    granted = f'SCHED_FIFO priority {level} for the'
    if granted not in log:
        raise RuntimeError(f'{name}: no {granted!r} in its log, so not real time:\n'
                           + log[-1500:])


def check_priority(group, priority, plant_priority=None, lock=False):
    """
    Raise unless every node process of ``group`` logged SCHED_FIFO (``plant_priority`` too).

    With ``lock``, also unless each logged its memory locked.
    """
    for process in group:
        level = process_priority(process.name, priority, plant_priority)
        # chrt itself fails, with its message, where the system refuses.
        if level and process.command[0] != 'chrt':
            require_granted(process.name, process.log_text('stderr'), level)
        if lock and MEMORY_LOCKED not in process.log_text('stderr'):
            raise RuntimeError(f'{process.name}: no {MEMORY_LOCKED!r} in its log:\n'
                               + process.log_text('stderr')[-1500:])


def run_ofc_loop(scenario, seed, tree=REPO_ROOT, priority=0, layout='processes',
                 launcher=('-m', 'ofc_nodes.tools.loop')):
    """
    Run ``ofc-loop --scenario SCENARIO --layout LAYOUT`` of ``tree`` as a user does.

    The recorder and all: the user's job. ``launcher`` is what follows the interpreter on the
    command line, before ofc-loop's arguments (``bench/recorder_variants.py`` gives its own).

    Returns the plant's lockstep line, parsed (the loop from its first step to its last), the
    whole run's steps per second (``whole_steps_per_s``: the processes' start and the
    recording's end included, ofc-loop's own figure) and the load.
    """
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # a fresh interpreter boots rclpy again
    load_before = os.getloadavg()[0]
    # ofc-loop waits for its node processes: their CPU time is in its children's.
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([sys.executable, *launcher, '--scenario', scenario,
                        '--out', out, '--quiet', '--domain-id',
                        str(allocate_domain_id(f'loop-bench-{seed}'))]
                       + (['--realtime-priority', str(priority)] if priority else [])
                       + (['--layout', layout] if layout != 'processes' else []),
                       cwd=str(tree), env=env, check=True, timeout=900,
                       stdout=subprocess.DEVNULL)
        # What the user waits for: ofc-loop from its start to its exit, plots included.
        job_wall = time.monotonic() - started
        cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary = json.loads(Path(out, 'summary.json').read_text())
        text = Path(out, 'logs', 'plant_simulator.stderr.log').read_text()
        for node in NODES if priority else ():
            process = 'robot' if layout == 'robot' and node in ROBOT_NODES else node
            require_granted(node, Path(out, 'logs', f'{process}.stderr.log').read_text(),
                            priority)
    match = LOCKSTEP_PATTERN.search(text)
    steps, loop_wall = int(match[1]), float(match[2])
    return {'steps': steps, 'wall_s': loop_wall, 'steps_per_s': float(match[3]),
            'whole_steps_per_s': summary['steps_per_second'],
            # Start-up, the recording's end, the comparison and the plots: the job's wall
            # time outside the loop, over the same span as the CPU time.
            'outside_loop_s': job_wall - loop_wall,
            'cpu_s': sum(getattr(cpu_after, name) - getattr(cpu_before, name)
                         for name in ('ru_utime', 'ru_stime')),
            'load_before': load_before, 'load_after': os.getloadavg()[0]}


def run_once(layout, scenario, clock, rate, duration, seed, tree=REPO_ROOT, priority=0,
             plant_priority=None, lock=False):
    """Run one layout of ``tree`` once; return the plant's timing line, parsed, and the load."""
    if layout in OFC_LOOP_LAYOUTS:
        if clock != 'lockstep' or plant_priority is not None or lock:
            raise ValueError(f'the {layout} layout runs lockstep, one priority for all, '
                             'unlocked')
        return run_ofc_loop(scenario, seed, tree, priority, OFC_LOOP_LAYOUTS[layout])
    # The nodes import ofc_nodes and ofc_robot from ``tree``.
    env = dict(ros_environment(allocate_domain_id(f'loop-bench-{seed}')), PYTHONPATH=str(tree))
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=duration * 20 + 120) as group:
            plant = start_layout(group, layout, scenario, clock, rate, duration, logs, tree,
                                 priority, plant_priority, lock)
            # Real time: the plant runs from its start until it is stopped, then reports.
            awaited = 'steps/s' if clock == 'lockstep' else 'state: running'
            if not plant.wait_for_output(awaited, timeout=duration * 20 + 60, stream='stderr'):
                raise RuntimeError(f'{layout} {clock}: no {awaited!r}:\n' + '\n'.join(
                    process.log_text()[-1500:] for process in group))
            if priority or plant_priority or lock:
                check_priority(group, priority, plant_priority, lock)
            if clock == 'realtime':
                time.sleep(duration)
                # The plant first, while the nodes still answer: its timing line would count
                # the periods after a node stops as missed (ofc-robot starts, and so stops,
                # after it).
                plant.stop()
        text = Path(logs, f'{plant.name}.stderr.log').read_text()
    clean_shared_memory()
    load = {'load_before': load_before, 'load_after': os.getloadavg()[0]}
    if clock == 'lockstep':
        match = LOCKSTEP_PATTERN.search(text)
        return {'steps': int(match[1]), 'wall_s': float(match[2]),
                'steps_per_s': float(match[3]), **load}
    match = REALTIME_PATTERN.search(text)
    if match is None:
        raise RuntimeError(f'no timing line in the plant log:\n{text[-2000:]}')
    return {'poses': int(match[1]), 'p50_us': float(match[2]), 'p99_us': float(match[3]),
            'missed_percent': float(match[5]), 'late_percent': float(match[7]), **load}


def priority_setting(text):
    """
    Return ``N`` or ``N/P`` (nodes, plant; SCHED_FIFO priorities 0-99) checked (argparse).

    Either may be followed by ``+lock`` (every node's ``lock_memory``): ``N+lock``,
    ``N/P+lock``.
    """
    parts = text.removesuffix(LOCK_SUFFIX).split('/')
    if not 1 <= len(parts) <= 2 or not all(
            part.isdigit() and 0 <= int(part) <= 99 for part in parts):
        raise argparse.ArgumentTypeError(f'N or N/P with priorities from 0 to 99, each maybe '
                                         f'with {LOCK_SUFFIX}, got {text!r}')
    return text


def median_of(runs):
    """Return the median of every numeric field over runs."""
    return {key: statistics.median(run[key] for run in runs) for key in runs[0]}


def ring_once(rates, seed, priority=0):
    """Run the bare ring once with the nodes' executor; return its summary by phase."""
    args = ring.parse_args(['--round-trips', '1000', '--realtime-priority', str(priority),
                            '--rates', *[str(r) for r in rates]])
    with tempfile.TemporaryDirectory() as logs:
        result = ring.ring_run(args, 'events_once', signal.SIGINT,
                               allocate_domain_id(f'loop-bench-ring-{seed}'), logs)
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


def markdown(results, args):
    """Return the Markdown table of the medians (and the ring and the ratios)."""
    rows = ['| tree | layout | run | steps/s or poses | p50 [us] | p99 [us] | missed [%] | '
            'late [%] | load before-after |', '|---|---|---|---:|---:|---:|---:|---:|---|']
    for (tree, layout, name), value in results['loop'].items():
        load = f'{value["load_before"]:.1f}-{value["load_after"]:.1f}'
        if name == 'lockstep':
            whole = (f' (whole run {value["whole_steps_per_s"]:.0f}; '
                     f'{value["outside_loop_s"]:.1f} s outside the loop, CPU '
                     f'{value["cpu_s"]:.1f} s)') if 'whole_steps_per_s' in value else ''
            rows.append(f'| {tree} | {layout} | lockstep {args.lockstep_scenario} | '
                        f'{value["steps_per_s"]:.0f} steps/s{whole} | - | - | - | - | {load} |')
        else:
            rows.append(f'| {tree} | {layout} | {name.replace("_", " ")} Hz '
                        f'{args.realtime_scenario} | {value["poses"]:.0f} | '
                        f'{value["p50_us"]:.0f} | {value["p99_us"]:.0f} | '
                        f'{value["missed_percent"]:.2f} | {value["late_percent"]:.2f} | {load} |')
    for ring_label, phases in results.get('ring', {}).items():
        for name, value in phases.items():
            rate = (f'{value["steps_per_s"]:.0f} round trips/s' if name == 'lockstep' else '-')
            rows.append(f'| - | {ring_label} | {name.replace("_", " ")} | {rate} | '
                        f'{value["p50_us"]:.0f} | {value["p99_us"]:.0f} | '
                        f'{value.get("missed_percent", float("nan")):.2f} | - | - |')
    for key, value in results.get('ratio', {}).items():
        rows.append(f'| ratio | {key} | | {value:.2f} | | | | | |')
    return '\n'.join(rows)


def main(argv=None):
    """Run the benchmark; print the medians (and ratios to the ring) as Markdown and JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--layouts', nargs='+', choices=LAYOUTS, default=['processes'])
    parser.add_argument('--lockstep-scenario', default='paper_2')
    parser.add_argument('--realtime-scenario', default='paper_1')
    parser.add_argument('--steps', type=int, default=3000, help='lockstep periods per run')
    parser.add_argument('--seconds', type=float, default=20.0, help='real-time run [s]')
    parser.add_argument('--rates', type=float, nargs='*', default=[500.0, 1000.0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--no-lockstep', action='store_true', help='real time only')
    parser.add_argument('--ring', action='store_true', help='measure the bare ring too')
    parser.add_argument('--base', default=None,
                        help='git revision whose tree runs too, side by side (e.g. main)')
    parser.add_argument('--quick', action='store_true',
                        help='one repeat, 1000 steps, 8 s real-time runs')
    parser.add_argument('--realtime-priority', type=priority_setting, nargs='+', default=['0'],
                        metavar='N[/P]',
                        help="the nodes' realtime_priority and the ring's: SCHED_FIFO at N "
                        '(0: the ordinary scheduler, the default), the plant at P if given; '
                        'several values run side by side, interleaved, each against its own '
                        'ring (at N)')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    if args.no_lockstep and set(OFC_LOOP_LAYOUTS) & set(args.layouts):
        parser.error('the ofc-loop layouts run lockstep only: drop them or --no-lockstep')
    unlockable = set(args.layouts) - set(LOCKABLE_LAYOUTS)
    if unlockable and any(p.endswith(LOCK_SUFFIX) for p in args.realtime_priority):
        parser.error(f'{LOCK_SUFFIX} is for the processes and robot layouts, not '
                     f'{", ".join(sorted(unlockable))}')
    if args.quick:
        args.repeats, args.steps, args.seconds = 1, 1000, 8.0
    lockstep_rate = load_scenario(args.lockstep_scenario).rate_hz
    priorities = args.realtime_priority
    loop_runs, ring_runs = {}, {priority: [] for priority in priorities}

    def levels(setting):
        nodes, _, plant = setting.removesuffix(LOCK_SUFFIX).partition('/')
        return int(nodes), int(plant) if plant else None, setting.endswith(LOCK_SUFFIX)
    seed = 0

    def label(name, priority):
        return name if len(priorities) == 1 else f'{name}, priority {priority}'
    with tempfile.TemporaryDirectory() as base_dir:
        trees = {'this tree': REPO_ROOT}
        if args.base:
            export_revision(args.base, base_dir)
            trees = {f'base {args.base}': Path(base_dir), **trees}
        for index in range(args.repeats):
            order = priorities if index % 2 == 0 else priorities[::-1]
            if args.ring:
                for priority in order:
                    seed += 1
                    ring_runs[priority].append(ring_once(args.rates, seed,
                                                         levels(priority)[0]))
            # Alternate the order of the trees, layouts and priorities from repeat to repeat.
            runs = [(name, layout, priority) for name in trees for layout in args.layouts
                    for priority in priorities
                    if has_layout(trees[name], layout)]
            for name, layout, priority in runs if index % 2 == 0 else reversed(runs):
                variant = label(name, priority)
                if not args.no_lockstep:
                    seed += 1
                    loop_runs.setdefault((variant, layout, 'lockstep'), []).append(run_once(
                        layout, args.lockstep_scenario, 'lockstep', lockstep_rate,
                        args.steps / lockstep_rate, seed, trees[name], *levels(priority)))
                for rate in args.rates if layout not in OFC_LOOP_LAYOUTS else ():
                    seed += 1
                    loop_runs.setdefault((variant, layout, f'realtime_{rate:g}'), []).append(
                        run_once(layout, args.realtime_scenario, 'realtime', rate,
                                 args.seconds, seed, trees[name], *levels(priority)))
                print(f'repeat {index} {variant} {layout} done', file=sys.stderr)
    results = {'loop': {key: median_of(runs) for key, runs in loop_runs.items()},
               'ratio': {}}
    for priority in priorities:
        for (tree, layout, name), value in results['loop'].items():
            base = results['loop'].get((label(next(iter(trees)), priority), layout, name))
            if tree == label('this tree', priority) and args.base and base is not None:
                key = 'steps_per_s' if name == 'lockstep' else 'p99_us'
                results['ratio'][f'{layout}: {name} {key}, {tree} / base'] = (
                    value[key] / base[key])
    if args.ring:
        results['ring'] = {label('bare ring', priority): {
            name: median_of([run[name] for run in ring_runs[priority]])
            for name in ring_runs[priority][0]} for priority in priorities}
        for (tree, layout, name), value in results['loop'].items():
            priority = next(p for p in priorities if tree in (label(t, p) for t in trees))
            ring_median = results['ring'][label('bare ring', priority)]
            if name == 'lockstep':
                results['ratio'][f'{tree}, {layout}: lockstep steps/s / ring round trips/s'] = (
                    value['steps_per_s'] / ring_median['lockstep']['steps_per_s'])
            else:
                results['ratio'][f'{tree}, {layout}: {name} p99 / ring p99'] = (
                    value['p99_us'] / ring_median[name]['p99_us'])
    command = ' '.join(argv if argv is not None else sys.argv[1:])
    print('\n'.join(['Machine:', ''] + [f'- {line}' for line in machine()] + [
        '', f'Command: `bench/loop_bench.py {command}`; medians of {args.repeats} runs.', '',
        markdown(results, args)]))
    if args.json:
        Path(args.json).write_text(json.dumps({
            'loop': {' '.join(key): value for key, value in results['loop'].items()},
            'runs': {' '.join(key): runs for key, runs in loop_runs.items()},
            'ring': results.get('ring'), 'ring_runs': ring_runs,
            'ratio': results.get('ratio')}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
