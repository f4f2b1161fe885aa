#!/usr/bin/env python3
"""
Run every fault of docs/reliability.md through the real loop and print the figures table.

Each fault is one ``ofc-loop --clock realtime --rate 200`` run of ``paper-1`` (the soak runs
``circle``); the figures come from its summary.json and bag. Run from the repository root::

    .venv/bin/python bench/fault_report.py [--soak 600] [--json faults.json]
"""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_nodes.tools import bag_tools  # noqa: E402

FAULT_FILES = {
    'dropout': '    dropout:\n      start: 4.0\n      duration: 1.0\n',
    'bad_values': ''.join(f'    {name}:\n      times: [{at}]\n' for name, at in (
        ('nan', 3.0), ('inf', 3.5), ('zero_quaternion', 4.0), ('jump', 4.5), ('future', 5.0))),
    'loss': '    drop_probability: 0.2\n    jitter_max: 0.003\n    duplicate_probability: 0.05\n'
            '    seed: 7\n',
}
CASES = [
    ('pose dropout, 1 s at t = 4 s', 'dropout', 12, ['--faults', 'dropout'],
     'test_pose_dropout_falls_to_zero_torque_and_resumes_without_a_spike'),
    ('NaN, Inf, zero quaternion, 50 m jump, stamp 30 s ahead', 'bad_values', 10,
     ['--faults', 'bad_values'], 'test_bad_values_are_rejected_counted_and_never_published'),
    ('20 % of poses dropped, jitter up to 3 ms, 5 % duplicated', 'loss', 12,
     ['--faults', 'loss'], 'test_lost_jittered_and_duplicated_poses_still_converge'),
    ('emergency stop, 2 s at t = 4 s', 'estop', 12, ['--estop', '4+2'],
     'test_emergency_stop_forces_zero_torque_until_released'),
    ('torque limit 90 N m (peak demand 160 N m)', 'limit', 20,
     ['--set', 'controller.torque_limit=90.0', '--set', 'plant_simulator.torque_limit=90.0'],
     'test_torque_limit_is_honoured_by_every_torque'),
] + [(f'{node} killed at t = 4 s, restarted 1 s later', f'restart_{node}', 16,
      ['--restart', f'{node}@4+1'], 'test_a_node_killed_and_restarted_mid_run_recovers')
     for node in ('observer', 'controller', 'reference')]


def run(name, duration, options, workdir, scenario='paper-1'):
    """Run one ofc-loop and return its summary and output folder."""
    out = workdir / name
    resolved = []
    for option in options:
        if option in FAULT_FILES:
            path = workdir / f'{option}.yaml'
            path.write_text('/**/fault_injector:\n  ros__parameters:\n' + FAULT_FILES[option])
            option = str(path)
        resolved.append(option)
    command = [sys.executable, '-m', 'ofc_nodes.tools.loop', '--scenario', scenario, '--clock',
               'realtime', '--rate', '200', '--duration', str(duration), '--quiet',
               '--out', str(out), *resolved]
    subprocess.run(command, check=True, timeout=duration * 5 + 120)
    return json.loads((out / 'summary.json').read_text()), out


def figures(key, summary, out):
    """Return the measured figures of one case as text."""
    t0 = bag_tools.first_pose_stamp(out / 'bag')
    rows = [(t - t0, a, b) for t, a, b in bag_tools.torques(out / 'bag')]
    zero = [t for t, a, b in rows if a == 0.0 and b == 0.0]
    parts = []
    if key in ('dropout', 'estop'):
        start, end = 4.0, 6.0
        if key == 'dropout':
            # Where the poses that reached the controller stop and start again.
            start, end = (t - t0 for t in bag_tools.longest_gap(out / 'bag', '/pose'))
        first_zero = min((t for t in zero if t > start), default=None)
        resumed = min((t for t, a, b in rows if t > end and (a or b)), default=None)
        parts.append(f'zero torque {1e3 * (first_zero - start):.0f} ms after the fault'
                     if first_zero else 'no zero torque')
        if resumed:
            parts.append(f'torque back {1e3 * (resumed - end):.0f} ms after it ended')
    if key.startswith('restart_'):
        restart = summary['restarts'][0]
        gap = [t for t in zero if t > restart['stopped_at']]
        back = min((t for t, a, b in rows if t > restart['restarted_at'] and (a or b)),
                   default=None)
        parts.append(f'restarted at t = {restart["restarted_at"]:.2f} s')
        if back is not None:
            parts.append(f'torque {back - restart["stopped_at"]:.2f} s after the kill')
        parts.append(f'{len(gap)} zero torques while down')
    if key == 'limit':
        peak = max(max(abs(a), abs(b)) for _, a, b in rows)
        parts.append(f'max |tau| {peak:.1f} N m, '
                     f'{summary["diagnostics"]["/controller"]["saturated torques"]} saturated')
    rejected = {}
    for node in ('/controller', '/observer'):
        for k, v in summary['diagnostics'].get(node, {}).items():
            if k.startswith('rejected: '):
                rejected[f'{node[1:]}: {k[10:]}'] = v
    if rejected and key in ('bad_values', 'loss'):
        parts.append('rejected ' + ', '.join(f'{k} {v}' for k, v in sorted(rejected.items())))
    parts.append(f'final error {summary["final"]["err_norm"]:.3f}')
    return '; '.join(parts)


def main(argv=None):
    """Run all cases and print the Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--soak', type=float, default=60.0, help='soak length [s]')
    parser.add_argument('--only', nargs='*', default=None, help='run only these cases (keys)')
    parser.add_argument('--json', default=None)
    args = parser.parse_args(argv)
    lines = ['| fault | measured (real time, 200 Hz) | non-finite published | test |',
             '|---|---|---|---|']
    total_non_finite = 0
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        for title, key, duration, options, test in CASES:
            if args.only is not None and key not in args.only:
                continue
            summary, out = run(key, duration, options, workdir)
            non_finite = sum(summary['non_finite_published'].values())
            total_non_finite += non_finite
            text = figures(key, summary, out)
            report[key] = {'figures': text, 'non_finite': non_finite}
            lines.append(f'| {title} | {text} | {non_finite} | `{test}` |')
        if args.only is not None and 'soak' not in args.only:
            print('\n'.join(lines))
            return 0
        summary, out = run('soak', args.soak, [], workdir, scenario='circle')
        growth = []
        for node, samples in summary['resources'].items():
            if node == 'columns' or len(samples) < 3:
                continue
            settled = [s for s in samples if s[0] > 15.0] or samples
            cpu = (settled[-1][2] - settled[0][2]) / max(settled[-1][0] - settled[0][0], 1e-9)
            growth.append(f'{node} {settled[0][1] / 1024:.0f} -> {settled[-1][1] / 1024:.0f} MB,'
                          f' CPU {100 * cpu:.0f} %')
        non_finite = sum(summary['non_finite_published'].values())
        total_non_finite += non_finite
        lines.append(f'| soak {args.soak:g} s (circle) | {"; ".join(growth)}; final error '
                     f'{summary["final"]["err_norm"]:.4f} | {non_finite} | '
                     '`test_one_minute_at_200_hz_shows_no_growth_and_no_drift` |')
        report['soak'] = {'resources': summary['resources'],
                          'final_err_norm': summary['final']['err_norm']}
    lines.append(f'\nNon-finite numbers published by the nodes, all runs together: '
                 f'{total_non_finite}.')
    print('\n'.join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
