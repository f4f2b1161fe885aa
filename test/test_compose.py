"""ofc-compose: what each node is started with, and one short run of its defaults."""

import re
import sys

from ofc_nodes.tools.compose import build_parser, main, NODE_CLASSES, node_settings
from ofc_nodes.tools.loop import build_parser as loop_parser
from ofc_nodes.tools.processes import allocate_domain_id, ManagedProcess, ros_environment
from ofc_robot.resources import resolve_config
import pytest
import yaml


def settings(*argv):
    return node_settings(build_parser().parse_args(list(argv)))


@pytest.mark.parametrize('scenario, rate, duration', [('circle', 200.0, 60.0),
                                                      ('paper-2', 100.0, 100.0)])
def test_the_rate_and_duration_are_the_scenario_files(scenario, rate, duration):
    started = settings('--scenario', scenario)
    assert [name for name, _, _ in started] == list(NODE_CLASSES)
    for _, _, overrides in started:
        assert overrides['rate_hz'] == rate
        assert overrides['scenario.duration'] == duration


def test_the_rate_and_duration_of_a_scenario_path(tmp_path):
    path = tmp_path / 'fast.yaml'
    document = yaml.safe_load(resolve_config('paper-1').read_text())
    document['/**']['ros__parameters']['rate_hz'] = 250.0
    document['/**']['ros__parameters']['scenario']['duration'] = 7.5
    path.write_text(yaml.safe_dump(document))
    for _, _, overrides in settings('--scenario', str(path), '--nodes', 'controller'):
        assert (overrides['rate_hz'], overrides['scenario.duration']) == (250.0, 7.5)


def test_the_command_line_wins_over_the_scenario_file():
    started = settings('--scenario', 'circle', '--rate', '50', '--duration', '0', '--robots',
                       '2', '--first', '3', '--nodes', 'controller', 'observer')
    assert [name for name, _, _ in started] == ['controller', 'observer'] * 2  # NODE_CLASSES'
    assert [arguments[arguments.index('-r') + 1] for _, arguments, _ in started] == \
        ['__ns:=/robot3'] * 2 + ['__ns:=/robot4'] * 2
    for _, _, overrides in started:
        assert overrides['rate_hz'] == 50.0
        assert overrides['scenario.duration'] == 0.0  # 0 (forever) is given, not missing


def test_the_clock_defaults_to_lockstep_as_ofc_loop():
    assert build_parser().parse_args(['--scenario', 'circle']).clock == \
        loop_parser().parse_args(['--scenario', 'circle', '--out', 'x']).clock == 'lockstep'
    started = {name: overrides for name, _, overrides in settings('--scenario', 'circle')}
    assert {overrides['clock_mode'] for overrides in started.values()} == {'lockstep'}
    assert started['controller']['use_sim_time'] is True
    assert started['plant_simulator']['expected_subscribers.clock'] == 3
    realtime = settings('--scenario', 'circle', '--clock', 'realtime')
    assert {overrides['clock_mode'] for _, _, overrides in realtime} == {'realtime'}


def test_the_help_names_the_default_clock(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert f'{parser.get_default("clock")} (default' in text


def test_an_unreadable_scenario_is_an_error(tmp_path, capsys):
    assert main(['--scenario', str(tmp_path / 'missing.yaml')]) == 2
    assert 'ofc-compose: error' in capsys.readouterr().err


def test_a_run_with_the_defaults_steps_at_the_scenarios_rate_in_lockstep_and_exits(tmp_path,
                                                                                   request):
    # circle is a 200 Hz scenario: 0.5 s is 100 periods, plus the one that crosses the end.
    # Counted steps, not wall time: the plant steps only when the torque arrives (lockstep).
    domain_id = allocate_domain_id(request.node.nodeid)
    command = [sys.executable, '-m', 'ofc_nodes.tools.compose', '--scenario', 'circle',
               '--duration', '0.5']
    process = ManagedProcess('compose', command, env=ros_environment(domain_id),
                             log_dir=tmp_path, wall_limit=240)
    with process.start():
        code = process.wait(240)
    log = process.log_text()
    assert code == 0, log
    assert 'running (lockstep)' in log
    finished = re.findall(r'finished at t = ([0-9.]+) s: (\d+) steps', log)
    assert finished == [('0.5', '101')], log
