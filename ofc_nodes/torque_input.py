"""
The wheel torque that a robot applied, as the observer and the plant simulator take it in.

:class:`AppliedTorque` keeps the torques received as a piecewise-constant function of time (the
schedule of :func:`ofc_robot.sampled.torque_pieces`), so that the observer integrates each one
over the interval in which the robot applied it. Which stamped commands the robot applies is
:func:`ofc_robot.sampled_loop.stale_command`'s rule (``ofc-identify`` reads a bag by it too).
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
