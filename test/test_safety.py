"""Unit tests of the pose checks and the torque shaper (ofc_nodes.safety, no ROS)."""

from collections import Counter
import math

from ofc_nodes.messages import accept_pose, yaw_to_quaternion
from ofc_nodes.safety import (FUTURE, JUMP, NON_FINITE, OLDER, PoseGuard, PoseLimits, REPEATED,
                              REPLACED, saturate, TorqueShaper, YAW_RATE)
from ofc_nodes.wire import Pose
import pytest

PERIOD = 5_000_000  # 200 Hz [ns]
SECOND = 1_000_000_000


class FakeClock:
    """The node's clock [ns], counting its readings."""

    def __init__(self, now):
        self.now = now
        self.readings = 0

    def __call__(self):
        self.readings += 1
        return self.now


def run(guard, poses, clock=None):
    """Check ``(stamp, x, y, yaw)`` poses in turn; return the reasons (None: accepted)."""
    return [guard.check(*pose, clock) for pose in poses]


def test_a_finite_plausible_stream_is_accepted_and_reads_the_clock_once():
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits())
    poses = [(clock.now + k * PERIOD, 0.001 * k, 0.0, 0.002 * k) for k in range(100)]
    assert run(guard, poses, clock) == [None] * 100
    assert clock.readings == 1
    assert guard.last == poses[-1]


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0),
                                 (0.0, 0.0, -math.inf)])
def test_non_finite_poses_are_rejected(bad):
    guard = PoseGuard(PoseLimits())
    assert guard.check(0, *bad) == NON_FINITE
    assert guard.last is None and guard.rejected == {NON_FINITE: 1}


def test_a_stamp_ahead_of_the_clock_by_more_than_max_future_is_rejected():
    clock = FakeClock(10 * SECOND)
    guard = PoseGuard(PoseLimits(max_future=0.5))
    assert guard.check(clock.now + SECOND, 0.0, 0.0, 0.0, clock) == FUTURE
    assert guard.check(clock.now + SECOND // 2, 0.0, 0.0, 0.0, clock) is None
    disabled = PoseGuard(PoseLimits(max_future=0.0))
    assert disabled.check(clock.now + 1000 * SECOND, 0.0, 0.0, 0.0, clock) is None


def test_repeats_and_older_poses_are_rejected_and_counted():
    guard = PoseGuard(PoseLimits())
    assert run(guard, [(SECOND, 0.0, 0.0, 0.0), (SECOND + PERIOD, 0.0, 0.0, 0.0)]) == [None] * 2
    reasons = run(guard, [(SECOND + PERIOD, 0.0, 0.0, 0.0)] * 5 + [(SECOND, 0.0, 0.0, 0.0)])
    assert reasons == [REPEATED] * 5 + [OLDER]
    assert guard.rejected == {REPEATED: 5, OLDER: 1}
    assert guard.last == (SECOND + PERIOD, 0.0, 0.0, 0.0)


def test_a_jump_is_rejected_until_confirmations_poses_agree():
    guard = PoseGuard(PoseLimits(max_jump=2.0, confirmations=3))
    assert guard.check(0, 0.0, 0.0, 0.0) is None
    jumped = [(k * PERIOD, 5.0 + 0.001 * k, 0.0, 0.0) for k in range(1, 5)]
    assert run(guard, jumped) == [JUMP] * 3 + [None]
    assert guard.last == jumped[-1]


def test_a_jump_run_is_broken_by_a_plausible_pose_or_a_disagreeing_one():
    guard = PoseGuard(PoseLimits(max_jump=2.0, confirmations=2))
    assert guard.check(0, 0.0, 0.0, 0.0) is None
    reasons = run(guard, [(1 * PERIOD, 5.0, 0.0, 0.0), (2 * PERIOD, 5.0, 0.0, 0.0),
                          (3 * PERIOD, 0.0, 0.0, 0.0),  # back: the run ends
                          (4 * PERIOD, 5.0, 0.0, 0.0), (5 * PERIOD, 9.0, 0.0, 0.0),
                          (6 * PERIOD, 9.0, 0.0, 0.0)])  # 5 m -> 9 m: a new run
    assert reasons == [JUMP, JUMP, None, JUMP, JUMP, JUMP]
    assert guard.last == (3 * PERIOD, 0.0, 0.0, 0.0)
    assert guard.check(7 * PERIOD, 9.0, 0.0, 0.0) is None


def test_repeats_of_a_jumped_pose_never_confirm_it():
    guard = PoseGuard(PoseLimits(max_jump=2.0, confirmations=3))
    assert guard.check(0, 0.0, 0.0, 0.0) is None
    assert run(guard, [(PERIOD, 5.0, 0.0, 0.0)] * 10) == [JUMP] * 10
    assert guard.last == (0, 0.0, 0.0, 0.0)


def test_a_yaw_glitch_of_120_then_240_degrees_is_rejected():
    """The glitch of issue #13.6: each wrapped step is +120 degrees, a full turn in all."""
    guard = PoseGuard(PoseLimits(max_yaw_rate=10.0, confirmations=3))
    yaw = 0.5
    offsets = [0.0, 0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0, 0.0, 0.0]
    wrapped = [math.remainder(yaw + offset, 2.0 * math.pi) for offset in offsets]
    reasons = run(guard, [(k * PERIOD, 1.0, 0.0, w) for k, w in enumerate(wrapped)])
    assert reasons == [None, None, YAW_RATE, YAW_RATE, None, None]
    assert guard.rejected == {YAW_RATE: 2}


def test_the_yaw_rate_uses_the_wrapped_change_and_the_time_between_stamps():
    guard = PoseGuard(PoseLimits(max_yaw_rate=10.0))
    # From 3.1 to -3.1 rad is a turn of 0.083 rad across pi: 16.6 rad/s over 5 ms.
    assert guard.check(0, 0.0, 0.0, 3.1) is None
    assert guard.check(PERIOD, 0.0, 0.0, -3.1) == YAW_RATE
    # The same change over 10 ms (a lost pose) is 8.3 rad/s.
    assert guard.check(2 * PERIOD, 0.0, 0.0, -3.1) is None
    # Half a turn after a 0.5 s gap is 6.3 rad/s.
    assert guard.check(2 * PERIOD + SECOND // 2, 0.0, 0.0, 0.0) is None


def test_a_yaw_relocalization_is_followed_after_confirmations():
    # The yaw steps by 1 rad once (a relocalization) and then agrees with itself.
    guard = PoseGuard(PoseLimits(max_yaw_rate=10.0, confirmations=2))
    poses = [(k * PERIOD, 0.0, 0.0, 0.0 if k < 2 else 1.0) for k in range(6)]
    assert run(guard, poses) == [None, None, YAW_RATE, YAW_RATE, None, None]
    # A turn faster than the bound in every step is never believed: the bound is physical.
    spinning = [(poses[-1][0] + k * PERIOD, 0.0, 0.0,
                 math.remainder(1.0 + 0.1 * k, 2.0 * math.pi)) for k in range(1, 10)]  # 20 rad/s
    assert run(guard, spinning) == [YAW_RATE] * 9


def test_zero_disables_the_jump_and_yaw_rate_checks():
    guard = PoseGuard(PoseLimits(max_jump=0.0, max_yaw_rate=0.0))
    assert run(guard, [(0, 0.0, 0.0, 0.0), (PERIOD, 100.0, 0.0, 3.0)]) == [None, None]


def test_new_limits_apply_to_the_next_pose():
    guard = PoseGuard(PoseLimits(max_jump=2.0))
    assert run(guard, [(0, 0.0, 0.0, 0.0), (PERIOD, 1.0, 0.0, 0.0)]) == [None, None]
    guard.configure(PoseLimits(max_jump=0.3))
    assert guard.check(2 * PERIOD, 2.0, 0.0, 0.0) == JUMP
    guard.configure(PoseLimits(max_jump=0.3, confirmations=0))
    assert guard.check(3 * PERIOD, 2.0, 0.0, 0.0) is None
    clock = FakeClock(0)
    guard.configure(PoseLimits(max_future=0.01))
    assert guard.check(SECOND, 2.0, 0.0, 0.0, clock) == FUTURE
    guard.configure(PoseLimits(max_yaw_rate=1.0))
    assert guard.check(4 * PERIOD, 2.0, 0.0, 0.1) == YAW_RATE


def real_poses(start, count, first=0):
    return [(start + k * PERIOD, 0.001 * k, 0.0, 0.0) for k in range(first, first + count)]


def test_a_future_stamped_outlier_is_replaced_by_the_poses_after_it():
    """Issue #13.7: one pose 0.4 s ahead must not shut out the real ones for 0.4 s."""
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits(confirmations=3, max_future=0.5))
    before = real_poses(clock.now, 10)
    assert run(guard, before, clock) == [None] * 10
    outlier = (before[-1][0] + 400_000_000, 0.01, 0.0, 0.0)
    assert guard.check(*outlier, clock) is None
    after = real_poses(clock.now, 6, first=10)
    assert run(guard, after, clock) == [OLDER] * 3 + [None] * 3
    assert guard.replaced is None  # the last accept was an ordinary one
    assert guard.last == after[-1]
    assert guard.rejected == {OLDER: 3}


def test_the_replacement_names_the_outlier_it_replaced():
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits(confirmations=1))
    run(guard, real_poses(clock.now, 3), clock)
    outlier = (clock.now + 400_000_000, 0.0, 0.0, 0.0)
    guard.check(*outlier, clock)
    after = real_poses(clock.now, 2, first=3)
    assert run(guard, after, clock) == [OLDER, None]
    assert guard.replaced == outlier[0]
    assert guard.last == after[-1]


def test_a_newest_pose_behind_the_clock_is_never_replaced():
    # Reordered poses, or a replay: the newest pose is not ahead of the clock, so it was real.
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits(confirmations=2))
    poses = real_poses(clock.now - SECOND, 20)
    run(guard, poses[:2] + poses[10:11], clock)
    assert run(guard, poses[2:10], clock) == [OLDER] * 8
    assert guard.last == poses[10]


def test_older_poses_before_the_one_accepted_before_the_outlier_stay_rejected():
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits(confirmations=1))
    poses = real_poses(clock.now, 10)
    run(guard, poses[5:6], clock)
    guard.check(clock.now + 400_000_000, 0.0, 0.0, 0.0, clock)
    assert run(guard, poses[:5], clock) == [OLDER] * 5  # older than poses[5]: a replay
    assert run(guard, poses[6:8], clock) == [OLDER, None]


def test_older_poses_that_disagree_do_not_replace_the_outlier():
    clock = FakeClock(100 * SECOND)
    guard = PoseGuard(PoseLimits(confirmations=2, max_jump=2.0))
    run(guard, real_poses(clock.now, 2), clock)
    guard.check(clock.now + 400_000_000, 0.0, 0.0, 0.0, clock)
    scattered = [(clock.now + (2 + k) * PERIOD, 5.0 * (k % 2), 0.0, 0.0) for k in range(6)]
    assert run(guard, scattered, clock) == [OLDER] * 6


class Rejections:
    """Stands for NodeDiagnostics: counts what accept_pose rejects."""

    def __init__(self):
        self.rejected = Counter()

    def reject(self, reason):
        self.rejected[reason] += 1


def wire_pose(stamp, x, yaw, frame='odom'):
    return Pose(stamp, frame, x, 0.0, 0.0, *yaw_to_quaternion(yaw))


def test_accept_pose_checks_the_frame_and_the_quaternion_before_the_guard():
    guard, diagnostics = PoseGuard(PoseLimits()), Rejections()
    clock = FakeClock(100 * SECOND)
    assert accept_pose(wire_pose(clock.now, 0.0, 0.0, frame='map'), guard, diagnostics, clock,
                       'odom') is None
    zero = Pose(clock.now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert accept_pose(zero, guard, diagnostics, clock, 'odom') is None
    assert guard.last is None and clock.readings == 0
    assert diagnostics.rejected["pose not in odom_frame 'odom'"] == 1
    assert diagnostics.rejected['orientation quaternion is not a rotation'] == 1
    assert accept_pose(wire_pose(clock.now, 1.0, 0.5), guard, diagnostics, clock,
                       'odom') == pytest.approx((1.0, 0.0, 0.5))


def test_accept_pose_counts_the_guard_reasons_and_a_replaced_outlier():
    guard, diagnostics = PoseGuard(PoseLimits(confirmations=1)), Rejections()
    clock = FakeClock(100 * SECOND)
    stamps = [clock.now + k * PERIOD for k in range(4)]
    outlier = clock.now + SECOND // 4
    for stamp in [stamps[0], stamps[1], stamps[1], outlier, stamps[0], stamps[2], stamps[3]]:
        accept_pose(wire_pose(stamp, 0.0, 0.0), guard, diagnostics, clock, 'odom')
    # stamps[0] is older than the pose before the outlier: it cannot replace it.
    assert diagnostics.rejected == {REPEATED: 1, OLDER: 2, REPLACED: 1}
    assert guard.last[0] == stamps[3] and guard.replaced == outlier


def test_torque_shaper_saturates_and_counts():
    shaper = TorqueShaper(limit=10.0, ramp=0.0)
    assert shaper.shape((3.0, -4.0), 0) == (3.0, -4.0)
    assert shaper.saturated == 0
    assert shaper.shape((30.0, -40.0), 1) == (10.0, -10.0)
    assert shaper.shape((-30.0, 5.0), 2) == (-10.0, 5.0)
    assert shaper.saturated == 2
    assert saturate((1e9, -1e9), 200.0) == (200.0, -200.0)


def test_emergency_stop_gives_zero_and_the_release_ramps_in():
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    assert shaper.shape((50.0, -50.0), 0) == (50.0, -50.0)
    shaper.emergency_stop = True
    assert shaper.shape((50.0, -50.0), SECOND) == (0.0, 0.0)
    assert shaper.held
    shaper.emergency_stop = False
    start = 2 * SECOND
    assert shaper.shape((50.0, -50.0), start) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), start + SECOND // 4) == (25.0, -25.0)
    assert shaper.shape((50.0, -50.0), start + SECOND // 2) == (50.0, -50.0)
    assert shaper.shape((50.0, -50.0), start + SECOND // 4) == (50.0, -50.0)  # ramp is over


def test_the_first_torque_after_a_start_up_hold_is_not_faded_in():
    # Issue #20 C1: zero torque held while the latched stop is not known yet (watchdog ticks
    # included) is no dropout; the law's first torque goes out whole.
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    shaper.emergency_stop = True
    for tick in range(5):
        assert shaper.shape((50.0, -50.0), tick * SECOND // 50) == (0.0, 0.0)
        shaper.hold()
    shaper.emergency_stop = False
    assert not shaper.held
    assert shaper.shape((50.0, -50.0), SECOND) == (50.0, -50.0)
    # Once it has driven, a stop is a resume again.
    shaper.hold()
    assert shaper.shape((50.0, -50.0), 2 * SECOND) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), 2 * SECOND + SECOND // 4) == (25.0, -25.0)


def test_a_stop_seen_pressed_before_the_first_torque_still_ramps_its_release_in():
    # A person pressed the stop while the robot started: releasing it is a resume.
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    shaper.press()
    assert shaper.shape((50.0, -50.0), 0) == (0.0, 0.0)
    shaper.emergency_stop = False
    assert shaper.shape((50.0, -50.0), SECOND) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), SECOND + SECOND // 4) == (25.0, -25.0)


def test_hold_ramps_the_next_torque_in_and_the_ramp_is_saturated():
    shaper = TorqueShaper(limit=10.0, ramp=1.0)
    shaper.shape((0.0, 0.0), 0)  # it has driven: the hold below is a dropout
    shaper.hold()
    assert shaper.shape((100.0, 0.0), 0) == (0.0, 0.0)
    assert shaper.shape((100.0, 0.0), SECOND // 20) == (5.0, 0.0)
    assert shaper.shape((100.0, 0.0), SECOND // 2) == (10.0, 0.0)
    assert shaper.saturated == 1
    shaper.hold()  # a second dropout restarts the ramp
    assert shaper.shape((4.0, 4.0), 3 * SECOND) == (0.0, 0.0)


def test_without_a_ramp_the_torque_returns_at_once():
    shaper = TorqueShaper(limit=10.0, ramp=0.0)
    shaper.hold()
    assert shaper.shape((4.0, -4.0), 0) == (4.0, -4.0)


def test_resume_next_fades_in_the_first_torque_of_all():
    # A re-activated controller, or one that joins a running reference: its first torque is
    # a resume, though this shaper has not driven yet.
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    shaper.resume_next()
    assert shaper.shape((50.0, -50.0), SECOND) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), SECOND + SECOND // 4) == (25.0, -25.0)
    assert shaper.shape((50.0, -50.0), 2 * SECOND) == (50.0, -50.0)


def test_a_torque_that_is_not_finite_goes_out_as_zero_and_the_next_fades_in():
    # Clipped, NaN would have become the negative limit.
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    assert shaper.shape((50.0, -50.0), 0) == (50.0, -50.0)
    assert shaper.shape((math.nan, 10.0), SECOND) == (0.0, 0.0)
    assert shaper.shape((50.0, -math.inf), SECOND + 1) == (0.0, 0.0)
    start = 2 * SECOND
    assert shaper.shape((50.0, -50.0), start) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), start + SECOND // 4) == (25.0, -25.0)


def test_a_clock_that_steps_back_during_a_fade_in_never_reverses_the_torque():
    shaper = TorqueShaper(limit=100.0, ramp=0.5)
    shaper.resume_next()
    start = 10 * SECOND
    assert shaper.shape((50.0, -50.0), start) == (0.0, 0.0)
    # Back by a second: the fade-in starts again from this reading, not at -2 times the torque.
    assert shaper.shape((50.0, -50.0), start - SECOND) == (0.0, 0.0)
    assert shaper.shape((50.0, -50.0), start - SECOND + SECOND // 4) == (25.0, -25.0)
    assert shaper.shape((50.0, -50.0), start - SECOND // 2) == (50.0, -50.0)
