"""
Reference node: publishes the virtual robot (2) of a profile as a trajectory preview.

Every ``publish_period`` (real time), or whenever the simulated clock nears the end of what
was sent (lockstep), it publishes on ``reference_trajectory`` the points of the next
``horizon`` seconds on the grid of ``rate_hz``, latched. The message format is in
:mod:`ofc_nodes.reference_message`.

Profiles (``profile.type``): ``tanh_stop`` (``speed``, ``t_s``: Section V, first simulation),
``line`` (``speed``), ``circle`` (``speed``, ``radius``), ``spin`` (``yaw_rate``: Section V,
second simulation), ``parking`` (hold ``initial_pose``), ``figure_eight`` (``speed``,
``period``) and ``expression`` (``v_d`` and ``w_d``: formulas in ``t``, differentiated
symbolically).

The time origin (``start_mode``): t = 0 lies at the stamp of the first valid pose on ``pose``
(``first_pose``, the default), at ``start_time`` (``start_time``), or at the moment the
``~/start`` service (``std_srvs/Trigger``) is called (``service``). Until then the node
publishes nothing. ``~/reset`` (``std_srvs/Trigger``) publishes an empty preview, which clears
the controllers' points, and waits for a new start. In lockstep ``first_pose`` is the
plant's t = 0 (its first pose is stamped 0), without subscribing to the poses.
"""

from dataclasses import dataclass
import sys

from geometry_msgs.msg import PoseStamped
from ofc_nodes.diagnostics import NodeDiagnostics
from ofc_nodes.messages import all_finite, yaw_of_quaternion
from ofc_nodes.parameters import configure, node_specs, require_choice
from ofc_nodes.qos import (create_publisher, create_subscription, latched_qos,
                           stream_subscription_qos)
from ofc_nodes.reference_message import to_payload
from ofc_nodes.spinning import spin_node
from ofc_nodes.topics import POSE_TOPIC, REFERENCE_TOPIC
from ofc_nodes.wire import decode_pose, WireError
from ofc_robot.conditions import node_reference_conditions
from ofc_robot.model import require_finite_vector, require_positive
from ofc_robot.parameters import CLOCK_MODES, START_MODES
from ofc_robot.reference import make_profile, PROFILE_FIELDS, PROFILE_TYPES, VirtualRobot
from ofc_robot.simulation import period_ns
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory


def reference_specs():
    """Return the parameters of the reference node."""
    return node_specs('reference')


@dataclass(frozen=True)
class ReferenceConfig:
    """Validated configuration of the reference node."""

    robot: VirtualRobot
    step_ns: int
    preview_ns: int
    horizon_ns: int
    publish_period: float
    clock_mode: str
    start_mode: str
    start_time: float
    frame_id: str

    @property
    def lockstep(self):
        """Whether the previews follow the plant's simulated clock."""
        return self.clock_mode == 'lockstep'


def build_config(values):
    """Build the reference configuration; raises ``ValueError`` naming the bad parameter."""
    kind = require_choice('profile.type', values['profile.type'], PROFILE_TYPES)
    # An unset field (None) takes its type's default from the schema, in make_profile.
    spec = {'type': kind}
    spec.update({name: values[f'profile.{name}'] for name in PROFILE_FIELDS[kind]
                 if values[f'profile.{name}'] is not None})
    robot = VirtualRobot(make_profile(spec),
                         require_finite_vector('initial_pose', values['initial_pose'], 3))
    step_ns = period_ns(values['rate_hz'])
    horizon_ns = int(round(require_positive('horizon', values['horizon']) * 1e9))
    preview_ns = int(round(values['preview_step'] * 1e9)) or step_ns // 2
    start_mode = require_choice('start_mode', values['start_mode'], START_MODES)
    if (start_mode == 'start_time') != (values['start_time'] >= 0.0):
        raise ValueError(f'start_time {values["start_time"]:g} needs start_mode start_time, and '
                         f'start_mode start_time a start_time >= 0 (start_mode is '
                         f'{start_mode!r})')
    return ReferenceConfig(
        robot=robot, step_ns=step_ns, preview_ns=max(preview_ns, step_ns // 2),
        horizon_ns=max(horizon_ns, 2 * step_ns),
        publish_period=require_positive('publish_period', values['publish_period']),
        clock_mode=require_choice('clock_mode', values['clock_mode'], CLOCK_MODES),
        start_mode=start_mode, start_time=values['start_time'], frame_id=values['odom_frame'])


class ReferenceNode(Node):
    """The virtual robot (2) as a ROS node."""

    def __init__(self, args=None, **kwargs):
        super().__init__('reference', **kwargs)
        self.config = configure(self, reference_specs(), build_config, self._apply_config, args)
        config = self.config
        self.start_ns = None  # t = 0 [ns on the node's clock]; None until started
        self.sent_until_ns = None
        self.publisher = create_publisher(self, MultiDOFJointTrajectory, REFERENCE_TOPIC,
                                          latched_qos(config.clock_mode))
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.diagnostics = NodeDiagnostics(self, ())
        self.diagnostics.values['previews sent'] = 0
        self._report_conditions()
        if config.lockstep and not self.get_parameter('use_sim_time').value:
            self.get_logger().warn('lockstep without use_sim_time: the previews follow the '
                                   'wall clock, not the plant')
        if config.lockstep:
            # Steady polling of the simulated clock: it publishes as soon as the loop nears
            # the end of the last preview, however fast the loop runs.
            self.create_timer(0.005, self._lockstep_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_timer(config.publish_period, self._publish_from_now)
        name = config.robot.profile.__class__.__name__
        if config.start_mode == 'start_time':
            # t = 0 lies on a whole microsecond, so that it survives a trip through a double
            # in seconds: a restarted node given the same start_time finds the same instant.
            self._start(int(round(config.start_time * 1e6)) * 1000, 'start_time')
        elif config.start_mode == 'first_pose' and config.lockstep:
            self._start(0, "the plant's first pose")
        elif config.start_mode == 'first_pose':
            create_subscription(self, PoseStamped, POSE_TOPIC, self._on_pose,
                                stream_subscription_qos(config.clock_mode), raw=True)
        if self.start_ns is None:
            self.diagnostics.set_state(f'waiting for the start ({config.start_mode})')
        self.get_logger().info(f'reference ready: {name}, start_mode {config.start_mode}'
                               + ('' if self.start_ns is None else
                                  f', t = 0 at {self.start_ns / 1e9:.6f} s'))

    def _start(self, start_ns, why):
        self.start_ns = start_ns
        self.sent_until_ns = None
        self.get_logger().info(f'started: t = 0 at {start_ns / 1e9:.6f} s ({why})')
        if not self.config.lockstep:
            # From t = 0, whatever the time now: the pose that started it needs its point.
            self._publish_from_now(from_zero=True)

    def _on_pose(self, data):
        """first_pose: start at the stamp of the first valid pose."""
        if self.start_ns is not None:
            return
        try:
            pose = decode_pose(data)
            yaw_of_quaternion(pose.qx, pose.qy, pose.qz, pose.qw)
            if pose.frame_id != self.config.frame_id:
                raise ValueError(f'frame {pose.frame_id!r}, not {self.config.frame_id!r}')
            if not all_finite((pose.x, pose.y, pose.z)) or pose.stamp_ns <= 0:
                raise ValueError('a non-finite position or no stamp')
        except (WireError, ValueError) as error:
            self.get_logger().warn(f'pose not taken as the start: {error}',
                                   throttle_duration_sec=1.0)
            return
        self._start(pose.stamp_ns // 1000 * 1000, 'the first valid pose')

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
        fixed = config.start_mode == 'start_time' or (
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
        response.success = True
        response.message = 'reset: waiting for ' + (
            'the next valid pose' if config.start_mode == 'first_pose' else '~/start')
        self.get_logger().info(response.message)
        return response

    def _apply_config(self, config):
        self.config = config
        self._report_conditions()
        self.sent_until_ns = None
        self._publish_from_now()

    def _report_conditions(self):
        self.diagnostics.report_conditions(node_reference_conditions(
            self.config.robot.profile, self.get_parameter('scenario.duration').value))

    def _lockstep_tick(self):
        if self.start_ns is None:
            return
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
        count = config.horizon_ns // config.preview_ns + 2
        times = [(first + i) * config.preview_ns for i in range(count)]
        samples = [config.robot.sample(t / 1e9) for t in times]
        self.publisher.publish(to_payload(self.start_ns, times, samples, config.frame_id))
        self.sent_until_ns = times[-1]
        self.diagnostics.values['previews sent'] += 1
        self.diagnostics.values['preview end [s]'] = f'{(self.start_ns + times[-1]) / 1e9:.3f}'
        self.diagnostics.set_state('publishing previews')


def main(args=None):
    """Run the reference node."""
    return spin_node(ReferenceNode, args)


if __name__ == '__main__':
    sys.exit(main())
