"""The outputs of a study: runs.csv, summary.json and the plots."""

import json
import pathlib

import matplotlib.pyplot as plt
import numpy as np
from ofc_robot import plotting
from ofc_robot.report import json_ready
from ofc_robot.simulation import period_ns
from ofc_robot.study.metrics import envelope_indices, ESTIMATE_METRICS, METRICS

PLOT_FILES = ('envelope.png', 'success_map.png', 'torque_histogram.png')
PERCENTILES = (5, 50, 95)
# What summary.json records of the loop that ran (a study file may set the first three; the
# latencies are the nominal ones, which the drawn ones replace where they are drawn).
LOOP_RECORD = ('sampling_scheme', 'computation_delay', 'latency_compensation', 'pose_latency',
               'pose_latency_jitter')


def csv_columns(study):
    """Return the columns of runs.csv (theta_hat at the end with the extension on)."""
    return (['index', 'seed'] + study.drawn() + ['finite', 'success']
            + [f'err_at_{t:g}' for t in study.times] + list(METRICS)
            + list(estimate_metrics(study)) + ['failure'])


def estimate_metrics(study):
    """Return the names of the final estimates that the study's runs have (none when off)."""
    return ESTIMATE_METRICS if study.scenario.adaptation.enabled else ()


def csv_rows(study, table):
    """Yield the rows of runs.csv as lists of strings (floats exactly, with repr)."""
    for row in range(len(table['index'])):
        values = [str(int(table['index'][row])), str(int(table['seed'][row]))]
        values += [repr(float(table[name][row])) for name in study.drawn()]
        values += [str(bool(table['finite'][row])), str(bool(table['success'][row]))]
        values += [repr(float(v)) for v in table['error_at'][row]]
        values += [repr(float(table[name][row])) for name in METRICS + estimate_metrics(study)]
        values.append(table['failure'][row].replace(',', ';'))
        yield values


def summarize(result, executor='local'):
    """
    Return summary.json of a study: success rate, percentiles, the worst runs.

    Everything but ``execution`` depends on the study file (and the seed) alone.
    """
    study, table = result.study, result.table
    finite = table['finite']
    worst_order = sorted(range(len(finite)), key=lambda i: (
        bool(finite[i]), -float(table['success_error'][i]) if finite[i] else 0.0, i))
    settling = table['settling_time']
    summary = {
        'study': study.name, 'file': study.source, 'scenario': study.scenario_source,
        'controller': study.controller,
        'loop': {name: getattr(study.scenario, name) for name in LOOP_RECORD},
        'runs': study.runs, 'seed': study.seed,
        'rate_hz': study.rate_hz, 'duration': study.duration, 'chunk_size': study.chunk_size,
        'distributions': {name: study.distributions[name].describe() for name in study.drawn()},
        'success': {'definition': f'finite, and err_norm < {study.success_error:g} at '
                                  f't = {study.success_time:g} s',
                    'rate': float(np.mean(table['success'])),
                    'count': int(np.sum(table['success'])),
                    'non_finite': int(np.sum(~finite))},
        'percentiles_over': 'the finite runs',
        'err_norm_at': {f'{t:g}': _stats(table['error_at'][finite, i])
                        for i, t in enumerate(study.times)},
        'success_error': _stats(table['success_error'][finite]),
        'final_error': _stats(table['final_error'][finite]),
        'settling_time': {'threshold': study.settling_threshold,
                          'window': list(study.settling_window),
                          'settled': int(np.sum(np.isfinite(settling))),
                          **_stats(settling[np.isfinite(settling)])},
        'peak_torque': _stats(table['peak_torque'][finite]),
        'saturated_fraction': _stats(table['saturated_fraction'][finite]),
        'torque_effort': _stats(table['torque_effort'][finite]),
        'adaptation': study.scenario.adaptation.as_dict(),
        'disturbance': study.scenario.disturbance.as_dict(),
        'estimates_at_end': {name: _stats(table[name][finite])
                             for name in estimate_metrics(study)},
        'worst': [_worst_entry(study, table, i) for i in worst_order[:study.worst]],
        'execution': {'executor': executor, 'wall_time_s': result.wall_time,
                      'runs_per_second': study.runs / result.wall_time},
    }
    return json_ready(summary)


def _stats(values):
    """Return mean, percentiles and max of some values (``None`` entries if there are none)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {'mean': None, **{f'p{p}': None for p in PERCENTILES}, 'max': None}
    return {'mean': float(values.mean()),
            **{f'p{p}': float(np.percentile(values, p)) for p in PERCENTILES},
            'max': float(values.max())}


def _worst_entry(study, table, row):
    """Return one of the worst runs, with how to replay it."""
    entry = {'index': int(table['index'][row]), 'seed': int(table['seed'][row]),
             'success_error': float(table['success_error'][row]),
             'final_error': float(table['final_error'][row]),
             'success': bool(table['success'][row]),
             'peak_torque': float(table['peak_torque'][row])}
    entry.update({name: float(table[name][row]) for name in study.drawn()})
    if table['failure'][row]:
        entry['failure'] = table['failure'][row]
    return entry


def write_study(result, out_dir, executor='local', success_map=None):
    """
    Write runs.csv, summary.json and the plots of a study.

    Parameters
    ----------
    result : StudyResult
        The runs.
    out_dir : str or pathlib.Path
        Output folder, created if needed.
    executor : str
        How it ran, for summary.json's ``execution``.
    success_map : sequence of str, optional
        The two parameters of the success map; the study's by default.

    Returns
    -------
    tuple
        ``(summary, files)``.

    """
    study = result.study
    if success_map is not None:
        study = study.with_changes(success_map=tuple(success_map))
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [','.join(csv_columns(study))]
    lines += [','.join(row) for row in csv_rows(study, result.table)]
    (out / 'runs.csv').write_text('\n'.join(lines) + '\n')
    summary = summarize(result, executor)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    files = [out / 'runs.csv', out / 'summary.json'] + plot_study(study, result.table, out)
    return summary, files


def plot_study(study, table, out):
    """Draw the error envelope, the success map and the torque histogram; return the files."""
    written = []
    finite = table['finite']
    t = envelope_indices(study) * period_ns(study.rate_hz) * 1e-9
    figure, axes = plt.subplots(figsize=(8, 4.5))
    envelope = table['envelope'][finite]
    if envelope.size:
        low, median, high = np.percentile(envelope, PERCENTILES, axis=0)
        axes.fill_between(t, low, high, alpha=0.3, label='5-95 %')
        axes.plot(t, median, label='median')
        axes.set_yscale('log')
    axes.set_xlabel('t [s]')
    axes.set_ylabel('err_norm')
    axes.grid(True, which='both')
    axes.legend()
    axes.set_title(f'{study.name}: tracking error over {int(np.sum(finite))} finite runs')
    written.append(plotting.save_figure(figure, out / PLOT_FILES[0]))

    if study.success_map:
        written.append(_success_map(study, table, out / PLOT_FILES[1]))

    figure, axes = plt.subplots(figsize=(8, 4.5))
    axes.hist(table['peak_torque'][finite], bins=40)
    axes.set_xlabel('peak |tau| of the law over the run [N m]')
    axes.set_ylabel('runs')
    axes.grid(True)
    axes.set_title(f'{study.name}: peak torque')
    written.append(plotting.save_figure(figure, out / PLOT_FILES[2]))
    return written


def _success_map(study, table, path):
    """Draw the success and the failures over two drawn parameters."""
    figure, axes = plt.subplots(figsize=(6, 5))
    first, second = study.success_map
    success = table['success']
    for mask, style, label in ((success, 'o', 'success'), (~success, 'x', 'failure')):
        axes.plot(table[first][mask], table[second][mask], style, markersize=3,
                  label=f'{label} ({int(np.sum(mask))})')
    axes.set_xlabel(first)
    axes.set_ylabel(second)
    axes.grid(True)
    axes.legend()
    axes.set_title(f'{study.name}: success (err_norm < {study.success_error:g} at '
                   f'{study.success_time:g} s)')
    return plotting.save_figure(figure, path)
