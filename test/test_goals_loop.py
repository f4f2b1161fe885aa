"""
Multi-process tests of the reference's goals: ``ofc-loop`` starts the four nodes over DDS.

In lockstep the goals of ``config/goals.yaml`` (the second one given while the first plan is
moving) go through the real nodes and equal ``ofc-sim``'s sampled run of the same plans. In
real time a user's script sends a goal as RViz does and then a path, and the robot ends at
rest on the path's last pose; a reference killed mid-run (SIGKILL) and started again with the
same command line resumes its plan: the robot never drives back along its path; so does one
stopped cleanly with SIGTERM (``kill PID``), whose record outlives the exit.
"""

import csv
import json
import re
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from ofc_nodes.messages import yaw_to_quaternion
from ofc_nodes.reference import GOAL_QOS
from ofc_nodes.tools import bag_tools
from ofc_robot.parameters import default
from ofc_robot.scenario import load_document
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from starved_runs import first_unstarved_run
from std_msgs.msg import String
from test_loop import finish, run_loop, start_loop
import yaml


def column(out, *names):
    """Return the rows of some columns of trajectory.csv, as floats."""
    with open(out / 'trajectory.csv') as table:
        return [tuple(float(row[name]) for name in names) for row in csv.DictReader(table)]


def test_goals_through_the_lockstep_loop_equal_the_library(tmp_path, request):
    summary, out = run_loop(tmp_path, request, 'goals', '--scenario', 'goals', '--duration',
                            '8', '--quiet', wall_limit=300)
    assert summary['status'] == 'complete'
    comparison = summary['versus_library_sampled']
    assert comparison['rows_compared'] == comparison['rows_library'] == 801
    assert comparison['max_abs_difference'] < 1e-9, comparison['by_column']
    # The reference held its initial pose until the first goal (1 s), then moved, and the
    # robot tracked it through the replan at 6 s.
    rows = {round(t, 2): (x_d, err) for t, x_d, err in column(out, 't', 'x_d', 'err_norm')}
    assert rows[0.99][0] == 0.0 and rows[6.0][0] > 1.0
    assert max(err for _, err in rows.values()) < 0.01


@pytest.mark.parametrize('signal_name', ['KILL', 'TERM'])
def test_a_respawned_reference_resumes_and_the_robot_never_reverses(
        tmp_path, request, signal_name):
    """Killed (a crash) or stopped with SIGTERM (`kill PID`), then the same command line."""
    summary, out = run_loop(tmp_path, request, 'respawn', '--scenario', 'paper-1', '--clock',
                            'realtime', '--duration', '14', '--respawn', 'reference@10+1',
                            '--respawn-signal', signal_name, '--quiet', wall_limit=300)
    assert summary['status'] == 'complete'
    respawn = summary['restarts'][0]
    assert respawn['node'] == 'reference' and respawn['respawn'] and 'restarted_at' in respawn
    log = (out / 'logs' / 'reference-restarted.stderr.log').read_text()
    # Either it resumed its record, or (start_mode controller, the default) it took the
    # controller's latched tracking_start again: the same t = 0, so the same plan. Never a
    # t = 0 of its own.
    first_start = re.search(r'started: t = 0 at (\S+) s',
                            (out / 'logs' / 'reference.stderr.log').read_text()).group(1)
    assert 'resumed the plan of the reference that ran before' in log or \
        f"started: t = 0 at {first_start} s (the controller's tracking_start)" in log, log
    # paper-1 drives forward along x until it parks at 20 m: from the kill on, the robot
    # never moves back (a replay from t = 0 drove it from 8.2 m back to 5.6 m).
    xs = [x for t, x in column(out, 't', 'x') if t >= respawn['stopped_at'] - 1.0]
    assert xs and xs[-1] > xs[0]
    assert min(b - a for a, b in zip(xs, xs[1:])) > -1e-3
    limit = default('torque_limit')
    assert max(abs(v) for _, a, b in bag_tools.torques(out / 'bag') for v in (a, b)) <= limit


# A real-time run in which the loop stalled for longer than this (the trajectory's rows, one a
# period, that far apart) was starved by the machine: the reference moved on while the robot
# held its torque, and the law, slow to remove a lateral error, leaves about 1 cm of what such a
# stall causes (250 ms, seen beside two busy loops and a second test worker). Such a run goes
# again, at most STARVED_ATTEMPTS times; the first that did not stall must end on the goal.
STALL_LIMIT = 0.05  # [s]
STARVED_ATTEMPTS = 3


def test_goals_from_a_user_script_drive_the_real_time_loop_to_rest(tmp_path, request):
    """A goal as RViz sends it (its QoS, a system-time stamp), then a path, to four nodes."""
    document = load_document('goals')[1]
    reference = document['/**/reference']['ros__parameters']
    reference['profile'] = {'type': 'goals'}  # no schedule: only what the script sends
    path = tmp_path / 'user_goals.yaml'
    path.write_text(yaml.safe_dump(document))

    def run(folder, domain_id):
        out = drive_goal_and_path(folder, domain_id, path)
        times = [t for t, in column(out, 't')]
        stall = max(b - a for a, b in zip(times, times[1:]))
        x, y, err = column(out, 'x', 'y', 'err_norm')[-1]
        return (x, y, err), stall > STALL_LIMIT, (
            f'longest stall {stall:.3f} s, end at ({x:.4f}, {y:.4f}), error {err:.4f} m')

    (x, y, err), reports = first_unstarved_run(tmp_path, request, STARVED_ATTEMPTS, run,
                                               'every run stalled (a starved machine)')
    assert (x, y) == pytest.approx((2.0, 1.0), abs=0.01) and err < 0.01, reports


def drive_goal_and_path(tmp_path, domain_id, path):
    """Run the real-time loop of ``path``, send a goal and then a path; return its folder."""
    process, out = start_loop(tmp_path, 'user', domain_id, '--scenario', str(path), '--clock',
                              'realtime', '--duration', '18', '--quiet', wall_limit=300)
    context = rclpy.Context()
    rclpy.init(args=[], context=context, domain_id=domain_id)
    node = rclpy.create_node('user_script', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    statuses = []
    node.create_subscription(String, 'goal_status', lambda m: statuses.append(json.loads(m.data)),
                             QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                        reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    goals = node.create_publisher(PoseStamped, 'goal_pose', GOAL_QOS)
    paths = node.create_publisher(Path, 'path', GOAL_QOS)

    def spin_until(condition, limit=120.0):
        give_up = time.monotonic() + limit
        while not condition() and time.monotonic() < give_up and process.running:
            executor.spin_once(timeout_sec=0.05)
        return condition()

    def stamped(x, y, yaw):
        message = PoseStamped()
        message.header.frame_id = 'odom'
        # As RViz does: system time, whatever clock the nodes run on.
        message.header.stamp = rclpy.clock.Clock().now().to_msg()
        message.pose.position.x, message.pose.position.y = x, y
        q = message.pose.orientation
        q.x, q.y, q.z, q.w = yaw_to_quaternion(yaw)
        return message

    try:
        assert spin_until(lambda: goals.get_subscription_count() > 0
                          and any(s['plan_state'] == 'idle' for s in statuses))
        goals.publish(stamped(1.0, 0.5, 0.8))
        assert spin_until(lambda: any(s['state'] == 'tracking' for s in statuses)), statuses
        assert spin_until(lambda: statuses[-1]['state'] == 'arrived'), statuses[-3:]
        line = Path()
        line.header.frame_id = 'odom'
        # Without orientations (all zero, as some planners send): it ends along its last chord.
        line.poses = [stamped(x, y, 0.0) for x, y in ((1.0, 0.5), (1.5, 0.9), (2.0, 1.0))]
        for pose in line.poses:
            pose.pose.orientation.w = 0.0
        paths.publish(line)
        assert spin_until(lambda: statuses[-1]['request'] == 'path'
                          and statuses[-1]['state'] == 'tracking'), statuses[-3:]
        assert spin_until(lambda: statuses[-1]['state'] == 'arrived'), statuses[-3:]
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    summary = finish(process, out, 300)
    assert summary['status'] == 'complete'
    return out
