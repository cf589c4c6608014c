"""The front end's parameter tables and the running nodes agree (real rclpy nodes).

``--set`` is checked against plain-data tables (``free_bringup.graph.config.PARAM_TABLES``);
here each node is built and its declared parameters (names, types, ranges, read-only,
choices) are compared with its table, and for a list of values the front end's verdict
is compared with the node's own: a value the node refuses at start is refused by the
front end, a value the node takes is let through.
"""
from __future__ import annotations

import math

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from free_bringup.graph.config import PARAM_TABLES, SettingError, check_node_param, param_table

TYPES = {ParameterType.PARAMETER_BOOL: 'bool', ParameterType.PARAMETER_INTEGER: 'integer',
         ParameterType.PARAMETER_DOUBLE: 'double', ParameterType.PARAMETER_STRING: 'string',
         ParameterType.PARAMETER_DOUBLE_ARRAY: 'double array', ParameterType.PARAMETER_STRING_ARRAY: 'string array',
         ParameterType.PARAMETER_INTEGER_ARRAY: 'integer array', ParameterType.PARAMETER_BOOL_ARRAY: 'bool array'}


def _node(section, ctx, overrides=()):
    if section == 'controller':
        from free_control.controller_node import ControllerNode as cls
    elif section == 'simulator':
        from free_sim.simulator_node import SimulatorNode as cls
    else:
        from free_control.pressure_schedule_node import PressureScheduleNode as cls
    return cls(context=ctx, parameter_overrides=list(overrides))


@pytest.mark.parametrize('section', sorted(PARAM_TABLES))
def test_table_matches_the_declared_parameters(rclpy_context, section):
    node = _node(section, rclpy_context)
    try:
        names = sorted(node.list_parameters([], 0).names)
        table = param_table(section)
        assert names == sorted(table)
        for name in names:
            d, p = node.describe_parameter(name), table[name]
            assert TYPES[d.type] == p.kind, name
            assert d.read_only == p.read_only, name
            rng = d.floating_point_range or d.integer_range
            if p.lo is not None or p.hi is not None:
                assert rng and math.isclose(rng[0].from_value, p.lo) and math.isclose(rng[0].to_value, p.hi), name
            else:
                assert not rng, name
            if p.choices:
                assert d.additional_constraints == 'one of: ' + ', '.join(p.choices), name
    finally:
        node.destroy_node()


CASES = [
    ('controller', 'kp', -5), ('controller', 'kp', 'nan'), ('controller', 'kp', float('nan')),
    ('controller', 'kp', 100), ('controller', 'kp', 1e8), ('controller', 'kp', 1.0000001e8),
    ('controller', 'kp', True), ('controller', 'rate', 10000), ('controller', 'rate', 0.5),
    ('controller', 'anti_windup', 'back_calculation'), ('controller', 'anti_windup', 'x'),
    ('controller', 'rotation_axis', [0, 0, 1]), ('controller', 'rotation_axis', [0.0, 'a', 1.0]),
    ('controller', 'params_set', 7), ('controller', 'loop_nice', 5), ('controller', 'loop_nice', 20),
    ('simulator', 'imu_seed', 3), ('simulator', 'imu_seed', 3.0), ('simulator', 'start_paused', 1),
    ('simulator', 'clock_mode', 'lockstep'), ('simulator', 'imu_profile', 'imu'),
    ('pressure_schedule', 'p_max', 0), ('pressure_schedule', 'p_max', -1.0),
]


@pytest.mark.parametrize('section,name,value', CASES, ids=[f'{s}.{n}={v!r}' for s, n, v in CASES])
def test_front_end_and_node_agree(rclpy_context, section, name, value):
    try:
        check_node_param(section, name, value, 'test')
        front_ok = True
    except SettingError:
        front_ok = False
    try:
        node = _node(section, rclpy_context, [Parameter(name, value=value)])
    except Exception:   # noqa: BLE001 - whatever rclpy raises: the node refused it
        node_ok = False
    else:
        node_ok = True
        node.destroy_node()
    word = {True: 'accepts', False: 'refuses'}
    assert front_ok == node_ok, f'front end {word[front_ok]}, node {word[node_ok]}'
