"""Conversions between messages and the library's numbers: quaternions, stamps, poses."""

import math

from builtin_interfaces.msg import Time
from ofc_nodes.safety import REPLACED
from ofc_nodes.wire import WireError
from ofc_robot.transform import yaw_of_quaternion


def yaw_to_quaternion(yaw):
    """
    Return the quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about z.

    Parameters
    ----------
    yaw : float
        Yaw [rad], any branch.

    Returns
    -------
    tuple of float
        The unit quaternion.

    """
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def quaternion_to_yaw(q):
    """
    Return the yaw in ``(-pi, pi]`` of an orientation quaternion.

    Parameters
    ----------
    q : geometry_msgs.msg.Quaternion
        Orientation; need not be normalised.

    Returns
    -------
    float
        Yaw [rad].

    Raises
    ------
    ValueError
        If the quaternion is not finite or has (nearly) zero norm.

    """
    return yaw_of_quaternion(q.x, q.y, q.z, q.w)


def accept_pose(pose, guard, diagnostics, clock_ns, frame_id):
    """
    Check a decoded pose, counting a rejection on ``/diagnostics``.

    Parameters
    ----------
    pose : ofc_nodes.wire.Pose
        The pose, as :func:`ofc_nodes.wire.decode_pose` returns it.
    guard : ofc_nodes.safety.PoseGuard
        The checks for finite values, stamps, repeats, jumps and the yaw rate.
    diagnostics : NodeDiagnostics
        Where a rejection is counted, and a future-stamped pose that the guard replaced.
    clock_ns : callable
        Returns the node's clock [ns] (read only when a stamp may be in the future).
    frame_id : str
        The frame that poses must be in (``odom_frame``).

    Returns
    -------
    tuple of float or None
        ``(x, y, yaw)`` with the wrapped yaw, or ``None`` if the pose was rejected. When the
        pose replaced a future-stamped one, ``guard.replaced`` holds that one's stamp.

    """
    if pose.frame_id != frame_id:
        diagnostics.reject(f'pose not in odom_frame {frame_id!r}')
        return None
    try:
        yaw = yaw_of_quaternion(pose.qx, pose.qy, pose.qz, pose.qw)
    except ValueError:
        # One reason for all such poses, not one per value: a flood of junk must not grow
        # the counts without bound.
        diagnostics.reject('orientation quaternion is not a rotation')
        return None
    reason = guard.check(pose.stamp_ns, pose.x, pose.y, yaw, clock_ns)
    if reason is not None:
        diagnostics.reject(reason)
        return None
    if guard.replaced is not None:
        diagnostics.reject(REPLACED)
    return pose.x, pose.y, yaw


def decode_or_reject(decode, data, diagnostics):
    """
    Decode a raw message with one of :mod:`ofc_nodes.wire`'s decoders.

    Returns
    -------
    tuple or None
        The decoded message, or ``None`` (the reason counted on ``/diagnostics``).

    """
    try:
        return decode(data)
    except WireError as error:
        diagnostics.reject(str(error))
        return None


def stamp_to_ns(stamp):
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(nanoseconds):
    """Return integer nanoseconds as a ``builtin_interfaces/Time``."""
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def all_finite(values):
    """Return whether every value is a finite number."""
    return all(map(math.isfinite, values))
