"""Declaring ROS parameters with descriptors and ranges in one line each (every node).

:func:`declare` sets the descriptor (description, numeric range enforced by rclpy itself,
``read_only``, allowed choices).  :class:`ParamHelper` adds a set-parameters check that
refuses bad choices on later sets too.

The node rule (docs/DESIGN.md): a declared parameter is either applied live by the node
(its ``on_set_parameters`` callback) or declared ``read_only`` — then the real parameter
service refuses every later set with ``Trying to set a read-only parameter: NAME.``
(``ros2 param set`` prints it), and ``ros2 param describe`` shows "Read only: True".
A start-up parameter is therefore never reported as changed while nothing changes.

Integer literals for double parameters are accepted and converted, both as start-up
overrides (``-p kp:=100``, ``--set controller.kp=20000``, params files with ``kp: 100``)
and on later sets (``ros2 param set … kp 100``): :func:`coerce_integers` installs a
pre-set-parameters callback that turns an INTEGER (array) value into a DOUBLE (array)
for parameters declared as DOUBLE (array).

``use_sim_time`` (declared by rclpy itself, not read-only) is fixed once a node runs:
:func:`fix_use_sim_time` (installed by :func:`free_common.node_main.run_node` on every
bench node) refuses a later change with a reason.  A graph's clock is chosen when it is
built (lockstep: the simulator's ``/clock``; realtime and the rig: wall time); switching
one node to sim time on a wall-clock graph froze its clock at 0 (nobody publishes
``/clock``) — the controller then commanded 0 Pa while reporting RUN.
"""
import difflib

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.parameter import Parameter

_DOUBLE_OF = {Parameter.Type.INTEGER: (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE, float),
              Parameter.Type.INTEGER_ARRAY: (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY,
                                             lambda v: [float(x) for x in v])}


def _as_double(node, param: Parameter) -> Parameter:
    """``param`` with an INTEGER (array) value converted when ``node`` declared it DOUBLE (array)."""
    conv = _DOUBLE_OF.get(param.type_)
    if conv is None or not node.has_parameter(param.name):
        return param
    want, ptype, fn = conv
    if node.describe_parameter(param.name).type != want:
        return param
    return Parameter(param.name, ptype, fn(param.value))


def coerce_integers(node) -> None:
    """Install (once per node) the pre-set callback that accepts integers for doubles."""
    if getattr(node, '_free_coerce_integers', False):
        return
    node._free_coerce_integers = True
    node.add_pre_set_parameters_callback(lambda params: [_as_double(node, p) for p in params])


def _coerce_override(node, name, default) -> None:
    """A start-up override ``name:=100`` of a double parameter becomes 100.0 (rclpy would
    raise "expecting type 'DOUBLE'").  Overrides are not public API in rclpy 7.1
    (``Node._parameter_overrides``, checked by free_common/test/test_rclpy_private_api.py)."""
    overrides = getattr(node, '_parameter_overrides', None)
    if not overrides or name not in overrides:
        return
    value = overrides[name].value
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(value))
    elif (isinstance(default, (list, tuple)) and default and all(isinstance(x, float) for x in default)
          and isinstance(value, (list, tuple)) and value
          and all(isinstance(x, int) and not isinstance(x, bool) for x in value)):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in value])


# overrides rclpy itself consumes without a declaration (QoS overrides of a publisher or
# subscription, declared when the entity is created with QoSOverridingOptions)
_IMPLICIT_PREFIXES = ('qos_overrides.',)


def undeclared_overrides(node) -> list[str]:
    """Start-up overrides (``-p``, ``--params-file``, ``--set node.param=…``) of parameters
    ``node`` never declared — rclpy drops them silently, so a typo (``kpp``) would run the
    default; :func:`free_common.node_main.run_node` refuses them (configuration error)."""
    overrides = getattr(node, '_parameter_overrides', None) or {}
    return sorted(n for n in overrides
                  if not node.has_parameter(n) and not n.startswith(_IMPLICIT_PREFIXES))


def check_overrides(node) -> None:
    """Raise ``ValueError`` (one line) naming every undeclared override of ``node``, with
    the closest declared names as a hint."""
    unknown = undeclared_overrides(node)
    if not unknown:
        return
    declared = sorted(node.list_parameters([], 0).names)
    hints = []
    for n in unknown:
        close = difflib.get_close_matches(n, declared, n=1, cutoff=0.6)
        hints.append(f'{n!r} (did you mean {close[0]!r}?)' if close else repr(n))
    raise ValueError(f'{node.get_fully_qualified_name()} has no parameter {", ".join(hints)}; '
                     f'its parameters: {", ".join(declared)}')


def declare(node, name, default, description, *, lo=None, hi=None, read_only=False, choices=None):
    """Declare ``name`` with a descriptor; numeric ranges are enforced by rclpy itself.

    ``read_only``: fixed at start-up — the parameter service refuses later sets with a reason.
    """
    coerce_integers(node)
    _coerce_override(node, name, default)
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


def declare_param(node, p, **changes):
    """Declare the :class:`free_common.param_table.Param` ``p`` (``changes``: fields replaced,
    e.g. ``read_only=True``); returns its value."""
    if changes:
        import dataclasses
        p = dataclasses.replace(p, **changes)
    return declare(node, p.name, p.default, p.description, lo=p.lo, hi=p.hi, read_only=p.read_only,
                   choices=list(p.choices) if p.choices else None)


def declare_table(node, table) -> dict:
    """Declare every parameter of ``table`` (a tuple of ``Param``, in order); ``{name: value}``."""
    return {p.name: declare_param(node, p) for p in table}


class ParamHelper:
    """Declare parameters with descriptors/ranges; refuse bad choices on later sets too.

    ``frozen=True`` (fixed at start-up) declares the parameter ``read_only``.
    """

    def __init__(self, node):
        self.node = node
        self.choices: dict = {}
        self.frozen: set = set()        # names that cannot change after start (read_only)
        coerce_integers(node)
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name, default, description, *, lo=None, hi=None, choices=None,
                read_only=False, frozen=False):
        if choices:   # before declaring: an override outside the choices is refused by _on_set
            self.choices[name] = list(choices)
        value = declare(self.node, name, default, description, lo=lo, hi=hi,
                        read_only=read_only or frozen, choices=choices)
        if frozen or read_only:
            self.frozen.add(name)
        return value

    def _on_set(self, params):
        for p in params:
            if p.name in self.frozen:   # not reached through the services (read_only refuses first)
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} is fixed at start-up (restart the node)')
            ch = self.choices.get(p.name)
            if ch is not None and p.value not in ch:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} must be one of {ch}, got {p.value!r}')
        return SetParametersResult(successful=True)


SIM_TIME = 'use_sim_time'


def fix_use_sim_time(node) -> None:
    """Refuse (with a reason, logged) any later change of ``use_sim_time`` on ``node``.

    Install it after the node is constructed: rclpy calls the set-parameters callbacks
    last-added first, so this one refuses a batch before a node's own callback applies
    any other parameter of it.  Setting the value the node already runs with is accepted."""
    start = node.get_parameter(SIM_TIME).value
    clock = "the simulator's /clock" if start else 'wall time'

    def _guard(params):
        for p in params:
            if p.name == SIM_TIME and p.value != start:
                reason = (f'{SIM_TIME} is fixed while the graph runs: this node runs on {clock} '
                          f'({SIM_TIME}={str(start).lower()}); restart the graph to change the clock')
                node.get_logger().warning(f'refused {SIM_TIME}={p.value!r}: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_guard)
