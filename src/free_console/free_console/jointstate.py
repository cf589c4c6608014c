"""Raw-CDR decoding of the sensor_msgs/JointState fields the console plots (no rclpy).

rclpy's JointState deserialisation costs tens of µs a message, so the console reads
``position`` / ``velocity`` straight from the serialized bytes.  The decoder lives in
:mod:`free_common.cdr` (the recorder's live feed uses it too); this name stays for the
console's imports.
"""
from free_common.cdr import decode_joint_state

__all__ = ['decode_joint_state']
