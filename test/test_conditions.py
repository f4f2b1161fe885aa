"""
ofc-check: the paper's conditions per scenario file, each made to fail by violating it.

The expected table of the shipped files is written down here (EXPECTED) and in
docs/derivations.md, section 13; test/data/infeasible_torque.yaml is the deliberately
infeasible example.
"""

import copy
import json
import math
from pathlib import Path
import re

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.qos import LATCHED_QOS
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.reference_message import to_message
from ofc_robot.check_cli import main, torque_limit_of
from ofc_robot.conditions import (bounded_reference_condition, check_scenario, excitation_case,
                                  k_bound_condition, reference_torques, sample_reference)
from ofc_robot.controller import ControllerGains
from ofc_robot.model import plant_derivative, RobotModel
from ofc_robot.reference import (ConstantTwist, FigureEight, make_profile, TanhStop,
                                 VirtualRobot)
from ofc_robot.resources import source_config_dir
from ofc_robot.scenario import load_document, load_scenario, parse_parameters
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from trajectory_msgs.msg import MultiDOFJointTrajectory
import yaml

DATA = Path(__file__).resolve().parent / 'data'
INFEASIBLE = DATA / 'infeasible_torque.yaml'
CONDITIONS = ('k_bound', 'k_horizon', 'q02_positive_definite', 'observer_decay',
              'bounded_reference', 'excitation', 'theorem_1_lambdas', 'torque')
# The expected table: every shipped file passes every condition, with the case of Assumption 1
# that holds at the end of its horizon.
EXPECTED_CASE = {'circle.yaml': 'C3', 'expression.yaml': 'C3', 'figure_eight.yaml': 'C3',
                 'goals.yaml': 'C1', 'goals_wait.yaml': 'C1', 'identify.yaml': 'C3',
                 'path.yaml': 'C1',
                 'line.yaml': 'C3', 'paper_1.yaml': 'C1', 'paper_2.yaml': 'C2',
                 'parking.yaml': 'C1'}
EXPECTED = {name: dict.fromkeys(CONDITIONS, 'PASS') for name in EXPECTED_CASE}
EXPECTED['infeasible_torque.yaml'] = {**dict.fromkeys(CONDITIONS, 'PASS'), 'torque': 'FAIL'}


def run_check(capsys, *argv):
    """Run ``ofc-check --json`` in process; return the exit code and the reports."""
    code = main([*argv, '--json'])
    out = capsys.readouterr().out
    return code, (json.loads(out) if out else None)


def statuses(report):
    """Return ``{condition: PASS or FAIL}`` of one file's report."""
    return {c['name']: c['status'] for c in report['conditions']}


def paper_1_document(section=None, **parameters):
    """Return config/paper_1.yaml as a document, with dotted parameters set in one section."""
    document = copy.deepcopy(load_document('paper_1')[1])
    for name, value in parameters.items():
        target = document[section if section == '/**' else f'/**/{section}']['ros__parameters']
        *parents, leaf = name.split('.')
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = value
    return document


def failures(document, torque_limit=200.0):
    """Return the conditions of a document that fail, and all results by name."""
    scenario, _ = parse_parameters(document, 'test', check_k_bound=False)
    results = {r.name: r for r in check_scenario(scenario, torque_limit)}
    return {name for name, r in results.items() if not r.passed}, results


@pytest.mark.parametrize('path', sorted(source_config_dir().glob('*.yaml')) + [INFEASIBLE],
                         ids=lambda path: path.name)
def test_every_config_file_gives_its_expected_table(capsys, path):
    code, reports = run_check(capsys, str(path))
    assert code == (0 if set(EXPECTED[path.name].values()) == {'PASS'} else 1)
    assert statuses(reports[0]) == EXPECTED[path.name]
    if path.name in EXPECTED_CASE:
        excitation = next(c for c in reports[0]['conditions'] if c['name'] == 'excitation')
        assert excitation['values']['case'] == EXPECTED_CASE[path.name]


def test_the_expected_table_names_every_shipped_file():
    assert {p.name for p in source_config_dir().glob('*.yaml')} == set(EXPECTED_CASE)


def test_the_infeasible_reference_needs_67_n_m_against_40(capsys):
    code, reports = run_check(capsys, str(INFEASIBLE))
    torque = next(c for c in reports[0]['conditions'] if c['name'] == 'torque')
    assert code == 1
    assert reports[0]['torque_limit'] == 40.0
    # At t = 0, v_d = 0.5 (tanh(20) + 1) = 1 m/s: the damping alone takes d11 v / r.
    assert torque['values']['max |tau_d| [N m]'] == pytest.approx(10.0 * 1.0 / 0.15, rel=1e-6)
    assert torque['values']['at t [s]'] == 0.0


# Each condition violated on purpose, and every condition that then fails (k_horizon cannot
# fail alone: k* bounds |k(t)|; a broken Q02 leaves no decay rate; no case of Assumption 1
# leaves no lambda_i for Theorem 1).
VIOLATIONS = {
    'k_bound': (('controller', {'gains.lambda1': 0.46}, ('reference', {'profile': {
        'type': 'expression', 'v_d': '1 - cos(0.5*t)', 'w_d': '0'}})), {'k_bound'}),
    'k_horizon': (('controller', {'gains.lambda1': 0.95}), {'k_bound', 'k_horizon'}),
    'q02_positive_definite': (('/**', {'observer_gains.p02': [1.0, 1e4]}),
                              {'q02_positive_definite', 'observer_decay'}),
    'observer_decay': (('/**', {'observer_gains.k01': [0.01, 0.01, 0.01]}), {'observer_decay'}),
    'bounded_reference': (('reference', {'profile': {'type': 'expression', 'v_d': '0',
                                                     'w_d': '0.01*t'}}), {'bounded_reference'}),
    'excitation': (('reference', {'profile': {'type': 'expression', 'v_d': '0',
                                              'w_d': '0.2*sin(0.3*t)'}}),
                   {'excitation', 'theorem_1_lambdas'}),
    'theorem_1_lambdas (46)': (('reference', {'profile': {'type': 'line', 'speed': 0.1}}),
                               {'theorem_1_lambdas'}),
    'theorem_1_lambdas (43)': (('reference', {'profile': {'type': 'spin', 'yaw_rate': 0.04}}),
                               {'theorem_1_lambdas'}),
}


def violated_document(edits):
    """Apply ``(section, parameters)`` edits, possibly followed by a nested second one."""
    section, parameters, *more = edits
    document = paper_1_document(section, **parameters)
    for other_section, other in more:
        document[f'/**/{other_section}']['ros__parameters'].update(other)
    return document


@pytest.mark.parametrize('name', list(VIOLATIONS) + ['torque'])
def test_each_condition_fails_when_violated(name):
    if name == 'torque':
        failing, results = failures(load_document(INFEASIBLE)[1], torque_limit=40.0)
        expected = {'torque'}
    else:
        edits, expected = VIOLATIONS[name]
        failing, results = failures(violated_document(edits))
    assert failing == expected
    assert name.split()[0] in failing
    # The paper's scenario passes them all: the violation is what fails.
    assert not failures(paper_1_document())[0]


def test_violations_report_the_numbers():
    _, results = failures(violated_document(VIOLATIONS['k_bound'][0]))
    # k* = lambda1 v_d,max + lambda2 = 0.46 * 2 + 0.1; k(t) = 0.46 + 0.36 cos(0.5 t) <= 0.82.
    assert results['k_bound'].values['k*'] == pytest.approx(1.02)
    assert results['k_horizon'].values['max |k(t)|'] == pytest.approx(0.82, abs=1e-6)
    _, results = failures(violated_document(VIOLATIONS['theorem_1_lambdas (46)'][0]))
    # lambda1 mu31 - lambda2 v_d,max = 0.5 * 0.01 - 0.1 * 0.1.
    assert results['theorem_1_lambdas'].values['lambda1 mu31 - lambda2 v_d_max'] == \
        pytest.approx(-0.005)
    _, results = failures(violated_document(VIOLATIONS['theorem_1_lambdas (43)'][0]))
    # lambda2 lambda3 / sqrt(1 - 0.1^2) = 0.0503 against mu22 = 0.04.
    assert results['theorem_1_lambdas'].values['lambda2 lambda3 / sqrt(1 - k*^2)'] == \
        pytest.approx(0.05 / math.sqrt(0.99))
    _, results = failures(violated_document(VIOLATIONS['q02_positive_definite'][0]))
    assert results['q02_positive_definite'].values['min eigenvalue of Q02 [1/s]'] == \
        pytest.approx(-141.1, abs=0.1)
    _, results = failures(violated_document(VIOLATIONS['observer_decay'][0]))
    # sigma_0 = min(K01 P01) / max(P) = 0.01; exp(-0.01 t) = 0.01 at t = 100 ln 10.
    assert results['observer_decay'].values['settling time [s]'] == \
        pytest.approx(100.0 * math.log(100.0))


def test_paper_values():
    _, results = failures(paper_1_document())
    # docs/derivations.md, section 4: Q02 = 2 D_eta, eigenvalues 50.749 and 54.795; sigma_0 = 1.
    assert results['q02_positive_definite'].values['min eigenvalue of Q02 [1/s]'] == \
        pytest.approx(50.749, abs=1e-3)
    assert results['observer_decay'].values['sigma_0 [1/s]'] == pytest.approx(1.0)
    assert results['k_bound'].values['k*'] == pytest.approx(0.6)
    assert results['k_horizon'].values['max |k(t)|'] == pytest.approx(0.6, abs=1e-6)


def test_reference_torques_are_the_inverse_of_model_1():
    model = RobotModel()
    grid = sample_reference(FigureEight(0.3, 40.0), 40.0, 0.5)
    torques = reference_torques(model, grid)
    for index in range(0, grid.t.size, 7):
        omega = model.body_to_wheel(grid.v_d[index], grid.w_d[index])
        derivative = plant_derivative(model, 0.3, *omega, *torques[index])
        expected = model.body_to_wheel(grid.v_d_dot[index], grid.w_d_dot[index])
        np.testing.assert_allclose(derivative[3:], expected, atol=1e-9)


def test_assumption_1_constants():
    circle = excitation_case(sample_reference(ConstantTwist(0.4, 0.2), 60.0, 0.01))
    assert (circle.case, circle.since) == ('C3', 0.0)
    assert circle.mu31 == pytest.approx(0.16) and circle.mu32 == pytest.approx(0.0, abs=1e-9)
    spin = excitation_case(sample_reference(ConstantTwist(0.0, -0.2), 60.0, 0.01))
    assert (spin.case, spin.mu22, spin.mu21) == ('C2', pytest.approx(0.2), 0.0)
    parked = excitation_case(sample_reference(TanhStop(0.5, 20.0), 60.0, 0.01))
    # Tracking, then at rest: C1 from about t_s on, mu11 = int v_d = 0.5 (60 + log cosh 20
    # - log cosh 40) = 20 m.
    assert parked.case == 'C1' and 20.0 < parked.since < 25.0
    assert parked.mu11 == pytest.approx(20.0, abs=1e-3)
    # A ramp up to 0.4 m/s: C3 with mu31 = 0.16, and the slow start in mu32.
    ramp = excitation_case(sample_reference(make_profile(
        {'type': 'expression', 'v_d': '0.2*(1 + tanh(t - 5))', 'w_d': '0'}), 40.0, 0.01))
    assert ramp.mu31 == pytest.approx(0.16, rel=1e-6) and ramp.mu32 > 0.5


def test_a_non_finite_reference_fails_the_reference_conditions():
    profile = make_profile({'type': 'expression', 'v_d': '1/(t - 3)', 'w_d': '0',
                            'v_d_max': 0.5})
    grid = sample_reference(profile, 10.0, 0.5)
    assert not grid.finite and 't=3.0' in grid.error
    scenario, _ = parse_parameters(paper_1_document(), 'test')
    results = check_scenario(scenario.with_changes(profile={
        'type': 'expression', 'v_d': '1/(t - 3)', 'w_d': '0', 'v_d_max': 0.5}), step=0.5)
    on_the_grid = {'k_horizon', 'bounded_reference', 'excitation', 'theorem_1_lambdas',
                   'torque'}
    for result in results:
        if result.name in on_the_grid:
            assert not result.passed and 'not finite' in result.explanation


def test_ofc_sim_still_rejects_a_broken_k_bound_and_ofc_check_reports_it(capsys, tmp_path):
    document = paper_1_document('controller', **{'gains.lambda1': 0.95})
    with pytest.raises(ValueError, match='k\\* ='):
        parse_parameters(document, 'test')
    path = tmp_path / 'fast_gains.yaml'
    path.write_text(yaml.safe_dump(document))
    code, reports = run_check(capsys, str(path))
    assert code == 1 and statuses(reports[0])['k_bound'] == 'FAIL'


def test_k_bound_is_strict():
    assert not k_bound_condition(ControllerGains(lambda1=0.9, lambda2=0.1), 1.0).passed
    assert k_bound_condition(ControllerGains(lambda1=0.89, lambda2=0.1), 1.0).passed


def test_cli_table_several_files_and_the_torque_limit_option(capsys):
    assert main(['--scenario', 'paper-1', str(source_config_dir() / 'parking.yaml')]) == 0
    out = capsys.readouterr().out
    assert out.count('): PASS') == 2 and 'FAIL' not in out
    code, reports = run_check(capsys, '--scenario', 'paper-1', '--torque-limit', '40')
    assert code == 1 and statuses(reports[0])['torque'] == 'FAIL'
    assert main(['paper-1', str(INFEASIBLE)]) == 1
    assert 'torque_limit 40 N m): FAIL' in capsys.readouterr().out


@pytest.mark.parametrize('text, message', [
    ('/**: [1, 2\n', 'malformed YAML'),
    ('/**/planner:\n  ros__parameters: {}\n', 'unknown or repeated section'),
    ('/**/controller:\n  ros__parameters:\n    gains: {c9: 1.0}\n', 'c9'),
])
def test_a_bad_file_exits_2_with_a_message(capsys, tmp_path, text, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    assert main([str(path)]) == 2
    assert message in capsys.readouterr().err


def test_missing_file_and_no_file_exit_2(capsys):
    assert main(['no_such_scenario']) == 2
    assert 'no_such_scenario' in capsys.readouterr().err
    assert main([]) == 2
    assert 'at least one' in capsys.readouterr().err
    assert main(['paper-1', '--window', '0']) == 2
    assert 'window' in capsys.readouterr().err


@pytest.mark.parametrize('flags, message', [
    (['--window', '1e9'],
     r'window must be at most half the horizon \(30 s of 60 s\), got 1000000000.0 s'),
    (['--window', '30.001'], 'window must be at most half the horizon'),
    (['--step', '100'], r'step must be below the window \(15 s\), got 100'),
    (['--step', '15'], r'step must be below the window \(15 s\), got 15'),
    (['--window', '2', '--step', '2'], r'step must be below the window \(2 s\)'),
])
def test_a_window_above_half_the_horizon_or_a_step_not_below_it_exits_2(
        capsys, flags, message):
    assert load_scenario('paper-1').duration == 60.0
    assert main(['paper-1', *flags]) == 2
    captured = capsys.readouterr()
    assert re.search(message, captured.err) and captured.out == ''
    # The largest window allowed is half the horizon; a step just below the window runs.
    # paper-1 passes with either, and the window given is the one the excitation check used.
    for flags, window in ((['--window', '30'], 30.0),
                          (['--step', '0.5', '--window', '0.6'], 0.6)):
        assert main(['paper-1', *flags, '--json']) == 0
        [report] = json.loads(capsys.readouterr().out)
        excitation = next(c for c in report['conditions'] if c['name'] == 'excitation')
        assert excitation['values']['window [s]'] == window, excitation


def test_torque_limit_of_a_document():
    assert torque_limit_of(load_document(INFEASIBLE)[1]) == 40.0
    assert torque_limit_of(load_document('paper_1')[1]) == 200.0
    document = {'plant_simulator': {'ros__parameters': {'torque_limit': 30.0}},
                '/ns/controller': {'ros__parameters': {'torque_limit': 50.0}},
                '/**/observer': {'ros__parameters': {'torque_limit': 10.0}}}
    assert torque_limit_of(document) == 30.0


def condition_status(h, key):
    """Return the latest published ``(level, value)`` of a condition key, or ``None``."""
    name = h.node.get_fully_qualified_name()
    for array in reversed(h.received['/diagnostics']):
        for status in array.status:
            values = {v.key: v.value for v in status.values}
            if status.name == name and key in values:
                return status.level, values[key], status.message
    return None


@pytest.mark.parametrize('node_class, section, parameters, condition', [
    (ReferenceNode, '/**/reference', {'profile': {'type': 'expression', 'v_d': '0',
                                                  'w_d': '0.2*sin(0.3*t)'}}, 'excitation'),
    (ObserverNode, '/**', {'observer_gains': {'k01': [0.01, 0.01, 0.01]}}, 'observer_decay'),
])
def test_a_failing_condition_is_an_error_in_diagnostics(harness, tmp_path, node_class, section,
                                                        parameters, condition):
    path = tmp_path / 'failing.yaml'
    path.write_text(yaml.safe_dump({section: {'ros__parameters': parameters}}))
    h = harness(node_class, params_file=str(path))
    h.listen(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    key = f'condition {condition}'
    assert h.spin_until(lambda: condition_status(h, key) is not None, 30.0)
    level, value, message = condition_status(h, key)
    assert level == DiagnosticStatus.ERROR
    assert value.startswith('FAIL') and f'{condition} (' in message
    if condition == 'observer_decay':
        # The observer gains are one value for the observer and the controller: read-only, so
        # a restart with a repaired file repairs it, not a change on one node.
        (result,) = h.node.set_parameters([Parameter('observer_gains.k01', value=[1.0] * 3)])
        assert not result.successful and 'read-only' in result.reason
        assert h.node.diagnostics.values[key].startswith('FAIL')
        return
    # An accepted change that repairs it is checked again, off the executor's thread.
    assert h.node.set_parameters([Parameter('profile.type', value='parking')])[0].successful
    assert h.spin_until(lambda: h.node.diagnostics.values[key].startswith('PASS'))
    assert key not in h.node.diagnostics.check()


def test_a_known_profile_is_judged_on_its_definition_not_a_short_horizon():
    # paper-1 over 10 s: tanh(t_s - t) still grows in [7.5, 10] s, yet tanh_stop is bounded
    # for every t by its formula (issue #20 C6: a false ERROR on `ofc-loop --duration 10`).
    scenario = load_scenario('paper-1').with_changes(duration=10.0)
    result = {r.name: r for r in check_scenario(scenario)}['bounded_reference']
    assert result.status == 'PASS', result.explanation
    grid = sample_reference(scenario.make_profile(), 10.0)
    assert bounded_reference_condition(grid).status == 'UNDECIDED'


def test_growth_of_a_numerical_profile_is_undecided_not_failed():
    _, results = failures(violated_document(VIOLATIONS['bounded_reference'][0]))
    result = results['bounded_reference']
    assert (result.passed, result.decided, result.status) == (False, False, 'UNDECIDED')
    assert result.explanation.startswith('cannot judge yet: w_d still grow')


@pytest.mark.parametrize('parameters, status, level', [
    ({'profile': {'type': 'tanh_stop', 'speed': 0.5, 't_s': 20.0}}, 'PASS', None),
    ({'profile': {'type': 'expression', 'v_d': '0', 'w_d': '0.01*t'}}, 'UNDECIDED',
     DiagnosticStatus.WARN),
])
def test_the_reference_node_never_reports_an_undecided_bound_as_an_error(
        harness, tmp_path, parameters, status, level):
    path = tmp_path / 'short.yaml'
    path.write_text(yaml.safe_dump({
        '/**': {'ros__parameters': {'scenario': {'duration': 10.0}}},
        '/**/reference': {'ros__parameters': parameters}}))
    h = harness(ReferenceNode, params_file=str(path))
    h.listen(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    key = 'condition bounded_reference'
    assert h.spin_until(lambda: condition_status(h, key) is not None, 30.0)
    found_level, value, message = condition_status(h, key)
    assert value.startswith(status), value
    if level is None:
        assert key not in h.node.diagnostics.conditions
    else:
        assert h.node.diagnostics.conditions[key][0] == level
        assert found_level == level and 'cannot judge yet' in message


@pytest.mark.parametrize('node_class, conditions', [
    (ReferenceNode, ('bounded_reference', 'excitation')),
    (ObserverNode, ('q02_positive_definite', 'observer_decay')),
    (ControllerNode, ('k_bound',)),
])
def test_the_papers_scenario_passes_in_every_node(harness, node_class, conditions):
    h = harness(node_class)
    h.listen(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    keys = [f'condition {name}' for name in conditions]
    assert h.spin_until(lambda: all(condition_status(h, k) for k in keys), 30.0)
    for key in keys:
        assert condition_status(h, key)[1].startswith('PASS')
    assert not h.node.diagnostics.conditions


@pytest.mark.parametrize('torque_limit, status, level', [
    (40.0, 'FAIL', DiagnosticStatus.ERROR), (200.0, 'PASS', None)])
def test_the_controller_checks_the_torque_of_each_preview(harness, torque_limit, status, level):
    h = harness(ControllerNode, {'torque_limit': torque_limit})
    h.listen(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    reference = h.publisher(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    times = [i * 10_000_000 for i in range(50)]
    # 1 m/s straight: d11 v / r = 66.7 N m per wheel.
    robot = VirtualRobot(ConstantTwist(1.0, 0.0))
    reference.publish(to_message(0, times, [robot.sample(t / 1e9) for t in times], 'odom'))
    assert h.spin_until(lambda: condition_status(h, 'condition torque') is not None, 30.0)
    found_level, value, message = condition_status(h, 'condition torque')
    assert value.startswith(f'{status}: the reference alone needs 66.67 N m')
    if level is not None:
        assert found_level == level and 'torque ((1), torque_limit) fails' in message
    else:
        assert 'condition torque' not in h.node.diagnostics.conditions


def test_a_later_preview_too_hard_for_the_robot_is_reported_at_the_next_check(harness):
    """Previews after the first are checked together, off the hot path, none left out."""
    h = harness(ControllerNode, {'torque_limit': 40.0})
    reference = h.publisher(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    times = [i * 10_000_000 for i in range(50)]
    values = h.node.diagnostics.values
    # 0.1 m/s needs 6.7 N m per wheel, 1 m/s 66.7 N m: the second preview fails.
    for speed in (0.1, 1.0):
        robot = VirtualRobot(ConstantTwist(speed, 0.0))
        reference.publish(to_message(0, times, [robot.sample(t / 1e9) for t in times], 'odom'))
        if speed == 0.1:
            assert h.spin_until(lambda: values.get('condition torque', '').startswith('PASS'),
                                30.0)
    assert h.spin_until(lambda: 'condition torque' in h.node.diagnostics.conditions, 30.0)
    assert 'the reference alone needs 66.67 N m' in \
        h.node.diagnostics.conditions['condition torque'][1]
