#!/usr/bin/env python3
"""
Profile the four-node lockstep loop with py-spy: where each node process spends its time.

Starts ``paper-1`` in lockstep (as ``bench/loop_bench.py`` does, no recorder), attaches
``py-spy record`` to every node process for ``--seconds`` once the loop runs, and prints, per
process, the share of wall time it was busy and the functions with the most samples (self time,
and time including callees for the project's own functions). Needs py-spy
(``pip install py-spy``) and permission to ptrace the children (root here). Run from the
repository root::

    .venv/bin/python bench/profile_loop.py --seconds 8
"""

import argparse
import collections
from pathlib import Path
import shutil
import subprocess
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

SAMPLE_RATE_HZ = 1000
OWN_MODULES = ('ofc_', 'plant_', 'observer', 'controller', 'reference', 'parameters', 'qos',
               'messages', 'diagnostics', 'spinning', 'safety', 'model', 'transform', 'wire',
               'compose')


def frame_name(frame):
    """Return 'function (file)' for one frame of py-spy's raw output."""
    name, _, location = frame.partition(' (')
    location = location.rstrip(')')
    path = location.rsplit(':', 1)[0]
    return f'{name} ({Path(path).name})'


def summarize(raw_file, seconds, top):
    """Return the lines of the summary of one py-spy raw (collapsed stacks) file."""
    self_samples = collections.Counter()
    total_samples = collections.Counter()
    busy = 0
    for line in Path(raw_file).read_text().splitlines():
        stack, _, count = line.rpartition(' ')
        if not stack:
            continue
        count = int(count)
        frames = [frame_name(frame) for frame in stack.split(';') if '(' in frame]
        if not frames:
            continue
        busy += count
        self_samples[frames[-1]] += count
        for name in set(frames):
            total_samples[name] += count
    lines = [f'busy {100.0 * busy / (seconds * SAMPLE_RATE_HZ):.0f} % of wall time '
             f'({busy} samples)']
    lines.append('  self time:')
    for name, count in self_samples.most_common(top):
        lines.append(f'    {100.0 * count / max(busy, 1):5.1f} %  {name}')
    lines.append('  including callees (ofc code):')
    own = [(name, count) for name, count in total_samples.most_common()
           if any(module in name for module in OWN_MODULES)]
    for name, count in own[:top]:
        lines.append(f'    {100.0 * count / max(busy, 1):5.1f} %  {name}')
    return lines


def main(argv=None):
    """Run the loop, profile every node and print the summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=8.0, help='profiling time [s]')
    parser.add_argument('--rate', type=float, default=100.0, help='control rate [Hz]')
    parser.add_argument('--clock', default='lockstep', choices=('lockstep', 'realtime'))
    parser.add_argument('--top', type=int, default=12)
    parser.add_argument('--keep', default=None, help='folder to keep the raw profiles in')
    parser.add_argument('--composed', action='store_true',
                        help='the four nodes in one process (ofc-compose), not four')
    args = parser.parse_args(argv)
    py_spy = shutil.which('py-spy') or str(Path(sys.executable).parent / 'py-spy')
    duration = 1000.0 if args.clock == 'lockstep' else args.seconds + 10.0
    params = resolve_config('paper_1')
    env = ros_environment(allocate_domain_id('profile-loop', 100, 139))
    per_node = node_overrides(args.clock, args.rate, duration, recorded=False)
    out_dir = Path(args.keep or tempfile.mkdtemp(prefix='ofc-profile-'))
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as logs:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=args.seconds + 120) as group:
            if args.composed:
                processes = ['composed']
                group.start('composed', [sys.executable, '-m', 'ofc_nodes.tools.compose',
                                         '--scenario', 'paper_1', '--clock', args.clock,
                                         '--rate', str(args.rate), '--duration',
                                         str(duration)])
            else:
                processes = list(NODES)
                for node in NODES:
                    group.start(node, node_command(node, params, per_node[node], '', logs))
            time.sleep(4.0)
            recorders = [subprocess.Popen(
                [py_spy, 'record', '--pid', str(group[node].pid), '--rate',
                 str(SAMPLE_RATE_HZ), '--duration', str(int(args.seconds)), '--format', 'raw',
                 '--output', str(out_dir / f'{node}.txt'), '--nonblocking'],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for node in processes]
            for recorder in recorders:
                recorder.wait(timeout=args.seconds + 60)
    for node in processes:
        print(f'== {node}: ', end='')
        print('\n'.join(summarize(out_dir / f'{node}.txt', int(args.seconds), args.top)))
    print(f'raw profiles in {out_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
