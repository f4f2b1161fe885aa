"""
The wheel torque that a robot applied, as the observer and the plant simulator take it in.

:class:`AppliedTorque` keeps the torques received as a piecewise-constant function of time (the
schedule of :func:`ofc_robot.sampled.torque_pieces`), so that the observer integrates each one
over the interval in which the robot applied it.
:func:`stale_command` is the plant's rule for commands that a link released late.
"""

import bisect


class AppliedTorque:
    """
    Wheel torques as a piecewise-constant function of time.

    Each torque holds from its start until the next one starts. A torque starts at its stamp,
    or at the start of the torque before it if that is later: a robot applies commands in the
    order they arrive, so a torque computed from an older pose (stamped with that pose) that
    arrives after a zero of the controller's watchdog (stamped with the controller's clock)
    replaces the zero from then on; it does not go back in time. Before the first torque the
    robot applies zero.
    """

    def __init__(self):
        # (start_ns, torque), starts increasing: the schedule that
        # ofc_robot.sampled.torque_pieces and advance_observer take.
        self.schedule = []
        self.newest_stamp = None

    def add(self, stamp_ns, torque):
        """Note a torque, with the stamp it carries [ns]."""
        last = self.schedule[-1][0] if self.schedule else None
        start = stamp_ns if last is None else max(stamp_ns, last)
        if start == last:
            self.schedule[-1] = (start, tuple(torque))
        else:
            self.schedule.append((start, tuple(torque)))
        if self.newest_stamp is None or stamp_ns > self.newest_stamp:
            self.newest_stamp = stamp_ns

    def forget_before(self, stamp_ns):
        """Drop the torques that no interval starting at or after ``stamp_ns`` needs."""
        keep = max(bisect.bisect_right(self.schedule, stamp_ns, key=lambda item: item[0]) - 1, 0)
        del self.schedule[:keep]


def stale_command(stamp_ns, torque, newest_applied_ns, clock_ns, max_age_ns):
    """
    Return why a stamped torque command must not be applied, or ``None`` to apply it.

    A computed torque carries the stamp of the pose it was computed from: the robot's clock.
    One that is not newer than the newest one applied (a repeat, or released out of order), or
    computed from a pose older than ``max_age_ns`` (held back by a link and released late), is
    stale. A zero torque is always applied and does not count as the newest: zero is always
    safe, and the zeros of the controller's watchdog and emergency stop are stamped with the
    controller's clock, which need not be the robot's.

    Parameters
    ----------
    stamp_ns : int
        Stamp of the command [ns].
    torque : sequence of float
        The command [N m].
    newest_applied_ns : int or None
        Stamp of the newest non-zero command applied [ns], ``None`` before the first.
    clock_ns : int
        The robot's clock [ns].
    max_age_ns : int
        Largest age of the pose a command was computed from [ns] (0: no limit).

    Returns
    -------
    str or None
        The reason to drop it, or ``None``.

    """
    if all(value == 0.0 for value in torque):
        return None
    if newest_applied_ns is not None and stamp_ns <= newest_applied_ns:
        return 'torque not newer than the newest applied: dropped'
    if max_age_ns and clock_ns - stamp_ns > max_age_ns:
        return 'torque computed from a pose older than command_timeout: dropped'
    return None
