#!/usr/bin/env python3
"""
Cost of the flat hot loops (ofc_robot.compiled): generic RK4, flat Python, numba, side by side.

Times, with ``timeit`` (the median over ``--runs`` runs of the median of ``--repeat``
repeats, each about 0.2 s of calls), on paper-2's robot:

* the plant's period of 10 ms in ten RK4 substeps: the generic step (``rk4_step`` over
  ``plant_derivative``, what the plant ran before), ``plant_substeps`` as Python, and compiled;
* one step of the midpoint torque's predictor: ``_model_step`` as Python and compiled;
* ``held_torque`` (midpoint, lockstep at 100 Hz: a hold of 10 ms, no latency) with the
  predictor as Python and compiled;
* ``compiled.prepare()`` in a fresh interpreter: the first time (an empty numba cache,
  ``NUMBA_CACHE_DIR`` a new folder) and from the cache it wrote, ``import numba`` included.

Prints the machine and a Markdown table. Run from the repository root::

    timeout 300 .venv/bin/python bench/compiled_bench.py
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

from machine_info import machine, per_call_us
from ofc_robot import compiled
from ofc_robot.model import plant_constants, plant_derivative, plant_substeps, rk4_step
from ofc_robot.sampled import _model_step_floats, advance_observer, held_torque
from ofc_robot.sampled import predictor_constants
from ofc_robot.scenario import load_scenario

PREPARE_CODE = ('import time; started = time.perf_counter(); from ofc_robot import compiled; '
                'ok = compiled.prepare(); print(ok, time.perf_counter() - started)')


def generic_period(model, state, tau):
    """Run the plant's 10 ms period as it ran before: the generic RK4 over plant_derivative."""
    def rates(_, x):
        return plant_derivative(model, x[2], x[3], x[4], *tau)

    for index in range(10):
        state = rk4_step(rates, index * 1e-3, state, 1e-3)
    return state


def prepare_seconds(cache):
    """Return the time of ``compiled.prepare()`` in a fresh interpreter with ``cache`` [s]."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    env.pop(compiled.ENABLE_VARIABLE, None)
    result = subprocess.run([sys.executable, '-c', PREPARE_CODE], env=env, check=True,
                            capture_output=True, text=True, timeout=300)
    ok, seconds = result.stdout.split()
    if ok != 'True':
        raise RuntimeError('numba did not compile the flat loops')
    return float(seconds)


def held_torque_call(scenario):
    """Return a call of held_torque as the lockstep controller makes it at 100 Hz."""
    observer = scenario.make_observer()
    reference = scenario.make_reference()
    eta = (-2.0, 2.0, -0.5)
    x_hat = (-2.0, 2.0, -0.5, 1.0, 0.5)
    step_ns = 10_000_000
    start_ns = 1_000_000_000
    torques = [(start_ns - 2 * step_ns, (10.0, 8.0)), (start_ns - step_ns, (11.0, 7.5))]
    return lambda: held_torque(start_ns, step_ns, [(start_ns, eta)], x_hat, torques,
                               reference.sample, scenario.controller_gains, observer)


def main(argv=None):
    """Print the table; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=7, help='timeit repeats per run')
    parser.add_argument('--runs', type=int, default=5, help='runs, one after the other')
    args = parser.parse_args(argv)
    if not compiled.prepare():
        raise SystemExit('numba is not installed, or OFC_NUMBA=0: nothing to compare')
    scenario = load_scenario('paper-2')
    model = scenario.make_plant_model()
    constants = plant_constants(model)
    state, tau = (0.1, 0.2, 0.3, 1.5, -0.7), (12.0, -7.0)
    observer = scenario.make_observer()
    predictor = predictor_constants(observer)
    eta, x_hat = (0.1, 0.2, 0.3), (0.1, 0.21, 0.29, 0.5, 0.4)
    held = held_torque_call(scenario)
    timed = {
        'plant period, generic RK4': lambda: generic_period(model, state, tau),
        'plant period, plant_substeps as Python': lambda: plant_substeps.python(
            constants, *state, *tau, 1e-3, 10),
        'plant period, plant_substeps compiled': lambda: plant_substeps(
            constants, *state, *tau, 1e-3, 10),
        'predictor step as Python': lambda: _model_step_floats.python(
            predictor, eta, x_hat, tau, 1e-3),
        'predictor step compiled': lambda: _model_step_floats(predictor, eta, x_hat, tau, 1e-3),
        'held_torque, predictor compiled': held,
        # Not compiled: the observer node's step between two poses (rk4-foh, one torque).
        'observer step between two poses (advance_observer, Python)': lambda: advance_observer(
            x_hat, (0, eta), (10_000_000, (0.11, 0.21, 0.31)), [(0, tau)], observer),
    }

    def held_as_python():
        target = _model_step_floats.target
        _model_step_floats.target = _model_step_floats.python
        try:
            return held()
        finally:
            _model_step_floats.target = target

    timed['held_torque, predictor as Python'] = held_as_python
    runs = [{key: per_call_us(function, args.repeat) for key, function in timed.items()}
            for _ in range(args.runs)]
    cost = {key: statistics.median(run[key] for run in runs) for key in timed}
    with tempfile.TemporaryDirectory() as cache:
        first = prepare_seconds(cache)
        cached = statistics.median(prepare_seconds(cache) for _ in range(3))
    for line in machine():
        print(f'- {line}')
    print()
    print('| call | us |')
    print('|---|---:|')
    for key, value in cost.items():
        print(f'| {key} | {value:.2f} |')
    print()
    print(f'compiled.prepare() in a fresh interpreter, import numba included: {first:.2f} s '
          f'with an empty cache, {cached:.2f} s from the cache (median of 3).')
    print(f'Medians of {args.runs} runs of {args.repeat} repeats each.')
    return 0


if __name__ == '__main__':
    sys.exit(main())
