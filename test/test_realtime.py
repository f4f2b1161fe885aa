"""
``realtime_priority``: SCHED_FIFO for every thread of a node's process, or a warning.

``lock_memory`` (at the end): mlockall, or a warning, before anything is locked where a later
allocation could fail.

The library function (:func:`ofc_nodes.realtime.set_fifo_priority`) on fakes: its checks, and
all or none when the system refuses. Then in fresh processes, so that the test process keeps
its own scheduler: the function on a process with two threads, and a node started as
``ros2 run`` starts it with ``-p realtime_priority:=1``, whose threads the test reads from the
outside. Where the system refuses SCHED_FIFO (no ``CAP_SYS_NICE``), the node must say so as a
warning and every thread must keep the default scheduler.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from types import SimpleNamespace

from ofc_nodes import realtime
from ofc_nodes.realtime import (lock_memory, locked_kib, memory_lock_allowed,
                                set_fifo_priority)
from ofc_nodes.spinning import use_memory_lock, use_realtime_priority
from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
import pytest

PAPER_1 = str(resolve_config('paper_1'))
# Bounds on the waits [s]: generous, only reached when broken.
PATIENCE = 60.0


@pytest.mark.parametrize('priority', [0, 100, -1, 1.5, True, '20'])
def test_a_priority_outside_1_to_99_is_refused_by_name(priority):
    with pytest.raises(ValueError, match='SCHED_FIFO priority must be an integer from 1 to 99'):
        set_fifo_priority(priority)


class FakeScheduler:
    """``os``'s scheduler calls on made-up thread ids; the call ``refuse_at`` raises EPERM."""

    def __init__(self, refuse_at=None, ended=()):
        self.policies = {11: (os.SCHED_OTHER, 0), 12: (os.SCHED_BATCH, 0), 13: (os.SCHED_OTHER, 0)}
        self.refuse_at, self.ended, self.calls = refuse_at, set(ended), 0

    def getscheduler(self, tid):
        return self.policies[tid][0]

    def getparam(self, tid):
        return os.sched_param(self.policies[tid][1])

    def setscheduler(self, tid, policy, param):
        if tid in self.ended:
            raise ProcessLookupError(tid)
        self.calls += 1
        if self.calls == self.refuse_at:
            raise PermissionError(1, 'Operation not permitted')
        self.policies[tid] = (policy, param.sched_priority)


@pytest.fixture
def fake_threads(monkeypatch, tmp_path):
    def install(scheduler):
        for tid in scheduler.policies:
            (tmp_path / str(tid)).mkdir()
        monkeypatch.setattr(os, 'sched_getscheduler', scheduler.getscheduler)
        monkeypatch.setattr(os, 'sched_getparam', scheduler.getparam)
        monkeypatch.setattr(os, 'sched_setscheduler', scheduler.setscheduler)
        return str(tmp_path)
    return install


def test_every_thread_gets_the_priority(fake_threads):
    scheduler = FakeScheduler()
    assert set_fifo_priority(7, fake_threads(scheduler)) == 3
    assert scheduler.policies == {tid: (os.SCHED_FIFO, 7) for tid in (11, 12, 13)}


def test_a_thread_that_ended_meanwhile_is_passed_over(fake_threads):
    scheduler = FakeScheduler(ended={12})
    assert set_fifo_priority(7, fake_threads(scheduler)) == 2
    assert scheduler.policies[11] == scheduler.policies[13] == (os.SCHED_FIFO, 7)


def test_a_thread_started_meanwhile_gets_the_priority_too(fake_threads, monkeypatch):
    scheduler = FakeScheduler()
    folder = fake_threads(scheduler)
    setscheduler = scheduler.setscheduler

    def start_a_thread_at_the_first(tid, policy, param):
        if 14 not in scheduler.policies:
            # Thread 11, still ordinary, starts thread 14 before it is set.
            scheduler.policies[14] = (os.SCHED_OTHER, 0)
            os.mkdir(os.path.join(folder, '14'))
        setscheduler(tid, policy, param)
    monkeypatch.setattr(os, 'sched_setscheduler', start_a_thread_at_the_first)
    assert set_fifo_priority(7, folder) == 4
    assert scheduler.policies == {tid: (os.SCHED_FIFO, 7) for tid in (11, 12, 13, 14)}


def test_a_refusal_leaves_every_thread_as_it_was(fake_threads):
    scheduler = FakeScheduler(refuse_at=3)
    before = dict(scheduler.policies)
    with pytest.raises(PermissionError):
        set_fifo_priority(7, fake_threads(scheduler))
    assert scheduler.policies == before


def fake_node(priority=None, lock=None):
    """Return a node with ``realtime_priority`` and ``lock_memory`` where given (not None)."""
    warnings, infos = [], []
    logger = SimpleNamespace(warn=warnings.append, info=infos.append)
    given = (('realtime_priority', priority), ('lock_memory', lock))
    parameters = {name: value for name, value in given if value is not None}
    return SimpleNamespace(
        has_parameter=lambda name: name in parameters,
        get_parameter=lambda name: SimpleNamespace(value=parameters[name]),
        get_logger=lambda: logger, warnings=warnings, infos=infos)


def test_the_process_runs_at_the_highest_priority_its_nodes_ask(monkeypatch):
    asked = []
    monkeypatch.setattr('ofc_nodes.spinning.set_fifo_priority',
                        lambda priority: asked.append(priority) or 5)
    nodes = [fake_node(10), fake_node(), fake_node(30), fake_node(0)]
    assert use_realtime_priority(nodes) == 30
    assert asked == [30]
    assert nodes[0].infos == ['real-time scheduling: SCHED_FIFO priority 30 for the 5 threads '
                              'of this process']
    assert use_realtime_priority([fake_node(0), fake_node()]) == 0
    assert asked == [30]


def test_a_refused_priority_is_a_warning_with_the_fix(monkeypatch):
    def refuse(priority):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr('ofc_nodes.spinning.set_fifo_priority', refuse)
    node = fake_node(20)
    assert use_realtime_priority([node]) == 0
    assert node.infos == []
    (warning,) = node.warnings
    assert warning.startswith('realtime_priority 20: not allowed here ([Errno 1] Operation not '
                              'permitted); running on the default scheduler.')
    assert 'CAP_SYS_NICE' in warning and '"USER - rtprio 20"' in warning


THREADS_PROGRAM = """
import os, sys, threading
from ofc_nodes.realtime import fifo_priority, set_fifo_priority
stop = threading.Event()
worker = threading.Thread(target=stop.wait)
worker.start()
tids = sorted(int(name) for name in os.listdir('/proc/self/task'))
try:
    outcome = set_fifo_priority(1)
except PermissionError:
    outcome = 'refused'
later = threading.Thread(target=lambda: print('later', fifo_priority()))
later.start()
later.join()
print(len(tids), outcome, [fifo_priority(tid) for tid in tids])
stop.set()
worker.join()
"""


def test_in_a_process_every_thread_or_none_is_real_time():
    result = subprocess.run([sys.executable, '-c', THREADS_PROGRAM], capture_output=True,
                            text=True, timeout=PATIENCE, check=True)
    later, summary = result.stdout.splitlines()
    count, outcome, priorities = summary.split(' ', 2)
    assert int(count) >= 2
    if outcome == 'refused':
        assert priorities == str([0] * int(count)) and later == 'later 0'
    else:
        # Every thread, the one started before too; a thread started after inherits it.
        assert outcome == count and priorities == str([1] * int(count)) and later == 'later 1'


RESET_PROGRAM = """
import subprocess, sys
from ofc_nodes.realtime import fifo_priority, set_fifo_priority
try:
    set_fifo_priority(2, reset_on_fork=True)
except PermissionError:
    print('refused')
    sys.exit()
child = subprocess.run([sys.executable, '-c', 'from ofc_nodes.realtime import fifo_priority; '
                        'print(fifo_priority())'], capture_output=True, text=True, check=True)
print(fifo_priority(), child.stdout.strip())
"""


def test_with_reset_on_fork_a_child_process_starts_on_the_ordinary_scheduler():
    result = subprocess.run([sys.executable, '-c', RESET_PROGRAM], capture_output=True,
                            text=True, timeout=PATIENCE, check=True)
    # Refused (no CAP_SYS_NICE): nothing to see; else the parent is FIFO 2, its child not.
    assert result.stdout.strip() in ('refused', '2 0'), result.stdout


def thread_priorities(pid):
    priorities = []
    for name in os.listdir(f'/proc/{pid}/task'):
        try:
            priorities.append(realtime.fifo_priority(int(name)))
        except ProcessLookupError:
            pass
    return priorities


def granted_says(priority):
    """Return how a node's log begins to say it runs at a SCHED_FIFO ``priority``."""
    return f'real-time scheduling: SCHED_FIFO priority {priority} for the'


def refused_says(priority):
    """Return how a node's log begins to say that ``priority`` is not allowed."""
    return f'realtime_priority {priority}: not allowed here'


GRANTED, REFUSED = granted_says(1), refused_says(1)


def start_observer(group, setting, prefix=()):
    """Start an observer as ``ros2 run`` does, in real time with ``-p setting``."""
    return group.start('observer', [*prefix, sys.executable, '-m', 'ofc_nodes.observer',
                                    '--ros-args', '--params-file', PAPER_1,
                                    '-p', 'clock_mode:=realtime', '-p', setting])


def log_once_it_says(node, *texts):
    """Return the node's log once it has one of ``texts`` (or it exited, or PATIENCE)."""
    deadline = time.monotonic() + PATIENCE
    while node.running and time.monotonic() < deadline and not any(
            text in node.log_text('stderr') for text in texts):
        time.sleep(0.05)
    return node.log_text('stderr')


def test_a_node_started_with_realtime_priority_runs_under_sched_fifo(tmp_path, request):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(log_dir=tmp_path, env=env, wall_limit=300) as group:
        node = start_observer(group, 'realtime_priority:=1')
        log = log_once_it_says(node, GRANTED, REFUSED)
        granted, refused = GRANTED in log, REFUSED in log
        assert granted != refused, log[-2000:]
        if refused:
            assert '[WARN] [' in log.split(REFUSED)[0].splitlines()[-1]
        priorities = thread_priorities(node.pid)
        # rclpy's and Fast DDS's threads as well as the executor's.
        assert len(priorities) >= 2
        assert priorities == [1 if granted else 0] * len(priorities)
        # Its diagnostics check the executor thread's priority: a WARN when refused, logged
        # before the one that names the pose it never got (input_timeout), which shows that
        # the checks ran.
        log = log_once_it_says(node, 'no pose on')
        assert 'no pose on' in log, log[-2000:]
        assert ('realtime_priority 1 asked, but the executor runs at SCHED_FIFO priority 0'
                in log) == refused, log[-2000:]
        assert node.stop(timeout=PATIENCE) == 0
        assert 'Traceback' not in node.log_text('stderr')


def test_ofc_loop_asks_every_node_for_the_priority_or_refuses_it_early(capsys, tmp_path):
    from ofc_nodes.tools.compose import main as compose_main
    from ofc_nodes.tools.loop import main as loop_main, node_overrides, NODES
    asked = node_overrides('realtime', 500.0, 0.0, realtime_priority=20)
    assert all(asked[node]['realtime_priority'] == 20 for node in NODES)
    # Unset by default: a node's own parameter file decides.
    assert not any('realtime_priority' in values
                   for values in node_overrides('realtime', 500.0, 0.0).values())
    assert node_overrides('realtime', 500.0, 0.0, realtime_priority=0)['observer'][
        'realtime_priority'] == 0
    # --lock-memory, the same way.
    locked = node_overrides('realtime', 500.0, 0.0, lock_memory=True)
    assert all(locked[node]['lock_memory'] is True for node in NODES)
    assert not any('lock_memory' in values
                   for values in node_overrides('realtime', 500.0, 0.0).values())
    for tool, main, extra in (('ofc-loop', loop_main, ['--out', str(tmp_path)]),
                              ('ofc-compose', compose_main, [])):
        with pytest.raises(SystemExit) as exit_info:
            main(['--scenario', 'paper-1', *extra, '--realtime-priority', '100'])
        assert exit_info.value.code == 2
        assert (f'{tool}: error: argument --realtime-priority: must be an integer from 0 to '
                "99, got '100'") in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_ofc_loop_with_a_priority_runs_its_nodes_at_it_and_its_recorder_below_them(
        tmp_path, request):
    from ofc_nodes.tools.processes import ManagedProcess
    out = tmp_path / 'run'
    domain_id = allocate_domain_id(request.node.nodeid)
    loop = ManagedProcess('ofc_loop', [
        sys.executable, '-m', 'ofc_nodes.tools.loop', '--scenario', 'paper-1', '--duration',
        '3', '--realtime-priority', '2', '--out', str(out), '--domain-id', str(domain_id),
        '--quiet'], env=ros_environment(domain_id), log_dir=tmp_path, wall_limit=280)
    loop.start()
    assert loop.wait(300) == 0, loop.log_text()[-3000:]
    logs = {path.name: path.read_text() for path in (out / 'logs').glob('*.stderr.log')}
    granted = {name: granted_says(2) in text for name, text in logs.items()}
    refused = {name: refused_says(2) in text for name, text in logs.items()}
    assert len(logs) == 4
    # Every node process logs one of the two; all the same on one machine.
    assert all(granted.values()) != all(refused.values()), logs
    recorder_refused = 'not allowed for the recorder' in loop.log_text('stderr')
    # The recorder asks for less than the nodes: refused, so are they. (Where the limit is
    # exactly 1, the nodes are refused and the recorder is not.)
    assert not recorder_refused or all(refused.values())
    summary = json.loads((out / 'summary.json').read_text())
    # One below the nodes.
    assert summary['recorder_realtime_priority'] == (0 if recorder_refused else 1)
    assert summary['versus_library_sampled']['max_abs_difference'] < 1e-9


def test_the_recorder_runs_one_below_the_nodes_and_never_ordinary():
    from ofc_nodes.tools.loop import recorder_priority
    assert [recorder_priority(n) for n in (1, 2, 50, 99)] == [1, 1, 49, 98]


def status_file(tmp_path, capabilities, locked_kib_value=0):
    path = tmp_path / 'status'
    path.write_text(f'Name:\tpython\nVmLck:\t    {locked_kib_value} kB\nCapEff:\t{capabilities}\n')
    return str(path)


class FakeLibc:

    def __init__(self, result):
        self.result, self.calls = result, []

    def mlockall(self, flags):
        self.calls.append(flags)
        return self.result


@pytest.fixture
def fake_libc(monkeypatch):
    libc = FakeLibc(0)
    monkeypatch.setattr(realtime.ctypes, 'CDLL', lambda name, use_errno: libc)
    return libc


# CapEff of root (every capability) and of a process without CAP_IPC_LOCK (bit 14).
ALL_CAPABILITIES = '000001ffffffffff'
WITHOUT_IPC_LOCK = f'{0x1ffffffffff & ~(1 << 14):016x}'


def test_a_memory_lock_that_could_fail_a_later_allocation_is_refused_unlocked(
        tmp_path, monkeypatch, fake_libc):
    monkeypatch.setattr(realtime.resource, 'getrlimit', lambda which: (8192 * 1024, 8192 * 1024))
    with pytest.raises(OSError, match='RLIMIT_MEMLOCK is 8192 KiB and the process has no '
                                      'CAP_IPC_LOCK'):
        lock_memory(status_file(tmp_path, WITHOUT_IPC_LOCK))
    assert fake_libc.calls == []  # nothing locked


@pytest.mark.parametrize('limit, capabilities', [
    (8192 * 1024, ALL_CAPABILITIES), (realtime.resource.RLIM_INFINITY, WITHOUT_IPC_LOCK)])
def test_memory_is_locked_now_and_from_now_on_where_allowed(tmp_path, monkeypatch, fake_libc,
                                                            limit, capabilities):
    monkeypatch.setattr(realtime.resource, 'getrlimit', lambda which: (limit, limit))
    assert lock_memory(status_file(tmp_path, capabilities, 204800)) == 204800
    assert fake_libc.calls == [realtime.MCL_CURRENT | realtime.MCL_FUTURE] == [3]


def test_a_refused_mlockall_raises_with_its_reason(tmp_path, monkeypatch, fake_libc):
    fake_libc.result = -1
    monkeypatch.setattr(realtime.ctypes, 'get_errno', lambda: 12)
    with pytest.raises(OSError, match='mlockall: Cannot allocate memory'):
        lock_memory(status_file(tmp_path, ALL_CAPABILITIES))


def test_the_locked_memory_is_read_from_the_status(tmp_path):
    assert locked_kib(status_file(tmp_path, ALL_CAPABILITIES, 1536)) == 1536
    assert locked_kib(str(tmp_path / 'missing')) == 0


def test_the_memory_is_locked_if_any_node_of_the_process_asks(monkeypatch):
    calls = []
    monkeypatch.setattr('ofc_nodes.spinning.lock_memory', lambda: calls.append(1) or 300 * 1024)
    nodes = [fake_node(lock=False), fake_node(), fake_node(lock=True)]
    assert use_memory_lock(nodes) is True
    assert calls == [1]
    assert nodes[0].infos == ['memory locked (mlockall MCL_CURRENT | MCL_FUTURE): 300 MiB of '
                              'this process']
    assert use_memory_lock([fake_node(lock=False), fake_node()]) is False
    assert calls == [1]


def test_a_refused_memory_lock_is_a_warning_with_the_fix(monkeypatch):
    def refuse():
        raise OSError('RLIMIT_MEMLOCK is 64 KiB and the process has no CAP_IPC_LOCK: locked, '
                      'it could not allocate past that limit')
    monkeypatch.setattr('ofc_nodes.spinning.lock_memory', refuse)
    node = fake_node(lock=True)
    assert use_memory_lock([node]) is False
    assert node.infos == []
    (warning,) = node.warnings
    assert warning.startswith('lock_memory: not allowed here (RLIMIT_MEMLOCK is 64 KiB')
    assert warning.endswith('running unlocked. It needs CAP_IPC_LOCK, or memlock unlimited for '
                            'this user (/etc/security/limits.conf: "USER - memlock unlimited"), '
                            "as ros2_control's real-time set-up needs")


def locked_of(pid):
    return locked_kib(f'/proc/{pid}/status')


LOCKED = 'memory locked (mlockall MCL_CURRENT | MCL_FUTURE):'
LOCK_REFUSED = 'lock_memory: not allowed here'


@pytest.mark.parametrize('restricted', [False, True], ids=['as-run', 'refused'])
def test_a_node_started_with_lock_memory_locks_its_process_or_warns(
        tmp_path, request, restricted):
    # Refused: no CAP_IPC_LOCK (dropped from the bounding set, which a root process needs for
    # it) and a 64 KiB RLIMIT_MEMLOCK. As run: locked, where the system allows it (CI runs as
    # root, with CAP_IPC_LOCK); skipped, saying so, where it does not.
    for tool in ('setpriv', 'prlimit'):
        assert shutil.which(tool), f'{tool} (util-linux) is needed for this test'
    if not restricted and not memory_lock_allowed():
        pytest.skip('this system does not allow a memory lock (no CAP_IPC_LOCK, memlock '
                    'limited): run as root, or with memlock unlimited, to test it granted')
    prefix = [] if not restricted else (
        ['setpriv', '--bounding-set', '-ipc_lock'] * (os.geteuid() == 0)
        + ['prlimit', '--memlock=65536', '--'])
    allowed = not restricted
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(log_dir=tmp_path, env=env, wall_limit=300) as group:
        node = start_observer(group, 'lock_memory:=true', prefix)
        log = log_once_it_says(node, LOCKED, LOCK_REFUSED)
        assert (LOCKED in log, LOCK_REFUSED in log) == (allowed, not allowed), log[-2000:]
        if allowed:
            # The whole process: far more than the libraries' code that a fault reads in.
            assert locked_of(node.pid) > 50 * 1024
        else:
            assert '[WARN] [' in log.split(LOCK_REFUSED)[0].splitlines()[-1]
            assert 'RLIMIT_MEMLOCK is 64 KiB' in log and locked_of(node.pid) == 0
        # Its diagnostics: a WARN while asked and not locked, logged before the one that names
        # the pose it never got (input_timeout), which shows that the checks ran.
        log = log_once_it_says(node, 'no pose on')
        assert 'no pose on' in log, log[-2000:]
        assert ('lock_memory asked, but no memory of this process is locked' in log) == \
            (not allowed), log[-2000:]
        assert node.stop(timeout=PATIENCE) == 0
        assert 'Traceback' not in node.log_text('stderr')


@pytest.mark.parametrize('tool', ['ofc-loop', 'ofc-compose'])
def test_lock_memory_on_the_command_line_asks_every_node(tool):
    from ofc_nodes.tools.compose import build_parser as compose_parser, node_settings
    from ofc_nodes.tools.loop import build_parser as loop_parser
    parser = loop_parser() if tool == 'ofc-loop' else compose_parser()
    extra = ['--out', 'x'] if tool == 'ofc-loop' else []
    assert parser.parse_args(['--scenario', 'paper-1', *extra, '--lock-memory']).lock_memory
    assert parser.parse_args(['--scenario', 'paper-1', *extra]).lock_memory is None
    if tool == 'ofc-compose':
        settings = node_settings(parser.parse_args(['--scenario', 'paper-1', '--lock-memory']))
        assert len(settings) == 4 and all(values['lock_memory'] for *_, values in settings)


def test_ofc_loop_with_lock_memory_locks_every_node_and_matches_the_library(tmp_path, request):
    from ofc_nodes.tools.processes import ManagedProcess
    out = tmp_path / 'run'
    domain_id = allocate_domain_id(request.node.nodeid)
    loop = ManagedProcess('ofc_loop', [
        sys.executable, '-m', 'ofc_nodes.tools.loop', '--scenario', 'paper-1', '--duration',
        '3', '--lock-memory', '--out', str(out), '--domain-id', str(domain_id), '--quiet'],
        env=ros_environment(domain_id), log_dir=tmp_path, wall_limit=280)
    loop.start()
    assert loop.wait(300) == 0, loop.log_text()[-3000:]
    logs = {path.name: path.read_text() for path in (out / 'logs').glob('*.stderr.log')}
    assert len(logs) == 4
    # Where the system allows it (CI); else each node warns and runs unlocked.
    expected = LOCKED if memory_lock_allowed() else LOCK_REFUSED
    assert all(expected in text for text in logs.values()), logs
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['versus_library_sampled']['max_abs_difference'] < 1e-9
