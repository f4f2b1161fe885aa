"""
Reference node: publishes the virtual robot (2) of a profile as a trajectory preview.

Every ``publish_period`` (real time), or whenever the simulated clock nears the end of what
was sent (lockstep), it publishes on ``reference_trajectory`` the points of the next
``horizon`` seconds on the grid of ``rate_hz``, latched. The message format is in
:mod:`ofc_nodes.reference_message`.

Profiles (``profile.type``): ``tanh_stop`` (``speed``, ``t_s``: Section V, first simulation),
``line`` (``speed``), ``circle`` (``speed``, ``radius``), ``spin`` (``yaw_rate``: Section V,
second simulation), ``parking`` (hold ``initial_pose``), ``figure_eight`` (``speed``,
``period``), ``expression`` (``v_d`` and ``w_d``: formulas in ``t``, differentiated
symbolically) and ``goals`` (hold ``initial_pose``, then plan to each goal and path, scheduled
in ``profile.goals`` / ``profile.path`` or received at run time: :mod:`ofc_robot.planning`).

Goals (``profile.type: goals``): a ``geometry_msgs/PoseStamped`` on ``goal_pose`` (the QoS of
RViz's "2D Goal Pose" tool: reliable, volatile, depth 5; its stamp, system time even under sim
time, is not used), a ``nav_msgs/Path`` on ``path`` (followed, ending at rest on its last
pose), both in ``odom_frame``, and ``~/cancel`` (``std_srvs/Trigger``: a smooth stop within
the limits). Each replans from the reference's own state at the first preview point after
now, so that nothing the controller may already have used changes, and ``v_d``, ``v_d_dot``
and ``w_d`` are continuous at the switch. A refused request (not finite, wrong frame, too far,
no plan within the limits and the torque limit) keeps the current plan. ``goal_status``
(``std_msgs/String``, JSON, latched) and /diagnostics say what became of each request;
``planned_path`` (``nav_msgs/Path``, latched) shows the plan, ``reference_pose``
(``geometry_msgs/PoseStamped``) the virtual robot. With ``recovery.enabled`` the node watches
``pose`` and, at rest on the goal, replans from a displaced robot back to it (as a goal: in
the worker thread in real time, ``replan_lead`` after the push).

The time origin (``start_mode``): t = 0 lies at the stamp of the pose from which the controller
can drive, which it announces latched on ``tracking_start`` (``std_msgs/Header``;
``controller``, the default), at the stamp of the first valid pose on ``pose``
(``first_pose``), at ``start_time`` (``start_time``), or at the moment the ``~/start`` service
(``std_srvs/Trigger``) is called (``service``); always to the microsecond below. Until then the
node publishes nothing. ``~/reset`` (``std_srvs/Trigger``) publishes an empty preview, which
clears the controllers' points, and waits for a new start (not with ``controller``: the
controller announces once). In lockstep ``controller`` and ``first_pose`` are the plant's
t = 0 (its first pose is stamped 0), without subscribing to anything.
"""

from concurrent.futures import ThreadPoolExecutor
import copy
from dataclasses import dataclass, fields, replace
import json
import math
import os
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from ofc_nodes.diagnostics import NodeDiagnostics
from ofc_nodes.lifecycle import ManagedNode
from ofc_nodes.messages import (accept_pose, decode_or_reject, ns_to_stamp, yaw_of_quaternion,
                                yaw_to_quaternion)
from ofc_nodes.node_checks import node_reference_conditions
from ofc_nodes.parameters import (node_specs, pose_limits, read_values, require_choice,
                                  robot_parameters)
from ofc_nodes.qos import (create_publisher, create_subscription, latched_qos, START_QOS,
                           STOP_QOS, stream_subscription_qos)
from ofc_nodes.reference_message import to_payload
from ofc_nodes.safety import PoseGuard, PoseLimits
from ofc_nodes.spinning import spin_node
from ofc_nodes.topics import (GOAL_STATUS_TOPIC, GOAL_TOPIC, PATH_TOPIC, PLANNED_PATH_TOPIC,
                              POSE_TOPIC, REFERENCE_POSE_TOPIC, REFERENCE_TOPIC,
                              TRACKING_START_TOPIC)
from ofc_nodes.wire import decode_pose
from ofc_robot.controller import ControllerGains
from ofc_robot.model import require_finite_vector, require_positive, RobotModel
from ofc_robot.parameters import CLOCK_MODES, INIT_MODES, START_MODES
from ofc_robot.planning import PlanningLimits, RecoverySettings, ScheduledProfile
from ofc_robot.reference import PROFILE_FIELDS, PROFILE_TYPES
from ofc_robot.scenario import make_reference, nested_parameters
from ofc_robot.simulation import period_ns
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

# RViz's "2D Goal Pose" tool publishes with rclcpp::QoS(5): reliable, volatile, depth 5
# (rviz_default_plugins/tools/goal_pose/goal_tool.cpp); a Nav2 planner's path likewise.
GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Spacing of the points of planned_path [s].
PLANNED_PATH_STEP = 0.1


def reference_specs():
    """Return the parameters of the reference node."""
    return node_specs('reference')


@dataclass(frozen=True)
class ReferenceConfig:
    """Validated configuration of the reference node."""

    robot: object
    reference_arguments: tuple
    reference_key: str
    step_ns: int
    preview_ns: int
    horizon_ns: int
    publish_period: float
    clock_mode: str
    start_mode: str
    start_at_first_pose: bool
    start_time: float
    frame_id: str
    kind: str
    recovery: RecoverySettings
    recovery_confirmations: int
    pose_limits: PoseLimits
    resume: bool
    record_file: str
    replan_lead_ns: int

    @property
    def lockstep(self):
        """Whether the previews follow the plant's simulated clock."""
        return self.clock_mode == 'lockstep'

    @property
    def planned(self):
        """Whether the reference is a planned timeline that takes goals (``type: goals``)."""
        return self.kind == 'goals'

    @property
    def profile(self):
        """Return the velocity profile, for the checks of the paper's conditions."""
        if hasattr(self.robot, 'profile'):
            return self.robot.profile
        # A timeline of its own: checking the schedule applies its requests, which must not
        # be in the node's timeline before their times (a goal received now would then be
        # refused as earlier than the last request).
        return ScheduledProfile(make_reference(*self.reference_arguments))


def build_config(values):
    """Build the reference configuration; raises ``ValueError`` naming the bad parameter."""
    kind = require_choice('profile.type', values['profile.type'], PROFILE_TYPES)
    # An unset field (None) takes its type's default from the schema, in the library.
    spec = {'type': kind, **nested_parameters({
        name: values[f'profile.{name}'] for name in PROFILE_FIELDS[kind]
        if values[f'profile.{name}'] is not None})}
    initial_pose = require_finite_vector('initial_pose', values['initial_pose'], 3)
    planning = PlanningLimits(**{item.name: values[f'planning.{item.name}']
                                 for item in fields(PlanningLimits)})
    recovery = RecoverySettings(**{item.name: values[f'recovery.{item.name}']
                                   for item in fields(RecoverySettings)})
    if planning.torque_limit >= values['torque_limit']:
        raise ValueError(f'planning.torque_limit {planning.torque_limit:g} N m must be below '
                         f'torque_limit {values["torque_limit"]:g} N m: a plan that needs all '
                         'the torque leaves none to correct errors')
    robot_values = robot_parameters(values)
    # The law's gains are the controller's (its own section): the planner checks each plan's
    # k bound on the schema's defaults, and the controller its own v_d_max.
    arguments = (spec, initial_pose, planning, ControllerGains(), RobotModel(robot_values),
                 recovery)
    robot = make_reference(*arguments)
    reference_key = json.dumps([spec, list(initial_pose), str(planning), str(recovery),
                                str(robot_values)], sort_keys=True, default=list)
    step_ns = period_ns(values['rate_hz'])
    horizon_ns = int(round(require_positive('horizon', values['horizon']) * 1e9))
    preview_ns = max(int(round(values['preview_step'] * 1e9)) or step_ns // 2, step_ns // 2)
    horizon_ns = max(horizon_ns, 2 * step_ns)
    publish_period = require_positive('publish_period', values['publish_period'])
    clock_mode = require_choice('clock_mode', values['clock_mode'], CLOCK_MODES)
    # In real time a preview's points run from the grid point at or before now - horizon / 2
    # for horizon // preview_step + 2 points (_publish_from_now): past now by as little as
    # horizon // preview_step points less half the horizon. The next comes publish_period on.
    ahead_ns = horizon_ns // preview_ns * preview_ns - horizon_ns // 2
    if clock_mode == 'realtime' and ahead_ns <= publish_period * 1e9:
        raise ValueError(f'horizon {values["horizon"]:g} s: a preview reaches as little as '
                         f'{ahead_ns / 1e9:g} s past now (half the horizon, less a preview '
                         f'point), not past the next one, publish_period {publish_period:g} s '
                         'later; the controller would run out of points every period. Give '
                         f'horizon more than {2 * (publish_period + preview_ns / 1e9):g} s, or '
                         'a shorter publish_period')
    replan_lead_ns = int(round(values['replan_lead'] * 1e9))
    if clock_mode == 'realtime' and (kind == 'goals' or recovery.enabled) and \
            replan_lead_ns == 0:
        raise ValueError('replan_lead 0 in real time would plan each goal, path, cancel and '
                         "recovery on the executor's thread (0.2-0.6 s, docs/planning.md) and "
                         'then replace points the controller has already used: give it more '
                         'than a plan takes (1 s by default)')
    start_mode = require_choice('start_mode', values['start_mode'], START_MODES)
    if (start_mode == 'start_time') != (values['start_time'] >= 0.0):
        raise ValueError(f'start_time {values["start_time"]:g} needs start_mode start_time, and '
                         f'start_mode start_time a start_time >= 0 (start_mode is '
                         f'{start_mode!r})')
    start_at_first_pose = require_choice('initial_pose_mode', values['initial_pose_mode'],
                                         INIT_MODES) == 'first_pose'
    if start_at_first_pose and (start_mode != 'first_pose'
                                or values['clock_mode'] == 'lockstep'):
        raise ValueError('initial_pose_mode first_pose needs start_mode first_pose in real '
                         f'time (start_mode is {start_mode!r}, clock_mode '
                         f'{values["clock_mode"]!r})')
    return ReferenceConfig(
        robot=robot, reference_arguments=arguments, reference_key=reference_key,
        step_ns=step_ns, preview_ns=preview_ns, horizon_ns=horizon_ns,
        publish_period=publish_period, clock_mode=clock_mode,
        start_mode=start_mode, start_at_first_pose=start_at_first_pose,
        start_time=values['start_time'], frame_id=values['odom_frame'],
        kind=kind, recovery=recovery,
        recovery_confirmations=int(values['recovery.confirmations']),
        pose_limits=pose_limits(values), resume=values['resume.enabled'],
        record_file=values['resume.file'],
        replan_lead_ns=replan_lead_ns)


# What _request returns while a request is planned in the background (real time).
PLANNING = object()


def _is_set(value):
    """Return whether a parameter read by ``read_values`` is set (an unset array is empty)."""
    return value is not None and not (hasattr(value, '__len__') and not isinstance(value, str)
                                      and len(value) == 0)


def _pose_distance(pose, sample):
    """Return ``|(dx, dy, dyaw)|`` of a measured pose from a reference sample, yaw wrapped."""
    return math.hypot(pose[0] - sample.x_d, pose[1] - sample.y_d,
                      math.remainder(pose[2] - sample.phi_d, 2.0 * math.pi))


def apply_request(reference, t, kind, target):
    """
    Apply a request to a planned reference at its time, after the scheduled ones due by then.

    Parameters
    ----------
    reference : ofc_robot.planning.ScheduledReference
        The reference.
    t : float
        When it applies [s of reference time].
    kind : str
        ``goal``, ``path``, ``cancel`` or ``recovery`` (a measured pose).
    target : object
        The goal, the path's points, None, or the measured pose.

    Returns
    -------
    ofc_robot.planning.PlanOutcome or None
        What became of it (None: a recovery that was not needed).

    """
    reference.sample(t)
    if kind == 'recovery':
        return reference.observe(t, target)
    timeline = reference.timeline
    if kind == 'goal':
        return timeline.goal(t, target)
    if kind == 'path':
        return timeline.follow(t, target)
    return timeline.cancel(t)


def load_planner(config):
    """
    Load the splines of a plan's timing now if the reference plans (``type: goals``).

    ``ofc_robot.planning`` imports ``scipy.interpolate`` only when it times a plan, so that
    the nodes that never plan start 0.6 s sooner; a reference that takes goals loads it when
    configured, not at its first goal, which it would hold up (and its previews) as long.
    """
    if config.planned:
        import scipy.interpolate  # noqa: F401


class ReferenceNode(ManagedNode):
    """
    The virtual robot (2) as a ROS node, managed (:mod:`ofc_nodes.lifecycle`).

    Deactivated and activated again, it keeps its t = 0 and its plan, and publishes from the
    time now: replaying the profile from t = 0 would drive the robot back to where it started.
    Cleanup ends the run as a clean exit does: t = 0 forgotten, the record of the plan kept
    (configured and activated again, it decides on it as a restarted node does).
    """

    def __init__(self, args=None, **kwargs):
        super().__init__('reference', args, **kwargs)

    def configure_node(self):
        """Validate the parameters; create the publishers, the diagnostics, the planner."""
        self.start_ns = None  # t = 0 [ns on the node's clock]; None until started
        if not hasattr(self, 'config'):
            # The first configuration checks every set parameter, later ones only the changed:
            # a change of profile.type at run time leaves the old type's fields set.
            self.config = None
        self.config = self.configure_parameters(reference_specs(), self._build_config,
                                                self._apply_config)
        config = self.config
        load_planner(config)
        self.announced_ns = None  # the controller's tracking_start [ns], once read
        self.sent_until_ns = None
        self.status_sent = None
        self.publisher = create_publisher(self, MultiDOFJointTrajectory, REFERENCE_TOPIC,
                                          latched_qos(config.clock_mode))
        self.diagnostics = NodeDiagnostics(self, ())
        self.diagnostics.values['previews sent'] = 0
        self.pose_publisher = create_publisher(self, PoseStamped, REFERENCE_POSE_TOPIC,
                                               QoSProfile(depth=5))
        if config.planned:
            # Latched, so that a late subscriber (RViz, a script) gets the current plan.
            self.status_publisher = create_publisher(self, String, GOAL_STATUS_TOPIC, STOP_QOS)
            self.path_publisher = create_publisher(self, Path, PLANNED_PATH_TOPIC, STOP_QOS)
        self._report_conditions()
        # Real time: goals, paths and cancels are planned on a copy of the reference in this
        # thread, while the executor's thread goes on publishing the current plan.
        self.planner = self._start_planner()
        # Whichever planner runs then (_drop_pending replaces it).
        self.own(self, lambda node: node.planner.shutdown(wait=False, cancel_futures=True))
        self.abandoned = None  # the dropped plan that an old planner's thread still computes
        self.queued_behind = None  # a dropped plan that the planner's own thread computes
        self.pending_behind = False  # whether the plan being computed was queued behind it
        self.pending = None  # (future, copy, t, kind, target) of the plan being computed
        self.requests = []  # the accepted requests, (t, kind, target), for the record
        self.guard = PoseGuard(config.pose_limits)
        self.displaced_poses = 0  # consecutive poses that call for a recovery
        self.record_path = self._record_path()
        # The record of a plan that ran before (a respawn, a restart): decided on at the
        # first valid pose (_resume), or at once if it is the new plan itself.
        self.pending_record = self._read_record() if config.resume else None
        self.agree_until_ns = None
        self.own(self, ReferenceNode._end_run)
        self.diagnostics.set_state('inactive: no previews')

    def activate_node(self):
        """Start the services, the timers and, by ``start_mode``, the wait for t = 0."""
        config = self.config
        self.sent_until_ns = None
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/reset', self._on_reset)
        # With any profile: a goal sent to a reference that cannot plan is refused with the
        # reason (log, /diagnostics), not lost on a topic nobody reads.
        create_subscription(self, PoseStamped, GOAL_TOPIC, self._on_goal, GOAL_QOS)
        create_subscription(self, Path, PATH_TOPIC, self._on_path, GOAL_QOS)
        self.create_service(Trigger, '~/cancel', self._on_cancel)
        if config.lockstep and not self.get_parameter('use_sim_time').value:
            self.get_logger().warn('lockstep without use_sim_time: the previews follow the '
                                   'wall clock, not the plant')
        if config.lockstep:
            # Steady polling of the simulated clock: it publishes as soon as the loop nears
            # the end of the last preview, however fast the loop runs.
            self.create_timer(0.005, self._lockstep_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.preview_timer = self.create_timer(config.publish_period,
                                                   self._publish_from_now)
        if (config.planned or config.recovery.enabled) and not config.lockstep:
            self.create_timer(0.05, self._take_plan,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.start_ns is not None:
            self.get_logger().info(f'active again: t = 0 still at {self.start_ns / 1e9:.6f} s')
            self._publish_from_now()
        else:
            self._start_or_wait()
        self.pose_subscription = None
        if config.start_mode == 'controller' and not config.lockstep:
            create_subscription(self, Header, TRACKING_START_TOPIC, self._on_tracking_start,
                                START_QOS)
        if (config.start_mode == 'first_pose' and not config.lockstep) or \
                config.recovery.enabled or self.pending_record is not None:
            self.pose_subscription = create_subscription(
                self, PoseStamped, POSE_TOPIC, self._on_pose,
                stream_subscription_qos(config.clock_mode), raw=True)
        if self.start_ns is None:
            self.diagnostics.set_state(f'waiting for the start ({config.start_mode})')
        self.get_logger().info(f'reference ready: {config.kind}, start_mode {config.start_mode}'
                               + ('' if self.start_ns is None else
                                  f', t = 0 at {self.start_ns / 1e9:.6f} s'))

    def _start_or_wait(self):
        """
        Start as ``start_mode`` says, or wait for the first valid pose to decide on a record.

        Where t = 0 is known now and is the record's, both plans agree up to the record's
        first request: it starts now and sends points up to there until the decision.
        """
        record = self.pending_record
        start_ns = self._configured_start_ns()
        if record is None:
            self._start_as_configured()
        elif start_ns is not None and start_ns == record['start_ns']:
            if record['requests']:
                self.agree_until_ns = int(round(min(t for t, _, _ in record['requests']) * 1e9))
            else:
                self.pending_record = None  # the new plan itself
            self._start_as_configured(keep_record=self.pending_record is not None)

    def _end_run(self):
        """Cleanup, shutdown: t = 0 forgotten; the record stays, for a start again."""
        self.start_ns = None

    def _configured_start_ns(self, pose_stamp_ns=None):
        """Return t = 0 as start_mode sets it [ns], or None while it needs a pose or ~/start."""
        config = self.config
        if config.start_mode == 'start_time':
            # t = 0 lies on a whole microsecond, so that it survives a trip through a double
            # in seconds: a restarted node given the same start_time finds the same instant.
            return int(round(config.start_time * 1e6)) * 1000
        if config.start_mode in ('controller', 'first_pose') and config.lockstep:
            return 0
        if config.start_mode == 'controller' and self.announced_ns is not None:
            return self.announced_ns // 1000 * 1000
        if config.start_mode == 'first_pose' and pose_stamp_ns is not None:
            return pose_stamp_ns // 1000 * 1000
        return None

    def _start_as_configured(self, pose_stamp_ns=None, keep_record=False, pose=None):
        start_ns = self._configured_start_ns(pose_stamp_ns)
        if start_ns is not None:
            if self.config.start_at_first_pose and pose is not None:
                self._start_at(pose)
            why = {'start_time': 'start_time', 'service': '~/start',
                   'controller': "the controller's tracking_start"}.get(
                self.config.start_mode, "the plant's first pose" if self.config.lockstep
                else 'the first valid pose')
            self._start(start_ns, why, keep_record=keep_record)

    def _start_at(self, pose):
        """Make ``pose`` the virtual robot's pose at t = 0 (initial_pose_mode first_pose)."""
        arguments = self.config.reference_arguments
        arguments = (arguments[0], tuple(float(value) for value in pose)) + arguments[2:]
        self.config = replace(self.config, robot=make_reference(*arguments),
                              reference_arguments=arguments)

    def _start(self, start_ns, why, requests=(), keep_record=False):
        self.start_ns = start_ns
        self.sent_until_ns = None
        self.requests = list(requests)
        if not keep_record:
            self._write_record()
        self.get_logger().info(f'started: t = 0 at {start_ns / 1e9:.6f} s ({why})')
        if not self.config.lockstep:
            # From t = 0, whatever the time now: the pose that started it needs its point.
            self._publish_from_now(from_zero=True)

    def _on_tracking_start(self, header):
        """Start (start_mode controller) at the pose from which the controller can drive."""
        if self.announced_ns is None:
            self.announced_ns = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
        # With a record to decide on, the first pose decides (and then starts from here).
        if self.start_ns is None and self.pending_record is None:
            self._start_as_configured()

    def _on_pose(self, data):
        """first_pose: start at the stamp of the first valid pose; recovery: watch the robot."""
        message = decode_or_reject(decode_pose, data, self.diagnostics)
        if message is None:
            return
        # In lockstep the plant's first pose is stamped 0; a robot's pose needs a stamp.
        if message.stamp_ns < 0 or (message.stamp_ns == 0 and not self.config.lockstep):
            self.diagnostics.reject('pose without a stamp')
            return
        # The controller's and the observer's checks (jumps, yaw rate, stamps): an outlier
        # neither starts the reference nor moves it.
        pose = accept_pose(message, self.guard, self.diagnostics,
                           lambda: self.get_clock().now().nanoseconds, self.config.frame_id)
        if pose is None:
            return
        if self.pending_record is not None:
            self._resume(message.stamp_ns, pose)
            return
        if self.start_ns is None:
            if self.config.start_mode == 'first_pose':
                self._start_as_configured(message.stamp_ns, pose=pose)
            return
        if self.config.recovery.enabled:
            self._recover(pose)

    # -- the record of the running plan, for a restart ------------------------------------

    def _record_path(self):
        if self.config.record_file:
            return self.config.record_file
        home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
        name = self.get_fully_qualified_name().strip('/').replace('/', '_')
        return os.path.join(home, 'ofc', f"{name}.{os.environ.get('ROS_DOMAIN_ID', '0')}.json")

    def _read_record(self):
        """Return the record of a reference that died with this configuration, or None."""
        try:
            with open(self.record_path) as stream:
                record = json.load(stream)
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as error:
            self.get_logger().warn(f'record {self.record_path} unreadable, ignored: {error}')
            return None
        try:
            if record.get('key') != self.config.reference_key \
                    or record.get('clock_mode') != self.config.clock_mode:
                self.get_logger().info(f'record {self.record_path} is of another '
                                       'configuration: starting anew')
                return None
            record['start_ns'] = int(record['start_ns'])
            record['requests'] = [(float(t), kind, target)
                                  for t, kind, target in record['requests']]
        except (AttributeError, KeyError, TypeError, ValueError) as error:
            self.get_logger().warn(f'record {self.record_path} unusable ({error!r}): starting '
                                   'anew')
            return None
        # A normal start too (an earlier run in this domain left it): INFO, not WARN.
        self.get_logger().info(f'the record of a plan that ran before ({self.record_path}): '
                               'resumed at the first valid pose if the robot lies nearer it '
                               'than a new start')
        return record

    def _resume(self, stamp_ns, pose):
        """
        Resume the record's plan if the robot lies strictly nearer it than a new start.

        Nearer in ``(x, y, yaw)`` as err_norm weighs them, the record's reference at the pose's
        time against a new start's at its t = 0 (where it is already started, at the pose's
        time): a tie (the robot at the start of both) starts anew.
        """
        record, self.pending_record = self.pending_record, None
        if self.config.start_at_first_pose:
            # A new start holds where the robot is: no plan can lie nearer.
            self.get_logger().info('the record not resumed: initial_pose_mode first_pose '
                                   'starts anew at the robot')
            self._start_as_configured(stamp_ns, pose=pose)
            return
        start_ns, requests = record['start_ns'], record['requests']
        resumed = make_reference(*self.config.reference_arguments)
        try:
            for t, kind, target in requests:
                apply_request(resumed, t, kind, target)
        except (TypeError, ValueError) as error:
            self.get_logger().warn(f'record unusable ({error!r}): starting anew')
            resumed = None
        fresh_ns = self.start_ns if self.start_ns is not None else \
            self._configured_start_ns(stamp_ns)
        fresh_t = max(stamp_ns - fresh_ns, 0) / 1e9 if fresh_ns is not None else 0.0
        distance_fresh = _pose_distance(pose, self.config.robot.sample(fresh_t))
        distance = math.inf
        if resumed is not None and stamp_ns >= start_ns:
            distance = _pose_distance(pose, resumed.sample((stamp_ns - start_ns) / 1e9))
        self.agree_until_ns = None
        if self.pose_subscription is not None and self.config.lockstep and \
                not self.config.recovery.enabled:
            # Lockstep read the poses only for this: no load on the plant's stream after it.
            self.destroy_subscription(self.pose_subscription)
            self.pose_subscription = None
        if distance < distance_fresh:
            self.config = replace(self.config, robot=resumed)
            self.get_logger().warn(
                f'resumed the plan of the reference that ran before (t = 0 at '
                f'{start_ns / 1e9:.6f} s, {len(requests)} request(s)): the robot is '
                f'{distance:.3g} from it, {distance_fresh:.3g} from a new start')
            self._start(start_ns, 'resumed from the record', requests)
            return
        self.get_logger().info(f'the record not resumed: the robot is {distance_fresh:.3g} '
                               "from a new start, no farther than from the record's plan")
        if self.start_ns is None:
            self._start_as_configured(stamp_ns, pose=pose)
        else:
            self._write_record()
            self._publish_from_now()

    def _write_record(self):
        if not self.config.resume:
            return
        record = {'key': self.config.reference_key, 'clock_mode': self.config.clock_mode,
                  'start_ns': self.start_ns,
                  'requests': [[t, kind, target] for t, kind, target in self.requests]}
        try:
            os.makedirs(os.path.dirname(self.record_path) or '.', exist_ok=True)
            # Written whole and renamed: a kill -9 never leaves half a record.
            partial = f'{self.record_path}.{os.getpid()}.partial'
            with open(partial, 'w') as stream:
                json.dump(record, stream)
            os.replace(partial, self.record_path)
        except OSError as error:
            self.get_logger().warn(f'cannot write the record {self.record_path} ({error}): a '
                                   'restarted reference will start anew',
                                   throttle_duration_sec=60.0)

    def _remove_record(self):
        try:
            os.remove(self.record_path)
        except FileNotFoundError:
            pass
        except OSError as error:
            self.get_logger().warn(f'cannot remove the record {self.record_path}: {error}')

    def destroy_node(self):
        """
        Stop; the record stays (a SIGTERM or Ctrl-C is as likely followed by a start again).

        Only ``~/reset`` deletes it (with ``start_mode`` ``service``, or ``first_pose`` in real
        time); a later start resumes it only if the robot is on it.
        """
        if self.configured:
            self._end_run()
            self.planner.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()

    def _on_start(self, request, response):
        if self.config.start_mode != 'service':
            response.message = f'start_mode is {self.config.start_mode}, not service'
        elif self.start_ns is not None:
            response.message = (f'already started at {self.start_ns / 1e9:.6f} s; call ~/reset '
                                'first')
        else:
            self._start(self.get_clock().now().nanoseconds // 1000 * 1000, '~/start')
            response.success = True
            response.message = f't = 0 at {self.start_ns / 1e9:.6f} s'
        return response

    def _on_reset(self, request, response):
        config = self.config
        fixed = config.start_mode in ('start_time', 'controller') or (
            config.lockstep and config.start_mode == 'first_pose')
        if fixed:
            response.message = f'start_mode {config.start_mode}: t = 0 is fixed, nothing to reset'
            return response
        # An empty preview with another t = 0 (off the microsecond grid of every start):
        # the controllers drop every point they have.
        if self.start_ns is not None:
            self.publisher.publish(to_payload(self.start_ns + 1, [], [], config.frame_id))
        self.start_ns = None
        self.sent_until_ns = None
        self.requests = []
        # A fresh timeline, without the goals given before: the next start begins at the
        # initial pose with no request, and a plan still being computed is dropped.
        if self.pending is not None:
            self._drop_pending()
        self.config = replace(config, robot=make_reference(*config.reference_arguments))
        self.pending_record = None
        self.agree_until_ns = None
        self._remove_record()
        response.success = True
        response.message = 'reset: waiting for ' + (
            'the next valid pose' if config.start_mode == 'first_pose' else '~/start')
        self.get_logger().info(response.message)
        self._publish_status(None, 'reset', response.message)
        return response

    # -- goals, paths, cancel and recovery (profile.type goals) ---------------------------

    def _on_goal(self, message):
        try:
            self._check_frame('goal', message.header.frame_id)
            orientation = message.pose.orientation
            yaw = yaw_of_quaternion(orientation.x, orientation.y, orientation.z,
                                    orientation.w)
        except ValueError as error:
            self._refused('goal', f'goal refused: {error}')
            return
        position = message.pose.position
        self._request('goal', (position.x, position.y, yaw))

    def _on_path(self, message):
        try:
            self._check_frame('path', message.header.frame_id)
            points = []
            for index, stamped in enumerate(message.poses):
                if stamped.header.frame_id:
                    self._check_frame(f'path pose {index}', stamped.header.frame_id)
                points.append((stamped.pose.position.x, stamped.pose.position.y))
        except ValueError as error:
            self._refused('path', f'path refused: {error}')
            return
        if points:
            orientation = message.poses[-1].pose.orientation
            quaternion = (orientation.x, orientation.y, orientation.z, orientation.w)
            if not all(map(math.isfinite, quaternion)):
                self._refused('path', f"path refused: the last pose's orientation {quaternion} "
                                      'is not finite')
                return
            try:
                # The heading to end on; a planner that leaves the orientations out (all zero)
                # ends along the path's last chord.
                points[-1] += (yaw_of_quaternion(*quaternion),)
            except ValueError:
                pass
        self._request('path', points)

    def _on_cancel(self, request, response):
        outcome = self._request('cancel', None)
        # In real time the stop is being planned: goal_status says when it takes effect.
        response.success = outcome is not None and (outcome is PLANNING or outcome.accepted)
        if outcome is None:
            response.message = self.diagnostics.values.get('last refusal', '')
        else:
            response.message = self.status_sent['reason'] if self.status_sent else ''
        return response

    def _check_frame(self, what, frame_id):
        if frame_id != self.config.frame_id:
            raise ValueError(f'{what} is in frame {frame_id!r}, not odom_frame '
                             f'{self.config.frame_id!r}')

    def _switch_time(self, lead_ns=0):
        """Return the first preview time after now + ``lead_ns`` [s of reference time]."""
        # Strictly after: in lockstep the controller has already read the points at now (and
        # half a period on, for the midpoint scheme) when a request comes at now.
        elapsed = max(self.get_clock().now().nanoseconds - self.start_ns, 0) + lead_ns
        step = self.config.preview_ns
        return (elapsed // step + 1) * step / 1e9

    def _request(self, kind, target):
        """Apply a goal, path or cancel from the next preview time on; None if not started."""
        if not self.config.planned:
            self._refused(kind, f'{kind} refused: profile.type is {self.config.kind}, not goals')
            return None
        if self.start_ns is None:
            self._refused(kind, f'{kind} refused: the reference has not started yet '
                                f'(start_mode {self.config.start_mode})')
            return None
        if self.pending is not None:
            if kind != 'cancel':
                self._refused(kind, f'{kind} refused: a {self.pending[3]} is being planned; '
                                    'send it again once goal_status says what became of it')
                return None
            # A cancel must not wait for the plan it cancels: that plan is dropped (computed
            # on a copy, it never took effect) and the current one is stopped.
            dropped = self.pending[3]
            self._drop_pending()
            self.get_logger().info(f'cancel: the {dropped} being planned is dropped')
        return self._plan(kind, self._switch_time(self._lead_ns()), target)

    def _start_planner(self):
        """Return a planner: one worker thread, for goals, paths and recoveries."""
        planner = ThreadPoolExecutor(max_workers=1, thread_name_prefix='planner')
        # Its thread starts now, not at the first goal: under lock_memory a thread started
        # later maps and reads in its whole stack (8 MiB) then, on the executor's thread.
        planner.submit(int)
        return planner

    def _drop_pending(self):
        """
        Drop the plan being computed (it is on a copy: it never took effect).

        A queued one is cancelled. One being computed goes on, since a thread cannot be
        stopped, and is ignored; the planner is replaced, so that the cancel's stop and the
        next goal or path are not queued behind it (a long path takes seconds) and do not take
        effect late, with the previews stopped at their switch meanwhile. The old planner's
        thread ends after it.
        """
        future, self.pending = self.pending[0], None
        if future.cancel() or future.done():
            return  # queued, or computed and not yet taken: the planner is free
        if self.abandoned is not None and not self.abandoned.done():
            # At most one abandoned thread computes beside the planner (a path-and-cancel
            # loop would pile them up, each holding the interpreter lock in turn): the next
            # request waits for this one, late at worst, with the WARN that says so.
            self.get_logger().warn('a second plan is dropped while the first still computes: '
                                   'the next request waits for it')
            self.queued_behind = future
            return
        self.abandoned = future
        self.planner.shutdown(wait=False)
        # On the executor's thread, under lock_memory a new stack read in (once per drop).
        self.planner = self._start_planner()

    def _lead_ns(self):
        """Return how long after now a request takes effect [ns]: 0 in lockstep."""
        return 0 if self.config.lockstep else self.config.replan_lead_ns

    def _plan(self, kind, t, target):
        """
        Plan a request from ``t`` [s]: in the worker thread in real time, at once in lockstep.

        Returns the outcome, or :data:`PLANNING` while the worker computes it.
        """
        self._publish_status('planning', kind, f'planning the {kind} from t = {t:.3f} s')
        if self._lead_ns():
            # Planned on a copy: the previews go on from the reference itself, up to t.
            reference = copy.deepcopy(self.config.robot)
            future = self.planner.submit(apply_request, reference, t, kind, target)
            self.pending = (future, reference, t, kind, target)
            self.pending_behind = self.queued_behind is not None and \
                not self.queued_behind.done()
            return PLANNING
        outcome = apply_request(self.config.robot, t, kind, target)
        self._outcome(kind, t, outcome, target)
        return outcome

    def _take_plan(self):
        """Real time: put a plan in place once it is computed (from its switch time)."""
        if self.pending is None or not self.pending[0].done():
            return
        (future, reference, t, kind, target), self.pending = self.pending, None
        try:
            outcome = future.result()
        except Exception as error:  # noqa: B902 a planner failure refuses the request only
            self._refused(kind, f'{kind} refused: planning failed: {error!r}')
            self._publish_from_now()
            return
        if outcome is None:
            # A recovery found unneeded on the copy (it was, on the same state, when sent);
            # its "planning" on goal_status is over.
            self._publish_status(None, kind, f'{kind} not needed')
            self._publish_from_now()
            return
        if outcome.accepted:
            late = (self.get_clock().now().nanoseconds - self.start_ns) / 1e9 - t
            if late > 0.0:
                cause = ('it waited for a dropped plan' if self.pending_behind else
                         'replan_lead too short for this machine?')
                self.get_logger().warn(f'the {kind} was planned {late:.3f} s after it was due '
                                       f'({cause}): the controller ran out of points meanwhile')
            self.config = replace(self.config, robot=reference)
        self._outcome(kind, t, outcome, target)
        if not outcome.accepted:
            self._publish_from_now()

    def _recover(self, pose):
        if self.pending is not None:
            return  # the plan being computed replaces the one the robot rests on
        t = self._switch_time(self._lead_ns())
        robot = self.config.robot
        sample = robot.sample(t)
        # The measured yaw on the reference's branch.
        yaw = sample.phi_d + math.remainder(pose[2] - sample.phi_d, 2.0 * math.pi)
        target = (pose[0], pose[1], yaw)
        # Only the test here, on every pose; the plan goes the way of a goal's (a worker
        # thread in real time), so that this callback never starves the executor.
        if robot.recovery_goal(t, target) is None:
            self.displaced_poses = 0
            return
        # Only a displacement that persists: one bad pose within the checks' bounds is not
        # a push.
        self.displaced_poses += 1
        if self.displaced_poses >= self.config.recovery_confirmations:
            self.displaced_poses = 0
            self._plan('recovery', t, target)

    def _outcome(self, kind, t, outcome, target):
        if not outcome.accepted:
            self._refused(kind, outcome.reason)
            return
        self.get_logger().info(f'{outcome.reason}, from t = {t:.3f} s')
        if kind == 'recovery':
            self.get_logger().warn('recovery: the robot was displaced at rest; replanned from '
                                   'its measured pose')
        self.requests.append((t, kind, target))
        self._write_record()
        self._publish_from(int(round(t * 1e9)))
        if not self.config.planned:
            return
        self._publish_planned_path(t)
        self._publish_status(None, kind, outcome.reason, t)
        level = DiagnosticStatus.WARN if outcome.slowdown < 1.0 else DiagnosticStatus.OK
        self.diagnostics.set_state(f'{kind} accepted: {outcome.reason}', level)

    def _refused(self, kind, reason):
        self.get_logger().warn(reason)
        self.diagnostics.values['last refusal'] = reason
        if not self.config.planned:
            return
        self.diagnostics.set_state(reason + '; the current plan goes on', DiagnosticStatus.WARN)
        self._publish_status('failed', kind, reason)

    def _publish_status(self, state, request, reason, switch=0.0):
        """
        Publish the plan's status on goal_status; ``state`` overrides the plan's own.

        The status is the plan's at now, or at ``switch`` [s] if later: the plan that a
        request has just put in place from the next preview point.
        """
        if not self.config.planned:
            return
        now_ns = self.get_clock().now().nanoseconds
        now = max((now_ns - self.start_ns) / 1e9, 0.0) if self.start_ns is not None else 0.0
        t = max(now, switch)
        status = self.config.robot.status(t) if self.start_ns is not None else None
        plan_state = status.state if status else 'idle'
        record = {
            'stamp': now_ns / 1e9, 'state': state or plan_state, 'plan_state': plan_state,
            'request': request, 'reason': reason,
            'goal': list(status.goal) if status and status.goal else None,
            'time_to_arrival': status.time_to_arrival + (t - now) if status else 0.0,
            'slowdown': status.slowdown if status else 1.0}
        self.status_sent = record
        self.status_publisher.publish(String(data=json.dumps(record)))
        values = self.diagnostics.values
        values['goal state'] = record['state']
        values['goal'] = str(record['goal'])
        values['time to arrival [s]'] = f"{record['time_to_arrival']:.3f}"

    def _follow_status(self, t):
        """
        Publish goal_status when the plan's state changes (tracking to arrived).

        Until then a ``planning`` stays while its request is computed, and a ``failed`` with
        its reason, so that the latched status says what became of the last request.
        """
        if not self.config.planned:
            return
        status = self.config.robot.status(t)
        sent = self.status_sent
        if sent is not None and sent['plan_state'] == status.state:
            self.diagnostics.values['time to arrival [s]'] = f'{status.time_to_arrival:.3f}'
        elif sent is not None and self.pending is not None:
            self._publish_status('planning', sent['request'], sent['reason'])
        else:
            self._publish_status(None, None, f'plan {status.state}')

    def _publish_planned_path(self, t):
        message = Path()
        message.header.frame_id = self.config.frame_id
        message.header.stamp = self.get_clock().now().to_msg()
        for x, y, yaw in self.config.robot.timeline.planned_path(t, PLANNED_PATH_STEP):
            message.poses.append(self._pose_message(x, y, yaw, message.header.stamp))
        self.path_publisher.publish(message)

    def _pose_message(self, x, y, yaw, stamp):
        pose = PoseStamped()
        pose.header.frame_id = self.config.frame_id
        pose.header.stamp = stamp
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = yaw_to_quaternion(float(yaw))
        return pose

    # -- configuration and previews -------------------------------------------------------

    def _build_config(self, values):
        """Build the configuration; once started, refuse a change of the reference itself."""
        config = build_config(values)
        # What this change sets: every parameter at the first configuration.
        current = read_values(self, reference_specs()) if self.config is not None else {}
        changed = sorted(name for name, value in values.items()
                         if name not in current or current[name] != value)
        # A field of another profile type would be ignored without a word: refused, as ofc-sim
        # refuses the same file. At run time only a field being set is (a change of
        # profile.type leaves the old type's fields set, unused).
        stray = [name for name in changed
                 if name.startswith('profile.') and name != 'profile.type'
                 and _is_set(values[name])
                 and name[len('profile.'):] not in PROFILE_FIELDS[config.kind]]
        if stray:
            raise ValueError(f'{", ".join(stray)}: not a field of profile.type {config.kind} '
                             f'(its fields: {", ".join(PROFILE_FIELDS[config.kind]) or "none"})')
        if getattr(self, 'start_ns', None) is not None and \
                config.reference_key != self.config.reference_key:
            # A new reference is a fresh timeline from its initial pose: the plan the robot
            # follows and every goal it accepted would be lost, and the robot driven back.
            raise ValueError(f'{", ".join(changed)} cannot change while the reference runs '
                             '(a new reference would drop the current plan and its goals and '
                             'drive the robot back to its initial pose): call ~/reset first, '
                             'or restart the node')
        return config

    def _apply_config(self, config):
        # The same reference (a change of horizon, publish_period, ...): keep the timeline
        # with the goals it was given. Another is only accepted before the start.
        if config.reference_key == self.config.reference_key:
            config = replace(config, robot=self.config.robot)
        self.config = config
        load_planner(config)
        self.guard.configure(config.pose_limits)
        # Off the executor's thread: the previews go on meanwhile.
        self.diagnostics.report_conditions_later(self._conditions(config))
        self.sent_until_ns = None
        if self.active:
            if not config.lockstep:
                # rclpy's public setter: the new period counts from the timer's next call.
                self.preview_timer.timer_period_ns = int(round(config.publish_period * 1e9))
            self._publish_from_now()

    def _report_conditions(self):
        self.diagnostics.report_conditions(self._conditions(self.config)())

    def _conditions(self, config):
        """Return the computation of a configuration's conditions (any thread may run it)."""
        duration = self.get_parameter('scenario.duration').value
        return lambda: node_reference_conditions(config.profile, duration)

    def _lockstep_tick(self):
        if self.start_ns is None:
            return
        if self.agree_until_ns is not None and self.sent_until_ns is not None and \
                self.sent_until_ns // self.config.preview_ns >= \
                self.agree_until_ns // self.config.preview_ns:
            return  # all it may send before the record is decided on is sent
        now_ns = self.get_clock().now().nanoseconds
        if self.sent_until_ns is None or now_ns + self.config.horizon_ns // 2 >= \
                self.start_ns + self.sent_until_ns:
            self._publish_from_now(follow_on=True)

    def _publish_from_now(self, follow_on=False, from_zero=False):
        config = self.config
        if self.start_ns is None:
            return  # not started: nothing to publish
        elapsed = 0 if from_zero else max(self.get_clock().now().nanoseconds - self.start_ns, 0)
        # From half a horizon back: with pose latency the law reads the reference at the
        # newest pose's stamp, older than the clock.
        first = max((elapsed - config.horizon_ns // 2) // config.preview_ns, 0)
        if follow_on and self.sent_until_ns is not None:
            # The controller keeps the points it has: go on from the last one sent, so
            # that each point crosses the wire once (twice, with overlapping previews).
            first = max(first, self.sent_until_ns // config.preview_ns)
        self._publish_points(first, first + config.horizon_ns // config.preview_ns + 2)
        self._publish_virtual_robot(elapsed)

    def _publish_from(self, switch_ns):
        """After a replan: from its switch over everything sent, so no old point is left."""
        config = self.config
        first = switch_ns // config.preview_ns
        last = first + config.horizon_ns // config.preview_ns + 2
        if self.sent_until_ns is not None:
            last = max(last, self.sent_until_ns // config.preview_ns + 1)
        self._publish_points(first, last)

    def _publish_points(self, first, end):
        """Publish the preview points of indices ``first`` to ``end`` (excluded)."""
        config = self.config
        limit_ns = None
        if self.pending is not None:
            # Up to the switch of the plan being computed: beyond it the points will change.
            limit_ns = int(round(self.pending[2] * 1e9))
        if self.agree_until_ns is not None:
            # A record to decide on: up to its first request, where both plans agree.
            limit_ns = min(limit_ns or self.agree_until_ns, self.agree_until_ns)
        if limit_ns is not None:
            end = min(end, limit_ns // config.preview_ns + 1)
            if end <= first:
                return
        times = [i * config.preview_ns for i in range(first, end)]
        samples = [config.robot.sample(t / 1e9) for t in times]
        self.publisher.publish(to_payload(self.start_ns, times, samples, config.frame_id))
        self.sent_until_ns = max(times[-1], self.sent_until_ns or 0)
        self.diagnostics.values['previews sent'] += 1
        self.diagnostics.values['preview end [s]'] = \
            f'{(self.start_ns + self.sent_until_ns) / 1e9:.3f}'
        if not config.planned:
            self.diagnostics.set_state('publishing previews')
        elif self.diagnostics.state[0] == 'starting' or \
                self.diagnostics.state[0].startswith('waiting'):
            self.diagnostics.set_state('publishing previews; waiting for goals')

    def _publish_virtual_robot(self, elapsed_ns):
        sample = self.config.robot.sample(elapsed_ns / 1e9)
        stamp = ns_to_stamp(self.start_ns + elapsed_ns)
        self.pose_publisher.publish(self._pose_message(sample.x_d, sample.y_d, sample.phi_d,
                                                       stamp))
        self._follow_status(elapsed_ns / 1e9)


def main(args=None):
    """Run the reference node."""
    return spin_node(ReferenceNode, args)


if __name__ == '__main__':
    sys.exit(main())
