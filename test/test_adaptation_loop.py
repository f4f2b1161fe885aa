"""
Multi-process test of the adaptation extension (issue 18): the nodes against a robot 20 % off.

``ofc-loop`` starts the four nodes in real time from one parameter file: paper-1, with the
plant simulator's own ``robot`` section 20 % off the robot that the observer and the
controller know (``d11`` +20 %, ``d22`` -20 %, ``m_c`` +20 %, ``I_c`` -20 %). With
``adaptation.method: regressor`` the loop converges; with the paper's law it misses. The
verdicts come from the recorded stamps (the recorder's rows), never from the wall clock. In
lockstep the same nodes take the library's steps (``simulate_sampled``) to round-off.
"""

import json
import sys

from ofc_nodes.tools import bag_tools
from ofc_nodes.tools.processes import allocate_domain_id, ManagedProcess, ros_environment
from ofc_robot.adaptation import AdaptationSettings, ESTIMATE_NAMES
from ofc_robot.resources import resolve_config
import pytest
import yaml

DURATION = 18.0  # [s] of the reference's time
PLANT_ROBOT = {'d11': 12.0, 'd22': 8.0, 'm_c': 36.0, 'I_c': 12.5}


def write_scenario(tmp_path, method, disturbance=None):
    """Write paper-1 with the plant 20 % off and the adaptation ``method``; return its path."""
    # Edited as text: a YAML dump would write the event field y bare, which ROS reads as true.
    text = resolve_config('paper-1').read_text()
    plant = {'robot': dict(PLANT_ROBOT)}
    if disturbance:
        plant['disturbance'] = disturbance
    sections = {'/**': {'adaptation': {'method': method}}, '/**/plant_simulator': plant}
    for section, values in sections.items():
        head = f'{section}:\n  ros__parameters:\n'
        assert text.count(head) == 1, section
        lines = ''.join(f'    {json.dumps(key)}: {json.dumps(value)}\n'
                        for key, value in values.items())
        text = text.replace(head, head + lines)
    path = tmp_path / f'{method}.yaml'
    path.write_text(text)
    assert yaml.safe_load(text)['/**/plant_simulator']['ros__parameters']['robot'] == PLANT_ROBOT
    return path


def run_loop(tmp_path, request, method, clock='realtime', duration=DURATION, wall_limit=240,
             disturbance=None):
    """Run ``ofc-loop`` on the mismatched plant; return its summary and output folder."""
    path = write_scenario(tmp_path, method, disturbance)
    out = tmp_path / method
    domain_id = allocate_domain_id(f'{request.node.nodeid}-{method}')
    command = [sys.executable, '-m', 'ofc_nodes.tools.loop', '--scenario', str(path),
               '--clock', clock, '--duration', str(duration), '--quiet', '--out',
               str(out), '--domain-id', str(domain_id), '--timeout', str(wall_limit - 20)]
    process = ManagedProcess(method, command, env=ros_environment(domain_id),
                             log_dir=tmp_path / f'logs-{method}', wall_limit=wall_limit)
    process.start()
    code = process.wait(wall_limit)
    process.stop(timeout=5.0)
    assert code == 0, process.log_text()
    return json.loads((out / 'summary.json').read_text()), out


@pytest.mark.timeout(600)
def test_the_extension_converges_on_a_robot_20_percent_off_where_the_law_misses(
        tmp_path, request):
    assert yaml.safe_load(resolve_config('paper-1').read_text())['/**']['ros__parameters'][
        'robot']['d11'] == 10.0
    paper, _ = run_loop(tmp_path, request, 'off')
    adaptive, out = run_loop(tmp_path, request, 'regressor')
    for summary in (paper, adaptive):
        assert summary['status'] == 'complete'
        assert summary['all_finite']
        # Most periods were recorded, by their stamps: the run covered the reference's time.
        assert summary['rows'] > 0.8 * DURATION * 100
    assert paper['final']['err_norm'] > 0.2
    assert adaptive['final']['err_norm'] < 0.05
    # The observer published its estimates, inside their bounds, moving towards the plant.
    settings = AdaptationSettings(method='regressor')
    reports = [list(m.data) for m in bag_tools.read_topic(out / 'bag', '/adaptation')]
    assert len(reports) > 0.8 * DURATION * 100
    for report in reports:
        for value, (low, high) in zip(report, settings.bounds()):
            assert low <= value <= high
        assert report[4:12] == [low for low, _ in settings.bounds()] + [
            high for _, high in settings.bounds()]
    final = dict(zip(ESTIMATE_NAMES, reports[-1]))
    assert final['d11'] > 10.5 and final['d22'] < 9.9
    # ... and in /diagnostics.
    statuses = [status for array in bag_tools.read_topic(out / 'bag', '/diagnostics')
                for status in array.status if status.name.endswith('observer')]
    keys = {value.key for status in statuses for value in status.values}
    assert {f'adaptation {name}' for name in ESTIMATE_NAMES} <= keys


@pytest.mark.timeout(600)
def test_lockstep_nodes_with_the_extension_are_the_library_run(tmp_path, request):
    """In lockstep the nodes take the library's steps, estimates included (12 s: 4 adapting)."""
    # The plant simulator's slope and Coulomb friction too: the library's plant has them.
    summary, _ = run_loop(tmp_path, request, 'regressor', clock='lockstep', duration=12.0,
                          disturbance={'slope_angle': 0.05, 'coulomb_torque': [1.0, 2.0]})
    comparison = summary['versus_library_sampled']
    assert summary['status'] == 'complete'
    assert comparison['rows_compared'] == comparison['rows_library'] == 1201
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']
