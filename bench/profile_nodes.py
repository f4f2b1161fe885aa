#!/usr/bin/env python3
"""
Where a pose's time goes in each node, at a real-time rate, this tree against a base revision.

Runs the four node processes of ``paper-1`` in real time (``ofc-loop``'s layout, without a
recorder) and, over a window of ``--seconds`` after a warm-up, measures for each node:

- **CPU per pose** two ways: the node's own ``executor busy [%]`` from ``/diagnostics``
  (``time.thread_time`` of the spinning thread per wall time, published every second) times
  one second over the node's pose rate from the same message; and the whole process's CPU
  time (``/proc/PID/stat``, every thread, the middleware's too) over the poses the plant
  published in the window;
- the plant's ``realtime timing`` line at the end of the run: pose-to-torque latency p50 and
  p99, periods without a new torque (missed) and torques later than one period (late).

With ``--profile`` one more run per tree and rate attaches ``py-spy record`` (1 kHz samples,
``--nonblocking``) to every node over the window and sorts each busy sample into a category
by the innermost frame that names one (``CATEGORIES``): decoding, pose checks, diagnostics,
publishing, the law, the prediction, the observer step, the callbacks and timers themselves,
the executor (waiting for and taking messages in C++). py-spy costs the profiled processes
little but takes CPU itself, so the profiled runs are not used for the timing.

With ``--base REV`` the same runs are made on the tree of ``REV`` (``git archive`` into a
temporary directory, imported by the nodes through ``PYTHONPATH``), alternating the order
from repeat to repeat, and the tables give medians and the ratio this tree / base. Run from
the repository root (py-spy: ``.venv/bin/pip install -r bench/requirements.txt``)::

    timeout 900 .venv/bin/python bench/profile_nodes.py --base c594523 --rates 500 1000 \
        --repeats 2 --profile
"""

import argparse
import collections
import json
import os
from pathlib import Path
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from bench.machine_info import export_revision, machine  # noqa: E402
from bench.profile_loop import frame_name  # noqa: E402
from ofc_nodes.tools.loop import node_command, node_overrides, NODES  # noqa: E402
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup  # noqa: E402
from ofc_nodes.tools.processes import clean_shared_memory, ros_environment  # noqa: E402

SAMPLE_RATE_HZ = 1000
WARM_UP = 5.0  # [s] from the start of the processes to the window
TIMING_PATTERN = re.compile(
    r'realtime timing: (\d+) poses, latency p50 ([\d.]+) us p99 ([\d.]+) us, missed (\d+) '
    r'\(([\d.]+) %\) periods without a new torque, late (\d+) \(([\d.]+) %\)')
# Category -> names of functions (py-spy frame names, file name in brackets) that put a
# sample in it; a sample goes to the innermost frame of its stack that names a category.
CATEGORIES = (
    ('publishing', ('publish (publisher.py)',)),
    ('decoding', ('(wire.py)', 'from_payload (reference_message.py)')),
    ('encoding', ('encode_', 'to_payload (reference_message.py)')),
    ('pose checks', ('accept_pose (messages.py)', '(safety.py)', 'stale_command')),
    ('diagnostics', ('(diagnostics.py)',)),
    ('law (control_law)', ('control_law (controller.py)', 'control_signals')),
    ('prediction (held_torque)', ('(sampled.py)',)),
    ('observer step', ('(observer.py)', 'advance_observer')),
    ('plant step', ('plant_step', 'rk4_substeps', 'plant_derivative')),
    ('reference', ('(reference.py)', '(reference_buffer.py)')),
    ('callbacks, timers (own code)', ('_on_', '_compute', '_process_pending', '_watchdog',
                                      '_tick', '_step', '_publish', '_send', 'timer')),
    ('executor (C++: wait, take)', ('spin_once', 'spin_node', 'spin_nodes')),
)
NODE_NAMES = {'plant_simulator': '/plant_simulator', 'observer': '/observer',
              'controller': '/controller', 'reference': '/reference'}


def process_cpu(pid):
    """Return the user + system CPU time of a process [s], every thread."""
    fields = Path(f'/proc/{pid}/stat').read_text().rpartition(')')[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class DiagnosticsListener:
    """Collect ``executor busy [%]`` and the pose rate of every node from ``/diagnostics``."""

    def __init__(self, env):
        # rclpy reads the domain and the transport from the environment at init.
        os.environ.update(env)
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('profile_nodes_listener', context=self.context)
        self.samples = collections.defaultdict(list)
        self.recording = False
        self.rate_hz = float('nan')
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: B902 (the context was shut down under us)
                return

    def _on_diagnostics(self, message):
        if not self.recording:
            return
        for status in message.status:
            values = {item.key: item.value for item in status.values}
            if 'executor busy [%]' in values:
                # The plant and the reference take no pose: their rate is the loop's.
                rate = float(values.get('pose rate [Hz]', self.rate_hz))
                self.samples[status.name].append((float(values['executor busy [%]']), rate))

    def close(self):
        """Stop spinning and shut the listener down."""
        self.context.try_shutdown()
        self.thread.join(timeout=5.0)
        self.node.destroy_node()


def run_once(tree, rate, seconds, listener, env, profile_dir=None):
    """Run the loop of ``tree`` once in real time; return the measurements of the window."""
    duration = WARM_UP + seconds + 2.0
    params = Path(tree) / 'config' / 'paper_1.yaml'
    per_node = node_overrides('realtime', rate, duration, recorded=False)
    py_spy = shutil.which('py-spy') or str(Path(sys.executable).parent / 'py-spy')
    run_env = dict(env, PYTHONPATH=str(tree))
    result = {}
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=run_env, wall_limit=duration * 5 + 60) as group:
            for node in NODES:
                group.start(node, node_command(node, params, per_node[node], '', logs),
                            cwd=str(tree))
            time.sleep(WARM_UP)
            pids = {node: group[node].pid for node in NODES}
            listener.samples.clear()
            listener.rate_hz = rate
            listener.recording = True
            start_cpu = {node: process_cpu(pid) for node, pid in pids.items()}
            start_wall = time.monotonic()
            recorders = [] if profile_dir is None else [subprocess.Popen(
                [py_spy, 'record', '--pid', str(pid), '--rate', str(SAMPLE_RATE_HZ),
                 '--duration', str(int(seconds)), '--format', 'raw', '--nonblocking',
                 '--output', str(Path(profile_dir) / f'{node}.txt')],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                for node, pid in pids.items()]
            time.sleep(seconds)
            wall = time.monotonic() - start_wall
            cpu = {node: process_cpu(pid) - start_cpu[node] for node, pid in pids.items()}
            listener.recording = False
            for recorder in recorders:
                recorder.wait(timeout=seconds + 60)
            group['plant_simulator'].wait_for_output('realtime timing', timeout=duration * 5,
                                                     stream='stderr')
        text = Path(logs, 'plant_simulator.stderr.log').read_text()
    clean_shared_memory()
    match = TIMING_PATTERN.search(text)
    if match is None:
        raise RuntimeError(f'no timing line in the plant log:\n{text[-2000:]}')
    result.update(poses=int(match[1]), p50_us=float(match[2]), p99_us=float(match[3]),
                  missed_percent=float(match[5]), late_percent=float(match[7]))
    poses_in_window = rate * wall
    for node in NODES:
        busy = [(b, r) for b, r in listener.samples.get(NODE_NAMES[node], []) if r > 0.0]
        # executor busy [%] of a one-second interval, over the poses taken in it.
        per_pose = [10_000.0 * b / r for b, r in busy]
        result[f'{node} busy per pose [us]'] = (statistics.median(per_pose) if per_pose
                                                else float('nan'))
        result[f'{node} process CPU per pose [us]'] = 1e6 * cpu[node] / poses_in_window
        result[f'{node} process CPU [% of a core]'] = 100.0 * cpu[node] / wall
    return result


def categorize(raw_file):
    """Return the samples of one py-spy raw file by category, and the busy sample count."""
    shares = collections.Counter()
    busy = 0
    for line in Path(raw_file).read_text().splitlines():
        stack, _, count = line.rpartition(' ')
        frames = [frame_name(frame) for frame in stack.split(';') if '(' in frame]
        if not frames:
            continue
        count = int(count)
        busy += count
        shares[category_of(frames)] += count
    return shares, busy


def category_of(frames):
    """Return the category of the innermost frame that names one, else 'other'."""
    for frame in reversed(frames):
        for category, names in CATEGORIES:
            if any(name in frame for name in names):
                return category
    return 'other (imports, rclpy Python)'


def median_table(runs, trees):
    """Return Markdown rows: measurement, a column per tree, and the ratio."""
    names = list(trees)
    rows = [f'| measurement | {" | ".join(names)} |'
            + (' this tree / base |' if len(names) == 2 else ''),
            '|---|' + '---:|' * (len(names) + (len(names) == 2))]
    keys = list(next(iter(runs[names[0]].values()))[0]) if runs[names[0]] else []
    for rate in sorted({rate for name in names for rate in runs[name]}):
        for key in keys:
            medians = [statistics.median(run[key] for run in runs[name][rate]) for name in names]
            cells = ' | '.join(f'{value:.2f}' if 'percent' in key else f'{value:.0f}'
                               for value in medians)
            ratio = (f' | {medians[1] / medians[0]:.2f}' if len(names) == 2 and medians[0]
                     else ' | -' if len(names) == 2 else '')
            rows.append(f'| {rate:g} Hz: {key} | {cells}{ratio} |')
    return rows


def main(argv=None):
    """Run the measurements and print Markdown tables (and JSON with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rates', type=float, nargs='+', default=[500.0])
    parser.add_argument('--seconds', type=float, default=8.0, help='window per run [s]')
    parser.add_argument('--repeats', type=int, default=2, help='timing runs per tree and rate')
    parser.add_argument('--base', default=None, help='git revision to compare against')
    parser.add_argument('--profile', action='store_true',
                        help='one more run per tree and rate under py-spy')
    parser.add_argument('--keep', default=None, help='folder to keep the raw profiles in')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    env = ros_environment(allocate_domain_id('profile-nodes'))
    listener = DiagnosticsListener(env)
    runs = {}
    profiles = {}
    keep = Path(args.keep or tempfile.mkdtemp(prefix='ofc-profile-nodes-'))
    try:
        with tempfile.TemporaryDirectory() as base_dir:
            trees = {}
            if args.base:
                export_revision(args.base, base_dir)
                trees[f'base {args.base}'] = Path(base_dir)
            trees['this tree'] = REPO_ROOT
            for name in trees:
                runs[name] = {rate: [] for rate in args.rates}
            for index in range(args.repeats):
                order = list(trees) if index % 2 == 0 else list(reversed(trees))
                for rate in args.rates:
                    for name in order:
                        runs[name][rate].append(run_once(trees[name], rate, args.seconds,
                                                         listener, env))
                        print(f'repeat {index} {name} {rate:g} Hz: {runs[name][rate][-1]}',
                              file=sys.stderr)
            if args.profile:
                for rate in args.rates:
                    for name, tree in trees.items():
                        folder = keep / f'{name.replace(" ", "_")}_{rate:g}'
                        folder.mkdir(parents=True, exist_ok=True)
                        run_once(tree, rate, args.seconds, listener, env, folder)
                        profiles[(name, rate)] = {
                            node: categorize(folder / f'{node}.txt') for node in NODES}
    finally:
        listener.close()
    out = ['Machine:', ''] + [f'- {line}' for line in machine()]
    flags = ' '.join(argv if argv is not None else sys.argv[1:])
    out += ['', f'Command: `timeout 900 .venv/bin/python bench/profile_nodes.py {flags}`. '
            f'Medians of {args.repeats} runs per tree and rate ({args.seconds:g} s windows).',
            '']
    out += median_table(runs, trees)
    for (name, rate), nodes in profiles.items():
        out += ['', f"py-spy, {name}, {rate:g} Hz: share of each node's busy samples "
                '(busy = % of the window the process was on a CPU)', '',
                '| category | ' + ' | '.join(nodes) + ' |', '|---|' + '---:|' * len(nodes)]
        busy = {node: nodes[node][1] for node in nodes}
        out.append('| busy [% of the window] | ' + ' | '.join(
            f'{100.0 * busy[node] / (args.seconds * SAMPLE_RATE_HZ):.0f}' for node in nodes)
            + ' |')
        categories = [c for c, _ in CATEGORIES] + ['other (imports, rclpy Python)']
        for category in categories:
            cells = [f'{100.0 * nodes[node][0][category] / max(busy[node], 1):.0f}'
                     for node in nodes]
            out.append(f'| {category} [%] | ' + ' | '.join(cells) + ' |')
    print('\n'.join(out))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {'runs': {name: {str(rate): value for rate, value in by_rate.items()}
                      for name, by_rate in runs.items()},
             'profiles': {f'{name} {rate:g}': {
                 node: dict(shares[0], busy=shares[1]) for node, shares in nodes.items()}
                 for (name, rate), nodes in profiles.items()}}, indent=2) + '\n')
    print(f'raw profiles in {keep}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
