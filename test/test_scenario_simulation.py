"""Tests of scenarios, the offline simulator in both modes, and ``ofc-sim``."""

import json
import math

import numpy as np
from ofc_robot import cli, resources
from ofc_robot.plotting import PLOT_FILES
from ofc_robot.resources import config_dir
from ofc_robot.scenario import load_scenario, scenario_from_node_values, scenario_from_parameters
from ofc_robot.simulation import read_csv, simulate, simulate_sampled, TRAJECTORY_COLUMNS
from ofc_robot.transform import unwrap_angle, wrap_angle
from plot_checks import capture_figures, check_plotted_data, check_png
import pytest
import yaml

REQUIRED_COLUMNS = ('t,x,y,phi,x_d,y_d,phi_d,x_e,y_e,phi_e,err_norm,obs_err_norm,v,w,v_hat,'
                    'w_hat,tau_1,tau_2').split(',')


PAPER_VALUES = {
    'paper-1': {'profile': {'type': 'tanh_stop', 'speed': 0.5, 't_s': 20.0}, 'duration': 60.0,
                'events': [{'time': 30.0, 'field': 'y', 'value': 1.5, 'mode': 'set'}]},
    'paper-2': {'profile': {'type': 'spin', 'yaw_rate': 0.2}, 'duration': 100.0, 'events': []},
}


@pytest.mark.parametrize('name', ['paper-1', 'paper-2'])
def test_config_files_hold_the_papers_section_v_values(name):
    """The YAML files are the only definition: check them against Section V, by hand."""
    data = load_scenario(name).to_dict()
    assert data['name'] == name
    for key, value in PAPER_VALUES[name].items():
        assert data[key] == value, key
    assert data['initial_pose'] == (-2.0, 2.0, -0.5)
    assert data['initial_estimate'] == (0.0,) * 5 and data['reference_pose'] == (0.0,) * 3
    assert data['controller_gains'] == {'c1': 2.0, 'c2': 2.0, 'c3': 2.0, 'c4': 2.0,
                                        'delta_v': 0.1, 'delta_w': 0.1, 'lambda1': 0.5,
                                        'lambda2': 0.1, 'lambda3': 0.5}
    assert data['observer_gains'] == {'k01': (1.0,) * 3, 'p01': (1.0,) * 3, 'p02': (1.0,) * 2}
    assert data['robot']['m_c'] == 30.0 and data['robot']['I_c'] == 15.625


def test_every_config_file_loads():
    names = sorted(p.stem for p in config_dir().glob('*.yaml'))
    assert {'paper_1', 'paper_2', 'circle', 'figure_eight', 'line', 'parking'} <= set(names)
    for name in names:
        load_scenario(name)


def test_paper_1_continuous_follows_the_paper():
    result = simulate(load_scenario('paper-1'), 'continuous')
    err = result.columns['err_norm']
    assert np.all(np.isfinite(err))
    assert result.value_at('err_norm', 0.0) == pytest.approx(math.sqrt(8.25))
    assert result.value_at('err_norm', 29.9) < 1e-3  # tracked, then parked
    assert result.value_at('err_norm', 30.1) == pytest.approx(1.5, abs=0.01)  # the impact
    # Regulation after the impact is slow (Section V, Fig. 4) but the error decreases.
    assert result.value_at('err_norm', 60.0) < result.value_at('err_norm', 30.1)
    assert result.value_at('obs_err_norm', 60.0) < 1e-6


def test_paper_2_turns_through_twenty_radians_and_converges():
    result = simulate(load_scenario('paper-2'), 'continuous')
    assert result.columns['phi_d'][-1] == pytest.approx(20.0)
    assert result.columns['phi'][-1] > 19.0
    err = result.columns['err_norm']
    assert err[-1] < 0.25
    checkpoints = [result.value_at('err_norm', t) for t in (5, 10, 20, 40, 60, 100)]
    assert checkpoints == sorted(checkpoints, reverse=True)


def test_zoh_sampled_mode_converges_to_continuous_as_the_rate_grows():
    # The midpoint scheme's order is tested in test_sampled.py.
    scenario = load_scenario('paper-1').with_changes(duration=25.0, sampling_scheme='zoh')
    continuous = simulate(scenario, 'continuous')
    gaps = []
    for rate in (100.0, 200.0, 1000.0):
        sampled = simulate(scenario, 'sampled', rate)
        common = np.interp(sampled.columns['t'], continuous.columns['t'],
                           continuous.columns['err_norm'])
        gaps.append(np.abs(sampled.columns['err_norm'] - common).max())
    # The zero-order hold costs a first-order error in the period.
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[0] / gaps[2] == pytest.approx(10.0, rel=0.3)


def test_sampled_rows_are_one_per_period_with_the_required_columns():
    result = simulate(load_scenario('paper-1'), 'sampled', 200.0, duration=1.0)
    assert result.columns['t'].size == 201
    np.testing.assert_allclose(np.diff(result.columns['t']), 0.005, atol=1e-12)
    assert set(REQUIRED_COLUMNS) <= set(TRAJECTORY_COLUMNS)


class WrapThenUnwrap:
    """A sensor that sends the yaw wrapped to (-pi, pi], and the receiver that unwraps it."""

    def __init__(self, unwrap):
        self.unwrap = unwrap
        self.previous = None

    def __call__(self, t, eta):
        wrapped = wrap_angle(eta[2])
        if not self.unwrap:
            return (eta[0], eta[1], wrapped)
        # The first measurement starts on the wrapped branch; then the yaw stays continuous.
        self.previous = wrapped if self.previous is None else unwrap_angle(self.previous,
                                                                           wrapped)
        return (eta[0], eta[1], self.previous)


def test_paper_2_with_a_wrapped_yaw_on_the_wire():
    """Unwrapping the wired yaw reproduces the library; feeding it wrapped breaks Q and phi_e."""
    scenario = load_scenario('paper-2').with_changes(duration=60.0)
    truth = simulate_sampled(scenario, 100.0)
    unwrapped = simulate_sampled(scenario, 100.0, measure=WrapThenUnwrap(unwrap=True))
    assert truth.columns['phi'][-1] > 10.0
    for name in ('x', 'y', 'phi', 'tau_1', 'tau_2', 'err_norm'):
        np.testing.assert_allclose(unwrapped.columns[name], truth.columns[name], atol=1e-9)
    naive = simulate_sampled(scenario, 100.0, measure=WrapThenUnwrap(unwrap=False))
    assert np.abs(naive.columns['err_norm'] - truth.columns['err_norm']).max() > 0.5


def test_malformed_yaml_names_the_file(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('/**:\n  ros__parameters:\n    robot: [1, 2\n')
    with pytest.raises(ValueError, match='broken.yaml: malformed YAML'):
        load_scenario(str(path))


@pytest.mark.parametrize('document, match', [
    ({'/**': {'ros__parameters': {'robot': {'mass': 1.0}}}}, 'mass'),
    ({'/**': {'ros__parameters': {'robot': {'b': -0.1}}}}, 'b must be > 0'),
    ({'/**': {'ros__parameters': {'robot': {'m_c': 0.0}}}}, 'm_c must be > 0'),
    ({'controller': {'ros__parameters': {'gains': {'lambda1': 0.95}}},
      'reference': {'ros__parameters': {'profile': {'type': 'line', 'speed': 1.0}}}},
     'k\\* = '),
    ({'controller': {'ros__parameters': {'gains': {'c9': 1.0}}}}, 'c9'),
    ({'observer': {'ros__parameters': {'method': 'rk2'}}}, 'observer_method'),
    ({'plant_simulator': {'ros__parameters': {'initial_pose': [0.0, 'a', 0.0]}}},
     'initial_pose'),
    ({'plant_simulator': {'ros__parameters': {'initial_pose': [0.0, math.nan, 0.0]}}},
     'initial_pose\\[1\\]'),
    ({'plant_simulator': {'ros__parameters': {'events': {'time': [1.0], 'field': ['z'],
                                                         'value': [1.0]}}}}, 'events.field'),
    ({'plant_simulator': {'ros__parameters': {'events': {'time': [1.0, 2.0], 'field': ['x'],
                                                         'value': [1.0]}}}}, 'same length'),
    ({'planner': {'ros__parameters': {}}}, 'planner'),
    ({'observer': {'gains': {}}}, 'ros__parameters'),
    ([1, 2], 'mapping'),
])
def test_bad_scenarios_are_rejected_by_name(document, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_parameters(document, 'test.yaml')


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(FileNotFoundError, match='paper_1'):
        load_scenario('no-such-scenario')


def test_ofc_sim_writes_every_output(tmp_path, capsys, monkeypatch):
    out = tmp_path / 'run'
    plotted = capture_figures(monkeypatch)
    code = cli.main(['--scenario', 'paper-1', '--mode', 'sampled', '--rate', '100',
                     '--duration', '2', '--out', str(out)])
    assert code == 0
    for name in PLOT_FILES:
        check_png(out / name)
    header = (out / 'trajectory.csv').read_text().splitlines()[0].split(',')
    assert header[:len(REQUIRED_COLUMNS)] == REQUIRED_COLUMNS
    columns = read_csv(out / 'trajectory.csv')
    check_plotted_data(plotted, columns)
    assert columns['t'].size == 201
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scenario'] == 'paper-1' and summary['all_finite']
    assert summary['parameters']['controller_gains']['c1'] == 2.0
    assert 'wrote' in capsys.readouterr().out


def test_ofc_sim_reports_bad_input(tmp_path, capsys):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot': {'b': 0.0}}}}))
    assert cli.main(['--scenario', str(path), '--out', str(tmp_path / 'o')]) == 2
    assert 'b must be > 0' in capsys.readouterr().err


def test_reference_is_taken_on_the_branch_nearest_the_robot():
    """Starting a whole turn away, the robot does not unwind that turn."""
    near = load_scenario('paper-1').with_changes(duration=10.0)
    far = near.with_changes(initial_pose=(-2.0, 2.0, 2 * math.pi - 0.5))
    a, b = simulate_sampled(near, 100.0), simulate_sampled(far, 100.0)
    assert np.abs(b.columns['phi_e']).max() < math.pi
    assert b.columns['phi'].min() > math.pi
    # Only the observer's start differs (Q is not 2 pi periodic), so the motions are close.
    np.testing.assert_allclose(b.columns['phi_e'], a.columns['phi_e'], atol=0.05)
    assert b.columns['err_norm'][-1] < 0.05


def edited_config_dir(tmp_path, replacements):
    """Return a copy of config/ whose paper_1.yaml has some lines replaced."""
    folder = tmp_path / 'config'
    folder.mkdir()
    for path in config_dir().glob('*.yaml'):
        (folder / path.name).write_text(path.read_text())
    text = (folder / 'paper_1.yaml').read_text()
    for old, new in replacements:
        assert old in text
        text = text.replace(old, new)
    (folder / 'paper_1.yaml').write_text(text)
    return folder


def test_ofc_sim_paper_1_is_the_yaml_file(tmp_path, monkeypatch, capsys):
    """Editing config/paper_1.yaml changes what ``ofc-sim --scenario paper-1`` runs."""
    folder = edited_config_dir(tmp_path, [('      c1: 2.0', '      c1: 3.0'),
                                          ('      t_s: 20.0', '      t_s: 12.0')])
    monkeypatch.setattr(resources, 'config_dir', lambda: folder)
    out = tmp_path / 'run'
    assert cli.main(['--scenario', 'paper-1', '--mode', 'sampled', '--rate', '100',
                     '--duration', '1', '--out', str(out)]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['parameters']['controller_gains']['c1'] == 3.0
    assert summary['parameters']['profile'] == {'type': 'tanh_stop', 'speed': 0.5, 't_s': 12.0}
    edited = read_csv(out / 'trajectory.csv')
    monkeypatch.undo()
    original = simulate_sampled(load_scenario('paper-1'), 100.0, duration=1.0).columns
    assert np.abs(edited['tau_1'] - original['tau_1']).max() > 1e-3


def test_node_only_parameters_are_listed_not_simulated(tmp_path, capsys):
    path = tmp_path / 'extra.yaml'
    path.write_text((config_dir() / 'paper_1.yaml').read_text().replace(
        '    max_substep: 0.001\n', '    max_substep: 0.001\n    torque_limit: 30.0\n'))
    assert cli.main(['--scenario', str(path), '--mode', 'sampled', '--duration', '0.1',
                     '--out', str(tmp_path / 'run')]) == 0
    assert 'plant_simulator.torque_limit' in capsys.readouterr().out
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert summary['parameters_for_the_nodes_only'] == ['plant_simulator.torque_limit']


def node_values(scenario_name):
    """Return what the four nodes of a scenario report, as their parameter services do."""
    document = yaml.safe_load((config_dir() / f'{scenario_name}.yaml').read_text())
    shared = document['/**']['ros__parameters']
    flat = {}

    def flatten(prefix, mapping, into):
        for key, value in mapping.items():
            if isinstance(value, dict):
                flatten(f'{prefix}{key}.', value, into)
            else:
                into[prefix + key] = value
    flatten('', shared, flat)
    nodes = {}
    for node in ('plant_simulator', 'observer', 'controller', 'reference'):
        own = dict(flat, use_sim_time=True)
        flatten('', document.get(f'/**/{node}', {}).get('ros__parameters', {}), own)
        nodes[node] = own
    # The reference node declares every profile type's fields; unset arrays come back None.
    nodes['reference'].update({'profile.radius': 2.0, 'profile.yaw_rate': 0.2,
                               'profile.period': 40.0, 'profile.v_d': '0', 'profile.w_d': '0'})
    nodes['plant_simulator'].setdefault('events.mode', None)
    return nodes


@pytest.mark.parametrize('name', ['paper_1', 'paper_2'])
def test_scenario_from_node_values_is_the_files(name):
    from_nodes = scenario_from_node_values(node_values(name))
    assert from_nodes.to_dict() == load_scenario(name).to_dict()


def test_scenario_from_node_values_rejects_disagreeing_robots():
    values = node_values('paper_1')
    values['observer']['robot.m_c'] = 31.0
    with pytest.raises(ValueError, match=r'robot.m_c is 31.0 in observer but 30.0 in '
                       'controller'):
        scenario_from_node_values(values)


def test_scenario_from_node_values_takes_the_plant_simulators_robot_as_the_plant():
    """The simulated robot may differ from the model (issue 18): it is the plant's."""
    values = node_values('paper_1')
    values['plant_simulator']['robot.d11'] = 12.0
    scenario = scenario_from_node_values(values)
    assert scenario.robot.d11 == 10.0 and scenario.plant_robot.d11 == 12.0
    assert scenario_from_node_values(node_values('paper_1')).plant_robot is None


def test_ofc_sim_solver_settings_and_error_integral(tmp_path):
    """--rtol, --atol and --output-step reach the solver; summary.json integrates err_norm."""
    runs = {}
    for label, options in (('coarse', ['--output-step', '0.05', '--rtol', '1e-4',
                                       '--atol', '1e-4']),
                           ('fine', ['--output-step', '0.002', '--rtol', '1e-11',
                                     '--atol', '1e-12'])):
        out = tmp_path / label
        assert cli.main(['--scenario', 'paper-1', '--duration', '4', '--out', str(out)]
                        + options) == 0
        runs[label] = (json.loads((out / 'summary.json').read_text()),
                       read_csv(out / 'trajectory.csv'))
    coarse, coarse_rows = runs['coarse']
    fine, fine_rows = runs['fine']
    assert coarse['solver'] == {'method': 'DOP853', 'rtol': 1e-4, 'atol': 1e-4,
                                'output_step': 0.05}
    assert coarse['rows'] == 81 and fine['rows'] == 2001
    np.testing.assert_allclose(np.diff(fine_rows['t']), 0.002, atol=1e-12)
    # The tolerance changes the solution: the loose one is visibly off at the common rows.
    common = np.interp(coarse_rows['t'], fine_rows['t'], fine_rows['obs_err_norm'])
    assert np.abs(coarse_rows['obs_err_norm'] - common).max() > 1e-8
    # The integral: the trapezoidal rule on the 2 ms grid, and it agrees with the 50 ms one.
    assert fine['err_norm_integral'] == pytest.approx(
        float(np.sum(np.diff(fine_rows['t']) * (fine_rows['err_norm'][1:]
                                                + fine_rows['err_norm'][:-1]) / 2.0)))
    assert coarse['err_norm_integral'] == pytest.approx(fine['err_norm_integral'], rel=1e-2)
    assert 2.0 < fine['err_norm_integral'] < 4.0 * math.sqrt(8.25)


@pytest.mark.parametrize('options', [['--mode', 'sampled', '--rtol', '1e-6'],
                                     ['--output-step', '0'], ['--atol', '-1']])
def test_ofc_sim_rejects_bad_solver_settings(tmp_path, capsys, options):
    assert cli.main(['--scenario', 'paper-1', '--duration', '1', '--out', str(tmp_path / 'o')]
                    + options) == 2
    assert 'ofc-sim: error:' in capsys.readouterr().err
