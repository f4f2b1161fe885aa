"""Topic names, all relative so that a namespace isolates a robot."""

POSE_TOPIC = 'pose'
# Where the plant publishes when a fault injector sits between it and the other nodes.
RAW_POSE_TOPIC = 'pose_raw'
GROUND_TRUTH_TOPIC = 'ground_truth/odom'
TORQUE_COMMAND_TOPIC = 'effort_controller/commands'
TORQUE_STAMPED_TOPIC = 'wheel_torque'
# ros2_control's joint_state_broadcaster: the measured joint states, effort included.
JOINT_STATES_TOPIC = 'joint_states'
ESTIMATE_TOPIC = 'state_estimate'
OBSERVER_STATE_TOPIC = 'observer_state'
# The adaptation extension's estimates and bounds (ofc_robot.adaptation.REPORT_LABELS).
ADAPTATION_TOPIC = 'adaptation'
REFERENCE_TOPIC = 'reference_trajectory'
EMERGENCY_STOP_TOPIC = 'emergency_stop'
# The controller's announcement of the suite's one start: the pose from which it can drive.
TRACKING_START_TOPIC = 'tracking_start'

OBSERVER_STATE_LABELS = ('x_hat', 'y_hat', 'phi_hat', 'X_hat_1', 'X_hat_2', 'omega_hat_1',
                         'omega_hat_2', 'stamp_sec', 'stamp_nanosec')
# The reference's inputs, as RViz's "2D Goal Pose" tool and a Nav2 planner publish them, and
# what it says about its plans.
GOAL_TOPIC = 'goal_pose'
PATH_TOPIC = 'path'
GOAL_STATUS_TOPIC = 'goal_status'
PLANNED_PATH_TOPIC = 'planned_path'
REFERENCE_POSE_TOPIC = 'reference_pose'


def topic_prefix(namespace):
    """Return ``/NS/`` for a robot's ``namespace``, ``/`` for none: its topics' prefix."""
    return f'/{namespace.strip("/")}/' if namespace.strip('/') else '/'
