"""Declaring ROS parameters with descriptors and ranges in one line each (every node).

:func:`declare` sets the descriptor (description, numeric range enforced by rclpy itself,
``read_only``, allowed choices); :class:`ParamHelper` adds a set-parameters check that
refuses bad choices and start-up-only parameters on later sets too.
"""
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult


def declare(node, name, default, description, *, lo=None, hi=None, read_only=False, choices=None):
    """Declare ``name`` with a descriptor; numeric ranges are enforced by rclpy itself."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(map(str, choices))
    if (lo is not None or hi is not None) and not isinstance(default, bool):
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**31),
                                               to_value=int(hi if hi is not None else 2**31 - 1), step=0)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo if lo is not None else -1e300),
                to_value=float(hi if hi is not None else 1e300), step=0.0)]
    value = node.declare_parameter(name, default, desc).value
    if choices and value not in choices:
        raise ValueError(f'parameter {name}={value!r} must be one of {list(choices)}')
    return value


class ParamHelper:
    """Declare parameters with descriptors/ranges; refuse bad choices on later sets too."""

    def __init__(self, node):
        self.node = node
        self.choices: dict = {}
        self.frozen: set = set()        # names that cannot change after start
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name, default, description, *, lo=None, hi=None, choices=None,
                read_only=False, frozen=False):
        if choices:   # before declaring: an override outside the choices is refused by _on_set
            self.choices[name] = list(choices)
        value = declare(self.node, name, default, description, lo=lo, hi=hi,
                        read_only=read_only, choices=choices)
        if frozen:
            self.frozen.add(name)
        return value

    def _on_set(self, params):
        for p in params:
            if p.name in self.frozen:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} is fixed at start-up (restart the node)')
            ch = self.choices.get(p.name)
            if ch is not None and p.value not in ch:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} must be one of {ch}, got {p.value!r}')
        return SetParametersResult(successful=True)
