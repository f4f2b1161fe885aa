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

No rclpy here. Linux only; it needs ``CAP_SYS_NICE`` or an ``rtprio`` limit for the user
(``/etc/security/limits.conf``), as ros2_control's real-time set-up does.
"""

import argparse
import os
import platform

# The threads of this process, one folder per thread id (Linux).
TASK_FOLDER = '/proc/self/task'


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
