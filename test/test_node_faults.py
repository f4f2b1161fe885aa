"""
In-process fault tests of single nodes: junk floods, overload, diagnostics (issue #13).

The harness of test_nodes.py: the node under test and a probe node in one bounded executor.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from ofc_nodes.controller import ControllerNode
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.wire import encode_pose
import pytest


class CountingLogger:
    """A node's logger that counts the calls that reach it (rclpy's costs ~250 us each)."""

    def __init__(self, logger):
        self.logger = logger
        self.calls = 0

    def __getattr__(self, name):
        def log(*args, **kwargs):
            self.calls += 1
            return getattr(self.logger, name)(*args, **kwargs)
        return log


def diagnostics_of(h, name):
    """Return the last /diagnostics status of the node ``name`` the probe heard, or None."""
    statuses = [s for a in h.received['/diagnostics'] for s in a.status if s.name == name]
    return statuses[-1] if statuses else None


def test_a_flood_of_junk_poses_is_counted_whole_and_logged_once_a_second(harness):  # noqa: F811
    h = harness(ControllerNode, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0})
    logger = CountingLogger(h.node.get_logger())
    h.node.get_logger = lambda: logger
    now = h.node.get_clock().now().nanoseconds
    h.node._on_pose(encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    junk = [encode_pose(now - 1_000_000_000, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            encode_pose(now, 'odom', math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)[:20]]
    count = 2000
    started = time.monotonic()
    for index in range(count):
        h.node._on_pose(junk[index % len(junk)])
    elapsed = time.monotonic() - started
    assert sum(h.node.diagnostics.rejected.values()) == count
    # One log line per started second of the flood, however many were rejected in it.
    assert logger.calls <= math.ceil(elapsed) + 1, (logger.calls, elapsed)


def test_a_node_whose_callbacks_hold_the_executor_reports_itself_overloaded(
        harness):  # noqa: F811
    h = harness(ReferenceNode, {'clock_mode': 'realtime'})
    h.listen(DiagnosticArray, '/diagnostics', qos=10)
    assert h.spin_until(lambda: diagnostics_of(h, '/reference') is not None, 30.0)
    assert 'overloaded' not in diagnostics_of(h, '/reference').message
    # One callback holds the executor for three diagnostics periods: the next report is late.
    h.node.create_timer(0.05, lambda: time.sleep(3.0))
    heard = len(h.received['/diagnostics'])
    assert h.spin_until(lambda: any('overloaded' in s.message for a in
                                    h.received['/diagnostics'][heard:] for s in a.status),
                        60.0)


def test_the_reference_node_publishes_diagnostics(harness):  # noqa: F811
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'start_time',
                                'start_time': round(time.time(), 3)})
    h.listen(DiagnosticArray, '/diagnostics', qos=10)
    assert h.spin_until(lambda: diagnostics_of(h, '/reference') is not None and int(
        {kv.key: kv.value for kv in diagnostics_of(h, '/reference').values}.get(
            'previews sent', 0)) > 0, 30.0)
    status = diagnostics_of(h, '/reference')
    # On a loaded machine the node may add its own overload note (diagnostics late, seen
    # beside two busy loops): nothing else.
    state, _, overload = status.message.partition('; overloaded: ')
    assert state == 'publishing previews' and ';' not in overload, status.message


@pytest.mark.parametrize('node_class', [ControllerNode, ReferenceNode])
def test_every_node_reports_how_busy_its_executor_is(
        harness, monkeypatch, node_class):  # noqa: F811
    h = harness(node_class, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0}
                if node_class is ControllerNode else {'clock_mode': 'realtime'})
    h.listen(DiagnosticArray, '/diagnostics', qos=10)
    name = '/' + h.node.get_name()

    def busy_after_next_two_reports():
        # The first report after a change of clock spans both clocks; the second only the new.
        heard = len(h.received['/diagnostics'])
        assert h.spin_until(lambda: len([s for a in h.received['/diagnostics'][heard:]
                                         for s in a.status if s.name == name]) >= 2, 30.0)
        status = diagnostics_of(h, name)
        return float({kv.key: kv.value for kv in status.values}['executor busy [%]']), status

    # Idle, the executor's thread uses a small share of the wall time, however loaded the
    # machine is (its own CPU time is counted, not the machine's).
    idle, status = busy_after_next_two_reports()
    assert idle < 90.0, status
    # A thread that runs a quarter, then 95 %, of the wall time: reported as such, and the
    # second as an overload.
    for share, overloaded in ((0.25, False), (0.95, True)):
        monkeypatch.setattr(time, 'thread_time', lambda s=share: s * time.monotonic())
        busy, status = busy_after_next_two_reports()
        assert busy == 100.0 * share, status
        assert ('overloaded: executor busy 95 %' in status.message) == overloaded, status
