"""The bench's QoS profiles (the topic contract's QoS half; names in :mod:`free_common.contract`).

Define a profile here once and use it by name: no node builds its own copy.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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

# Timed programs (rotation_trajectory, pressure_schedule): latched, and deep enough that a
# controller starting late still gets every program an experiment script queued.
SCHEDULE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# /clock from the lockstep simulator or the player.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

# /diagnostics (REP 107 aggregator-compatible: reliable, volatile).
DIAG_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

# /operator/heartbeat: liveness only, the newest one counts (a retransmitted old one says nothing)
HEARTBEAT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)

# Camera images (camera/image_raw, camera/camera_info): reliable like the rest of the bench,
# but 30 deep instead of 1000 (a 640x480 mono8 frame is 300 kB; 30 frames = 1 s at 30 Hz of
# reader stall before the oldest is overwritten).
IMAGE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=30,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


# The live monitoring feed (contract.LIVE): best effort, keep last 10.  A monitor that falls
# behind loses feed rows, never makes the recorder wait (the recorder must never lose a
# recording because of a monitor); 10 rows = 0.2 s at 50 Hz of a reader's stall.
LIVE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

def latest_qos(depth: int = 1) -> QoSProfile:
    """Reliable, volatile, keep-last ``depth``: for consumers that want the *newest* samples
    and must not build up a backlog (the simulated camera renders the latest sim/state; a
    camera tracker that falls behind skips to the newest frame instead of lagging)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
