#!/usr/bin/env python3
"""
What ``lock_memory`` costs in memory: each node's process with and without it.

Starts each of the four nodes alone, as ``ros2 run`` does (``--params-file
config/paper_1.yaml -p clock_mode:=realtime``), once with ``lock_memory:=false`` and once with
``lock_memory:=true``, waits until it spins (activated, and a second more; locked, with the
lock's log line), and reads ``VmRSS`` (resident),
``VmLck`` (locked) and ``Threads`` from ``/proc/PID/status``. The lock reads in whole what the
process has mapped: the heap, the libraries, and every thread's stack (``ulimit -s``, 8 MiB by
default). From the repository root::

    timeout 600 .venv/bin/python bench/memory_lock.py
"""

import argparse
from pathlib import Path
import sys
import tempfile
import time

from machine_info import machine
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment

REPO_ROOT = Path(__file__).resolve().parent.parent
NODES = ('plant_simulator', 'observer', 'controller', 'reference')
PATIENCE = 120.0  # [s] for a node to spin: only reached when broken
# A node started with autostart logs this, then spins (locking its memory first if asked).
ACTIVATED = 'activate: transition_success'
SETTLE = 1.0  # [s] after it, for the spin to start


def status_of(pid):
    """Return ``VmRSS`` and ``VmLck`` [MiB] and ``Threads`` of a process."""
    fields = {}
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        key, _, value = line.partition(':')
        fields[key] = value.split()[0] if value.split() else ''
    return {'rss_mib': int(fields['VmRSS']) / 1024, 'locked_mib': int(fields['VmLck']) / 1024,
            'threads': int(fields['Threads'])}


def measure(node, lock, seed):
    """Start ``node`` with ``lock_memory`` set to ``lock``; return its status once it spins."""
    with tempfile.TemporaryDirectory() as logs:
        # Its own ROS_HOME: the reference keeps a record of its plan there.
        env = dict(ros_environment(allocate_domain_id(f'memory-lock-{seed}')), ROS_HOME=logs)
        with ProcessGroup(log_dir=logs, env=env, wall_limit=PATIENCE + 60) as group:
            process = group.start(node, [
                sys.executable, '-m', f'ofc_nodes.{node}', '--ros-args', '--params-file',
                str(REPO_ROOT / 'config' / 'paper_1.yaml'), '-p', 'clock_mode:=realtime',
                '-p', f'lock_memory:={str(lock).lower()}'], cwd=str(REPO_ROOT))
            awaited = 'memory locked' if lock else ACTIVATED
            if not process.wait_for_output(awaited, timeout=PATIENCE, stream='stderr'):
                raise RuntimeError(f'{node}: no {awaited!r}:\n{process.log_text()[-2000:]}')
            time.sleep(SETTLE)
            return status_of(process.pid)


def main(argv=None):
    """Measure every node both ways; print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.parse_args(argv)
    rows = []
    for index, node in enumerate(NODES):
        unlocked = measure(node, False, 2 * index)
        locked = measure(node, True, 2 * index + 1)
        rows.append(f'| {node} | {unlocked["threads"]} | {unlocked["rss_mib"]:.0f} | '
                    f'{locked["rss_mib"]:.0f} | {locked["locked_mib"]:.0f} |')
        time.sleep(0.5)
    print('\n'.join(['Machine:', ''] + [f'- {line}' for line in machine()] + [
        '', 'Command: `bench/memory_lock.py`.', '',
        '| node process | threads | resident, unlocked [MiB] | resident, locked [MiB] | '
        'locked (VmLck) [MiB] |', '|---|---:|---:|---:|---:|'] + rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
