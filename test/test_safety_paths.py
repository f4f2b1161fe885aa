"""
Direct tests of the safety paths that the closed-loop tests only pass through.

The observer's restart after a gap (``max_gap``), the real-time plant's ``command_timeout``,
and the plant's ``~/set_pose`` and ``~/reset``. Each waits for the event it checks, bounded
generously, so a loaded machine only makes it slower.
"""

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.observer import ObserverNode
from ofc_nodes.plant_simulator import PlantSimulator
import pytest
from sensor_msgs.msg import JointState
from test_bridge import call, now_ns
from test_nodes import pose_message, torque_message

SPIN_LIMIT = 60.0
REALTIME_PLANT = {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0}


def test_the_observer_starts_again_from_the_pose_after_a_gap_longer_than_max_gap(harness):
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'init_mode': 'first_pose',
                               'max_gap': 0.5})
    h.listen(Odometry, 'state_estimate')
    estimates = h.received['state_estimate']
    poses = h.publisher(PoseStamped, 'pose')
    torques = h.publisher(JointState, 'wheel_torque')
    start = now_ns(h) - 3_000_000_000  # in the past: no stamp may lead the node's clock
    poses.publish(pose_message(start, 0.0, 0.0, 0.0))
    assert h.spin_until(lambda: len(estimates) == 1, SPIN_LIMIT)
    torques.publish(torque_message(start, (50.0, 50.0)))
    assert h.spin_until(lambda: h.node.diagnostics.counts['wheel_torque'] == 1, SPIN_LIMIT)
    poses.publish(pose_message(start + 10_000_000, 0.001, 0.0, 0.0))
    assert h.spin_until(lambda: len(estimates) == 2, SPIN_LIMIT)
    # Within max_gap the torque moves the estimated speed off zero.
    assert estimates[1].twist.twist.linear.x != 0.0
    gap_pose = (0.3, 0.1, 0.05)
    poses.publish(pose_message(start + 1_010_000_000, *gap_pose))  # 1 s later: > max_gap
    assert h.spin_until(lambda: len(estimates) == 3, SPIN_LIMIT)
    restarted = estimates[2]
    assert (restarted.pose.pose.position.x, restarted.pose.pose.position.y) == gap_pose[:2]
    assert restarted.twist.twist.linear.x == 0.0 and restarted.twist.twist.angular.z == 0.0
    assert h.node.diagnostics.rejected['gap of 1.000 s between poses: started again'] == 1
    # As a start from the pose: the adaptation's start_delay counts from this one.
    assert h.node.origin_ns == start + 1_010_000_000


def test_the_realtime_plant_applies_zero_torque_after_command_timeout(harness):
    h = harness(PlantSimulator, dict(REALTIME_PLANT, command_timeout=0.2))
    torques = h.publisher(JointState, 'wheel_torque')
    assert h.spin_until(lambda: torques.get_subscription_count() > 0, SPIN_LIMIT)
    torques.publish(torque_message(now_ns(h), (40.0, 40.0)))
    assert h.spin_until(lambda: h.node.torque == (40.0, 40.0), SPIN_LIMIT)
    # No further command: the watchdog, not a new message, must bring the torque to zero.
    assert h.spin_until(lambda: h.node.torque == (0.0, 0.0), SPIN_LIMIT)
    text, level = h.node.diagnostics.state
    assert text == 'no effort command for 0.2 s: zero torque'
    assert h.node.diagnostics.counts['wheel_torque'] == 1


def test_set_pose_moves_the_plant_at_the_next_step_and_reset_restores_the_start(harness):
    h = harness(PlantSimulator, REALTIME_PLANT)
    initial = h.node.config.initial_state
    assert initial[:3] == (-2.0, 2.0, -0.5)  # config/paper_1.yaml
    set_pose = h.publisher(PoseStamped, '/plant_simulator/set_pose')
    assert h.spin_until(lambda: set_pose.get_subscription_count() > 0, SPIN_LIMIT)
    set_pose.publish(pose_message(0, 1.0, -1.0, 0.25))
    assert h.spin_until(lambda: h.node.pending_pose is not None, SPIN_LIMIT)
    assert h.spin_until(lambda: h.node.pending_pose is None, SPIN_LIMIT)
    # With zero torque and the wheels at rest the robot stays where it was put.
    assert h.node.state[:3] == pytest.approx((1.0, -1.0, 0.25), abs=1e-12)
    response = call(h, '/plant_simulator/reset', SPIN_LIMIT)
    assert response.success
    assert h.node.state == initial


def test_a_non_finite_set_pose_is_rejected_and_moves_nothing(harness):
    h = harness(PlantSimulator, REALTIME_PLANT)
    before = h.node.state
    set_pose = h.publisher(PoseStamped, '/plant_simulator/set_pose')
    assert h.spin_until(lambda: set_pose.get_subscription_count() > 0, SPIN_LIMIT)
    set_pose.publish(pose_message(0, float('nan'), 0.0, 0.0))
    good = (0.5, 0.5, 0.0)
    set_pose.publish(pose_message(0, *good))  # one publisher: it arrives after the bad one
    assert h.spin_until(lambda: h.node.pending_pose is not None, SPIN_LIMIT)
    assert h.node.pending_pose == good
    assert before[:3] != good
