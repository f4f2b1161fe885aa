"""The sampled-data study (bench/sampled_study.py) in its quick mode, on paper-1."""

import contextlib
import csv
import io
import json
import math

from bench_script import load
import numpy as np
from plot_checks import check_drawn
import pytest


def load_study():
    """Import bench/sampled_study.py as a module."""
    return load('sampled_study')


@pytest.fixture(scope='module')
def study_module():
    return load_study()


@pytest.fixture(scope='module')
def quick(study_module, tmp_path_factory):
    out = tmp_path_factory.mktemp('sampled_study')
    figures = out / 'figures'
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert study_module.main(['--quick', '--scenarios', 'paper-1', '--out', str(out),
                                  '--figures', str(figures)]) == 0
    (out / 'printed.md').write_text(printed.getvalue())
    return out, figures, json.loads((out / 'study.json').read_text())


def finite(value):
    return value is not None and math.isfinite(value)


def assert_table_is(path, rows, column):
    """Check that a written CSV holds one line per row of study.json, with its ``column``."""
    with open(path) as stream:
        table = list(csv.DictReader(stream))
    assert [line[column] for line in table] == [
        '' if row[column] is None else str(row[column]) for row in rows], path


def test_quick_mode_writes_every_table_and_plot(quick, study_module):
    out, figures, study = quick
    assert_table_is(out / 'orders.csv', study['orders'], 'variant')
    assert_table_is(out / 'lowest_rate.csv', study['lowest_rate'], 'lowest_rate_hz')
    for folder in (out, figures):
        check_drawn(folder / 'rate_scaling_paper.png')
    assert study['quick'] is True
    assert study['durations'] == {'paper-1': study_module.QUICK_DURATION}
    variants = list(study['variants'])
    assert variants[:2] == [study_module.OLD, study_module.EULER]
    rows = study['rate_scaling']
    assert len(rows) == len(variants) * len(study_module.QUICK_RATES)
    with open(out / 'rate_scaling.csv') as stream:
        table = list(csv.DictReader(stream))
    assert [float(row['max_deviation']) for row in table] == [
        row['max_deviation'] for row in rows]
    settings = study_module.latency_settings(study['variants'])
    cases = len(study_module.QUICK_LATENCIES_MS) + len(study_module.QUICK_DELAY_LATENCIES_MS)
    assert len(settings) == 4  # old default and new scheme, each with and without compensation
    assert len(study['latency']) == len(settings) * cases
    assert_table_is(out / 'latency.csv', study['latency'], 'latency_ms')
    check_drawn(out / 'latency.png')


def test_replot_prints_the_same_tables(quick, study_module, tmp_path):
    out, _, _ = quick
    again = tmp_path / 'again'
    again.mkdir()
    (again / 'study.json').write_text((out / 'study.json').read_text())
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert study_module.main(['--replot', '--out', str(again)]) == 0
    assert printed.getvalue() == (out / 'printed.md').read_text()
    assert '| midpoint' in printed.getvalue()
    for name in ('rate_scaling.csv', 'orders.csv', 'lowest_rate.csv'):
        assert (again / name).read_text() == (out / name).read_text(), name
    check_drawn(again / 'rate_scaling_paper.png')


def test_rate_scaling_is_finite_and_falls_with_the_period(quick, study_module):
    _, _, study = quick
    rows = study['rate_scaling']
    for row in rows:
        assert row['status'] == 'ok', row
        # A sampled run never equals the continuous one (zero would mean a run compared with
        # itself), and both start from one state, so the largest deviation comes after t = 0.
        assert finite(row['max_deviation']) and row['max_deviation'] > 0.0, row
        assert 0.0 < row['at_t'] <= row['duration']
        assert finite(row['final_err_norm']) and finite(row['peak_err_norm'])
        assert row['interpolated'] is False
    for variant in study['variants']:
        deviations = [row['max_deviation'] for row in rows if row['variant'] == variant]
        assert deviations == sorted(deviations, reverse=True), variant
    orders = {entry['variant']: entry['order'] for entry in study['orders']}
    # docs/results.md: the old default and Euler are both first order in dt
    assert orders[study_module.OLD] == pytest.approx(1.0, abs=0.15)
    assert orders[study_module.EULER] == pytest.approx(1.0, abs=0.15)
    at_100 = {row['variant']: row['max_deviation'] for row in rows if row['rate_hz'] == 100.0}
    assert at_100[study_module.EULER] < at_100[study_module.OLD]
    new = study_module.new_variant(study['variants'])
    assert new is not None, 'the library has no sampled-data scheme'
    assert at_100[new] < at_100[study_module.OLD]
    assert orders[new] > orders[study_module.OLD] + 0.5


def test_lowest_rate_is_bracketed(quick, study_module):
    _, _, study = quick
    assert [entry['variant'] for entry in study['lowest_rate']] == list(study['variants'])
    for entry in study['lowest_rate']:
        lowest, failing = entry['lowest_rate_hz'], entry['failing_rate_hz']
        finals = {run['rate_hz']: run['final_err_norm'] for run in entry['runs']}
        limit = study_module.CONVERGENCE_FACTOR * entry['continuous_final_err_norm']
        assert finals[lowest] <= limit
        assert finite(entry['max_deviation'])
        if failing is None:  # every scanned rate converges
            assert lowest == min(study_module.QUICK_SCAN_RATES)
        else:
            assert failing < lowest <= failing * study['bisection_ratio']
            assert finals[failing] == 'diverged' or finals[failing] > limit
    # paper-1 with the old default fails at 10 Hz (docs/results.md), so it is bisected
    assert study['lowest_rate'][0]['failing_rate_hz'] is not None


def test_a_run_that_blows_up_is_reported_as_diverged(study_module):
    outcome = study_module.run_sampled(('paper-1', 2.0, {'observer_method': 'rk4-foh'}, 5.0))
    assert outcome['status'] == 'diverged'
    assert 'non-finite' in outcome['reason']


@pytest.mark.parametrize('order', [1.0, 2.0, 3.0])
def test_fitted_order_recovers_a_power_law(study_module, order):
    rates = (50.0, 100.0, 200.0, 1000.0)
    deviations = [3.0 * (1.0 / rate) ** order for rate in rates]
    assert study_module.fitted_order(rates, deviations) == pytest.approx(order)
    assert study_module.fitted_order(rates[:1], deviations[:1]) is None


def test_deviation_compares_at_the_sampled_times(study_module):
    step = study_module.CONTINUOUS_STEP
    t = np.arange(101) * step
    continuous = {'t': t, 'err_norm': np.sin(t)}
    sampled_t = t[::10]
    bump = np.zeros(sampled_t.size)
    bump[6] = 0.1
    sampled = {'t': sampled_t, 'err_norm': np.sin(sampled_t) + bump}
    value, at, interpolated = study_module.deviation(continuous, sampled)
    assert value == pytest.approx(0.1)
    assert at == pytest.approx(0.06)
    assert interpolated is False
    between = {'t': np.array([0.0005, 0.0995]), 'err_norm': np.sin([0.0005, 0.0995])}
    value, _, interpolated = study_module.deviation(continuous, between)
    assert interpolated is True
    assert value < step ** 2


def test_latency_compensation_helps_and_is_neutral_without_latency(quick, study_module):
    _, _, study = quick
    assert study_module.latency_settings(study['variants']), 'no pose-latency setting'
    rows = {(row['variant'], row['compensated'], row['latency_ms'], row['computation_delay']):
            row for row in study['latency']}
    for (variant, compensated, latency, delayed), row in rows.items():
        assert row['status'] == 'ok', row
        assert finite(row['final_err_norm']) and finite(row['max_deviation'])
        if latency == 0.0 and not delayed:
            assert row['final_ratio'] == 1.0 and row['deviation_ratio'] == 1.0
            # Without latency nor delay there is nothing to compensate: the same run.
            other = rows[(variant, not compensated, latency, delayed)]
            assert row['max_deviation'] == other['max_deviation']
        if compensated and latency > 0.0:
            plain = rows[(variant, False, latency, delayed)]
            assert row['max_deviation'] < plain['max_deviation']


def test_shared_runs_are_copied_only_where_the_library_makes_them_equal(study_module):
    variants = study_module.variants()
    substeps = [name for name, options in variants.items()
                if options.get('observer_method') == study_module.SUBSTEPS]
    assert substeps, 'the library has no rk4-foh-substeps observer'
    twin = next(name for name, options in variants.items()
                if options == {**variants[substeps[0]], 'observer_method': 'rk4-foh'})
    rates = (100.0, 200.0, 400.0)
    durations = {'paper-1': 0.5}
    continuous = {'paper-1': study_module.run_continuous(('paper-1', 0.5))}
    chosen = {name: variants[name] for name in (twin, substeps[0])}
    assert study_module.shared_runs(chosen, rates) == {(substeps[0], 400.0): (twin, 200.0)}
    runner = study_module.Runner(1)
    rows = {(row['variant'], row['rate_hz']): row for row in study_module.rate_scaling(
        runner, ['paper-1'], chosen, rates, durations, continuous)}
    copied = rows[(substeps[0], 400.0)]
    assert copied['same_as'] == twin
    assert copied['max_deviation'] == rows[(twin, 400.0)]['max_deviation']
    assert rows[(substeps[0], 200.0)]['same_as'] is None
    # The copy is what the run gives: one substep of at most 5 ms is rk4-foh itself.
    made = study_module.run_sampled(('paper-1', 400.0, chosen[substeps[0]], 0.5))
    assert study_module.deviation(continuous['paper-1'], made)[0] == copied['max_deviation']
    # Below 200 Hz the substeps differ: nothing is shared there.
    assert rows[(substeps[0], 100.0)]['max_deviation'] != rows[(twin, 100.0)]['max_deviation']
