#!/usr/bin/env python3
"""
CPU per pose of the observer and the controller nodes' own code, without the transport.

Each node is built in this process as ``ros2 run`` builds it (``config/paper_1.yaml``, real
time, the executor not spinning), and its subscription callbacks are handed serialized
messages, as the executor hands them: the controller a reference preview every
``PREVIEW_PERIOD`` (the reference node's default publish_period, 0.3 s ahead at 20 ms, as
ofc-loop asks in real time), then the estimate and the pose of each period; the observer
the torque of the previous period, then the pose. The poses are a library run of paper-1
(``simulate_sampled``) at ``--rate``, stamped on the wall clock at each period, ``--latency``
before the callback runs (as the transport delays them), and paced at the rate, so the law's
prediction spans what it spans in the loop. Publishing goes to no subscriber: what the
transport costs on top is the difference to the loop's ``executor busy`` (bench/profile_nodes.py).

CPU is ``time.thread_time`` around the callbacks, so other load on the machine changes it
little; the medians of ``--repeats`` windows of ``--poses`` poses are quoted, and beside them
the library's ``control_law`` and ``held_torque`` alone, timed in the same process. With
``--base REV`` the same measurement runs on the tree of ``REV`` in a subprocess, alternating,
and the ratio is given. ``--profile`` prints cProfile's functions by own time. From the
repository root::

    timeout 900 .venv/bin/python bench/node_costs.py --base main --repeats 5
    timeout 300 .venv/bin/python bench/node_costs.py --quick
"""

import argparse
import cProfile
import json
import os
from pathlib import Path
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
import timeit

PREVIEW_PERIOD = 100_000_000  # [ns]
BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent


def library_inputs(rate, count):
    """Return the rows of a paper-1 library run at ``rate`` [Hz], ``count`` periods long."""
    from ofc_robot.scenario import load_scenario
    from ofc_robot.simulation import simulate_sampled

    scenario = load_scenario('paper_1')
    # From t = 2 s: tracking, away from the start's transient.
    columns = simulate_sampled(scenario, rate, duration=2.0 + (count + 2) / rate).columns
    first = int(2.0 * rate)
    names = ('x', 'y', 'phi', 'x_hat', 'y_hat', 'phi_hat', 'v_hat', 'w_hat', 'tau_1', 'tau_2')
    rows = [tuple(float(columns[name][i]) for name in names)
            for i in range(first, first + count)]
    return scenario, rows


def build(node_class, context, overrides):
    """Build a node of ``node_class`` with paper_1.yaml and ``overrides``, as ros2 run does."""
    from ofc_robot.resources import resolve_config
    from rclpy.parameter import Parameter

    args = ['--ros-args', '--params-file', str(resolve_config('paper_1'))]
    return node_class(args=args, context=context, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides.items()])


class Feeder:
    """The callbacks of the controller and the observer, fed with serialized messages."""

    def __init__(self, rate, latency, count):
        import rclpy
        from ofc_nodes.controller import ControllerNode
        from ofc_nodes.observer import ObserverNode
        from ofc_nodes.tools.processes import allocate_domain_id

        self.scenario, self.rows = library_inputs(rate, count)
        self.step_ns = int(round(1e9 / rate))
        self.latency_ns = int(round(latency * 1e9))
        # Each node in a context and a domain of its own: in one, the observer's estimate
        # and the controller's torque would reach each other's subscriptions.
        self.contexts = []
        for name in ('controller', 'observer'):
            self.contexts.append(rclpy.Context())
            rclpy.init(args=[], context=self.contexts[-1],
                       domain_id=allocate_domain_id(f'node-costs-{name}-{os.getpid()}'))
        shared = {'clock_mode': 'realtime', 'use_sim_time': False, 'rate_hz': float(rate)}
        # The stop known at once, as after the start-up wait.
        self.controller = build(ControllerNode, self.contexts[0],
                                dict(shared, **{'emergency_stop.wait': 0.0}))
        self.observer = build(ObserverNode, self.contexts[1],
                              dict(shared, init_mode='first_pose'))
        self.reference = self.scenario.make_reference()
        self.start_ns = None
        self.index = 0
        self.next_preview_ns = 0
        self.previous_stamp = None

    def close(self):
        """Destroy the nodes and shut the context down."""
        import rclpy

        self.controller.destroy_node()
        self.observer.destroy_node()
        for context in self.contexts:
            rclpy.try_shutdown(context=context)

    def _preview(self, stamp_ns):
        """Return a reference preview from the period of ``stamp_ns``, as the reference's."""
        from ofc_nodes.reference_message import to_payload

        t0 = (stamp_ns - self.start_ns) // 20_000_000 * 20_000_000
        times = [t0 + k * 20_000_000 for k in range(17)]
        samples = [self.reference.sample(t / 1e9) for t in times]
        return to_payload(self.start_ns, times, samples, 'odom')

    def feed(self, poses, pace_ns=None, profiler=None):
        """
        Feed ``poses`` periods paced at the rate; return ``(controller, observer)`` CPU [s].

        ``pace_ns``: the poses that far apart instead [ns] (a profiler slows the callbacks
        down; at the rate they would fall behind and predict ever further). ``profiler``: a
        ``cProfile.Profile`` enabled around the callbacks only.
        """
        from ofc_nodes.messages import yaw_to_quaternion
        from ofc_nodes.wire import encode_estimate, encode_joints, encode_pose

        controller, observer = self.controller, self.observer
        joints = list(observer.config.joints)
        cpu = [0.0, 0.0]
        clock = time.time_ns
        thread_time = time.thread_time
        next_ns = clock()
        for _ in range(poses):
            x, y, phi, x_hat, y_hat, phi_hat, v_hat, w_hat, tau_1, tau_2 = \
                self.rows[self.index % len(self.rows)]
            self.index += 1
            # The period's stamp, and the callbacks ``latency`` after it. Behind time (a
            # loaded machine descheduled this process), the stamp is ``latency`` before now:
            # the prediction spans what it spans in the loop, not the time lost.
            next_ns += pace_ns or self.step_ns
            delay = (next_ns + self.latency_ns - clock()) / 1e9
            if delay > 0.0:
                time.sleep(delay)
            next_ns = stamp = max(next_ns, clock() - self.latency_ns)
            if self.start_ns is None:
                self.start_ns = stamp
            pose = encode_pose(stamp, 'odom', x, y, 0.0, *yaw_to_quaternion(phi))
            estimate = encode_estimate(stamp, 'odom', 'base_link',
                                       (x_hat, y_hat, 0.0, *yaw_to_quaternion(phi_hat)),
                                       (v_hat, 0.0, 0.0, 0.0, 0.0, w_hat))
            torque = encode_joints(self.previous_stamp or stamp, joints, [tau_1, tau_2])
            self.previous_stamp = stamp
            preview = None
            if stamp >= self.next_preview_ns:
                self.next_preview_ns = stamp + PREVIEW_PERIOD
                preview = self._preview(stamp)
            if profiler is not None:
                profiler.enable()
            begin = thread_time()
            if preview is not None:
                controller._on_reference(preview)
            controller._on_estimate(estimate)
            controller._on_pose(pose)
            middle = thread_time()
            observer._on_torque(torque)
            observer._on_pose(pose)
            end = thread_time()
            if profiler is not None:
                profiler.disable()
            cpu[0] += middle - begin
            cpu[1] += end - middle
        return cpu


def library_costs(scenario, rate):
    """Return the library's law and midpoint torque alone [us], at a tracking state."""
    from ofc_robot.controller import control_law
    from ofc_robot.sampled import held_torque

    observer, gains = scenario.make_observer(), scenario.controller_gains
    reference = scenario.make_reference().sample
    step = int(round(1e9 / rate))
    stamp = 19_500_000_000
    sample = reference(stamp / 1e9)
    eta = (sample.x_d + 0.1, sample.y_d - 0.05, sample.phi_d + 0.1)
    x_hat = eta + (5.0, 4.0)
    torques = [(stamp - 2 * step, (1.0, 2.0)), (stamp - step, (1.1, 2.1)), (stamp, (1.2, 2.2))]
    poses = [(stamp - step, eta), (stamp, eta)]

    def per_call(function, number=500):
        # CPU time, as the nodes' figures: a loaded machine deschedules wall-clock windows.
        return 1e6 * min(timeit.repeat(function, number=number, repeat=5,
                                       timer=time.thread_time)) / number

    def law():
        return control_law(19.5, eta, 0.3, 0.1, sample, gains, observer.model)

    def midpoint():
        return held_torque(stamp + step // 2, step, poses, x_hat, torques, reference, gains,
                           observer)

    return {'control_law [us]': per_call(law),
            'held_torque midpoint, 1 ms latency [us]': per_call(midpoint)}


def measure(args):
    """Measure in this process; return the medians (and the profile text)."""
    feeder = Feeder(args.rate, args.latency, args.poses)
    try:
        feeder.feed(min(200, args.poses))  # warm-up: the reference starts, the caches fill
        windows = [feeder.feed(args.poses) for _ in range(args.repeats)]
        profile_text = ''
        if args.profile:
            profiler = cProfile.Profile()
            feeder.feed(args.poses, pace_ns=max(feeder.step_ns, 5_000_000), profiler=profiler)
            with tempfile.TemporaryFile('w+') as stream:
                pstats.Stats(profiler, stream=stream).sort_stats(args.sort).print_stats(30)
                stream.seek(0)
                profile_text = stream.read()
        result = {
            'controller CPU per pose [us]': statistics.median(
                1e6 * w[0] / args.poses for w in windows),
            'observer CPU per pose [us]': statistics.median(
                1e6 * w[1] / args.poses for w in windows),
            **library_costs(feeder.scenario, args.rate)}
    finally:
        feeder.close()
    return result, profile_text


def run_tree(tree, args):
    """Run one measurement in a subprocess on ``tree``; return its result."""
    command = [sys.executable, str(BENCH_DIR / 'node_costs.py'), '--child', '--rate',
               str(args.rate), '--latency', str(args.latency), '--poses', str(args.poses),
               '--repeats', '1']
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(command, env=env, cwd=str(tree), capture_output=True, text=True,
                          timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f'{tree}: {done.stderr[-3000:]}')
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    """Print the CPU per pose of both nodes (this tree, and a base revision side by side)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rate', type=float, default=500.0, help='control rate [Hz]')
    parser.add_argument('--latency', type=float, default=0.0005,
                        help='from a pose stamp to its callbacks [s]')
    parser.add_argument('--poses', type=int, default=1000, help='poses per window')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--base', default=None, help='git revision to compare against')
    parser.add_argument('--profile', action='store_true', help="cProfile's top functions")
    parser.add_argument('--sort', default='tottime', help='cProfile order: tottime, cumtime')
    parser.add_argument('--quick', action='store_true', help='3 windows of 500 poses')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.poses, args.repeats = 500, 3
    if args.child:
        # ofc_nodes and ofc_robot from the tree in PYTHONPATH, not this one.
        print(json.dumps(measure(args)[0]))
        return 0
    sys.path.insert(0, str(REPO_ROOT))
    from bench.machine_info import export_revision, machine

    trees = {'this tree': REPO_ROOT}
    with tempfile.TemporaryDirectory() as base_dir:
        if args.base:
            export_revision(args.base, base_dir)
            trees = {f'base {args.base}': Path(base_dir), **trees}
        runs = {name: [] for name in trees}
        for index in range(args.repeats):
            names = list(trees) if index % 2 == 0 else list(reversed(trees))
            for name in names:
                runs[name].append(run_tree(trees[name], args))
                print(f'window {index} {name}: {runs[name][-1]}', file=sys.stderr)
    keys = list(runs['this tree'][0])
    flags = ' '.join(argv if argv is not None else sys.argv[1:])
    lines = ['Machine:', ''] + [f'- {line}' for line in machine()] + [
        '', f'Command: `bench/node_costs.py {flags}`'
        f'; {args.rate:g} Hz, medians of {args.repeats} windows of {args.poses} poses, '
        f'load average at the end {os.getloadavg()[0]:.2f}.', '',
        '| measurement | ' + ' | '.join(trees) + (' | this tree / base |' if args.base else ' |'),
        '|---|' + '---:|' * (len(trees) + bool(args.base))]
    for key in keys:
        medians = [statistics.median(run[key] for run in runs[name]) for name in trees]
        ratio = f' | {medians[-1] / medians[0]:.2f}' if args.base else ''
        lines.append(f'| {key} | ' + ' | '.join(f'{m:.1f}' for m in medians) + ratio + ' |')
    print('\n'.join(lines))
    if args.profile:
        print(measure(args)[1])
    return 0


if __name__ == '__main__':
    sys.exit(main())
