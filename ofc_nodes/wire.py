"""
The hot messages of the loop in their wire format (CDR), without rclpy's message objects.

rclpy turns every incoming message into nested Python objects and every outgoing one back, at
a cost that dominates a Python control loop: on the machine of BENCHMARKS.md,
``deserialize_message`` takes 47 us for a ``PoseStamped``, 105 us for an ``Odometry`` (its two
covariances become numpy arrays) and 30 us for a ``JointState``, against 2-4 us for the
decoders here. The nodes subscribe to the pose, estimate and torque streams with ``raw=True``
and publish them as bytes; every other message goes through rclpy as usual.

The format is classic CDR (XCDR1), which rmw_fastrtps_cpp and rmw_cyclonedds_cpp use for ROS
2 messages: a 4-byte encapsulation header (``00 01 00 00``, little endian; ``00 00`` is big
endian), then each field aligned to its own size, counted from the end of the header. A
payload in any other encapsulation is handed to rclpy's ``deserialize_message``, so nothing
that rclpy could read is lost. ``test/test_wire.py`` checks every codec against rclpy's
serializer, both ways.
"""

from collections import namedtuple
import functools
import struct

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

ENCAPSULATION_SIZE = 4
CDR_LITTLE_ENDIAN = b'\x00\x01\x00\x00'
CDR_BIG_ENDIAN = b'\x00\x00'
COVARIANCE_BYTES = 36 * 8
EMPTY_SEQUENCES = bytes(8)  # the position and velocity of a JointState: two zero counts

Pose = namedtuple('Pose', 'stamp_ns frame_id x y z qx qy qz qw')
Pose.__doc__ = 'A ``geometry_msgs/PoseStamped``: stamp [ns], frame, position [m], quaternion.'
Estimate = namedtuple('Estimate', 'stamp_ns frame_id child_frame_id x y z qx qy qz qw '
                                  'vx vy vz wx wy wz')
Estimate.__doc__ = ('A ``nav_msgs/Odometry`` without its covariances: stamp [ns], frames, '
                    'position [m], quaternion, linear [m/s] and angular [rad/s] velocity.')
Joints = namedtuple('Joints', 'stamp_ns frame_id name position velocity effort')
Joints.__doc__ = 'A ``sensor_msgs/JointState``: stamp [ns], frame, names and value lists.'
Trajectory = namedtuple('Trajectory', 'stamp_ns frame_id joint_names points')
Trajectory.__doc__ = ('A ``trajectory_msgs/MultiDOFJointTrajectory``: stamp [ns], frame, '
                      'joints, and points as TrajectoryPoint.')
TrajectoryPoint = namedtuple('TrajectoryPoint', 'time_ns transforms velocities accelerations')
TrajectoryPoint.__doc__ = ('One point: time from start [ns]; lists of transforms (7-tuples: '
                           'translation, quaternion), velocities and accelerations (6-tuples: '
                           'linear, angular), one per joint.')


class WireError(ValueError):
    """A payload that is not a message of the expected type."""


UINT32 = struct.Struct('<I')
POSE = struct.Struct('<7d')
TWIST = struct.Struct('<6d')
TWO_UINT32 = struct.Struct('<II')
STAMP = struct.Struct('<iI')
TRANSFORM = POSE  # translation (3) and rotation quaternion (4)
# A trajectory point with two transforms, two velocities and two accelerations, starting at an
# offset that is a multiple of 8, as every point of the reference (ofc_nodes.reference_message)
# is from the second one on: one struct for the whole point, padding included, instead of
# three sequences and a time (a preview holds a hundred points in lockstep).
REFERENCE_POINT = struct.Struct('<I4x14dI4x12dI4x12diI')
NS_PER_S = 1_000_000_000


def _aligned(offset, size):
    """Return ``offset`` (from the start of the payload) rounded up to a field of ``size``."""
    return offset + (-(offset - ENCAPSULATION_SIZE)) % size


def _count_at(data, offset):
    """Return ``(count, offset after it)`` for the length of the sequence at ``offset``."""
    offset = _aligned(offset, 4)
    (count,) = UINT32.unpack_from(data, offset)
    return count, offset + 4


def _time_at(data, offset):
    """Return ``(time [ns], offset after it)`` for the ``Time`` or ``Duration`` at ``offset``."""
    sec, nanosec = STAMP.unpack_from(data, offset)
    return sec * NS_PER_S + nanosec, offset + STAMP.size


def _time_bytes(time_ns):
    """Return the CDR bytes of a ``Time`` or ``Duration`` of ``time_ns`` [ns]."""
    return STAMP.pack(*divmod(int(time_ns), NS_PER_S))


def _string_at(data, offset):
    """Return ``(text, offset after it)`` for the CDR string whose length is at ``offset``."""
    offset = _aligned(offset, 4)
    (length,) = UINT32.unpack_from(data, offset)
    end = offset + 4 + length
    if length == 0 or end > len(data):
        raise WireError(f'string of length {length} at byte {offset}')
    return data[offset + 4:end - 1].decode('utf-8'), end


def _strings_at(data, offset):
    """Return ``(list of str, offset after)`` for the string sequence at ``offset``."""
    count, offset = _count_at(data, offset)
    texts = []
    for _ in range(count):
        text, offset = _string_at(data, offset)
        texts.append(text)
    return texts, offset


def _header_at_start(data):
    """Return ``(stamp_ns, frame_id, offset after the header)``."""
    stamp_ns, offset = _time_at(data, ENCAPSULATION_SIZE)
    frame_id, end = _string_at(data, offset)
    return stamp_ns, frame_id, end


def _doubles_at(data, offset):
    """Return ``(list of float, offset after)`` for the double sequence at ``offset``."""
    count, offset = _count_at(data, offset)
    if not count:
        return [], offset
    offset = _aligned(offset, 8)
    return list(struct.unpack_from(f'<{count}d', data, offset)), offset + 8 * count


@functools.lru_cache(maxsize=256)
def _string_bytes(text, size):
    """Return the CDR bytes of a string whose length field starts ``size`` bytes in."""
    encoded = text.encode('utf-8') + b'\x00'
    return b'\x00' * ((-size) % 4) + UINT32.pack(len(encoded)) + encoded


def _header_bytes(stamp_ns, frame_id):
    """Return the CDR bytes of a header, from the start of the payload."""
    return CDR_LITTLE_ENDIAN + _time_bytes(stamp_ns) + _string_bytes(frame_id, 8)


def _padded(payload, size):
    """Return ``payload`` padded so that a field of ``size`` bytes can follow."""
    return payload + bytes(_aligned(len(payload), size) - len(payload))


def _decoded(data, message_type, decode, convert):
    data = bytes(data)
    if len(data) < ENCAPSULATION_SIZE:
        raise WireError(f'{message_type.__name__} payload of {len(data)} bytes')
    try:
        if data[:4] != CDR_LITTLE_ENDIAN:
            # Big endian or another encapsulation: rclpy knows them all.
            return convert(deserialize_message(data, message_type))
        return decode(data)
    except (struct.error, UnicodeDecodeError) as error:
        raise WireError(f'malformed {message_type.__name__}: {error}') from error


def _time_ns(time):
    """Return a ``builtin_interfaces`` ``Time`` or ``Duration`` message in nanoseconds."""
    return time.sec * NS_PER_S + time.nanosec


def header_stamp_ns(data):
    """
    Return the stamp [ns] of a serialized message that starts with a ``std_msgs/Header``.

    Returns
    -------
    int or None
        The stamp, or ``None`` for a payload not in little-endian CDR or too short.

    """
    if len(data) < ENCAPSULATION_SIZE + STAMP.size or data[:4] != CDR_LITTLE_ENDIAN:
        return None
    return _time_at(data, ENCAPSULATION_SIZE)[0]


def decode_pose(data):
    """
    Decode a serialized ``geometry_msgs/PoseStamped``.

    Parameters
    ----------
    data : bytes
        The payload, as a ``raw=True`` subscription delivers it.

    Returns
    -------
    Pose
        Stamp [ns], frame, position [m] and orientation quaternion.

    Raises
    ------
    WireError
        If the payload is not a ``PoseStamped``.

    """
    def decode(data):
        stamp, frame, offset = _header_at_start(data)
        return Pose(stamp, frame, *POSE.unpack_from(data, _aligned(offset, 8)))

    def convert(message):
        p, q = message.pose.position, message.pose.orientation
        return Pose(_time_ns(message.header.stamp), message.header.frame_id, p.x, p.y, p.z,
                    q.x, q.y, q.z, q.w)

    return _decoded(data, PoseStamped, decode, convert)


def encode_pose(stamp_ns, frame_id, x, y, z, qx, qy, qz, qw):
    """Return the payload of a ``geometry_msgs/PoseStamped`` (stamp [ns], m, quaternion)."""
    return _padded(_header_bytes(stamp_ns, frame_id), 8) + POSE.pack(x, y, z, qx, qy, qz, qw)


def decode_estimate(data):
    """
    Decode a serialized ``nav_msgs/Odometry``; the covariances are skipped.

    Parameters
    ----------
    data : bytes
        The payload.

    Returns
    -------
    Estimate
        Stamp [ns], frames, pose and twist.

    Raises
    ------
    WireError
        If the payload is not an ``Odometry``.

    """
    def decode(data):
        stamp, frame, offset = _header_at_start(data)
        child, offset = _string_at(data, offset)
        offset = _aligned(offset, 8)
        pose = POSE.unpack_from(data, offset)
        twist = TWIST.unpack_from(data, offset + POSE.size + COVARIANCE_BYTES)
        return Estimate(stamp, frame, child, *pose, *twist)

    def convert(message):
        p, q = message.pose.pose.position, message.pose.pose.orientation
        v, w = message.twist.twist.linear, message.twist.twist.angular
        return Estimate(_time_ns(message.header.stamp), message.header.frame_id,
                        message.child_frame_id, p.x, p.y, p.z, q.x, q.y, q.z, q.w,
                        v.x, v.y, v.z, w.x, w.y, w.z)

    return _decoded(data, Odometry, decode, convert)


def encode_estimate(stamp_ns, frame_id, child_frame_id, pose, twist):
    """
    Return the payload of a ``nav_msgs/Odometry`` with zero covariances.

    Parameters
    ----------
    stamp_ns : int
        Stamp [ns].
    frame_id, child_frame_id : str
        Frames (REP 105: ``odom``, ``base_link``).
    pose : sequence of float
        ``(x, y, z, qx, qy, qz, qw)`` [m].
    twist : sequence of float
        ``(vx, vy, vz, wx, wy, wz)`` [m/s, rad/s], in the child frame.

    Returns
    -------
    bytes
        The payload.

    """
    head = _header_bytes(stamp_ns, frame_id)
    head = _padded(head + _string_bytes(child_frame_id, len(head) - ENCAPSULATION_SIZE), 8)
    covariance = bytes(COVARIANCE_BYTES)
    return head + POSE.pack(*pose) + covariance + TWIST.pack(*twist) + covariance


def decode_joints(data):
    """
    Decode a serialized ``sensor_msgs/JointState``.

    Parameters
    ----------
    data : bytes
        The payload.

    Returns
    -------
    Joints
        Stamp [ns], frame, and the lists ``name``, ``position``, ``velocity``, ``effort``.

    Raises
    ------
    WireError
        If the payload is not a ``JointState``.

    """
    def decode(data):
        stamp, frame, offset = _header_at_start(data)
        names, offset = _strings_at(data, offset)
        position, offset = _doubles_at(data, offset)
        velocity, offset = _doubles_at(data, offset)
        effort, _ = _doubles_at(data, offset)
        return Joints(stamp, frame, names, position, velocity, effort)

    def convert(message):
        return Joints(_time_ns(message.header.stamp), message.header.frame_id, list(message.name),
                      list(message.position), list(message.velocity), list(message.effort))

    return _decoded(data, JointState, decode, convert)


def encode_joints(stamp_ns, names, effort, frame_id=''):
    """Return the payload of a ``sensor_msgs/JointState`` with names and efforts only."""
    payload = _padded(_header_bytes(stamp_ns, frame_id), 4) + UINT32.pack(len(names))
    for name in names:
        payload += _string_bytes(name, len(payload) - ENCAPSULATION_SIZE)
    return _with_doubles(_padded(payload, 4) + EMPTY_SEQUENCES, effort)


def decode_float64_array(data):
    """
    Decode a serialized ``std_msgs/Float64MultiArray``.

    Parameters
    ----------
    data : bytes
        The payload.

    Returns
    -------
    list of float
        Its ``data``; the layout is skipped.

    Raises
    ------
    WireError
        If the payload is not a ``Float64MultiArray``.

    """
    def decode(data):
        count, offset = _count_at(data, ENCAPSULATION_SIZE)
        for _ in range(count):
            _, offset = _string_at(data, offset)
            offset = _aligned(offset, 4) + TWO_UINT32.size  # size, stride
        offset = _aligned(offset, 4) + UINT32.size  # data_offset
        return _doubles_at(data, offset)[0]

    return _decoded(data, Float64MultiArray, decode, lambda message: list(message.data))


def encode_float64_array(values, dims=()):
    """
    Return the payload of a ``std_msgs/Float64MultiArray``.

    Parameters
    ----------
    values : sequence of float
        The data.
    dims : sequence of (str, int, int)
        ``(label, size, stride)`` of each layout dimension.

    Returns
    -------
    bytes
        The payload.

    """
    payload = CDR_LITTLE_ENDIAN + UINT32.pack(len(dims))
    for label, size, stride in dims:
        payload += _string_bytes(label, len(payload) - ENCAPSULATION_SIZE)
        payload = _padded(payload, 4) + TWO_UINT32.pack(size, stride)
    return _with_doubles(payload + UINT32.pack(0), values)


def encode_clock(stamp_ns):
    """Return the payload of a ``rosgraph_msgs/Clock`` at ``stamp_ns`` [ns]."""
    return CDR_LITTLE_ENDIAN + _time_bytes(stamp_ns)


def _with_doubles(payload, values):
    """Return ``payload`` (aligned to 4) followed by the double sequence ``values``."""
    payload += UINT32.pack(len(values))
    if not values:
        return payload
    return _padded(payload, 8) + struct.pack(f'<{len(values)}d', *values)


def _structs_at(data, offset, layout):
    """Return ``(list of tuples, offset after)`` for the sequence of structs at ``offset``."""
    count, offset = _count_at(data, offset)
    if not count:
        return [], offset
    offset = _aligned(offset, 8)
    items = [layout.unpack_from(data, offset + i * layout.size) for i in range(count)]
    return items, offset + count * layout.size


def decode_trajectory(data):
    """
    Decode a serialized ``trajectory_msgs/MultiDOFJointTrajectory``.

    Parameters
    ----------
    data : bytes
        The payload.

    Returns
    -------
    Trajectory
        Stamp [ns], frame, joint names and points.

    Raises
    ------
    WireError
        If the payload is not a ``MultiDOFJointTrajectory``.

    """
    def decode(data):
        stamp, frame, offset = _header_at_start(data)
        names, offset = _strings_at(data, offset)
        count, offset = _count_at(data, offset)
        points = []
        for _ in range(count):
            if not (offset - ENCAPSULATION_SIZE) % 8 and \
                    len(data) - offset >= REFERENCE_POINT.size:
                v = REFERENCE_POINT.unpack_from(data, offset)
                if v[0] == v[15] == v[28] == 2:
                    points.append(TrajectoryPoint(v[41] * NS_PER_S + v[42], [v[1:8], v[8:15]],
                                                  [v[16:22], v[22:28]], [v[29:35], v[35:41]]))
                    offset += REFERENCE_POINT.size
                    continue
            transforms, offset = _structs_at(data, offset, TRANSFORM)
            velocities, offset = _structs_at(data, offset, TWIST)
            accelerations, offset = _structs_at(data, offset, TWIST)
            time_ns, offset = _time_at(data, _aligned(offset, 4))
            points.append(TrajectoryPoint(time_ns, transforms, velocities, accelerations))
        return Trajectory(stamp, frame, names, points)

    def convert(message):
        def vectors(*parts):
            return tuple(getattr(part, axis) for part in parts for axis in 'xyzw'
                         if hasattr(part, axis))

        points = [TrajectoryPoint(
            _time_ns(point.time_from_start),
            [vectors(t.translation, t.rotation) for t in point.transforms],
            [vectors(v.linear, v.angular) for v in point.velocities],
            [vectors(a.linear, a.angular) for a in point.accelerations])
            for point in message.points]
        return Trajectory(_time_ns(message.header.stamp), message.header.frame_id,
                          list(message.joint_names), points)

    return _decoded(data, MultiDOFJointTrajectory, decode, convert)


def _reference_layout(point):
    """Return whether a point has two 7-value transforms and two 6-value twists of each kind."""
    transforms, velocities, accelerations = (point.transforms, point.velocities,
                                             point.accelerations)
    return (len(transforms) == len(velocities) == len(accelerations) == 2
            and len(transforms[0]) == len(transforms[1]) == 7
            and len(velocities[0]) == len(velocities[1]) == len(accelerations[0])
            == len(accelerations[1]) == 6)


def encode_trajectory(stamp_ns, frame_id, joint_names, points):
    """
    Return the payload of a ``trajectory_msgs/MultiDOFJointTrajectory``.

    Parameters
    ----------
    stamp_ns : int
        Header stamp [ns].
    frame_id : str
        Header frame.
    joint_names : sequence of str
        The joints.
    points : sequence of TrajectoryPoint
        The points (see :class:`TrajectoryPoint`).

    Returns
    -------
    bytes
        The payload.

    """
    parts = [_padded(_header_bytes(stamp_ns, frame_id), 4), UINT32.pack(len(joint_names))]
    size = sum(map(len, parts)) - ENCAPSULATION_SIZE
    for name in joint_names:
        parts.append(_string_bytes(name, size))
        size += len(parts[-1])

    def add(payload):
        nonlocal size
        parts.append(payload)
        size += len(payload)

    def pad(alignment):
        if size % alignment:
            add(b'\x00' * ((-size) % alignment))

    pad(4)
    add(UINT32.pack(len(points)))
    for point in points:
        if not size % 8 and _reference_layout(point):
            (t_0, t_1), (v_0, v_1), (a_0, a_1) = (point.transforms, point.velocities,
                                                  point.accelerations)
            add(REFERENCE_POINT.pack(2, *t_0, *t_1, 2, *v_0, *v_1, 2, *a_0, *a_1,
                                     *divmod(int(point.time_ns), NS_PER_S)))
            continue
        for items, layout in ((point.transforms, TRANSFORM), (point.velocities, TWIST),
                              (point.accelerations, TWIST)):
            pad(4)
            add(UINT32.pack(len(items)))
            if items:
                pad(8)
                add(b''.join(layout.pack(*item) for item in items))
        pad(4)
        add(_time_bytes(point.time_ns))
    return b''.join(parts)
