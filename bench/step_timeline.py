#!/usr/bin/env python3
r"""
Where a lockstep step's time goes: the critical path from one pose to the next, hop by hop.

Runs paper-2 in lockstep (as ``bench/loop_bench.py`` does: no recorder) in each of
``--layouts`` and, in every node process, timestamps the entry and exit of the callbacks and
publish calls on the loop's path with ``time.perf_counter_ns`` (``CLOCK_MONOTONIC``, one clock
for every process on the host). The nodes' code is not changed: each node starts through this
script (``--run MODULE``), which wraps the methods listed in ``TRACED`` on their classes and
then calls the module's ``main``. A step is followed from the plant's pose publish, through
the observer (pose in, estimate out) and the controller (estimate in, torque out), back to the
plant (torque in, the next pose out); each segment's median over the steps is printed, with
the step period they add up to. With ``--ring`` the bare ring (``bench/ring.py``) runs in the
same invocation, for its time per hop (round trip / 3).

The wrappers cost about a microsecond per call, a few per step. From the repository root::

    timeout 600 .venv/bin/python bench/step_timeline.py --ring --layouts processes robot
"""

import argparse
import bisect
import importlib
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

# (module, class, method, event name) of each traced call.
TRACED = (
    ('ofc_nodes.plant_simulator', 'PlantSimulator', '_on_stamped_torque', 'plant.torque'),
    ('ofc_nodes.plant_simulator', 'PlantSimulator', '_publish_pose', 'plant.publish_pose'),
    ('ofc_nodes.observer', 'ObserverNode', '_on_pose', 'observer.pose'),
    ('ofc_nodes.observer', 'ObserverNode', '_on_torque', 'observer.torque'),
    ('ofc_nodes.observer', 'ObserverNode', '_send', 'observer.publish'),
    ('ofc_nodes.controller', 'ControllerNode', '_on_pose', 'controller.pose'),
    ('ofc_nodes.controller', 'ControllerNode', '_on_estimate', 'controller.estimate'),
    ('ofc_nodes.controller', 'ControllerNode', '_compute', 'controller.compute'),
    ('ofc_nodes.controller', 'ControllerNode', '_publish_torque', 'controller.publish'),
    ('ofc_nodes.controller', 'ControllerNode', '_on_reference', 'controller.reference'),
)
# The critical path of one step: (event, label of the segment that ends at it).
PATH = (
    ('plant.publish_pose>', None),
    ('plant.publish_pose<', 'plant: publish the pose'),
    ('observer.pose>', 'pose to the observer (transport, wake-ups, taking it)'),
    ('observer.publish>', 'observer: pose check, observer step, encoding'),
    ('observer.publish<', 'observer: publish the estimate'),
    ('controller.estimate>', 'estimate to the controller'),
    ('controller.compute>', 'controller: decode, pairing, pose and estimate in'),
    ('controller.publish>', 'controller: the law (held_torque), shaping, encoding'),
    ('controller.publish<', 'controller: publish the torque'),
    ('plant.torque>', 'torque to the plant'),
    ('plant.publish_pose>', 'plant: the period (model RK4), the next pose encoded'),
)
SKIP_STEPS = 200  # at each end: discovery, the start, the stop
TRACE_DIR_VARIABLE = 'OFC_STEP_TIMELINE_DIR'
EXTRA_VARIABLE = 'OFC_STEP_TIMELINE_EXTRA'  # more methods, MODULE:CLASS.METHOD ...


def run_node(module_name, argv):
    """Start one node module with its traced methods wrapped; write the events at the end."""
    events = []
    clock = time.perf_counter_ns

    def wrapped(method, name):
        enter, leave = name + '>', name + '<'

        def traced(*args, **kwargs):
            events.append((clock(), enter))
            try:
                return method(*args, **kwargs)
            finally:
                events.append((clock(), leave))
        return traced

    extra = [tuple(item.replace(':', '.').rsplit('.', 2)) + (item,)
             for item in os.environ.get(EXTRA_VARIABLE, '').split()]
    for module, cls, method, name in TRACED + tuple(extra):
        owner = getattr(importlib.import_module(module), cls)
        setattr(owner, method, wrapped(getattr(owner, method), name))
    sys.argv = [module_name] + argv
    try:
        return importlib.import_module(module_name).main()
    finally:
        folder = os.environ.get(TRACE_DIR_VARIABLE)
        if folder and events:
            Path(folder, f'{os.getpid()}.events').write_text(
                ''.join(f'{stamp} {name}\n' for stamp, name in events))


class TracedGroup:
    """A ProcessGroup whose node processes start through :func:`run_node`."""

    def __init__(self, group):
        self.group = group

    def start(self, name, command, **kwargs):
        """Start ``python -m MODULE ARGS`` as ``python step_timeline.py --run MODULE ARGS``."""
        if command[1] == '-m':
            command = [command[0], str(Path(__file__).resolve()), '--run'] + list(command[2:])
        return self.group.start(name, command, **kwargs)

    def __getitem__(self, name):
        return self.group[name]


def read_events(folder):
    """Return ``{event: sorted times [ns]}`` of every process's events file in ``folder``."""
    events = {}
    for path in Path(folder).glob('*.events'):
        for line in path.read_text().splitlines():
            stamp, name = line.split()
            events.setdefault(name, []).append(int(stamp))
    return {name: sorted(times) for name, times in events.items()}


def segments(events):
    """
    Return what a step's time is made of [us]: the path's medians, the period, the tail.

    Each step starts at a pose publish; every next event on the path is the first one after
    the one before. Lockstep is one step at a time, so these are the step's own events.

    Returns
    -------
    dict
        ``path``: median of each segment of :data:`PATH`, by label; ``median_period`` and
        ``mean_period`` (the mean sets steps/s); ``long_steps``: the steps longer than twice
        the median, ``long_excess_share``: their time above the median, as a share of all
        the steps' time, and ``long_with_reference``: how many of them had a reference
        preview arrive in the controller; ``calls``: median duration of every other traced
        call, by name.

    """
    starts = events['plant.publish_pose>'][SKIP_STEPS:-SKIP_STEPS]
    durations = {label: [] for _, label in PATH[1:]}
    for start in starts:
        at, times = start, []
        for name, _ in PATH[1:]:
            index = bisect.bisect_right(events[name], at)
            if index == len(events[name]):
                break
            times.append(events[name][index] - at)
            at = events[name][index]
        else:
            for (_, label), duration in zip(PATH[1:], times):
                durations[label].append(duration / 1e3)
    periods = [(b - a) / 1e3 for a, b in zip(starts, starts[1:])]
    median = statistics.median(periods)
    previews = events.get('controller.reference>', [])
    long_steps = [(a, b) for a, b in zip(starts, starts[1:]) if (b - a) / 1e3 > 2 * median]
    on_path = {name[:-1] for name, _ in PATH}
    calls = {name[:-1]: statistics.median((b - a) / 1e3 for a, b in zip(
        events[name], events[name[:-1] + '<'])) for name in events
        if name.endswith('>') and name[:-1] not in on_path}
    return {'path': {label: statistics.median(values) for label, values in durations.items()},
            'median_period': median, 'mean_period': statistics.mean(periods),
            'long_steps': len(long_steps),
            'long_excess_share': sum((b - a) / 1e3 - median for a, b in long_steps)
            / sum(periods),
            'long_with_reference': sum(any(a <= p <= b for p in previews)
                                       for a, b in long_steps),
            'calls': calls}


def measure(layout, steps, seed, extra=()):
    """Run paper-2 in lockstep for ``steps`` periods in ``layout``; return its segments."""
    from bench.loop_bench import start_layout
    from ofc_nodes.tools.processes import allocate_domain_id, clean_shared_memory
    from ofc_nodes.tools.processes import ProcessGroup, ros_environment
    from ofc_robot.scenario import load_scenario
    rate = load_scenario('paper_2').rate_hz
    duration = steps / rate
    with tempfile.TemporaryDirectory() as logs, tempfile.TemporaryDirectory() as traces:
        env = dict(ros_environment(allocate_domain_id(f'step-timeline-{seed}')),
                   PYTHONPATH=str(REPO_ROOT), **{TRACE_DIR_VARIABLE: traces,
                                                 EXTRA_VARIABLE: ' '.join(extra)})
        with ProcessGroup(log_dir=logs, env=env, wall_limit=duration * 20 + 120) as group:
            plant = start_layout(TracedGroup(group), layout, 'paper_2', 'lockstep', rate,
                                 duration, logs)
            if not plant.wait_for_output('steps/s', timeout=duration * 20 + 60,
                                         stream='stderr'):
                raise RuntimeError(f'{layout}: the plant did not finish:\n' + '\n'.join(
                    process.log_text()[-1500:] for process in group))
        clean_shared_memory()
        return segments(read_events(traces))


def main(argv=None):
    """Measure the layouts (and the ring); print the segments as Markdown."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--run']:
        return run_node(argv[1], argv[2:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--layouts', nargs='+', choices=('processes', 'robot'),
                        default=['processes', 'robot'])
    parser.add_argument('--steps', type=int, default=3000, help='lockstep periods per run')
    parser.add_argument('--ring', action='store_true', help='measure the bare ring too')
    parser.add_argument('--also', nargs='*', default=[], metavar='MODULE:CLASS.METHOD',
                        help='more methods whose calls are timed (median duration)')
    args = parser.parse_args(argv)
    from bench.machine_info import machine
    results = {layout: measure(layout, args.steps, seed, args.also)
               for seed, layout in enumerate(args.layouts)}
    print('\n'.join(['Machine:', ''] + [f'- {line}' for line in machine()] + [
        '', f'Command: `bench/step_timeline.py {" ".join(argv)}`; medians over the steps '
        f'[us].', '']))

    def row(label, values, form='{:.1f}'):
        print(f'| {label} | ' + ' | '.join(form.format(value) for value in values) + ' |')

    print('| segment of a step [us] | ' + ' | '.join(args.layouts) + ' |')
    print('|---|' + '---:|' * len(args.layouts))
    for _, label in PATH[1:]:
        row(label, [results[layout]['path'][label] for layout in args.layouts])
    row('sum of the medians', [sum(results[layout]['path'].values())
                               for layout in args.layouts])
    row('median step period', [results[layout]['median_period'] for layout in args.layouts])
    row('mean step period (1 / steps per s)', [results[layout]['mean_period']
                                               for layout in args.layouts])
    row('steps longer than twice the median',
        [results[layout]['long_steps'] for layout in args.layouts], '{:d}')
    row('... of them with a reference preview in the controller',
        [results[layout]['long_with_reference'] for layout in args.layouts], '{:d}')
    row('... their time above the median, share of all [%]',
        [100 * results[layout]['long_excess_share'] for layout in args.layouts])
    for name in sorted({name for layout in args.layouts for name in results[layout]['calls']}):
        row(f'`{name}` call (median) [us]', [results[layout]['calls'].get(name, float('nan'))
                                             for layout in args.layouts])
    if args.ring:
        from bench.loop_bench import ring_once
        ring = ring_once([], len(args.layouts) + 1)['lockstep']
        print(f'\nBare ring in the same invocation: {ring["steps_per_s"]:.0f} round trips/s, '
              f'{1e6 / ring["steps_per_s"]:.1f} us per round trip of three hops, '
              f'{1e6 / ring["steps_per_s"] / 3:.1f} us per hop (publish, transport, wake-up, '
              'take, empty callback).')
    return 0


if __name__ == '__main__':
    sys.exit(main())
