"""
Identification of model (1) from a recording of pose and wheel torque (``ofc-identify``).

With ``r`` and ``b`` known, the pose gives the wheel speeds through the kinematics of (1), and
the wheel dynamics ``M omega_dot + c phi_dot J2 omega + D omega = tau`` are linear in the five
model constants ``theta = (m11, m12, c, d11, d22)``: these are what pose and torque determine,
and all five are identifiable from data that accelerate, turn and drive each wheel
(docs/derivations.md, section 15). The physical parameters enter only through them:
``m11 + m12 = r^2 m / 2 + I_w``, ``m11 - m12 = r^2 I / (2 b^2) + I_w`` and
``c = r^2 m_c a / (2 b)``, so of ``m_c, m_w, I_c, I_w, I_m, a`` only these three combinations
are identifiable.

The method is the output-error fit of Ljung (System Identification, 2nd ed., 1999, section 4.2
and chapter 7) over segments (multiple shooting, Bock and Plitt 1984, with the continuity
conditions dropped): the record is cut into segments; each segment's initial state
``(x, y, phi, omega_1, omega_2)`` is a free parameter, model (1) is simulated from it under the
measured torques (held from each pose stamp to the next), and
:func:`scipy.optimize.least_squares` fits the simulated pose to the measured pose, weighted by
the pose noise estimated from the data. No velocity is differentiated from the poses; short
segments keep the fit well conditioned over long records, open loop or closed loop. Standard
errors are the usual local ones: the residual variance times ``(J^T J)^-1`` at the solution.

No rclpy: bags are read with the ``rosbags`` library.
"""

from dataclasses import dataclass, field
import math
from types import SimpleNamespace

import numpy as np
from ofc_robot.model import rk4_substeps, RobotModel, RobotParameters
from ofc_robot.sampled_loop import stale_command
from ofc_robot.transform import yaw_of_quaternion
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

MODEL_CONSTANTS = ('m11', 'm12', 'c', 'd11', 'd22')
UNITS = {'m11': 'kg m^2', 'm12': 'kg m^2', 'c': 'kg m^2', 'd11': 'N m s', 'd22': 'N m s'}
# Physical parameters held at the given file's values when the identified constants are turned
# back into a physical set (only three combinations of the six are identifiable).
HELD_PARAMETERS = ('m_w', 'I_w', 'I_m')
SOLVED_PARAMETERS = ('m_c', 'a', 'I_c')
DEFAULT_JOINTS = ('right_wheel_joint', 'left_wheel_joint')
# How a bag's torques are timed: by the header stamp, by the bag's log (receive) time, or by
# what the data are (:func:`torque_timing`).
TORQUE_TIMES = ('auto', 'stamp', 'receive')
# The largest lag of the poses' log times behind their stamps for which the log times count
# as the stamps' clock (the robot's host): a pose latency, not a clock offset.
SAME_CLOCK_LAG = 1.0
# ros2_control's effort group controller's input: unstamped, the joints in its own order.
ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
# The torque topics looked for, in this order, when none is given.
TORQUE_TOPICS = ('joint_states', 'wheel_torque', 'effort_controller/commands')
REFUSAL_REASONS = ('too_short', 'torque_missing', 'stamps', 'frames', 'noise', 'excitation',
                   'physical')
# A pose interval more than this many times the median one is a gap in the record.
GAP_FACTOR = 3.0
# Floors of the noise estimate: noise-free data (a simulation's trajectory.csv) still gets
# finite weights in the ratio of a typical sensor's.
NOISE_FLOOR = (1e-6, 1e-6)


class IdentificationError(ValueError):
    """
    Data refused by the identification, with the reason.

    Attributes
    ----------
    reason : str
        One of ``REFUSAL_REASONS``.

    """

    def __init__(self, reason, message):
        super().__init__(f'{reason.replace("_", " ")}: {message}')
        self.reason = reason
        self.detail = message

    def __reduce__(self):
        """Pickle with both arguments (a worker process raises it to its parent)."""
        return (IdentificationError, (self.reason, self.detail))


@dataclass(frozen=True)
class IdentificationOptions:
    """
    Settings of :func:`identify`.

    Attributes
    ----------
    segment : float
        Length of a shooting segment [s].
    min_duration : float
        Shortest record accepted, summed over the files [s].
    max_pose_noise : tuple of float
        Largest pose noise accepted (position [m], yaw [rad]), estimated from the data.
    max_relative_error : float
        Largest relative standard error accepted along the worst-determined direction of the
        model constants, each relative to its scale (m11 for m11, m12 and c), from the
        smallest singular value of the scaled Jacobian.
    max_substep : float
        Largest RK4 substep of the simulated model [s].

    """

    segment: float = 2.0
    min_duration: float = 10.0
    max_pose_noise: tuple = (0.01, 0.01)
    max_relative_error: float = 0.01
    max_substep: float = 1e-2

    def __post_init__(self):
        """Reject non-positive settings."""
        for name in ('segment', 'min_duration', 'max_relative_error', 'max_substep'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if len(self.max_pose_noise) != 2 or not all(v > 0.0 for v in self.max_pose_noise):
            raise ValueError(f'max_pose_noise must be two numbers > 0, got '
                             f'{self.max_pose_noise!r}')


@dataclass
class Recording:
    """
    Poses and wheel torques of one run, on one time base.

    Attributes
    ----------
    t : numpy.ndarray
        Pose stamps [s], increasing.
    pose : numpy.ndarray
        ``(n, 3)`` measured ``(x, y, phi)`` [m, m, rad], the yaw unwrapped.
    torque_t : numpy.ndarray
        Torque stamps [s], increasing: each torque acts from its stamp to the next.
    torque : numpy.ndarray
        ``(m, 2)`` right and left wheel torques [N m].
    source : dict
        What was read: file, topics, frame, counts.

    """

    t: np.ndarray
    pose: np.ndarray
    torque_t: np.ndarray
    torque: np.ndarray
    source: dict = field(default_factory=dict)


def stamp_seconds(stamp):
    """Return a ``builtin_interfaces/Time`` in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def _ns_seconds(stamp_ns):
    """Return a stamp [ns] in seconds as :func:`stamp_seconds` has it, to the bit."""
    return stamp_ns // 1_000_000_000 + (stamp_ns % 1_000_000_000) * 1e-9


def _topic(namespace, name):
    """Return ``name`` under ``namespace`` (an absolute name stays as it is)."""
    if name.startswith('/'):
        return name
    prefix = namespace.strip('/')
    return f'/{prefix}/{name}' if prefix else f'/{name}'


def is_effort_report(torque_topic):
    """Whether a torque topic is the robot's report of the effort it applies (joint_states)."""
    return torque_topic.rsplit('/', 1)[-1] == 'joint_states'


def torque_timing(torque_topic, torque_time, pose_lags, stamped=True, torque_lags=()):
    """
    Choose how the torques of a bag are timed, and say why.

    A robot's ``joint_states`` effort is stamped when it was measured or applied: its stamp is
    its time. A command (``wheel_torque``) carries the stamp of the pose it was computed from,
    and a robot applies it when it arrives, a latency later: a bag recorded on the robot's host
    has that arrival as its log time. So ``auto`` takes the stamp for a topic named
    ``joint_states`` and the log time for any other, if the poses' log times are on their
    stamps' clock (each at most ``SAME_CLOCK_LAG`` after its stamp, none before); else the stamp.
    A command logged at its stamps (within 1 us: a bag in simulated time, as ``ofc-loop``
    writes in lockstep, where a torque acts from its stamp) keeps them. Unstamped effort
    commands (``Float64MultiArray``) have only the log time: refused (``stamps``) if it is
    not on the poses' clock.

    Parameters
    ----------
    torque_topic : str
        The torque topic's full name.
    torque_time : str
        One of ``TORQUE_TIMES``.
    pose_lags : numpy.ndarray
        The poses' log times minus their stamps [s].
    stamped : bool
        Whether the torque messages carry a stamp.
    torque_lags : numpy.ndarray
        The torques' log times minus their stamps [s].

    Returns
    -------
    tuple of str
        ``('stamp' or 'receive', reason)``.

    """
    if torque_time not in TORQUE_TIMES:
        raise ValueError(f'torque_time must be one of {TORQUE_TIMES}, got {torque_time!r}')
    if not stamped and torque_time == 'stamp':
        raise ValueError(f'{torque_topic} has no stamp: time it by the log time (receive)')
    if torque_time != 'auto':
        return torque_time, 'chosen'
    if stamped and is_effort_report(torque_topic):
        return 'stamp', "auto: the robot's effort, stamped when it was measured or applied"
    if stamped and len(torque_lags) and np.all(np.abs(torque_lags) <= 1e-6):
        return 'stamp', 'auto: a command logged at its stamps (simulated time): the stamps'
    lags = np.asarray(pose_lags, dtype=float)
    logged = (f'poses logged {lags.min():.3g} to {lags.max():.3g} s after their stamps'
              if lags.size else 'no pose')
    if lags.size and 0.0 <= lags.min() and lags.max() <= SAME_CLOCK_LAG:
        what = 'stamped with the pose it came from' if stamped else 'unstamped'
        return 'receive', (f'auto: a command, {what}, acts on arrival; the log times are on '
                           f"the stamps' clock ({logged})")
    if not stamped:
        raise IdentificationError('stamps', f'{torque_topic} has no stamp and the log times '
                                  f"are not on the poses' clock ({logged}, not within "
                                  f'[0, {SAME_CLOCK_LAG:g}] s)')
    return 'stamp', ("auto: a command, but the log times are not on the stamps' clock "
                     f'({logged}, not within [0, {SAME_CLOCK_LAG:g}] s): the stamps')


def read_bag(path, pose_topic='pose', torque_topic=None, namespace='', joints=DEFAULT_JOINTS,
             torque_time='auto', command_joints=None):
    """
    Read poses and wheel torques from a ROS 2 bag (mcap or sqlite3), with ``rosbags``.

    Parameters
    ----------
    path : str or pathlib.Path
        Folder of the bag.
    pose_topic : str
        ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry`` topic; relative names are
        taken under ``namespace``.
    torque_topic : str, optional
        ``sensor_msgs/JointState`` topic with the torques in ``effort``: the controller's
        command (``wheel_torque``) or the robot's measured effort (``joint_states``); or
        ``std_msgs/Float64MultiArray`` effort commands (``effort_controller/commands``). By
        default the first of ``TORQUE_TOPICS`` with messages.
    namespace : str
        The robot's namespace.
    joints : tuple of str
        Names of the right and left wheel joints.
    torque_time : str
        How the torques are timed: ``stamp`` (the header stamp), ``receive`` (the bag's log
        time: when the recorder received it, right for commands in a bag recorded on the
        robot's host) or ``auto`` (:func:`torque_timing`).
    command_joints : tuple of str, optional
        The joints in the order of a ``Float64MultiArray``'s values (ros2_control's
        ``joints``); ``joints`` by default.

    Returns
    -------
    Recording
        The poses (by header stamp) and torques (by the time chosen); ``source`` says which
        time and why, and the lag of the torques' log times behind their stamps.

    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    pose_name = _topic(namespace, pose_topic)
    with Reader(path) as bag:
        types = {c.topic: c.msgtype for c in bag.connections}
        counts = {c.topic: c.msgcount for c in bag.connections}
        if torque_topic is None:
            # The measured effort first: it is what acted, stamped when it acted; the command
            # wheel_torque is stamped with the pose it came from and acts, in real time, from
            # its arrival at the robot (a latency later).
            candidates = [_topic(namespace, n) for n in TORQUE_TOPICS]
            present = [n for n in candidates if counts.get(n, 0) > 0]
            torque_name = present[0] if present else candidates[0]
        else:
            torque_name = _topic(namespace, torque_topic)
        if pose_name not in types or counts.get(pose_name, 0) == 0:
            raise IdentificationError('too_short', f'{path}: no message on the pose topic '
                                      f'{pose_name} (topics: {sorted(types)})')
        if torque_name not in types or counts.get(torque_name, 0) == 0:
            raise IdentificationError('torque_missing', f'{path}: no message on the torque '
                                      f'topic {torque_name} (topics: {sorted(types)})')
        for name, allowed in ((pose_name, ('geometry_msgs/msg/PoseStamped',
                                           'nav_msgs/msg/Odometry')),
                              (torque_name, ('sensor_msgs/msg/JointState', ARRAY_TYPE))):
            if types[name] not in allowed:
                raise ValueError(f'{path}: {name} is {types[name]}, expected one of {allowed}')
        stamped = types[torque_name] != ARRAY_TYPE
        if stamped and command_joints is not None:
            raise ValueError(f'command_joints is for an unstamped effort array; {torque_name} '
                             f'is {types[torque_name]}: its joints are named')
        order = _array_order(joints, command_joints) if not stamped else None
        # Stamped commands go through the robot's rule of which it applies (applied_commands).
        commands = stamped and not is_effort_report(torque_name)
        # Torques as (stamp_ns, log_ns, tau_1, tau_2); an unstamped array's stamp is its log.
        poses, frames, torques, pose_lags = [], set(), [], []
        wanted = [c for c in bag.connections if c.topic in (pose_name, torque_name)]
        for connection, log_ns, raw in bag.messages(connections=wanted):
            message = typestore.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == torque_name:
                if stamped:
                    torques.append((message.header.stamp.sec * 1_000_000_000
                                    + message.header.stamp.nanosec, log_ns,
                                    *_wheel_efforts(message, joints, torque_name)))
                else:
                    torques.append((log_ns, log_ns,
                                    *_array_efforts(message, order, torque_name)))
                continue
            stamp = stamp_seconds(message.header.stamp)
            pose = message.pose.pose if hasattr(message, 'child_frame_id') else message.pose
            frames.add(message.header.frame_id)
            q = pose.orientation
            poses.append((stamp, pose.position.x, pose.position.y,
                          yaw_of_quaternion(q.x, q.y, q.z, q.w)))
            pose_lags.append(log_ns * 1e-9 - stamp)
    dropped = 0
    if commands:
        torques, dropped = applied_commands(torques)
    torque_logs = [log_ns * 1e-9 for _, log_ns, *_ in torques]
    # The seconds of the poses' stamps: a torque at a pose's stamp has that pose's time.
    torques = [(_ns_seconds(stamp_ns), *efforts) for stamp_ns, _, *efforts in torques]
    if len(frames) > 1:
        raise IdentificationError('frames', f'{path}: the poses on {pose_name} are in several '
                                  f'frames {sorted(frames)}')
    torques = np.array(torques, dtype=float)
    receive_lags = np.array(torque_logs) - torques[:, 0]
    timing, reason = torque_timing(torque_name, torque_time, pose_lags, stamped, receive_lags)
    if timing == 'receive':
        torques[:, 0] = torque_logs
    source = {'file': str(path), 'pose_topic': pose_name, 'torque_topic': torque_name,
              'frame': frames.pop(), 'joints': list(joints), 'torque_time': timing,
              'torque_time_reason': reason,
              'commands_dropped': dropped,
              'torque_log_lag_s': {'median': float(np.median(receive_lags)),
                                   'min': float(receive_lags.min()),
                                   'max': float(receive_lags.max())} if stamped else None}
    if not stamped:
        source['command_joints'] = list(joints if command_joints is None else command_joints)
    return recording_from_samples(poses, torques, source)


def applied_commands(commands):
    """
    Return the stamped torque commands that the robot applied, and how many it dropped.

    The rule is the plant's (:func:`ofc_robot.sampled_loop.stale_command`): a non-zero command
    not newer than the newest non-zero one applied (a repeat, or out of order) is dropped; a
    zero is always applied. Its age limit is left out: the robot's ``command_timeout`` is not
    in a bag.

    Parameters
    ----------
    commands : list of (int, int, float, float)
        ``(stamp_ns, log_ns, tau_1, tau_2)`` in the order received (the bag's) [ns, ns, N m].

    Returns
    -------
    tuple
        ``(applied, dropped)``: the commands applied, in that order, and the number dropped.

    """
    applied, newest_ns = [], None
    for command in commands:
        stamp_ns, log_ns, *torque = command
        if stale_command(stamp_ns, torque, newest_ns, log_ns, 0) is None:
            applied.append(command)
            if any(value != 0.0 for value in torque):
                newest_ns = stamp_ns
    return applied, len(commands) - len(applied)


def _array_order(joints, command_joints):
    """Return where the right and left wheels' values are in an effort command array."""
    command_joints = tuple(joints if command_joints is None else command_joints)
    if sorted(command_joints) != sorted(joints) or len(set(command_joints)) != 2:
        raise ValueError(f'command_joints {list(command_joints)} must list the wheel joints '
                         f'{list(joints)} once each')
    return tuple(command_joints.index(joint) for joint in joints)


def _array_efforts(message, order, topic):
    """Return the (right, left) efforts of an effort command array, or refuse."""
    data = list(message.data)
    if len(data) != 2:
        raise IdentificationError('torque_missing', f'a message on {topic} has {len(data)} '
                                  "values, not the two wheels' efforts")
    return tuple(float(data[i]) for i in order)


def _wheel_efforts(message, joints, topic):
    """Return the (right, left) efforts of a JointState by joint name, or refuse."""
    names = list(message.name)
    effort = list(message.effort)
    missing = [j for j in joints if j not in names]
    if missing or len(effort) != len(names):
        raise IdentificationError('torque_missing', f'a message on {topic} lacks the effort of '
                                  f'joint(s) {missing or list(joints)} (names {names}, '
                                  f'{len(effort)} efforts)')
    return tuple(float(effort[names.index(j)]) for j in joints)


def read_trajectory_csv(path):
    """
    Read the pose and torque columns of ofc's ``trajectory.csv`` (``ofc-sim``, ``ofc-loop``).

    The row at ``t`` holds the pose at ``t`` and the torque computed at ``t``, which acts from
    ``t`` to the next row (no computation delay).

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    Recording
        Its poses and torques.

    """
    from ofc_robot.simulation import read_csv

    columns = read_csv(path)
    missing = [n for n in ('t', 'x', 'y', 'phi') if n not in columns]
    if missing:
        raise ValueError(f'{path}: no column(s) {missing}: not a trajectory.csv')
    if 'tau_1' not in columns or 'tau_2' not in columns:
        raise IdentificationError('torque_missing', f'{path}: no tau_1, tau_2 columns')
    t = np.atleast_1d(columns['t'])
    poses = list(zip(t, columns['x'], columns['y'], columns['phi']))
    torques = list(zip(t, columns['tau_1'], columns['tau_2']))
    return recording_from_samples(poses, torques, {
        'file': str(path), 'pose_topic': 'x, y, phi', 'torque_topic': 'tau_1, tau_2',
        'torque_time': 'stamp', 'torque_time_reason': "the row's t, when the torque acts"})


def recording_from_samples(poses, torques, source):
    """
    Check and order samples: stamps increasing, finite, torques covering the poses.

    Parameters
    ----------
    poses : sequence of (t, x, y, yaw)
        Pose samples [s, m, m, rad]; the yaw may be wrapped.
    torques : sequence of (t, tau_1, tau_2)
        Torque samples [s, N m, N m].
    source : dict
        Description of the data, kept in the result.

    Returns
    -------
    Recording
        The poses from the first torque on (the torque before it is unknown).

    """
    where = source.get('file', '<data>')
    poses = np.array(sorted(poses, key=lambda p: p[0]), dtype=float).reshape(-1, 4)
    torques = np.array(sorted(torques, key=lambda p: p[0]), dtype=float).reshape(-1, 3)
    if len(torques) == 0:
        raise IdentificationError('torque_missing', f'{where}: no torque')
    if not np.all(np.isfinite(torques)):
        raise IdentificationError('torque_missing', f'{where}: non-finite torques')
    if not np.all(np.isfinite(poses)):
        raise IdentificationError('stamps', f'{where}: non-finite poses or stamps')
    # A message published again (the plant repeats its pose while it waits for a torque) is
    # the same sample; one stamp with two different values is not.
    poses, torques = _without_repeats(poses), _without_repeats(torques)
    # A torque holds from its stamp to the next one: of two at one stamp (as a float, 0.24 us
    # apart or less at today's epoch), the one before held for no time; the later one acts.
    # (Commands the robot dropped are gone already: read_bag's applied_commands.)
    torques = torques[np.append(np.diff(torques[:, 0]) > 0.0, True)]
    repeated = np.flatnonzero(np.diff(poses[:, 0]) <= 0.0)
    if repeated.size:
        raise IdentificationError('stamps', f'{where}: {repeated.size} pose stamp(s) with '
                                  f'different values, first at '
                                  f'{float(poses[repeated[0], 0])!r} s')
    inside = poses[:, 0] >= torques[0, 0] - 1e-9
    if poses.shape[0] and not inside.any() or poses.shape[0] and \
            torques[-1, 0] < poses[0, 0] - 1.0:
        raise IdentificationError(
            'stamps', f'{where}: the torques, stamped [{torques[0, 0]:.9g}, '
            f'{torques[-1, 0]:.9g}] s, do not cover the poses, stamped [{poses[0, 0]:.9g}, '
            f'{poses[-1, 0]:.9g}] s: not one time base')
    poses = poses[inside]
    source = dict(source, pose_samples=int(inside.sum()), torque_samples=int(len(torques)))
    return Recording(poses[:, 0], np.column_stack([poses[:, 1:3], np.unwrap(poses[:, 3])]),
                     torques[:, 0], torques[:, 1:], source)


def _without_repeats(samples):
    """Drop samples equal in stamp and value to the one before (sorted by stamp)."""
    if len(samples) < 2:
        return samples
    keep = np.concatenate([[True], np.any(samples[1:] != samples[:-1], axis=1)])
    return samples[keep]


def held_torques(recording):
    """
    Return the mean torque over each interval between pose stamps, ``(n - 1, 2)`` [N m].

    Each torque acts from its stamp to the next one. When the torques come as often as the
    poses, on the same stamps (an ``ofc-loop`` bag), this is the torque held over the interval;
    when they come more often (a robot's ``joint_states`` at a higher rate than its poses), the
    time-weighted mean keeps every change, which is exact to first order in the interval.
    Before the first torque stamp the first torque is taken.

    """
    t, stamps, torque = recording.t, recording.torque_t, recording.torque
    # The integral of the piecewise-constant torque from the first stamp, at each pose stamp.
    integral = np.concatenate([np.zeros((1, 2)),
                               np.cumsum(torque[:-1] * np.diff(stamps)[:, None], axis=0)])

    def integral_at(times):
        index = np.clip(np.searchsorted(stamps, times, side='right') - 1, 0, None)
        return integral[index] + torque[index] * (times - stamps[index])[:, None]

    return np.diff(integral_at(t), axis=0) / np.diff(t)[:, None]


def pose_noise(recording):
    """
    Estimate the pose noise from second differences (robust), position [m] and yaw [rad].

    For white noise of standard deviation ``s`` the second difference has ``sqrt(6) s``; a
    smooth motion adds only ``acceleration * dt^2``. The median absolute deviation keeps
    outliers from inflating it.

    """
    second = recording.pose[2:] - 2.0 * recording.pose[1:-1] + recording.pose[:-2]
    scale = 1.4826 / math.sqrt(6.0)
    if len(second) == 0:
        return NOISE_FLOOR
    mad = np.median(np.abs(second - np.median(second, axis=0)), axis=0) * scale
    return (max(float(np.hypot(mad[0], mad[1]) / math.sqrt(2.0)), NOISE_FLOOR[0]),
            max(float(mad[2]), NOISE_FLOOR[1]))


def split_at_gaps(recording):
    """
    Cut a recording where poses are missing: an interval above ``GAP_FACTOR`` median periods.

    A segment of the fit never spans a gap (the torque over it may be known, the motion is
    not checked there); a lost message does not void the rest of a record. Pieces of fewer
    than three poses are dropped.

    Returns
    -------
    list of Recording
        The pieces, each with the gaps of the whole recording in its ``source['gaps']``
        (``[start, end]`` stamps [s]).

    """
    steps = np.diff(recording.t)
    if steps.size == 0:
        return [recording]
    cuts = np.flatnonzero(steps > GAP_FACTOR * float(np.median(steps))) + 1
    if cuts.size == 0:
        return [recording]
    gaps = [[float(recording.t[c - 1]), float(recording.t[c])] for c in cuts]
    pieces = []
    for first, last in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(steps) + 1]])):
        if last - first >= 3:
            pieces.append(Recording(recording.t[first:last], recording.pose[first:last],
                                    recording.torque_t, recording.torque,
                                    dict(recording.source, gaps=gaps,
                                         pose_samples=int(last - first))))
    return pieces


class _Constants:
    """What :func:`ofc_robot.model.plant_derivative` reads, from the model constants."""

    wheel_to_body = RobotModel.wheel_to_body

    def __init__(self, theta, r, b):
        m11, m12, c, d11, d22 = theta
        determinant = m11 * m11 - m12 * m12
        self.params = SimpleNamespace(r=r, b=b, d11=d11, d22=d22)
        self.c = c
        self.n11 = m11 / determinant
        self.n12 = -m12 / determinant


def model_constants(params):
    """Return ``(m11, m12, c, d11, d22)`` of a :class:`RobotParameters`."""
    model = RobotModel(params)
    return np.array([model.m11, model.m12, model.c, params.d11, params.d22])


def physical_parameters(theta, given):
    """
    Return a physical parameter set whose model constants are ``theta`` exactly.

    ``r``, ``b`` and ``HELD_PARAMETERS`` keep the values of ``given``; ``m_c``, ``a`` and
    ``I_c`` solve ``m11 + m12 = r^2 (m_c + 2 m_w) / 2 + I_w``, ``c = r^2 m_c a / (2 b)`` and
    ``m11 - m12 = r^2 I / (2 b^2) + I_w``, ``I = m_c a^2 + 2 m_w b^2 + I_c + 2 I_m``.

    Parameters
    ----------
    theta : sequence of float
        ``(m11, m12, c, d11, d22)``.
    given : RobotParameters
        The values of the known and held parameters.

    Returns
    -------
    RobotParameters
        The physical set (``IdentificationError`` ``physical`` if no positive mass and
        inertia reproduce ``theta`` with the held values).

    """
    m11, m12, c, d11, d22 = (float(v) for v in theta)
    r, b = given.r, given.b
    mass = 2.0 * (m11 + m12 - given.I_w) / r ** 2
    m_c = mass - 2.0 * given.m_w
    if m_c <= 0.0:
        raise IdentificationError('physical', f'm11 + m12 = {m11 + m12:.6g} kg m^2 needs a body '
                                  f'mass m_c = {m_c:.6g} kg <= 0 with m_w = {given.m_w}, '
                                  f'I_w = {given.I_w}')
    a = 2.0 * b * c / (r ** 2 * m_c)
    inertia = 2.0 * b ** 2 * (m11 - m12 - given.I_w) / r ** 2
    I_c = inertia - m_c * a ** 2 - 2.0 * given.m_w * b ** 2 - 2.0 * given.I_m
    if I_c <= 0.0:
        raise IdentificationError('physical', f'm11 - m12 = {m11 - m12:.6g} kg m^2 needs a body '
                                  f'inertia I_c = {I_c:.6g} kg m^2 <= 0 with the held '
                                  f'parameters {[getattr(given, n) for n in HELD_PARAMETERS]}')
    values = {name: getattr(given, name) for name in ('r', 'b') + HELD_PARAMETERS}
    return RobotParameters(m_c=m_c, a=a, I_c=I_c, d11=d11, d22=d22, **values)


class _Segments:
    """The shooting segments of every recording, padded to one length for vectorization."""

    def __init__(self, recordings, segment):
        starts, steps, taus, poses, masks, times = [], [], [], [], [], []
        lengths = []
        for recording in recordings:
            period = float(np.median(np.diff(recording.t)))
            length = max(2, int(round(segment / period)))
            lengths.append(length)
        self.length = max(lengths)
        for recording in recordings:
            tau = held_torques(recording)
            n = len(recording.t)
            for start in range(0, n - 1, self.length):
                stop = min(start + self.length, n)
                if stop - start < 2:
                    continue
                pad = self.length - (stop - start)
                h = np.diff(recording.t[start:stop])
                steps.append(np.concatenate([h, np.zeros(pad)]))
                taus.append(np.concatenate([tau[start:stop - 1], np.zeros((pad, 2))]))
                poses.append(np.concatenate([recording.pose[start:stop],
                                             np.repeat(recording.pose[stop - 1:stop], pad, 0)]))
                masks.append(np.concatenate([np.ones(stop - start), np.zeros(pad)]))
                times.append(np.concatenate([recording.t[start:stop],
                                             np.full(pad, recording.t[stop - 1])]))
                starts.append(recording)
        self.count = len(steps)
        self.h = np.array(steps).T  # (length - 1, S)
        self.tau = np.array(taus).transpose(1, 2, 0)  # (length - 1, 2, S)
        self.pose = np.array(poses).transpose(1, 2, 0)  # (length, 3, S)
        self.mask = np.array(masks).T.astype(bool)  # (length, S)
        self.t = np.array(times).T


def simulate_segments(theta, states, segments, r, b, max_substep):
    """
    Simulate model (1) over every segment from its initial state under the held torques.

    Parameters
    ----------
    theta : sequence of float
        ``(m11, m12, c, d11, d22)``.
    states : numpy.ndarray
        ``(S, 5)`` initial states ``(x, y, phi, omega_1, omega_2)``.
    segments : _Segments
        The data.
    r, b : float
        Wheel radius and half track [m].
    max_substep : float
        Largest RK4 substep [s].

    Returns
    -------
    numpy.ndarray
        ``(length, 5, S)`` states at the segments' pose stamps.

    """
    model = _Constants(theta, r, b)
    state = tuple(states[:, i] for i in range(5))
    count = max(1, int(math.ceil(float(segments.h.max()) / max_substep - 1e-9)))
    out = [np.array(state)]
    for k in range(segments.h.shape[0]):
        state = rk4_substeps(model, state, segments.tau[k, 0], segments.tau[k, 1],
                             segments.h[k] / count, count, xp=np)
        out.append(np.array(state))
    return np.array(out)


@dataclass
class Identification:
    """
    The result of :func:`identify`.

    Attributes
    ----------
    theta : numpy.ndarray
        Identified ``(m11, m12, c, d11, d22)``.
    covariance : numpy.ndarray
        Their 5x5 covariance: residual variance times ``(J^T J)^-1`` at the solution.
    given : RobotParameters
        The parameters given (``r``, ``b``, the held ones, the start of the fit).
    physical : RobotParameters
        A physical set that reproduces ``theta`` exactly (see :func:`physical_parameters`).
    singular_values : numpy.ndarray
        Singular values of the Jacobian of the weighted residuals with respect to the relative
        model constants, the segments' states eliminated.
    weakest_direction : numpy.ndarray
        The right singular vector of the smallest one.
    noise : tuple of float
        Pose noise estimated from the data (position [m], yaw [rad]).
    residual_rms : dict
        RMS of the fit residuals: ``x``, ``y`` [m], ``phi`` [rad].
    residual_variance : float
        Of the weighted residuals (1 if the noise estimate is exact).
    data : list of dict
        What was used from each recording: file, topics, time span, samples.
    prediction : dict
        Measured and predicted poses over the segments, for the plot.
    optimizer : dict
        Status, iterations, cost of :func:`scipy.optimize.least_squares`.

    """

    theta: np.ndarray
    covariance: np.ndarray
    given: RobotParameters
    physical: RobotParameters
    singular_values: np.ndarray
    weakest_direction: np.ndarray
    noise: tuple
    residual_rms: dict
    residual_variance: float
    data: list
    prediction: dict
    optimizer: dict

    @property
    def standard_errors(self):
        """Return the standard errors of ``theta``: the roots of the covariance's diagonal."""
        return np.sqrt(np.diag(self.covariance))

    def derived(self):
        """
        Return the identifiable combinations with their standard errors.

        Returns
        -------
        dict
            Name to ``(value, standard error, unit)``: ``d11 - d22`` and the three physical
            combinations that ``m11``, ``m12`` and ``c`` fix.

        """
        r, b = self.given.r, self.given.b
        gradients = {
            'd11 - d22': (np.array([0, 0, 0, 1.0, -1.0]), 'N m s'),
            'r^2 m / 2 + I_w': (np.array([1.0, 1.0, 0, 0, 0]), 'kg m^2'),
            'r^2 I / (2 b^2) + I_w': (np.array([1.0, -1.0, 0, 0, 0]), 'kg m^2'),
            'm_c a': (np.array([0, 0, 2.0 * b / r ** 2, 0, 0]), 'kg m'),
        }
        return {name: (float(g @ self.theta), float(math.sqrt(g @ self.covariance @ g)), unit)
                for name, (g, unit) in gradients.items()}


def identify(recordings, given=None, options=None):
    """
    Fit the model constants of (1) to recordings of pose and torque (output error).

    Parameters
    ----------
    recordings : sequence of Recording
        One or more runs of the same robot.
    given : RobotParameters, optional
        ``r`` and ``b`` (known), the parameters held when writing a physical set, and the
        start of the fit; the paper's robot by default.
    options : IdentificationOptions, optional
        Segment length and the limits of refusal.

    Returns
    -------
    Identification
        Estimates, standard errors, residuals.

    """
    given = RobotParameters() if given is None else given
    options = IdentificationOptions() if options is None else options
    recordings = list(recordings)
    if not recordings:
        raise ValueError('no recording given')
    recordings = [piece for recording in recordings for piece in split_at_gaps(recording)]
    duration = sum(float(rec.t[-1] - rec.t[0]) if len(rec.t) else 0.0 for rec in recordings)
    if duration < options.min_duration or not recordings:
        raise IdentificationError('too_short', f'{duration:.6g} s of poses with torque, at '
                                  f'least {options.min_duration:g} s needed')
    noises = np.array([pose_noise(rec) for rec in recordings])
    noise = (float(noises[:, 0].max()), float(noises[:, 1].max()))
    for what, value, limit, unit in (('position', noise[0], options.max_pose_noise[0], 'm'),
                                     ('yaw', noise[1], options.max_pose_noise[1], 'rad')):
        if value > limit:
            raise IdentificationError('noise', f'the {what} noise, estimated at {value:.3g} {unit}'
                                      f' from second differences, exceeds {limit:g} {unit}')
    segments = _Segments(recordings, options.segment)
    theta_0 = model_constants(given)
    # Unit-sized decision variables: m11, m12 and c relative to the given m11 (m12 and c are
    # entries of the same inertia scale and may be near zero), d11 and d22 relative to
    # themselves; positions in mm, wheel speeds in rad/s.
    theta_scale = relative_scale(theta_0)
    state_scale = np.array([1e-3, 1e-3, 1e-3, 1.0, 1.0])
    weights = np.array([1.0 / noise[0], 1.0 / noise[0], 1.0 / noise[1]])
    S, L = segments.count, segments.length
    mask = segments.mask

    def unpack(z):
        theta = theta_0 + theta_scale * z[:5]
        states = z[5:].reshape(S, 5) * state_scale
        return theta, states

    def residuals(z):
        theta, states = unpack(z)
        if theta[0] <= abs(theta[1]) or theta[3] <= 0.0 or theta[4] <= 0.0:
            return np.full(int(mask.sum()) * 3, 1e6)  # outside the physical region
        simulated = simulate_segments(theta, states, segments, given.r, given.b,
                                      options.max_substep)
        error = (simulated[:, 0:3, :] - segments.pose) * weights[None, :, None]
        return error.transpose(2, 0, 1)[mask.T].ravel()  # segment by segment

    initial = np.column_stack([segments.pose[0].T, _initial_wheel_speeds(segments, given)])
    z0 = np.concatenate([np.zeros(5), (initial / state_scale).ravel()])
    sparsity = _sparsity(mask, S)
    # First the segments' states under the given constants (well posed whatever the data);
    # then the excitation there, so that poor data is refused before a long search along
    # directions that it does not determine; then everything.
    start = least_squares(lambda states: residuals(np.concatenate([np.zeros(5), states])),
                          z0[5:], jac_sparsity=sparsity[:, 5:], method='trf', x_scale='jac',
                          max_nfev=20)
    z1 = np.concatenate([np.zeros(5), start.x])
    information = _grouped_jacobian(residuals, z1, mask)
    information = information.T @ information
    # The weights come from the noise estimate: a variance of 1 is the noise alone.
    _check_excitation(information, theta_scale, theta_0, 1.0, options.max_relative_error)
    solution = least_squares(residuals, z1, jac_sparsity=sparsity, method='trf',
                             x_scale='jac', xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200)
    theta, states = unpack(solution.x)
    jacobian = solution.jac.toarray() if hasattr(solution.jac, 'toarray') else solution.jac
    count = solution.fun.size
    dof = count - solution.x.size
    variance = float(solution.fun @ solution.fun / dof) if dof > 0 else float('nan')
    information = jacobian.T @ jacobian
    covariance_z = variance * np.linalg.pinv(information)
    covariance = covariance_z[:5, :5] * np.outer(theta_scale, theta_scale)
    singular, weakest = _check_excitation(information, theta_scale, theta, variance,
                                          options.max_relative_error)
    simulated = simulate_segments(theta, states, segments, given.r, given.b, options.max_substep)
    error = (simulated[:, 0:3, :] - segments.pose).transpose(2, 0, 1)[mask.T]
    rms = {name: float(np.sqrt(np.mean(error[:, i] ** 2)))
           for i, name in enumerate(('x', 'y', 'phi'))}
    prediction = {'t': segments.t.T[mask.T], 'measured': segments.pose.transpose(2, 0, 1)[mask.T],
                  'predicted': simulated[:, 0:3, :].transpose(2, 0, 1)[mask.T],
                  'segment': np.repeat(np.arange(S), L).reshape(S, L)[mask.T]}
    data = [dict(rec.source, t_start=float(rec.t[0]), t_end=float(rec.t[-1]),
                 samples_used=int(len(rec.t))) for rec in recordings]
    physical = physical_parameters(theta, given)
    return Identification(theta, covariance, given, physical, singular, weakest, noise, rms,
                          variance, data, prediction,
                          {'status': int(solution.status), 'message': solution.message,
                           'function_evaluations': int(solution.nfev),
                           'cost': float(solution.cost),
                           'segments': S, 'segment_samples': L,
                           'residuals': int(count), 'decision_variables': int(solution.x.size)})


def _grouped_jacobian(residuals, z, mask, step=1e-6):
    """
    Forward-difference Jacobian of the residuals, the segments' states in five groups.

    A segment's state moves only that segment's residuals, so one component of every
    segment's state is perturbed at once (Curtis, Powell and Reid, 1974), as
    :func:`scipy.optimize.least_squares` does with ``jac_sparsity``: 10 evaluations.

    """
    base = residuals(z)
    jacobian = np.zeros((base.size, z.size))
    count = mask.shape[1]
    # The residuals come segment by segment, three per pose of the segment.
    ends = np.cumsum(3 * mask.sum(axis=0))
    for column in range(5):
        shifted = z.copy()
        shifted[column] += step
        jacobian[:, column] = (residuals(shifted) - base) / step
    for component in range(5):
        columns = 5 + component + 5 * np.arange(count)
        shifted = z.copy()
        shifted[columns] += step
        change = (residuals(shifted) - base) / step
        for s, column in enumerate(columns):
            rows = slice(ends[s] - 3 * int(mask[:, s].sum()), ends[s])
            jacobian[rows, column] = change[rows]
    return jacobian


def _check_excitation(information, theta_scale, theta, variance, limit):
    """
    Refuse data that leave a direction of the relative model constants poorly determined.

    The information matrix of the constants, the segments' states eliminated (a Schur
    complement), is taken relative to ``relative_scale(theta)``; each eigen-direction's
    standard error ``sqrt(variance / eigenvalue)`` must be at most ``limit``.

    Returns
    -------
    tuple
        The singular values (descending) and the weakest direction.

    """
    relative = theta_scale / relative_scale(theta)
    a_block, b_block = information[:5, :5], information[:5, 5:]
    c_block = information[5:, 5:]
    reduced = a_block - b_block @ np.linalg.solve(c_block, b_block.T)
    reduced = reduced / np.outer(relative, relative)
    eigenvalues, vectors = np.linalg.eigh(0.5 * (reduced + reduced.T))
    singular = np.sqrt(np.clip(eigenvalues, 0.0, None))[::-1]
    with np.errstate(divide='ignore'):
        direction_errors = math.sqrt(variance) / np.sqrt(np.clip(eigenvalues, 0.0, None))
    failing = ~(direction_errors <= limit)
    if failing.any():
        raise IdentificationError('excitation', _excitation_text(
            singular, vectors[:, failing], direction_errors[failing], limit))
    return singular, vectors[:, 0]


def relative_scale(theta):
    """Return the scale of each model constant: ``m11`` for ``m11, m12, c``; ``d11``, ``d22``."""
    theta = np.asarray(theta, dtype=float)
    return np.array([abs(theta[0])] * 3 + [abs(theta[3]), abs(theta[4])])


def _excitation_text(singular, directions, errors, limit):
    """Say which model constants the data leave undetermined, from the failing directions."""
    # A constant is unobservable if the poorly determined subspace holds a good part of it.
    share = np.sqrt(np.sum(directions ** 2, axis=1))
    names = [MODEL_CONSTANTS[i] for i in np.argsort(-share) if share[i] > 0.5]
    weakest = directions[:, 0]
    text = ' '.join(f'{weakest[i]:+.3f} {MODEL_CONSTANTS[i]}'
                    for i in np.argsort(-np.abs(weakest)) if abs(weakest[i]) > 0.05)
    return (f'not exciting enough: {", ".join(names) or "a combination"} unobservable; '
            f'{len(errors)} of the 5 singular values of the scaled Jacobian (largest '
            f'{singular[0]:.3g}) are too small, the smallest {singular[-1]:.3g} along [{text}] '
            f'(changes relative to m11 for m11, m12, c), a relative standard error of '
            f'{errors[0]:.3g} > {limit:g}: drive, turn and accelerate both wheels '
            '(config/identify.yaml)')


def _initial_wheel_speeds(segments, given):
    """Wheel speeds at each segment's start from a line fit of its first poses (a start only)."""
    count = min(segments.length, 10)
    t = segments.t[:count] - segments.t[0]
    pose = segments.pose[:count]
    speeds = np.zeros((segments.count, 2))
    for s in range(segments.count):
        if np.ptp(t[:, s]) <= 0.0:
            continue
        slope = np.polyfit(t[:, s], pose[:, :, s], 1)[0]
        phi = pose[0, 2, s]
        v = slope[0] * math.cos(phi) + slope[1] * math.sin(phi)
        w = slope[2]
        speeds[s] = ((v + given.b * w) / given.r, (v - given.b * w) / given.r)
    return speeds


def _sparsity(mask, count):
    """Which residuals each decision variable moves: the constants all, a state its segment's."""
    rows = int(mask.sum()) * 3
    pattern = lil_matrix((rows, 5 + 5 * count), dtype=int)
    pattern[:, :5] = 1
    segment_of_row = np.repeat(np.nonzero(mask.T)[0], 3)
    for s in range(count):
        where = np.flatnonzero(segment_of_row == s)
        if where.size:
            pattern[where[0]:where[-1] + 1, 5 + 5 * s:10 + 5 * s] = 1
    return pattern
