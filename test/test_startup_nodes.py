"""In-process tests of the start and of run-time changes (issue #20 C2, C5); see test_startup."""

import threading

from diagnostic_msgs.msg import DiagnosticStatus
import ofc_nodes.observer as observer_module
from ofc_nodes.observer import ObserverNode
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from test_pose_checks import clock_ns, raw_pose

PERIOD_NS = 10_000_000  # paper_1: 100 Hz


def tracking_start(stamp_ns):
    """Return the controller's announcement of a start at ``stamp_ns``."""
    header = Header(frame_id='odom')
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return header


def observer_with_poses(harness, count):
    """Return a real-time observer that has estimated ``count`` poses, and their first stamp."""
    h = harness(ObserverNode, {'clock_mode': 'realtime'})
    base = clock_ns(h.node) - 1_000_000_000
    for k in range(count):
        h.node._on_pose(raw_pose(base + k * PERIOD_NS, -2.0, 2.0, -0.5))
    return h, base


def test_the_observer_starts_again_at_the_announced_pose(harness):
    h, base = observer_with_poses(harness, 2)
    initial = h.node.config.initial_estimate
    assert h.node.estimate != initial  # the observer has moved from its first pose
    start = base + 2 * PERIOD_NS
    h.node._on_tracking_start(tracking_start(start))
    h.node._on_tracking_start(tracking_start(start + PERIOD_NS))  # a later one moves nothing
    h.node._on_pose(raw_pose(start, -2.0, 2.0, -0.5))
    assert h.node.estimate == initial
    values = h.node.diagnostics.values
    assert values['start: estimate started at [s]'] == values['start: tracking_start [s]'] \
        == f'{start / 1e9:.6f}'
    assert 'start' not in h.node.diagnostics.check()
    h.node._on_pose(raw_pose(start + PERIOD_NS, -2.0, 2.0, -0.5))
    assert h.node.estimate != initial  # and estimates on from there


def test_a_late_announcement_starts_at_the_newest_pose_and_says_how_late(harness):
    h, base = observer_with_poses(harness, 4)
    h.node._on_tracking_start(tracking_start(base))
    assert h.node.estimate == h.node.config.initial_estimate
    level, text = h.node.diagnostics.check()['start']
    assert level == DiagnosticStatus.WARN
    assert "the observer's estimate at" in text and '0.030 s after the reference' in text


def test_conditions_after_a_change_are_checked_off_the_executor_thread(harness, monkeypatch):
    h, base = observer_with_poses(harness, 1)
    release, threads = threading.Event(), []
    checked = observer_module.node_observer_conditions

    def held_check(*args):
        threads.append(threading.current_thread())
        release.wait(30.0)
        return checked(*args)

    monkeypatch.setattr(observer_module, 'node_observer_conditions', held_check)
    key = 'condition observer_decay'
    h.node.diagnostics.values[key] = 'not checked again yet'
    assert h.node.set_parameters([Parameter('max_pose_jump', value=0.3)])[0].successful
    # The check is held: the estimates go on meanwhile, and its result is not there yet.
    sent = []
    h.node._send = lambda *messages: sent.append(messages)
    for k in range(1, 4):
        h.node._on_pose(raw_pose(base + k * PERIOD_NS, -2.0, 2.0, -0.5))
    assert len(sent) == 3
    assert threads and threads[0] is not threading.current_thread()
    assert h.node.diagnostics.values[key] == 'not checked again yet'
    release.set()
    assert h.spin_until(lambda: h.node.diagnostics.values[key].startswith('PASS'))
