"""Read back what ``ofc-loop`` recorded: messages of one topic from its mcap bag."""

from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores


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
    prefix = f'/{namespace.strip("/")}' if namespace.strip('/') else ''
    return sorted((seconds(m.header.stamp), *m.effort)
                  for m in read_topic(bag_path, f'{prefix}/wheel_torque'))


def first_pose_stamp(bag_path, namespace=''):
    """Return the stamp [s] of the first pose the plant published."""
    prefix = f'/{namespace.strip("/")}' if namespace.strip('/') else ''
    for topic in (f'{prefix}/pose_raw', f'{prefix}/pose'):
        poses = read_topic(bag_path, topic)
        if poses:
            return min(seconds(m.header.stamp) for m in poses)
    raise ValueError(f'no pose in {bag_path}')


def longest_gap(bag_path, topic):
    """Return ``(start, end)`` stamps [s] of the longest gap between messages of a topic."""
    stamps = sorted(seconds(m.header.stamp) for m in read_topic(bag_path, topic))
    gaps = [(b - a, a, b) for a, b in zip(stamps, stamps[1:])]
    _, start, end = max(gaps)
    return start, end
