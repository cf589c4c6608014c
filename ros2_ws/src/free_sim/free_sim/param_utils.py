"""Declaring ROS parameters with descriptors and ranges in one line each."""
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def declare(node, name, default, description, *, lo=None, hi=None, read_only=False, choices=None):
    """Declare ``name`` with a descriptor; numeric ranges are enforced by rclpy itself."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(choices)
    if lo is not None or hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**31),
                                               to_value=int(hi if hi is not None else 2**31 - 1), step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo if lo is not None else -1e300),
                to_value=float(hi if hi is not None else 1e300), step=0.0)]
    value = node.declare_parameter(name, default, desc).value
    if choices and value not in choices:
        raise ValueError(f'parameter {name}={value!r} must be one of {choices}')
    return value
