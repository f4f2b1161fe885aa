"""
A controller or plant that starts while the latched emergency stop is pressed (issue #13.2).

Multi-process: a stop process latches ``emergency_stop = True``; a rig process feeds the node
under test (poses, estimates and a reference for the controller; effort commands for the plant)
and records everything it publishes. The stop process is frozen (SIGSTOP) while the node starts,
so the node cannot read the stop until the rig has seen a given number of its messages: every
one of them, and every one after the node has reported the stop as pressed, must be zero.
Everything is conditioned on counted messages, never on wall time.
"""

import json
import signal
import sys

from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
from programs import command
import pytest

pytestmark = pytest.mark.timeout(300)

PAPER_1 = str(resolve_config('paper_1'))
# Messages of the node under test that the rig takes while the stop cannot be read, and
# after the node has said that it read it.
WHILE_FROZEN = 40
AFTER_READ = 100
# Bound on any single wait for a process's output [s]: generous, only hit when broken.
PATIENCE = 90.0


def node_command(target, *parameters):
    return [sys.executable, '-m', f'ofc_nodes.{target}', '--ros-args', '--params-file',
            PAPER_1, '-p', 'clock_mode:=realtime', '-p', 'rate_hz:=200.0',
            *sum((['-p', p] for p in parameters), [])]


def rig_result(rig):
    assert rig.wait_for_output('result ', PATIENCE), rig.log_text()
    line = next(x for x in rig.log_text('stdout').splitlines() if x.startswith('result '))
    return json.loads(line[len('result '):])


@pytest.mark.parametrize('target', ['controller', 'plant_simulator'])
def test_a_node_started_under_a_pressed_stop_sends_only_zero_until_it_reads_it(
        tmp_path, request, target):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(tmp_path, env=env, wall_limit=240.0) as group:
        stop = group.start('stop', command('estop_operator'))
        assert stop.wait_for_output('pressed', PATIENCE), stop.log_text()
        rig = group.start('rig', command('estop_rig', target, AFTER_READ, 5000))
        assert rig.wait_for_output('rig ready', PATIENCE), rig.log_text()
        # Frozen, the stop's publisher can be neither discovered nor read.
        stop.send_signal(signal.SIGSTOP)
        try:
            group.start(target, node_command(target, 'emergency_stop.wait:=600.0'))
            frozen = rig.wait_for_output(f'seen {WHILE_FROZEN}', PATIENCE)
        finally:
            stop.send_signal(signal.SIGCONT)
        assert frozen, group[target].log_text() + rig.log_text()
        result = rig_result(rig)
    # Every message, before the stop was read and after: zero torque (at rest, zero speed).
    assert result['largest'] == 0.0 and result['nonzero'] == 0, result
    assert result['stop_line'] == 'pressed', result
    assert result['read_at'] >= WHILE_FROZEN, result
    assert result['seen'] >= result['read_at'] + AFTER_READ, result


def test_with_no_stop_publisher_the_controller_says_so_and_starts_after_the_wait(
        tmp_path, request):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(tmp_path, env=env, wall_limit=240.0) as group:
        rig = group.start('rig', command('estop_rig', 'controller', AFTER_READ, 5000))
        assert rig.wait_for_output('rig ready', PATIENCE), rig.log_text()
        controller = group.start('controller',
                                 node_command('controller', 'emergency_stop.wait:=0.5'))
        result = rig_result(rig)
    assert 'none matched' in result['stop_line'], result
    assert 'taken as released' in result['stop_line'], result
    # Zero until the wait is over, then the law's torque (faded in).
    assert result['first_nonzero'] is not None and result['first_nonzero'] > 0, result
    assert 'emergency stop: no state read' in controller.log_text(), controller.log_text()
