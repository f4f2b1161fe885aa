"""
The sampled loop's bookkeeping, written once for the simulator, the nodes and the recorder.

``ofc-sim --mode sampled`` (:func:`ofc_robot.simulation.simulate_sampled`), the controller
and plant simulator nodes and ``ofc-loop``'s recorder run these classes, so that they take the
same steps. :class:`PoseDelayLine` delays the poses between their sampling and their arrival
(pose latency and jitter). :class:`SampledLaw` keeps what :func:`ofc_robot.sampled.held_torque`
needs between two control periods (the two newest poses used, continuous yaw; the observer
state at the newest one; the torques sent, each with the time at which it starts to act, pruned
to those that may still matter) and the rule of when the held torque starts. Stamps are
absolute [ns]; the law's time is the reference's, ``(stamp - reference start) / 1e9``
(``simulate_sampled``'s reference starts at 0). :func:`stale_command` is the robot's rule for
which stamped commands it applies (the plant simulator's, and ``ofc-identify``'s reading of a
bag of commands). No ROS here: test/test_sampled_loop.py tests the classes.
"""

import bisect
import math

import numpy as np
from ofc_robot.sampled import held_torque


class SampledLaw:
    """
    The histories of the sampled-data law, and the torque it holds next.

    Parameters
    ----------
    observer : PassiveObserver
        The observer's model and gains (those of the observer node).
    gains : ControllerGains
        The law's gains.
    scheme : str
        One of ``ofc_robot.sampled.SAMPLING_SCHEMES``.
    step_ns : int
        Control period [ns].
    compensation : bool
        Predict from the pose's stamp to the time the torque acts; otherwise the newest pose
        counts as taken when the torque starts to act.
    delay_ns : int
        Computation delay: a torque computed at ``now`` acts from ``now + delay_ns`` [ns].
    horizon_limit_ns : int, optional
        Longest prediction from a pose's stamp [ns]; unbounded by default. A pose older than
        that by the node's clock is predicted only that far (a clock offset must not turn
        into an open-loop prediction of any length).
    extension : AdaptiveExtension, optional
        The adaptation extension (:mod:`ofc_robot.adaptation`), None for the paper's law;
        with it, the law runs on ``theta`` (set it with each pose).

    """

    def __init__(self, observer, gains, scheme, step_ns, compensation, delay_ns,
                 horizon_limit_ns=None, extension=None):
        self.observer = observer
        self.gains = gains
        self.scheme = scheme
        self.step_ns = step_ns
        self.compensation = compensation
        self.delay_ns = delay_ns
        self.horizon_limit_ns = horizon_limit_ns
        self.capped = 0  # predictions cut to the horizon limit
        self.poses = []  # the newest two (stamp_ns, eta) used
        self.x_hat = None
        self.torques = []  # (start_ns, tau) of the torques sent that may still matter
        self.extension = extension
        self.theta = extension.initial_estimate() if extension is not None else None

    @property
    def newest_stamp(self):
        """Stamp of the newest pose used [ns], or ``None``."""
        return self.poses[-1][0] if self.poses else None

    def use_pose(self, stamp_ns, eta, x_hat):
        """Take a pose newer than the last one, with the observer state at its stamp."""
        self.poses = self.poses[-1:] + [(stamp_ns, tuple(eta))]
        self.x_hat = tuple(x_hat)
        # The prediction needs the torques from the newest stamp on, and the one acting then;
        # the midpoint scheme the two before (as simulate_sampled keeps them).
        while len(self.torques) > 3 and self.torques[3][0] <= stamp_ns:
            self.torques.pop(0)

    def drop_after(self, stamp_ns):
        """Forget the poses from ``stamp_ns`` on (a future-stamped outlier was replaced)."""
        self.poses = [pose for pose in self.poses if pose[0] < stamp_ns]
        if not self.poses:
            self.x_hat = None

    def acting_time(self, now_ns):
        """Return when a torque computed at ``now_ns`` starts to act [ns]."""
        return now_ns + self.delay_ns

    def needed_times(self, stamp_ns, now_ns):
        """
        Return the first and last times [ns] at which the law may read the reference.

        ``stamp_ns`` is the newest pose's, ``now_ns`` when the torque is computed.
        """
        return stamp_ns, self.start_time(stamp_ns, now_ns) + self.step_ns // 2

    def start_time(self, stamp_ns, now_ns):
        """Return the time [ns] from which the law holds the torque of a pose at ``stamp_ns``."""
        if not self.compensation:
            return stamp_ns
        start = self.acting_time(now_ns)
        if self.horizon_limit_ns is not None:
            return min(start, stamp_ns + self.horizon_limit_ns)
        return start

    def compute(self, now_ns, origin_ns, reference):
        """
        Return the :class:`~ofc_robot.sampled.HeldTorque` for a torque computed at ``now_ns``.

        Parameters
        ----------
        now_ns : int
            When the torque is computed [ns], not before the newest pose's stamp.
        origin_ns : int
            Stamp of the reference's t = 0 [ns].
        reference : callable
            ``reference(t) -> ReferenceSample`` at the reference's time ``t`` [s].

        """
        start = self.start_time(self.newest_stamp, now_ns)
        if start < self.acting_time(now_ns) and self.compensation:
            self.capped += 1
        if self.extension is not None:
            return self.extension.held_torque(self.theta, start, self.step_ns, self.poses,
                                              self.x_hat, self.torques, reference, self.gains,
                                              self.scheme, time_origin_ns=origin_ns)
        return held_torque(start, self.step_ns, self.poses, self.x_hat, self.torques, reference,
                           self.gains, self.observer, self.scheme, time_origin_ns=origin_ns)

    def sent(self, start_ns, torque):
        """Note a torque sent, acting from ``start_ns`` [ns]."""
        if self.torques and start_ns <= self.torques[-1][0]:
            self.torques = [item for item in self.torques if item[0] < start_ns]
        self.torques.append((start_ns, tuple(torque)))


class PoseDelayLine:
    """
    Poses between their sampling and their arrival.

    A pose sampled at ``t`` (its stamp) arrives at ``t + latency + jitter``, each rounded to
    the nanosecond, the jitter uniform in ``[0, jitter]`` from one generator seeded once, one
    draw per pose while the jitter is positive. Poses may then arrive out of order.

    Parameters
    ----------
    seed : int or None
        Seed of the jitter's generator (``numpy.random.default_rng``).

    Attributes
    ----------
    newest : (int, tuple of float) or None
        ``(stamp_ns, pose)`` of the newest stamp that has arrived, ``None`` before the first.

    """

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.in_flight = []  # (due_ns, stamp_ns, pose), sorted by due time
        self.newest = None  # (stamp_ns, pose) of the newest stamp published

    def add(self, stamp_ns, pose, latency, jitter):
        """Take a pose sampled at ``stamp_ns``, with the latency and jitter [s] of now."""
        due = stamp_ns + arrival_delays_ns(latency, jitter, self.rng)
        bisect.insort(self.in_flight, (due, stamp_ns, tuple(pose)))

    def due(self, now_ns):
        """Return ``(stamp_ns, pose)`` of the poses due by ``now_ns``, in the order they come."""
        cut = bisect.bisect_right(self.in_flight, (now_ns, math.inf))
        arrived = [item[1:] for item in self.in_flight[:cut]]
        del self.in_flight[:cut]
        for item in arrived:
            if self.newest is None or item[0] > self.newest[0]:
                self.newest = item
        return arrived


def arrival_delays_ns(latency, jitter, rng, count=None):
    """
    Return the delay from a pose's stamp to its arrival: the latency plus a jitter draw [ns].

    Each part is rounded to the nanosecond (half to even); the jitter is uniform in
    ``[0, jitter]``, one draw of ``rng`` per pose while it is positive, none otherwise.

    Parameters
    ----------
    latency, jitter : float
        ``pose_latency`` and ``pose_latency_jitter`` [s], >= 0.
    rng : numpy.random.Generator
        The jitter's generator.
    count : int, optional
        ``None`` for one pose (an ``int``); else the delays of ``count`` poses in a row (an
        int64 array), the same values as ``count`` calls one by one: a generator draws the
        same stream either way (the batch simulator draws a run's whole line at once).

    Returns
    -------
    int or numpy.ndarray
        The delay(s) [ns].

    """
    latency_ns = int(round(latency * 1e9))
    if jitter <= 0.0:
        return latency_ns if count is None else np.full(count, latency_ns, dtype=np.int64)
    extra = rng.uniform(0.0, jitter, count)
    if count is None:
        return latency_ns + int(round(extra * 1e9))
    return latency_ns + np.rint(extra * 1e9).astype(np.int64)


def newest_pose_stamps(period_stamps, latency, jitter, seed):
    """
    Return the stamp of the newest pose published by each period of a lockstep plant.

    Parameters
    ----------
    period_stamps : sequence of int
        The periods' times, every period from the first [ns].
    latency, jitter : float
        The plant's ``pose_latency`` and ``pose_latency_jitter`` [s].
    seed : int
        Its ``latency_seed``.

    Returns
    -------
    list of int or None
        One stamp per period [ns]; ``None`` before the first pose arrives.

    """
    line = PoseDelayLine(seed)
    newest = []
    for stamp in period_stamps:
        line.add(stamp, (), latency, jitter)
        line.due(stamp)
        newest.append(line.newest[0] if line.newest else None)
    return newest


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
