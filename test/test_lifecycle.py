"""
The managed nodes through the standard lifecycle_msgs services, in one process and executor.

The four nodes run the paper-1 scenario in real time; the controller starts unconfigured
(``autostart: false``) and a probe drives it as a lifecycle manager would, through
``/controller/change_state`` and ``/controller/get_state``, watching ``wheel_torque`` on both
sides of every transition. The duration of each transition, inside the node and as the
service's round trip, is printed (``pytest -s``) for the closing notes; nothing is timed here.
"""

from geometry_msgs.msg import PoseStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from node_harness import PAPER_1
from ofc_nodes.controller import ControllerNode
from ofc_nodes.lifecycle import ManagedNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.qos import STOP_QOS
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.topics import EMERGENCY_STOP_TOPIC, POSE_TOPIC, TORQUE_STAMPED_TOPIC
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

# Poses (100 Hz) over which an inactive or unconfigured controller must send nothing.
QUIET_POSES = 30


class Loop:
    """The four nodes in one executor, the controller managed by a probe."""

    def __init__(self, controller_overrides):
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        base = ['--ros-args', '--params-file', PAPER_1]
        self.nodes = {}
        for node_class, extra in ((PlantSimulator, {}), (ObserverNode, {}),
                                  (ReferenceNode, {}),
                                  (ControllerNode, dict(controller_overrides))):
            args = base + [item for name, value in extra.items()
                           for item in ('-p', f'{name}:={value}')]
            node = node_class(args=args, context=self.context, cli_args=args)
            self.nodes[node.get_name()] = node
        self.controller = self.nodes['controller']
        self.probe = rclpy.create_node('probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        for node in list(self.nodes.values()) + [self.probe]:
            self.executor.add_node(node)
        self.torques = []
        self.poses = 0
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.probe.create_subscription(JointState, TORQUE_STAMPED_TOPIC,
                                       lambda m: self.torques.append(tuple(m.effort)), reliable)
        self.probe.create_subscription(PoseStamped, POSE_TOPIC, self._count_pose,
                                       QoSProfile(depth=10,
                                                  reliability=ReliabilityPolicy.BEST_EFFORT))
        self.stop = self.probe.create_publisher(Bool, EMERGENCY_STOP_TOPIC, STOP_QOS)
        self.stop.publish(Bool(data=False))
        self.change = self.probe.create_client(ChangeState, '/controller/change_state')
        self.get = self.probe.create_client(GetState, '/controller/get_state')
        self.durations = []

    def _count_pose(self, message):
        self.poses += 1

    def spin_until(self, condition, timeout=30.0):
        """Spin until ``condition()`` holds, for at most ``timeout`` seconds of spinning."""
        for _ in range(int(timeout / 0.01)):
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def call(self, client, request):
        assert self.spin_until(client.service_is_ready), client.srv_name
        future = client.call_async(request)
        assert self.spin_until(future.done), f'{client.srv_name}: no answer'
        return future.result()

    def transition(self, transition_id, label):
        """Ask for a transition; return whether it succeeded, and note how long it took."""
        request = ChangeState.Request(transition=Transition(id=transition_id))
        self.before = self.torques[-1] if self.torques else None
        began = self.probe.get_clock().now().nanoseconds
        response = self.call(self.change, request)
        round_trip = (self.probe.get_clock().now().nanoseconds - began) / 1e6
        inside = self.controller.durations.get(label, float('nan')) * 1e3
        self.durations.append([label, inside, round_trip, self.before])
        return response.success

    def state(self):
        return self.call(self.get, GetState.Request()).current_state.id

    def quiet_for_poses(self, count=QUIET_POSES):
        """Return whether no torque came while the plant published ``count`` poses."""
        sent, until = len(self.torques), self.poses + count
        assert self.spin_until(lambda: self.poses >= until), 'the plant stopped'
        return len(self.torques) == sent

    def tracks(self):
        """Return whether a non-zero torque arrives (tracking), from now on."""
        start = len(self.torques)
        return self.spin_until(lambda: any(any(t) for t in self.torques[start:]))

    def last_is_zero_then_quiet(self):
        """Return whether the newest torque is zero and nothing follows it."""
        assert self.spin_until(lambda: bool(self.torques))
        return self.torques[-1] == (0.0, 0.0) and self.quiet_for_poses()

    def close(self):
        self.executor.shutdown()
        for node in list(self.nodes.values()) + [self.probe]:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def torque_text(torque):
    return 'none' if torque is None else f'({torque[0]:.2f}, {torque[1]:.2f})'


@pytest.fixture
def loop(ros_domain):
    made = []

    def make(**controller_overrides):
        made.append(Loop(controller_overrides))
        return made[-1]

    yield make
    for item in made:
        item.close()


def test_every_transition_through_the_services_with_the_torques_on_both_sides(loop):
    h = loop(autostart='false')
    assert h.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert h.quiet_for_poses() and h.torques == []
    steps = [
        (Transition.TRANSITION_CONFIGURE, 'configure', State.PRIMARY_STATE_INACTIVE),
        (Transition.TRANSITION_ACTIVATE, 'activate', State.PRIMARY_STATE_ACTIVE),
        (Transition.TRANSITION_DEACTIVATE, 'deactivate', State.PRIMARY_STATE_INACTIVE),
        (Transition.TRANSITION_ACTIVATE, 'activate', State.PRIMARY_STATE_ACTIVE),
        (Transition.TRANSITION_DEACTIVATE, 'deactivate', State.PRIMARY_STATE_INACTIVE),
        (Transition.TRANSITION_CLEANUP, 'cleanup', State.PRIMARY_STATE_UNCONFIGURED),
        (Transition.TRANSITION_CONFIGURE, 'configure', State.PRIMARY_STATE_INACTIVE),
        (Transition.TRANSITION_ACTIVATE, 'activate', State.PRIMARY_STATE_ACTIVE),
        (Transition.TRANSITION_ACTIVE_SHUTDOWN, 'shutdown', State.PRIMARY_STATE_FINALIZED),
    ]
    for transition_id, label, goal in steps:
        was_active = h.controller.active
        if not was_active:
            assert h.quiet_for_poses(), f'torque before {label}'
        assert h.transition(transition_id, label), label
        assert h.state() == goal, label
        if goal == State.PRIMARY_STATE_ACTIVE:
            assert h.tracks(), f'no tracking torque after {label}'
        elif was_active:
            # Zero torque at once (published inside the transition), then nothing.
            assert h.last_is_zero_then_quiet(), f'after {label}: {h.torques[-3:]}'
        else:
            assert h.quiet_for_poses(), f'torque after {label}'
        h.durations[-1].append(h.torques[-1] if h.torques else None)
    print('\ntransition  inside the node [ms]  round trip [ms]  last torque before  '
          'last torque after [N m]')
    for label, inside, round_trip, before, after in h.durations:
        print(f'{label:11s} {inside:19.1f} {round_trip:16.1f}  {torque_text(before):18s}  '
              f'{torque_text(after)}')


def test_a_bad_parameter_fails_configure_with_the_reason_and_the_node_stays_unconfigured(loop):
    h = loop(autostart='false', v_d_max=5.0)  # lambda1 v_d_max + lambda2 >= 1
    assert not h.transition(Transition.TRANSITION_CONFIGURE, 'configure')
    assert h.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert 'lambda1 |v_d|max + lambda2' in h.controller.failure
    assert h.quiet_for_poses() and h.torques == []
    # The parameter stays declared: set right, the next configure succeeds.
    assert h.controller.set_parameters([Parameter('v_d_max', value=1.0)])[0] \
        .successful
    assert h.transition(Transition.TRANSITION_CONFIGURE, 'configure')
    assert h.transition(Transition.TRANSITION_ACTIVATE, 'activate')
    assert h.tracks()


def test_a_failing_callback_sends_zero_torque_and_ends_unconfigured(loop):
    h = loop()
    assert h.controller.active and h.tracks()

    def broken(*args):
        raise RuntimeError('a bug in the law')
    h.controller._compute = broken
    assert h.spin_until(lambda: not h.controller.configured)
    assert h.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert h.last_is_zero_then_quiet(), h.torques[-3:]


def counts(node):
    return {'publishers': len(list(node.publishers)),
            'subscriptions': len(list(node.subscriptions)), 'timers': len(list(node.timers))}


@pytest.mark.parametrize('node_class', [PlantSimulator, ObserverNode, ReferenceNode,
                                        ControllerNode])
def test_every_node_is_managed_and_releases_what_it_made(ros_domain, node_class):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    args = ['--ros-args', '--params-file', PAPER_1]
    node = node_class(args=args, context=context, cli_args=args)
    try:
        assert isinstance(node, ManagedNode) and node.active
        own = counts(node)
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert not node.configured
        # Only what rclpy makes for every node is left: no subscription, no timer, and of
        # the publishers /rosout's and /parameter_events'.
        assert counts(node) == {'publishers': 1, 'subscriptions': 0, 'timers': 0}, own
        node.start()
        assert counts(node) == own
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_configure_that_raises_keeps_its_reason_through_error_processing(
        ros_domain, monkeypatch):
    # Not a ConfigurationError (a bug, or a library that refuses a value): the transition goes
    # to error processing, whose success cleared the reason, and start() said "None".
    from ofc_nodes import plant_simulator
    from ofc_nodes.parameters import ConfigurationError

    def refuse(seed):
        raise RuntimeError(f'no delay line for seed {seed}')
    monkeypatch.setattr(plant_simulator, 'PoseDelayLine', refuse)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    args = ['--ros-args', '--params-file', PAPER_1, '-p', 'autostart:=false']
    node = PlantSimulator(args=args, context=context, cli_args=args)
    try:
        with pytest.raises(ConfigurationError,
                           match='RuntimeError: no delay line for seed 0'):
            node.start()
        assert not node.configured
        assert node.failure == 'RuntimeError: no delay line for seed 0'
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
