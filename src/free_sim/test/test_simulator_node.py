"""Simulator node in-process: stand-in overrides, lockstep stepping, bad commands."""
import math

import pytest
from rclpy.parameter import Parameter

from free_common import cdr
from free_sim.simulator_node import SimulatorNode


def _node(ctx, **params):
    return SimulatorNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def _cmd(node, pa):
    sec, nsec = divmod(node.k * node.dt_ns, 1_000_000_000)
    node._on_command(cdr.encode_fluid_pressure(sec, nsec, b'', pa))


def test_profile_overrides_reach_the_stand_ins(rclpy_context):
    n = _node(rclpy_context, regulator_time_constant=0.5, imu_gyro_bias=0.01, imu_profile='ideal')
    assert n.regulator.time_constant == 0.5
    assert n.imu.noise.gyro_bias_initial == 0.01 and n.imu.noise.gyro_noise == 0.0
    n.destroy_node()


def test_lockstep_advances_one_period_per_matching_command(rclpy_context):
    n = _node(rclpy_context, clock_mode='lockstep', regulator_profile='ideal', imu_profile='ideal')
    assert n.running and n.waiting_for == 0
    for _ in range(250):
        _cmd(n, 20000.0)
    assert n.k == 250 and n.regulator.pressure == pytest.approx(20000.0)
    assert n.model.state[1] > 0.0  # Γ = −40°: pressure turns it positive
    # a command for another sample does not advance the simulation
    n._on_command(cdr.encode_fluid_pressure(0, 0, b'', 20000.0))
    assert n.k == 250 and n.stale_commands == 1
    n.destroy_node()


def test_bad_commands_are_clamped_or_rejected(rclpy_context):
    n = _node(rclpy_context, clock_mode='lockstep', regulator_profile='ideal')
    _cmd(n, 1e6)
    assert n.command == pytest.approx(n.p_max)
    _cmd(n, -5.0)
    assert n.command == 0.0
    _cmd(n, 3000.0)
    _cmd(n, float('nan'))       # rejected: the previous command stays
    assert n.command == 3000.0 and n.rejected_commands == 1
    n._on_command(b'\x00\x01\x00\x00junk')
    assert n.rejected_commands == 2
    n.destroy_node()


def test_duration_stops_lockstep(rclpy_context):
    n = _node(rclpy_context, clock_mode='lockstep', duration=0.01, step_rate=1000.0)
    for _ in range(20):
        _cmd(n, 0.0)
    assert n.k == 10 and n.finished
    n.destroy_node()


def test_unknown_parameter_set_is_a_clear_error(rclpy_context):
    with pytest.raises(KeyError, match='available'):
        _node(rclpy_context, params_set='no_such_set')


def test_model_runaway_vents_instead_of_crashing(rclpy_context):
    n = _node(rclpy_context, clock_mode='lockstep', regulator_profile='ideal', imu_profile='ideal',
              p_max=20 * 6894.76)
    for _ in range(2000):
        _cmd(n, 20 * 6894.76)   # no equilibrium above ~7 psi for the Sec. 6.2 set
    assert n.model_faults >= 1
    assert all(math.isfinite(x) for x in n.model.state)
    n.destroy_node()
