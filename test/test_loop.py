"""
Multi-process closed-loop tests: ``ofc-loop`` starts the four nodes over DDS.

Each test has its own ROS domain, discovery stays on this host, and every process is stopped
by pid within a bound (``ofc_nodes.tools.processes``).
"""

import json
import pathlib
import re
import signal
import sys
import time

from ofc_nodes.tools import bag_tools
from ofc_nodes.tools.loop import main as loop_main, ROBOT_NODES
from ofc_nodes.tools.processes import allocate_domain_id, ManagedProcess, ros_environment
from ofc_nodes.tools.recorder import CLOCK_LEAD_LIMIT_NS
from ofc_robot.plotting import PLOT_FILES
from ofc_robot.resources import resolve_config
from ofc_robot.simulation import read_csv, TRAJECTORY_COLUMNS
from plot_checks import check_png
import pytest
from rosbags.rosbag2 import Reader


def start_loop(tmp_path, name, domain_id, *options, wall_limit):
    """Start ``ofc-loop`` in its own process and return it with its output folder."""
    out = tmp_path / name
    command = [sys.executable, '-m', 'ofc_nodes.tools.loop', *options, '--out', str(out),
               '--domain-id', str(domain_id), '--timeout', str(wall_limit - 20)]
    process = ManagedProcess(name, command, env=ros_environment(domain_id),
                             log_dir=tmp_path / 'logs', wall_limit=wall_limit)
    return process.start(), out


def finish(process, out, wall_limit):
    """Wait for ``ofc-loop`` to end and return its summary."""
    code = process.wait(wall_limit)
    process.stop(timeout=5.0)
    assert code == 0, process.log_text()
    return json.loads((out / 'summary.json').read_text())


def run_loop(tmp_path, request, name, *options, wall_limit):
    domain_id = allocate_domain_id(request.node.nodeid)
    process, out = start_loop(tmp_path, name, domain_id, *options, wall_limit=wall_limit)
    return finish(process, out, wall_limit), out


def stamps_and_log_times(bag, topic):
    """Return ``(header stamp, log time)`` [ns] of each message of a topic."""
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
              for m in bag_tools.read_topic(bag, topic)]
    return list(zip(stamps, bag_tools.log_times(bag)[topic]))


def assert_one_time_base(bag, low_ns, high_ns):
    """Check that every message is logged within [low_ns, high_ns]: one time base."""
    times = bag_tools.log_times(bag)
    outside = {topic: [t for t in stamps if not low_ns <= t <= high_ns]
               for topic, stamps in times.items()}
    assert not any(outside.values()), {t: (len(o), o[:3]) for t, o in outside.items() if o}
    return times


def assert_latched_topics_are_offered_latched(bag):
    """Check that the bag keeps each topic's offered QoS, so a replay keeps the latching."""
    offered = bag_tools.offered_qos(bag)
    for topic in ('/reference_trajectory', '/emergency_stop'):
        assert offered[topic], f'no offered QoS recorded for {topic}'
        assert {(q.reliability.name, q.durability.name) for q in offered[topic]} == {
            ('RELIABLE', 'TRANSIENT_LOCAL')}, (topic, offered[topic])
    for topic in ('/pose', '/wheel_torque', '/state_estimate'):
        assert offered[topic], f'no offered QoS recorded for {topic}'
        assert {q.durability.name for q in offered[topic]} == {'VOLATILE'}, offered[topic]


@pytest.mark.parametrize('scenario, rows', [('paper-1', 6001), ('paper-2', 10001)])
def test_lockstep_loop_matches_the_library_sampled_run(tmp_path, request, scenario, rows):
    summary, out = run_loop(tmp_path, request, scenario, '--scenario', scenario, '--quiet',
                            wall_limit=600)
    comparison = summary['versus_library_sampled']
    assert summary['status'] == 'complete'
    assert comparison['rows_compared'] == comparison['rows_library'] == rows
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']
    assert summary['all_finite']
    # The file written, not only the rows compared in memory: every step, every column.
    written = read_csv(out / 'trajectory.csv')
    assert list(written)[:len(TRAJECTORY_COLUMNS)] == list(TRAJECTORY_COLUMNS)
    assert written['t'].size == rows and written['t'][-1] == pytest.approx((rows - 1) / 100)
    for name in PLOT_FILES:
        check_png(out / name)
    with Reader(out / 'bag') as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
    assert counts['/reference_trajectory'] > 0
    # Not the unstamped copy of wheel_torque: subscribed, it was a second publish per step.
    assert '/effort_controller/commands' not in counts and \
        '/effort_controller/commands' not in summary['messages']
    # The loop's own pace, as the plant saw it (from its first step to its last), over less
    # than the whole run's wall time.
    pace = summary['loop_pace']
    plant = re.search(r'(\d+) steps in ([\d.]+) s wall, ([\d.]+) steps/s',
                      (out / 'logs' / 'plant_simulator.stderr.log').read_text())
    assert int(plant[1]) == rows, plant[0]
    assert pace['seconds'] == pytest.approx(float(plant[2]), rel=0.05, abs=0.05), plant[0]
    assert pace['seconds'] < rows / summary['steps_per_second']
    # Every step once; a stall longer than lockstep.resend_period (a loaded machine) makes the
    # plant send its pose again, and the controller its torque: the same stamps again.
    final_ns = (rows - 1) * 10_000_000
    assert_one_time_base(out / 'bag', 0, final_ns + CLOCK_LEAD_LIMIT_NS)
    for topic in ('/pose', '/wheel_torque'):
        pairs = stamps_and_log_times(out / 'bag', topic)
        assert {stamp for stamp, _ in pairs} == set(range(0, final_ns + 1, 10_000_000))
        # Simulated time throughout, each message at its own stamp.
        assert [(stamp, t) for stamp, t in pairs if stamp != t] == []
    assert_latched_topics_are_offered_latched(out / 'bag')


def test_realtime_loop_at_200_hz_converges(tmp_path, request):
    started_ns = time.time_ns()
    summary, out = run_loop(tmp_path, request, 'realtime', '--scenario', 'paper-1', '--clock',
                            'realtime', '--rate', '200', '--duration', '12', '--quiet',
                            wall_limit=120)
    # The wall clock throughout, within the run.
    assert_one_time_base(out / 'bag', started_ns, time.time_ns())
    assert_latched_topics_are_offered_latched(out / 'bag')
    assert summary['status'] == 'complete'
    # The rows span the run, by their stamps. How many periods got a torque depends on the
    # machine's load (a missed period has no row), so it is no pass criterion here;
    # bench/loop_bench.py measures it.
    assert summary['rows'] > 12 * 200 // 4
    assert summary['duration'] > 12 - 0.05
    errors = summary['err_norm_at']
    assert errors['10'] < 0.1 * errors['1']
    assert summary['final']['err_norm'] < 0.1
    assert summary['all_finite']
    # In real time a robot's effort controller may take the array: it is in the bag.
    assert summary['messages']['/effort_controller/commands'] > 0


def test_two_robots_in_two_namespaces_do_not_talk_to_each_other(tmp_path, request):
    domain_id = allocate_domain_id(request.node.nodeid)
    runs = [start_loop(tmp_path, name, domain_id, '--scenario', scenario, '--namespace', name,
                       '--duration', '4', '--quiet', wall_limit=240)
            for name, scenario in (('robot1', 'paper-1'), ('robot2', 'paper-2'))]
    for process, out in runs:
        summary = finish(process, out, 240)
        assert summary['namespace'] == out.name
        comparison = summary['versus_library_sampled']
        assert comparison['rows_compared'] == 401
        assert comparison['max_abs_difference'] < 1e-9
        with Reader(out / 'bag') as bag:
            topics = {c.topic for c in bag.connections}
        assert f'/{out.name}/pose' in topics and f'/{out.name}/clock' in topics


def test_ctrl_c_stops_the_nodes_and_keeps_the_bag(tmp_path, request):
    domain_id = allocate_domain_id(request.node.nodeid)
    wall_limit = 300
    # In real time a run of an hour cannot end before the Ctrl-C, however fast the machine;
    # it is sent once a progress line shows that the loop runs (simulated time past 1 s).
    process, out = start_loop(tmp_path, 'interrupted', domain_id, '--scenario', 'paper-2',
                              '--clock', 'realtime', '--duration', '3600',
                              wall_limit=wall_limit)
    progress = re.compile(r't = +[1-9][0-9.]* /')
    deadline = time.monotonic() + wall_limit - 60
    while process.running and time.monotonic() < deadline and \
            not progress.search(process.log_text('stdout')):
        time.sleep(0.1)
    assert process.running and progress.search(process.log_text('stdout')), \
        process.log_text()
    process.send_signal(signal.SIGINT)
    code = process.wait(60)
    process.stop(timeout=5.0)
    assert code == 130, process.log_text()
    assert 'interrupted; the nodes are stopped' in process.log_text('stderr')
    with Reader(out / 'bag') as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
    assert counts['/pose'] > 0


def test_loop_compares_with_the_parameters_the_nodes_ran_with(tmp_path, request):
    """
    An edited copy of paper_1.yaml, plus a gain set on the command line only.

    The nodes run with both; the comparison with the library and the recomputed columns must
    use them too (read back from the nodes), not the file as the library reads it.
    """
    text = (pathlib.Path(resolve_config('paper-1'))).read_text()
    for old, new in (('      c1: 2.0', '      c1: 3.0'), ('      lambda2: 0.1\n', '')):
        assert old in text
        text = text.replace(old, new)
    edited = tmp_path / 'edited.yaml'
    edited.write_text(text)
    summary, _ = run_loop(tmp_path, request, 'edited', '--scenario', str(edited), '--duration',
                          '2', '--set', 'controller.gains.lambda2=0.25', '--quiet',
                          wall_limit=300)
    assert summary['parameters_source'] == 'nodes'
    gains = summary['parameters']['controller_gains']
    assert (gains['c1'], gains['lambda2']) == (3.0, 0.25)
    comparison = summary['versus_library_sampled']
    assert comparison['rows_compared'] == comparison['rows_library'] == 201
    assert set(comparison['by_column']) == set(TRAJECTORY_COLUMNS) - {'t'}
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']


def test_the_robot_layout_runs_the_three_nodes_in_ofc_robot_as_the_library(tmp_path, request):
    """``--layout robot``: the plant beside ``ofc-robot``, with a namespace and an override."""
    summary, out = run_loop(tmp_path, request, 'robot', '--scenario', 'paper-2', '--layout',
                            'robot', '--namespace', 'r1', '--duration', '3', '--set',
                            'controller.gains.lambda2=0.25', '--quiet', wall_limit=300)
    assert summary['layout'] == 'robot'
    # Two processes, each ended as it should, and their logs.
    assert summary['node_exit_codes'] == {'robot': 0, 'plant_simulator': 0}
    assert {p.name for p in (out / 'logs').glob('*.stderr.log')} == {
        'robot.stderr.log', 'plant_simulator.stderr.log'}
    # The override reached the hosted controller (read back from the node).
    assert summary['parameters_source'] == 'nodes'
    assert summary['parameters']['controller_gains']['lambda2'] == 0.25
    comparison = summary['versus_library_sampled']
    assert comparison['rows_compared'] == comparison['rows_library'] == 301
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']
    with Reader(out / 'bag') as bag:
        topics = {c.topic for c in bag.connections}
    assert {'/r1/pose', '/r1/wheel_torque', '/r1/state_estimate'} <= topics


def test_ofc_robot_hosts_the_nodes_that_the_robot_layout_says():
    from ofc_nodes.robot import NODE_CLASSES
    assert tuple(c.__module__ for c in NODE_CLASSES) == tuple(
        f'ofc_nodes.{node}' for node in ROBOT_NODES)


@pytest.mark.parametrize('option', ['--restart', '--respawn'])
@pytest.mark.parametrize('node', ROBOT_NODES)
def test_a_hosted_node_cannot_be_restarted_alone_in_the_robot_layout(
        tmp_path, capsys, option, node):
    # Short and bounded: were the check gone, the run would start.
    code = loop_main(['--scenario', 'paper-1', '--layout', 'robot', option, f'{node}@0.5+0.2',
                      '--duration', '1', '--timeout', '60', '--out', str(tmp_path / 'out')])
    assert code == 2
    assert f'with --layout robot, {node} shares' in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()
