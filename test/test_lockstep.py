"""Unit tests of the controller's protocol (ofc_nodes.lockstep), without ROS."""

from ofc_nodes.lockstep import (Compute, ControllerProtocol, Forget, NoReference, Reject,
                                Resend, UsePose)

PERIOD = 10_000_000  # [ns]


def always(stamp, now):
    return True


def never(stamp, now):
    return False


def pose(k):
    """Return a pose that names its period, so that a test sees which one was used."""
    return (0.1 * k, 0.0, 0.0)


def estimate(k):
    return ((0.1 * k, 0.0, 0.0), 0.5, 0.0)


def feed(protocol, k, clock_ns=None, simulated=False, covers=always):
    """Give the pose and estimate of period ``k``; return the actions of the pairs ready."""
    stamp = k * PERIOD
    protocol.add_pose(stamp, pose(k))
    protocol.add_estimate(stamp, estimate(k))
    return protocol.ready(stamp if clock_ns is None else clock_ns, simulated, covers)


def computed(k, now_ns=None):
    """Return the actions of a pair of period ``k`` that makes a torque."""
    stamp = k * PERIOD
    return [UsePose(stamp, pose(k), estimate(k)), Compute(stamp, stamp if now_ns is None
                                                          else now_ns), Forget(stamp)]


def test_a_pose_and_its_estimate_make_one_torque_in_stamp_order():
    protocol = ControllerProtocol(lockstep=True)
    protocol.add_pose(0, pose(0))
    assert protocol.ready(0, False, always) == []  # no estimate yet
    protocol.add_estimate(0, estimate(0))
    assert protocol.ready(0, False, always) == computed(0)
    assert protocol.last_stamp == 0 and protocol.last_compute_ns == 0
    assert protocol.poses == {} and protocol.estimates == {}
    assert protocol.ready(0, False, always) == []  # once only


def test_pairs_wait_only_once_a_pose_and_its_estimate_are_in():
    protocol = ControllerProtocol(lockstep=True)
    assert not protocol.has_pairs()
    protocol.add_pose(PERIOD, pose(1))
    protocol.add_estimate(2 * PERIOD, estimate(2))
    assert not protocol.has_pairs()
    assert protocol.ready(0, False, always) == []
    protocol.add_estimate(PERIOD, estimate(1))
    assert protocol.has_pairs()
    assert any(isinstance(action, Compute) for action in protocol.ready(0, False, always))
    assert not protocol.has_pairs()  # used, and forgotten


def test_an_out_of_order_estimate_pairs_with_its_pose():
    protocol = ControllerProtocol(lockstep=True)
    protocol.add_pose(0, pose(0))
    assert protocol.add_estimate(PERIOD, estimate(1)) is True
    assert protocol.ready(PERIOD, False, always) == []  # period 1 has no pose yet
    # Period 0's estimate comes after period 1's: older, kept, and not a repeat.
    assert not protocol.repeats_estimate(0)
    assert protocol.add_estimate(0, estimate(0)) is False
    assert protocol.ready(PERIOD, False, always) == computed(0)
    protocol.add_pose(PERIOD, pose(1))
    assert protocol.ready(PERIOD, False, always) == computed(1)


def test_a_newer_pair_does_not_wait_for_an_older_one():
    protocol = ControllerProtocol(lockstep=False)
    protocol.add_pose(0, pose(0))
    assert feed(protocol, 1) == computed(1)
    assert protocol.poses == {}  # period 0's pose went with period 1's torque
    # Period 0's pair completes after period 1 made its torque: no torque goes back in time.
    protocol.add_pose(0, pose(0))
    protocol.add_estimate(0, estimate(0))
    assert protocol.ready(PERIOD, False, always) == [Forget(0)]
    assert protocol.poses == {} and protocol.estimates == {}


def test_a_resent_pose_gets_the_torque_already_sent_for_its_stamp():
    protocol = ControllerProtocol(lockstep=True)
    assert protocol.answer_repeat(0, True, 0, False, always) == []  # nothing sent yet
    feed(protocol, 0)
    assert protocol.answer_repeat(0, True, 0, False, always) == []  # nothing remembered yet
    protocol.remember('torque of 0')
    feed(protocol, 1)
    protocol.remember('torque of 1')
    assert protocol.answer_repeat(PERIOD, True, PERIOD, True, always) == [Resend('torque of 1')]
    assert protocol.repeats_estimate(PERIOD)
    assert protocol.answer_repeat(PERIOD, False, PERIOD, True, always) == \
        [Resend('torque of 1')]
    # Only the newest pose used is answered: an older repeat asks for nothing.
    assert protocol.answer_repeat(0, True, PERIOD, True, always) == []
    assert protocol.last_compute_ns == PERIOD  # answering computed nothing


def test_lockstep_takes_the_simulated_clock_when_it_is_later_than_the_stamp():
    protocol = ControllerProtocol(lockstep=True)
    late = 3 * PERIOD  # pose latency: the pose of period 0 arrives in period 3
    assert feed(protocol, 0, clock_ns=late, simulated=True) == computed(0, late)
    assert protocol.last_compute_ns == late
    # Without use_sim_time the node's clock is not the plant's: only the stamp counts.
    other = ControllerProtocol(lockstep=True)
    assert feed(other, 0, clock_ns=late, simulated=False) == computed(0)


def test_lockstep_waits_for_the_clock_of_a_new_period():
    protocol = ControllerProtocol(lockstep=True)
    assert feed(protocol, 0, clock_ns=3 * PERIOD, simulated=True) == computed(0, 3 * PERIOD)
    # Period 4's /clock has not arrived: the newer pose of period 1 waits for it.
    assert feed(protocol, 1, clock_ns=3 * PERIOD, simulated=True) == []
    assert PERIOD in protocol.poses and PERIOD in protocol.estimates
    assert protocol.ready(4 * PERIOD, True, always) == computed(1, 4 * PERIOD)


def test_real_time_computes_at_the_later_of_the_clock_and_the_stamp():
    protocol = ControllerProtocol(lockstep=False)
    assert feed(protocol, 0, clock_ns=5 * PERIOD) == computed(0, 5 * PERIOD)
    # Real time has no periods to wait for: a clock behind the last computation computes.
    assert feed(protocol, 1, clock_ns=2 * PERIOD) == computed(1, 2 * PERIOD)
    assert feed(protocol, 2, clock_ns=0) == computed(2)


def test_a_repeated_pose_in_a_new_period_computes_again_with_pose_latency():
    protocol = ControllerProtocol(lockstep=True)
    feed(protocol, 0, clock_ns=3 * PERIOD, simulated=True)
    protocol.remember('torque of period 3')
    # Period 4 has no newer pose: the plant publishes pose 0 again after period 4's /clock.
    assert protocol.answer_repeat(0, True, 4 * PERIOD, True, always) == [Compute(0, 4 * PERIOD)]
    assert protocol.last_compute_ns == 4 * PERIOD
    # A repeat in the same period (the torque was lost) gets the torque again.
    protocol.remember('torque of period 4')
    assert protocol.answer_repeat(0, True, 4 * PERIOD, True, always) == \
        [Resend('torque of period 4')]
    # An estimate repeated after period 5's clock is the previous period's: no new torque.
    assert protocol.answer_repeat(0, False, 5 * PERIOD, True, always) == \
        [Resend('torque of period 4')]
    # Without the reference (or the peers) for the new period, nothing goes out yet.
    assert protocol.answer_repeat(0, True, 5 * PERIOD, True, never) == []
    assert protocol.last_compute_ns == 4 * PERIOD


def test_without_pose_latency_a_repeated_pose_is_answered_not_recomputed():
    protocol = ControllerProtocol(lockstep=True)
    feed(protocol, 0, clock_ns=0, simulated=True)
    protocol.remember('torque of 0')
    # The last torque was computed at its pose's stamp: a later clock does not make a period.
    assert protocol.answer_repeat(0, True, 2 * PERIOD, True, always) == [Resend('torque of 0')]


def test_lockstep_waits_for_the_reference_to_cover_the_pose():
    protocol = ControllerProtocol(lockstep=True)
    assert feed(protocol, 0, covers=never) == []
    assert feed(protocol, 1, covers=never) == []
    assert protocol.last_stamp is None
    assert protocol.ready(PERIOD, False, always) == computed(0) + computed(1)


def test_real_time_without_reference_sends_zero_torque_and_forgets_the_pose():
    protocol = ControllerProtocol(lockstep=False)
    # Before the first torque the reference has not started; after it, it is a dropout.
    assert feed(protocol, 0, covers=never) == [NoReference(0, False), Forget(0)]
    assert feed(protocol, 1) == computed(1)
    assert feed(protocol, 2, covers=never) == [NoReference(2 * PERIOD, True), Forget(2 * PERIOD)]
    assert protocol.poses == {} and protocol.estimates == {}
    assert protocol.last_stamp == PERIOD


def test_the_coverage_is_asked_for_the_pose_and_the_time_of_its_period():
    protocol = ControllerProtocol(lockstep=True)
    asked = []
    feed(protocol, 2, clock_ns=5 * PERIOD, simulated=True,
         covers=lambda stamp, now: asked.append((stamp, now)) or True)
    assert asked == [(2 * PERIOD, 5 * PERIOD)]


def test_a_repeated_estimate_is_rejected_in_real_time():
    protocol = ControllerProtocol(lockstep=False)
    feed(protocol, 0)
    protocol.remember('torque of 0')
    assert protocol.repeats_estimate(0) and not protocol.repeats_estimate(PERIOD)
    assert protocol.answer_repeat(0, False, 0, False, always) == [Reject('repeated estimate')]
    assert protocol.answer_repeat(0, True, 0, False, always) == []  # the pose guard's


def test_a_pose_back_in_time_drops_what_came_after_it():
    protocol = ControllerProtocol(lockstep=True)
    for k in range(3):
        feed(protocol, k)
        protocol.remember(f'torque of {k}')
    # An outlier stamped at period 9, used, and poses and estimates waiting after it.
    feed(protocol, 9)
    protocol.remember('torque of the outlier')
    protocol.add_pose(10 * PERIOD, pose(10))
    protocol.add_estimate(11 * PERIOD, estimate(11))
    protocol.add_estimate(3 * PERIOD, estimate(3))
    # The guard replaced it by a pose of period 4; the law keeps period 2 as its newest.
    protocol.drop_after(4 * PERIOD, newest_used=2 * PERIOD)
    assert protocol.poses == {} and protocol.estimates == {3 * PERIOD: estimate(3)}
    assert protocol.last_stamp == 2 * PERIOD
    # The outlier's torque answers no resend, and its stamps are no longer repeats.
    assert protocol.answer_repeat(2 * PERIOD, True, 2 * PERIOD, False, always) == []
    assert not protocol.repeats_estimate(9 * PERIOD)
    assert protocol.add_estimate(4 * PERIOD, estimate(4)) is True
    protocol.add_pose(4 * PERIOD, pose(4))
    # Period 4 is newer than the newest pose used: it computes (period 3 lacks its pose), in a
    # period after the outlier's (a period computes once).
    assert protocol.ready(4 * PERIOD, True, always) == []
    assert protocol.ready(10 * PERIOD, True, always) == computed(4, 10 * PERIOD)


def test_a_pose_back_in_time_before_the_newest_used_keeps_the_answer():
    protocol = ControllerProtocol(lockstep=True)
    feed(protocol, 2)
    protocol.remember('torque of 2')
    protocol.add_pose(5 * PERIOD, pose(5))
    # A replaced outlier that was never used: only what waits after the stamp goes.
    protocol.drop_after(4 * PERIOD, newest_used=2 * PERIOD)
    assert protocol.poses == {} and protocol.last_stamp == 2 * PERIOD
    assert protocol.answer_repeat(2 * PERIOD, True, 2 * PERIOD, False, always) == \
        [Resend('torque of 2')]
