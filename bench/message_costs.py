#!/usr/bin/env python3
"""
Cost of the loop's messages in Python: rclpy's (de)serialization against ofc_nodes.wire.

Times, with ``timeit`` (each about 0.2 s of calls; the median over ``--runs`` runs of the
median of ``--repeat`` repeats):

* ``rclpy.serialization.deserialize_message`` of a ``PoseStamped``, an ``Odometry`` and a
  ``JointState`` as the loop sends them, and building an ``Odometry`` message object;
* the same with ``ofc_nodes.wire`` (``decode_*`` and ``encode_*``);
* a reference preview of ``PREVIEW_POINTS`` points (``MultiDOFJointTrajectory``) both ways,
  and with its samples (``from_payload``, ``to_payload``);
* one full garbage collection (``gc.collect()``) after importing what a node imports (rclpy,
  numpy, scipy, sympy) and building a node, with and without ``gc.freeze()``.

Prints the machine and a Markdown table. Run from the repository root::

    timeout 300 .venv/bin/python bench/message_costs.py

"""

import argparse
import gc
import statistics
import sys
import time

from geometry_msgs.msg import PoseStamped
from machine_info import machine, per_call_us
from nav_msgs.msg import Odometry
from ofc_nodes import wire
from ofc_nodes.messages import ns_to_stamp
from ofc_nodes.reference_message import from_payload, to_payload
from ofc_robot.controller import ReferenceSample
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
import sympy  # noqa: F401 imported for its objects: a node that takes formulas has them
from trajectory_msgs.msg import MultiDOFJointTrajectory

STAMP_NS = 12_340_000_000
JOINTS = ['right_wheel_joint', 'left_wheel_joint']
# A lockstep preview: horizon 0.5 s at half a 100 Hz period, and two points more.
PREVIEW_POINTS = 102


def messages():
    """Return one serialized PoseStamped, Odometry and JointState, as the loop sends them."""
    pose = wire.encode_pose(STAMP_NS, 'odom', 1.0, 2.0, 0.0, 0.0, 0.0, 0.2, 0.98)
    odometry = wire.encode_estimate(STAMP_NS, 'odom', 'base_link',
                                    (1.0, 2.0, 0.0, 0.0, 0.0, 0.2, 0.98),
                                    (0.4, 0.0, 0.0, 0.0, 0.0, -0.1))
    joints = wire.encode_joints(STAMP_NS, JOINTS, [3.0, -1.0])
    return bytes(pose), bytes(odometry), bytes(joints)


def preview(count=PREVIEW_POINTS):
    """Return a reference preview as the lockstep reference sends it: times, samples, payload."""
    samples = [ReferenceSample(0.01 * i, 0.2, 0.3, 1.0, 0.5, 0.1, 0.01, 0.02)
               for i in range(count)]
    times = [i * 5_000_000 for i in range(count)]
    return times, samples, bytes(to_payload(STAMP_NS, times, samples, 'odom'))


def build_odometry():
    """Build an Odometry message object as a node would, field by field."""
    message = Odometry()
    message.header.stamp = ns_to_stamp(STAMP_NS)
    message.header.frame_id = 'odom'
    message.child_frame_id = 'base_link'
    message.pose.pose.position.x, message.pose.pose.position.y = 1.0, 2.0
    message.pose.pose.orientation.z, message.pose.pose.orientation.w = 0.2, 0.98
    message.twist.twist.linear.x, message.twist.twist.angular.z = 0.4, -0.1
    return serialize_message(message)


def collection_ms(repeat):
    """Return the median time of one full collection [ms], and after gc.freeze()."""
    def median_ms():
        times = []
        for _ in range(repeat):
            started = time.perf_counter()
            gc.collect()
            times.append((time.perf_counter() - started) * 1e3)
        return statistics.median(times)

    objects = len(gc.get_objects())
    plain = median_ms()
    gc.freeze()
    frozen = median_ms()
    gc.unfreeze()
    return objects, plain, frozen


def main(argv=None):
    """Print the table; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=7, help='timeit repeats per run')
    parser.add_argument('--runs', type=int, default=5, help='runs, one after the other')
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('message_costs')
    pose, odometry, joints = messages()
    times, samples, trajectory = preview()
    points = wire.decode_trajectory(trajectory).points
    timed = {
        ('PoseStamped', 'rclpy'): lambda: deserialize_message(pose, PoseStamped),
        ('PoseStamped', 'decode'): lambda: wire.decode_pose(pose),
        ('PoseStamped', 'encode'): lambda: wire.encode_pose(STAMP_NS, 'odom', 1.0, 2.0, 0.0,
                                                            0.0, 0.0, 0.2, 0.98),
        ('Odometry', 'rclpy'): lambda: deserialize_message(odometry, Odometry),
        ('Odometry', 'decode'): lambda: wire.decode_estimate(odometry),
        ('Odometry', 'encode'): lambda: wire.encode_estimate(
            STAMP_NS, 'odom', 'base_link', (1.0, 2.0, 0.0, 0.0, 0.0, 0.2, 0.98),
            (0.4, 0.0, 0.0, 0.0, 0.0, -0.1)),
        ('JointState', 'rclpy'): lambda: deserialize_message(joints, JointState),
        ('JointState', 'decode'): lambda: wire.decode_joints(joints),
        ('JointState', 'encode'): lambda: wire.encode_joints(STAMP_NS, JOINTS, [3.0, -1.0]),
        ('Odometry', 'build'): build_odometry,
        ('MultiDOFJointTrajectory', 'rclpy'): lambda: deserialize_message(
            trajectory, MultiDOFJointTrajectory),
        ('MultiDOFJointTrajectory', 'decode'): lambda: wire.decode_trajectory(trajectory),
        ('MultiDOFJointTrajectory', 'encode'): lambda: wire.encode_trajectory(
            STAMP_NS, 'odom', ['virtual_robot', 'virtual_robot_rate'], points),
        ('preview', 'from_payload'): lambda: from_payload(trajectory),
        ('preview', 'to_payload'): lambda: to_payload(STAMP_NS, times, samples, 'odom'),
    }
    # Medians over runs of the medians over repeats: a shared machine's load comes in spikes.
    runs = [{key: per_call_us(function, args.repeat) for key, function in timed.items()}
            for _ in range(args.runs)]
    cost = {key: statistics.median(run[key] for run in runs) for key in timed}
    collections = [collection_ms(args.repeat) for _ in range(args.runs)]
    objects = collections[0][0]
    plain = statistics.median(c[1] for c in collections)
    frozen = statistics.median(c[2] for c in collections)
    node.destroy_node()
    rclpy.try_shutdown()
    for line in machine():
        print(f'- {line}')
    print()
    print('| message | rclpy deserialize_message [us] | wire decode [us] | wire encode [us] |')
    print('|---|---:|---:|---:|')
    for name in ('PoseStamped', 'Odometry', 'JointState', 'MultiDOFJointTrajectory'):
        print(f'| {name} | {cost[(name, "rclpy")]:.1f} | {cost[(name, "decode")]:.1f} | '
              f'{cost[(name, "encode")]:.1f} |')
    print()
    print(f'Building and serializing an Odometry with rclpy: {cost[("Odometry", "build")]:.1f} '
          'us.')
    print(f'MultiDOFJointTrajectory: a reference preview of {PREVIEW_POINTS} points; with the '
          f'samples (ofc_nodes.reference_message): from_payload '
          f'{cost[("preview", "from_payload")]:.1f} us, to_payload '
          f'{cost[("preview", "to_payload")]:.1f} us.')
    print(f'Full garbage collection with {objects} objects: {plain:.1f} ms; after gc.freeze(): '
          f'{frozen:.2f} ms.')
    print(f'Medians of {args.runs} runs of {args.repeat} repeats each.')
    return 0


if __name__ == '__main__':
    sys.exit(main())
