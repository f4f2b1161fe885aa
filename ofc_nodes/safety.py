"""
Input checks and torque shaping shared by the nodes (no rclpy here, so it is unit-testable).

Every check names what it rejected, so that the nodes can count it and report it on
``/diagnostics``.
"""

from collections import Counter
from dataclasses import dataclass
import math

from ofc_robot.baselines import saturate as clip
from ofc_robot.parameters import default

TAU = 2.0 * math.pi


def saturate(torque, limit):
    """
    Clip each wheel torque to ``[-limit, limit]`` by the library's rule.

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
    return tuple([clip(t, limit) for t in torque])


# Reasons for rejecting a pose, as counted on ``/diagnostics``.
NON_FINITE = 'non-finite pose'
FUTURE = 'pose stamped in the future'
REPEATED = 'repeated pose'
OLDER = 'pose older than the last one'
JUMP = 'pose jump'
YAW_RATE = 'yaw rate above max_yaw_rate'
# Counted when poses older than the newest accepted one show that it was a future-stamped outlier.
REPLACED = 'replaced a pose stamped ahead of the poses after it'


@dataclass(frozen=True)
class PoseLimits:
    """
    Limits of the pose checks (their parameters and defaults are in ofc_robot.parameters).

    Attributes
    ----------
    max_jump : float
        Largest plausible change of position between two poses [m]; 0 disables the check.
    confirmations : int
        Poses that must agree before a jump, or a replacement of a future-stamped pose, is
        believed.
    max_future : float
        Largest amount by which a stamp may lead the node's clock [s]; 0 disables the check.
    max_yaw_rate : float
        Largest plausible yaw rate between two poses [rad/s]; 0 disables the check.

    """

    max_jump: float = default('max_pose_jump')
    confirmations: int = default('jump_confirmations')
    max_future: float = default('max_future_stamp')
    max_yaw_rate: float = default('max_yaw_rate')


class PoseGuard:
    """
    Accept a pose only if it is finite, new, not from the future and plausible after the last.

    The checks, in order, each with its reason (the module's constants):

    - ``NON_FINITE``: NaN or Inf in the position or yaw.
    - ``FUTURE``: the stamp leads the node's clock by more than ``max_future``.
    - ``REPEATED``: the stamp of the newest accepted pose again (a frozen sensor re-sending
      its last message). Freshness comes from new stamps: a repeat changes nothing. A node in
      lockstep answers it as a resend request before asking the guard.
    - ``OLDER``: a stamp before the newest accepted pose (late, reordered).
    - ``JUMP``: the position moved more than ``max_jump`` from the newest accepted pose.
    - ``YAW_RATE``: the yaw changed faster than ``max_yaw_rate`` since the newest accepted
      pose: the change is the wrapped difference of the two yaws (in ``[-pi, pi]``, the branch
      that the nodes' unwrapping takes) over the time between the two stamps. Without it, a
      glitch of +120 degrees and then +240 degrees passes as three steps of +120 degrees, and
      the unwrapped yaw slips by 2 pi.

    A jump or a yaw-rate violation is believed once ``confirmations`` further poses agree with
    it: each newer than the one before and plausible after it (position and yaw-rate bounds
    between the two). Then the robot really is there (an impact, a relocalization) and the
    guard follows. Any plausible pose in between ends the run.

    A pose stamped ahead of the real ones, but within ``max_future``, would otherwise be
    accepted and then shut out every real pose as ``OLDER`` until the real stamps pass it.
    The guard replaces it (counted as ``REPLACED``) when all of these hold:

    - ``confirmations`` + 1 consecutive older poses agree with each other (strictly newer
      stamps, plausible one after the other, as for a jump);
    - they are newer than the pose accepted before the outlier, so time never goes back past
      a pose that nothing contradicted (nor does a replay of old poses pass);
    - the outlier is still ahead of the node's clock when they agree (read once then): a real
      measurement cannot come from the future. A pose that turns out to be behind the clock is
      believed, and the older poses stay rejected.

    The last of the agreeing poses becomes the newest accepted pose; :attr:`replaced` holds
    the stamp of the pose that it replaced, so that the node drops what it computed from it.
    Only the newest accepted pose can be replaced: two outliers in a row are not undone.

    Parameters
    ----------
    limits : PoseLimits
        The limits; :meth:`configure` changes them at run time.

    """

    def __init__(self, limits):
        self.configure(limits)
        self.clock_reading_ns = -math.inf  # the node's clock when last read [ns]
        self.last = None  # (stamp_ns, x, y, yaw) of the newest accepted pose
        self.before_last = None  # the pose accepted before it
        self.replaced = None  # stamp of the pose that the last accepted one replaced
        self.jump_run = []  # newer poses that jumped, agreeing with each other
        self.older_run = []  # older poses, agreeing with each other
        self.older_streak = 0  # poses rejected as OLDER in a row, the newest last
        self.rejected = Counter()

    def configure(self, limits):
        """Apply new limits; the accepted poses and the runs being confirmed are kept."""
        self.limits = limits
        self.max_future_ns = int(limits.max_future * 1e9)
        self.max_yaw_rate_per_ns = limits.max_yaw_rate / 1e9

    def is_newest(self, stamp_ns):
        """Return whether ``stamp_ns`` is the stamp of the newest accepted pose."""
        return self.last is not None and stamp_ns == self.last[0]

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
            Returns the node's clock [ns]. It is called only when the stamp leads the last
            reading by more than ``max_future`` (the clock does not run backwards, so a stamp
            within that bound passes whatever it reads now), and when older poses agree
            against a newest pose that may be a future-stamped outlier.

        Returns
        -------
        str or None
            The reason, also counted in ``rejected``.

        """
        reason = self._reason((stamp_ns, x, y, yaw), clock_ns)
        if reason is not None:
            self.rejected[reason] += 1
        # Only poses older than the newest since it: the pose source's clock may have gone back.
        self.older_streak = self.older_streak + 1 if reason == OLDER else 0
        return reason

    def _reason(self, pose, clock_ns):
        stamp_ns, x, y, yaw = pose
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return NON_FINITE
        if self.max_future_ns and clock_ns is not None and \
                stamp_ns - self.clock_reading_ns > self.max_future_ns:
            self.clock_reading_ns = clock_ns()
            if stamp_ns - self.clock_reading_ns > self.max_future_ns:
                return FUTURE
        last = self.last
        if last is None:
            return self._accept(pose)
        if stamp_ns == last[0]:
            return REPEATED
        if stamp_ns < last[0]:
            return self._older(pose, clock_ns)
        reason = self._implausible(last, pose)
        if reason is None or self._confirmed(self.jump_run, pose):
            return self._accept(pose)
        return reason

    def _implausible(self, earlier, pose):
        """Return why ``pose`` cannot follow ``earlier`` (a newer stamp), or ``None``."""
        max_jump = self.limits.max_jump
        if max_jump and math.hypot(pose[1] - earlier[1], pose[2] - earlier[2]) > max_jump:
            return JUMP
        if self.max_yaw_rate_per_ns and abs(math.remainder(pose[3] - earlier[3], TAU)) > \
                self.max_yaw_rate_per_ns * (pose[0] - earlier[0]):
            return YAW_RATE
        return None

    def _confirmed(self, run, pose):
        """Add ``pose`` to a run of poses that agree; return whether the run now confirms it."""
        if run and (pose[0] <= run[-1][0] or self._implausible(run[-1], pose) is not None):
            run.clear()
        run.append(pose)
        return len(run) > self.limits.confirmations

    def _accept(self, pose):
        self.before_last, self.last = self.last, pose
        self.replaced = None
        self.jump_run.clear()
        self.older_run.clear()
        return None

    def _older(self, pose, clock_ns):
        """Reject an older pose, unless it and the ones before it show the newest was wrong."""
        if self.before_last is not None and pose[0] <= self.before_last[0]:
            return OLDER
        if not self._confirmed(self.older_run, pose) or \
                not self._ahead_of_clock(self.last[0], clock_ns):
            return OLDER
        self.replaced = self.last[0]
        self.last = pose
        self.jump_run.clear()
        self.older_run.clear()
        return None

    def _ahead_of_clock(self, stamp_ns, clock_ns):
        """Return whether a stamp leads the node's clock (read only if the last reading does)."""
        if clock_ns is None or stamp_ns <= self.clock_reading_ns:
            return False
        self.clock_reading_ns = clock_ns()
        return stamp_ns > self.clock_reading_ns


class TorqueShaper:
    """
    The last stage before a torque goes out: emergency stop, safe mode, ramp, saturation.

    Parameters
    ----------
    limit : float
        Per-wheel torque limit [N m].
    ramp : float
        Time over which the torque is faded back in after a stop or a dropout [s]; 0 for none.
        The first torque of all is no resume: the zero torque held while the node starts
        (the latched stop not read yet, inputs not there yet) is not followed by a fade-in.

    """

    def __init__(self, limit, ramp):
        self.limit = limit
        self.ramp_ns = int(ramp * 1e9)
        self.emergency_stop = False
        self.held = False
        self.ramp_start_ns = None
        self.saturated = 0
        # Whether a torque of the law has gone out, or a stop was seen pressed: only then is
        # the next torque a resume, faded in.
        self.driven = False

    def hold(self):
        """Stop commanding torque (dropout or emergency stop); the next command ramps in."""
        # Before the first torque there is nothing to resume: the law starts as designed.
        self.held = self.driven
        self.ramp_start_ns = None

    def resume_next(self):
        """Make the next torque a resume, faded in, though the law has not driven here yet."""
        # A re-activation, or a controller that joins a reference already running (restarted):
        # the robot stood or coasted while the reference went on, and the error has grown.
        self.driven = True
        self.hold()

    def press(self):
        """Note the emergency stop seen pressed: its release ramps in, even before a torque."""
        self.emergency_stop = True
        self.driven = True
        self.hold()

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
            Zero during an emergency stop, and for a torque that is not finite (the next one
            is then a resume); after a stop, the torque faded in over ``ramp`` (from the
            clock's reading if it steps back); always saturated.

        """
        if self.emergency_stop:
            self.hold()
            return (0.0, 0.0)
        if not all(map(math.isfinite, torque)):
            # Clipping would make NaN the negative limit: a torque that is not a number is none.
            self.hold()
            return (0.0, 0.0)
        if self.held:
            self.held = False
            self.ramp_start_ns = now_ns
        if self.ramp_start_ns is not None:
            if now_ns < self.ramp_start_ns:
                # The clock stepped back: a negative share would reverse the torque.
                self.ramp_start_ns = now_ns
            elapsed = now_ns - self.ramp_start_ns
            if elapsed < self.ramp_ns:
                torque = tuple(elapsed / self.ramp_ns * t for t in torque)
            else:
                self.ramp_start_ns = None
        clipped = saturate(torque, self.limit)
        if clipped != tuple(torque):
            self.saturated += 1
        self.driven = True
        return clipped
