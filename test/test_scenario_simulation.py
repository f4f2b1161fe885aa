"""Tests of scenarios, the offline simulator in both modes, and ``ofc-sim``."""

import json
import math

import numpy as np
from ofc_robot import cli
from ofc_robot.plotting import PLOT_FILES
from ofc_robot.resources import config_dir
from ofc_robot.scenario import load_scenario, paper_scenario, scenario_from_parameters
from ofc_robot.simulation import read_csv, simulate, simulate_sampled, TRAJECTORY_COLUMNS
from ofc_robot.transform import unwrap_angle, wrap_angle
from plot_checks import capture_figures, check_plotted_data, check_png
import pytest
import yaml

REQUIRED_COLUMNS = ('t,x,y,phi,x_d,y_d,phi_d,x_e,y_e,phi_e,err_norm,obs_err_norm,v,w,v_hat,'
                    'w_hat,tau_1,tau_2').split(',')


@pytest.mark.parametrize('name, number', [('paper_1', 1), ('paper_2', 2)])
def test_config_files_hold_exactly_the_built_in_paper_scenarios(name, number):
    assert load_scenario(name).to_dict() == paper_scenario(number).to_dict()


def test_every_config_file_loads():
    names = sorted(p.stem for p in config_dir().glob('*.yaml'))
    assert {'paper_1', 'paper_2', 'circle', 'figure_eight', 'line', 'parking'} <= set(names)
    for name in names:
        load_scenario(name)


def test_paper_1_continuous_follows_the_paper():
    result = simulate(paper_scenario(1), 'continuous')
    err = result.columns['err_norm']
    assert np.all(np.isfinite(err))
    assert result.value_at('err_norm', 0.0) == pytest.approx(math.sqrt(8.25))
    assert result.value_at('err_norm', 29.9) < 1e-3  # tracked, then parked
    assert result.value_at('err_norm', 30.1) == pytest.approx(1.5, abs=0.01)  # the impact
    # Regulation after the impact is slow (Section V, Fig. 4) but the error decreases.
    assert result.value_at('err_norm', 60.0) < result.value_at('err_norm', 30.1)
    assert result.value_at('obs_err_norm', 60.0) < 1e-6


def test_paper_2_turns_through_twenty_radians_and_converges():
    result = simulate(paper_scenario(2), 'continuous')
    assert result.columns['phi_d'][-1] == pytest.approx(20.0)
    assert result.columns['phi'][-1] > 19.0
    err = result.columns['err_norm']
    assert err[-1] < 0.25
    checkpoints = [result.value_at('err_norm', t) for t in (5, 10, 20, 40, 60, 100)]
    assert checkpoints == sorted(checkpoints, reverse=True)


def test_sampled_mode_converges_to_continuous_as_the_rate_grows():
    scenario = paper_scenario(1).with_changes(duration=25.0)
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
    result = simulate(paper_scenario(1), 'sampled', 200.0, duration=1.0)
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
    scenario = paper_scenario(2).with_changes(duration=60.0)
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
    for name in ('trajectory.csv', 'summary.json'):
        assert (out / name).stat().st_size > 0, name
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
    near = paper_scenario(1).with_changes(duration=10.0)
    far = near.with_changes(initial_pose=(-2.0, 2.0, 2 * math.pi - 0.5))
    a, b = simulate_sampled(near, 100.0), simulate_sampled(far, 100.0)
    assert np.abs(b.columns['phi_e']).max() < math.pi
    assert b.columns['phi'].min() > math.pi
    # Only the observer's start differs (Q is not 2 pi periodic), so the motions are close.
    np.testing.assert_allclose(b.columns['phi_e'], a.columns['phi_e'], atol=0.05)
    assert b.columns['err_norm'][-1] < 0.05
