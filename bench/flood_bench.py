#!/usr/bin/env python3
"""
The controller under a flood of junk poses (issue #13.9): torques per second, junk counted.

Three processes: the controller (real time, 200 Hz, ``config/paper_1.yaml``); a rig that feeds
it good poses and estimates at 200 Hz and a reference, takes its torques and reads its
/diagnostics; and a flooder that publishes junk poses on the same topic (stale, future and
non-finite stamps, a zero quaternion, truncated bytes, in turn) at ``--rate`` for ``--seconds``.
For each run it reports the controller's torques per second (median of the one-second counts
while the flood lasts; without a flood, over the same span), the junk counted as rejected
against the junk sent, and the executor busy fraction that the controller reports.

Run from the repository root::

    .venv/bin/python bench/flood_bench.py --repeats 3 --json /tmp/flood.json
    .venv/bin/python bench/flood_bench.py --reject-cost   # in one process: us per junk pose

"""

import argparse
import importlib.util
import json
import math
from pathlib import Path
import statistics
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_nodes.tools.processes import (  # noqa: E402
    allocate_domain_id, ProcessGroup, ros_environment)

PAPER_1 = REPO_ROOT / 'config' / 'paper_1.yaml'
PATIENCE = 60.0


def rig(seconds):
    """Feed the controller at 200 Hz, print torques/s and its diagnostics once a second."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from ofc_nodes.qos import LATCHED_QOS, REALTIME_QOS
    from ofc_nodes.reference_message import to_payload
    from ofc_nodes.wire import encode_estimate, encode_pose
    from ofc_robot.reference import make_profile, VirtualRobot
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    rclpy.init()
    node = rclpy.create_node('flood_rig')
    start_ns = node.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
    pose = node.create_publisher(PoseStamped, 'pose', REALTIME_QOS)
    estimate = node.create_publisher(Odometry, 'state_estimate', REALTIME_QOS)
    reference = node.create_publisher(MultiDOFJointTrajectory, 'reference_trajectory',
                                      LATCHED_QOS)
    robot = VirtualRobot(make_profile({'type': 'circle', 'speed': 0.5, 'radius': 2.0}),
                         (0.0, 0.0, 0.0))
    times = [i * 20_000_000 for i in range(int((seconds + 60) * 50))]
    reference.publish(to_payload(start_ns, times, [robot.sample(t / 1e9) for t in times],
                                 'odom'))
    torques = [0]
    diagnostics = {}
    node.create_subscription(JointState, 'wheel_torque',
                             lambda m: torques.__setitem__(0, torques[0] + 1), REALTIME_QOS)

    def on_diagnostics(array):
        for status in array.status:
            if status.name == '/controller':
                values = {kv.key: kv.value for kv in status.values}
                diagnostics['rejected'] = sum(int(v) for k, v in values.items()
                                              if k.startswith('rejected: '))
                diagnostics['busy'] = float(values.get('executor busy [%]', 'nan'))
                diagnostics['message'] = status.message

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)

    def feed():
        now = node.get_clock().now().nanoseconds
        t = (now - start_ns) / 1e9
        sample = robot.sample(t)
        half = 0.5 * sample.phi_d
        # The robot is where the reference is: the torque is the law's, not a transient.
        pose.publish(encode_pose(now, 'odom', sample.x_d, sample.y_d, 0.0, 0.0, 0.0,
                                 math.sin(half), math.cos(half)))
        estimate.publish(encode_estimate(now, 'odom', 'base_link',
                                         (sample.x_d, sample.y_d, 0.0, 0.0, 0.0,
                                          math.sin(half), math.cos(half)),
                                         (sample.v_d, 0.0, 0.0, 0.0, 0.0, sample.w_d)))

    node.create_timer(0.005, feed)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    last, counted = time.monotonic(), 0
    end = last + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.005)
        now = time.monotonic()
        if now - last >= 1.0:
            rate = (torques[0] - counted) / (now - last)
            counted, last = torques[0], now
            print('second ' + json.dumps({'torques_per_s': rate, **diagnostics}), flush=True)


def flooder(rate, seconds):
    """Publish junk poses at ``rate`` for ``seconds`` once the controller is matched."""
    from geometry_msgs.msg import PoseStamped
    from ofc_nodes.qos import REALTIME_QOS
    import rclpy

    rclpy.init()
    node = rclpy.create_node('flooder')
    publisher = node.create_publisher(PoseStamped, 'pose', REALTIME_QOS)
    deadline = time.monotonic() + PATIENCE
    while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)  # the controller

    batch = max(1, int(rate / 1000))  # every millisecond: as even as a Python loop can
    sent = 0
    print('flood start', flush=True)
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        now = node.get_clock().now().nanoseconds
        for _ in range(batch):
            publisher.publish(junk_pose(sent, now))
            sent += 1
        ahead = start + sent / rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    print('flood done ' + json.dumps({'sent': sent, 'seconds': time.monotonic() - start}),
          flush=True)
    time.sleep(PATIENCE)


def junk_pose(index, now):
    """Return junk pose number ``index``: stale, future, NaN, zero quaternion, truncated."""
    from ofc_nodes.wire import encode_pose

    kind = index % 5
    if kind == 0:
        return encode_pose(now - 1_000_000_000, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    if kind == 1:
        return encode_pose(now + 100_000_000_000, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    if kind == 2:
        return encode_pose(now, 'odom', math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    if kind == 3:
        return encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)[:20]


def reject_cost(count=2000, repeats=5):
    """Return the controller's median cost of one junk pose [us], in this process."""
    from ofc_nodes.controller import ControllerNode
    from ofc_nodes.wire import encode_pose
    import rclpy

    args = ['--ros-args', '--params-file', str(PAPER_1), '-p', 'clock_mode:=realtime']
    rclpy.init(args=args)
    node = ControllerNode(args=args)
    now = node.get_clock().now().nanoseconds
    node._on_pose(encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    junk = [junk_pose(i, now) for i in range(5)]
    costs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for index in range(count):
            node._on_pose(junk[index % 5])
        costs.append((time.perf_counter() - start) / count * 1e6)
    node.destroy_node()
    rclpy.try_shutdown()
    return statistics.median(costs)


def seconds_lines(process):
    return [json.loads(line[len('second '):]) for line in process.log_text('stdout').splitlines()
            if line.startswith('second ')]


def run_once(rate, seconds, domain_id, log_dir):
    """Run one controller under a flood of ``rate`` Hz (0: none); return its figures."""
    env = ros_environment(domain_id)
    controller_command = [sys.executable, '-m', 'ofc_nodes.controller', '--ros-args',
                          '--params-file', str(PAPER_1), '-p', 'clock_mode:=realtime',
                          '-p', 'rate_hz:=200.0']
    if importlib.util.find_spec('ofc_nodes.estop'):  # not in trees before the start-up stop
        controller_command += ['-p', 'emergency_stop.wait:=0.0']
    me = [sys.executable, str(Path(__file__).resolve())]
    with ProcessGroup(log_dir, env=env, wall_limit=seconds + 4 * PATIENCE) as group:
        group.start('controller', controller_command)
        feeder = group.start('rig', me + ['--role', 'rig', '--seconds', str(seconds + 20)])
        deadline = time.monotonic() + PATIENCE
        while time.monotonic() < deadline and not any(
                s['torques_per_s'] > 100 and 'rejected' in s for s in seconds_lines(feeder)):
            time.sleep(0.2)
        before = len(seconds_lines(feeder))
        rejected_before = seconds_lines(feeder)[-1].get('rejected', 0) if before else 0
        if rate:
            flood = group.start('flooder', me + ['--role', 'flooder', '--rate', str(rate),
                                                 '--seconds', str(seconds)])
            assert flood.wait_for_output('flood start', PATIENCE), flood.log_text()
            before = len(seconds_lines(feeder))
            assert flood.wait_for_output('flood done', seconds + PATIENCE), flood.log_text()
            line = next(x for x in flood.log_text('stdout').splitlines()
                        if x.startswith('flood done '))
            sent = json.loads(line[len('flood done '):])['sent']
        else:
            time.sleep(seconds)
            sent = 0
        during = seconds_lines(feeder)[before:]
        time.sleep(3.0)  # the next diagnostics count every rejection
        after = seconds_lines(feeder)[-1]
    rates = [s['torques_per_s'] for s in during]
    busy = [s['busy'] for s in during if 'busy' in s and not math.isnan(s['busy'])]
    return {'flood_hz': rate, 'torques_per_s': statistics.median(rates) if rates else 0.0,
            'min_torques_per_s': min(rates, default=0.0), 'junk_sent': sent,
            'junk_counted': after.get('rejected', 0) - rejected_before,
            'busy_percent': statistics.median(busy) if busy else None,
            'last_message': after.get('message')}


def main(argv=None):
    """Run the benchmark; print a table and optionally write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--role', choices=('main', 'rig', 'flooder'), default='main')
    parser.add_argument('--rate', type=float, default=5000.0, help='junk poses per second')
    parser.add_argument('--seconds', type=float, default=10.0, help='length of the flood [s]')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--json', default=None, help='write the runs here')
    parser.add_argument('--reject-cost', action='store_true',
                        help="only the controller's cost of one junk pose, in this process")
    args = parser.parse_args(argv)
    if args.reject_cost:
        print(f'controller: {reject_cost():.1f} us per junk pose (median of 5 x 2000)')
        return 0
    if args.role == 'rig':
        return rig(args.seconds)
    if args.role == 'flooder':
        return flooder(args.rate, args.seconds)
    runs = []
    log_dir = Path(tempfile.mkdtemp(prefix='ofc-flood-'))
    for repeat in range(args.repeats):
        for rate in (0.0, args.rate):
            domain_id = allocate_domain_id(f'flood-bench-{repeat}-{rate}')
            runs.append(run_once(rate, args.seconds, domain_id, log_dir / f'{repeat}-{rate:g}'))
            print(json.dumps(runs[-1]), flush=True)
    for rate in (0.0, args.rate):
        mine = [r for r in runs if r['flood_hz'] == rate]
        counted = [r['junk_counted'] / r['junk_sent'] for r in mine if r['junk_sent']]
        torques = statistics.median(r['torques_per_s'] for r in mine)
        lowest = min(r['min_torques_per_s'] for r in mine)
        busy = statistics.median(r['busy_percent'] or 0 for r in mine)
        share = f'{100 * statistics.median(counted):5.1f} %' if counted else '   -  '
        print(f'flood {rate:6.0f} Hz: torques/s median {torques:6.1f} (lowest second '
              f'{lowest:5.1f}), junk counted {share}, executor busy {busy:4.0f} %')
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
