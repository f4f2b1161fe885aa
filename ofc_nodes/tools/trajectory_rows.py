"""
The controller's signals of a recorded loop, recomputed: the rows of trajectory.csv.

``ofc-loop`` records the plant's truth, the poses, the observer's estimates and states, the
torques and the reference (:class:`ofc_nodes.tools.recorder.Recorder`); the law's internal
signals (the errors, ``k``, the transformed states) are not on the wire, so they are computed
again here by the controller's own :class:`ofc_robot.sampled_loop.SampledLaw`, on what was
recorded, and laid out as ``ofc-sim`` lays them out. No rclpy here.
"""

from ofc_robot.adaptation import make_extension
from ofc_robot.controller import ControlOutput
from ofc_robot.observer import velocity_estimate
from ofc_robot.sampled_loop import newest_pose_stamps, SampledLaw
from ofc_robot.simulation import period_ns, trajectory_columns, trajectory_row
from ofc_robot.transform import nearest_branch_offset, ReferenceYawTracker, unwrap_angle


def law_reference(reference_buffer, origin_ns, yaw):
    """
    Return ``reference(t)`` at the law's time from the recorded points, on the yaw's branch.

    Parameters
    ----------
    reference_buffer : ofc_nodes.reference_buffer.ReferenceBuffer
        The reference previews recorded.
    origin_ns : int
        Stamp of the law's t = 0 [ns].
    yaw : callable
        ``yaw()``: the measured, continuous yaw now [rad], whose branch the reference follows.

    """
    tracker = ReferenceYawTracker()

    def reference(t):
        found = reference_buffer.at(origin_ns + round(t * 1e9))
        if found is None:
            raise ValueError(f'no reference point at t = {t:.9g} s')
        return found[1]._replace(phi_d=tracker.follow(yaw(), found[1].phi_d))
    return reference


def recomputed_columns(recording, scenario, start_ns=0):
    """
    Build the trajectory columns of a recorded loop, as ``ofc-sim`` writes them.

    The controller's internal signals are recomputed by its own :class:`SampledLaw`, on
    the poses, estimates and torques recorded. In lockstep there is one row per period
    of the plant, with the newest pose published by then (the plant's pose latency,
    :func:`ofc_robot.sampled_loop.newest_pose_stamps`); in real time one row per pose,
    computed at its stamp.

    Parameters
    ----------
    recording : ofc_nodes.tools.recorder.Recorder
        What was recorded: ``truth``, ``poses``, ``estimates``, ``observer_states`` and
        ``torques`` by stamp, the ``reference`` buffer, ``simulated_time`` and
        ``complete_stamps()``.
    scenario : Scenario
        What the nodes ran: the robot, the gains, the scheme and the latency settings.
    start_ns : int
        Stamp of time zero [ns].

    Returns
    -------
    dict of numpy.ndarray
        The columns of ``TRAJECTORY_COLUMNS``, or None if no row is complete.

    """
    model = scenario.make_model()
    step_ns = period_ns(scenario.rate_hz)
    delay_ns = step_ns if scenario.computation_delay else 0
    observer = scenario.make_observer()
    law = SampledLaw(observer, scenario.controller_gains, scenario.sampling_scheme, step_ns,
                     scenario.latency_compensation, delay_ns,
                     extension=make_extension(observer, scenario.adaptation))
    rows = []
    phi = {}  # continuous yaws: 'true', 'measured'
    reference_yaw = ReferenceYawTracker()
    reference_at = law_reference(recording.reference, start_ns, lambda: phi['measured'])
    if recording.simulated_time:
        stamps = sorted(recording.truth)
        periods = list(zip(stamps, newest_pose_stamps(
            stamps, scenario.pose_latency, scenario.pose_latency_jitter,
            scenario.latency_seed)))
    else:
        periods = [(stamp, stamp) for stamp in recording.complete_stamps()]
    for stamp, pose_stamp in periods:
        x, y, yaw, v, w = recording.truth[stamp]
        phi['true'] = yaw if 'true' not in phi else unwrap_angle(phi['true'], yaw)
        found = recording.reference.at(stamp)
        tau = recording.torques.get(stamp + delay_ns if recording.simulated_time else stamp)
        if found is None or (tau is None and pose_stamp is not None):
            continue
        t, sample = found
        if pose_stamp is None:
            tau = (0.0, 0.0)
            # Before the first pose reaches the loop: zero torque, as simulate_sampled.
            x_hat = scenario.initial_estimate
            v_hat, w_hat = velocity_estimate(phi['true'], x_hat, model)[2:]
            output = ControlOutput(*([0.0] * len(ControlOutput._fields)))
            ref_yaw = phi['true']
        else:
            if not all(pose_stamp in stream for stream in (
                    recording.poses, recording.estimates, recording.observer_states)):
                continue
            if pose_stamp != law.newest_stamp:
                mx, my, measured_yaw = recording.poses[pose_stamp]
                phi['measured'] = measured_yaw if 'measured' not in phi else \
                    unwrap_angle(phi['measured'], measured_yaw)
                law.use_pose(pose_stamp, (mx, my, phi['measured']),
                             recording.observer_states[pose_stamp])
                if law.extension is not None:
                    # The observer's estimates of this pose, as the controller takes them.
                    law.theta = recording.adaptation.get(pose_stamp, law.theta)
            v_hat, w_hat = recording.estimates[pose_stamp]
            x_hat = recording.observer_states[pose_stamp]
            try:
                output = law.compute(stamp, start_ns, reference_at).output
            except ValueError:
                continue
            law.sent(stamp + delay_ns, tau)
            ref_yaw = phi['measured']
        # As the controller does (ofc_nodes.controller).
        ref = sample._replace(phi_d=reference_yaw.follow(ref_yaw, sample.phi_d))
        output = output._replace(tau_1=tau[0], tau_2=tau[1])
        # The observer's yaw branch may differ from the truth's by whole turns.
        x_hat = x_hat[:2] + (x_hat[2] + nearest_branch_offset(x_hat[2], phi['true']),) + \
            tuple(x_hat[3:])
        omega = model.body_to_wheel(v, w)
        rows.append(trajectory_row((stamp - start_ns) / 1e9, (x, y, phi['true']) + omega,
                                   x_hat, ref, output, v_hat, w_hat, model))
    return trajectory_columns(rows) if rows else None
