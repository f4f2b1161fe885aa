"""
Real-time scheduling of a node process: SCHED_FIFO for its threads, as ros2_control does it.

ros2_control's ``ros2_control_node`` runs its update loop's thread at ``SCHED_FIFO``
priority (``thread_priority``, 50 by default) where the system allows it, and warns where it
does not. The ``realtime_priority`` parameter does the same for the suite's processes
(:func:`ofc_nodes.spinning.spin_nodes` calls :func:`set_fifo_priority` before it spins), with
one difference, on purpose: every thread of the process gets the policy, the executor's and
the middleware's (Fast DDS receives in threads of its own), because in rclpy the loop is the
executor's callbacks on messages that those threads take in, and a message waiting for an
ordinary thread is late however high the executor's priority. Under ``SCHED_FIFO`` a woken
thread runs before every ordinary one, and one of equal priority waits until the running one
blocks (BENCHMARKS.md, "Real-time priority", measures what it changes).

Memory locking (:func:`lock_memory`, the ``lock_memory`` parameter) is ros2_control's
``lock_memory`` as well: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so that no page of the process
is paged out or first touched, with a page fault, in the loop.

No rclpy here. Linux only; the priority needs ``CAP_SYS_NICE`` or an ``rtprio`` limit for the
user (``/etc/security/limits.conf``), the lock ``CAP_IPC_LOCK`` or ``memlock unlimited``, as
ros2_control's real-time set-up does.
"""

import argparse
import ctypes
import os
import platform
import resource

# The threads of this process, one folder per thread id (Linux).
TASK_FOLDER = '/proc/self/task'
STATUS_FILE = '/proc/self/status'
# mlockall(2) flags (Linux) and the capability that lifts RLIMIT_MEMLOCK (capability.h).
MCL_CURRENT, MCL_FUTURE = 1, 2
CAP_IPC_LOCK = 14


def set_fifo_priority(priority, task_folder=TASK_FOLDER, reset_on_fork=False):
    """
    Put every thread of this process under ``SCHED_FIFO`` at ``priority``.

    Threads started later inherit the policy from the thread that starts them, and so do
    child processes unless ``reset_on_fork``.

    Parameters
    ----------
    priority : int
        The ``SCHED_FIFO`` priority, 1 (lowest) to 99.
    task_folder : str
        Where the process's thread ids are listed (``/proc/self/task``).
    reset_on_fork : bool
        Whether threads and processes started from now on begin on the ordinary scheduler
        (``SCHED_RESET_ON_FORK``): for a tool whose children choose their own priority.

    Returns
    -------
    int
        The number of threads set.

    Raises
    ------
    ValueError
        If ``priority`` is not an integer from 1 to 99.
    OSError
        If the system does not allow it (no ``CAP_SYS_NICE`` or ``rtprio`` limit) or has no
        ``SCHED_FIFO``; the threads then keep their policy.

    """
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValueError(f'SCHED_FIFO priority must be an integer from 1 to 99, got {priority!r}')
    if not hasattr(os, 'sched_setscheduler') or not os.path.isdir(task_folder):
        raise OSError(f'no SCHED_FIFO on this system ({platform.system()})')
    policy = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if reset_on_fork else 0)
    done = {}
    try:
        # Again until a pass finds no new thread: one started during a pass, by a thread
        # not yet set, would keep the ordinary policy.
        while True:
            new = [int(name) for name in os.listdir(task_folder) if int(name) not in done]
            if not new:
                break
            for thread_id in sorted(new):
                try:
                    before = (os.sched_getscheduler(thread_id), os.sched_getparam(thread_id))
                    os.sched_setscheduler(thread_id, policy, os.sched_param(priority))
                except ProcessLookupError:
                    before = None  # a thread that ended meanwhile
                done[thread_id] = before
    except OSError:
        # All or none: a process half real time would wait on its ordinary threads.
        for thread_id, before in done.items():
            try:
                if before is not None:
                    os.sched_setscheduler(thread_id, *before)
            except ProcessLookupError:
                pass
        raise
    return sum(before is not None for before in done.values())


def priority_argument(text):
    """Return a command line's SCHED_FIFO priority, 0 (none) to 99 (an argparse ``type``)."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f'must be an integer from 0 to 99, got {text!r}')
    return value


def fifo_priority(thread_id=0):
    """Return the ``SCHED_FIFO`` priority of a thread (this one by default); 0 if not FIFO."""
    if not hasattr(os, 'sched_getscheduler'):
        return 0  # no such scheduling (macOS, Windows): set_fifo_priority refuses there
    # Without the reset-on-fork flag, which Linux returns with the policy.
    policy = os.sched_getscheduler(thread_id) & ~getattr(os, 'SCHED_RESET_ON_FORK', 0)
    if policy != os.SCHED_FIFO:
        return 0
    return os.sched_getparam(thread_id).sched_priority


def _status_field(name, status_file=STATUS_FILE):
    """Return a field of /proc/self/status (``VmLck``, ``CapEff``) as text, None if absent."""
    try:
        with open(status_file) as status:
            for line in status:
                key, _, value = line.partition(':')
                if key == name:
                    return value.strip()
    except OSError:
        pass
    return None


def locked_kib(status_file=STATUS_FILE):
    """Return how much of this process's memory is locked (``VmLck``) [KiB]; 0 if unknown."""
    value = _status_field('VmLck', status_file)
    return int(value.split()[0]) if value else 0


def memory_lock_allowed(status_file=STATUS_FILE):
    """
    Return whether this process may lock all its memory for good: no later allocation fails.

    That is with ``CAP_IPC_LOCK`` (``CapEff``), or with ``RLIMIT_MEMLOCK`` unlimited.
    """
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    capabilities = _status_field('CapEff', status_file)
    return soft == resource.RLIM_INFINITY or bool(
        capabilities is not None and (int(capabilities, 16) >> CAP_IPC_LOCK) & 1)


def lock_memory(status_file=STATUS_FILE):
    """
    Lock every page of this process in memory, now and from now on, as ros2_control does.

    ``mlockall(MCL_CURRENT | MCL_FUTURE)``: what is mapped now is read in and stays, and so
    does what is mapped later, when it is mapped.

    Returns
    -------
    int
        The memory locked [KiB] (``VmLck``).

    Raises
    ------
    OSError
        If the system has no ``mlockall``, refuses it, or the lock would make a later
        allocation fail: without ``CAP_IPC_LOCK`` the locked memory may not grow past
        ``RLIMIT_MEMLOCK``, and with ``MCL_FUTURE`` an allocation past it fails (a Python
        ``MemoryError`` in the loop, long after the start). So a limit other than unlimited
        is refused before locking anything.

    """
    if platform.system() != 'Linux':
        raise OSError(f'no mlockall here ({platform.system()})')
    if not memory_lock_allowed(status_file):
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        raise OSError(f'RLIMIT_MEMLOCK is {soft // 1024} KiB and the process has no '
                      'CAP_IPC_LOCK: locked, it could not allocate past that limit')
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        error = ctypes.get_errno()
        raise OSError(error, f'mlockall: {os.strerror(error)}')
    return locked_kib(status_file)
