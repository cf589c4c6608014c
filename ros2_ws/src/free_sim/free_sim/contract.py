"""The topic contract of DESIGN.md in code: names, QoS and message helpers shared by nodes.

Every bench node imports its topic names and QoS from here so that simulator, drivers,
controller and recorder cannot drift apart.  Names are relative: a node runs in the
channel namespace ``/free<i>`` (default ``/free0``).

QoS: everything on the bench is *reliable*, volatile, keep-last 1000.  On loopback
reliable costs nothing measurable against best effort, the lockstep simulator relies on
every command arriving, and the recorder must not lose samples: a reliable writer with
keep-last N overwrites samples a slow reader has not acknowledged yet, so N must cover
the longest stall of a reader (1000 samples = 2 s at 500 Hz; measured stalls of the
recorder under load were ~0.6 s with depth 10 losing data).  A best-effort subscriber
(e.g. a lab's rviz) still matches a reliable publisher.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# per-channel topics (relative names)
PRESSURE_CMD = 'pressure_cmd'          # sensor_msgs/FluidPressure, gauge Pa
PRESSURE = 'pressure'                  # sensor_msgs/FluidPressure, gauge Pa (regulator feedback)
IMU = 'imu/data'                       # sensor_msgs/Imu (REP 145)
ROTATION = 'rotation'                  # sensor_msgs/JointState ['rotation']
REFERENCE = 'reference'                # sensor_msgs/JointState ['rotation']
ROTATION_SETPOINT = 'rotation_setpoint'        # std_msgs/Float64, rad
ROTATION_TRAJECTORY = 'rotation_trajectory'    # trajectory_msgs/JointTrajectory
SIM_STATE = 'sim/state'                # sensor_msgs/JointState ['extension', 'rotation']
EXTENSION = 'extension'                # sensor_msgs/JointState ['extension']
CONTROLLER_STATE = 'controller/state'  # sensor_msgs/JointState, PID terms (see free_control)
PRESSURE_SCHEDULE = 'pressure_schedule'  # trajectory_msgs/JointTrajectory ['pressure'], open-loop
                                         # program: stamped start, levels held (free_control.pressure_program)

JOINT_ROTATION = 'rotation'
JOINT_EXTENSION = 'extension'
JOINT_PRESSURE = 'pressure'            # joint of pressure_schedule, Pa

BENCH_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Commands that must survive a late-joining subscriber (the last set-point / trajectory).
COMMAND_LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def channel_namespace(channel: int) -> str:
    """Namespace of actuator channel ``channel`` (0-3): ``/free<channel>``."""
    if not 0 <= int(channel) <= 15:
        raise ValueError(f'channel {channel} out of range 0..15')
    return f'/free{int(channel)}'
