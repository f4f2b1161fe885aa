"""
Multi-process closed-loop tests: ``ofc-loop`` starts the four nodes over DDS.

Each test has its own ROS domain, discovery stays on this host, and every process is stopped
by pid within a bound (``ofc_nodes.processes``).
"""

import json
import pathlib
import re
import signal
import sys
import time

from ofc_nodes.processes import allocate_domain_id, ManagedProcess, ros_environment
from ofc_robot.resources import resolve_config
from ofc_robot.simulation import TRAJECTORY_COLUMNS
import pytest
from rosbags.rosbag2 import Reader


def start_loop(tmp_path, name, domain_id, *options, wall_limit):
    """Start ``ofc-loop`` in its own process and return it with its output folder."""
    out = tmp_path / name
    command = [sys.executable, '-m', 'ofc_nodes.loop', *options, '--out', str(out),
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


@pytest.mark.parametrize('scenario, rows', [('paper-1', 6001), ('paper-2', 10001)])
def test_lockstep_loop_matches_the_library_sampled_run(tmp_path, request, scenario, rows):
    summary, out = run_loop(tmp_path, request, scenario, '--scenario', scenario, '--quiet',
                            wall_limit=600)
    comparison = summary['versus_library_sampled']
    assert summary['status'] == 'complete'
    assert comparison['rows_compared'] == comparison['rows_library'] == rows
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']
    assert summary['all_finite']
    for name in ('trajectory.csv', 'path.png', 'errors.png', 'errors_log.png', 'torques.png'):
        assert (out / name).stat().st_size > 0
    with Reader(out / 'bag') as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
    assert counts['/pose'] == rows and counts['/wheel_torque'] == rows
    assert counts['/reference_trajectory'] > 0


def test_realtime_loop_at_200_hz_converges(tmp_path, request):
    summary, _ = run_loop(tmp_path, request, 'realtime', '--scenario', 'paper-1', '--clock',
                          'realtime', '--rate', '200', '--duration', '12', '--quiet',
                          wall_limit=120)
    assert summary['status'] == 'complete'
    assert summary['rows'] > 0.9 * 12 * 200
    errors = summary['err_norm_at']
    assert errors['10'] < 0.1 * errors['1']
    assert summary['final']['err_norm'] < 0.1
    assert summary['all_finite']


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
    process, out = start_loop(tmp_path, 'interrupted', domain_id, '--scenario', 'paper-2',
                              wall_limit=120)
    for _ in range(600):  # until the loop has run a second of simulated time, at most 60 s
        if re.search(r't = +[1-9]', process.log_text('stdout')) or not process.running:
            break
        time.sleep(0.1)
    assert process.running, process.log_text()
    process.send_signal(signal.SIGINT)
    code = process.wait(30)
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
