"""
Monte Carlo robustness studies: many runs of one scenario under drawn conditions.

A study file (:mod:`ofc_robot.study.config`) names a scenario, the loop that runs and the
distributions of the drawn parameters; :func:`run_study` draws the runs and simulates them in
chunks with :func:`ofc_robot.batch.simulate_batch`, in the local process or on a Dask cluster
(:mod:`ofc_robot.study.execution`); :mod:`ofc_robot.study.metrics` reduces each run to its
metrics, and :func:`write_study` writes runs.csv, summary.json and the plots
(:mod:`ofc_robot.study.reports`). This package exports the public names of the four.
"""

from ofc_robot.resources import config_dir
from ofc_robot.study.config import (Distribution, DOMAINS, FIRST_SLOTS, GROUPS, load_study,
                                    LOOP_KEYS, nominal_value, PARAMETERS, parse_distribution,
                                    Study, study_from_mapping)
from ofc_robot.study.execution import (batch_options, batch_run, draw, Progress, replay,
                                       run_chunk, run_seed, run_study, RunSeeds, StudyResult)
from ofc_robot.study.metrics import (envelope_indices, ESTIMATE_METRICS, METRICS, RECORDED,
                                     run_metrics, settling_times)
from ofc_robot.study.reports import (csv_columns, csv_rows, LOOP_RECORD, PERCENTILES,
                                     PLOT_FILES, plot_study, summarize, write_study)

__all__ = [
    'batch_options', 'batch_run', 'config_dir', 'csv_columns', 'csv_rows', 'Distribution',
    'DOMAINS', 'draw', 'envelope_indices', 'ESTIMATE_METRICS', 'FIRST_SLOTS', 'GROUPS',
    'load_study', 'LOOP_KEYS', 'LOOP_RECORD', 'METRICS', 'nominal_value', 'PARAMETERS',
    'parse_distribution', 'PERCENTILES', 'PLOT_FILES', 'plot_study', 'Progress', 'RECORDED',
    'replay', 'run_chunk', 'run_metrics', 'run_seed', 'run_study', 'RunSeeds', 'settling_times',
    'Study', 'study_from_mapping', 'StudyResult', 'summarize', 'write_study']
