"""Parameters: integer ranges, integer literals for doubles, system parameters, overrides."""

import subprocess
import sys
import time

from ofc_nodes.controller import controller_specs, ControllerNode
from ofc_nodes.observer import observer_specs, ObserverNode
from ofc_nodes.parameters import ConfigurationError
from ofc_nodes.plant_simulator import plant_specs, PlantSimulator
from ofc_nodes.reference import reference_specs, ReferenceNode
from ofc_nodes.tools.loop import (node_command, parse_settings, recorded_joints,
                                  restart_overrides)
from ofc_nodes.tools.processes import ManagedProcess, ros_environment
from ofc_robot.resources import resolve_config
import pytest
from rcl_interfaces.srv import GetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter, parameter_value_to_python
import yaml

PAPER_1 = resolve_config('paper_1')
ALL_SPECS = controller_specs() + observer_specs() + plant_specs() + reference_specs()


def test_every_integer_parameter_has_an_integer_range_and_no_float_range():
    integers = [s for s in ALL_SPECS if s.kind == Parameter.Type.INTEGER and
                (s.low is not None or s.high is not None)]
    assert integers, 'no ranged integer parameter found'
    for spec in integers:
        descriptor = spec.descriptor()
        assert not descriptor.floating_point_range, spec.name
        (limits,) = descriptor.integer_range
        assert (limits.from_value, limits.to_value) == (spec.low, spec.high), spec.name


@pytest.mark.parametrize('value', [-5, 1001])
def test_an_integer_out_of_range_stops_the_node_at_start_up(harness, tmp_path, value):
    path = tmp_path / 'confirmations.yaml'
    path.write_text(f'/**/controller:\n  ros__parameters:\n    jump_confirmations: {value}\n')
    with pytest.raises(ConfigurationError,
                       match=rf'jump_confirmations.*{value}.*confirmations\.yaml.*range'):
        harness(ControllerNode, {'clock_mode': 'realtime'}, params_file=str(path))


@pytest.mark.parametrize('value', [-5, 1001])
def test_an_integer_out_of_range_is_rejected_at_run_time(harness, value):
    h = harness(ControllerNode, {'clock_mode': 'realtime'})
    before = h.node.config
    (result,) = h.node.set_parameters([Parameter('jump_confirmations', value=value)])
    assert not result.successful
    assert 'jump_confirmations' in result.reason and 'range' in result.reason
    assert h.node.get_parameter('jump_confirmations').value == 3
    assert h.node.config is before


def test_an_integer_literal_for_a_double_is_taken_as_that_double(harness):
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'start_time',
                                'start_time': 1797287416})
    value = h.node.get_parameter('start_time').value
    assert isinstance(value, float) and value == 1797287416.0
    assert h.node.start_ns == 1797287416 * 1_000_000_000


def test_an_integer_for_a_double_is_taken_at_run_time_too(harness):
    h = harness(ControllerNode, {'clock_mode': 'realtime'})
    (result,) = h.node.set_parameters([Parameter('gains.c1', value=3)])
    assert result.successful, result.reason
    assert h.node.get_parameter('gains.c1').value == 3.0
    assert h.node.config.gains.c1 == 3.0


def test_integers_for_a_double_array_are_taken(harness, tmp_path):
    path = tmp_path / 'ints.yaml'
    path.write_text('/**/observer:\n  ros__parameters:\n    initial_estimate: [1, 2, 0, 0, 0]\n')
    h = harness(ObserverNode, {'clock_mode': 'realtime'}, params_file=str(path))
    assert h.node.config.initial_estimate == (1.0, 2.0, 0.0, 0.0, 0.0)


def test_a_wrong_type_on_the_command_line_names_the_command_line(harness):
    with pytest.raises(ConfigurationError,
                       match=r'rate_hz.*the command line \(-p rate_hz:=fast\).*expected double'):
        harness(ObserverNode, {'rate_hz': 'fast'}, params_file=None)


@pytest.mark.parametrize('name, text', [
    ('use_sim_time', 'false'),
    ('start_type_description_service', 'false'),
    ('robot_description', '"<robot name=\'r\'/>"'),
    ('qos_overrides./pose.subscription.reliability', 'best_effort'),
])
def test_parameters_that_every_node_is_given_do_not_stop_it(harness, tmp_path, name, text):
    # A robot's launch passes them in a shared section of its parameter file.
    path = tmp_path / 'system.yaml'
    path.write_text(f'/**:\n  ros__parameters:\n    {name}: {text}\n')
    h = harness(ControllerNode, {'clock_mode': 'realtime'}, params_file=str(path))
    assert h.node.config.clock_mode == 'realtime'


def test_an_unknown_parameter_among_system_ones_still_stops_the_node(harness, tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: false\n'
                    '    qos_override.pose: best_effort\n')
    with pytest.raises(ConfigurationError, match=r'qos_override\.pose.*typo\.yaml'):
        harness(ControllerNode, {'clock_mode': 'realtime'}, params_file=str(path))


def read_parameters(node, target, names, timeout=60.0):
    """Read parameters of another node through its parameter service."""
    client = node.create_client(GetParameters, f'{target}/get_parameters')
    deadline = time.monotonic() + timeout
    while not client.wait_for_service(timeout_sec=0.5):
        assert time.monotonic() < deadline, f'no parameter service {target}'
    future = client.call_async(GetParameters.Request(names=names))
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    executor.shutdown()
    assert future.done(), f'no answer from {target}'
    return [parameter_value_to_python(value) for value in future.result().values]


@pytest.mark.parametrize('namespace', ['', 'robot1'])
def test_an_override_wins_over_the_node_section_of_the_scenario(tmp_path, ros_domain, namespace):
    """As ofc-loop --set controller.gains.c1=3.0 does; paper_1.yaml sets gains.c1: 2.0."""
    assert 'c1: 2.0' in PAPER_1.read_text()
    settings = parse_settings(['controller.gains.c1=3.0', 'controller.clock_mode=realtime'])
    command = node_command('controller', PAPER_1, settings['controller'], namespace, tmp_path)
    process = ManagedProcess('controller', command, env=ros_environment(ros_domain),
                             log_dir=tmp_path, wall_limit=120)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    probe = rclpy.create_node('probe', context=context)
    try:
        process.start()
        target = f'/{namespace}/controller' if namespace else '/controller'
        c1, mode = read_parameters(probe, target, ['gains.c1', 'clock_mode'])
    finally:
        process.stop(timeout=5.0)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert (c1, mode) == (3.0, 'realtime'), process.log_text()


def test_the_overrides_file_is_a_parameter_file_for_the_node_alone(tmp_path):
    values = dict(parse_settings(['observer.method=rk4-zoh'])['observer'],
                  init_mode='first_pose', max_gap=1.5)
    command = node_command('observer', PAPER_1, values, 'r1', tmp_path)
    path = command[command.index('--params-file', command.index('--params-file') + 1) + 1]
    assert yaml.safe_load(open(path)) == {'/r1/observer': {'ros__parameters': {
        'init_mode': 'first_pose', 'max_gap': 1.5, 'method': 'rk4-zoh'}}}
    assert command[:3] == [sys.executable, '-m', 'ofc_nodes.observer']


def test_a_set_value_that_is_not_yaml_is_a_clear_error():
    with pytest.raises(ValueError, match=r'controller\.gains\.c1=\[1,.*not YAML'):
        parse_settings(['controller.gains.c1=[1,'])


def controller_value(args, name):
    """Return a parameter's value in a controller started with these ROS arguments."""
    context = rclpy.Context()
    rclpy.init(args=args, context=context)
    try:
        node = ControllerNode(args=args, context=context)
        try:
            return node.get_parameter(name).value
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('section', ['/**/controller', 'controller', '/controller'])
def test_a_later_parameter_file_with_a_node_section_wins_as_the_docs_say(
        ros_domain, tmp_path, section):
    path = tmp_path / 'override.yaml'
    path.write_text(f'{section}:\n  ros__parameters:\n    gains:\n      c1: 3.0\n')
    args = ['--ros-args', '--params-file', str(PAPER_1), '--params-file', str(path)]
    assert controller_value(args, 'gains.c1') == 3.0


def test_minus_p_loses_to_the_node_section_of_a_file_as_the_docs_say(ros_domain):
    args = ['--ros-args', '--params-file', str(PAPER_1), '-p', 'gains.c1:=3.0']
    assert controller_value(args, 'gains.c1') == 2.0  # rcl's rule: why ofc-loop writes a file


def test_declaring_other_parameters_later_does_not_rebuild_the_configuration(harness):
    # rclpy declares qos_overrides.* when a publisher or subscription with QoS overriding
    # options is made, after the configuration was built.
    h = harness(ControllerNode, {'clock_mode': 'realtime'})
    before = h.node.config
    h.node.declare_parameter('qos_overrides./made_later.subscription.depth', 5)
    (result,) = h.node.set_parameters([Parameter('use_sim_time', value=False)])
    assert result.successful
    assert h.node.config is before


def test_the_reference_started_with_an_integer_start_time_runs(tmp_path, ros_domain):
    """The command of issue 9: it exited with code 2 and blamed the YAML file."""
    # A whole number of seconds an hour ahead: t = 0 in the future, as in issue 9's command.
    start_time = int(time.time()) + 3600
    process = ManagedProcess('reference', [
        sys.executable, '-m', 'ofc_nodes.reference', '--ros-args', '--params-file',
        str(PAPER_1), '-p', 'clock_mode:=realtime', '-p', 'start_mode:=start_time', '-p',
        f'start_time:={start_time}'],
        env=ros_environment(ros_domain), log_dir=tmp_path, wall_limit=120)
    process.start()
    try:
        found = process.wait_for_output(f't = 0 at {start_time}.000000 s', timeout=100,
                                        stream='both')
        assert found, process.log_text()
        assert process.running, process.log_text()
    finally:
        process.stop(timeout=5.0)


def test_ofc_compose_overrides_win_over_the_node_section_of_the_scenario(tmp_path, ros_domain):
    scenario = tmp_path / 'long_horizon.yaml'
    document = yaml.safe_load(PAPER_1.read_text())
    document['/**/reference']['ros__parameters']['horizon'] = 1.0
    scenario.write_text(yaml.safe_dump(document))
    process = ManagedProcess('compose', [
        sys.executable, '-m', 'ofc_nodes.tools.compose', '--scenario', str(scenario), '--clock',
        'realtime', '--nodes', 'reference'], env=ros_environment(ros_domain), log_dir=tmp_path,
        wall_limit=120)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    probe = rclpy.create_node('probe', context=context)
    try:
        process.start()
        (horizon,) = read_parameters(probe, '/robot0/reference', ['horizon'])
    finally:
        process.stop(timeout=5.0)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert horizon == 0.3, process.log_text()  # what ofc-compose asks for in real time


def test_ofc_robot_keeps_each_node_its_name_and_its_own_section(tmp_path, ros_domain):
    """ofc-robot's three nodes in one process read their own /**/NAME sections."""
    own = {'reference': ('profile.speed', 0.4), 'observer': ('method', 'euler'),
           'controller': ('gains.c1', 3.0)}
    document = yaml.safe_load(PAPER_1.read_text())
    for name, (key, value) in own.items():
        section = document[f'/**/{name}']['ros__parameters']
        *path, last = key.split('.')
        for part in path:
            section = section[part]
        assert section[last] != value  # not what the file says already
        section[last] = value
    scenario = tmp_path / 'own_sections.yaml'
    scenario.write_text(yaml.safe_dump(document))
    process = ManagedProcess('robot_nodes', [
        sys.executable, '-m', 'ofc_nodes.robot', '--ros-args', '--params-file', str(scenario),
        '-p', 'clock_mode:=realtime', '-r', '__ns:=/robot3'], env=ros_environment(ros_domain),
        log_dir=tmp_path, wall_limit=120)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    probe = rclpy.create_node('probe', context=context)
    try:
        process.start()
        read = {name: tuple(read_parameters(probe, f'/robot3/{name}', [key, 'clock_mode']))
                for name, (key, _) in own.items()}
    finally:
        process.stop(timeout=5.0)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert read == {name: (value, 'realtime') for name, (_, value) in own.items()}, \
        process.log_text()


def test_ofc_robot_refuses_a_parameter_that_one_of_its_nodes_does_not_know(ros_domain):
    """-p reaches every node of the process: only the reference knows horizon."""
    result = subprocess.run([
        sys.executable, '-m', 'ofc_nodes.robot', '--ros-args', '--params-file', str(PAPER_1),
        '-p', 'horizon:=0.3'], capture_output=True, text=True, timeout=120,
        env=ros_environment(ros_domain))
    assert result.returncode == 2, result.stderr
    assert "configuration error: unknown parameter(s) ['horizon']" in result.stderr


def test_a_restarted_reference_that_starts_at_the_first_pose_keeps_its_start_mode():
    # goals_wait: initial_pose_mode first_pose needs start_mode first_pose, so pinning the
    # restart's t = 0 with start_time made the restarted reference exit with a configuration
    # error; it starts anew at its first pose instead, as such a reference always does.
    item = {'node': 'reference', 'respawn': False}
    assert restart_overrides(item, 5_000_000_000, {'initial_pose_mode': 'first_pose'}) == {}
    pinned = {'start_mode': 'start_time', 'start_time': 5.0}
    assert restart_overrides(item, 5_000_000_000, {'initial_pose_mode': 'given'}) == pinned
    assert restart_overrides(item, 5_000_000_000) == pinned  # not read back yet
    assert restart_overrides({'node': 'reference', 'respawn': True}, 5_000_000_000) == {}


def test_ofc_loop_records_the_torques_by_the_controllers_own_joint_names(tmp_path):
    # With wheel joints renamed, the recorder looked the torques up by the default names and
    # ofc-loop ended in a KeyError.
    assert recorded_joints(PAPER_1, {}) == ('right_wheel_joint', 'left_wheel_joint')
    document = yaml.safe_load(PAPER_1.read_text())
    document['/**']['ros__parameters'].update(
        joints=['wheel_l', 'wheel_r'], right_wheel_joint='wheel_r', left_wheel_joint='wheel_l')
    document['/**/controller'] = {'ros__parameters': {'right_wheel_joint': 'wheel_r'}}
    path = tmp_path / 'renamed.yaml'
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    assert recorded_joints(path, {}) == ('wheel_r', 'wheel_l')
    swapped = {'controller': {'right_wheel_joint': 'wheel_l', 'left_wheel_joint': 'wheel_r'}}
    assert recorded_joints(path, swapped) == ('wheel_l', 'wheel_r')
    # A section for another robot's controller applies to this one no more than rcl does.
    document['/robot2/controller'] = {'ros__parameters': {'right_wheel_joint': 'wheel_l',
                                                          'left_wheel_joint': 'wheel_r'}}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    assert recorded_joints(path, {}) == ('wheel_r', 'wheel_l')
    assert recorded_joints(path, {}, 'robot2') == ('wheel_l', 'wheel_r')
    # One name for '*' (any robot's controller, not the one without a namespace), any for '**'.
    del document['/robot2/controller']
    document['/*/controller'] = {'ros__parameters': {'right_wheel_joint': 'wheel_l',
                                                     'left_wheel_joint': 'wheel_r'}}
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    assert recorded_joints(path, {}, 'robot3') == ('wheel_l', 'wheel_r')
    assert recorded_joints(path, {}) == ('wheel_r', 'wheel_l')
    with pytest.raises(ValueError, match='must list right_wheel_joint and left_wheel_joint'):
        recorded_joints(path, {'controller': {'right_wheel_joint': 'other'}})


@pytest.mark.parametrize('overrides, reason', [
    ({'clock_mode': 'lockstep', 'torque_source': 'joint_states'},
     'torque_source joint_states needs clock_mode realtime'),
    ({'clock_mode': 'realtime', 'max_gap': 0.004}, 'must be longer than a period'),
])
def test_the_observer_refuses_a_loop_that_could_not_run(harness, overrides, reason):
    # Lockstep waited forever for a torque that no plant publishes; a max_gap within one
    # period started the estimate again at every pose.
    with pytest.raises(ConfigurationError, match=reason):
        harness(ObserverNode, overrides)


def test_the_realtime_plant_refuses_a_pose_latency_that_would_drop_every_torque(harness):
    with pytest.raises(ConfigurationError, match='must be below command_timeout'):
        harness(PlantSimulator, {'clock_mode': 'realtime', 'pose_latency': 0.2})
    # Jitter past it drops some torques, not all; the array input drops none: both run.
    harness(PlantSimulator, {'clock_mode': 'realtime', 'pose_latency': 0.15,
                             'pose_latency_jitter': 0.06})
    harness(PlantSimulator, {'clock_mode': 'realtime', 'pose_latency': 0.25,
                             'command_input': 'array'})


@pytest.mark.parametrize('overrides, reason', [
    # A preview reaches as little as 0.1 - 0.05 s past now, and the next comes 0.1 s later.
    ({'horizon': 0.1}, r'horizon 0\.1 s: a preview reaches as little as 0\.05 s past now'),
    # 0.1 s exactly: the next preview comes when the last point is due.
    ({'horizon': 0.2}, r'as little as 0\.1 s past now'),
    # 38 points of 5 ms: 0.19 - 0.095 s.
    ({'horizon': 0.19}, r'as little as 0\.095 s past now'),
    ({'horizon': 0.13, 'preview_step': 0.02}, r'as little as 0\.055 s past now'),
    ({'horizon': 0.5, 'publish_period': 0.3}, r'publish_period 0\.3 s later'),
    ({'profile': {'type': 'goals'}, 'replan_lead': 0.0}, r'replan_lead 0 in real time'),
    ({'profile': {'type': 'goals'}, 'replan_lead': 1e-10}, r'replan_lead 0 in real time'),
    ({'profile': {'type': 'tanh_stop', 'radius': 2.0}},
     r'profile\.radius: not a field of profile\.type tanh_stop \(its fields: speed, t_s\)'),
])
def test_the_reference_refuses_what_would_starve_or_mislead_the_controller(harness, tmp_path,
                                                                           overrides, reason):
    # A horizon that ends before the next preview left the controller without points for
    # part of every period; replan_lead 0 planned on the executor and replaced used points; a
    # field of another profile type was ignored without a word (ofc-sim refuses it).
    with pytest.raises(ConfigurationError, match=reason):
        harness(ReferenceNode, {'clock_mode': 'realtime'},
                params_file=reference_file(tmp_path, overrides))


def reference_file(tmp_path, values):
    """Write a parameter file of the reference's ``values`` and return its path."""
    path = tmp_path / 'reference.yaml'
    path.write_text(yaml.safe_dump({'/**/reference': {'ros__parameters': values}}))
    return str(path)


def test_the_reference_takes_those_where_they_do_no_harm(harness, tmp_path):
    # Lockstep publishes by the simulated clock and plans at once: horizon and replan_lead
    # as above run there; in real time the shortest horizons that reach past the next
    # preview do (41 points of 5 ms: 0.205 - 0.1025 s; ofc-loop's 0.3 s of 20 ms points).
    harness(ReferenceNode, {'clock_mode': 'lockstep', 'use_sim_time': 'true'},
            params_file=reference_file(tmp_path, {'profile': {'type': 'goals'}, 'horizon': 0.1,
                                                  'replan_lead': 0.0}))
    harness(ReferenceNode, {'clock_mode': 'realtime', 'horizon': 0.205})
    harness(ReferenceNode, {'clock_mode': 'realtime', 'horizon': 0.3, 'preview_step': 0.02})


def test_a_stray_profile_field_is_refused_at_run_time_and_a_type_change_is_not(harness,
                                                                               tmp_path):
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'service'},
                params_file=reference_file(tmp_path, {'profile': {'type': 'circle',
                                                                  'radius': 2.0}}))
    (result,) = h.node.set_parameters([Parameter('profile.t_s', value=5.0)])
    assert not result.successful
    assert 'profile.t_s: not a field of profile.type circle' in result.reason
    # Before the start the type may change; the circle's radius stays set, unused.
    (result,) = h.node.set_parameters([Parameter('profile.type', value='line')])
    assert result.successful, result.reason
    assert h.node.config.kind == 'line'


def test_a_profile_type_changed_at_run_time_configures_again(harness, tmp_path):
    # The circle's radius stays set after the change to line: a configure after a cleanup
    # refused it as a stray field.
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'service'},
                params_file=reference_file(tmp_path, {'profile': {'type': 'circle',
                                                                  'radius': 2.0}}))
    (result,) = h.node.set_parameters([Parameter('profile.type', value='line')])
    assert result.successful, result.reason
    assert h.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert h.node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert h.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert h.node.config.kind == 'line'


def test_a_new_publish_period_sets_the_preview_timer(harness):
    h = harness(ReferenceNode, {'clock_mode': 'realtime'})
    assert h.node.preview_timer.timer_period_ns == 100_000_000
    (result,) = h.node.set_parameters([Parameter('publish_period', value=0.05)])
    assert result.successful, result.reason
    assert h.node.preview_timer.timer_period_ns == 50_000_000
