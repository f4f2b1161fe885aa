"""
Each node's share of the conditions of ofc_robot.conditions, as the nodes check them.

The library checks a whole scenario (:func:`ofc_robot.conditions.check_scenario`, ``ofc-check``);
each node knows only some of its inputs: the controller its gains and the previews it gets,
the observer its gains, the reference node its profile. The nodes check at start and on a
change of parameters, on a grid coarser than ``ofc-check``'s, so that the check does not hold
up their start, and over a finite horizon when the scenario runs forever. No rclpy here: the
nodes report the results in their diagnostics.
"""

import numpy as np

from ofc_robot.conditions import (k_bound_condition, observer_conditions, reference_conditions,
                                  REFERENCE_SIGNALS, ReferenceGrid, sample_reference,
                                  torque_condition)

# Grid step of the reference that the nodes check [s] (ofc-check's is CHECK_STEP, 0.01 s).
NODE_CHECK_STEP = 0.1
# The horizon that the nodes check when the scenario runs forever (duration 0) [s].
ENDLESS_HORIZON = 600.0


def node_horizon(duration):
    """Return the horizon that a node checks: the duration, or ``ENDLESS_HORIZON`` for 0 [s]."""
    return duration or ENDLESS_HORIZON


def gain_conditions(gains, v_d_max):
    """Return what the controller node can check from its parameters alone: ``k_bound``."""
    return [k_bound_condition(gains, v_d_max)]


def node_observer_conditions(model, observer_gains, duration):
    """Return the observer node's conditions (13) and (15) over :func:`node_horizon`."""
    return observer_conditions(model, observer_gains, node_horizon(duration))


def preview_torque_condition(model, times, samples, torque_limit):
    """
    Check the torque that a preview of the reference needs (the controller node's check).

    Parameters
    ----------
    model : ofc_robot.model.RobotModel
        The robot.
    times : sequence of float
        Reference time of each sample [s].
    samples : sequence of ofc_robot.controller.ReferenceSample
        The preview's points, at least one.
    torque_limit : float
        Per-wheel torque limit [N m].

    Returns
    -------
    ConditionResult
        ``torque`` over the preview.

    """
    columns = np.array([[getattr(s, name) for name in REFERENCE_SIGNALS] for s in samples],
                       dtype=float).reshape(-1, len(REFERENCE_SIGNALS))
    grid = ReferenceGrid(np.asarray(times, dtype=float), *columns.T,
                         float(np.abs(columns[:, 0]).max()))
    return torque_condition(model, grid, torque_limit)


def node_reference_conditions(profile, duration):
    """
    Return :func:`reference_conditions` on the coarse grid of the nodes.

    Parameters
    ----------
    profile : ofc_robot.reference.VelocityProfile
        The reference.
    duration : float
        The scenario's duration [s]; 0 (run forever) checks ``ENDLESS_HORIZON``.

    Returns
    -------
    list of ConditionResult
        ``bounded_reference`` and ``excitation``.

    """
    return reference_conditions(sample_reference(profile, node_horizon(duration),
                                                 NODE_CHECK_STEP),
                                bounded_by_definition=profile.bounded_by_definition)
