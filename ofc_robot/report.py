"""Outputs of a run for ``ofc-sim`` and ``ofc-loop``: trajectory.csv, summary.json, plots."""

import json
import math
import pathlib

import numpy as np

from ofc_robot.plotting import plot_run

# Times at which the error norms are reported, by scenario (the checkpoints).
CHECKPOINTS = {'paper-1': (1, 2, 5, 10, 20, 29.9, 30.1, 40, 60),
               'paper-2': (1, 5, 10, 20, 40, 60, 100)}


def checkpoints_for(name, duration):
    """Return the report times for a scenario: the paper's, or ten evenly spaced ones."""
    if name in CHECKPOINTS:
        return tuple(t for t in CHECKPOINTS[name] if t <= duration + 1e-9)
    return tuple(round(duration * i / 10.0, 6) for i in range(1, 11))


def summarize(result, extra=None):
    """
    Headline figures of a run.

    Parameters
    ----------
    result : SimulationResult
        The run.
    extra : dict, optional
        More entries to add.

    Returns
    -------
    dict
        JSON-ready summary.

    """
    columns = result.columns
    scenario = result.scenario
    times = checkpoints_for(scenario.name, float(columns['t'][-1]))
    finite = all(bool(np.all(np.isfinite(values))) for values in columns.values())
    profile = scenario.make_profile()
    summary = {
        'scenario': scenario.name,
        'mode': result.mode,
        'rate_hz': result.rate_hz,
        'observer_method': scenario.observer_method if result.mode != 'continuous' else None,
        'rows': int(columns['t'].size),
        'duration': float(columns['t'][-1]),
        'wall_time_s': result.wall_time,
        'all_finite': finite,
        'err_norm_at': {f'{t:g}': result.value_at('err_norm', t) for t in times},
        'obs_err_norm_at': {f'{t:g}': result.value_at('obs_err_norm', t) for t in times},
        # The trapezoidal rule over the logged rows: one number for the whole transient.
        'err_norm_integral': float(np.trapezoid(columns['err_norm'], columns['t'])),
        'solver': result.solver,
        'final': {name: float(columns[name][-1]) for name in
                  ('x', 'y', 'phi', 'x_e', 'y_e', 'phi_e', 'err_norm', 'obs_err_norm')},
        'max_abs_torque': float(max(np.abs(columns['tau_1']).max(),
                                    np.abs(columns['tau_2']).max())),
        'k_bound': scenario.controller_gains.k_bound(profile.v_d_max),
        'observer_decay_rate': scenario.make_observer().decay_rate,
        'parameters': scenario.to_dict(),
    }
    summary.update(extra or {})
    return summary


def json_ready(value):
    """Replace non-finite floats by strings so that the JSON stays standard."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def write_outputs(result, out_dir, extra=None):
    """
    Write trajectory.csv, summary.json and the plots of a run.

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : str or pathlib.Path
        Output folder, created if needed.
    extra : dict, optional
        More summary entries.

    Returns
    -------
    dict
        The summary, with the list of written files under ``files``.

    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result.write_csv(out / 'trajectory.csv')
    title = f'{result.scenario.name} ({result.mode}' + (
        f', {result.rate_hz:g} Hz)' if result.rate_hz else ')')
    plots = plot_run(result.columns, out, title)
    summary = summarize(result, extra)
    summary['files'] = [str(out / 'trajectory.csv'), str(out / 'summary.json')] + [
        str(p) for p in plots]
    (out / 'summary.json').write_text(json.dumps(json_ready(summary), indent=2) + '\n')
    return summary
