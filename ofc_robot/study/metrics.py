"""The metrics of a study's runs, from the columns that the batch records."""

import math

import numpy as np
from ofc_robot.adaptation import ESTIMATE_NAMES

RECORDED = ('err_norm', 'tau_1', 'tau_2')
METRICS = ('success_error', 'final_error', 'settling_time', 'peak_torque', 'saturated_fraction',
           'torque_effort')
# With the adaptation extension: theta_hat of each run at the end (NaN for a failed run).
ESTIMATE_METRICS = tuple(f'estimated_{name}' for name in ESTIMATE_NAMES)


def envelope_indices(study):
    """Return the sample indices of the error envelope: evenly spaced, the last included."""
    stride = max(1, math.ceil(study.steps / study.envelope_points))
    indices = list(range(0, study.steps + 1, stride))
    if indices[-1] != study.steps:
        indices.append(study.steps)
    return np.array(indices)


def run_metrics(study, batch, runs):
    """Return the per-run metrics of a batch (see :func:`run_chunk`)."""
    err = batch.columns['err_norm']
    tau_1, tau_2 = batch.columns['tau_1'], batch.columns['tau_2']
    t = batch.t
    # A run that the batch flagged (its state, estimates or theta_hat went non-finite) fails.
    flagged = np.isin(np.arange(len(runs)), list(batch.failures))
    finite = np.isfinite(err).all(axis=1) & np.isfinite(tau_1).all(axis=1) & \
        np.isfinite(tau_2).all(axis=1) & ~flagged
    final = err[:, -1]
    judged = err[:, study.sample_index(study.success_time)]
    with np.errstate(invalid='ignore'):
        success = finite & (judged < study.success_error)
        peak = np.maximum(np.abs(tau_1).max(axis=1), np.abs(tau_2).max(axis=1))
        limits = np.array([math.inf if run.torque_limit is None else run.torque_limit
                           for run in runs])[:, None]
        saturated = ((np.abs(tau_1) > limits) | (np.abs(tau_2) > limits)).mean(axis=1)
        # Rectangle rule, as the torque holds over each period (the last sample is not held).
        dt = t[1] - t[0]
        effort = ((tau_1[:, :-1] ** 2 + tau_2[:, :-1] ** 2) * dt).sum(axis=1)
    time_index = np.array([study.sample_index(time) for time in study.times])
    estimates = {f'estimated_{name}': values for name, values in batch.final_estimates.items()}
    return {**estimates, 'finite': finite, 'success': success, 'error_at': err[:, time_index],
            'success_error': judged, 'final_error': final,
            'settling_time': settling_times(study, t, err),
            'peak_torque': peak, 'saturated_fraction': saturated, 'torque_effort': effort,
            'envelope': err[:, envelope_indices(study)]}


def settling_times(study, t, err):
    """
    Return the settling time of every run.

    It is the first time of the window after which ``err_norm`` stays below the threshold
    until the window's end; NaN when it is above (or not finite) at the end.
    """
    start, end = (study.sample_index(value) for value in study.settling_window)
    window = err[:, start:end + 1]
    with np.errstate(invalid='ignore'):
        above = ~(window < study.settling_threshold)
    # The last sample above the threshold, counted from the window's end.
    last_from_end = np.argmax(above[:, ::-1], axis=1)
    never_above = ~above.any(axis=1)
    first_settled = np.where(never_above, 0, above.shape[1] - last_from_end)
    times = t[start:end + 1]
    settled = first_settled < above.shape[1]
    return np.where(settled, times[np.minimum(first_settled, above.shape[1] - 1)], math.nan)
