"""The CDR codecs of ofc_nodes.wire against rclpy's own serializer, both ways."""

import random
import struct

from geometry_msgs.msg import PoseStamped, Transform, Twist
from nav_msgs.msg import Odometry
from ofc_nodes import wire
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

CASES = 200


def random_text(rng):
    """Return a frame or joint name of 0-9 characters, some of them not ASCII."""
    return ''.join(rng.choice('abxyz_/0é') for _ in range(rng.randint(0, 9)))


def random_stamp(rng, stamp):
    """Fill a builtin_interfaces/Time and return it in nanoseconds."""
    stamp.sec, stamp.nanosec = rng.randint(-5, 2**31 - 1), rng.randint(0, 999_999_999)
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def values(rng, count):
    """Return ``count`` doubles of mixed magnitudes."""
    return [rng.choice((-1.0, 1.0)) * rng.uniform(0.0, 1.0) * 10.0 ** rng.randint(-9, 9)
            for _ in range(count)]


@pytest.fixture
def rng():
    """Return a seeded generator: every test sees the same cases."""
    return random.Random(2004)


def test_pose_both_ways(rng):
    for _ in range(CASES):
        message = PoseStamped()
        message.header.frame_id = random_text(rng)
        stamp = random_stamp(rng, message.header.stamp)
        p, q = message.pose.position, message.pose.orientation
        numbers = values(rng, 7)
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = numbers
        decoded = wire.decode_pose(serialize_message(message))
        assert decoded == (stamp, message.header.frame_id, *numbers)
        assert deserialize_message(wire.encode_pose(*decoded), PoseStamped) == message


def test_estimate_both_ways(rng):
    for _ in range(CASES):
        message = Odometry()
        message.header.frame_id, message.child_frame_id = random_text(rng), random_text(rng)
        stamp = random_stamp(rng, message.header.stamp)
        p, q = message.pose.pose.position, message.pose.pose.orientation
        v, w = message.twist.twist.linear, message.twist.twist.angular
        pose, twist = values(rng, 7), values(rng, 6)
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = pose
        v.x, v.y, v.z, w.x, w.y, w.z = twist
        encoded = wire.encode_estimate(stamp, message.header.frame_id, message.child_frame_id,
                                       pose, twist)
        assert deserialize_message(encoded, Odometry) == message
        message.pose.covariance[rng.randrange(36)] = 3.0  # skipped, not misread
        message.twist.covariance[rng.randrange(36)] = 4.0
        assert wire.decode_estimate(serialize_message(message)) == (
            stamp, message.header.frame_id, message.child_frame_id, *pose, *twist)


def test_joints_both_ways(rng):
    for _ in range(CASES):
        message = JointState()
        message.header.frame_id = random_text(rng)
        stamp = random_stamp(rng, message.header.stamp)
        message.name = [random_text(rng) for _ in range(rng.randint(0, 3))]
        message.position = values(rng, rng.randint(0, 3))
        message.velocity = values(rng, rng.randint(0, 3))
        message.effort = values(rng, rng.randint(0, 3))
        assert wire.decode_joints(serialize_message(message)) == (
            stamp, message.header.frame_id, list(message.name), list(message.position),
            list(message.velocity), list(message.effort))
        encoded = wire.encode_joints(stamp, list(message.name), list(message.effort),
                                     message.header.frame_id)
        message.position, message.velocity = [], []
        assert deserialize_message(encoded, JointState) == message


def test_float64_array_both_ways(rng):
    for _ in range(CASES):
        message = Float64MultiArray(data=values(rng, rng.randint(0, 9)))
        message.layout.dim = [MultiArrayDimension(label=random_text(rng),
                                                  size=rng.randint(0, 9),
                                                  stride=rng.randint(0, 9))
                              for _ in range(rng.randint(0, 2))]
        assert wire.decode_float64_array(serialize_message(message)) == list(message.data)
        dims = [(d.label, d.size, d.stride) for d in message.layout.dim]
        assert deserialize_message(wire.encode_float64_array(list(message.data), dims),
                                   Float64MultiArray) == message


def test_clock(rng):
    for _ in range(CASES):
        message = Clock()
        stamp = random_stamp(rng, message.clock)
        assert deserialize_message(wire.encode_clock(stamp), Clock) == message


def random_counts(rng):
    """Return how many transforms, velocities and accelerations a random point has."""
    return rng.randint(0, 2), rng.randint(0, 2), rng.randint(0, 2)


def reference_counts(rng):
    """Return the counts of a reference point (ofc_nodes.reference_message): two of each."""
    return 2, 2, 2


def mostly_reference_counts(rng):
    """Return a reference point's counts, and now and then another point's."""
    return (2, 2, 2) if rng.random() < 0.7 else random_counts(rng)


@pytest.mark.parametrize('counts, most_points', [
    (random_counts, 4), (reference_counts, 12), (mostly_reference_counts, 12)])
def test_trajectory_both_ways(rng, counts, most_points):
    # The reference's layout has a one-struct path each way (REFERENCE_POINT), taken when a
    # point starts at a multiple of 8: the frame's length moves the first point about.
    for _ in range(CASES // 4):
        message = MultiDOFJointTrajectory()
        message.header.frame_id = random_text(rng)
        stamp = random_stamp(rng, message.header.stamp)
        message.joint_names = [random_text(rng) for _ in range(rng.randint(0, 2))]
        points = []
        for _ in range(rng.randint(0, most_points)):
            point = MultiDOFJointTrajectoryPoint()
            count_t, count_v, count_a = counts(rng)
            transforms = [tuple(values(rng, 7)) for _ in range(count_t)]
            velocities = [tuple(values(rng, 6)) for _ in range(count_v)]
            accelerations = [tuple(values(rng, 6)) for _ in range(count_a)]
            filled = _filled(point.transforms, Transform, len(transforms))
            for numbers, item in zip(transforms, filled):
                (item.translation.x, item.translation.y, item.translation.z, item.rotation.x,
                 item.rotation.y, item.rotation.z, item.rotation.w) = numbers
            for items, target in ((velocities, point.velocities),
                                  (accelerations, point.accelerations)):
                for numbers, item in zip(items, _filled(target, Twist, len(items))):
                    (item.linear.x, item.linear.y, item.linear.z, item.angular.x,
                     item.angular.y, item.angular.z) = numbers
            time_ns = random_stamp(rng, point.time_from_start)
            points.append(wire.TrajectoryPoint(time_ns, transforms, velocities,
                                               accelerations))
            message.points.append(point)
        decoded = wire.decode_trajectory(serialize_message(message))
        assert decoded == (stamp, message.header.frame_id, list(message.joint_names), points)
        encoded = wire.encode_trajectory(stamp, message.header.frame_id,
                                         list(message.joint_names), points)
        assert deserialize_message(encoded, MultiDOFJointTrajectory) == message


def test_a_reference_point_with_a_wrong_length_is_refused():
    # Two transforms of 6 and 8 values add up to the one struct's 14: packed as one, they
    # would shift every later number; the general path refuses them as rclpy would.
    point = wire.TrajectoryPoint(0, [(0.0,) * 6, (0.0,) * 8], [(0.0,) * 6] * 2,
                                 [(0.0,) * 6] * 2)
    for frame in ('', 'odom', 'od'):
        with pytest.raises(struct.error):
            wire.encode_trajectory(0, frame, ['a', 'b'], [point, point])


def _filled(sequence, item_type, count):
    """Append ``count`` new items to a message's sequence field and return them."""
    for _ in range(count):
        sequence.append(item_type())
    return sequence[-count:] if count else []


def test_other_encapsulations_go_through_rclpy(monkeypatch):
    message = PoseStamped()
    message.header.frame_id = 'odom'
    message.pose.position.x = 1.5
    calls = []
    original = wire.deserialize_message

    def spy(data, message_type):
        calls.append(data[:2])
        return original(b'\x00\x01' + data[2:], message_type)

    monkeypatch.setattr(wire, 'deserialize_message', spy)
    decoded = wire.decode_pose(b'\x00\x00' + serialize_message(message)[2:])
    assert calls == [b'\x00\x00'] and decoded.x == 1.5 and decoded.frame_id == 'odom'


@pytest.mark.parametrize('payload', [b'', b'\x00\x01\x00', b'\x00\x01\x00\x00\x01\x00\x00\x00',
                                     b'\x00\x01\x00\x00' + bytes(8) + b'\xff\x00\x00\x00'])
def test_truncated_payloads_raise_wire_error(payload):
    for decode in (wire.decode_pose, wire.decode_estimate, wire.decode_joints,
                   wire.decode_float64_array, wire.decode_trajectory):
        with pytest.raises(wire.WireError):
            decode(payload)
