"""
How long each lifecycle transition of the controller takes, through lifecycle_msgs services.

One process: the controller (paper-1, real time, ``autostart: false``) and a probe node in one
executor. The probe cycles the controller through configure, activate, deactivate and cleanup
``--cycles`` times over ``/controller/change_state``, and prints the median and the largest of
each transition's time inside the node (``ManagedNode.durations``) and of the service's round
trip, as a Markdown table for BENCHMARKS.md. Nothing feeds the controller: activate and
deactivate create and destroy its subscriptions and timers, and deactivate publishes the zero
torque, with no reader.

    timeout 600 .venv/bin/python bench/lifecycle_bench.py --cycles 30
"""

import argparse
import os
import statistics
import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from machine_info import machine
from ofc_nodes.controller import ControllerNode
from ofc_nodes.tools.processes import ros_environment
from ofc_robot.resources import resolve_config
import rclpy
from rclpy.executors import SingleThreadedExecutor

CYCLE = (('configure', Transition.TRANSITION_CONFIGURE),
         ('activate', Transition.TRANSITION_ACTIVATE),
         ('deactivate', Transition.TRANSITION_DEACTIVATE),
         ('cleanup', Transition.TRANSITION_CLEANUP))
PATIENCE = 30.0


def spin_until(executor, condition):
    deadline = time.monotonic() + PATIENCE
    while not condition():
        if time.monotonic() > deadline:
            raise RuntimeError('no answer from /controller/change_state')
        executor.spin_once(timeout_sec=0.01)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cycles', type=int, default=30)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)))
    options = parser.parse_args()
    os.environ.update(ros_environment(options.domain))
    lines = machine()
    rclpy.init(args=[])
    args = ['--ros-args', '--params-file', str(resolve_config('paper_1')),
            '-p', 'autostart:=false']
    controller = ControllerNode(args=args, cli_args=args)
    probe = rclpy.create_node('lifecycle_bench')
    executor = SingleThreadedExecutor()
    executor.add_node(controller)
    executor.add_node(probe)
    client = probe.create_client(ChangeState, '/controller/change_state')
    spin_until(executor, client.service_is_ready)
    inside = {label: [] for label, _ in CYCLE}
    round_trip = {label: [] for label, _ in CYCLE}
    try:
        for _ in range(options.cycles):
            for label, transition_id in CYCLE:
                began = time.perf_counter()
                future = client.call_async(ChangeState.Request(
                    transition=Transition(id=transition_id)))
                spin_until(executor, future.done)
                round_trip[label].append(time.perf_counter() - began)
                if not future.result().success:
                    raise RuntimeError(f'{label} failed: {controller.failure}')
                inside[label].append(controller.durations[label])
    finally:
        executor.shutdown()
        controller.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown()
    print('Machine:\n\n' + '\n'.join(f'- {line}' for line in lines) + '\n')
    print(f'{options.cycles} cycles, milliseconds:\n')
    print('| transition | inside the node, median | largest | service round trip, median '
          '| largest |')
    print('| --- | --- | --- | --- | --- |')
    for label, _ in CYCLE:
        print(f'| {label} | {statistics.median(inside[label]) * 1e3:.1f} | '
              f'{max(inside[label]) * 1e3:.1f} | '
              f'{statistics.median(round_trip[label]) * 1e3:.1f} | '
              f'{max(round_trip[label]) * 1e3:.1f} |')


if __name__ == '__main__':
    main()
