"""``ofc-sim``: simulate a scenario offline; write trajectory.csv, summary.json and plots."""

import argparse
import sys

from ofc_robot.baselines import CONTROLLERS
from ofc_robot.report import write_outputs
from ofc_robot.sampled import SAMPLING_SCHEMES
from ofc_robot.scenario import load_parameters
from ofc_robot.simulation import CONTINUOUS_OPTIONS, MODES, SAMPLED_OPTIONS, simulate


# Flags whose names differ from the option they set.
FLAGS = {'pose_latency_jitter': '--latency-jitter',
         'latency_compensation': '--no-latency-compensation'}


def build_parser():
    """Return the argument parser of ``ofc-sim``."""
    parser = argparse.ArgumentParser(
        prog='ofc-sim', description='Simulate the output-feedback controller of Do, Jiang and '
        'Pan (2004) offline and write trajectory.csv, summary.json and PNG plots.')
    parser.add_argument('--scenario', required=True,
                        help='paper-1, paper-2, a YAML file name in config/, or a path')
    parser.add_argument('--mode', choices=MODES, default='continuous')
    parser.add_argument('--rate', type=float, default=None,
                        help='control rate of the sampled mode [Hz] (scenario default)')
    parser.add_argument('--observer-method', default=None,
                        help='observer discretization of the sampled mode: euler, rk4-zoh, '
                        'rk4-foh or rk4-foh-substeps (scenario default)')
    parser.add_argument('--scheme', choices=SAMPLING_SCHEMES, default=None,
                        help='sampled-data scheme of the sampled mode: midpoint (law at the '
                        'middle of the hold, second order) or zoh (the law sampled, first '
                        'order) (scenario default, controller.sampling_scheme)')
    parser.add_argument('--pose-latency', type=float, default=None,
                        help='sampled mode: delay from the stamp of a pose to its arrival [s] '
                        '(scenario default, plant_simulator.pose_latency)')
    parser.add_argument('--latency-jitter', dest='pose_latency_jitter', type=float,
                        default=None,
                        help='sampled mode: extra delay of each pose, uniform in [0, this] [s] '
                        '(scenario default, plant_simulator.pose_latency_jitter)')
    parser.add_argument('--latency-seed', type=int, default=None,
                        help='sampled mode: seed of the jitter (scenario default, '
                        'plant_simulator.latency_seed)')
    parser.add_argument('--computation-delay', action='store_true', default=None,
                        help='sampled mode: apply the torque computed at t_k from t_(k+1) '
                        '(scenario default, controller.computation_delay)')
    parser.add_argument('--no-latency-compensation', dest='latency_compensation',
                        action='store_false', default=None,
                        help='sampled mode: take the newest pose as current instead of '
                        'predicting to the time the torque acts (scenario default, '
                        'controller.latency_compensation)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated time [s] (scenario default)')
    parser.add_argument('--rtol', type=float, default=None,
                        help='relative tolerance of the continuous mode (default 1e-10)')
    parser.add_argument('--atol', type=float, default=None,
                        help='absolute tolerance of the continuous mode (default 1e-10); the '
                        'observer error cannot be read below about this value')
    parser.add_argument('--output-step', type=float, default=None,
                        help='spacing of the rows of the continuous mode [s] (default 0.01)')
    parser.add_argument('--controller', choices=CONTROLLERS, default=None,
                        help='sampled mode: the law of the paper (default), or a baseline run in '
                        'its place (docs/comparison.md)')
    parser.add_argument('--out', required=True, help='output folder')
    return parser


def planned_requests(scenario, duration):
    """Return a line per scheduled goal or path of a ``goals`` profile: its plan or refusal."""
    reference = scenario.make_reference()
    if not hasattr(reference, 'outcomes'):
        return []
    reference.sample(duration)  # applies every request due by then, as the run did
    return [f'  {kind} at {when:g} s: {"accepted, " if outcome.accepted else ""}'
            f'{outcome.reason}' for when, kind, outcome in reference.outcomes]


def main(argv=None):
    """Run ``ofc-sim``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        scenario, unused = load_parameters(args.scenario)
        # Options of the other mode are errors, not silently ignored.
        given = {mode: {name: getattr(args, name) for name in names
                        if getattr(args, name) is not None}
                 for mode, names in (('continuous', CONTINUOUS_OPTIONS),
                                     ('sampled', SAMPLED_OPTIONS + ('rate', 'observer_method')))}
        other = 'sampled' if args.mode == 'continuous' else 'continuous'
        if given[other]:
            flags = [FLAGS.get(name, '--' + name.replace('_', '-')) for name in given[other]]
            raise ValueError(f'{", ".join(flags)} apply to --mode {other} only')
        options = {name: value for name, value in given[args.mode].items()
                   if name not in ('rate', 'observer_method')}
        result = simulate(scenario, args.mode, args.rate, args.observer_method, args.duration,
                          **options)
    except (ValueError, FileNotFoundError) as error:
        print(f'ofc-sim: error: {error}', file=sys.stderr)
        return 2
    summary = write_outputs(result, args.out, {'parameters_for_the_nodes_only': unused,
                                               'controller': args.controller or 'paper'})
    print(f'{scenario.name}: {result.mode} run of {summary["duration"]:g} s in '
          f'{result.wall_time:.2f} s; final error norm {summary["final"]["err_norm"]:.3g}')
    if unused:
        print(f'  not simulated (parameters of the nodes only): {", ".join(unused)}')
    for line in planned_requests(scenario, summary['duration']):
        print(line)
    for path in summary['files']:
        print(f'  wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
