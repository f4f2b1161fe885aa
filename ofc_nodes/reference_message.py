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

from geometry_msgs.msg import Transform, Twist
from ofc_nodes.common import quaternion_to_yaw, yaw_to_quaternion
from ofc_robot.controller import ReferenceSample
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

REFERENCE_JOINTS = ('virtual_robot', 'virtual_robot_rate')


def _twist(linear_x, angular_z):
    twist = Twist()
    twist.linear.x = float(linear_x)
    twist.angular.z = float(angular_z)
    return twist


def to_message(start_ns, times_ns, samples, frame_id):
    """
    Encode reference samples.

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
    trajectory_msgs.msg.MultiDOFJointTrajectory
        The message.

    """
    message = MultiDOFJointTrajectory()
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(start_ns, 1_000_000_000)
    message.header.frame_id = frame_id
    message.joint_names = list(REFERENCE_JOINTS)
    identity = Transform()
    identity.rotation.w = 1.0
    points = []
    for time_ns, s in zip(times_ns, samples):
        point = MultiDOFJointTrajectoryPoint()
        pose = Transform()
        pose.translation.x, pose.translation.y = float(s.x_d), float(s.y_d)
        q = pose.rotation
        q.x, q.y, q.z, q.w = yaw_to_quaternion(s.phi_d)
        acceleration = _twist(s.v_d_dot, s.w_d_dot)
        point.transforms = [pose, identity]
        point.velocities = [_twist(s.v_d, s.w_d), acceleration]
        point.accelerations = [acceleration, _twist(s.v_d_ddot, 0.0)]
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(time_ns,
                                                                          1_000_000_000)
        points.append(point)
    message.points = points
    return message


def from_message(message):
    """
    Decode a reference message.

    Parameters
    ----------
    message : trajectory_msgs.msg.MultiDOFJointTrajectory
        The message.

    Returns
    -------
    tuple
        ``(start_ns, times_ns, samples, estimated)``: ``samples`` have the wrapped yaw of the
        wire; ``estimated`` lists the derivatives that were estimated by differences.

    Raises
    ------
    ValueError
        If a point has no pose or velocity, a non-rotation quaternion, or the times do not
        increase.

    """
    start_ns = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
    times, poses, twists, accelerations, jerks = [], [], [], [], []
    for index, point in enumerate(message.points):
        if not point.transforms or not point.velocities:
            raise ValueError(f'reference point {index} has no transform or velocity')
        pose = point.transforms[0]
        poses.append((pose.translation.x, pose.translation.y,
                      quaternion_to_yaw(pose.rotation)))
        twists.append((point.velocities[0].linear.x, point.velocities[0].angular.z))
        accelerations.append((point.accelerations[0].linear.x,
                              point.accelerations[0].angular.z)
                             if point.accelerations else None)
        jerks.append(point.accelerations[1].linear.x if len(point.accelerations) > 1 else None)
        times.append(point.time_from_start.sec * 1_000_000_000
                     + point.time_from_start.nanosec)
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
    return start_ns, times, samples, estimated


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
