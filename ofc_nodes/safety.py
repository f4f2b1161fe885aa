"""
Input checks and torque shaping shared by the nodes (no rclpy here, so it is unit-testable).

Every check names what it rejected, so that the nodes can count it and report it on
``/diagnostics``.
"""

from collections import Counter
import math


def saturate(torque, limit):
    """
    Clip each wheel torque to ``[-limit, limit]``.

    Parameters
    ----------
    torque : sequence of float
        Wheel torques [N m].
    limit : float
        Largest magnitude [N m], > 0.

    Returns
    -------
    tuple of float
        The clipped torques.

    """
    return tuple([max(-limit, min(limit, t)) for t in torque])


class PoseGuard:
    """
    Accept a pose only if it is finite, newer than the last one and not absurdly far from it.

    A jump larger than ``max_jump`` is rejected, unless the next ``confirmations`` poses agree
    with it (within ``max_jump`` of each other): then the robot really is there (an impact,
    a relocalization) and the guard follows.

    Parameters
    ----------
    max_jump : float
        Largest plausible change of position between two poses [m]; 0 disables the check.
    confirmations : int
        Poses that must agree before a jump is believed.
    max_future : float
        Largest amount by which a stamp may lead the node's clock [s]; 0 disables the check.

    """

    def __init__(self, max_jump, confirmations, max_future):
        self.max_jump = max_jump
        self.confirmations = confirmations
        self.max_future_ns = int(max_future * 1e9)
        self.clock_reading_ns = -math.inf  # the node's clock when last read [ns]
        self.last = None  # (stamp_ns, x, y)
        self.candidate = []
        self.rejected = Counter()

    def check(self, stamp_ns, x, y, yaw, clock_ns=None):
        """
        Return ``None`` if the pose is accepted, else the reason for rejecting it.

        Parameters
        ----------
        stamp_ns : int
            Stamp of the pose [ns].
        x, y, yaw : float
            The pose [m, m, rad].
        clock_ns : callable, optional
            Returns the node's clock [ns], for the check on future stamps. It is called only
            when the stamp leads the last reading by more than ``max_future``: the clock does
            not run backwards, so a stamp within that bound passes whatever it reads now.

        Returns
        -------
        str or None
            The reason, also counted in ``rejected``.

        """
        reason = self._reason(stamp_ns, x, y, yaw, clock_ns)
        if reason is None:
            self.last = (stamp_ns, x, y)
        else:
            self.rejected[reason] += 1
        return reason

    def _reason(self, stamp_ns, x, y, yaw, clock_ns):
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return 'non-finite pose'
        if self.max_future_ns and clock_ns is not None and \
                stamp_ns - self.clock_reading_ns > self.max_future_ns:
            self.clock_reading_ns = clock_ns()
            if stamp_ns - self.clock_reading_ns > self.max_future_ns:
                return 'pose stamped in the future'
        if self.last is None:
            return None
        if stamp_ns < self.last[0]:
            return 'pose older than the last one'
        if not self.max_jump or math.hypot(x - self.last[1], y - self.last[2]) <= self.max_jump:
            self.candidate = []
            return None
        if self.candidate and math.hypot(x - self.candidate[-1][0],
                                         y - self.candidate[-1][1]) > self.max_jump:
            self.candidate = []
        self.candidate.append((x, y))
        if len(self.candidate) > self.confirmations:
            self.candidate = []
            return None
        return 'pose jump'


class TorqueShaper:
    """
    The last stage before a torque goes out: emergency stop, safe mode, ramp, saturation.

    Parameters
    ----------
    limit : float
        Per-wheel torque limit [N m].
    ramp : float
        Time over which the torque is faded back in after a stop or a dropout [s]; 0 for none.

    """

    def __init__(self, limit, ramp):
        self.limit = limit
        self.ramp_ns = int(ramp * 1e9)
        self.emergency_stop = False
        self.held = False
        self.ramp_start_ns = None
        self.saturated = 0

    def hold(self):
        """Stop commanding torque (dropout or emergency stop); the next command ramps in."""
        self.held = True
        self.ramp_start_ns = None

    def shape(self, torque, now_ns):
        """
        Return the torque to publish.

        Parameters
        ----------
        torque : sequence of float
            The law's torque [N m].
        now_ns : int
            Current time [ns].

        Returns
        -------
        tuple of float
            Zero during an emergency stop; after a stop, the torque faded in over ``ramp``;
            always saturated.

        """
        if self.emergency_stop:
            self.hold()
            return (0.0, 0.0)
        if self.held:
            self.held = False
            self.ramp_start_ns = now_ns
        if self.ramp_start_ns is not None:
            elapsed = now_ns - self.ramp_start_ns
            if elapsed < self.ramp_ns:
                torque = tuple(elapsed / self.ramp_ns * t for t in torque)
            else:
                self.ramp_start_ns = None
        clipped = saturate(torque, self.limit)
        if clipped != tuple(torque):
            self.saturated += 1
        return clipped
