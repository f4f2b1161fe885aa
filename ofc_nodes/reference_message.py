"""
The reference on the wire: a ``trajectory_msgs/MultiDOFJointTrajectory`` of the virtual robot.

Fields, for every point (all in SI units, REP 103):

- ``header.stamp``: the instant at which the reference's own time ``t`` is zero (the law's
  ``k(t)`` uses that ``t``); ``header.frame_id``: the fixed frame (``odom``).
- ``points[i].time_from_start``: ``t`` of the point.
- ``joint_names[0]`` (``virtual_robot``): ``transforms[0]`` = position ``(x_d, y_d, 0)`` and
  yaw ``phi_d`` as a quaternion (wrapped at pi); ``velocities[0]`` = body twist
  ``linear.x = v_d``, ``angular.z = w_d``; ``accelerations[0]`` = its time derivative,
  ``linear.x = v_d_dot``, ``angular.z = w_d_dot``.
- ``joint_names[1]`` (``virtual_robot_rate``, optional): the time derivative of the first
  entry: ``velocities[1]`` repeats ``accelerations[0]`` and ``accelerations[1].linear.x`` is
  ``v_d_ddot``. Other fields are zero.

A reader that gets no ``accelerations`` or no second entry estimates the missing derivatives
by differences between neighbouring points, and says so once.
"""

from ofc_nodes.messages import yaw_of_quaternion, yaw_to_quaternion
from ofc_nodes.wire import decode_trajectory, encode_trajectory, TrajectoryPoint
from ofc_robot.controller import ReferenceSample
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

REFERENCE_JOINTS = ('virtual_robot', 'virtual_robot_rate')
IDENTITY = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def _twist(linear_x, angular_z):
    return (float(linear_x), 0.0, 0.0, 0.0, 0.0, float(angular_z))


def to_payload(start_ns, times_ns, samples, frame_id):
    """
    Encode reference samples as a serialized message.

    Parameters
    ----------
    start_ns : int
        Instant at which the reference time is zero [ns].
    times_ns : sequence of int
        Reference time of each sample [ns].
    samples : sequence of ReferenceSample
        The samples.
    frame_id : str
        Fixed frame.

    Returns
    -------
    bytes
        The ``trajectory_msgs/MultiDOFJointTrajectory``, serialized (publish it as is).

    """
    points = []
    for time_ns, s in zip(times_ns, samples):
        acceleration = _twist(s.v_d_dot, s.w_d_dot)
        points.append(TrajectoryPoint(
            time_ns, [(float(s.x_d), float(s.y_d), 0.0, *yaw_to_quaternion(s.phi_d)), IDENTITY],
            [_twist(s.v_d, s.w_d), acceleration], [acceleration, _twist(s.v_d_ddot, 0.0)]))
    return encode_trajectory(start_ns, frame_id, REFERENCE_JOINTS, points)


def to_message(start_ns, times_ns, samples, frame_id):
    """Return :func:`to_payload` as a ``trajectory_msgs/MultiDOFJointTrajectory`` object."""
    return deserialize_message(to_payload(start_ns, times_ns, samples, frame_id),
                               MultiDOFJointTrajectory)


def from_payload(data, frame_id=None):
    """
    Decode a serialized reference message.

    Parameters
    ----------
    data : bytes
        The ``trajectory_msgs/MultiDOFJointTrajectory``, serialized.
    frame_id : str, optional
        The fixed frame the points must be in (the controller's ``odom_frame``); any frame
        if not given.

    Returns
    -------
    tuple
        ``(start_ns, times_ns, samples, estimated)``: ``samples`` have the wrapped yaw of the
        wire; ``estimated`` lists the derivatives that were estimated by differences.

    Raises
    ------
    ValueError
        If the payload is not a trajectory, it is in another frame than ``frame_id``, a point
        has no pose or velocity, a quaternion is not a rotation, or the times do not increase.

    """
    trajectory = decode_trajectory(data)
    if frame_id is not None and trajectory.frame_id != frame_id:
        # As a pose in another frame: a path planned in map is not one in odom (REP 105).
        raise ValueError(f'frame_id {trajectory.frame_id!r}, not odom_frame {frame_id!r}')
    times, poses, twists, accelerations, jerks = [], [], [], [], []
    for index, point in enumerate(trajectory.points):
        if not point.transforms or not point.velocities:
            raise ValueError(f'reference point {index} has no transform or velocity')
        pose, twist = point.transforms[0], point.velocities[0]
        poses.append((pose[0], pose[1], yaw_of_quaternion(*pose[3:7])))
        twists.append((twist[0], twist[5]))
        accelerations.append((point.accelerations[0][0], point.accelerations[0][5])
                             if point.accelerations else None)
        jerks.append(point.accelerations[1][0] if len(point.accelerations) > 1 else None)
        times.append(point.time_ns)
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError('reference point times must increase')
    estimated = []
    if any(a is None for a in accelerations):
        estimated += ['v_d_dot', 'w_d_dot']
        accelerations = list(zip(_differences(times, [t[0] for t in twists]),
                                 _differences(times, [t[1] for t in twists])))
    if any(j is None for j in jerks):
        estimated.append('v_d_ddot')
        jerks = _differences(times, [a[0] for a in accelerations])
    samples = [ReferenceSample(p[0], p[1], p[2], v[0], v[1], a[0], j, a[1])
               for p, v, a, j in zip(poses, twists, accelerations, jerks)]
    return trajectory.stamp_ns, times, samples, estimated


def from_message(message):
    """Decode a ``trajectory_msgs/MultiDOFJointTrajectory`` object as :func:`from_payload`."""
    return from_payload(serialize_message(message))


def _differences(times_ns, values):
    """Central differences (one-sided at the ends) of ``values`` over ``times_ns``."""
    if len(values) < 2:
        return [0.0] * len(values)
    seconds = [t / 1e9 for t in times_ns]
    result = []
    for i in range(len(values)):
        low, high = max(i - 1, 0), min(i + 1, len(values) - 1)
        result.append((values[high] - values[low]) / (seconds[high] - seconds[low]))
    return result
