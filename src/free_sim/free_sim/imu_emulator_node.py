"""``imu_emulator``: a pty IMU emulator as a ROS node, so a graph can run the rig's drivers
without hardware (``rig_simulated`` config).  A named STAND-IN, never part of a rig run.

The emulator speaks the device protocol (``device``: razor, bno055, vmu931, arduino) on a
pseudo-terminal exposed at ``link_path`` (the IMU driver's ``port``).  What it reports
(``motion``):

* ``free_model`` — the FREE of free_sim's lumped model (``params_set``) driven by the
  *measured* regulator pressure on ``pressure_topic`` (relative; the simulated DAQ
  backend publishes it), so the rig graph closes the loop through
  controller → regulator driver → emulated device bytes → IMU driver;
* ``static`` (``static_angle`` rad) or ``sine`` (``sine_amplitude`` rad, ``sine_frequency`` Hz).

Rotation is about the IMU z axis (= FREE axis): q = (cos φ/2, 0, 0, sin φ/2), gyro z = φ̇.
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure

from free_common import contract
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_drivers.emulators import EMULATORS
from free_drivers.emulators.motion import FollowMotion, SineMotion, StaticMotion
from free_drivers.razor.protocol import parse_layout


class EmulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__('imu_emulator', **kwargs)
        P = ParamHelper(self)
        d = P.declare
        device = d('device', 'bno055', 'emulated device', choices=sorted(EMULATORS), frozen=True)
        link = d('link_path', '/tmp/free_bench/ttyIMU', 'symlink the IMU driver opens', frozen=True)
        rate = d('rate', 0.0, 'stream rate, Hz (0: device default)', lo=0.0, hi=1000.0, frozen=True)
        motion = d('motion', 'free_model', 'what to report', choices=['free_model', 'static', 'sine'],
                   frozen=True)
        self.params_set = d('params_set', 'thesis_sec6_2_40deg', 'free_sim parameter set (free_model)',
                            frozen=True)
        params_file = d('params_file', '', 'YAML with parameter sets (empty: free_sim default)', frozen=True)
        ptopic = d('pressure_topic', contract.PRESSURE, 'measured pressure that drives the model', frozen=True)
        model_rate = d('model_rate', 500.0, 'model integration rate, Hz', lo=10.0, hi=5000.0, frozen=True)
        static_angle = d('static_angle', 0.0, 'static rotation, rad', frozen=True)
        amp = d('sine_amplitude', 0.3, 'sine amplitude, rad', frozen=True)
        freq = d('sine_frequency', 0.2, 'sine frequency, Hz', lo=0.0, hi=50.0, frozen=True)
        layout = d('layout', 'time,accel,gyro,mag,quat', 'razor: enabled groups at power-on', frozen=True)
        chip_id = d('chip_id', 0xA0, 'bno055: CHIP_ID to report', lo=0, hi=255, frozen=True)
        self.pressure = 0.0
        self.model = None
        if motion == 'free_model':
            from free_sim.model import FreeModel, load_parameter_set
            self.model = FreeModel(load_parameter_set(self.params_set, params_file or None))
            self.motion = FollowMotion()
            self.create_subscription(FluidPressure, ptopic, self._on_pressure, contract.BENCH_QOS)
            self._t = time.monotonic()
            self.create_timer(1.0 / model_rate, self._step_model)
        elif motion == 'sine':
            self.motion = SineMotion(amp, freq)
        else:
            self.motion = StaticMotion(static_angle)
        kw = dict(link_path=link, motion=self.motion)
        if rate > 0 and device not in ('bno055', 'razor_ahrs'):
            kw['rate'] = rate
        if device == 'razor':
            kw['layout'] = parse_layout(layout) or ('time', 'accel', 'gyro', 'mag')
        if device == 'bno055':
            kw['chip_id'] = chip_id
        self.emu = EMULATORS[device](**kw)
        path = self.emu.start()
        self.get_logger().warning(f'EMULATED {device} (stand-in, no hardware) on {path} -> '
                                  f'{self.emu.port.slave_name}, motion {motion!r}')
        self.domain_errors = 0

    def _on_pressure(self, msg: FluidPressure):
        if math.isfinite(msg.fluid_pressure):
            self.pressure = max(0.0, msg.fluid_pressure)

    def _step_model(self):
        now = time.monotonic()
        dt = min(0.05, now - self._t)
        self._t = now
        try:
            s, phi, s_dot, phi_dot = (float(x) for x in self.model.step(self.pressure, dt))
        except ValueError as exc:   # ModelDomainError is a ValueError
            self.domain_errors += 1
            self.get_logger().error(f'FREE model: {exc}', throttle_duration_sec=5.0)
            return
        self.motion.set(phi, phi_dot)

    def stop(self):
        self.emu.stop()


def main(args=None):
    return run_node(EmulatorNode, 'imu_emulator', args)


if __name__ == '__main__':
    raise SystemExit(main())
