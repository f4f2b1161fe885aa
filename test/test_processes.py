"""
Tests of ofc_nodes.tools.processes and ofc_nodes.tools.discovery with real ROS 2 processes.

The test process itself never imports rclpy: every ROS participant runs in a child started
with ManagedProcess, on a domain id of its own and with discovery limited to localhost.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree

from ofc_nodes.tools.processes import allocate_domain_id, claim_share_of_domain_range
from ofc_nodes.tools.processes import BOOTSTRAP_GUARD
from ofc_nodes.tools.processes import DISCOVERY_RANGE_VARIABLE
from ofc_nodes.tools.processes import ManagedProcess
from ofc_nodes.tools.processes import NETWORK_PROFILE_FILE_NAME
from ofc_nodes.tools.processes import ProcessGroup
from ofc_nodes.tools.processes import profile_path
from ofc_nodes.tools.processes import ros_environment
from ofc_nodes.tools.processes import share_of_domain_range
import pytest

pytestmark = pytest.mark.timeout(60)

REPO_ROOT = Path(__file__).resolve().parent.parent
PEER_TIMEOUT = 10.0

TALKER = """
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String
from ofc_nodes.tools.discovery import wait_for_peers

rclpy.init()
node = rclpy.create_node('talker')
pub = node.create_publisher(String, 'chatter', 10)
count = [0]


def tick():
    count[0] += 1
    pub.publish(String(data=f'hello {count[0]}'))


try:
    waited = wait_for_peers(node, [pub], timeout=%(timeout)s)
    print(f'matched after {waited:.3f} s', flush=True)
    node.create_timer(0.05, tick)
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

LISTENER = """
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String

rclpy.init()
node = rclpy.create_node('listener')
node.create_subscription(String, 'chatter', lambda m: print('heard', m.data, flush=True), 10)
print('listening', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

LONELY = """
import rclpy
from std_msgs.msg import String
from ofc_nodes.tools.discovery import wait_for_peers

rclpy.init()
node = rclpy.create_node('lonely')
pub = node.create_publisher(String, 'nobody_listens', 10)
try:
    wait_for_peers(node, [pub], timeout=0.3)
    print('unexpected match', flush=True)
except TimeoutError as error:
    print('timeout:', error, flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

IGNORES_SIGINT = """
import signal
import time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print('ignoring SIGINT', flush=True)
time.sleep(60)
"""

SLEEPER = 'import time; print("sleeping", flush=True); time.sleep(60)'

# Started with SIGINT blocked (the mask is inherited): a SIGINT that comes while Python is
# still starting waits until the child has said it sleeps, however slow the start.
SLEEPER_UNBLOCKING_SIGINT = """
import signal
import time
print('sleeping', flush=True)
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
time.sleep(60)
"""


def python(code):
    return [sys.executable, '-c', code]


def child_env(request, **extra):
    domain_id = allocate_domain_id(request.node.nodeid)
    return ros_environment(domain_id, extra={'PYTHONPATH': str(REPO_ROOT), **extra})


@pytest.mark.parametrize('name', [None, NETWORK_PROFILE_FILE_NAME])
def test_profile_is_valid_fast_and_has_no_shared_memory(name):
    root = ElementTree.parse(profile_path() if name is None else profile_path(name)).getroot()
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    participant = root.find('f:profiles/f:participant', ns)
    assert participant.get('is_default_profile') == 'true'
    config = participant.find('f:rtps/f:builtin/f:discovery_config', ns)
    assert config.findtext('f:initialAnnouncements/f:count', namespaces=ns) == '10'
    assert config.findtext(
        'f:initialAnnouncements/f:period/f:nanosec', namespaces=ns) == '50000000'
    assert config.findtext('f:leaseAnnouncement/f:nanosec', namespaces=ns) == '500000000'
    # Issue #13.8: UDP only, the built-in shared-memory transport left out.
    assert participant.findtext('f:rtps/f:useBuiltinTransports', namespaces=ns) == 'false'
    kinds = {descriptor.findtext('f:transport_id', namespaces=ns):
             descriptor.findtext('f:type', namespaces=ns)
             for descriptor in root.iterfind('f:profiles/f:transport_descriptors/'
                                             'f:transport_descriptor', ns)}
    used = [kinds[used.text] for used in participant.iterfind(
        'f:rtps/f:userTransports/f:transport_id', ns)]
    assert used == ['UDPv4']


def test_ros_environment():
    base = {BOOTSTRAP_GUARD: '1', 'ROS_LOCALHOST_ONLY': '1', 'KEEP': 'x', 'DROP': 'y'}
    env = ros_environment(117, base_env=base, extra={'DROP': None, 'ADDED': 3})
    assert env['ROS_DOMAIN_ID'] == '117'
    # LOCALHOST as the profile makes it: under LOCALHOST rmw_fastrtps adds shared memory.
    assert env[DISCOVERY_RANGE_VARIABLE] == 'LOCALHOST'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']) == profile_path()
    subnet = ros_environment(117, base_env=base, discovery='subnet')
    assert subnet['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert Path(subnet['FASTRTPS_DEFAULT_PROFILES_FILE']) == profile_path(
        NETWORK_PROFILE_FILE_NAME)
    assert BOOTSTRAP_GUARD not in env and 'ROS_LOCALHOST_ONLY' not in env
    assert 'DROP' not in env and env['KEEP'] == 'x' and env['ADDED'] == '3'
    assert BOOTSTRAP_GUARD in base, 'base_env must not be modified'
    for bad in (-1, 233, 'x'):
        with pytest.raises(ValueError):
            ros_environment(bad, base_env={})


def test_allocate_domain_id(monkeypatch):
    monkeypatch.delenv('OFC_DOMAIN_ID_RANGE', raising=False)
    ids = [allocate_domain_id(f'test_{i}', 100, 139) for i in range(200)]
    assert ids == [allocate_domain_id(f'test_{i}', 100, 139) for i in range(200)]
    assert set(ids) == set(range(100, 140))
    assert allocate_domain_id('x', 7, 7) == 7
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', '200-201')
    assert allocate_domain_id('anything') in (200, 201)
    for env_value in ('200', '5-300', 'a-b'):
        monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', env_value)
        with pytest.raises(ValueError):
            allocate_domain_id('anything')
    with pytest.raises(ValueError):
        allocate_domain_id('x', 10, 9)


@pytest.mark.parametrize('configured, count', [('140-232', 2), ('140-232', 3), ('7-7', 1),
                                               ('200-232', 4), ('10-12', 3)])
def test_the_parts_of_a_domain_range_are_disjoint_and_cover_it(monkeypatch, configured, count):
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', configured)
    low, high = map(int, configured.split('-'))
    parts = [tuple(map(int, share_of_domain_range(index, count).split('-')))
             for index in range(count)]
    ids = [i for first, last in parts for i in range(first, last + 1)]
    assert ids == list(range(low, high + 1))  # each id once, in order: disjoint and whole
    sizes = [last - first + 1 for first, last in parts]
    assert max(sizes) - min(sizes) <= 1
    # Every test of a worker gets an id of its part.
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', share_of_domain_range(count - 1, count))
    assert parts[-1][0] <= allocate_domain_id('test_x') <= parts[-1][1]


def test_this_test_worker_runs_in_its_own_part_of_the_suite_domain_range(monkeypatch):
    # conftest.py: under pytest -n N each worker claims one part and holds it; alone, the
    # suite's whole range.
    import fcntl
    here = os.environ['OFC_DOMAIN_ID_RANGE']
    suite = os.environ['OFC_TEST_SUITE_DOMAIN_ID_RANGE']
    if 'PYTEST_XDIST_WORKER' not in os.environ:
        assert here == suite
        return
    count = int(os.environ['PYTEST_XDIST_WORKER_COUNT'])
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', suite)
    index = [share_of_domain_range(i, count) for i in range(count)].index(here)
    folder = Path(os.environ['OFC_TEST_DOMAIN_PARTS'])
    with open(folder / f'part-{index}-of-{count}', 'w') as other:
        with pytest.raises(BlockingIOError):  # held, by this worker
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)


HOLD_PROGRAM = """
import sys, time
from pathlib import Path
from ofc_nodes.tools.processes import claim_share_of_domain_range
part, held = claim_share_of_domain_range(2, Path(sys.argv[1]))
print(part, flush=True)
time.sleep(60)
"""


def test_a_part_of_the_domain_range_is_held_until_its_holder_dies(monkeypatch, tmp_path):
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', '200-209')
    holder = subprocess.Popen([sys.executable, '-c', HOLD_PROGRAM, str(tmp_path)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == '200-204'
        part, held = claim_share_of_domain_range(2, tmp_path)
        assert part == '205-209'
        with pytest.raises(RuntimeError, match='all 2 parts of the domain id range are held'):
            claim_share_of_domain_range(2, tmp_path)
        held.close()
        # A worker that replaces a dead one takes the part it held.
        holder.kill()
        holder.wait(timeout=30)
        first, held = claim_share_of_domain_range(2, tmp_path)
        second, other = claim_share_of_domain_range(2, tmp_path)
        assert (first, second) == ('200-204', '205-209')
        held.close()
        other.close()
    finally:
        holder.kill()
        holder.wait(timeout=30)


def test_a_domain_range_too_small_for_its_parts_is_refused(monkeypatch):
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', '200-201')
    with pytest.raises(ValueError, match='200-201 has 2 ids, fewer than the 3 parts'):
        share_of_domain_range(0, 3)
    for index in (-1, 2):
        with pytest.raises(ValueError, match='expected 0 to 1'):
            share_of_domain_range(index, 2)


def test_ofc_loop_names_a_bad_domain_id_range_without_a_traceback(monkeypatch, capsys,
                                                                  tmp_path):
    from ofc_nodes.tools.loop import main
    monkeypatch.setenv('OFC_DOMAIN_ID_RANGE', '240-250')
    assert main(['--scenario', 'paper-1', '--out', str(tmp_path / 'run')]) == 2
    assert capsys.readouterr().err == ("ofc-loop: error: OFC_DOMAIN_ID_RANGE='240-250': "
                                       'expected LOW-HIGH within 0-232\n')
    assert not (tmp_path / 'run').exists()


def test_processes_module_does_not_import_rclpy():
    code = 'import sys, ofc_nodes.tools.processes; sys.exit("rclpy" in sys.modules)'
    result = subprocess.run(python(code), cwd=REPO_ROOT, timeout=30, check=False)
    assert result.returncode == 0


def test_talker_listener_and_clean_sigint_stop(request, tmp_path):
    env = child_env(request)
    started = time.monotonic()
    with ProcessGroup(tmp_path, env=env, wall_limit=30.0, stop_timeout=5.0) as group:
        listener = group.start('listener', python(LISTENER))
        talker = group.start('talker', python(TALKER % {'timeout': PEER_TIMEOUT}))
        heard = listener.wait_for_output('heard hello', timeout=PEER_TIMEOUT + 5.0)
        assert heard, f'talker:\n{talker.log_text()}\nlistener:\n{listener.log_text()}'
        assert 'matched after' in talker.log_text('stdout')
        codes = group.stop_all()
    assert codes == {'talker': 0, 'listener': 0}, group.processes
    assert not talker.killed and not listener.killed
    for process in (talker, listener):
        assert 'XMLPARSER' not in process.log_text('stderr'), 'Fast DDS profile failed'
        assert 'Traceback' not in process.log_text('stderr')
    assert time.monotonic() - started < 15.0


def test_wait_for_peers_timeout_names_topic(request, tmp_path):
    with ManagedProcess('lonely', python(LONELY), env=child_env(request), log_dir=tmp_path,
                        wall_limit=30.0) as lonely:
        assert lonely.wait(20.0) == 0, lonely.log_text()
    out = lonely.log_text('stdout')
    assert 'timeout:' in out and "publisher on '/nobody_listens'" in out, out


def test_sigkill_fallback(tmp_path):
    process = ManagedProcess('stubborn', python(IGNORES_SIGINT), log_dir=tmp_path,
                             wall_limit=30.0).start()
    assert process.wait_for_output('ignoring SIGINT', timeout=10.0)
    started = time.monotonic()
    assert process.stop(timeout=0.5) == -signal.SIGKILL
    assert process.killed and not process.running
    assert time.monotonic() - started < 3.0
    assert process.stop() == -signal.SIGKILL, 'stop() is idempotent'


def test_wall_limit_stops_process(tmp_path):
    # The grace period is not what is tested: it only has to outlast a slow start.
    process = ManagedProcess('sleeper', python(SLEEPER_UNBLOCKING_SIGINT), log_dir=tmp_path,
                             wall_limit=0.5, stop_timeout=40.0)
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        process.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    assert process.wait(50.0) is not None, process.log_text()
    assert process.timed_out and not process.killed
    assert process.returncode == -signal.SIGINT, process.log_text()  # KeyboardInterrupt
    assert process.log_text('stdout') == 'sleeping\n'


def test_group_stops_in_reverse_order_on_exception(tmp_path, monkeypatch):
    order = []
    original_stop = ManagedProcess.stop

    def recording_stop(self, timeout=None, signum=signal.SIGINT):
        order.append(self.name)
        return original_stop(self, timeout, signum)

    monkeypatch.setattr(ManagedProcess, 'stop', recording_stop)
    with pytest.raises(RuntimeError, match='boom'):
        with ProcessGroup(tmp_path, wall_limit=30.0, stop_timeout=2.0) as group:
            for name in ('first', 'second', 'third'):
                group.start(name, python(SLEEPER))
            group['third'].wait_for_output('sleeping', timeout=10.0)
            raise RuntimeError('boom')
    assert order == ['third', 'second', 'first']
    assert all(p.returncode is not None for p in group)
    assert group.log_dir == tmp_path and (tmp_path / 'first.stdout.log').is_file()
