"""
Faults injected into the real multi-process loop (real time, 200 Hz).

The loop must keep working, never publish an unsafe torque or a non-finite number, and say
what went wrong.

Every test runs ``ofc-loop --clock realtime`` with a fault, then reads its summary and bag.
The checks hold on a loaded machine: they follow events and stamps in the bag, and where a
time is bounded, the margin is measured in the same bag (how late the controller's own
timer ran), not assumed.
"""

import csv
import math
import re
import sys

from ofc_nodes.controller import WATCHDOG_PERIOD
from ofc_nodes.tools import bag_tools
from ofc_nodes.tools.processes import allocate_domain_id
from ofc_robot.parameters import default, is_shared_section
from ofc_robot.scenario import load_document
import pytest
from starved_runs import first_unstarved_run
from test_loop import finish, start_loop

RATE = '200'


def controller_setting(name):
    """Return what the loop's controller runs with: paper_1.yaml's value, else the schema's."""
    _, document = load_document('paper_1')
    # The controller's own sections before the shared ones, as rcl ranks them.
    sections = sorted(document, key=lambda section: is_shared_section(section))
    for section in sections:
        if section.rsplit('/', 1)[-1] not in ('controller', '*', '**'):
            continue
        value = document[section].get('ros__parameters', {})
        for part in name.split('.'):
            value = value.get(part) if isinstance(value, dict) else None
        if value is not None:
            return value
    return default(name, 'controller')


POSE_TIMEOUT = controller_setting('pose_timeout')
RESUME_RAMP = controller_setting('resume_ramp')


def run_faulty(tmp_path, request, duration, *options, wall_limit=150, domain_id=None):
    if domain_id is None:
        domain_id = allocate_domain_id(request.node.nodeid)
    process, out = start_loop(tmp_path, 'run', domain_id, '--scenario', 'paper-1', '--clock',
                              'realtime', '--rate', RATE, '--duration', str(duration),
                              '--quiet', *options, wall_limit=wall_limit)
    summary = finish(process, out, wall_limit)
    assert summary['status'] == 'complete'
    assert summary['non_finite_published'] == {}, 'a node published a non-finite number'
    assert all(code == 0 for code in summary['node_exit_codes'].values()), summary
    return summary, out


# A run that the machine starved goes again: at most this many runs in all (see stalls).
STARVED_ATTEMPTS = 3


def stalls(out, planned=()):
    """
    Return where the controller's torques stopped or fell to zero, outside planned faults.

    From the first torque the law made to the plant's last pose, the controller sends a torque
    for every pose, and its watchdog's zero only when no pose or estimate came for
    ``pose_timeout``. Outside the faults a test plans, either is a stall of this machine (a
    node descheduled for a tenth of a second or more), not the loop's behaviour under test.

    Parameters
    ----------
    out : pathlib.Path
        The run's output folder.
    planned : sequence of (float, float)
        The spans [s, from the first pose] where the test's faults may stop the torques.

    Returns
    -------
    list of (float, float)
        The stalls' spans [s, from the first pose].

    """
    poses = bag_tools.plant_pose_stamps(out / 'bag')
    t0, last_pose = poses[0], poses[-1]
    # After the plant's last pose (it stops first) the watchdog's zeros are the normal end.
    rows = [(t - t0, a, b) for t, a, b in torques(out) if t <= last_pose]
    first = next((i for i, (_, a, b) in enumerate(rows) if a != 0.0 or b != 0.0), len(rows))
    rows = rows[first:]
    found = [(t1, t2) for (t1, _, _), (t2, _, _) in zip(rows, rows[1:]) if t2 - t1 > POSE_TIMEOUT]
    found += [(t, t) for t, a, b in rows if a == 0.0 and b == 0.0]
    return sorted(span for span in found
                  if not any(start <= span[0] and span[1] <= end for start, end in planned))


def test_a_stall_is_a_gap_or_a_zero_torque_outside_the_planned_faults(monkeypatch, tmp_path):
    # Poses from 100 s to 110 s; a torque every 5 ms, zero before the first law torque (the
    # start), none for 0.2 s at 3 s, zero at 5 s and from 6 s to 7 s (a planned fault), and
    # zero after the last pose (the end).
    t0 = 100.0
    monkeypatch.setattr(bag_tools, 'plant_pose_stamps', lambda bag: [t0, t0 + 10.0])

    def effort(t):
        zero = t < 0.5 or 6.0 <= t <= 7.0 or abs(t - 5.0) < 1e-6
        return 0.0 if zero else 1.0

    times = [k * 0.005 for k in range(2001)]
    rows = [(t0 + t, effort(t), -effort(t)) for t in times if not 3.0 + 1e-6 < t < 3.2 - 1e-6]
    rows.append((t0 + 10.5, 0.0, 0.0))
    monkeypatch.setattr(sys.modules[__name__], 'torques', lambda out: rows)
    found = stalls(tmp_path, planned=[(5.99, 7.01)])
    assert [t for span in found for t in span] == pytest.approx([3.0, 3.2, 5.0, 5.0])
    assert len(stalls(tmp_path)) == 2 + len([t for t in times if 6.0 <= t <= 7.0])


def run_unstarved(tmp_path, request, duration, *options, planned=lambda out: ()):
    """
    Run the loop with faults until a run has no stall outside them, and return that run.

    Parameters
    ----------
    tmp_path : pathlib.Path
        The test's folder: run ``N`` writes to its subfolder ``N``.
    request : pytest.FixtureRequest
        The test's.
    duration : float
        The run's length [s], and ``options`` ofc-loop's fault options.
    planned : callable
        ``planned(out)`` -> the spans of the run's planned faults (see stalls).

    Returns
    -------
    tuple
        ``(summary, out)`` of the first run without a stall outside its planned faults.

    """

    def run(folder, domain_id):
        summary, out = run_faulty(folder, request, duration, *options, domain_id=domain_id)
        found = stalls(out, planned(out))
        return (summary, out), bool(found), (
            f'stalls at {[(round(a, 3), round(b, 3)) for a, b in found[:3]]} s' if found
            else 'no stall')

    result, _ = first_unstarved_run(tmp_path, request, STARVED_ATTEMPTS, run,
                                    'every run stalled outside its planned faults '
                                    '(a starved machine)')
    return result


def torques(out):
    """Return ``(stamp [s], right, left)`` of every wheel_torque message in the bag."""
    return bag_tools.torques(out / 'bag')


def start_stamp(out):
    """Return the stamp of the first pose the plant published [s]."""
    return bag_tools.first_pose_stamp(out / 'bag')


def rejected(summary, node):
    """Return the rejection counts of a node's last diagnostics, by reason."""
    status = summary['diagnostics'][f'/{node}']
    return {k[len('rejected: '):]: int(v) for k, v in status.items()
            if k.startswith('rejected: ')}


def trajectory(out):
    """Return ``(t [s], err_norm)`` of every recorded step."""
    with open(out / 'trajectory.csv') as table:
        return [(float(row['t']), float(row['err_norm'])) for row in csv.DictReader(table)]


def gaps(stamps):
    """Return the gaps between consecutive stamps [s]."""
    return [b - a for a, b in zip(stamps, stamps[1:])]


def write_faults(tmp_path, text):
    path = tmp_path / 'faults.yaml'
    path.write_text('/**/fault_injector:\n  ros__parameters:\n' + text)
    return path


def dropout_span(out):
    """Return the dropout's span [s, from the first pose]: the longest gap between poses."""
    last_pose, next_pose = bag_tools.longest_gap(out / 'bag', '/pose')
    t0 = start_stamp(out)
    # Faded in from zero: the first torque after the dropout may be an exact zero.
    return [(last_pose - t0, next_pose - t0 + WATCHDOG_PERIOD)]


def test_pose_dropout_falls_to_zero_torque_and_resumes_without_a_spike(tmp_path, request):
    faults = write_faults(tmp_path, '    dropout:\n      start: 4.0\n      duration: 1.0\n')
    summary, out = run_unstarved(tmp_path, request, 12, '--faults', str(faults),
                                 planned=dropout_span)
    # The injector counts from the first pose it gets, a little after the plant's first:
    # the dropout is where the poses that reached the controller stop.
    last_pose, next_pose = bag_tools.longest_gap(out / 'bag', '/pose')
    assert next_pose - last_pose > 0.9
    rows = torques(out)
    # With no pose, every torque is the watchdog's zero (stamped with the controller's clock).
    inside = [(t, a, b) for t, a, b in rows if last_pose < t < next_pose]
    assert inside and all(a == 0.0 and b == 0.0 for _, a, b in inside), inside[:3]
    zeros = [t for t, _, _ in inside]
    # Not before the pose timeout; after it, within a watchdog period as late as the
    # watchdog ran in this very run (the largest gap between its zeros).
    lateness = max(gaps(zeros) + [WATCHDOG_PERIOD])
    assert POSE_TIMEOUT <= zeros[0] - last_pose <= POSE_TIMEOUT + WATCHDOG_PERIOD + lateness, (
        zeros[:3], last_pose, lateness)
    before = max(max(abs(a), abs(b)) for t, a, b in rows if last_pose - 1.0 < t < last_pose)
    resumed = [(t, a, b) for t, a, b in rows if next_pose <= t < next_pose + RESUME_RAMP]
    # Faded back in from zero over resume_ramp: between two torques the fade adds at most
    # the law's torque times their spacing over the ramp, and the law itself moves little.
    pairs = list(zip(resumed, resumed[1:]))
    assert pairs
    for (t1, a1, b1), (t2, a2, b2) in pairs:
        allowed = before * ((t2 - t1) / RESUME_RAMP + 0.1)
        assert max(abs(a2 - a1), abs(b2 - b1)) <= allowed, ((t1, a1, b1), (t2, a2, b2), before)
    assert max(abs(resumed[0][1]), abs(resumed[0][2])) <= 0.1 * before, (resumed[:3], before)
    assert summary['final']['err_norm'] < 0.1
    assert summary['err_norm_at']['10'] < 0.2 * summary['err_norm_at']['1']


def test_bad_values_are_rejected_counted_and_never_published(tmp_path, request):
    # Real-time inputs are best effort: a node that falls a history depth behind (a loaded
    # machine) loses samples, bad ones too. Each bad value goes out three times, 0.1 s
    # apart, so that each kind is seen; what is seen must be counted.
    faults = write_faults(tmp_path, ''.join(
        f'    {name}:\n      times: [{at}, {at + 0.1}, {at + 0.2}]\n' for name, at in
        (('nan', 3.0), ('inf', 3.5), ('zero_quaternion', 4.0), ('jump', 4.5),
         ('future', 5.0))))
    summary, _ = run_unstarved(tmp_path, request, 10, '--faults', str(faults))
    for node in ('controller', 'observer'):
        counts = rejected(summary, node)
        assert counts.get('non-finite pose', 0) >= 2, counts
        assert counts.get('pose jump', 0) >= 1, counts
        assert counts.get('pose stamped in the future', 0) >= 1, counts
        assert any('quaternion' in reason for reason in counts), counts
    assert summary['final']['err_norm'] < 0.1


def test_lost_jittered_and_duplicated_poses_still_converge(tmp_path, request):
    # A jitter above the 5 ms period reorders poses: some arrive after a newer one.
    faults = write_faults(tmp_path, '    drop_probability: 0.2\n    jitter_max: 0.008\n'
                                    '    duplicate_probability: 0.05\n    seed: 7\n')
    summary, _ = run_unstarved(tmp_path, request, 12, '--faults', str(faults))
    assert summary['final']['err_norm'] < 0.1
    assert rejected(summary, 'controller').get('pose older than the last one', 0) >= 1


def test_emergency_stop_forces_zero_torque_until_released(tmp_path, request):
    # Pressed and released when ofc-loop sees the pose of 4 s and of 6 s, then faded in.
    summary, out = run_unstarved(tmp_path, request, 12, '--estop', '4+2',
                                 planned=lambda out: [(3.5, 6.5 + RESUME_RAMP)])
    t0 = start_stamp(out)
    rows = [(t - t0, a, b) for t, a, b in torques(out)]
    during = [(a, b) for t, a, b in rows if 4.1 < t < 5.9]
    assert during and all(a == 0.0 and b == 0.0 for a, b in during)
    assert any(a != 0.0 for t, a, b in rows if t > 6.2)
    assert summary['final']['err_norm'] < 0.1


def test_torque_limit_is_honoured_by_every_torque(tmp_path, request):
    # Below the start's 160 N m peak, above the 67 N m that 1 m/s needs against the damping.
    limit = 90.0
    summary, out = run_unstarved(tmp_path, request, 20, '--set',
                                 f'controller.torque_limit={limit}', '--set',
                                 f'plant_simulator.torque_limit={limit}')
    efforts = [abs(v) for _, a, b in torques(out) for v in (a, b)]
    assert max(efforts) <= limit
    assert max(efforts) == pytest.approx(limit)  # it did saturate
    assert int(summary['diagnostics']['/controller']['saturated torques']) > 100
    errors = summary['err_norm_at']
    assert errors['1'] > errors['5'] > errors['10'] > errors['20']
    assert summary['final']['err_norm'] < 0.1


def active_after_start(out, node):
    """
    Return when the restarted ``node`` became active, from the run's first pose [s].

    Infinite when it never did before the run ended (a start slower still).
    """
    log = (out / 'logs' / f'{node}-restarted.stderr.log').read_text()
    found = re.search(r'\[INFO\] \[(\d+\.\d+)\] \[[^]]*\]: activate: transition_success', log)
    return float(found.group(1)) - start_stamp(out) if found else math.inf


# A restarted node must have this long left in the run [s] to show that it recovers. On a
# starved machine starting its process took 8 s instead of 2, leaving 2 s of a 16 s run: such a
# run goes again, at most STARVED_ATTEMPTS runs in all.
RECOVERY_WINDOW = 6.0
RESTART_RUN = 16.0


@pytest.mark.parametrize('node', ['observer', 'controller', 'reference'])
def test_a_node_killed_and_restarted_mid_run_recovers(tmp_path, request, node):

    def run(folder, domain_id):
        summary, out = run_faulty(folder, request, RESTART_RUN, '--restart', f'{node}@4+1',
                                  domain_id=domain_id)
        active = active_after_start(out, node)
        return (summary, out), active > RESTART_RUN - RECOVERY_WINDOW, (
            f'the restarted {node} active {active:.2f} s after the first pose')

    (summary, out), _ = first_unstarved_run(
        tmp_path, request, STARVED_ATTEMPTS, run,
        'every restart was too slow to leave time to recover (a starved machine)')
    restart = summary['restarts'][0]
    assert restart['node'] == node and 'restarted_at' in restart
    assert all(math.isfinite(v) for v in summary['err_norm_at'].values())
    # Recovered: from its worst after the restart, the error falls by half at least. (How far
    # it got meanwhile depends on how long the restart took on this machine.)
    after = [e for t, e in trajectory(out) if t >= restart['stopped_at']]
    assert after and summary['final']['err_norm'] <= 0.5 * max(after), (
        summary['final']['err_norm'], max(after))
    if node == 'observer':
        # While the observer is down the controller has no estimate: every torque it sends
        # between the last estimate and the next is the watchdog's zero, and it sends some.
        last, following = bag_tools.longest_gap(out / 'bag', '/state_estimate')
        down = [(a, b) for t, a, b in torques(out) if last < t < following]
        assert down and all(a == 0.0 and b == 0.0 for a, b in down), down[:3]
