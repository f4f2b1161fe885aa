"""
Multi-process tests of the reference's goals: ``ofc-loop`` starts the four nodes over DDS.

In lockstep the goals of ``config/goals.yaml`` (the second one given while the first plan is
moving) go through the real nodes and equal ``ofc-sim``'s sampled run of the same plans. In
real time a reference killed mid-run (SIGKILL) and started again with the same command line
resumes its plan: the robot never drives back along its path.
"""

import csv

from ofc_nodes.tools import bag_tools
from ofc_robot.parameters import default
from test_loop import run_loop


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


def test_a_respawned_reference_resumes_and_the_robot_never_reverses(tmp_path, request):
    summary, out = run_loop(tmp_path, request, 'respawn', '--scenario', 'paper-1', '--clock',
                            'realtime', '--duration', '14', '--respawn', 'reference@10+1',
                            '--quiet', wall_limit=300)
    assert summary['status'] == 'complete'
    respawn = summary['restarts'][0]
    assert respawn['node'] == 'reference' and respawn['respawn'] and 'restarted_at' in respawn
    log = (out / 'logs' / 'reference-restarted.stderr.log').read_text()
    assert 'resumed the plan of the reference that ran before' in log, log
    # paper-1 drives forward along x until it parks at 20 m: from the kill on, the robot
    # never moves back (a replay from t = 0 drove it from 8.2 m back to 5.6 m).
    xs = [x for t, x in column(out, 't', 'x') if t >= respawn['stopped_at'] - 1.0]
    assert xs and xs[-1] > xs[0]
    assert min(b - a for a, b in zip(xs, xs[1:])) > -1e-3
    limit = default('torque_limit')
    assert max(abs(v) for _, a, b in bag_tools.torques(out / 'bag') for v in (a, b)) <= limit
