#!/usr/bin/env python3
"""
Kill the observer of a real-time loop again and again: do the plant and controller stall.

The four nodes run as ``ofc-loop --clock realtime --rate 200`` starts them (``paper_1``), with
a watcher process that takes every pose and torque into a deep queue (so its own lateness
loses nothing). The observer is killed with SIGKILL (or frozen with SIGSTOP, ``--freeze``)
``--kills`` times, 2 s down, 3 s up. Reported: the largest gaps between consecutive pose
stamps (the plant's own clock: a stalled publish shows as a gap) and between torque stamps,
and the largest delay from a pose's stamp to its arrival at the watcher.

By default the environment of ``ofc_nodes.tools.processes.ros_environment`` (UDP on the loopback
interface only, ``ofc_nodes/fastdds_profile.xml``); ``--old-transport`` runs with the
transport before issue #13.8: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, where
rmw_fastrtps_cpp adds Fast DDS's shared-memory transport, and the profile of then
(``bench/fastdds_old_transport.xml``).

Run from the repository root::

    .venv/bin/python bench/kill_stall.py --kills 13
    .venv/bin/python bench/kill_stall.py --kills 13 --old-transport

"""

import argparse
import json
from pathlib import Path
import signal
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_nodes.tools.loop import node_command, node_overrides  # noqa: E402
from ofc_nodes.tools.processes import (  # noqa: E402
    allocate_domain_id, ProcessGroup, ros_environment)

WATCHER = r"""
import json
import sys
import time

from geometry_msgs.msg import PoseStamped
from ofc_nodes.wire import decode_joints, decode_pose
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

DEEP = QoSProfile(depth=10000, history=HistoryPolicy.KEEP_LAST,
                  reliability=ReliabilityPolicy.RELIABLE)
rclpy.init()
node = rclpy.create_node('watcher')
log = {'pose': [], 'torque': []}
node.create_subscription(PoseStamped, 'pose', lambda d: log['pose'].append(
    (decode_pose(d).stamp_ns, time.time_ns())), DEEP, raw=True)
node.create_subscription(JointState, 'wheel_torque', lambda d: log['torque'].append(
    (decode_joints(d).stamp_ns, time.time_ns())), DEEP, raw=True)
executor = SingleThreadedExecutor()
executor.add_node(node)
print('watching', flush=True)
try:
    while True:
        executor.spin_once(timeout_sec=0.05)
except KeyboardInterrupt:
    pass
with open(sys.argv[1], 'w') as out:
    json.dump(log, out)
"""


def largest_gaps(stamps_ns, count=3):
    """Return the ``count`` largest gaps between consecutive distinct stamps [ms]."""
    stamps = sorted(set(stamps_ns))
    return sorted(((b - a) / 1e6 for a, b in zip(stamps, stamps[1:])), reverse=True)[:count]


def run(kills, freeze, old_transport, out):
    """Run the loop, kill or freeze the observer ``kills`` times; return the figures."""
    params = REPO_ROOT / 'config' / 'paper_1.yaml'
    overrides = node_overrides('realtime', 200.0, 0.0, recorded=False)
    extra_env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                 'FASTRTPS_DEFAULT_PROFILES_FILE': str(Path(__file__).resolve().parent
                                                       / 'fastdds_old_transport.xml')} \
        if old_transport else None
    env = ros_environment(allocate_domain_id(f'kill-stall-{old_transport}'), extra=extra_env)

    def start(group, name, node, extra):
        values = dict(overrides[node], **extra)
        return group.start(name, node_command(node, params, values, '', group.log_dir))

    record = out / 'watched.json'
    with ProcessGroup(out / 'logs', env=env, wall_limit=120.0 + 6.0 * kills) as group:
        watcher = group.start('watcher', [sys.executable, '-c', WATCHER, str(record)])
        watcher.wait_for_output('watching', 60.0)
        for node in ('reference', 'controller', 'plant_simulator'):
            start(group, node, node, {} if node == 'reference' else {'emergency_stop.wait': 0.0})
        observer = start(group, 'observer', 'observer', {'init_mode': 'first_pose'})
        time.sleep(8.0)
        for kill in range(kills):
            if freeze:
                observer.send_signal(signal.SIGSTOP)
                time.sleep(2.0)
                observer.send_signal(signal.SIGCONT)
            else:
                observer.send_signal(signal.SIGKILL)
                observer.wait(5.0)
                time.sleep(2.0)
                observer = start(group, f'observer-{kill}', 'observer',
                                 {'init_mode': 'first_pose'})
            time.sleep(3.0)
        watcher.stop()
    log = json.loads(record.read_text())
    return {'kills': kills, 'freeze': freeze, 'old_transport': old_transport,
            'poses': len(log['pose']), 'torques': len(log['torque']),
            'largest_pose_stamp_gaps_ms': largest_gaps([s for s, _ in log['pose']]),
            'largest_torque_stamp_gaps_ms': largest_gaps([s for s, _ in log['torque']]),
            'largest_pose_delay_ms': max((a - s) / 1e6 for s, a in log['pose'])}


def main(argv=None):
    """Run the benchmark and print its figures as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--kills', type=int, default=13)
    parser.add_argument('--freeze', action='store_true', help='SIGSTOP/SIGCONT, not SIGKILL')
    parser.add_argument('--old-transport', action='store_true',
                        help='LOCALHOST with shared memory, as before issue #13.8 '
                        '(bench/fastdds_old_transport.xml)')
    args = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix='ofc-kill-stall-'))
    print(json.dumps(run(args.kills, args.freeze, args.old_transport, out)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
