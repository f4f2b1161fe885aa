"""
The one schema of parameters: name, default, unit, range and description of each.

Every parameter that the library's scenario (:mod:`ofc_robot.scenario`) or a node reads is an
:class:`Entry` of :data:`SCHEMA`. The library's dataclasses (``RobotParameters``,
``ControllerGains``, ``ObserverGains``, the profiles, ``Scenario``) take their defaults from
here, ``ofc_nodes.parameters`` turns each entry into the ROS descriptor that the nodes declare,
and ``python -m ofc_nodes.parameter_table`` writes the tables of docs/interfaces.md from it.

Direction: this module imports nothing from ``ofc_robot`` or ``ofc_nodes``, and they import
it. The dataclasses cannot be the source, since the schema also holds what only the nodes read
and their choices, and a schema that imported ``model``, ``controller``, ``observer`` and
``reference`` for their defaults could not be imported by them for their choices
(``OBSERVER_METHODS``, ``SAMPLING_SCHEMES``, ``PROFILE_TYPES``) without a cycle.

Types are plain Python: an entry's ``default`` is a ``float``, ``int``, ``bool``, ``str`` or a
``list`` of ``float`` or ``str``, or a :class:`NoDefault` for a parameter declared by type only
(``events.*``, and the ``profile.*`` fields, whose default depends on ``profile.type``:
:attr:`Entry.per_type`).
"""

from dataclasses import dataclass, field
import math
import sys

NODES = ('plant_simulator', 'observer', 'controller', 'reference')
SHARED = '/**'
ROBOT_NODES = ('plant_simulator', 'observer', 'controller')
GUARD_NODES = ('observer', 'controller')
# The nodes that check poses (ofc_nodes.safety.PoseGuard): the reference, for recovery.
POSE_NODES = GUARD_NODES + ('reference',)
# Theorem 1 takes every gain > 0. ROS parameter ranges are closed, so the range the controller
# node declares is the closed range of the positive finite doubles, which is exactly what
# ControllerGains accepts (0 is below the smallest subnormal, 5e-324).
POSITIVE = (math.ulp(0.0), sys.float_info.max)
# Largest pose latency and jitter of the plant simulator [s].
MAX_POSE_LATENCY = 10.0

CLOCK_MODES = ('lockstep', 'realtime')
EXECUTORS = ('single', 'events')
OBSERVER_METHODS = ('euler', 'rk4-zoh', 'rk4-foh', 'rk4-foh-substeps')
INIT_MODES = ('given', 'first_pose')
TORQUE_SOURCES = ('command', 'joint_states')
SAMPLING_SCHEMES = ('zoh', 'midpoint')
COMMAND_INPUTS = ('stamped', 'array')
START_MODES = ('controller', 'first_pose', 'start_time', 'service')
ADAPTATION_METHODS = ('off', 'regressor', 'disturbance-observer')
PROFILE_TYPES = ('tanh_stop', 'line', 'circle', 'spin', 'parking', 'figure_eight',
                 'expression', 'goals')
POSE_FIELDS = ('x', 'y', 'phi')
EVENT_MODES = ('set', 'add')
# A profile field that a type needs and has no default for (expression's formulas).
REQUIRED = 'required'
# A profile field that a type may take and otherwise computes (expression's v_d_max).
OPTIONAL = 'optional'


@dataclass(frozen=True)
class NoDefault:
    """
    The type of a parameter declared without a default.

    Attributes
    ----------
    kind : type
        ``float`` or ``str``.
    array : bool
        Whether it is an array of ``kind``.

    """

    kind: type
    array: bool = False


@dataclass(frozen=True)
class Entry:
    """
    One parameter of the schema.

    Attributes
    ----------
    name : str
        Dotted name, e.g. ``robot.r``.
    default : object
        Default value (see the module docstring), or a :class:`NoDefault`.
    description : str
        What it is.
    nodes : tuple of str
        The nodes that declare it.
    shared : bool
        Whether it belongs to the ``/**`` section that every node reads.
    unit : str
        SI unit, or ``''``.
    low, high : float or int or None
        Inclusive range of a number.
    read_only : bool
        Whether it can change after start-up.
    choices : tuple of str
        The values a string may take (empty: any).
    one_value : bool
        Whether every node that declares it must run on the same value: it is read-only, and
        only a section that every node reads (``/**``) may set it; a node's own section, or a
        ``-p`` given to one node, is refused.
    scenario : str or None
        The :class:`~ofc_robot.scenario.Scenario` field it sets (``robot.r`` for a field of a
        field), or ``None`` if only the nodes read it.
    per_type : dict or None
        For a ``profile.*`` field: ``{profile type: default}`` for the types that take it, with
        :data:`REQUIRED` or :data:`OPTIONAL` where a type has no default.

    """

    name: str
    default: object
    description: str
    nodes: tuple = ()
    shared: bool = False
    unit: str = ''
    low: object = None
    high: object = None
    read_only: bool = False
    choices: tuple = ()
    one_value: bool = False
    scenario: object = None
    per_type: dict = field(default=None, hash=False, compare=False)

    @property
    def text(self):
        """Return the description with the choices and the unit."""
        text = self.description
        if self.choices:
            text += f"; one of {', '.join(self.choices)}"
        return f'{text} [{self.unit}]' if self.unit else text


def _robot(name, description, unit, low=POSITIVE[0], default=None):
    # The reference reads the robot too: every plan passes its inverse dynamics (torque check).
    # The low bound is the one of RobotParameters: > 0 (lengths, masses, inertias, damping)
    # unless the entry gives its own (a: any; I_m: >= 0).
    return Entry(f'robot.{name}', default, description, NODES, True, unit, low, 1e6,
                 scenario=f'robot.{name}')


def _gain(name, default, unit):
    return Entry(f'gains.{name}', default, f'gain {name} of (26), (28), (30), > 0',
                 ('controller',), unit=unit, low=POSITIVE[0], high=POSITIVE[1],
                 scenario=f'controller_gains.{name}')


def _expected(name, default, node, description):
    return Entry(f'expected_subscribers.{name}', default, description, (node,), low=0,
                 high=100, read_only=True)


def _adaptation(name, default, description, unit='', low=None, high=None, choices=()):
    return Entry(f'adaptation.{name}', default, description, GUARD_NODES, True, unit, low, high,
                 read_only=True, choices=choices, one_value=True,
                 scenario=f'adaptation.{name}')


def _disturbance(name, default, description, unit='', low=None, high=None):
    return Entry(f'disturbance.{name}', default, description, ('plant_simulator',), unit=unit,
                 low=low, high=high, read_only=True, scenario=f'disturbance.{name}')


def _planning(name, default, description, unit):
    return Entry(f'planning.{name}', default, description, ('reference',), unit=unit,
                 low=POSITIVE[0], high=1e6, scenario=f'planning.{name}')


def _profile(name, description, unit, low, high, per_type, kind=float, array=False):
    return Entry(f'profile.{name}', NoDefault(kind, array), description, ('reference',),
                 unit=unit, low=low, high=high, scenario='profile', per_type=per_type)


def _goals(name, description, unit='', low=None, high=None, array=False):
    # A field of profile.type goals (ofc_robot.planning.GoalSchedule): the goals, or a path.
    return _profile(name, description, unit, low, high, {'goals': OPTIONAL}, array=array)


SCHEMA = (
    # The /** section: every node.
    Entry('odom_frame', 'odom', 'fixed frame of poses (REP 105)', NODES, True,
          read_only=True),
    Entry('base_frame', 'base_link', 'robot body frame (REP 105)', NODES, True,
          read_only=True),
    Entry('clock_mode', 'realtime', 'clock', NODES, True, read_only=True, choices=CLOCK_MODES),
    Entry('rate_hz', 100.0, 'control rate', NODES, True, 'Hz', 0.1, 10000.0, read_only=True,
          scenario='rate_hz'),
    Entry('scenario.name', 'custom', 'scenario name, for logs', NODES, True, read_only=True,
          scenario='name'),
    Entry('scenario.duration', 60.0, 'scenario length (the plant stops there in lockstep; 0 '
          'runs forever; ofc-sim needs it > 0)', NODES, True, 's', 0.0, 1e9, read_only=True,
          scenario='duration'),
    Entry('executor', 'events', "executor: rclpy's experimental EventsExecutor driven by "
          'spin_once (about three times faster, bench/ring.py), or the '
          'SingleThreadedExecutor', NODES, True, read_only=True, choices=EXECUTORS),
    Entry('discovery.timeout', 20.0, 'longest wait for the expected subscribers before the '
          'first message', NODES, True, 's', 0.0, 600.0, read_only=True),
    Entry('autostart', True, 'configure and activate the node at start-up; false: it waits, '
          'unconfigured, for a lifecycle manager (lifecycle_msgs ~/change_state)', NODES, True,
          read_only=True),
    Entry('realtime_priority', 0, 'SCHED_FIFO priority (1-99) of every thread of the '
          "node's process, the middleware's too (ros2_control's thread_priority sets its loop's "
          'thread only); in one process the highest asked; 0: the ordinary scheduler. Linux; '
          'without CAP_SYS_NICE or an rtprio limit the node warns and runs on the ordinary '
          'scheduler', NODES, True, '', 0, 99, read_only=True),
    Entry('lock_memory', False, "lock every page of the node's process in memory (mlockall "
          "MCL_CURRENT | MCL_FUTURE, as ros2_control's lock_memory), so that none is paged out "
          'or first touched in the loop; in one process, if any node asks. Linux; without '
          'CAP_IPC_LOCK or memlock unlimited the node warns and runs unlocked', NODES, True,
          read_only=True),
    Entry('input_timeout', 3.0, 'an input with no message for this long is reported on '
          '/diagnostics and in the log, naming its topic and QoS: a WARN while it has never '
          'arrived (the robot still coming up), an ERROR once it arrived and stopped (0: '
          'never)', NODES, True, 's', 0.0, 3600.0),
    # The robot (1), Section V values (from Fierro-Lewis).
    _robot('r', 'wheel radius', 'm', default=0.15),
    _robot('b', 'half the wheel separation', 'm', default=0.75),
    _robot('a', 'axle midpoint to centre of mass, forward', 'm', low=None, default=0.3),
    _robot('m_c', 'body mass', 'kg', default=30.0),
    _robot('m_w', 'mass of one wheel with its motor', 'kg', default=1.0),
    _robot('I_c', 'body inertia about the vertical axis', 'kg m^2', default=15.625),
    _robot('I_w', 'wheel inertia about its axle', 'kg m^2', default=0.005),
    _robot('I_m', 'wheel inertia about a diameter', 'kg m^2', low=0.0, default=0.0025),
    _robot('d11', 'damping of the right wheel', 'N m s', default=10.0),
    _robot('d22', 'damping of the left wheel', 'N m s', default=10.0),
    # The observer's gains, Section V values: the observer runs (12) with them and the
    # controller predicts with them, so they are one value (docs/interfaces.md).
    Entry('observer_gains.k01', [1.0, 1.0, 1.0], 'diagonal of K01 for (x, y, yaw), > 0',
          GUARD_NODES, True, '1/s', read_only=True, one_value=True,
          scenario='observer_gains.k01'),
    Entry('observer_gains.p01', [1.0, 1.0, 1.0], 'diagonal of P01 (Lyapunov weight of the '
          'pose error), > 0', GUARD_NODES, True, read_only=True, one_value=True,
          scenario='observer_gains.p01'),
    Entry('observer_gains.p02', [1.0, 1.0], 'diagonal of P02 (Lyapunov weight of the X '
          'error), > 0', GUARD_NODES, True, read_only=True, one_value=True,
          scenario='observer_gains.p02'),
    # The adaptation extension of the observer and the controller (issue 18,
    # ofc_robot/adaptation.py, docs/derivations.md section 16): one value, as the gains.
    _adaptation('method', 'off', "extension of the observer and the law: off is the paper's "
                'law; regressor estimates d11, d22 and a torque bias per wheel; '
                'disturbance-observer the biases alone', choices=ADAPTATION_METHODS),
    _adaptation('damping_rate', 30.0, 'adaptation gain of d11 and d22', 'N m s^2 kg/rad', 0.0,
                1e9),
    _adaptation('bias_rate', 2000.0, 'adaptation gain of the torque biases', 'N m kg/s', 0.0,
                1e9),
    _adaptation('innovation_scale', 0.05, 'pose innovation above which the estimates adapt '
                'no faster, > 0', 'm', POSITIVE[0], 1e6),
    _adaptation('damping_min', 1.0, 'lower bound of d11_hat and d22_hat, > 0', 'N m s',
                POSITIVE[0], 1e6),
    _adaptation('damping_max', 30.0, 'upper bound of d11_hat and d22_hat, >= damping_min',
                'N m s', POSITIVE[0], 1e6),
    _adaptation('bias_max', 20.0, 'bound of |bias_hat| per wheel', 'N m', 0.0, 1e6),
    _adaptation('start_delay', 8.0, 'time from the first pose before the estimates move (the '
                "observer's own transient is no parameter error)", 's', 0.0, 1e6),
    # Parameters of several nodes, each set in its own section.
    Entry('torque_limit', 200.0, 'per-wheel torque limit: every torque sent (controller), '
          'integrated (observer) or applied (plant) is clipped to it; the reference refuses '
          'a planning.torque_limit at or above it', NODES, unit='N m', low=1e-6, high=1e6),
    Entry('joints', ['right_wheel_joint', 'left_wheel_joint'], 'joint names in the order of '
          'the torque array', ('plant_simulator', 'controller'), read_only=True),
    Entry('right_wheel_joint', 'right_wheel_joint', 'name of the right wheel joint',
          ROBOT_NODES, read_only=True),
    Entry('left_wheel_joint', 'left_wheel_joint', 'name of the left wheel joint',
          ROBOT_NODES, read_only=True),
    Entry('emergency_stop.wait', 3.0, 'at start-up, act as if the emergency stop were pressed '
          '(zero torque) until its latched state is read, for at most this long; then, with '
          'no state read, take it as released and say so in /diagnostics',
          ('plant_simulator', 'controller'), unit='s', low=0.0, high=600.0, read_only=True),
    Entry('max_pose_jump', 2.0, 'largest believable change of position between two poses; '
          'larger jumps are rejected until confirmations poses agree (0: no check)',
          POSE_NODES, unit='m', low=0.0, high=1e6),
    Entry('jump_confirmations', 3, 'poses that must agree before a jump, or older poses '
          'before a future-stamped outlier is replaced, are believed', POSE_NODES, low=0,
          high=1000),
    Entry('max_future_stamp', 0.5, 'largest lead of a stamp over the node clock; poses '
          'further in the future are rejected (0: no check)', POSE_NODES, unit='s', low=0.0,
          high=1e6),
    # Default: the paper's robot at the default 200 N m limit turns at most at about 4 rad/s
    # (wheel speeds up to torque_limit / d = 20 rad/s, yaw rate r (w1 - w2) / 2b), and the
    # scenarios in config/ at 1.37 rad/s (docs/reliability.md); 10 rad/s leaves a margin for
    # yaw noise and still rejects a glitch of more than 0.05 rad in one 5 ms period.
    Entry('max_yaw_rate', 10.0, 'largest believable yaw rate between two poses (wrapped '
          'change of yaw over the time between their stamps; set it above the fastest turn '
          'of the robot); faster changes are rejected until jump_confirmations poses agree '
          '(0: no check)', POSE_NODES, unit='rad/s', low=0.0, high=1e6),
    # plant_simulator
    Entry('initial_pose', [0.0, 0.0, 0.0], 'initial (x, y, yaw)', ('plant_simulator',),
          unit='m, m, rad', read_only=True, scenario='initial_pose'),
    Entry('initial_wheel_speeds', [0.0, 0.0], 'initial (right, left) wheel speeds',
          ('plant_simulator',), unit='rad/s', read_only=True, scenario='initial_wheel_speeds'),
    Entry('max_substep', 1e-3, 'largest RK4 substep', ('plant_simulator',), unit='s',
          low=1e-6, high=0.1, scenario='max_substep'),
    Entry('events.time', NoDefault(float, True), 'times of scheduled pose perturbations',
          ('plant_simulator',), unit='s', read_only=True, scenario='events'),
    Entry('events.field', NoDefault(str, True), 'perturbed field of each event',
          ('plant_simulator',), read_only=True, choices=POSE_FIELDS, scenario='events'),
    Entry('events.value', NoDefault(float, True), 'new value (set) or increment (add) of each '
          'event', ('plant_simulator',), unit='m or rad', read_only=True, scenario='events'),
    Entry('events.mode', NoDefault(str, True), 'mode of each event (unset: all set)',
          ('plant_simulator',), read_only=True, choices=EVENT_MODES, scenario='events'),
    Entry('pose_noise_std', [0.0, 0.0, 0.0], 'standard deviation of the Gaussian noise added '
          'to the measured (x, y, yaw)', ('plant_simulator',), unit='m, m, rad'),
    Entry('noise_seed', 0, 'seed of the measurement noise', ('plant_simulator',), low=0,
          high=2 ** 31 - 1, read_only=True),
    _expected('pose', 2, 'plant_simulator', 'pose subscribers to wait for before the first '
              'step (lockstep)'),
    _expected('ground_truth', 0, 'plant_simulator', 'ground-truth subscribers to wait for '
              'before the first step (lockstep)'),
    _expected('clock', 0, 'plant_simulator', '/clock subscribers (the nodes on use_sim_time) '
              'to wait for before the first step (lockstep; with pose latency the controller '
              "takes each period's time from /clock)"),
    Entry('command_timeout', 0.2, 'real time: with no effort command for this long, apply '
          'zero torque until one comes (0: never); a stamped torque computed from a pose older '
          'than this is dropped', ('plant_simulator',), unit='s', low=0.0, high=60.0),
    Entry('command_input', 'stamped', 'real time: the torques applied, wheel_torque (stale '
          'ones dropped) or effort_controller/commands (unstamped: every one applied)',
          ('plant_simulator',), read_only=True, choices=COMMAND_INPUTS),
    Entry('lockstep.resend_period', 1.0, 'publish the current pose again after this long '
          'without a torque (lockstep)', ('plant_simulator',), unit='s', low=0.01, high=60.0),
    Entry('lockstep.clock_period', 0.05, 'simulated time between /clock messages in lockstep '
          '(0: every step); each one costs a delivery to every use_sim_time node',
          ('plant_simulator',), unit='s', low=0.0, high=10.0),
    Entry('pose_latency', 0.0, "delay from a pose's sampling time (its stamp) to its "
          'publication (real time: to within the 1 ms of the delivery timer); in lockstep the '
          'loop takes, each period, the newest pose published by then (as ofc-sim --mode '
          'sampled)', ('plant_simulator',), unit='s', low=0.0, high=MAX_POSE_LATENCY,
          scenario='pose_latency'),
    Entry('pose_latency_jitter', 0.0, 'extra delay of each pose, uniform in [0, '
          'pose_latency_jitter] and drawn from latency_seed; poses may then arrive out of '
          'order', ('plant_simulator',), unit='s', low=0.0, high=MAX_POSE_LATENCY,
          scenario='pose_latency_jitter'),
    Entry('latency_seed', 0, 'seed of the latency jitter', ('plant_simulator',), low=0,
          high=2 ** 31 - 1, read_only=True, scenario='latency_seed'),
    Entry('computation_delay', False, 'real time: apply each torque from the first period '
          'after it arrives, as an embedded loop does (lockstep applies each torque from its '
          "stamp; set the controller's computation_delay)", ('plant_simulator',)),
    # The plant's disturbance (ofc_robot/disturbance.py, docs/derivations.md section 17): none
    # by default.
    _disturbance('slope_angle', 0.0, 'tilt of the ground', 'rad', 0.0, 1.5),
    _disturbance('slope_direction', 0.0, 'odom-frame direction in which the ground rises',
                 'rad', -1e3, 1e3),
    _disturbance('coulomb_torque', [0.0, 0.0], 'Coulomb friction torque of the right and left '
                 'wheel, >= 0', 'N m'),
    _disturbance('coulomb_speed', 0.05, "wheel speed over which the friction's smooth sign "
                 'goes from -1 to 1, > 0', 'rad/s', 1e-6, 1e3),
    _disturbance('bias_torque', [0.0, 0.0], 'constant torque on the right and left wheel (a '
                 "motor's offset)", 'N m'),
    # observer
    Entry('method', 'rk4-foh', 'discretization', ('observer',), choices=OBSERVER_METHODS,
          scenario='observer_method'),
    Entry('init_mode', 'given', 'initial estimate: initial_estimate, or the first pose with '
          'X_hat = 0', ('observer',), read_only=True, choices=INIT_MODES),
    Entry('initial_estimate', [0.0, 0.0, 0.0, 0.0, 0.0], 'initial (x_hat, y_hat, phi_hat, '
          'X_hat_1, X_hat_2) for init_mode given', ('observer',), unit='m, m, rad, -, -',
          read_only=True, scenario='initial_estimate'),
    _expected('state_estimate', 0, 'observer', 'state_estimate subscribers to wait for before '
              'the first estimate'),
    _expected('observer_state', 0, 'observer', 'observer_state subscribers to wait for before '
              'the first estimate'),
    Entry('max_gap', 0.5, 'after a gap between poses longer than this, start again from the '
          'pose (init as first_pose) instead of integrating across it', ('observer',),
          unit='s', low=1e-3, high=1e6),
    Entry('torque_source', 'command', "torque integrated: the controller's command "
          '(wheel_torque) or the effort measured by the robot (joint_states)', ('observer',),
          read_only=True, choices=TORQUE_SOURCES),
    # controller: the gains of (26), (28), (30), Section V values.
    _gain('c1', 2.0, 'm/s'),
    _gain('c2', 2.0, '1/s'),
    _gain('c3', 2.0, '1/s'),
    _gain('c4', 2.0, '1/s'),
    _gain('delta_v', 0.1, 's/m^2'),
    _gain('delta_w', 0.1, 's/m^2'),
    _gain('lambda1', 0.5, 's/m'),
    _gain('lambda2', 0.1, '1'),
    _gain('lambda3', 0.5, 'rad/s'),
    Entry('v_d_max', 1.0, 'largest |v_d| the gains are checked for: lambda1 v_d_max + lambda2 '
          '< 1; a faster reference is rejected (> 0)', ('controller',), unit='m/s',
          low=POSITIVE[0], high=1e3),
    _expected('wheel_torque', 0, 'controller', 'wheel_torque subscribers to wait for before '
              'the first torque'),
    _expected('tracking_start', 2, 'controller', 'tracking_start subscribers (the reference '
              'and the observer) to wait for, at most discovery.timeout, before announcing the '
              'start (real time): a late subscriber learns t = 0 late'),
    Entry('pose_timeout', 0.1, 'real time: with no pose or estimate for this long, command '
          'zero torque until they return (0: never); also the longest latency compensation '
          "from a pose's stamp", ('controller',), unit='s', low=0.0, high=60.0),
    Entry('resume_ramp', 0.5, 'after a dropout, an emergency stop or a re-activation, and for a '
          "first pose more than pose_timeout after the reference's t = 0 (a restart), fade "
          'the torque in over this time', ('controller',), unit='s', low=0.0, high=60.0),
    Entry('sampling_scheme', 'midpoint', 'sampled-data scheme: midpoint evaluates the law at '
          'the middle of the hold on the predicted state (second order in the period), zoh '
          'where the torque starts to act (ofc_robot.sampled)', ('controller',),
          choices=SAMPLING_SCHEMES, scenario='sampling_scheme'),
    Entry('latency_compensation', True, 'predict the state from the pose stamp to the time '
          'the torque acts, with the observer model and the torques sent (needs stamps at the '
          "sampling time, clocks synchronized with the robot's); false: the newest pose "
          'counts as taken when the torque acts', ('controller',),
          scenario='latency_compensation'),
    Entry('computation_delay', False, 'the torque computed at t_k acts from t_(k+1), one '
          'period later, as on an embedded loop: stamped and predicted so (set the '
          'plant_simulator parameter of the same name too)', ('controller',),
          scenario='computation_delay'),
    # reference: the profile (2); each field's default depends on the type (per_type).
    Entry('profile.type', 'parking', 'profile (a profile.* field that this type does not '
          'take is refused, as ofc-sim refuses it)', ('reference',), choices=PROFILE_TYPES,
          scenario='profile'),
    _profile('speed', 'speed (tanh_stop: half the initial speed)', 'm/s', -100.0, 100.0,
             {'tanh_stop': 0.5, 'line': 0.5, 'circle': 0.5, 'figure_eight': 0.3}),
    _profile('t_s', 'tanh_stop: time at which it slows down', 's', -1e6, 1e6,
             {'tanh_stop': 20.0}),
    _profile('radius', 'circle: radius, > 0 turns left', 'm', -1e6, 1e6, {'circle': 2.0}),
    _profile('yaw_rate', 'spin: yaw rate', 'rad/s', -100.0, 100.0, {'spin': 0.2}),
    _profile('period', 'figure_eight: time of one lap', 's', 0.0, 1e6,
             {'figure_eight': 40.0}),
    _profile('v_d', 'expression: v_d as a formula in t (needed)', 'm/s', None, None,
             {'expression': REQUIRED}, str),
    _profile('w_d', 'expression: w_d as a formula in t (needed)', 'rad/s', None, None,
             {'expression': REQUIRED}, str),
    _profile('v_d_max', 'expression: bound on |v_d| for the check of the gains (unset: the '
             'largest |v_d| on a grid of the formula)', 'm/s', 0.0, 1e3,
             {'expression': OPTIONAL}),
    # profile.type goals (ofc_robot.planning): goals and a path, each applied at its time (the
    # node takes more on goal_pose and path); the limits of every plan are planning.*.
    _goals('goals.time', 'goals: time at which each scheduled goal is given (ofc-sim and the '
           'node alike)', 's', array=True),
    _goals('goals.x', 'goals: x of each scheduled goal', 'm', array=True),
    _goals('goals.y', 'goals: y of each scheduled goal', 'm', array=True),
    _goals('goals.yaw', 'goals: yaw of each scheduled goal', 'rad', array=True),
    _goals('path.time', 'goals: time at which the scheduled path is given', 's', 0.0, 1e9),
    _goals('path.x', 'goals: x of each point of the scheduled path', 'm', array=True),
    _goals('path.y', 'goals: y of each point of the scheduled path', 'm', array=True),
    _goals('path.yaw', "goals: heading at the scheduled path's last point (unset: along its "
           'last chord)', 'rad', -1e6, 1e6),
    Entry('initial_pose', [0.0, 0.0, 0.0], 'pose of the virtual robot at t = 0',
          ('reference',), unit='m, m, rad', scenario='reference_pose'),
    Entry('initial_pose_mode', 'given', 'where the virtual robot starts: initial_pose, or the '
          'first valid pose, which starts it (start_mode first_pose in real time): a robot '
          'waiting for goals holds where it is', ('reference',), read_only=True,
          choices=INIT_MODES),
    # reference: the limits of every plan to a goal or along a path (ofc_robot.planning).
    _planning('max_speed', 0.5, 'largest |v_d| of a plan; lambda1 max_speed + lambda2 < 1',
              'm/s'),
    _planning('max_acceleration', 0.5, 'largest |v_d_dot| of a plan', 'm/s^2'),
    _planning('max_jerk', 1.0, 'largest |v_d_ddot| of a plan', 'm/s^3'),
    _planning('max_yaw_rate', 1.0, 'largest |w_d| of a plan', 'rad/s'),
    _planning('max_lateral_acceleration', 0.3, 'largest |kappa| v_d^2 of a plan', 'm/s^2'),
    _planning('max_yaw_acceleration', 1.0, 'largest |w_d_dot| of a turn on the spot, and of '
              'kappa_s v_d^2 when driving', 'rad/s^2'),
    _planning('max_yaw_jerk', 2.0, 'largest yaw jerk of a turn on the spot', 'rad/s^3'),
    Entry('planning.allow_reverse', True, 'plans may drive backwards (v_d < 0) where that is '
          'shorter', ('reference',), scenario='planning.allow_reverse'),
    Entry('planning.allow_spin', True, 'plans may turn on the spot (v_d = 0) where that is '
          'shorter', ('reference',), scenario='planning.allow_spin'),
    _planning('max_goal_distance', 50.0, 'goals and path points further than this from the '
              'reference are refused', 'm'),
    _planning('path_tolerance', 0.04, 'a path is simplified, and its corners blended, within '
              'this distance of it', 'm'),
    _planning('torque_limit', 160.0, 'per-wheel torque that a plan may need on the nominal '
              'model (the inverse dynamics of ofc-check); a plan that needs more is slowed '
              'down until it does not; below torque_limit (the reference refuses it at or '
              'above): correcting errors needs the rest', 'N m'),
    # reference: recovery at rest.
    Entry('recovery.enabled', False, 'when the robot rests on its goal and is displaced beyond '
          "a threshold, plan from the measured pose back to the goal; false: the paper's pure "
          'regulation of the fixed pose', ('reference',), scenario='recovery.enabled'),
    Entry('recovery.position_threshold', 0.05, 'displacement from the goal that starts a '
          'recovery', ('reference',), unit='m', low=1e-6, high=1e3,
          scenario='recovery.position_threshold'),
    Entry('recovery.yaw_threshold', 0.0873, 'heading error (5 degrees) that starts a recovery',
          ('reference',), unit='rad', low=1e-6, high=math.pi,
          scenario='recovery.yaw_threshold'),
    Entry('recovery.confirmations', 5, 'consecutive poses, each passing the pose checks '
          '(max_pose_jump, max_yaw_rate, ...), that must all lie beyond a threshold before a '
          'recovery starts: one bad pose never moves the reference', ('reference',), low=1,
          high=1000, scenario='recovery.confirmations'),
    Entry('recovery.settle_time', 1.0, 'the plan must have rested on its goal this long before '
          'a recovery (a robot still converging is not replanned)', ('reference',), unit='s',
          low=0.0, high=1e3, scenario='recovery.settle_time'),
    Entry('horizon', 0.5, 'span of each published preview, from half of it back; in real time '
          'half of it less one preview point must exceed publish_period, so that each '
          'preview reaches past the next', ('reference',), unit='s',
          low=0.01, high=60.0),
    Entry('preview_step', 0.0, 'spacing of the preview points; 0: half the control period '
          '(lockstep needs it: the controller then finds exactly each period and the middle '
          'of each, where the midpoint scheme reads the reference)', ('reference',), unit='s',
          low=0.0, high=10.0),
    Entry('publish_period', 0.1, 'time between previews in real time', ('reference',),
          unit='s', low=0.001, high=60.0),
    Entry('start_mode', 'controller', 'time origin: t = 0 at the pose from which the controller '
          'can drive (its tracking_start), at the stamp of the first valid pose, at '
          'start_time, or when ~/start is called (lockstep: 0 for controller and first_pose)',
          ('reference',),
          read_only=True, choices=START_MODES),
    Entry('start_time', -1.0, 'start_mode start_time: clock time at which t = 0, to the '
          'microsecond (negative: unset)', ('reference',), unit='s', low=-1.0, high=1e10,
          read_only=True),
    Entry('replan_lead', 1.0, 'real time: a goal, path or cancel takes effect this long after '
          'it arrives, its plan computed meanwhile while the previews go on with the current '
          'plan (a plan later than that still takes effect, late, with a WARN); in lockstep '
          'it is planned at once and takes effect at the next preview point; 0 is refused in '
          'real time with profile.type goals or recovery', ('reference',),
          unit='s', low=0.0, high=60.0),
    Entry('resume.enabled', True, 'a reference started again (after kill -9, a crash, '
          'SIGTERM or Ctrl-C) resumes the plan it ran (t = 0 and the requests it had '
          'accepted, from its record) if the first valid pose lies strictly nearer that plan '
          'now, in x, y and yaw, than a new start; every exit keeps the record, and ~/reset '
          'deletes it only where it resets (start_mode service, and first_pose in real '
          'time); with start_mode controller or start_time, and first_pose in lockstep, '
          '~/reset answers nothing to reset and keeps it: delete resume.file, or set this '
          'false; false: always start anew (the record is neither read nor written)',
          ('reference',), read_only=True),
    Entry('resume.file', '', 'record of the running plan (written at the start and at each '
          'accepted request); empty: $ROS_HOME/ofc/NODE.ROS_DOMAIN_ID.json (ROS_HOME: '
          '~/.ros when unset)', ('reference',), read_only=True),
)


def entries(node=None):
    """
    Return the schema's entries, or those that one node declares.

    Parameters
    ----------
    node : str, optional
        One of :data:`NODES`.

    Returns
    -------
    tuple of Entry
        In the schema's order.

    """
    if node is None:
        return SCHEMA
    if node not in NODES:
        raise ValueError(f'node must be one of {NODES}, got {node!r}')
    return tuple(entry for entry in SCHEMA if node in entry.nodes)


def entry(name, node=None):
    """
    Return the entry of one parameter.

    Parameters
    ----------
    name : str
        Dotted name.
    node : str, optional
        The node, where several nodes declare parameters of that name with different meanings
        (``initial_pose``, ``computation_delay``).

    Returns
    -------
    Entry
        The entry.

    """
    found = [e for e in SCHEMA if e.name == name and (node is None or node in e.nodes)]
    if len(found) != 1:
        raise ValueError(f'the schema has {len(found)} parameters {name!r}'
                         + (f' of node {node!r}' if node else '; name the node'))
    return found[0]


def default(name, node=None):
    """Return the default of one parameter (a copy of a list); see :func:`entry`."""
    value = entry(name, node).default
    if isinstance(value, NoDefault):
        raise ValueError(f'parameter {name!r} has no default')
    return list(value) if isinstance(value, list) else value


def profile_fields():
    """Return ``{profile type: names of its fields}``, the fields the node declares."""
    return {kind: tuple(profile_defaults(kind)) for kind in PROFILE_TYPES}


def profile_defaults(kind):
    """
    Return the default of each field of a profile type, :data:`REQUIRED` where it has none.

    Parameters
    ----------
    kind : str
        One of :data:`PROFILE_TYPES`.

    Returns
    -------
    dict
        ``{field: default}`` of every field the type takes.

    """
    return {e.name.split('.', 1)[1]: e.per_type[kind] for e in SCHEMA
            if e.per_type and kind in e.per_type}


def profile_default(kind, name):
    """Return the default of one field of a profile type."""
    return profile_defaults(kind)[name]


def scenario_entries(section):
    """
    Return the entries that the library's scenario reads from one section of a file.

    Parameters
    ----------
    section : str
        ``/**`` or one of :data:`NODES`.

    Returns
    -------
    tuple of Entry
        The entries with a ``scenario`` field.

    """
    if section == SHARED:
        return tuple(e for e in SCHEMA if e.scenario and e.shared)
    return tuple(e for e in SCHEMA if e.scenario and not e.shared and e.nodes == (section,))


def one_value_names():
    """Return the names of the entries that every node must run on the same value of."""
    return frozenset(e.name for e in SCHEMA if e.one_value)


def is_shared_section(section):
    """Return whether a parameter file's section applies to every node (``/**``, ``/ns/*``)."""
    return str(section).rsplit('/', 1)[-1] in ('*', '**')
