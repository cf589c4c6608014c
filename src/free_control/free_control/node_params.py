"""The controller's and the pressure schedule's parameters as plain data (no rclpy).

The nodes declare them from these tables (``free_common.params.declare_table``) and the
front end checks ``--set controller.kp=…`` against the same tables before anything starts
(``free_bringup.graph.config``).  Live parameters are applied by the node's callback; the
``read_only`` ones are fixed at start-up (the parameter service refuses later sets).
"""
from free_common.contract import DEFAULT_SENSOR_TIMEOUT
from free_common.param_table import HOT_LOOP_PARAMS, Param
from free_common.units import PSI
from free_control.pid import AntiWindup, DerivativeMode

P = Param

# live: the gains (free_control.controller_node._GAIN_PARAMS) and sensor_timeout
CONTROLLER_LIVE = (
    P('kp', 10342.0, 'proportional gain K_p, Pa/rad', lo=0.0, hi=1e8),
    P('ki', 94803.0, 'integral gain K_i, Pa/(rad s)', lo=0.0, hi=1e9),
    P('kd', 0.0, 'derivative gain K_d, Pa s/rad', lo=0.0, hi=1e7),
    P('p_max', 10.0 * PSI, 'output clamp (the driver clamps too), Pa', lo=0.0, hi=145.0 * PSI),
    P('anti_windup', 'conditional', 'anti-windup mode', choices=tuple(m.value for m in AntiWindup)),
    P('derivative_mode', 'measurement', 'derivative on measurement or error',
      choices=tuple(m.value for m in DerivativeMode)),
    P('derivative_filter_time_constant', 0.0, 'low-pass on the derivative, s', lo=0.0, hi=10.0),
    P('tracking_time_constant', 0.0, 'back-calculation tracking time constant (0: auto), s', lo=0.0, hi=100.0),
    P('i_min', 0.0, 'integral-term clamp low (integral_clamp mode), Pa', lo=-1e7, hi=1e7),
    P('i_max', 10.0 * PSI, 'integral-term clamp high (integral_clamp mode), Pa', lo=-1e7, hi=1e7),
    P('feedforward_gain', 0.0, 'scale of the static model feed-forward (0: off, 1: full)', lo=0.0, hi=2.0),
    P('sensor_timeout', DEFAULT_SENSOR_TIMEOUT,
      'IMU silence that trips a fault, s (default 0.5; '
      'the graphs derive it from their IMU rate: free_common.contract.sensor_timeout_for)', lo=0.001, hi=60.0),
)

CONTROLLER_FIXED = tuple(P(*a, **dict(k, read_only=True)) for a, k in (
    (('params_set', 'thesis_sec6_2_40deg', 'FREE parameter set (feed-forward, auto direction)'), {}),
    (('params_file', '', 'YAML with parameter sets (empty: package default)'), {}),
    (('winding_handedness', 'auto',
      "fiber winding handedness: 'left' (Γ<0, turns positive under pressure), 'right', "
      "or 'auto' (from the parameter set's signed Γ)"), {'choices': ('auto', 'left', 'right')}),
    (('trigger', 'timer', 'timer (rig, realtime) or sample (lockstep)'), {'choices': ('timer', 'sample')}),
    (('rate', 500.0, 'control rate in timer mode, Hz'), {'lo': 1.0, 'hi': 10000.0}),
    (('rotation_axis', [0.0, 0.0, 1.0], 'FREE axis in the IMU frame'), {}),
    (('long_period_factor', 25.0, 'a control period longer than this many nominal '
      'periods and 0.1 s (a stopped process) is not integrated over'), {'lo': 1.5, 'hi': 1000.0}),
    (('saturation_tolerance', 0.5 * PSI, 'driver-side saturation: command above the '
      'measured pressure by more than this (Pa; 0: off) ...'), {'lo': 0.0, 'hi': 145.0 * PSI}),
    (('saturation_time', 0.25, '... for this long (s) holds the integrator at the '
      'driver limit (anti-windup on the measured pressure)'), {'lo': 0.01, 'hi': 60.0}),
    (('range_fault_margin', 1.0, 'a rotation this far outside the reachable range (rad) is a plant '
      'fault: 0 Pa, FAULT until ~/enable'), {'lo': 0.0, 'hi': 1000.0}),
    (('response_timeout', 2.0, 'command at its upper limit this long (s; 0: off) without the rotation '
      'following is a plant fault'), {'lo': 0.0, 'hi': 600.0}),
    (('response_min_motion', 0.05, '... following: at least this much rotation towards the reference '
      'meanwhile, rad'), {'lo': 0.0, 'hi': 100.0}),
    # operator commands over a link (free_control.link, docs/deployment.md)
    (('command_max_age', 0.0, 'a rotation_setpoint / rotation_trajectory published longer ago than this '
      '(DDS source timestamp vs receive time, s) is refused as late and counted (0: off; the rig '
      'configs set it)'), {'lo': 0.0, 'hi': 60.0}),
    (('clock_tolerance', 0.05, "how far the operator host's clock may differ from the rig's, s "
      '(chrony/NTP); a command stamped further in the future is refused'), {'lo': 0.0, 'hi': 10.0}),
    (('operator_timeout', 0.0, 'the operator heartbeat (/operator/heartbeat) silent this long, once heard, '
      '→ link_loss_policy, s (0: off; the rig configs set it)'), {'lo': 0.0, 'hi': 600.0}),
    (('link_loss_policy', 'vent', 'on operator link loss: hold (keep the set-point), safe (go to '
      'safe_rotation) or vent (0 Pa, FAULT until ~/enable)'), {'choices': ('hold', 'safe', 'vent')}),
    (('safe_rotation', 0.0, "the 'safe' policy's set-point, rad"), {'lo': -100.0, 'hi': 100.0}),
))

CONTROLLER = CONTROLLER_LIVE + CONTROLLER_FIXED + HOT_LOOP_PARAMS

PRESSURE_SCHEDULE = (
    P('trigger', 'timer', 'timer (realtime, rig) or sample (lockstep)', choices=('timer', 'sample'), read_only=True),
    P('rate', 100.0, 'command rate in timer mode, Hz', lo=1.0, hi=10000.0, read_only=True),
    P('p_max', 10.0 * PSI, 'command clamp (the driver clamps too), Pa', lo=0.0, hi=145.0 * PSI, read_only=True),
)
