"""
Tests of ofc-study: the study file, the draws, the metrics, replay, and local = Dask.

The studies here are short (paper-1 for 2 s at 50 Hz, a dozen runs): each simulation takes a
fraction of a second, and the Dask test's cost is starting two worker processes.
"""

import csv
import json

import numpy as np
from ofc_robot import study as study_module
from ofc_robot.sampled import SAMPLING_SCHEMES
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_sampled
from ofc_robot.study import (batch_run, draw, load_study, PARAMETERS, Progress, replay,
                             run_chunk, run_seed, run_study, settling_times,
                             study_from_mapping)
from ofc_robot.study_cli import main
import pytest
import yaml

BASE = {
    'name': 'small', 'scenario': 'paper-1', 'runs': 12, 'seed': 5, 'rate_hz': 50.0,
    'duration': 2.0, 'chunk_size': 5, 'times': [0.5, 1.0, 2.0],
    'success': {'error_below': 1.0, 'at': 2.0}, 'settling': {'threshold': 1.5},
    'success_map': ['plant.m_c', 'initial_pose.x'],
    'distributions': {
        'initial_pose': {'x': {'plus_minus': 0.3}},
        'plant': {'m_c': {'percent': 20}, 'd11': {'normal': 1.0, 'bounds': [8.0, 12.0]}},
        'pose_noise': {'x': 0.01, 'phi': {'uniform': [0.0, 0.01]}},
        'torque_limit': {'uniform': [40.0, 200.0]}}}


def study_file(tmp_path, **changes):
    """Write a small study file with some top-level keys changed; return its path."""
    document = {**BASE, **changes}
    path = tmp_path / 'small.yaml'
    path.write_text(yaml.safe_dump(document))
    return path


def capture_study_figures(monkeypatch):
    """
    Record, for every study plot saved from now on, its lines' data and its bars' heights.

    Returns
    -------
    dict
        ``{file name: {'lines': [(x, y), ...], 'bars': total bar height}}``, filled as the
        plots are saved (the last saved figure of each name).

    """
    captured = {}
    save = study_module.reports.plotting.save_figure

    def recording_save(figure, path):
        axes = figure.axes[0]
        captured[path.name] = {
            'lines': [(list(line.get_xdata()), list(line.get_ydata()))
                      for line in axes.get_lines()],
            'bars': sum(patch.get_height() for patch in axes.patches)}
        return save(figure, path)

    monkeypatch.setattr(study_module.reports.plotting, 'save_figure', recording_save)
    return captured


def read_rows(path):
    """Return runs.csv as a list of dicts."""
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


def without_execution(path):
    """Return summary.json without how it ran (executor, wall time)."""
    summary = json.loads(path.read_text())
    assert summary.pop('execution')['wall_time_s'] > 0.0
    return summary


def test_the_shipped_studies_load_as_their_files_say():
    study = load_study('paper-1-mismatch')
    document = yaml.safe_load((study_module.config_dir() / 'studies' /
                               'paper_1_mismatch.yaml').read_text())
    for name in ('runs', 'seed', 'rate_hz', 'chunk_size', 'times'):
        assert getattr(study, name) == (tuple(document[name]) if name == 'times'
                                        else document[name]), name
    # No loop key in the file: the scenario's loop, which is the nodes' default scheme.
    assert study.scenario.sampling_scheme == load_scenario('paper-1').sampling_scheme
    names = ('r', 'b', 'a', 'm_c', 'I_c', 'd11', 'd22')
    assert study.drawn() == [f'plant.{name}' for name in names]
    assert load_study('paper-1-noise-limits').distributions['torque_limit'].kind == 'uniform'


MISMATCH_STUDIES = ('paper_1', 'circle', 'figure_eight', 'parking')


@pytest.mark.parametrize('scenario', MISMATCH_STUDIES)
def test_each_mismatch_study_draws_every_plant_parameter_within_20_percent(scenario):
    study = load_study(study_module.config_dir() / 'studies' / f'{scenario}_mismatch.yaml')
    assert study.scenario_source == scenario.replace('_', '-')
    nominal = load_scenario(study.scenario_source)
    # The scenario's own loop (the nodes' default) and rate, and its whole horizon.
    assert study.scenario.sampling_scheme == nominal.sampling_scheme
    assert (study.rate_hz, study.duration) == (nominal.rate_hz, nominal.duration)
    assert study.drawn() == [f'plant.{name}' for name in ('r', 'b', 'a', 'm_c', 'I_c', 'd11',
                                                          'd22')]
    for name in study.drawn():
        value = getattr(nominal.robot, name.split('.')[1])
        np.testing.assert_allclose(study.distributions[name].support(value),
                                   (0.8 * value, 1.2 * value), rtol=1e-12, err_msg=name)
    assert study.success_error == 0.05 and study.settling_window[1] == study.success_time


def test_the_latency_study_draws_the_default_study_s_plants_and_a_latency_each():
    latency, default = load_study('paper-1-latency'), load_study('paper-1-mismatch')
    assert latency.seed == default.seed
    latencies = []
    for index in range(20):
        seed = run_seed(latency.seed, index)
        values, seeds = draw(latency, seed)
        expected, _ = draw(default, seed)
        # The latency slots come after every earlier one: the plants are the default study's.
        assert {name: values[name] for name in default.drawn()} == {
            name: expected[name] for name in default.drawn()}
        run = batch_run(latency, values, seeds)
        assert run.scenario.pose_latency == values['pose_latency']
        assert run.scenario.pose_latency_jitter == 0.005
        assert run.scenario.latency_seed == seeds.latency
        latencies.append(values['pose_latency'])
    assert 0.0 <= min(latencies) and max(latencies) <= 0.03 and len(set(latencies)) == 20


def test_the_shipped_studies_are_installed_where_load_study_looks(monkeypatch):
    from ofc_robot.resources import source_config_dir
    from test_packaging import installed_files, setup_arguments

    installed = installed_files(setup_arguments(monkeypatch))
    shipped = sorted(source_config_dir().glob('studies/*.yaml'))
    assert shipped
    for path in shipped:
        assert installed[f'share/ofc/config/studies/{path.name}'] == f'config/studies/{path.name}'


@pytest.mark.timeout(300)
def test_local_and_a_local_cluster_of_two_workers_give_the_same_files(
        tmp_path, capsys, monkeypatch):
    path = study_file(tmp_path)
    figures = capture_study_figures(monkeypatch)
    assert main([str(path), '--out', str(tmp_path / 'local')]) == 0
    progress = capsys.readouterr().err
    assert 'chunk 3/3, 12/12 runs' in progress and 'runs/s' in progress and 'ETA' in progress
    assert main([str(path), '--out', str(tmp_path / 'dask'), '--workers', '2', '--quiet']) == 0
    local = (tmp_path / 'local' / 'runs.csv').read_bytes()
    assert local == (tmp_path / 'dask' / 'runs.csv').read_bytes()
    summary = without_execution(tmp_path / 'local' / 'summary.json')
    assert summary == without_execution(tmp_path / 'dask' / 'summary.json')
    rows = read_rows(tmp_path / 'local' / 'runs.csv')
    assert [int(row['index']) for row in rows] == list(range(12))
    # The noise, the torque limit and the mismatch reached the runs: they differ.
    assert len({row['peak_torque'] for row in rows}) == 12
    # paper-1 asks for more than 100 N m at the start: limits drawn from 40-200 N m bind.
    assert any(float(row['saturated_fraction']) > 0.0 for row in rows)
    successes = sum(row['success'] == 'True' for row in rows)
    assert summary['success']['count'] == successes
    assert summary['success']['rate'] == successes / 12 and len(summary['worst']) == 10
    # The plots show the runs of runs.csv: every finite run's peak torque in the histogram,
    # the successes and failures on the success map, and the envelope over the study's time.
    finite = [row for row in rows if row['finite'] == 'True']
    envelope, success_map, histogram = (figures[name] for name in study_module.PLOT_FILES)
    assert histogram['bars'] == len(finite)
    assert [len(x) for x, _ in success_map['lines']] == [successes, 12 - successes]
    assert sorted(success_map['lines'][0][0]) == sorted(
        float(row['plant.m_c']) for row in rows if row['success'] == 'True')
    t, median = envelope['lines'][0]
    assert t[-1] == pytest.approx(2.0, abs=0.02)
    assert all(m > 0.0 for m in median)


@pytest.mark.timeout(300)
def test_an_existing_scheduler_is_used_by_its_address(tmp_path):
    from dask.distributed import Client, LocalCluster

    path = study_file(tmp_path, runs=6)
    assert main([str(path), '--out', str(tmp_path / 'local'), '--quiet']) == 0
    # Workers in this process (threads): the cheapest cluster that has an address.
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=':0') as cluster:
        assert main([str(path), '--out', str(tmp_path / 'remote'), '--quiet',
                     '--scheduler', cluster.scheduler_address]) == 0
        with Client(cluster) as client:
            study = load_study(path)
            # Again and again on one client: a run must not lose what the previous one sent.
            tables = [run_study(study, client).table for _ in range(3)]
    summary = json.loads((tmp_path / 'remote' / 'summary.json').read_text())
    assert summary['execution']['executor'] == f'dask {cluster.scheduler_address}'
    assert (tmp_path / 'local' / 'runs.csv').read_bytes() == \
        (tmp_path / 'remote' / 'runs.csv').read_bytes()
    for table in tables[1:]:
        np.testing.assert_array_equal(table['error_at'], tables[0]['error_at'])


def test_chunks_do_not_change_the_draws_nor_the_runs(tmp_path):
    study = load_study(study_file(tmp_path))
    whole = run_chunk(study, range(12))
    parts = [run_chunk(study, range(0, 5)), run_chunk(study, range(5, 12))]
    for name in ['seed'] + study.drawn():
        np.testing.assert_array_equal(np.concatenate([p[name] for p in parts]), whole[name])
    for name in study_module.METRICS + ('error_at', 'envelope'):
        np.testing.assert_allclose(np.concatenate([p[name] for p in parts]), whole[name],
                                   rtol=1e-9, atol=1e-12, err_msg=name)


def test_a_run_is_replayed_by_index_and_by_seed(tmp_path, capsys):
    path = study_file(tmp_path)
    assert main([str(path), '--out', str(tmp_path / 'all'), '--quiet']) == 0
    row = read_rows(tmp_path / 'all' / 'runs.csv')[7]
    assert main([str(path), '--out', str(tmp_path / 'by_index'), '--replay', '7']) == 0
    assert f'seed = {row["seed"]}' in capsys.readouterr().out
    assert main([str(path), '--out', str(tmp_path / 'by_seed'), '--replay', row['seed']]) == 0
    assert (tmp_path / 'by_seed' / 'trajectory.csv').is_file()
    study = load_study(path)
    index, seed, result, metrics = replay(study, int(row['seed']))
    assert index is None and seed == int(row['seed'])
    for name in study.drawn():
        assert metrics[name][0] == float(row[name]), name
    for name in study_module.METRICS:
        np.testing.assert_allclose(metrics[name][0], float(row[name]), rtol=1e-9, atol=1e-12)
    assert str(bool(metrics['success'][0])) == row['success']
    np.testing.assert_allclose(result.columns['err_norm'][-1], float(row['final_error']),
                               rtol=1e-9)


def test_each_parameter_has_its_own_draw_whatever_the_others(tmp_path):
    study = load_study(study_file(tmp_path))
    more = study_from_mapping({**BASE, 'distributions': {
        **BASE['distributions'], 'plant': {**BASE['distributions']['plant'],
                                           'b': {'percent': 10}}}})
    for index in range(20):
        seed = run_seed(study.seed, index)
        values, noise = draw(study, seed)
        other, other_noise = draw(more, seed)
        assert noise == other_noise
        assert all(values[name] == other[name] for name in PARAMETERS if name != 'plant.b')
    assert run_seed(5, 3) != run_seed(5, 4) and run_seed(5, 3) != run_seed(6, 3)


def test_the_draws_follow_their_distributions():
    study = study_from_mapping({**BASE, 'runs': 1})
    drawn = [draw(study, run_seed(1, i))[0] for i in range(2000)]
    x = np.array([v['initial_pose.x'] for v in drawn])
    m_c = np.array([v['plant.m_c'] for v in drawn])
    d11 = np.array([v['plant.d11'] for v in drawn])
    limit = np.array([v['torque_limit'] for v in drawn])
    assert -2.3 <= x.min() < -2.25 and -1.75 < x.max() <= -1.7
    assert 24.0 <= m_c.min() < 24.2 and 35.8 < m_c.max() <= 36.0
    assert 8.0 <= d11.min() and d11.max() <= 12.0
    # Truncated at 2 sigma: the standard deviation is 0.88 sigma.
    assert abs(d11.mean() - 10.0) < 0.05 and abs(d11.std() - 0.88) < 0.04
    assert 40.0 <= limit.min() and limit.max() <= 200.0
    # Not drawn: the scenario's value; no torque limit unless drawn.
    assert {v['plant.d22'] for v in drawn} == {10.0}
    assert {v['pose_noise.x'] for v in drawn} == {0.01}
    no_limit = study_from_mapping({**BASE, 'distributions': {}, 'success_map': []})
    assert draw(no_limit, 1)[0]['torque_limit'] == float('inf')


@pytest.mark.parametrize('changes, message', [
    ({'nope': 1}, r"unknown key\(s\) \['nope'\]"),
    ({'distributions': {'plant': {'m': {'percent': 20}}}}, r"plant.m'\]; allowed: \['r'"),
    ({'distributions': {'wheels': {}}}, r'distributions.wheels'),
    ({'distributions': {'plant': {'m_c': {'percent': 20, 'fixed': 3}}}}, 'exactly one of'),
    ({'distributions': {'plant': {'m_c': {'percent': 100}}}}, 'percent must be below 100'),
    ({'distributions': {'plant': {'m_c': {'uniform': [40, 20]}}}}, 'low 40.0 is above high'),
    ({'distributions': {'plant': {'m_c': {'normal': 3}}}}, 'needs bounds'),
    ({'distributions': {'plant': {'d11': {'plus_minus': 12}}}}, r'can draw -2.0.*> 0.0'),
    ({'distributions': {'pose_noise': {'y': -0.1}}}, r'values must be >= 0.0'),
    ({'distributions': {'torque_limit': {'percent': 10}}}, 'no nominal value'),
    ({'distributions': {'plant': {'m_c': {'percent': 10, 'bounds': [1, 2]}}}},
     r"unknown key\(s\) \['bounds'\]"),
    ({'times': [1.0, 3.0]}, r'times: 3.0 is outside \[0.0, 2.0\]'),
    ({'settling': {'threshold': 0.1, 'start': 1.5, 'end': 1.0}}, 'settling.end'),
    ({'success': {'error_below': 0.1, 'when': 1.0}}, r'success.when'),
    ({'success_map': ['plant.m_c', 'plant.b']}, 'success_map must name two drawn'),
    ({'runs': 0}, 'runs must be an integer >= 1'),
    ({'seed': -1}, 'seed must be an integer >= 0'),
    ({'controller': 'kanayama'}, 'controller must be one of'),
    ({'scenario': 'no-such-scenario'}, 'scenario: no configuration file'),
    ({'scenario': 'goals'}, 'scenario goals sets recovery.enabled, which a study does not model'),
    ({'sampling_scheme': 'foh'}, 'bad.yaml: sampling_scheme must be one of'),
    ({'computation_delay': 1}, 'computation_delay must be true or false'),
    ({'distributions': {'pose_latency': {'uniform': [-0.01, 0.02]}}},
     r'pose_latency: .* values must be >= 0.0'),
])
def test_a_bad_study_file_is_refused_with_a_clear_message(changes, message):
    with pytest.raises(ValueError, match=message):
        study_from_mapping({**BASE, **changes}, 'bad.yaml')


@pytest.mark.parametrize('section, line, name, value', [
    ('/**/plant_simulator:', '    pose_latency: 0.02', 'pose_latency', 0.02),
    ('/**/controller:', '    computation_delay: true', 'computation_delay', True)])
def test_a_scenario_with_latency_runs_with_it(tmp_path, section, line, name, value):
    text = (study_module.config_dir() / 'paper_1.yaml').read_text()
    head = f'{section}\n  ros__parameters:\n'
    assert head in text
    scenario = tmp_path / 'latency.yaml'
    scenario.write_text(text.replace(head, head + line + '\n'))
    study = study_from_mapping({**BASE, 'scenario': str(scenario), 'runs': 2}, 'late.yaml')
    assert getattr(study.scenario, name) == value
    on_time = study_from_mapping({**BASE, 'runs': 2}, 'on_time.yaml')
    late, early = run_chunk(study, range(2)), run_chunk(on_time, range(2))
    assert np.abs(late['error_at'] - early['error_at']).max() > 1e-6


def single_robot_errors(study, index):
    """Return err_norm of run ``index`` by simulate_sampled (no mismatch, noise nor limit)."""
    values, seeds = draw(study, run_seed(study.seed, index))
    run = batch_run(study, values, seeds)
    assert run.plant_robot is None and not run.noisy and run.torque_limit is None
    columns = simulate_sampled(run.scenario, study.rate_hz, duration=study.duration).columns
    return run.scenario, columns['err_norm']


@pytest.mark.parametrize('scheme', [None, 'zoh', 'midpoint'])
def test_a_study_runs_the_scheme_and_the_latencies_that_its_file_asks_for(tmp_path, scheme):
    loop = {} if scheme is None else {'sampling_scheme': scheme}
    path = study_file(tmp_path, runs=3, chunk_size=3, success_map=[], **loop, distributions={
        'pose_latency': {'uniform': [0.0, 0.05]}, 'pose_latency_jitter': {'fixed': 0.02}})
    study = load_study(path)
    metrics = run_chunk(study, range(3))
    latencies = set()
    for index in range(3):
        scenario, err_norm = single_robot_errors(study, index)
        assert scenario.sampling_scheme == (scheme or load_scenario('paper-1').sampling_scheme)
        assert scenario.pose_latency == metrics['pose_latency'][index]
        latencies.add(scenario.pose_latency)
        samples = [study.sample_index(t) for t in study.times]
        np.testing.assert_allclose(metrics['error_at'][index], err_norm[samples], rtol=0.0,
                                   atol=1e-9)
    assert len(latencies) == 3, 'each run draws its own latency'
    assert main([str(path), '--out', str(tmp_path / 'out'), '--quiet']) == 0
    summary = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    assert summary['loop']['sampling_scheme'] == scenario.sampling_scheme
    assert summary['loop']['computation_delay'] is False
    assert set(summary['distributions']) == {'pose_latency', 'pose_latency_jitter'}
    rows = read_rows(tmp_path / 'out' / 'runs.csv')
    assert [float(row['pose_latency']) for row in rows] == list(metrics['pose_latency'])


def test_midpoint_and_zoh_studies_differ():
    tables = [run_chunk(study_from_mapping({**BASE, 'runs': 2, 'sampling_scheme': scheme}),
                        range(2)) for scheme in SAMPLING_SCHEMES]
    assert np.abs(tables[0]['error_at'] - tables[1]['error_at']).max() > 1e-6


def test_the_cli_reports_a_bad_file_and_exits_2(tmp_path, capsys):
    path = study_file(tmp_path, runs=-3)
    assert main([str(path), '--out', str(tmp_path / 'out')]) == 2
    assert 'runs must be an integer >= 1' in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()


def test_a_run_that_diverges_is_a_failure_not_an_error(tmp_path):
    study = load_study(study_file(tmp_path, distributions={
        'initial_wheel_speeds': {'omega_1': {'uniform': [1e160, 1e161]}}}, success_map=[]))
    metrics = run_chunk(study, range(2))
    assert not metrics['finite'].any() and not metrics['success'].any()
    assert all('not finite' in message for message in metrics['failure'])


def test_settling_time_is_the_start_of_the_last_stretch_below_the_threshold():
    study = study_from_mapping({**BASE, 'settling': {'threshold': 1.0, 'start': 0.02,
                                                     'end': 0.1}})
    t = np.arange(6) * 0.02
    err = np.array([[5.0, 2.0, 0.5, 2.0, 0.5, 0.4],     # below from 0.08 s
                    [5.0, 0.5, 0.5, 0.5, 0.5, 0.5],     # from the window's start, 0.02 s
                    [0.5, 0.5, 0.5, 0.5, 0.5, 2.0],     # above at the end: never
                    [0.5, 0.5, np.nan, 0.5, 0.5, 0.5]])  # NaN counts as above
    np.testing.assert_array_equal(settling_times(study, t, err),
                                  [t[4], t[1], np.nan, t[3]])


def test_progress_tells_chunks_runs_rate_and_time_left():
    lines = []
    clock = iter([0.0, 2.0, 4.0]).__next__

    class Stream:

        def write(self, text):
            lines.append(text)

        def flush(self):
            pass

    progress = Progress(chunks=3, runs=30, stream=Stream(), clock=clock)
    progress.update(10)
    progress.update(10)
    text = ''.join(lines)
    assert 'chunk 1/3, 10/30 runs, 5.0 runs/s, ETA 4 s' in text
    assert 'chunk 2/3, 20/30 runs, 5.0 runs/s, ETA 2 s' in text
