"""``ofc-check``: the paper's conditions for scenario files, as a table or JSON."""

import argparse
import json
import math
import sys

from ofc_robot.conditions import check_scenario, CHECK_STEP
from ofc_robot.parameters import default
from ofc_robot.scenario import load_document, parse_parameters

# The sections whose torque_limit clips what reaches the wheels: the controller's commands and
# the simulated plant's actuators.
TORQUE_LIMIT_SECTIONS = ('controller', 'plant_simulator')


def build_parser():
    """Return the argument parser of ``ofc-check``."""
    parser = argparse.ArgumentParser(
        prog='ofc-check', description='Check the conditions of Theorem 1, Assumption 1 and '
        'the observer design of Do, Jiang and Pan (2004) for scenario files, and the torque '
        'that the reference needs against torque_limit. Exit status: 0 if every condition '
        'holds, 1 if one fails or is undecided, 2 for a bad file or argument.')
    parser.add_argument('files', nargs='*', help='scenario YAML files (paths or names in '
                        'config/, as --scenario)')
    parser.add_argument('--scenario', action='append', default=[],
                        help='paper-1, paper-2, a YAML file name in config/, or a path '
                        '(repeatable)')
    parser.add_argument('--torque-limit', type=float, default=None,
                        help='per-wheel torque limit [N m] (default: the smallest '
                        'torque_limit of the controller and plant_simulator sections, else '
                        f"{default('torque_limit'):g}, the nodes' default)")
    parser.add_argument('--step', type=float, default=CHECK_STEP,
                        help=f'grid step of the reference over the horizon [s], below the '
                        f'window (default {CHECK_STEP:g})')
    parser.add_argument('--window', type=float, default=None,
                        help='window of Assumption 1 [s] (default: a quarter of the horizon; '
                        'a larger one than half of it is refused)')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    return parser


def torque_limit_of(document):
    """
    Return the smallest ``torque_limit`` that a parameter document sets, or the default.

    Parameters
    ----------
    document : dict
        A parsed scenario file (already accepted by ``parse_parameters``).

    Returns
    -------
    float
        The per-wheel torque limit [N m].

    """
    limits = []
    for key, body in document.items():
        parameters = (body or {}).get('ros__parameters') or {}
        if str(key).rsplit('/', 1)[-1] in TORQUE_LIMIT_SECTIONS and 'torque_limit' in parameters:
            limits.append(float(parameters['torque_limit']))
    return min(limits, default=default('torque_limit'))


def check_file(name_or_path, torque_limit=None, step=CHECK_STEP, window=None):
    """
    Check one scenario file.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        As ``ofc-sim --scenario``.
    torque_limit : float, optional
        Per-wheel torque limit [N m]; by default the file's (:func:`torque_limit_of`).
    step, window : float
        As :func:`ofc_robot.conditions.check_scenario` [s] (window: None for the default).

    Returns
    -------
    dict
        ``file``, ``scenario``, ``torque_limit``, ``passed`` and ``conditions`` (a list of
        :class:`ofc_robot.conditions.ConditionResult`).

    Raises
    ------
    ValueError, FileNotFoundError
        For a file that is not a valid scenario.

    """
    path, document = load_document(name_or_path)
    scenario, _ = parse_parameters(document, str(path), check_k_bound=False)
    limit = torque_limit_of(document) if torque_limit is None else torque_limit
    if not (limit > 0.0 and math.isfinite(limit)):
        raise ValueError(f'{path}: torque_limit must be finite and > 0, got {limit!r}')
    try:
        results = check_scenario(scenario, limit, step, window)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from None
    return {'file': str(path), 'scenario': scenario.name, 'torque_limit': limit,
            'passed': all(r.passed for r in results), 'conditions': results}


def _plain(value):
    """Return a value for JSON: non-finite floats as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def format_table(report):
    """Return the table of one file's conditions."""
    lines = [f'{report["file"]} (scenario {report["scenario"]}, torque_limit '
             f'{report["torque_limit"]:g} N m): {"PASS" if report["passed"] else "FAIL"}']
    width = max(len(r.name) for r in report['conditions'])
    reference_width = max(len(r.reference) for r in report['conditions'])
    for result in report['conditions']:
        lines.append(f'  {result.status}  {result.name:<{width}}  '
                     f'{result.reference:<{reference_width}}  {result.explanation}')
    return '\n'.join(lines)


def main(argv=None):
    """Run ``ofc-check``; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    names = args.scenario + args.files
    if not names:
        parser.print_usage(sys.stderr)
        print('ofc-check: error: give at least one scenario file or --scenario', file=sys.stderr)
        return 2
    reports = []
    for name in names:
        try:
            reports.append(check_file(name, args.torque_limit, args.step, args.window))
        except (ValueError, FileNotFoundError) as error:
            print(f'ofc-check: error: {error}', file=sys.stderr)
            return 2
    if args.json:
        data = [{**report, 'conditions': [
            {**r.to_dict(), 'values': {k: _plain(v) for k, v in r.values.items()}}
            for r in report['conditions']]} for report in reports]
        print(json.dumps(data, indent=2, allow_nan=False))
    else:
        print('\n\n'.join(format_table(report) for report in reports))
    return 0 if all(report['passed'] for report in reports) else 1


if __name__ == '__main__':
    sys.exit(main())
