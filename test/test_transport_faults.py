"""
A killed reader must not stall the writers (issue #13.8): the transport of ofc processes.

Fast DDS's shared-memory transport checks a reader's port in the publishing thread, for up
to ``healthy_check_timeout_ms`` (1000 ms by default), before it writes to it; a killed or
frozen reader held the plant's and the controller's publish calls for a whole second (issue
#13.8, 2 of 13 kills). Not fixed here (docs/reliability.md): this test watches for it, with
the shipped transport, and did not see it in the runs made so far, on the old code either.
"""

import json
import re
import signal
import sys
import time

from ofc_nodes.loop import node_command, node_overrides
from ofc_nodes.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
import pytest

pytestmark = pytest.mark.timeout(400)

PAPER_1 = resolve_config('paper_1')
PATIENCE = 90.0
KILLS = 3
# Half the shared-memory check's default timeout: a stall of the kind #13.8 found is twice
# this; the largest gaps between pose stamps seen on the loaded 2-core machine, killing the
# observer 13 times, were 0.16-0.34 s.
STALL = 0.5

WATCHER = r"""
import json
import sys

from geometry_msgs.msg import PoseStamped
from ofc_nodes.wire import decode_joints, decode_pose
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

# Deep: a late watcher loses nothing, so the gaps between stamps are the publishers'.
DEEP = QoSProfile(depth=10000, history=HistoryPolicy.KEEP_LAST,
                  reliability=ReliabilityPolicy.RELIABLE)
rclpy.init()
node = rclpy.create_node('watcher')
poses, torques = [], []
node.create_subscription(PoseStamped, 'pose', lambda d: poses.append(decode_pose(d).stamp_ns),
                         DEEP, raw=True)


def on_torque(data):
    joints = decode_joints(data)
    torques.append((joints.stamp_ns, any(joints.effort)))


node.create_subscription(JointState, 'wheel_torque', on_torque, DEEP, raw=True)
executor = SingleThreadedExecutor()
executor.add_node(node)
print('watching', flush=True)
reported = 0
try:
    while True:
        executor.spin_once(timeout_sec=0.05)
        if len(poses) >= reported + 20:
            reported = len(poses)
            zeros = sum(1 for _, nonzero in torques if not nonzero)
            print(f'poses {len(poses)} zeros {zeros} nonzero {len(torques) - zeros}',
                  flush=True)
except KeyboardInterrupt:
    pass
with open(sys.argv[1], 'w') as out:
    json.dump({'poses': poses, 'torques': torques}, out)
"""


def counts(watcher):
    """Return the watcher's last ``(poses, zero torques, non-zero torques)``."""
    found = re.findall(r'poses (\d+) zeros (\d+) nonzero (\d+)', watcher.log_text('stdout'))
    return tuple(map(int, found[-1])) if found else (0, 0, 0)


def wait_for(watcher, condition):
    """Wait, bounded, until ``condition(counts)`` holds; return whether it did."""
    deadline = time.monotonic() + PATIENCE
    while time.monotonic() < deadline:
        if condition(counts(watcher)):
            return True
        time.sleep(0.05)
    return False


def node_process(group, name, node, extra=None):
    values = dict(node_overrides('realtime', 200.0, 0.0, recorded=False)[node], **(extra or {}))
    return group.start(name, node_command(node, PAPER_1, values, '', group.log_dir))


def test_a_killed_observer_stalls_neither_the_plant_nor_the_controller(tmp_path, request):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    record = tmp_path / 'watched.json'
    with ProcessGroup(tmp_path, env=env, wall_limit=360.0) as group:
        watcher = group.start('watcher', [sys.executable, '-c', WATCHER, str(record)])
        assert watcher.wait_for_output('watching', PATIENCE), watcher.log_text()
        for node in ('reference', 'controller', 'plant_simulator'):
            node_process(group, node, node, {'emergency_stop.wait': 0.0}
                         if node != 'reference' else {})
        observer = node_process(group, 'observer', 'observer', {'init_mode': 'first_pose'})
        for kill in range(KILLS):
            # Tracking, then killed: the controller must fall to zero torque and stay there.
            assert wait_for(watcher, lambda c, k=kill: c[2] > 0 and c[0] > 200 * (k + 1)), \
                watcher.log_text()
            observer.send_signal(signal.SIGKILL)
            observer.wait(10.0)
            _, zeros, _ = counts(watcher)
            assert wait_for(watcher, lambda c, z=zeros: c[1] >= z + 50), watcher.log_text()
            _, _, nonzero = counts(watcher)
            observer = node_process(group, f'observer-{kill}', 'observer',
                                    {'init_mode': 'first_pose'})
            assert wait_for(watcher, lambda c, n=nonzero: c[2] >= n + 50), watcher.log_text()
        group['watcher'].stop()
        watched = json.loads(record.read_text())
    poses = sorted(set(watched['poses']))
    pose_gaps = [(b - a) / 1e9 for a, b in zip(poses, poses[1:])]
    assert len(poses) > 200 * (KILLS + 1) and max(pose_gaps) < STALL, max(pose_gaps)
    # The controller's torques, zero while the observer was down, kept coming too.
    stamps = sorted({stamp for stamp, _ in watched['torques']})
    torque_gaps = [(b - a) / 1e9 for a, b in zip(stamps, stamps[1:])]
    assert max(torque_gaps) < STALL, max(torque_gaps)
