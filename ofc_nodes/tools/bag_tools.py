"""
The bags of ``ofc-loop``: read back messages, log times and the publishers' offered QoS.

A bag has one time base: the simulated time in lockstep (the plant's ``/clock`` and the
stamps, from 0), the wall clock in real time. Each topic carries the QoS its publishers
offered, as ``ros2 bag record`` writes it, so that a replay keeps the latched topics latched.
"""

from ofc_nodes.topics import POSE_TOPIC, RAW_POSE_TOPIC, topic_prefix, TORQUE_STAMPED_TOPIC
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores


def bag_qos(profile):
    """
    Return an rclpy QoS profile as the rosbags ``Qos`` that bag metadata holds.

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile
        For example a publisher's, from ``Node.get_publishers_info_by_topic``.

    Returns
    -------
    rosbags.interfaces.Qos
        The same policies, by name.

    """
    def duration(value):
        seconds, nanoseconds = divmod(value.nanoseconds, 1_000_000_000)
        return QosTime(seconds, nanoseconds)

    return Qos(history=QosHistory[profile.history.name], depth=profile.depth,
               reliability=QosReliability[profile.reliability.name],
               durability=QosDurability[profile.durability.name],
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness[profile.liveliness.name],
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def offered_qos(bag_path):
    """Return ``{topic: [rosbags Qos of each publisher]}`` from a bag's metadata."""
    with Reader(bag_path) as bag:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in bag.connections}


def log_times(bag_path):
    """Return ``{topic: [log time [ns] of each message]}``, in the order recorded."""
    times = {}
    with Reader(bag_path) as bag:
        for connection in bag.connections:
            times[connection.topic] = []
        for connection, timestamp, _ in bag.messages():
            times[connection.topic].append(timestamp)
    return times


def read_topic(bag_path, topic):
    """
    Return every message of one topic, in the order recorded.

    Parameters
    ----------
    bag_path : pathlib.Path
        Folder of the bag.
    topic : str
        Topic name, e.g. ``/wheel_torque``.

    Returns
    -------
    list
        The deserialized messages (rosbags message classes).

    """
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag_path) as bag:
        connections = [c for c in bag.connections if c.topic == topic]
        return [typestore.deserialize_cdr(raw, connection.msgtype)
                for connection, _, raw in bag.messages(connections=connections)]


def seconds(stamp):
    """Return a message stamp in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def torques(bag_path, namespace=''):
    """Return sorted ``(stamp [s], first effort, second effort)`` of ``wheel_torque``."""
    return sorted((seconds(m.header.stamp), *m.effort)
                  for m in read_topic(bag_path, topic_prefix(namespace) + TORQUE_STAMPED_TOPIC))


def plant_pose_stamps(bag_path, namespace=''):
    """Return the sorted stamps [s] of the poses the plant published."""
    prefix = topic_prefix(namespace)
    # With a fault injector the plant's poses are the raw ones; without, it publishes the pose.
    for topic in (prefix + RAW_POSE_TOPIC, prefix + POSE_TOPIC):
        poses = read_topic(bag_path, topic)
        if poses:
            return sorted(seconds(m.header.stamp) for m in poses)
    raise ValueError(f'no pose in {bag_path}')


def first_pose_stamp(bag_path, namespace=''):
    """Return the stamp [s] of the first pose the plant published."""
    return plant_pose_stamps(bag_path, namespace)[0]


def longest_gap(bag_path, topic):
    """Return ``(start, end)`` stamps [s] of the longest gap between messages of a topic."""
    stamps = sorted(seconds(m.header.stamp) for m in read_topic(bag_path, topic))
    gaps = [(b - a, a, b) for a, b in zip(stamps, stamps[1:])]
    _, start, end = max(gaps)
    return start, end
