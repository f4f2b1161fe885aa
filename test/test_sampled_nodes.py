"""
The sampled-data scheme, pose latency and computation delay in the nodes (issue 10).

Multi-process: lockstep ``ofc-loop`` runs reproduce ``simulate_sampled`` with the same latency
settings to round-off. In-process: the new parameters are validated, and the real-time plant
publishes each pose no earlier than its latency after its stamp.
"""

from geometry_msgs.msg import PoseStamped
from ofc_nodes.controller import ControllerNode
from ofc_nodes.messages import stamp_to_ns
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.tools.loop import main as loop_main
from ofc_robot.sampled import DEFAULT_SAMPLING_SCHEME
import pytest
from rclpy.parameter import Parameter
from test_loop import run_loop


@pytest.mark.parametrize('name, settings', [
    # Two periods late and out of order: periods with no newer pose, and poses skipped.
    ('jitter', ['plant_simulator.pose_latency=0.01', 'plant_simulator.pose_latency_jitter=0.03',
                'plant_simulator.latency_seed=3']),
    ('delay', ['plant_simulator.pose_latency=0.015', 'controller.computation_delay=true']),
])
def test_lockstep_with_pose_latency_matches_the_library(tmp_path, request, name, settings):
    options = [option for setting in settings for option in ('--set', setting)]
    summary, _ = run_loop(tmp_path, request, name, '--scenario', 'paper-1', '--duration', '1.5',
                          '--quiet', *options, wall_limit=300)
    assert summary['status'] == 'complete'
    # The library's run is made with the parameters read back from the nodes.
    assert summary['parameters_source'] == 'nodes'
    scenario = summary['parameters']
    assert scenario['pose_latency'] > 0.0 and scenario['latency_compensation']
    assert scenario['sampling_scheme'] == DEFAULT_SAMPLING_SCHEME
    comparison = summary['versus_library_sampled']
    assert comparison['rows_compared'] == comparison['rows_library'] == 151
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']


def test_the_new_parameters_are_validated_and_an_accepted_change_takes_effect(harness):
    controller = harness(ControllerNode, {'clock_mode': 'lockstep'})
    result = controller.node.set_parameters([Parameter('sampling_scheme', value='foh')])[0]
    assert not result.successful and 'sampling_scheme' in result.reason
    result = controller.node.set_parameters([Parameter('observer_gains.p02',
                                                       value=[1.0, -1.0])])[0]
    assert not result.successful and 'read-only parameter: observer_gains.p02' in result.reason
    assert controller.node.law.scheme == DEFAULT_SAMPLING_SCHEME
    results = controller.node.set_parameters([Parameter('sampling_scheme', value='zoh'),
                                              Parameter('computation_delay', value=True)])
    assert all(result.successful for result in results)
    assert controller.node.law.scheme == 'zoh'
    assert controller.node.law.delay_ns == controller.node.config.step_ns
    plant = harness(PlantSimulator, {'clock_mode': 'lockstep'})
    for value in (-0.001, 11.0):
        result = plant.node.set_parameters([Parameter('pose_latency', value=value)])[0]
        assert not result.successful and result.reason, value
    assert not plant.node.set_parameters([Parameter('latency_seed', value=4)])[0].successful
    assert plant.node.set_parameters([Parameter('pose_latency_jitter', value=0.02)])[0].successful
    assert plant.node.config.pose_latency_jitter == 0.02


def test_the_realtime_plant_publishes_each_pose_its_latency_after_its_stamp(harness):
    latency_ns = 60_000_000
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'pose_latency': latency_ns / 1e9,
                                 'emergency_stop.wait': 0.0})
    arrivals = []
    h.probe.create_subscription(PoseStamped, 'pose', lambda message: arrivals.append(
        (stamp_to_ns(message.header.stamp), h.probe.get_clock().now().nanoseconds)), 10)
    assert h.spin_until(lambda: len(arrivals) >= 5, timeout=30.0)
    # Only a lower bound: how much later than due a loaded machine delivers is not checked.
    early = [(stamp, arrival) for stamp, arrival in arrivals if arrival - stamp < latency_ns]
    assert early == []
    stamps = [stamp for stamp, _ in arrivals]
    assert stamps == sorted(stamps)


def test_realtime_latency_compensation_predicts_at_most_pose_timeout_from_a_stamp(harness):
    # A robot clock lagging this one makes every pose look old: that must not become an
    # open-loop prediction of any length.
    controller = harness(ControllerNode, {'clock_mode': 'realtime', 'pose_timeout': 0.1,
                                          'emergency_stop.wait': 0.0})
    law = controller.node.law
    stamp = 5_000_000_000
    assert law.start_time(stamp, stamp + 30_000_000) == stamp + 30_000_000
    assert law.start_time(stamp, stamp + 2_000_000_000) == stamp + 100_000_000
    first, last = law.needed_times(stamp, stamp + 2_000_000_000)
    assert (first, last) == (stamp, stamp + 100_000_000 + law.step_ns // 2)
    assert controller.node.set_parameters([Parameter('pose_timeout', value=0.25)])[0].successful
    assert controller.node.law.start_time(stamp, stamp + 2_000_000_000) == stamp + 250_000_000
    # Lockstep predicts the whole latency the plant simulates, as simulate_sampled does.
    lockstep = harness(ControllerNode, {'clock_mode': 'lockstep'})
    assert lockstep.node.law.start_time(stamp, stamp + 2_000_000_000) == stamp + 2_000_000_000


def test_ofc_loop_refuses_a_pose_latency_not_below_the_duration(tmp_path, capsys):
    code = loop_main(['--scenario', 'paper-1', '--duration', '0.5', '--quiet', '--out',
                      str(tmp_path / 'out'), '--set', 'plant_simulator.pose_latency=0.5'])
    assert code == 2
    assert 'pose_latency = 0.5 s is not below the duration' in capsys.readouterr().err
