#!/usr/bin/env python3
"""
Benchmark of ``ofc-identify``: plants unknown to the tool, identified through ``ofc-loop``.

For each of ``--plants`` plants, every physical parameter of the paper's robot but ``r`` and
``b`` (``m_c, m_w, I_c, I_w, I_m, a, d11, d22``) is drawn uniformly within ``+-30 %``
(``--spread``). The plant simulator runs that robot; the observer and the controller the
paper's. ``ofc-loop --scenario identify`` runs it ``--duration`` s in lockstep with
``plant_simulator.pose_noise_std`` of 1 mm, 1 mm, 1 mrad, and
:func:`ofc_robot.identify.identify` fits the bag, starting from the paper's robot. Then the
paper's law with the identified model (what ``identified.yaml`` holds) drives the true plant
on paper-1 (:func:`ofc_robot.simulation.simulate_sampled`, midpoint, 100 Hz), and so does the
law with the paper's model, for comparison: success is ``err_norm < 0.05`` at 29.9 s.
The analysis of one plant runs in a second process while the loop of the next one runs.
Run from the repository root::

    .venv/bin/python bench/identify_bench.py --plants 20 --json identify_bench.json

With ``--clock realtime --pose-latency 0.02`` the loop runs in real time with 20 ms of pose
latency. Then each bag is also fitted two other ways, side by side (``variants``): with only
the plant's periodic ``joint_states`` samples (the effort at each tick, without the samples
at each change: what a ros2_control broadcaster reports), and with ``wheel_torque`` timed by
the bag's receive (log) time (``--torque-time receive``). ``receive_time_error`` compares each
command's receive time in the bag with the time the plant applied it (its ``joint_states``
sample at that change, matched by the torque's values). A variant that the default limits
refuse is fitted again with a relative standard error limit of 5 % to see its estimate
(``refused_at_default``).
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from machine_info import machine  # noqa: E402
import numpy as np  # noqa: E402
from ofc_nodes.tools.processes import allocate_domain_id  # noqa: E402
from ofc_robot.identify import (IdentificationError, IdentificationOptions,  # noqa: E402
                                identify, MODEL_CONSTANTS, model_constants, read_bag,
                                Recording)
from ofc_robot.model import RobotParameters  # noqa: E402
from ofc_robot.scenario import load_scenario  # noqa: E402
from ofc_robot.simulation import simulate_sampled  # noqa: E402

DRAWN = ('m_c', 'm_w', 'I_c', 'I_w', 'I_m', 'a', 'd11', 'd22')
SUCCESS_TIME = 29.9
SUCCESS_ERR = 0.05
# The refusal limit for a variant that the default one refuses, to see its estimate anyway.
RELAXED = IdentificationOptions(max_relative_error=0.05)


def draw_plants(count, spread, seed):
    """Return ``count`` plants: each drawn parameter times a factor in ``1 +- spread``."""
    rng = np.random.default_rng(seed)
    nominal = RobotParameters()
    plants = []
    for _ in range(count):
        factors = rng.uniform(1.0 - spread, 1.0 + spread, len(DRAWN))
        plants.append(RobotParameters(**{
            'r': nominal.r, 'b': nominal.b,
            **{name: getattr(nominal, name) * f for name, f in zip(DRAWN, factors)}}))
    return plants


def run_loop(index, plant, out, args):
    """Run ``ofc-loop`` on the identification reference with ``plant`` as the plant's robot."""
    command = [sys.executable, '-m', 'ofc_nodes.tools.loop', '--scenario', 'identify',
               '--duration', str(args.duration), '--out', str(out), '--clock', args.clock,
               '--domain-id', str(allocate_domain_id(f'identify-bench-{index}')),
               '--quiet', '--set', 'plant_simulator.pose_noise_std=[0.001,0.001,0.001]',
               '--set', f'plant_simulator.noise_seed={index + 1}']
    for name in DRAWN:
        command += ['--set', f'plant_simulator.robot.{name}={getattr(plant, name)!r}']
    if args.pose_latency:
        command += ['--set', f'plant_simulator.pose_latency={args.pose_latency!r}']
    result = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout,
                            cwd=REPO_ROOT)
    if result.returncode != 0:
        raise RuntimeError(f'ofc-loop failed ({result.returncode}): {result.stderr[-2000:]}')


def success(scenario, plant_robot):
    """Return err_norm at ``SUCCESS_TIME`` on paper-1 with the law's model against the plant."""
    run = simulate_sampled(scenario, duration=30.0, plant_robot=plant_robot, scheme='midpoint',
                           rate_hz=100.0)
    t = run.columns['t']
    return float(run.columns['err_norm'][int(np.argmin(np.abs(t - SUCCESS_TIME)))])


def relative_errors(found, true):
    """
    Return the relative errors of every identifiable quantity, each against its own true value.

    ``m12`` is judged against ``m11``, the scale of the inertia matrix: its own value is small
    and may be zero (``m b^2 = I``). The physical combinations ``m11 + m12 = r^2 m / 2 + I_w``
    and ``m11 - m12 = r^2 I / (2 b^2) + I_w`` are judged against themselves, and so is
    ``d11 - d22``.
    """
    quantities = {
        'm11': lambda v: v[0], 'm12': lambda v: v[1], 'c': lambda v: v[2], 'd11': lambda v: v[3],
        'd22': lambda v: v[4], 'm11 + m12': lambda v: v[0] + v[1],
        'm11 - m12': lambda v: v[0] - v[1], 'd11 - d22': lambda v: v[3] - v[4]}
    scales = {name: abs(get(true)) for name, get in quantities.items()}
    scales['m12'] = abs(true[0])
    return {name: float((get(found) - get(true)) / scales[name])
            for name, get in quantities.items()}


def fit(recording, true, options=None):
    """Identify one recording; return the result and its row entries (or the refusal)."""
    try:
        result = identify([recording], RobotParameters(), options)
    except IdentificationError as error:
        return None, {'refused': str(error)}
    return result, {
        'identified': dict(zip(MODEL_CONSTANTS, map(float, result.theta))),
        'standard_error': dict(zip(MODEL_CONSTANTS, map(float, result.standard_errors))),
        'relative_error': relative_errors(result.theta, true),
        'torque_topic': result.data[0]['torque_topic'],
        'torque_time': result.data[0]['torque_time'],
    }


def variant(recording, true):
    """
    Fit a variant; if the default limits refuse it, again with ``RELAXED`` to see its estimate.

    A record with the torques' times wrong fits worse, and its standard errors grow: the
    weakest direction can pass the default 1 % limit of refusal.
    """
    _, entries = fit(recording, true)
    if 'refused' in entries:
        _, relaxed = fit(recording, true, RELAXED)
        entries = dict(relaxed, refused_at_default=entries['refused'])
    return entries


def tick_samples_only(recording):
    """Return ``recording`` with only the torque samples at pose stamps (the periodic ones)."""
    ticks = np.isin(recording.torque_t, recording.t)
    return Recording(recording.t, recording.pose, recording.torque_t[ticks],
                     recording.torque[ticks], dict(recording.source, torque='tick samples'))


def receive_time_error(commands, applied):
    """
    Return how far each command's receive time is from when the plant applied it [s].

    ``commands`` is ``wheel_torque`` by receive time, ``applied`` the plant's ``joint_states``;
    a command is matched to the change sample (not at a pose stamp) of the same two values
    nearest in time. Zero torques (the watchdogs' too) are left out: they are not unique.
    """
    changes = {}
    for t, torque in zip(applied.torque_t, applied.torque):
        if t not in applied.t and any(torque):
            changes.setdefault(tuple(torque), []).append(t)
    errors = []
    for t, torque in zip(commands.torque_t, commands.torque):
        if any(torque) and tuple(torque) in changes:
            errors.append(t - min(changes[tuple(torque)], key=lambda c: abs(c - t)))
    errors = np.array(errors)
    nonzero = int(sum(any(torque) for torque in commands.torque))
    if not errors.size:
        return {'matched': 0, 'commands': nonzero}
    return {'matched': int(errors.size), 'commands': nonzero,
            'median_ms': float(np.median(errors) * 1e3),
            'p05_ms': float(np.percentile(errors, 5) * 1e3),
            'p95_ms': float(np.percentile(errors, 95) * 1e3),
            'min_ms': float(errors.min() * 1e3), 'max_ms': float(errors.max() * 1e3)}


def analyse(index, plant, bag, clock):
    """Identify one plant from its bag and run paper-1 with the identified model."""
    true = model_constants(plant)
    measured = read_bag(bag)
    result, entries = fit(measured, true)
    if result is None:
        return {'plant': index, **entries}
    paper_1 = load_scenario('paper-1')
    row = {
        'plant': index,
        'true': dict(zip(MODEL_CONSTANTS, map(float, true))),
        **entries,
        'err_norm_29_9_identified': success(paper_1.with_changes(robot=result.physical), plant),
        'err_norm_29_9_nominal': success(paper_1, plant),
        'noise': list(result.noise),
    }
    if clock == 'realtime':
        commands = read_bag(bag, torque_topic='wheel_torque', torque_time='receive')
        row['variants'] = {
            'joint_states, tick samples only': variant(tick_samples_only(measured), true),
            'wheel_torque by receive time': variant(commands, true)}
        row['receive_time_error'] = receive_time_error(commands, measured)
    return row


def summarize(rows):
    """
    Return the worst errors, the plants within bounds and the standard errors' calibration.

    The calibration is the RMS over the plants of each constant's error divided by its
    standard error: about 1 when the standard errors say how far an estimate is off.
    """
    names = list(rows[0]['relative_error']) if rows else []
    within = {name: 0.05 if name == 'd11 - d22' else 0.02 for name in names}
    variants = {}
    for name in (rows[0].get('variants', {}) if rows else {}):
        fitted = [r['variants'][name] for r in rows if 'refused' not in r['variants'][name]]
        # One refused at ofc-identify's default limit and fitted again at 5 % shows its
        # estimate in the worst errors, but is not within bounds: ofc-identify would give no
        # estimate (exit 2).
        accepted = [f for f in fitted if 'refused_at_default' not in f]
        variants[name] = {
            'refused': len(rows) - len(fitted),
            'refused_at_default_limit': len(fitted) - len(accepted),
            'worst_relative_error': {q: max(abs(f['relative_error'][q]) for f in fitted)
                                     for q in names} if fitted else {},
            'plants_within_bounds': sum(all(abs(f['relative_error'][q]) <= within[q]
                                            for q in names) for f in accepted)}
    receive = [r['receive_time_error'] for r in rows
               if r.get('receive_time_error', {}).get('matched')]
    return {
        'worst_relative_error': {name: max(abs(r['relative_error'][name]) for r in rows)
                                 for name in names},
        'bound': within,
        'plants_within_bounds': sum(all(abs(r['relative_error'][n]) <= within[n] for n in names)
                                    for r in rows),
        'error_over_standard_error_rms': {
            name: float(np.sqrt(np.mean([((r['identified'][name] - r['true'][name])
                                          / r['standard_error'][name]) ** 2 for r in rows])))
            for name in MODEL_CONSTANTS} if rows else {},
        'success_identified': sum(r['err_norm_29_9_identified'] < SUCCESS_ERR for r in rows),
        'success_nominal': sum(r['err_norm_29_9_nominal'] < SUCCESS_ERR for r in rows),
        **({'variants': variants} if variants else {}),
        **({'receive_time_error_ms': {
            'median_of_medians': float(np.median([e['median_ms'] for e in receive])),
            'p05_lowest': min(e['p05_ms'] for e in receive),
            'p95_highest': max(e['p95_ms'] for e in receive),
            'min': min(e['min_ms'] for e in receive), 'max': max(e['max_ms'] for e in receive),
            'matched': sum(e['matched'] for e in receive),
            'commands': sum(e['commands'] for e in receive)}} if receive else {}),
    }


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--plants', type=int, default=20)
    parser.add_argument('--spread', type=float, default=0.3)
    parser.add_argument('--seed', type=int, default=18)
    parser.add_argument('--duration', type=float, default=60.0)
    parser.add_argument('--clock', choices=('lockstep', 'realtime'), default='lockstep')
    parser.add_argument('--pose-latency', type=float, default=0.0)
    parser.add_argument('--timeout', type=float, default=600.0)
    parser.add_argument('--json', default=None, help='write the results here')
    parser.add_argument('--summarize', default=None, metavar='JSON',
                        help='print the summary of the rows of an earlier --json, run nothing')
    args = parser.parse_args(argv)
    if args.summarize:
        print(json.dumps(summarize(json.loads(Path(args.summarize).read_text())['rows']),
                         indent=2))
        return 0
    os.environ.setdefault('PYTHONPATH', str(REPO_ROOT))
    machine_lines = machine()
    started = time.monotonic()
    plants = draw_plants(args.plants, args.spread, args.seed)
    rows, refused, failed = [], [], []
    with tempfile.TemporaryDirectory(prefix='identify-bench-') as tmp, \
            ProcessPoolExecutor(max_workers=1) as pool:
        futures = []
        for index, plant in enumerate(plants):
            out = Path(tmp) / f'plant_{index}'
            try:
                run_loop(index, plant, out, args)
            except (RuntimeError, subprocess.TimeoutExpired) as error:
                print(f'plant {index:2d}: the loop failed: {error}', flush=True)
                failed.append({'plant': index, 'loop_failed': str(error)})
                continue
            futures.append(pool.submit(analyse, index, plant, out / 'bag', args.clock))
        for future in futures:
            row = future.result()
            if 'refused' in row:
                print(f"plant {row['plant']:2d}: refused: {row['refused']}", flush=True)
                refused.append(row)
                continue
            rows.append(row)
            errors = row['relative_error']
            print(f"plant {row['plant']:2d}: " + ' '.join(
                f'{name} {100 * value:+.3f}%' for name, value in errors.items())
                + f" | err_norm(29.9) identified {row['err_norm_29_9_identified']:.4f}"
                f" nominal {row['err_norm_29_9_nominal']:.4f}", flush=True)
            for name, variant in row.get('variants', {}).items():
                print(f'          {name}: ' + (variant.get('refused') or ' '.join(
                    f'{q} {100 * v:+.3f}%' for q, v in variant['relative_error'].items())),
                    flush=True)
    summary = {
        'machine': machine_lines, 'wall_time_s': time.monotonic() - started,
        'plants': len(plants), 'loop_failed': failed, 'refused': refused,
        'spread': args.spread, 'seed': args.seed,
        'duration': args.duration, 'clock': args.clock, 'pose_latency': args.pose_latency,
        **summarize(rows), 'rows': rows,
    }
    print(json.dumps({k: v for k, v in summary.items() if k != 'rows'}, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
