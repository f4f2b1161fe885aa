"""
``ofc-loop``: run a scenario through the real four-node loop and write what ``ofc-sim`` writes.

It starts the plant simulator, observer, controller and reference nodes as four processes
(or, with ``--layout robot``, the plant beside ``ofc-robot``, which hosts the other three)
talking over DDS (localhost only, on their own domain), records every topic into an mcap bag,
and at the end writes trajectory.csv, summary.json and the plots, with the distance to the
library's sampled simulation at the same rate.
"""

import argparse
from dataclasses import dataclass
import os
import pathlib
import re
import signal
import sys
import time

import numpy as np
from ofc_nodes.realtime import priority_argument
from ofc_nodes.tools.processes import (allocate_domain_id, DISCOVERY_RANGE_VARIABLE,
                                       DISCOVERY_RANGES, ProcessGroup, ros_environment)
from ofc_nodes.tools.trajectory_rows import recomputed_columns
from ofc_robot.report import write_outputs
from ofc_robot.resources import resolve_config
from ofc_robot.sampled_loop import newest_pose_stamps
from ofc_robot.scenario import load_scenario, scenario_from_node_values
from ofc_robot.simulation import (period_ns, simulate_sampled, SimulationResult,
                                  TRAJECTORY_COLUMNS)
import yaml

# Started in this order and stopped in the reverse one: the plant stops first.
NODES = ('reference', 'controller', 'observer', 'plant_simulator')
# Nodes whose modules are tools (ofc_nodes.tools), not the four nodes of the loop.
TOOL_NODES = ('fault_injector',)
# The nodes that ofc-robot hosts in one process (--layout robot), the plant in its own.
ROBOT_NODES = ('reference', 'observer', 'controller')
LAYOUTS = ('processes', 'robot')
# How long the recorder sleeps when it found no message waiting [s].
RECORDER_IDLE = 0.005
# (node, parameter, Scenario field) of the latency settings, which --set may change.
LATENCY_PARAMETERS = (('plant_simulator', 'pose_latency', 'pose_latency'),
                      ('plant_simulator', 'pose_latency_jitter', 'pose_latency_jitter'),
                      ('plant_simulator', 'latency_seed', 'latency_seed'),
                      ('controller', 'computation_delay', 'computation_delay'))
# Every logged column; the rows are matched by t.
COMPARED_COLUMNS = tuple(name for name in TRAJECTORY_COLUMNS if name != 't')


def build_parser():
    """Return the argument parser of ``ofc-loop``."""
    parser = argparse.ArgumentParser(
        prog='ofc-loop', description='Run a scenario through the ROS 2 loop of four nodes '
        '(plant simulator, observer, controller, reference) and write trajectory.csv, '
        'summary.json, plots and an mcap bag.')
    parser.add_argument('--scenario', required=True,
                        help='paper-1, paper-2, a YAML file name in config/, or a path')
    parser.add_argument('--rate', type=float, default=None, help='control rate [Hz]')
    parser.add_argument('--clock', choices=('lockstep', 'realtime'), default='lockstep')
    parser.add_argument('--namespace', default='', help='namespace of the robot, e.g. robot1')
    parser.add_argument('--duration', type=float, default=None, help='simulated time [s]')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain id (default: derived from the output folder)')
    parser.add_argument('--timeout', type=float, default=None,
                        help='wall-clock limit of the run [s] (default: from the duration)')
    parser.add_argument('--layout', choices=LAYOUTS, default='processes',
                        help='processes (default): the four nodes in four processes, as '
                        '`ros2 run` starts each; robot: the plant in one process, and the '
                        'reference, observer and controller in one (ofc-robot, the composed '
                        'bring-up for a fast loop)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help="executor of the nodes (default: events, rclpy's experimental "
                        'EventsExecutor, about three times faster)')
    parser.add_argument('--realtime-priority', type=priority_argument, default=None, metavar='N',
                        help="the four nodes' realtime_priority: SCHED_FIFO at N (1-99) for "
                        'their processes, and N - 1 (at least 1) for the recorder; 0 the '
                        'ordinary scheduler (default: as the parameter file says, 0 if it '
                        'does not)')
    parser.add_argument('--lock-memory', action='store_const', const=True, default=None,
                        help="the four nodes' lock_memory: each node process locks its memory "
                        '(mlockall; default: as the parameter file says, unlocked if it does '
                        'not)')
    parser.add_argument('--faults', default=None,
                        help='parameter file of a fault injector put between the plant and '
                        'the other nodes (see ofc_nodes/tools/fault_injector.py)')
    parser.add_argument('--restart', action='append', default=[], metavar='NODE@T+DOWN',
                        help='stop NODE when the loop reaches T seconds and start it again '
                        'DOWN seconds (wall clock) later; may be repeated (with --layout '
                        'robot, the plant only)')
    parser.add_argument('--respawn', action='append', default=[], metavar='NODE@T+DOWN',
                        help='kill NODE (SIGKILL, as a crash) when the loop reaches T seconds '
                        'and start it again DOWN seconds later with the same command line, as '
                        "a launch file's respawn does; may be repeated (with --layout robot, "
                        'the plant only)')
    parser.add_argument('--respawn-signal', choices=('KILL', 'TERM', 'INT'), default='KILL',
                        help='signal of --respawn (default KILL, a crash; TERM: `kill PID` or '
                        'a supervisor; INT: Ctrl-C)')
    parser.add_argument('--estop', action='append', default=[], metavar='T+LENGTH',
                        help='press the emergency stop at T seconds for LENGTH seconds')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='set a parameter of one node, e.g. controller.torque_limit=30.0')
    parser.add_argument('--discovery-range', type=str.upper, default=None,
                        choices=DISCOVERY_RANGES,
                        help='ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes (default: '
                        f'${DISCOVERY_RANGE_VARIABLE}, else LOCALHOST: nothing leaves this '
                        'host)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    return parser


def node_command(node, params_file, overrides, namespace, overrides_dir):
    """
    Return the command line that starts one node.

    The overrides go in a second parameter file, under the node's fully qualified name. rcl
    applies the sections that match a node in the order in which they first appear, so this
    one, new and last, wins over the scenario's ``/**`` and ``/**/NODE`` sections alike;
    ``-p NAME:=VALUE`` would not: it sets ``/**``, which a node's own section overrides.

    Parameters
    ----------
    node : str
        Module name in ofc_nodes (or ofc_nodes.tools for the fault injector).
    params_file : pathlib.Path
        The scenario's parameter file.
    overrides : dict
        Parameters that win over the file, by name.
    namespace : str
        Namespace, or ''.
    overrides_dir : pathlib.Path or str
        Folder for the overrides file (``NODE.overrides.yaml``).

    Returns
    -------
    list of str
        The command.

    """
    module = f'ofc_nodes.tools.{node}' if node in TOOL_NODES else f'ofc_nodes.{node}'
    return [sys.executable, '-m', module, '--ros-args', '--params-file', str(params_file)] \
        + overrides_arguments(node, overrides, namespace, overrides_dir) \
        + namespace_arguments(namespace)


def robot_command(params_file, overrides, namespace, overrides_dir):
    """
    Return the command line of ``ofc-robot``: the nodes of ``ROBOT_NODES`` in one process.

    Each node's overrides file, with its own section, comes after the scenario's, as each
    gets it from :func:`node_command`; ``overrides`` maps a node's name to its overrides.
    """
    command = [sys.executable, '-m', 'ofc_nodes.robot', '--ros-args', '--params-file',
               str(params_file)]
    for node in ROBOT_NODES:
        command += overrides_arguments(node, overrides.get(node), namespace, overrides_dir)
    return command + namespace_arguments(namespace)


def overrides_arguments(node, overrides, namespace, overrides_dir):
    """Write a node's overrides file (see :func:`node_command`); return its arguments."""
    if not overrides:
        return []
    ns = namespace.strip('/')
    stem = f'{ns.replace("/", "_")}_{node}' if ns else node
    path = pathlib.Path(overrides_dir) / f'{stem}.overrides.yaml'
    path.parent.mkdir(parents=True, exist_ok=True)
    fully_qualified = f'/{ns}/{node}' if ns else f'/{node}'
    path.write_text(yaml.safe_dump({fully_qualified: {'ros__parameters': dict(overrides)}}))
    return ['--params-file', str(path)]


def namespace_arguments(namespace):
    """Return the remappings that put a process's nodes, and its /clock, under a namespace."""
    ns = namespace.strip('/')
    return ['-r', f'__ns:=/{ns}', '-r', f'/clock:=/{ns}/clock'] if ns else []


def node_overrides(clock, rate, duration, executor='events', recorded=True,
                   realtime_priority=None, lock_memory=None):
    """
    Return the command-line parameters of each node for one run.

    Parameters
    ----------
    clock : str
        ``lockstep`` or ``realtime``.
    rate : float
        Control rate [Hz].
    duration : float
        ``scenario.duration`` [s].
    executor : str
        ``events`` or ``single``.
    recorded : bool
        Whether a recorder (ofc-loop's) subscribes too: each node then waits for it as well.
    realtime_priority : int, optional
        Every node's ``realtime_priority`` (SCHED_FIFO, 0: none); None leaves it to the
        parameter files.
    lock_memory : bool, optional
        Every node's ``lock_memory``; None leaves it to the parameter files.

    Returns
    -------
    dict
        Parameters by node name.

    """
    shared = {'clock_mode': clock, 'rate_hz': float(rate), 'scenario.duration': float(duration),
              'executor': executor}
    if realtime_priority is not None:
        shared['realtime_priority'] = int(realtime_priority)
    if lock_memory is not None:
        shared['lock_memory'] = bool(lock_memory)
    lockstep = clock == 'lockstep'
    sim_time = {'use_sim_time': lockstep}
    extra = 1 if recorded else 0
    # Each node waits for the peers it must not lose a message to.
    return {
        # In lockstep the observer, the controller and the reference read /clock (and the
        # recorder): a controller that missed the first clocks would time a torque wrongly.
        'plant_simulator': dict(shared, **{'expected_subscribers.pose': 2 + extra,
                                           'expected_subscribers.ground_truth': extra,
                                           'expected_subscribers.clock':
                                               (3 + extra) if lockstep else 0}),
        'observer': dict(shared, **sim_time, **{'expected_subscribers.state_estimate': 1 + extra,
                                                'expected_subscribers.observer_state': extra}),
        'controller': dict(shared, **sim_time,
                           **{'expected_subscribers.wheel_torque': 2 + extra}),
        'reference': dict(shared, **sim_time, **({} if lockstep else {
            'preview_step': 0.02, 'horizon': 0.3})),
        'fault_injector': {'executor': executor},
    }


def process_usage(pid):
    """Return ``(resident memory [kB], CPU time [s])`` of a process, from /proc."""
    try:
        with open(f'/proc/{pid}/status') as status:
            rss = next(int(line.split()[1]) for line in status if line.startswith('VmRSS:'))
        with open(f'/proc/{pid}/stat') as stat:
            fields = stat.read().rsplit(')', 1)[1].split()
        return rss, (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, StopIteration, ValueError, IndexError):
        return None


def _section_applies(key, node_name):
    """
    Return whether rcl applies a parameter file's section ``key`` to ``node_name``.

    ``node_name`` is fully qualified (``/robot1/controller``); in ``key``, ``*`` stands for
    one name and ``**`` for any number of them, and a key without its leading ``/`` is
    taken from the root, as rcl does.
    """
    pattern = ''
    for token in key.lstrip('/').split('/'):
        pattern += '(/[^/]+)*' if token == '**' else '/[^/]+' if token == '*' else \
            '/' + re.escape(token)
    return re.fullmatch(pattern, node_name) is not None


def recorded_joints(params_file, settings, namespace=''):
    """
    Return the right and left wheel joints that the controller names in its torques.

    From the parameter file's sections that rcl applies to the controller in ``namespace``
    (``/**``, ``/**/controller`` and its fully qualified name; the later a section, the more
    it counts), then ``--set controller.NAME=...`` (``settings``, as :func:`parse_settings`
    returns them), then the schema's defaults: the recorder takes each wheel's torque by its
    joint's name. Raises ``ValueError`` if ``joints`` does not list the two.
    """
    from ofc_nodes.parameters import joint_order
    from ofc_robot.parameters import default
    from ofc_robot.scenario import load_document

    names = ('joints', 'right_wheel_joint', 'left_wheel_joint')
    values = {name: default(name) for name in names}
    _, document = load_document(params_file)
    name = '/' + '/'.join(part for part in (namespace.strip('/'), 'controller') if part)
    for key, body in (document or {}).items():
        if _section_applies(str(key), name):
            parameters = (body or {}).get('ros__parameters') or {}
            values.update({name: parameters[name] for name in names if name in parameters})
    values.update({name: value for name, value in settings.get('controller', {}).items()
                   if name in names})
    return joint_order(values)[1]


def parse_timed(text, option):
    """Parse ``A+B`` (two times in seconds) of --restart and --estop."""
    try:
        start, length = (float(part) for part in text.split('+'))
    except ValueError:
        raise ValueError(f'{option} takes T+LENGTH in seconds, got {text!r}') from None
    return start, length


def parse_settings(settings):
    """Parse the --set options into ``{node: {parameter: value}}``; a value is YAML."""
    result = {}
    for setting in settings:
        name, _, text = setting.partition('=')
        node, _, parameter = name.partition('.')
        if not text or node not in NODES + ('fault_injector',) or not parameter:
            raise ValueError(f'--set takes NODE.PARAM=VALUE with NODE one of {list(NODES)}, '
                             f'got {setting!r}')
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f'--set {setting!r}: the value is not YAML: {error}') from None
        result.setdefault(node, {})[parameter] = value
    return result


def compare(ros_columns, library_columns):
    """Return the largest absolute difference per column over the common stamps."""
    ros_t = np.round(ros_columns['t'] * 1e9).astype(np.int64)
    lib_t = np.round(library_columns['t'] * 1e9).astype(np.int64)
    common, ros_index, lib_index = np.intersect1d(ros_t, lib_t, return_indices=True)
    differences = {name: float(np.max(np.abs(ros_columns[name][ros_index]
                                             - library_columns[name][lib_index])))
                   for name in COMPARED_COLUMNS} if common.size else {}
    return {'rows_compared': int(common.size), 'rows_library': int(lib_t.size),
            'max_abs_difference': max(differences.values()) if differences else None,
            'by_column': differences}


def ran_scenario(scenario, readback, say):
    """
    Return the scenario that the nodes ran, from their parameters read back, and its source.

    Parameters
    ----------
    scenario : Scenario
        The scenario file's, with the loop's rate and duration: used only when a node did not
        answer (and then the summary says so).
    readback : ParameterReadback
        The nodes' parameters.
    say : callable
        Prints a progress line.

    Returns
    -------
    tuple
        ``(scenario, source)``: ``source`` is ``'nodes'`` or the reason for the fallback.

    """
    if not readback.done:
        missing = sorted(set(readback.clients) - set(readback.values))
        reason = f'file: no parameters from {missing}'
        print(f'ofc-loop: warning: {reason}; the comparison uses the scenario file',
              file=sys.stderr)
        return scenario, reason
    try:
        ran = scenario_from_node_values(readback.values)
    except ValueError as error:
        reason = f"file: the nodes' parameters make no scenario: {error}"
        print(f'ofc-loop: warning: {reason}', file=sys.stderr)
        return scenario, reason
    if ran.to_dict() != scenario.to_dict():
        say("ofc-loop: the nodes run with parameters other than the file's; the comparison "
            'uses theirs')
    return ran, 'nodes'


def main(argv=None):
    """Run ``ofc-loop``; return the exit code."""
    args = build_parser().parse_args(argv)
    out = pathlib.Path(args.out).resolve()
    try:
        params_file = resolve_config(args.scenario)
        scenario = load_scenario(args.scenario)
    except (ValueError, FileNotFoundError) as error:
        print(f'ofc-loop: error: {error}', file=sys.stderr)
        return 2
    try:
        args.settings = parse_settings(args.set)
        args.restarts = []
        for option, texts in (('--restart', args.restart), ('--respawn', args.respawn)):
            for text in texts:
                node, _, timing = text.partition('@')
                if node not in NODES:
                    raise ValueError(f'{option}: unknown node {node!r}; one of {list(NODES)}')
                if args.layout == 'robot' and node in ROBOT_NODES:
                    # One node of a process cannot stop alone; the plant is on its own.
                    raise ValueError(f"{option}: with --layout robot, {node} shares ofc-robot's "
                                     'process with the other two hosted nodes; run it with '
                                     '--layout processes to stop it alone')
                args.restarts.append((node,) + parse_timed(timing, option)
                                     + (option == '--respawn',))
        args.stops = [parse_timed(text, '--estop') for text in args.estop]
        args.faults = str(resolve_config(args.faults)) if args.faults else None
        args.joints = recorded_joints(params_file, args.settings, args.namespace)
    except (ValueError, FileNotFoundError) as error:
        print(f'ofc-loop: error: {error}', file=sys.stderr)
        return 2
    rate = args.rate or scenario.rate_hz
    duration = args.duration or scenario.duration
    scenario = scenario.with_changes(rate_hz=rate, duration=duration)
    try:
        # OFC_DOMAIN_ID_RANGE, if set, must be a valid range: an error, not a traceback.
        domain_id = args.domain_id if args.domain_id is not None else allocate_domain_id(
            str(out))
        env = ros_environment(domain_id, discovery=args.discovery_range)
    except ValueError as error:
        print(f'ofc-loop: error: {error}', file=sys.stderr)
        return 2
    # This process's own participant (the recorder) joins the same domain.
    os.environ.update({k: v for k, v in env.items() if k.startswith(('ROS_', 'FASTRTPS'))})
    steps = int(round(duration * rate))
    timeout = args.timeout or 120.0 + steps / 40.0
    out.mkdir(parents=True, exist_ok=True)
    logs = out / 'logs'
    bag_path = out / 'bag'
    if bag_path.exists():
        for child in sorted(bag_path.iterdir()):
            child.unlink()
        bag_path.rmdir()
    try:
        return run(args, scenario, params_file, env, domain_id, out, logs, bag_path, timeout)
    except KeyboardInterrupt:
        # The nodes are stopped and the bag is closed on the way out of run().
        print(f'ofc-loop: interrupted; the nodes are stopped, the bag so far is in {bag_path}, '
              f'logs in {logs}', file=sys.stderr)
        return 130


def recorder_priority(nodes_priority):
    """
    Return the recorder's SCHED_FIFO priority beside nodes at ``nodes_priority`` (1-99).

    One below the nodes', and at least 1. Real-time too: on a loaded machine an ordinary
    recorder behind real-time nodes stalled the loop for seconds (the nodes wait for it, an
    expected subscriber, and its reader's queue). Below them: a node woken by the loop's
    next message preempts the recorder instead of waiting for it to block, as it must at
    one SCHED_FIFO priority. That made the recorded lockstep job 1.05-1.37 times as fast
    (BENCHMARKS.md, "The recorded job with the composed bring-up").
    """
    return max(1, nodes_priority - 1)


def planned_scenario(scenario, overrides):
    """Return the scenario with the latency settings that the nodes are given (``--set``)."""
    # With a computation delay the torque of the last period is stamped a period later; with
    # pose latency its pose is older than it.
    return scenario.with_changes(**{
        field: overrides[node][name] for node, name, field in LATENCY_PARAMETERS
        if name in overrides.get(node, {})})


@dataclass(frozen=True)
class RunPlan:
    """
    When a run is complete, and how long it may take.

    Attributes
    ----------
    clock : str
        ``lockstep`` or ``realtime``.
    duration : float
        Simulated duration [s].
    final_ns : int
        The last step's stamp, from the run's t = 0 [ns].
    delay_ns : int
        The controller's computation delay: one period, or 0 [ns].
    final_pose_ns : int
        Stamp of the newest pose that reaches the controller by the last step [ns].
    timeout : float
        Wall-time limit of the run [s].

    """

    clock: str
    duration: float
    final_ns: int
    delay_ns: int
    final_pose_ns: int
    timeout: float

    @classmethod
    def of(cls, planned, clock, timeout):
        """Return the plan of a run of ``planned`` (a Scenario with its latency settings)."""
        final_ns = int(round(planned.duration * 1e9))
        step_ns = period_ns(planned.rate_hz)
        final_pose_ns = newest_pose_stamps(
            range(0, final_ns + 1, step_ns), planned.pose_latency, planned.pose_latency_jitter,
            planned.latency_seed)[-1]
        return cls(clock, planned.duration, final_ns,
                   step_ns if planned.computation_delay else 0, final_pose_ns, timeout)

    def is_complete(self, recorder):
        """Return whether the recorder has the torque of the last step."""
        # Real time: the trajectory's t = 0 is the reference's (the controller's
        # tracking_start), else the first pose; the zero torques sent while a node waits for
        # the stop or the reference may come before it.
        last = recorder.last_torque_ns
        if self.clock == 'lockstep':
            return last is not None and last - self.delay_ns >= self.final_ns
        first = trajectory_origin_ns(recorder)
        return last is not None and first is not None and last - first >= self.final_ns


def trajectory_origin_ns(recorder):
    """Return a real-time run's t = 0 [ns]: the reference's, else the first pose (or None)."""
    start_ns = recorder.reference.start_ns
    return start_ns if start_ns is not None else recorder.first_pose_ns


def restart_overrides(item, reference_start_ns, reference_values=None):
    """
    Return the parameters that a restarted node gets on top of its first command line.

    ``reference_values`` are the reference's parameters as it ran (read back), if known.
    """
    # A restarted observer starts from the first pose it sees; a restarted reference goes on
    # with the same trajectory (the same t = 0). A respawned node gets the same command line.
    if item['respawn']:
        return {}
    if item['node'] == 'observer':
        return {'init_mode': 'first_pose'}
    if item['node'] == 'reference' and reference_start_ns:
        if (reference_values or {}).get('initial_pose_mode') == 'first_pose':
            # It starts anew where the robot stands, at its first pose, as such a reference
            # always does (docs/interfaces.md); start_time would not allow that start.
            return {}
        return {'start_mode': 'start_time', 'start_time': reference_start_ns / 1e9}
    return {}


class RunEvents:
    """
    The emergency stops and node restarts of a run, due at simulated times.

    Parameters
    ----------
    stops : list of (float, float)
        Start and length of each emergency stop (``--estop``) [s].
    restarts : list of (str, float, float, bool)
        Node, time [s], time down [s] (wall time) and whether it is killed and respawned
        (``--respawn``) rather than interrupted and restarted (``--restart``).
    stop_publisher : rclpy.publisher.Publisher
        The latched ``std_msgs/Bool`` publisher of the emergency stop.
    respawn_signal : int
        The signal that stops a node to be respawned (SIGKILL: a crash).

    """

    def __init__(self, stops, restarts, stop_publisher, respawn_signal=signal.SIGKILL):
        self.respawn_signal = respawn_signal
        self.stops = sorted([(start, True) for start, _ in stops]
                            + [(start + length, False) for start, length in stops])
        self.restarts = sorted(restarts, key=lambda item: item[1])
        self.stop_publisher = stop_publisher
        self.restarted = []

    def advance(self, sim_s, group, command, reference_start_ns, reference_values=None):
        """
        Press or release the stops due, stop the nodes due, restart those down long enough.

        ``reference_values``: the reference's parameters as read back, for its restart.
        """
        from std_msgs.msg import Bool

        while self.stops and sim_s >= self.stops[0][0]:
            self.stop_publisher.publish(Bool(data=self.stops.pop(0)[1]))
        while self.restarts and sim_s >= self.restarts[0][1]:
            node, at, down, respawn = self.restarts.pop(0)
            group[node].stop(timeout=5.0,
                             signum=self.respawn_signal if respawn else signal.SIGINT)
            self.restarted.append({'node': node, 'stopped_at': sim_s, 'down': down,
                                   'respawn': respawn, 'wall': time.monotonic() + down})
        for item in self.restarted:
            if 'restarted_at' not in item and time.monotonic() >= item['wall']:
                group.start(f'{item["node"]}-restarted', command(
                    item['node'], restart_overrides(item, reference_start_ns,
                                                    reference_values)))
                item['restarted_at'] = sim_s

    def stopped_nodes(self):
        """Return the nodes stopped on purpose (not a failure when they are not running)."""
        return {item['node'] for item in self.restarted}

    def report(self):
        """Return the restarts as summary.json lists them."""
        return [{k: v for k, v in item.items() if k != 'wall'} for item in self.restarted]


def sample_usage(group, usage, elapsed):
    """Append ``(elapsed [s], rss [kB], cpu [s])`` of each running process to ``usage``."""
    for process in group:
        sample = process_usage(process.pid) if process.running else None
        if sample is not None:
            usage.setdefault(process.name, []).append((round(elapsed, 2),) + sample)


def record_until_done(plan, recorder, readback, group, events, command, usage, say):
    """
    Record and drive the run's events until it is complete, a node died, or the timeout.

    Returns
    -------
    str
        ``complete``, ``timeout`` or why a node stopped the run.

    """
    started = time.monotonic()
    last_report = last_check = last_usage = started
    while time.monotonic() - started < plan.timeout:
        recorder.poll(RECORDER_IDLE)
        # A node serves its parameters before it has declared them all: ask once the loop
        # runs (a torque needs a pose, an estimate and a reference first).
        if not readback.done and recorder.first_torque_ns is not None:
            readback.poll()
        if plan.is_complete(recorder):
            return 'complete'
        # Simulated time from the plant's poses: torques stop when a node is down.
        sim_s = recorder.elapsed_s(plan.clock == 'lockstep')
        events.advance(sim_s, group, command, recorder.reference.start_ns,
                       readback.values.get('reference'))
        now = time.monotonic()
        if now - last_usage >= 5.0:
            last_usage = now
            sample_usage(group, usage, now - started)
        if now - last_check >= 0.5:
            last_check = now
            stopped = events.stopped_nodes()
            dead = [p.name for p in group if not p.running and p.name not in stopped]
            if dead:
                return f'node(s) {dead} exited early'
        if now - last_report >= 2.0:
            last_report = now
            say(f'  t = {sim_s:7.2f} / {plan.duration:g} s   wall {now - started:6.1f} s   '
                f'{len(recorder.torques) / (now - started):7.0f} steps/s')
    return 'timeout'


def drain(plan, recorder, status):
    """Let the recorder take what the nodes sent before they stop."""
    # The recorder may lag behind the loop (it deserializes and writes every message).
    # In lockstep, before the nodes stop, it takes every stream up to the last stamp; in
    # real time the streams never end, so it takes what is in flight. In real time a loaded
    # recorder may be seconds behind on some streams: it takes them up to the stamp of the
    # torque that completed the run, or what is in flight after 10 s (a best-effort stream
    # may have lost that very stamp).
    lockstep_done = status == 'complete' and plan.clock == 'lockstep'
    realtime_done = status == 'complete' and plan.clock == 'realtime'
    final_torque_ns = recorder.last_torque_ns
    drain_until = time.monotonic() + (30.0 if lockstep_done else 10.0 if realtime_done else 0.5)
    while time.monotonic() < drain_until:
        recorder.poll(RECORDER_IDLE)
        if lockstep_done and recorder.has_everything_at(
                recorder.last_torque_ns - plan.delay_ns, plan.delay_ns, plan.final_pose_ns):
            break
        if realtime_done and recorder.has_everything_at(final_torque_ns) and \
                recorder.reference.at(final_torque_ns) is not None:
            break
    recorder.poll(0.0)


def read_back_parameters(readback, patience=10.0):
    """Finish reading the nodes' parameters back, for at most ``patience`` [s]."""
    readback_until = time.monotonic() + patience
    while not readback.done and time.monotonic() < readback_until:
        readback.poll()
        time.sleep(RECORDER_IDLE)


def run(args, scenario, params_file, env, domain_id, out, logs, bag_path, timeout):
    """Start the nodes, record until the end of the scenario, and write the outputs."""
    # ROS is imported here, not at the top, on purpose: bad arguments are reported (exit 2)
    # without importing rclpy, which re-executes Python once, and ofc-compose and the tests
    # import this module's command-line helpers without ROS.
    import rclpy

    from ofc_nodes.tools.node_parameters import ParameterReadback
    from ofc_nodes.qos import STOP_QOS
    from ofc_nodes.realtime import fifo_priority, set_fifo_priority
    from ofc_nodes.tools.recorder import Recorder
    from ofc_nodes.topics import EMERGENCY_STOP_TOPIC, RAW_POSE_TOPIC
    from std_msgs.msg import Bool

    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    rate, duration = scenario.rate_hz, scenario.duration
    overrides = node_overrides(args.clock, rate, duration, args.executor,
                               realtime_priority=args.realtime_priority,
                               lock_memory=args.lock_memory)
    # The reference's plan record (for a respawn) stays with the run, not in ~/.ros, so that
    # one run's record never meets another's (--set reference.resume.file=... still wins).
    overrides['reference']['resume.file'] = str(pathlib.Path(out) / 'reference_plan.json')
    for node, values in args.settings.items():
        overrides.setdefault(node, {}).update(values)
    planned = planned_scenario(scenario, overrides)
    if planned.pose_latency >= duration:
        # simulate_sampled refuses it too: no pose would reach the controller in time.
        print(f'ofc-loop: error: pose_latency = {planned.pose_latency:g} s is not below the '
              f'duration, {duration:g} s', file=sys.stderr)
        return 2
    plan = RunPlan.of(planned, args.clock, timeout)
    rclpy.init(args=[])
    recorder = Recorder(args.namespace, bag_path, args.joints, clock_mode=args.clock)
    if args.realtime_priority:
        # Its children start ordinary: each node takes its own realtime_priority (--set).
        own_priority = recorder_priority(args.realtime_priority)
        try:
            set_fifo_priority(own_priority, reset_on_fork=True)
        except OSError as error:
            print(f'ofc-loop: warning: --realtime-priority {args.realtime_priority}: '
                  f'{own_priority} not allowed for the recorder ({error}); the nodes say '
                  'whether they have theirs', file=sys.stderr)
    parameter_node = rclpy.create_node('ofc_loop_parameters')
    readback = ParameterReadback(parameter_node, {
        node: '/' + '/'.join(part for part in (args.namespace.strip('/'), node) if part)
        for node in NODES})
    remaps = {}
    if args.faults:
        remaps = {'plant_simulator': ['-r', f'pose:={RAW_POSE_TOPIC}'],
                  'fault_injector': ['-r', f'pose_in:={RAW_POSE_TOPIC}', '-r', 'pose_out:=pose']}
    stop_publisher = recorder.create_publisher(Bool, EMERGENCY_STOP_TOPIC, STOP_QOS)
    # The stop's state, latched: the nodes wait for it (emergency_stop.wait) before torque.
    stop_publisher.publish(Bool(data=False))
    events = RunEvents(args.stops, args.restarts, stop_publisher,
                       getattr(signal, f'SIG{args.respawn_signal}'))

    def command(node, extra=None):
        params = args.faults if node == 'fault_injector' else params_file
        values = dict(overrides.get(node, {}), **(extra or {}))
        return node_command(node, params, values, args.namespace, logs) + remaps.get(node, [])
    started = time.monotonic()
    usage = {}
    say(f'ofc-loop: {scenario.name}, {args.clock} at {rate:g} Hz for {duration:g} s, '
        f'domain {domain_id}, namespace {args.namespace or "(none)"}'
        + (', the reference, observer and controller in ofc-robot'
           if args.layout == 'robot' else ''))
    try:
        with ProcessGroup(log_dir=logs, env=env, wall_limit=timeout + 30.0) as group:
            hosted = ROBOT_NODES if args.layout == 'robot' else ()
            if hosted:
                group.start('robot', robot_command(params_file, overrides, args.namespace,
                                                   logs))
            for node in NODES + (('fault_injector',) if args.faults else ()):
                if node not in hosted:
                    group.start(node, command(node))
            status = record_until_done(plan, recorder, readback, group, events, command,
                                       usage, say)
            drain(plan, recorder, status)
            read_back_parameters(readback)
        exits = {p.name: 'killed' if p.killed else p.returncode for p in group}
    finally:
        recorder.close()
        readback.close()
    wall = time.monotonic() - started
    # Real time: t = 0 is the reference's (the controller's tracking_start by default, not the
    # robot's first pose); the first pose only when no preview came.
    origin_ns = trajectory_origin_ns(recorder)
    start_ns = 0 if args.clock == 'lockstep' or origin_ns is None else origin_ns
    scenario, parameters_source = ran_scenario(scenario, readback, say)
    columns = recomputed_columns(recorder, scenario, start_ns)
    counts = dict(recorder.counts)
    # Lockstep only: in real time the pace is the rate, and the controller's watchdog sends
    # zero torques before the start and after the plant has gone.
    pace = recorder.torque_pace() if args.clock == 'lockstep' else None
    recorder.destroy_node()
    parameter_node.destroy_node()
    rclpy.try_shutdown()
    if columns is None:
        print(f'ofc-loop: error: no complete step was recorded ({status}); logs in {logs}',
              file=sys.stderr)
        return 1
    result = SimulationResult(scenario, f'ros-{args.clock}', rate, columns, wall)
    extra = {'status': status, 'clock': args.clock, 'layout': args.layout,
             'namespace': args.namespace,
             'domain_id': domain_id, 'bag': str(bag_path), 'logs': str(logs),
             'messages': counts, 'steps_per_second': columns['t'].size / wall,
             # The loop alone, without the processes' start and the recording's end.
             'loop_pace': None if pace is None else {'torques_per_second': pace[0],
                                                     'seconds': pace[1]},
             'node_exit_codes': exits,
             'non_finite_published': {t: n for t, n in recorder.non_finite.items()
                                      if not (args.faults and t.endswith('/pose'))},
             'diagnostics': recorder.diagnostics,
             'restarts': events.report(),
             'emergency_stops': args.stops, 'faults': args.faults,
             'parameters_source': parameters_source,
             # The recorder's SCHED_FIFO priority, 0 if none (each node's is in its log).
             'recorder_realtime_priority': fifo_priority(),
             'resources': {'columns': ['wall_s', 'rss_kb', 'cpu_s'], **usage}}
    if args.clock == 'lockstep':
        library = simulate_sampled(scenario, rate)
        extra['versus_library_sampled'] = compare(columns, library.columns)
    summary = write_outputs(result, out, extra)
    report_run(summary, extra, columns['t'].size, wall, rate, [str(bag_path), str(logs)],
               say)
    return 0 if status == 'complete' else 1


def report_run(summary, extra, steps, wall, rate, written, say):
    """Say how the run went, how far it is from the library's run, and what it wrote."""
    pace = extra['loop_pace']
    loop = '' if pace is None else (f'; the loop itself {pace["torques_per_second"]:.0f} '
                                    f'steps/s over its {pace["seconds"]:.1f} s')
    say(f'ofc-loop: {extra["status"]}: {steps} steps in {wall:.1f} s with start-up and '
        f'recording ({extra["steps_per_second"]:.0f} steps/s{loop}); final error norm '
        f'{summary["final"]["err_norm"]:.3g}')
    if 'versus_library_sampled' in extra:
        comparison = extra['versus_library_sampled']
        say(f'  versus ofc-sim --mode sampled --rate {rate:g}: largest difference '
            f'{comparison["max_abs_difference"]:.3g} over {comparison["rows_compared"]} of '
            f'{comparison["rows_library"]} rows')
    for path in summary['files'] + written:
        say(f'  wrote {path}')


if __name__ == '__main__':
    sys.exit(main())
