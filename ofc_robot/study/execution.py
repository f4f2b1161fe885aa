"""
The draws of a study's runs and their execution, in the local process or on a Dask cluster.

Reproducibility: run ``i`` has its own seed, derived from the study seed and ``i`` alone
(:func:`run_seed`); everything drawn for the run comes from a generator seeded with it: one
uniform number per parameter slot of ``FIRST_SLOTS`` whatever the distributions, then the
seed of its pose noise, then one uniform number per later slot (the pose latency and its
jitter), then the seed of its latency jitter. So a run does not depend on the chunking, on
the executor, nor on the distributions of the other parameters, and :func:`replay` simulates
one run again from its seed. The chunks are the same (``chunk_size`` runs in index order) for
every executor, so that the local process and a Dask cluster compute the same batches and give
the same bits.
"""

from dataclasses import dataclass
import math
import sys
import time
from typing import NamedTuple

import numpy as np
from ofc_robot.batch import BatchRun, simulate_batch
from ofc_robot.model import RobotParameters
from ofc_robot.scenario import POSE_FIELDS
from ofc_robot.simulation import TRAJECTORY_COLUMNS
from ofc_robot.study.config import (FIRST_SLOTS, GROUPS, nominal_value, PARAMETERS,
                                    PLANT_FIELDS, Study)
from ofc_robot.study.metrics import RECORDED, run_metrics


class RunSeeds(NamedTuple):
    """The seeds that a run draws for its random streams."""

    noise: int
    latency: int


# -- drawing -----------------------------------------------------------------------------
def run_seed(study_seed, index):
    """Return the seed of run ``index``: 63 bits from ``SeedSequence([study_seed, index])``."""
    state = np.random.SeedSequence([study_seed, index]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def draw(study, seed):
    """
    Return what run ``seed`` draws: every parameter's value, and the seeds of its streams.

    Parameters
    ----------
    study : Study
        The study.
    seed : int
        The run's seed (:func:`run_seed`).

    Returns
    -------
    tuple
        ``(values, seeds)``: ``{name: value}`` over ``PARAMETERS`` (the nominal value where
        nothing is drawn, ``inf`` for no torque limit), and the :class:`RunSeeds` of the pose
        noise and of the latency jitter.

    """
    generator = np.random.default_rng(seed)
    uniforms = list(generator.random(FIRST_SLOTS))
    noise_seed = int(generator.integers(2 ** 63))
    uniforms += list(generator.random(len(PARAMETERS) - FIRST_SLOTS))
    latency_seed = int(generator.integers(2 ** 63))
    values = {}
    for slot, name in enumerate(PARAMETERS):
        nominal = nominal_value(study.scenario, name)
        distribution = study.distributions.get(name)
        values[name] = nominal if distribution is None else distribution.sample(
            float(uniforms[slot]), nominal)
    return values, RunSeeds(noise_seed, latency_seed)


def batch_run(study, values, seeds):
    """Return the :class:`BatchRun` of drawn values and seeds."""
    scenario = study.scenario
    changes = {}
    for group, attribute in (('initial_pose', 'initial_pose'),
                             ('initial_wheel_speeds', 'initial_wheel_speeds'),
                             ('initial_estimate', 'initial_estimate')):
        names = [f'{group}.{member}' for member in GROUPS[group]]
        if any(name in study.distributions for name in names):
            changes[attribute] = tuple(values[name] for name in names)
    for name in ('pose_latency', 'pose_latency_jitter'):
        if name in study.distributions:
            changes[name] = values[name]
    if changes.get('pose_latency_jitter', scenario.pose_latency_jitter) > 0.0:
        changes['latency_seed'] = seeds.latency
    if changes:
        scenario = scenario.with_changes(**changes)
    plant = None
    if any(name.startswith('plant.') for name in study.distributions):
        plant = RobotParameters(**{name: values[f'plant.{name}'] for name in PLANT_FIELDS})
    noise = tuple(values[f'pose_noise.{name}'] for name in POSE_FIELDS)
    limit = values['torque_limit']
    return BatchRun(scenario, plant_robot=plant, pose_noise_std=noise,
                    noise_seed=seeds.noise if any(noise) else None,
                    torque_limit=limit if math.isfinite(limit) else None)


# -- running -----------------------------------------------------------------------------
def run_chunk(study, indices, seeds=None):
    """
    Simulate some runs of a study together and return their metrics.

    Parameters
    ----------
    study : Study
        The study.
    indices : sequence of int
        Run indices.
    seeds : sequence of int, optional
        Their seeds; :func:`run_seed` of the indices by default (a replay passes its own).

    Returns
    -------
    dict
        Arrays with one entry per run: ``index``, ``seed``, the drawn parameters, ``finite``,
        ``success``, ``error_at`` (runs x times), the ``METRICS``, ``envelope`` (runs x
        envelope times), ``failure`` (messages, '' for none) and, with the adaptation
        extension, ``ESTIMATE_METRICS`` (``theta_hat`` at the end).

    """
    indices = list(indices)
    seeds = [run_seed(study.seed, i) for i in indices] if seeds is None else list(seeds)
    drawn = study.drawn()
    runs, table = [], {name: [] for name in drawn}
    for index, seed in zip(indices, seeds):
        values, run_seeds = draw(study, seed)
        try:
            runs.append(batch_run(study, values, run_seeds))
        except ValueError as error:
            raise ValueError(f'{study.source}: run {index} (seed {seed}): {error}') from None
        for name in drawn:
            table[name].append(values[name])
    batch = simulate_batch(runs, record=RECORDED, on_non_finite='flag', **batch_options(study))
    metrics = run_metrics(study, batch, runs)
    metrics.update({'index': np.array(indices), 'seed': np.array(seeds, dtype=np.uint64)})
    metrics.update({name: np.array(column) for name, column in table.items()})
    metrics['failure'] = [batch.failures.get(i, '') for i in range(len(runs))]
    return metrics


def batch_options(study):
    """Return the arguments of simulate_batch that the study sets for every run."""
    return {'rate_hz': study.rate_hz, 'duration': study.duration,
            'controller': study.controller}


class Progress:
    """Chunks done of the total, runs per second and the time left, on a stream."""

    def __init__(self, chunks, runs, stream=sys.stderr, clock=time.perf_counter):
        self.chunks = chunks
        self.runs = runs
        self.stream = stream
        self.clock = clock
        self.started = clock()
        self.chunks_done = self.runs_done = 0

    def update(self, runs):
        """Count a finished chunk of ``runs`` runs and print a line."""
        self.chunks_done += 1
        self.runs_done += runs
        elapsed = max(self.clock() - self.started, 1e-9)
        rate = self.runs_done / elapsed
        left = (self.runs - self.runs_done) / rate
        if self.stream is not None:
            print(f'ofc-study: chunk {self.chunks_done}/{self.chunks}, {self.runs_done}/'
                  f'{self.runs} runs, {rate:.1f} runs/s, ETA {left:.0f} s', file=self.stream,
                  flush=True)


def run_study(study, client=None, progress=None):
    """
    Run every chunk of a study, locally or on a Dask cluster.

    Parameters
    ----------
    study : Study
        The study.
    client : distributed.Client, optional
        A Dask client: the chunks are mapped on its workers. ``None`` (the default) runs
        them one after the other in this process.
    progress : Progress, optional
        Told of every finished chunk.

    Returns
    -------
    StudyResult
        The runs in index order.

    """
    chunks = study.chunks()
    started = time.perf_counter()
    results = [None] * len(chunks)
    if client is None:
        for number, indices in enumerate(chunks):
            results[number] = run_chunk(study, indices)
            if progress is not None:
                progress.update(len(indices))
    else:
        from dask.distributed import as_completed

        # The study (a few kB) goes with each task: a scattered copy, whose key is its hash,
        # is released when a run ends and lost by the next run of the same study.
        futures = client.map(run_chunk, [study] * len(chunks), chunks, pure=False)
        number_of = {future.key: number for number, future in enumerate(futures)}
        for future in as_completed(futures):
            number = number_of[future.key]
            results[number] = future.result()
            if progress is not None:
                progress.update(len(chunks[number]))
    return StudyResult(study, _concatenate(results), time.perf_counter() - started)


def _concatenate(results):
    """Join the chunks' dicts in order."""
    joined = {}
    for name in results[0]:
        if name == 'failure':
            joined[name] = [message for result in results for message in result[name]]
        else:
            joined[name] = np.concatenate([result[name] for result in results])
    return joined


def replay(study, which):
    """
    Simulate one run of a study again, recording every column.

    Parameters
    ----------
    study : Study
        The study.
    which : int
        A run index (``0 <= which < study.runs``) or a run seed (anything else).

    Returns
    -------
    tuple
        ``(index, seed, result, metrics)``: the index (``None`` for a bare seed), the seed,
        the :class:`ofc_robot.simulation.SimulationResult` and :func:`run_chunk`'s metrics.

    """
    which = int(which)
    if which < 0:
        raise ValueError(f'--replay takes a run index or a run seed (>= 0), got {which}')
    index, seed = (which, run_seed(study.seed, which)) if which < study.runs else (None, which)
    values, run_seeds = draw(study, seed)
    run = batch_run(study, values, run_seeds)
    batch = simulate_batch([run], record=TRAJECTORY_COLUMNS, on_non_finite='flag',
                           **batch_options(study))
    metrics = run_chunk(study, [-1 if index is None else index], [seed])
    return index, seed, batch.run(0), metrics


@dataclass
class StudyResult:
    """
    The runs of a study, in index order.

    Attributes
    ----------
    study : Study
        What ran.
    table : dict
        :func:`run_chunk`'s arrays, joined.
    wall_time : float
        Wall-clock time of the runs [s].

    """

    study: Study
    table: dict
    wall_time: float
