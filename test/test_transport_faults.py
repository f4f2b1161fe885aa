"""
A killed reader must not stall the writers (issue #13.8): the transport of ofc processes.

Fast DDS's shared-memory transport makes a writer check a reader's port in the publishing
thread when it opens it: until every listener on the port has answered, sleeping a third of
``healthy_check_timeout_ms`` (1000 ms by default) between tries, for up to the whole timeout.
Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, rmw_fastrtps_cpp adds that transport
whatever the profile says; a killed and restarted observer held the plant's and the
controller's publish calls for a whole second. The processes of ``ros_environment`` now talk
over UDP only (``ofc_nodes/fastdds_profile.xml``,
:func:`ofc_nodes.tools.processes.transport_environment`).

The first test failed on the old environment: the writers mapped the Fast DDS segments of
``/dev/shm``, and one of them slept 333 ms inside ``publish`` at a reader's restart. The second
kills the observer of the whole loop and checks that the plant's poses and the controller's
torques keep coming through the kills (it has no bound on the gaps between stamps, which load
alone breaks, so it passed on the old environment too).
"""

import json
import re
import signal
import time

from ofc_nodes.tools.loop import node_command, node_overrides
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
from programs import command
import pytest

pytestmark = pytest.mark.timeout(400)

PAPER_1 = resolve_config('paper_1')
PATIENCE = 90.0
RESTARTS = 8
WRITERS = ('writer_a', 'writer_b')
# Sleep inside one publish call: the shared-memory check sleeps 333 ms at a time (a third of
# its default timeout); a publish that only takes Fast DDS's own short locks sleeps far less,
# even on a loaded machine, where being preempted counts as run-queue wait, not as sleep.
PUBLISH_SLEEP_LIMIT = 0.2

KILLS = 3


def counts(watcher):
    """Return the watcher's last ``(poses, zero torques, non-zero torques)``."""
    found = re.findall(r'poses (\d+) zeros (\d+) nonzero (\d+)', watcher.log_text('stdout'))
    return tuple(map(int, found[-1])) if found else (0, 0, 0)


def wait_for(watcher, condition):
    """Wait, bounded, until ``condition(counts)`` holds; return whether it did."""
    deadline = time.monotonic() + PATIENCE
    while time.monotonic() < deadline:
        if condition(counts(watcher)):
            return True
        time.sleep(0.05)
    return False


def test_a_restarted_reader_stalls_no_writer_and_no_shared_memory_is_used(tmp_path, request):
    """Kill the only reader of two writers while it receives and restart it, eight times."""
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    stop_file = tmp_path / 'stop'
    with ProcessGroup(tmp_path, env=env, wall_limit=300.0) as group:
        writers = [group.start(name, command('transport_writer', name, stop_file))
                   for name in WRITERS]
        for writer in writers:
            assert writer.wait_for_output('publishing', PATIENCE), writer.log_text()
        for restart in range(RESTARTS):
            reader = group.start(f'reader-{restart}', command('transport_reader', *WRITERS))
            assert reader.wait_for_output('heard all', PATIENCE), reader.log_text()
            reader.send_signal(signal.SIGKILL)
            reader.wait(10.0)
        stop_file.touch()
        for writer in writers:
            assert writer.wait(PATIENCE) == 0, writer.log_text()
    reports = {name: json.loads(writer.log_text('stdout').splitlines()[-1])
               for name, writer in zip(WRITERS, writers)}
    assert all(report['published'] > RESTARTS for report in reports.values()), reports
    sleeps = {name: report['longest_sleep'] for name, report in reports.items()}
    segments = {name: report['segments'] for name, report in reports.items()}
    assert max(sleeps.values()) < PUBLISH_SLEEP_LIMIT and not any(segments.values()), \
        (sleeps, segments)


def node_process(group, name, node, extra=None):
    values = dict(node_overrides('realtime', 200.0, 0.0, recorded=False)[node], **(extra or {}))
    return group.start(name, node_command(node, PAPER_1, values, '', group.log_dir))


def test_a_killed_observer_stalls_neither_the_plant_nor_the_controller(tmp_path, request):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    record = tmp_path / 'watched.json'
    with ProcessGroup(tmp_path, env=env, wall_limit=360.0) as group:
        watcher = group.start('watcher', command('loop_watcher', record))
        assert watcher.wait_for_output('watching', PATIENCE), watcher.log_text()
        for node in ('reference', 'controller', 'plant_simulator'):
            node_process(group, node, node, {'emergency_stop.wait': 0.0}
                         if node != 'reference' else {})
        observer = node_process(group, 'observer', 'observer', {'init_mode': 'first_pose'})
        for kill in range(KILLS):
            # Tracking, then killed: the controller must fall to zero torque and stay there.
            assert wait_for(watcher, lambda c, k=kill: c[2] > 0 and c[0] > 200 * (k + 1)), \
                watcher.log_text()
            observer.send_signal(signal.SIGKILL)
            observer.wait(10.0)
            _, zeros, _ = counts(watcher)
            assert wait_for(watcher, lambda c, z=zeros: c[1] >= z + 50), watcher.log_text()
            _, _, nonzero = counts(watcher)
            observer = node_process(group, f'observer-{kill}', 'observer',
                                    {'init_mode': 'first_pose'})
            assert wait_for(watcher, lambda c, n=nonzero: c[2] >= n + 50), watcher.log_text()
        group['watcher'].stop()
        watched = json.loads(record.read_text())
    # No bound on the gaps between stamps here: a loaded machine deschedules the plant for
    # up to 0.4 s by itself. The stall of #13.8 is measured as time slept inside publish, by
    # test_a_restarted_reader_stalls_no_writer_and_no_shared_memory_is_used.
    poses = sorted(set(watched['poses']))
    # (The controller's zero torques while the observer was down, and its tracking torques
    # after each restart, are counted by the waits above.)
    assert len(poses) > 200 * (KILLS + 1)
