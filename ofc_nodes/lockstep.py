"""
The controller node's protocol: when a pose and an estimate make a torque, what a resend gets.

No rclpy here (as :mod:`ofc_nodes.safety`), so that every rule is unit-testable. Stamps and clock
readings are plain integers [ns]; poses, estimates and the answer to a resend are whatever the
node passes in, returned untouched. :class:`ControllerProtocol` keeps the state and returns what
the node must do, in order, as a list of actions:

- :class:`UsePose`: make this pose and estimate the newest that the law uses;
- :class:`Compute`: compute the torque of the period at ``now_ns`` and send it (then the node
  gives the messages sent to :meth:`ControllerProtocol.remember`: the answer to a resend);
- :class:`Resend`: publish the messages already sent for that stamp again;
- :class:`NoReference`: no reference for this pose (real time only): zero torque;
- :class:`Forget`: the reference points older than this pose's needs can go;
- :class:`Reject`: count an input as rejected, for this reason.

The rules (docs/interfaces.md, "Clock modes"):

- A torque comes from a pose and an estimate with the same stamp, the pairs in stamp order; a
  pair not newer than the last pose used is forgotten.
- Lockstep: the period's time is the pose's stamp, or with ``use_sim_time`` the simulated clock
  if it is later (with pose latency the plant publishes ``/clock`` before the pose). A period
  computes once: until a clock later than the last computation arrives, the pair waits.
- Lockstep waits for the reference to cover every time the law may read. Real time does not
  wait: before the first torque the reference has not started (zero torque, no ramp after it);
  later it is a dropout (zero torque, the resume ramp after it).
- Lockstep: a repeat of the newest pose or estimate asks for the torque of its stamp again; a
  repeated pose whose period's clock has moved on since the last torque (pose latency: the plant
  started a new period with no newer pose) computes again for that period. Real time: a
  repeated estimate is rejected (a frozen sender), a repeated pose is the pose guard's.
- A pose that went back in time (the guard replaced a future-stamped outlier, or the sensor
  restarted) drops every pose, estimate and answer newer than it.
"""

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class UsePose:
    """Make the pose and estimate stamped ``stamp_ns`` [ns] the newest that the law uses."""

    stamp_ns: int
    pose: Any
    estimate: Any


@dataclass(frozen=True)
class Compute:
    """
    Compute the torque of the period at ``now_ns`` [ns] from the pose used at ``stamp_ns``.

    The node sends it and gives the messages sent to :meth:`ControllerProtocol.remember`.
    """

    stamp_ns: int
    now_ns: int


@dataclass(frozen=True)
class Resend:
    """Publish again the messages sent for the newest pose used (as given to ``remember``)."""

    answer: Any


@dataclass(frozen=True)
class NoReference:
    """
    Real time: no reference for the pose stamped ``stamp_ns`` [ns]: zero torque.

    ``started`` is false before the first torque (the reference has not started: zero torque,
    and no ramp after it), true after it (a dropout, as a stale pose).
    """

    stamp_ns: int
    started: bool


@dataclass(frozen=True)
class Forget:
    """The poses up to ``stamp_ns`` [ns] are done with: drop the reference they needed."""

    stamp_ns: int


@dataclass(frozen=True)
class Reject:
    """An input rejected, for ``reason``."""

    reason: str


class ControllerProtocol:
    """
    The controller's bookkeeping between the inputs and the torques.

    Parameters
    ----------
    lockstep : bool
        ``clock_mode: lockstep``; otherwise real time.

    Attributes
    ----------
    poses, estimates : dict
        The poses and estimates waiting for their pair, by stamp [ns].
    last_stamp : int or None
        Stamp of the newest pose used [ns].
    last_compute_ns : int or None
        Time of the period for which the newest torque was computed [ns].
    newest_estimate : int or None
        Stamp of the newest estimate received [ns].
    answer : object or None
        The messages sent for ``last_stamp``: the answer to a resend.

    """

    def __init__(self, lockstep):
        self.lockstep = lockstep
        self.poses = {}
        self.estimates = {}
        self.last_stamp = None
        self.last_compute_ns = None
        self.newest_estimate = None
        self.answer = None

    def repeats_estimate(self, stamp_ns):
        """Return whether an estimate stamped ``stamp_ns`` repeats the newest one."""
        return stamp_ns == self.newest_estimate

    def add_estimate(self, stamp_ns, estimate):
        """
        Keep an estimate (not a repeat) until its pose arrives; an older one is kept too.

        Returns
        -------
        bool
            Whether it is the newest estimate so far (what makes the estimates fresh).

        """
        self.estimates[stamp_ns] = estimate
        if self.newest_estimate is None or stamp_ns > self.newest_estimate:
            self.newest_estimate = stamp_ns
            return True
        return False

    def add_pose(self, stamp_ns, pose):
        """Keep a pose accepted by the pose guard until its estimate arrives."""
        self.poses[stamp_ns] = pose

    def has_pairs(self):
        """Return whether a pose and an estimate of one stamp wait: else :meth:`ready` is []."""
        return not self.poses.keys().isdisjoint(self.estimates)

    def remember(self, answer):
        """Note the messages sent for the newest pose used: what a resend gets."""
        self.answer = answer

    def period_time(self, stamp_ns, clock_ns, simulated):
        """
        Return the time of the period of a pose stamped ``stamp_ns`` [ns], or ``None``.

        Lockstep: the stamp, or the simulated clock ``clock_ns`` if later; without
        ``simulated`` (no ``use_sim_time``) the clock is not the plant's and only the stamp
        counts. ``None`` while that time is not past the last computation's: the period's
        clock has not arrived yet. Real time: the later of the clock and the stamp.
        """
        if not self.lockstep:
            return max(clock_ns, stamp_ns)
        now = max(clock_ns, stamp_ns) if simulated else stamp_ns
        if self.last_compute_ns is not None and now <= self.last_compute_ns:
            return None
        return now

    def answer_repeat(self, stamp_ns, pose, clock_ns, simulated, covers):
        """
        Return the actions for a repeat of the newest pose (``pose``) or estimate.

        Lockstep: with pose latency (the last torque was computed after its pose's stamp), a
        repeated pose when the period's clock has moved on since the last torque means that
        the plant started a new period with no newer pose: the torque is computed again for
        it, if ``covers(stamp_ns, now_ns)`` (the reference covers what the law reads, the
        peers are there). Only the pose says so: a clock alone may come before the period's
        new pose, and an estimate repeated for the previous period after it. Otherwise the
        plant lost the torque: the same one goes out again. A repeat of anything but the
        newest pose used gets nothing. Real time: a repeated estimate is rejected.
        """
        if not self.lockstep:
            return [] if pose else [Reject('repeated estimate')]
        if stamp_ns != self.last_stamp:
            return []
        behind = self.last_compute_ns is not None and self.last_compute_ns > stamp_ns
        now = self.period_time(stamp_ns, clock_ns, simulated) if pose and behind else None
        if now is not None:
            if not covers(stamp_ns, now):
                return []
            self.last_compute_ns = now
            return [Compute(stamp_ns, now)]
        return [Resend(self.answer)] if self.answer is not None else []

    def drop_after(self, stamp_ns, newest_used):
        """
        Forget what came after a pose that went back in time to ``stamp_ns`` [ns].

        ``newest_used`` is the stamp of the newest pose that the law still holds once it has
        dropped those from ``stamp_ns`` on (``SampledLaw.newest_stamp``), or ``None``. The
        torque sent for a dropped pose answers no resend; poses from ``stamp_ns`` on are
        computed. The time of the last computation stays: in lockstep a pose that replaced a
        computed outlier waits for a period after the outlier's (the lockstep plant, too,
        takes no torque older than one it has).
        """
        for buffer in (self.poses, self.estimates):
            for newer in [s for s in buffer if s > stamp_ns]:
                del buffer[newer]
        if self.newest_estimate is not None:
            self.newest_estimate = min(self.newest_estimate, stamp_ns - 1)
        if self.last_stamp is not None and self.last_stamp >= stamp_ns:
            self.last_stamp = newest_used
            self.answer = None

    def ready(self, clock_ns, simulated, covers):
        """
        Return the actions for the complete pose/estimate pairs, in stamp order.

        Parameters
        ----------
        clock_ns : int
            The node's clock [ns].
        simulated : bool
            Whether that clock is the plant's simulated time (``use_sim_time``).
        covers : callable
            ``covers(stamp_ns, now_ns) -> bool``: whether the reference has points for every
            time the law may read for a pose at ``stamp_ns`` computed at ``now_ns``.

        """
        actions = []
        for stamp in sorted(set(self.poses) & set(self.estimates)):
            if self.last_stamp is not None and stamp <= self.last_stamp:
                actions.append(self._forget(stamp))
                continue
            now = self.period_time(stamp, clock_ns, simulated)
            if now is None:
                break  # this period's clock has not arrived yet
            if not covers(stamp, now):
                if self.lockstep:
                    break
                actions.append(NoReference(stamp, self.last_stamp is not None))
                actions.append(self._forget(stamp))
                continue
            actions.append(UsePose(stamp, self.poses[stamp], self.estimates[stamp]))
            self.last_stamp = stamp
            self.last_compute_ns = now
            actions.append(Compute(stamp, now))
            actions.append(self._forget(stamp))
        return actions

    def _forget(self, stamp_ns):
        for buffer in (self.poses, self.estimates):
            for old in [s for s in buffer if s <= stamp_ns]:
                del buffer[old]
        return Forget(stamp_ns)
