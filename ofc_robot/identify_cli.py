"""
``ofc-identify``: the model constants of (1) from recorded pose and torque.

``ofc-identify BAG_OR_CSV... --out DIR [--params FILE]`` reads ``ofc-loop`` bags, bags of any
robot (topic names as options) and ofc's ``trajectory.csv``, fits model (1)
(:func:`ofc_robot.identify.identify`) and writes ``DIR/identified.yaml`` (a parameter file
that the nodes and ``ofc-sim`` take as it is), ``DIR/identification.json`` and
``DIR/identification.png``. Poor data is refused with the reason and exit code 2.
"""

import argparse
import copy
import json
import pathlib
import sys

import numpy as np
from ofc_robot.identify import (DEFAULT_JOINTS, HELD_PARAMETERS, IdentificationError,
                                IdentificationOptions, identify, MODEL_CONSTANTS, model_constants,
                                read_bag, read_trajectory_csv, relative_scale,
                                SOLVED_PARAMETERS, TORQUE_TIMES, UNITS)
from ofc_robot.model import RobotParameters
from ofc_robot.scenario import load_document
import yaml

METHOD = ('output-error fit over shooting segments (Ljung, System Identification, 1999; '
          'Bock and Plitt, 1984): each segment starts from a fitted state, model (1) is '
          'simulated under the measured torques, scipy.optimize.least_squares fits the '
          'weighted pose residuals; docs/derivations.md, section 15')
STANDARD_ERRORS = ('local standard errors: the residual variance of the weighted residuals '
                   'times the (J^T J)^-1 block of the model constants at the solution')


def build_parser():
    """Return the argument parser of ``ofc-identify``."""
    parser = argparse.ArgumentParser(
        prog='ofc-identify', description='Identify the model constants m11, m12, c, d11, d22 '
        'of model (1) from recorded pose and wheel torque (bags or trajectory.csv).')
    parser.add_argument('inputs', nargs='+', metavar='BAG_OR_CSV',
                        help='bag folders (mcap or sqlite3) or trajectory.csv files of one robot')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--params', default=None,
                        help='parameter file (or config name) giving r, b, the held m_w, I_w, '
                        'I_m and the start of the fit (default: the robot of the paper)')
    parser.add_argument('--namespace', default='', help='namespace of the topics of the robot')
    parser.add_argument('--pose-topic', default='pose',
                        help='geometry_msgs/PoseStamped or nav_msgs/Odometry topic (default: '
                        'pose)')
    parser.add_argument('--torque-topic', default=None,
                        help='sensor_msgs/JointState topic with the wheel torques in effort, '
                        'or std_msgs/Float64MultiArray effort commands (default: '
                        'joint_states, the measured effort, else wheel_torque, else '
                        'effort_controller/commands)')
    parser.add_argument('--torque-time', choices=TORQUE_TIMES, default='auto',
                        help="time of each torque of a bag: its header stamp, or the bag's "
                        'log (receive) time, right for commands (wheel_torque, stamped with '
                        "the pose they came from) in a bag recorded on the robot's host; "
                        'auto (default): the stamp for joint_states, the log time for a '
                        "command if the log times are on the stamps' clock; what was used is "
                        'in identification.json, data[].torque_time')
    parser.add_argument('--joints', nargs=2, default=list(DEFAULT_JOINTS),
                        metavar=('RIGHT', 'LEFT'), help='wheel joint names')
    parser.add_argument('--command-joints', nargs=2, default=None, metavar=('FIRST', 'SECOND'),
                        help='for a std_msgs/Float64MultiArray torque topic (effort commands, '
                        'unstamped, timed by the log time): the joints in the order of its '
                        'values (default: the --joints order, right then left)')
    defaults = IdentificationOptions()
    parser.add_argument('--segment', type=float, default=defaults.segment,
                        help='shooting segment [s]')
    parser.add_argument('--min-duration', type=float, default=defaults.min_duration,
                        help='shortest record accepted [s]')
    parser.add_argument('--max-pose-noise', type=float, nargs=2,
                        default=list(defaults.max_pose_noise), metavar=('METRES', 'RADIANS'),
                        help='largest pose noise accepted')
    parser.add_argument('--max-relative-error', type=float,
                        default=defaults.max_relative_error,
                        help='largest relative standard error accepted along the '
                        'worst-determined direction')
    return parser


def read_input(path, args):
    """Read one bag folder or trajectory.csv."""
    path = pathlib.Path(path)
    if path.is_dir() or path.suffix in ('.mcap', '.db3'):
        folder = path if path.is_dir() else path.parent
        return read_bag(folder, args.pose_topic, args.torque_topic, args.namespace,
                        tuple(args.joints), args.torque_time,
                        None if args.command_joints is None else tuple(args.command_joints))
    if path.suffix == '.csv':
        return read_trajectory_csv(path)
    raise ValueError(f'{path}: neither a bag folder nor a .csv file')


def given_parameters(params):
    """Return ``(document, RobotParameters)`` of the ``--params`` file (defaults if None)."""
    if params is None:
        return {'/**': {'ros__parameters': {}}}, RobotParameters()
    _, document = load_document(params)
    shared = (document or {}).get('/**', {}).get('ros__parameters', {}) or {}
    return document, RobotParameters.from_mapping(shared.get('robot') or {})


def identified_document(document, result):
    """Return the parameter document with the identified physical robot in ``/**``."""
    document = copy.deepcopy(document) or {}
    shared = document.setdefault('/**', {}).setdefault('ros__parameters', {})
    physical = result.physical
    shared['robot'] = {name: float(getattr(physical, name)) for name in (
        'r', 'b', 'a', 'm_c', 'm_w', 'I_c', 'I_w', 'I_m', 'd11', 'd22')}
    return document


def yaml_text(document, result):
    """Return ``identified.yaml``: comments on what was identified, then the parameters."""
    lines = ['# Written by ofc-identify. Identified from pose and torque: the model constants',
             '# of (1), with standard errors (residual variance times (J^T J)^-1):']
    for name, value, error in zip(MODEL_CONSTANTS, result.theta, result.standard_errors):
        lines.append(f'#   {name} = {value:.6g} +- {error:.2g} {UNITS[name]}')
    lines += ['# Only m11, m12, c, d11 and d22 are identifiable, not m_c, m_w, I_c, I_w, I_m',
              f'# and a one by one: r, b and {", ".join(HELD_PARAMETERS)} are held at the given '
              'values and',
              f'# {", ".join(SOLVED_PARAMETERS)} solved so that the model constants of this '
              'robot equal the',
              '# identified ones exactly. See identification.json.']
    return '\n'.join(lines) + '\n' + yaml.safe_dump(document, sort_keys=False)


def summary(result, inputs, options):
    """
    Return the content of ``identification.json``.

    ``torque_time`` lists how the torques were timed (``stamp`` or ``receive``); each entry
    of ``data`` says it for its file, with the reason.
    """
    scale = relative_scale(result.theta)
    derived = result.derived()
    return {
        'method': METHOD,
        'standard_errors': STANDARD_ERRORS,
        'identifiable': list(MODEL_CONSTANTS),
        'not_identifiable_separately': ['m_c', 'm_w', 'I_c', 'I_w', 'I_m', 'a'],
        'estimates': {name: {'value': float(v), 'standard_error': float(e), 'unit': UNITS[name],
                             'relative_standard_error': float(e / s)}
                      for name, v, e, s in zip(MODEL_CONSTANTS, result.theta,
                                               result.standard_errors, scale)},
        'relative_to': 'm11 for m11, m12 and c; d11 and d22 for themselves',
        'combinations': {name: {'value': v, 'standard_error': e, 'unit': unit}
                         for name, (v, e, unit) in derived.items()},
        'covariance': result.covariance.tolist(),
        'given': {name: float(getattr(result.given, name)) for name in (
            'r', 'b', 'a', 'm_c', 'm_w', 'I_c', 'I_w', 'I_m', 'd11', 'd22')},
        'given_model_constants': dict(zip(MODEL_CONSTANTS,
                                          map(float, model_constants(result.given)))),
        'physical_parameters_written': {
            'values': {name: float(getattr(result.physical, name)) for name in (
                'r', 'b', 'a', 'm_c', 'm_w', 'I_c', 'I_w', 'I_m', 'd11', 'd22')},
            'held_at_given': ['r', 'b'] + list(HELD_PARAMETERS),
            'solved': list(SOLVED_PARAMETERS),
            'note': 'one physical set among many with the identified model constants'},
        'fit': {'residual_rms': result.residual_rms,
                'residual_variance_weighted': result.residual_variance,
                'pose_noise_estimate': {'position_m': result.noise[0],
                                        'yaw_rad': result.noise[1]},
                'singular_values_scaled': result.singular_values.tolist(),
                'weakest_direction': dict(zip(MODEL_CONSTANTS,
                                              map(float, result.weakest_direction))),
                **result.optimizer},
        'data': result.data,
        'inputs': [str(p) for p in inputs],
        'torque_time': sorted({d['torque_time'] for d in result.data}),
        'options': {'segment': options.segment, 'min_duration': options.min_duration,
                    'max_pose_noise': list(options.max_pose_noise),
                    'max_relative_error': options.max_relative_error,
                    'max_substep': options.max_substep},
    }


def plot(result, path):
    """Write the measured against the predicted motion, and the residuals."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    prediction = result.prediction
    t, measured, predicted = prediction['t'], prediction['measured'], prediction['predicted']
    segment = prediction['segment']
    figure, axes = plt.subplots(2, 2, figsize=(11, 8))
    path_axes = axes[0, 0]
    path_axes.plot(measured[:, 0], measured[:, 1], '.', markersize=1.5, label='measured')
    for s in np.unique(segment):
        where = segment == s
        path_axes.plot(predicted[where, 0], predicted[where, 1], 'r-', linewidth=0.8,
                       label='predicted (one line per segment)' if s == 0 else None)
    path_axes.set_xlabel('x [m]')
    path_axes.set_ylabel('y [m]')
    path_axes.set_aspect('equal', adjustable='datalim')
    path_axes.legend()
    path_axes.set_title('path')
    yaw = axes[0, 1]
    yaw.plot(t, measured[:, 2], '.', markersize=1.5, label='measured')
    yaw.plot(t, predicted[:, 2], 'r,', label='predicted')
    yaw.set_xlabel('t [s]')
    yaw.set_ylabel('phi [rad]')
    yaw.legend()
    yaw.set_title('yaw')
    residual = measured - predicted
    axes[1, 0].plot(t, residual[:, 0] * 1e3, ',', label='x')
    axes[1, 0].plot(t, residual[:, 1] * 1e3, ',', label='y')
    axes[1, 0].set_xlabel('t [s]')
    axes[1, 0].set_ylabel('measured - predicted [mm]')
    axes[1, 0].legend()
    axes[1, 0].set_title('position residuals')
    axes[1, 1].plot(t, residual[:, 2] * 1e3, ',')
    axes[1, 1].set_xlabel('t [s]')
    axes[1, 1].set_ylabel('measured - predicted [mrad]')
    axes[1, 1].set_title('yaw residuals')
    for item in axes.flat:
        item.grid(True)
    text = ', '.join(f'{n} = {v:.4g}' for n, v in zip(MODEL_CONSTANTS, result.theta))
    figure.suptitle(f'ofc-identify: {text}')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def main(argv=None):
    """Run ``ofc-identify``; return the exit code (2 for refused or invalid input)."""
    args = build_parser().parse_args(argv)
    try:
        options = IdentificationOptions(segment=args.segment, min_duration=args.min_duration,
                                        max_pose_noise=tuple(args.max_pose_noise),
                                        max_relative_error=args.max_relative_error)
        document, given = given_parameters(args.params)
        recordings = [read_input(path, args) for path in args.inputs]
        result = identify(recordings, given, options)
    except IdentificationError as error:
        print(f'ofc-identify: refused: {error}', file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError, OSError) as error:
        print(f'ofc-identify: error: {error}', file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'identified.yaml').write_text(yaml_text(identified_document(document, result),
                                                   result))
    (out / 'identification.json').write_text(json.dumps(summary(result, args.inputs, options),
                                                        indent=2, allow_nan=False))
    plot(result, out / 'identification.png')
    for name, value, error in zip(MODEL_CONSTANTS, result.theta, result.standard_errors):
        print(f'{name} = {value:.6g} +- {error:.2g} {UNITS[name]}')
    print(f'wrote {out / "identified.yaml"}, {out / "identification.json"}, '
          f'{out / "identification.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
