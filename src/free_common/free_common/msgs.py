"""Small builders for the contract's messages (shared by simulator, drivers, controller)."""
from builtin_interfaces.msg import Time
from sensor_msgs.msg import FluidPressure, JointState


def stamp_from_ns(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def fluid_pressure(stamp, pressure_pa: float, frame_id: str = '', variance: float = 0.0) -> FluidPressure:
    msg = FluidPressure()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.fluid_pressure = float(pressure_pa)
    msg.variance = float(variance)
    return msg


def joint_state(stamp, names, positions, velocities=(), efforts=()) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(x) for x in positions]
    msg.velocity = [float(x) for x in velocities]
    msg.effort = [float(x) for x in efforts]
    return msg
