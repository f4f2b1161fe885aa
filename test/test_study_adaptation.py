"""
ofc-study with the adaptation extension and the plant's disturbance (issue 18).

The study files' ``scenario`` section sets ``adaptation`` and ``disturbance`` over the scenario
file's; the shipped adaptive, slope and Coulomb studies load as their names say and run (their
first runs, for one second); a run whose ``theta_hat`` goes non-finite is a failure.
"""

import csv
import json
import math

import numpy as np
from ofc_robot.adaptation import ESTIMATE_NAMES
from ofc_robot.resources import resolve_config
from ofc_robot.study import load_study, run_chunk, study_from_mapping
from ofc_robot.study_cli import main
import pytest
from test_batch_adaptation import nan_in_the_estimate_rate
import yaml

SMALL = {
    'name': 'small', 'runs': 3, 'seed': 5, 'rate_hz': 50.0, 'duration': 1.0, 'chunk_size': 3,
    'times': [0.5, 1.0], 'success': {'error_below': 1.0, 'at': 1.0}, 'success_map': [],
    'distributions': {'plant': {'d11': {'percent': 20}, 'd22': {'percent': 20}}}}
ADAPTIVE = {'file': 'paper-1', 'adaptation': {'method': 'regressor', 'start_delay': 0.2}}
# The shipped files of issue 18: name -> (its file without the extension, method, disturbance).
SLOPE = {'slope_angle': math.radians(5.0)}
COULOMB = {'coulomb_torque': (2.0, 2.0)}
SHIPPED = {
    'paper_1_mismatch_adaptive': ('paper_1_mismatch', 'regressor', {}),
    'circle_mismatch_adaptive': ('circle_mismatch', 'regressor', {}),
    'figure_eight_mismatch_adaptive': ('figure_eight_mismatch', 'regressor', {}),
    'parking_mismatch_adaptive': ('parking_mismatch', 'regressor', {}),
    'paper_1_slope': ('paper_1_mismatch', 'off', SLOPE),
    'paper_1_slope_adaptive': ('paper_1_mismatch', 'regressor', SLOPE),
    'paper_1_coulomb': ('paper_1_mismatch', 'off', COULOMB),
    'paper_1_coulomb_adaptive': ('paper_1_mismatch', 'regressor', COULOMB)}


def first_runs(study, runs=2, duration=1.0):
    """Return ``study`` cut to its first ``runs`` runs and ``duration`` [s]."""
    return study.with_changes(runs=runs, chunk_size=runs, duration=duration,
                              times=(duration,), success_time=duration,
                              settling_window=(0.0, duration))


@pytest.mark.parametrize('name', sorted(SHIPPED))
def test_each_shipped_study_loads_as_its_name_says_and_runs(name):
    base_name, method, disturbance = SHIPPED[name]
    study, base = load_study(name.replace('_', '-')), load_study(base_name.replace('_', '-'))
    assert study.scenario.adaptation.method == method
    for field, value in {'slope_angle': 0.0, 'coulomb_torque': (0.0, 0.0),
                         **disturbance}.items():
        assert getattr(study.scenario.disturbance, field) == pytest.approx(value), field
    # The same plants as the study without the extension: they compare run by run.
    assert (study.seed, study.distributions, study.rate_hz, study.duration, study.times) == (
        base.seed, base.distributions, base.rate_hz, base.duration, base.times)
    assert study.scenario.robot == base.scenario.robot
    metrics = run_chunk(first_runs(study), range(2))
    assert metrics['finite'].all(), metrics['failure']
    estimates = [key for key in metrics if key.startswith('estimated_')]
    if method == 'off':
        assert estimates == []
    else:
        assert sorted(estimates) == sorted(f'estimated_{n}' for n in ESTIMATE_NAMES)
        assert np.isfinite([metrics[key] for key in estimates]).all()


def test_the_extension_and_the_disturbance_change_the_runs():
    plain = run_chunk(study_from_mapping({**SMALL, 'scenario': 'paper-1'}), range(3))
    adaptive = run_chunk(study_from_mapping({**SMALL, 'scenario': ADAPTIVE}), range(3))
    sloped = run_chunk(study_from_mapping({**SMALL, 'scenario': {
        'file': 'paper-1', 'disturbance': {'slope_angle': 0.1}}}), range(3))
    for other in (adaptive, sloped):
        assert np.abs(other['error_at'] - plain['error_at']).min() > 1e-6
    # The regressor has moved d11 off the model's (one second: not yet to the plant's).
    nominal = study_from_mapping({**SMALL, 'scenario': ADAPTIVE}).scenario.robot.d11
    assert np.abs(adaptive['estimated_d11'] - nominal).min() > 1e-6


def test_the_study_settings_go_over_the_scenario_file_s(tmp_path):
    study = study_from_mapping({**SMALL, 'scenario': {
        'file': 'paper-1', 'adaptation': {'method': 'disturbance-observer', 'bias_max': 7.0},
        'disturbance': {'coulomb_torque': [1.0, 2.0]}}})
    adaptation, disturbance = study.scenario.adaptation, study.scenario.disturbance
    assert (adaptation.method, adaptation.bias_max) == ('disturbance-observer', 7.0)
    assert disturbance.coulomb_torque == (1.0, 2.0)
    assert study.scenario_source == 'paper-1'
    # A scenario file that sets the extension keeps what the study leaves out.
    text = tmp_path / 'adaptive_paper_1.yaml'
    document = resolve_config('paper-1').read_text().replace(
        '/**:\n  ros__parameters:\n',
        '/**:\n  ros__parameters:\n    adaptation: {method: regressor, bias_max: 9.0}\n', 1)
    text.write_text(document)
    kept = study_from_mapping({**SMALL, 'scenario': {
        'file': str(text), 'adaptation': {'damping_rate': 0.5}}}).scenario.adaptation
    assert (kept.method, kept.bias_max, kept.damping_rate) == ('regressor', 9.0, 0.5)


@pytest.mark.parametrize('section, message', [
    ({'adaptation': {'method': 'regressor'}}, 'scenario.file is required'),
    ({'file': 'paper-1', 'plant': {}}, r"unknown key\(s\) \['scenario.plant'\]"),
    ({'file': 'paper-1', 'adaptation': {'method': 'mrac'}}, 'scenario.adaptation: .*method'),
    ({'file': 'paper-1', 'adaptation': {'gain': 1.0}}, r'scenario.adaptation: .*gain'),
    ({'file': 'paper-1', 'adaptation': 'regressor'}, 'scenario.adaptation must be a mapping'),
    ({'file': 'paper-1', 'disturbance': {'slope_angle': 2.0}},
     r'scenario.disturbance: .*slope_angle'),
    ({'file': 'no-such-scenario'}, 'scenario: no configuration file')])
def test_a_bad_scenario_section_is_refused_by_name(section, message):
    with pytest.raises(ValueError, match=message):
        study_from_mapping({**SMALL, 'scenario': section}, 'bad.yaml')


def test_the_cli_writes_the_estimates_and_the_settings(tmp_path):
    path = tmp_path / 'adaptive.yaml'
    path.write_text(yaml.safe_dump({**SMALL, 'scenario': {
        **ADAPTIVE, 'disturbance': {'coulomb_torque': [2.0, 2.0]}}}))
    assert main([str(path), '--out', str(tmp_path / 'out'), '--quiet']) == 0
    with open(tmp_path / 'out' / 'runs.csv', newline='') as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 3 and all(math.isfinite(float(row['estimated_bias_1'])) for row in rows)
    summary = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    assert summary['adaptation']['method'] == 'regressor'
    assert summary['disturbance']['coulomb_torque'] == [2.0, 2.0]
    assert set(summary['estimates_at_end']) == {f'estimated_{n}' for n in ESTIMATE_NAMES}
    assert summary['success']['non_finite'] == 0


def test_a_run_whose_estimate_goes_non_finite_is_a_failure(monkeypatch):
    nan_in_the_estimate_rate(monkeypatch, ESTIMATE_NAMES.index('d11'))
    metrics = run_chunk(study_from_mapping({**SMALL, 'scenario': ADAPTIVE}), range(3))
    assert list(metrics['finite']) == [True, False, True]
    assert not metrics['success'][1]
    assert 'adaptation estimate d11 is not finite' in metrics['failure'][1]
    assert math.isnan(metrics['estimated_d11'][1])
