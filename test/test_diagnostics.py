"""NodeDiagnostics: inputs that stop, clock-mode mismatches and clock offsets are ERRORs, named."""

import gc
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from node_harness import Harness, PAPER_1
from ofc_nodes.controller import ControllerNode
from ofc_nodes.diagnostics import CLOCK_GRACE, SCHEDULING_KEY, start_agreement
from ofc_nodes.observer import ObserverNode
from ofc_nodes.plant_simulator import PlantSimulator
import pytest
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from test_nodes import pose_message

# A generous bound on spinning: the checks run once a second (steady clock).
SPIN_LIMIT = 120.0


@pytest.fixture
def harness(ros_domain, capfd):
    """Return a maker of in-process nodes under test (node_harness.Harness), closed after."""
    made = []

    def make(node_class, overrides=None):
        made.append(Harness(node_class, overrides, PAPER_1))
        made[-1].listen(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
        # The node's log lines as its console prints them (rcutils writes them to stderr),
        # not from /rosout: rcl_logging_rosout keys its publishers by logger name, and a
        # same-named node of an earlier test that rclpy has not finalized yet keeps that
        # name's publisher, in its own (shut down) context; the lines then never reach
        # /rosout (seen once in CI, on a loaded machine).
        made[-1].console = Console(capfd)
        return made[-1]

    yield make
    for item in made:
        item.close()
    # Drop the nodes and finalize them now (node_harness.Harness.close says why).
    made.clear()
    gc.collect()


def statuses(h):
    """Return the node's statuses published so far, oldest first."""
    name = h.node.get_fully_qualified_name()
    return [s for array in h.received['/diagnostics'] for s in array.status if s.name == name]


def status_with(h, *parts):
    """Spin until a status of the node contains every part; return it, or ``None``."""
    def found():
        return next((s for s in statuses(h) if all(p in s.message for p in parts)), None)
    h.spin_until(lambda: found() is not None, SPIN_LIMIT)
    return found()


class Console:
    """The lines printed to stderr (captured by pytest's ``capfd``) since the node started."""

    def __init__(self, capfd):
        self.capfd = capfd
        self.lines = []

    def read(self):
        """Return every line so far."""
        self.lines += self.capfd.readouterr().err.splitlines()
        return self.lines


def node_lines(h, level=None):
    """Return the node's console log lines (of ``level``, 'WARN' say, if given)."""
    levels = ('DEBUG', 'INFO', 'WARN', 'ERROR', 'FATAL') if level is None else (level,)
    prefixes = tuple(f'[{name}]' for name in levels)
    name = f'[{h.node.get_name()}]: '
    return [line for line in h.console.read() if line.startswith(prefixes) and name in line]


def logged(h, level, *parts):
    """Return whether the node logged a line of ``level`` ('WARN', say) with every part."""
    return any(all(p in line for p in parts) for line in node_lines(h, level))


@pytest.mark.parametrize('period_ms, lag_ms, warns', [
    (1.0, 1.8, False),   # 1 kHz: the announcement's own hop, a normal start
    (1.0, 10.0, False),
    (1.0, 10.5, True),
    (10.0, -10.0, False),
    (10.0, 10.5, True),
    (10.0, -10.5, True),  # the reference's t = 0 after the node's start
    (50.0, 40.0, False),  # 20 Hz: a period is the tolerance
    (50.0, 50.5, True)])
def test_a_start_warns_beyond_a_period_or_10_ms_whichever_is_longer(period_ms, lag_ms, warns):
    start = 1_000_000_000_000
    found = start_agreement("the observer's estimate", start + int(lag_ms * 1e6), start,
                            int(period_ms * 1e6))
    assert (found is not None) == warns, found
    if warns:
        assert found[0] == DiagnosticStatus.WARN
        assert f'{abs(lag_ms) / 1e3:.3f} s {"after" if lag_ms > 0 else "before"}' in found[1]


@pytest.mark.parametrize('node_class, overrides, input_name, topic, qos', [
    (ControllerNode, {'clock_mode': 'realtime'}, 'pose', '/pose', 'best_effort, volatile'),
    (ControllerNode, {'clock_mode': 'realtime'}, 'state_estimate', '/state_estimate',
     'best_effort, volatile'),
    (ControllerNode, {'clock_mode': 'realtime'}, 'reference_trajectory',
     '/reference_trajectory', 'reliable, transient_local'),
    (ObserverNode, {'clock_mode': 'realtime'}, 'wheel_torque', '/wheel_torque',
     'best_effort, volatile'),
    (PlantSimulator, {'clock_mode': 'realtime', 'command_input': 'array'}, 'effort_commands',
     '/effort_controller/commands', 'best_effort, volatile'),
    (PlantSimulator, {'clock_mode': 'realtime'}, 'wheel_torque', '/wheel_torque',
     'best_effort, volatile'),
    (PlantSimulator, {'clock_mode': 'lockstep'}, 'wheel_torque', '/wheel_torque',
     'reliable, volatile'),
])
def test_a_node_whose_input_never_came_warns_naming_the_topic_and_qos(
        harness, node_class, overrides, input_name, topic, qos):
    # A robot still coming up is not a fault (issue #20 C3): a WARN, never an ERROR.
    h = harness(node_class, dict(overrides, input_timeout=0.5))
    status = status_with(h, f'no {input_name} on {topic} ({qos})', 'since start, none yet')
    assert status is not None, [s.message for s in statuses(h)]
    assert status.level == DiagnosticStatus.WARN, status.message
    assert h.spin_until(lambda: logged(h, 'WARN', f'no {input_name} on {topic}'),
                        SPIN_LIMIT), node_lines(h)
    assert not logged(h, 'ERROR', f'no {input_name} on {topic}'), node_lines(h)


def test_an_input_that_stops_is_an_error_after_the_timeout(harness):
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'input_timeout': 0.5})
    poses = h.publisher(PoseStamped, 'pose')
    now = h.node.get_clock().now().nanoseconds
    h.spin_until(lambda: poses.get_subscription_count() > 0, SPIN_LIMIT)
    for i in range(3):
        poses.publish(pose_message(now + i * 10_000_000, 0.0, 0.0, 0.0))
    assert h.spin_until(lambda: h.node.diagnostics.counts['pose'] == 3, SPIN_LIMIT)
    status = status_with(h, 'no pose on /pose', 'since the last one')
    assert status is not None and status.level == DiagnosticStatus.ERROR


def test_an_input_timeout_of_zero_reports_no_silence(harness):
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'input_timeout': 0.0})
    assert h.spin_until(lambda: len(statuses(h)) >= 2, SPIN_LIMIT)
    assert not any('no effort_commands' in s.message for s in statuses(h))


def test_use_sim_time_without_a_clock_publisher_yet_is_a_warning(harness):
    # The plant may start seconds after the others (numba compiling at a first start): the
    # loop is still coming up, as for an input that has not come yet.
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'use_sim_time': 'true'})
    status = status_with(h, 'nothing publishes /clock (none yet)')
    assert status is not None, [s.message for s in statuses(h)]
    assert status.level == DiagnosticStatus.WARN
    assert h.spin_until(lambda: logged(h, 'WARN', 'nothing publishes /clock (none yet)'),
                        SPIN_LIMIT), node_lines(h)
    assert not logged(h, 'ERROR', 'nothing publishes /clock'), node_lines(h)


@pytest.mark.parametrize('last_clock, error', [(2.0, False), (1.5, True), (2.5, True)],
                         ids=['run-finished', 'clock-lost-mid-run', 'another-clock'])
def test_a_clock_publisher_gone_is_an_error_unless_the_run_reached_its_duration(
        harness, last_clock, error):
    # The plant exits once its lockstep run has reached scenario.duration (2 s here).
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'use_sim_time': 'true',
                                 'scenario.duration': 2.0})
    clock = h.publisher(Clock, '/clock', QoSProfile(depth=10))
    assert h.spin_until(lambda: clock.get_subscription_count() > 0, SPIN_LIMIT)
    clock.publish(Clock(clock=Time(sec=int(last_clock), nanosec=int(last_clock % 1 * 1e9))))
    assert h.spin_until(lambda: h.node.get_clock().now().nanoseconds == last_clock * 1e9,
                        SPIN_LIMIT)
    h.probe.destroy_publisher(clock)
    assert h.spin_until(lambda: h.node.diagnostics._subscription('/clock')
                        .get_publisher_count() == 0, SPIN_LIMIT)
    # As the diagnostics timer asks, once the start's grace is over.
    problems = h.node.diagnostics._clock_problems(time.monotonic() + CLOCK_GRACE)
    if error:
        assert problems['clock'][0] == DiagnosticStatus.ERROR
        assert problems['clock'][1].startswith('use_sim_time is true but nothing publishes '
                                               '/clock: ')
    else:
        assert 'clock' not in problems, problems


def test_lockstep_without_use_sim_time_is_an_error(harness):
    h = harness(ObserverNode, {'clock_mode': 'lockstep'})
    status = status_with(h, 'clock_mode is lockstep but use_sim_time is false')
    assert status is not None and status.level == DiagnosticStatus.ERROR


def test_the_lockstep_plant_which_publishes_the_clock_is_not_a_mismatch(harness):
    h = harness(PlantSimulator, {'clock_mode': 'lockstep', 'input_timeout': 0.0})
    assert h.spin_until(lambda: len(statuses(h)) >= 2, SPIN_LIMIT)
    assert not any('clock' in s.message for s in statuses(h)), statuses(h)


@pytest.mark.parametrize('stamp_of, level, text', [
    (lambda now_ns: now_ns - 2_000_000_000, DiagnosticStatus.ERROR, 'behind'),  # a host 2 s late
    (lambda now_ns: now_ns + 400_000_000, DiagnosticStatus.WARN, 'ahead of'),  # > 0.5 / 2 s
    (lambda now_ns: 10_000_000, DiagnosticStatus.ERROR, 'behind'),  # lockstep stamps, real time
    (lambda now_ns: now_ns, None, None),
], ids=['late host', 'early host', 'lockstep stamps', 'synchronised'])
def test_the_clock_offset_of_the_poses_is_reported(harness, stamp_of, level, text):
    h = harness(ControllerNode, {'clock_mode': 'realtime', 'input_timeout': 0.0})
    poses = h.publisher(PoseStamped, 'pose')
    h.spin_until(lambda: poses.get_subscription_count() > 0, SPIN_LIMIT)
    for _ in range(20):
        now_ns = h.node.get_clock().now().nanoseconds
        poses.publish(pose_message(stamp_of(now_ns), 0.0, 0.0, 0.0))
        h.spin_until(lambda: False, 0.02)
    expected = (now_ns - stamp_of(now_ns)) / 1e9
    key = 'clock - pose stamp, median [s]'

    def offset():
        values = [{v.key: v.value for v in s.values}.get(key) for s in statuses(h)]
        return next((float(v) for v in reversed(values) if v is not None), None)
    assert h.spin_until(lambda: offset() is not None, SPIN_LIMIT)
    # The offset is now - stamp plus the delivery delay of a pose within this process; the
    # levels' margins (0.1 s at least) are wider than that delay.
    assert offset() == pytest.approx(expected, abs=0.1)
    if level is None:
        assert not any('pose stamps are' in s.message for s in statuses(h))
        return
    status = status_with(h, 'pose stamps are', f'{text} this node')
    assert status is not None, [s.message for s in statuses(h)]
    # The status takes the worst level of everything the node reports (the controller also
    # reports its zero torque before the reference starts): the offset's own level is the
    # problem's.
    assert status.level >= level
    assert h.node.diagnostics.check()['clock offset'][0] == level


def test_a_qos_override_that_nothing_takes_is_a_warning(harness):
    name = 'qos_overrides./no_such_topic.subscription.reliability'
    h = harness(ControllerNode, {'clock_mode': 'realtime', 'input_timeout': 0.0,
                                 name: 'best_effort'})
    status = status_with(h, f"QoS override(s) ['{name}']", 'ignored')
    assert status is not None, [s.message for s in statuses(h)]
    assert h.node.diagnostics.check()['qos overrides'][0] == DiagnosticStatus.WARN


def test_rejection_reasons_are_counted_apart_up_to_a_bound(harness):
    # A reason that carries the input's values is a new key each time (a gap's length): past
    # the bound they share one count, so a stream of them cannot grow the node's memory or
    # its /diagnostics without end.
    from ofc_nodes.diagnostics import MAX_REJECTION_REASONS, OTHER_REASONS
    h = harness(ObserverNode, {'clock_mode': 'realtime'})
    rejected = h.node.diagnostics.rejected
    rejected.clear()
    for k in range(MAX_REJECTION_REASONS + 8):
        h.node.diagnostics.reject(f'gap of {k:.3f} s between poses: started again')
    h.node.diagnostics.reject('gap of 0.000 s between poses: started again')  # known: its own
    assert len(rejected) == MAX_REJECTION_REASONS + 1
    assert rejected[OTHER_REASONS] == 8
    assert rejected['gap of 0.000 s between poses: started again'] == 2
    assert sum(rejected.values()) == MAX_REJECTION_REASONS + 9


@pytest.mark.parametrize('asked, running, warned', [
    (7, 0, True), (7, 7, False), (7, 9, False), (0, 0, False)],
    ids=['refused', 'granted', 'higher-in-one-process', 'none-asked'])
def test_the_executor_threads_priority_is_reported_and_one_below_the_asked_warns(
        harness, monkeypatch, asked, running, warned):
    import ofc_nodes.diagnostics
    monkeypatch.setattr(ofc_nodes.diagnostics, 'fifo_priority', lambda: running)
    h = harness(ControllerNode, {'clock_mode': 'realtime', 'input_timeout': 0.0,
                                 'realtime_priority': asked})
    assert h.spin_until(lambda: len(statuses(h)) >= 1, SPIN_LIMIT)
    values = {v.key: v.value for v in statuses(h)[-1].values}
    assert values[SCHEDULING_KEY] == str(running)
    problem = h.node.diagnostics.check().get('scheduling')
    if warned:
        assert problem == (DiagnosticStatus.WARN, (
            'realtime_priority 7 asked, but the executor runs at SCHED_FIFO priority 0 (0: the '
            'default scheduler): the log at the start says why (on Linux, and how to allow '
            'it)'))
        assert status_with(h, 'realtime_priority 7 asked') is not None
    else:
        assert problem is None
