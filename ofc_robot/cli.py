"""``ofc-sim``: simulate a scenario offline; write trajectory.csv, summary.json and plots."""

import argparse
import sys

from ofc_robot.baselines import CONTROLLERS
from ofc_robot.report import write_outputs
from ofc_robot.scenario import load_parameters
from ofc_robot.simulation import MODES, simulate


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
                        help='observer discretization of the sampled mode: euler, rk4-zoh or '
                        'rk4-foh (scenario default)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated time [s] (scenario default)')
    parser.add_argument('--rtol', type=float, default=None,
                        help='relative tolerance of the continuous mode (default 1e-10)')
    parser.add_argument('--atol', type=float, default=None,
                        help='absolute tolerance of the continuous mode (default 1e-10); the '
                        'observer error cannot be read below about this value')
    parser.add_argument('--output-step', type=float, default=None,
                        help='spacing of the rows of the continuous mode [s] (default 0.01)')
    parser.add_argument('--controller', choices=CONTROLLERS, default='paper',
                        help='the law of the paper, or a baseline run in its place (sampled mode '
                        'only; docs/comparison.md)')
    parser.add_argument('--out', required=True, help='output folder')
    return parser


def main(argv=None):
    """Run ``ofc-sim``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        scenario, unused = load_parameters(args.scenario)
        if args.mode == 'continuous' and (args.rate or args.observer_method):
            raise ValueError('--rate and --observer-method apply to --mode sampled only')
        continuous_options = {name: value for name, value in (
            ('rtol', args.rtol), ('atol', args.atol), ('output_step', args.output_step))
            if value is not None}
        if args.mode == 'sampled' and continuous_options:
            raise ValueError('--rtol, --atol and --output-step apply to --mode continuous '
                             'only')
        result = simulate(scenario, args.mode, args.rate, args.observer_method, args.duration,
                          args.controller, **continuous_options)
    except (ValueError, FileNotFoundError) as error:
        print(f'ofc-sim: error: {error}', file=sys.stderr)
        return 2
    summary = write_outputs(result, args.out, {'parameters_for_the_nodes_only': unused,
                                               'controller': args.controller})
    print(f'{scenario.name}: {result.mode} run of {summary["duration"]:g} s in '
          f'{result.wall_time:.2f} s; final error norm {summary["final"]["err_norm"]:.3g}')
    if unused:
        print(f'  not simulated (parameters of the nodes only): {", ".join(unused)}')
    for path in summary['files']:
        print(f'  wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
