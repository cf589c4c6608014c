"""The topic contract of DESIGN.md in code: names, QoS and message helpers shared by nodes.

Every bench node imports its topic names and QoS from here so that simulator, drivers,
controller and recorder cannot drift apart.  Names are relative: a node runs in the
channel namespace ``/free<i>`` (default ``/free0``).

QoS (:mod:`free_common.qos`): everything on the bench is *reliable*, volatile, keep-last 1000.  On loopback
reliable costs nothing measurable against best effort, the lockstep simulator relies on
every command arriving, and the recorder must not lose samples: a reliable writer with
keep-last N overwrites samples a slow reader has not acknowledged yet, so N must cover
the longest stall of a reader (1000 samples = 2 s at 500 Hz; measured stalls of the
recorder under load were ~0.6 s with depth 10 losing data).  A best-effort subscriber
(e.g. a lab's rviz) still matches a reliable publisher.
"""

# per-channel topics (relative names)
PRESSURE_CMD = 'pressure_cmd'          # sensor_msgs/FluidPressure, gauge Pa
PRESSURE = 'pressure'                  # sensor_msgs/FluidPressure, gauge Pa (regulator feedback)
IMU = 'imu/data'                       # sensor_msgs/Imu (REP 145)
ROTATION = 'rotation'                  # sensor_msgs/JointState ['rotation']
REFERENCE = 'reference'                # sensor_msgs/JointState ['rotation']
ROTATION_SETPOINT = 'rotation_setpoint'        # std_msgs/Float64, rad
ROTATION_TRAJECTORY = 'rotation_trajectory'    # trajectory_msgs/JointTrajectory
# the operator host's liveness (std_msgs/Header, stamp = its wall clock, frame_id = its host
# name), published by the console; a rig controller with operator_timeout > 0 applies its
# link-loss policy when it stops (free_control.link, docs/deployment.md)
OPERATOR_HEARTBEAT = '/operator/heartbeat'
OPERATOR_HEARTBEAT_PERIOD = 0.1                 # s
SIM_STATE = 'sim/state'                # sensor_msgs/JointState ['extension', 'rotation']
EXTENSION = 'extension'                # sensor_msgs/JointState ['extension']
CONTROLLER_STATE = 'controller/state'  # sensor_msgs/JointState, PID terms (see free_control)
PRESSURE_SCHEDULE = 'pressure_schedule'  # trajectory_msgs/JointTrajectory ['pressure'], open-loop
                                         # program: stamped start, levels held (free_control.pressure_program)

# camera tracking (docs/camera.md).  The camera's measurements get their own
# names so that they never collide with the simulator's ``extension`` mirror or the
# controller's ``rotation``; stamps are the frame's exposure stamp (not the arrival time).
CAMERA_IMAGE = 'camera/image_raw'      # sensor_msgs/Image (mono8 by default), IMAGE_QOS
CAMERA_INFO = 'camera/camera_info'     # sensor_msgs/CameraInfo (from the calibration YAML)
CAMERA_ROTATION = 'camera/rotation'    # sensor_msgs/JointState ['rotation'], φ (rad) vs the calibrated zero
CAMERA_EXTENSION = 'camera/extension'  # sensor_msgs/JointState ['extension'], s (m) vs rest
CAMERA_CAP_POSE = 'camera/cap_pose'    # geometry_msgs/PoseWithCovarianceStamped: position.z = s,
                                       # orientation = rotation φ about z; covariance[14] = var s,
                                       # covariance[35] = var φ (the per-sample confidence);
                                       # nothing is published for a frame where the cap is not found
CAMERA_QUALITY = 'camera/quality'      # sensor_msgs/JointState ['quality', 'valid'] for every frame of the
                                       # video-tracking modes (line/side/aruco): quality 0..1, valid 1/0
IMU_FUSED = 'imu/fused'                # sensor_msgs/Imu: imu/data with the camera-corrected twist
                                       # (same stamps, one per imu/data sample; orientation_covariance[8]
                                       # = var φ); a controller remaps imu/data:=imu/fused to use it
FUSION_STATE = 'fusion/state'          # sensor_msgs/JointState ['rotation', 'imu_offset']: fused φ and the
                                       # estimated IMU offset (position), φ̇ and drift rate (velocity)
JOINT_IMU_OFFSET = 'imu_offset'

# Live monitoring feed (free_common.live_feed): the recorder publishes, per channel
# that it records, one decimated aggregate of the console's seven 500 Hz topics at
# ``live_rate`` (50 Hz), only while someone subscribes.  A monitoring topic, not a joint:
# names in JointState.name, values in position (SI units), header.stamp = the newest source
# sample's stamp, NaN = source not received or its newest sample > LIVE_MAX_AGE s older.
# Not recorded by default (a copy of what the bag already holds).
LIVE = 'live'                          # sensor_msgs/JointState, LIVE_FIELDS, LIVE_QOS
LIVE_FIELDS = ('rotation', 'reference', 'pressure_cmd', 'pressure', 'extension',
               'p_term', 'i_term', 'd_term', 'feedforward', 'mode',     # controller/state[2:6], [9]
               'q_w', 'q_x', 'q_y', 'q_z')                              # imu/data orientation
LIVE_SOURCES = (ROTATION, REFERENCE, PRESSURE_CMD, PRESSURE, EXTENSION, CONTROLLER_STATE, IMU)
LIVE_SOURCE_RE = r'^/free(\d+)/(rotation|reference|pressure_cmd|pressure|extension|controller/state|imu/data)$'
LIVE_TOPIC_RE = r'^/free\d+/live$'
LIVE_MAX_AGE = 1.0                     # s (stamp time) behind the newest source sample: NaN

JOINT_ROTATION = 'rotation'
JOINT_EXTENSION = 'extension'
JOINT_PRESSURE = 'pressure'            # joint of pressure_schedule, Pa

# QoS profiles live in free_common.qos (rclpy); ``contract.BENCH_QOS`` etc. still work,
# imported on first use so that this module stays importable without rclpy (bag analysis).
_QOS_NAMES = ('BENCH_QOS', 'COMMAND_LATCHED_QOS', 'SCHEDULE_QOS', 'CLOCK_QOS', 'DIAG_QOS', 'IMAGE_QOS',
              'LIVE_QOS', 'HEARTBEAT_QOS')


def __getattr__(name):
    if name in _QOS_NAMES:
        from free_common import qos
        return getattr(qos, name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def channel_namespace(channel: int) -> str:
    """Namespace of actuator channel ``channel`` (0-3): ``/free<channel>``."""
    if not 0 <= int(channel) <= 15:
        raise ValueError(f'channel {channel} out of range 0..15')
    return f'/free{int(channel)}'


# Sensor-silence timeouts (controller ``sensor_timeout``): SENSOR_TIMEOUT_PERIODS periods of
# the IMU, never below SENSOR_TIMEOUT_MIN.  10 periods of a 100 Hz IMU (0.1 s) tripped
# "IMU silent" on a loaded 2-core machine, and so did 0.25 s while a launched graph was
# starting (a 0.35 s stall of the simulator); a dead sensor is still caught within 0.5 s
# at 50 Hz and faster (the regulator driver's command watchdog vents independently).
SENSOR_TIMEOUT_PERIODS = 25
SENSOR_TIMEOUT_MIN = 0.5    # s: start-up and scheduler stalls of 0.1-0.4 s were seen at any IMU rate
DEFAULT_IMU_RATE = 100.0    # Hz: the slowest IMU default on the bench (BNO055 NDOF, emulators)


def sensor_timeout_for(imu_rate_hz: float) -> float:
    """Default sensor-silence timeout for an IMU publishing at ``imu_rate_hz``, s."""
    rate = float(imu_rate_hz) if imu_rate_hz and imu_rate_hz > 0 else DEFAULT_IMU_RATE
    return max(SENSOR_TIMEOUT_MIN, SENSOR_TIMEOUT_PERIODS / rate)


DEFAULT_SENSOR_TIMEOUT = sensor_timeout_for(DEFAULT_IMU_RATE)   # 0.5 s
