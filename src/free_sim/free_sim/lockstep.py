"""The simulator's stepping (pure Python, no rclpy): regulator + FREE model + IMU stand-in.

:class:`Stepper` is what ``free_sim.simulator_node`` adapts:

* lockstep (the simulator owns ``/clock``): :meth:`Stepper.sample` produces the sensor
  outputs stamped t_k (and whether /clock is due, decimated to every ``clock_every``
  samples) and then waits for the command stamped t_k; :meth:`Stepper.command` takes a
  command, ignores stale ones, steps regulator and model one period and returns the next
  sample (None while paused, waiting or finished).  Nothing depends on wall time, so two
  runs give identical data.
* realtime: the node keeps the wall-clock pacing and watchdog, and calls
  :meth:`Stepper.accept`, :meth:`Stepper.advance` and :meth:`Stepper.measure`.

Leaving the model's domain (fibres unwinding past the fold of Eq. 2.2, or the fibre length)
behaves like a FREE that burst and was replaced: the regulator vents (its output and the
held command to 0 Pa), the FREE starts again from rest (the state the stepper started
from) and stepping and recording go on.  Said once (an error with the pressure and the
state); every further exit is counted in :attr:`Stepper.model_faults` (diagnostics) and
not logged again, so a controller that keeps pushing cannot flood the log.  A non-finite command is rejected and
counted (the previous command stays).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

from free_sim.imu_model import ImuModel, ImuSample
from free_sim.model import FreeModel, ModelDomainError
from free_sim.regulator import RegulatorModel

Log = Callable[[str, str], None]      # (level: 'info' | 'warn' | 'error', message)


def _no_log(level: str, msg: str) -> None:
    pass


@dataclass(frozen=True)
class SensorSample:
    """Everything the simulator publishes for one instant (SI)."""

    t_ns: int
    clock: bool                    # lockstep: publish /clock = t_ns with this sample
    imu: Optional[ImuSample]       # None: no IMU sample at this instant (realtime decimation)
    pressure: float                # regulator output (measured pressure), Pa
    s: float
    phi: float
    s_dot: float
    phi_dot: float
    radius: float                  # r of Eq. (2.2), m
    fiber_angle: float             # γ of Eq. (2.1), rad


class Stepper:
    """Regulator + model + IMU stepped at ``dt_ns`` (see module docstring)."""

    def __init__(self, model: FreeModel, regulator: RegulatorModel, imu: ImuModel, dt_ns: int,
                 p_max: float, clock_every: int = 1, duration_ns: int = 0, running: bool = True,
                 log: Optional[Log] = None):
        if dt_ns <= 0 or clock_every < 1:
            raise ValueError('dt_ns must be > 0 and clock_every >= 1')
        self.model, self.regulator, self.imu = model, regulator, imu
        self.dt_ns = int(dt_ns)
        self.dt = self.dt_ns * 1e-9
        self.p_max = float(p_max)
        self.clock_every = int(clock_every)
        self.duration_ns = int(duration_ns)
        self.running = bool(running)
        self.log = _no_log if log is None else log
        self.k = 0
        self.command_pa = 0.0
        self.waiting_for: Optional[int] = None   # lockstep: stamp of the command we wait for
        self.finished = False
        self.rejected_commands = 0
        self.stale_commands = 0
        self.model_faults = 0
        self.rest_state = model.state   # where a FREE that left the model's domain starts again

    @property
    def t_ns(self) -> int:
        return self.k * self.dt_ns

    # ---------------------------------------------------------------- common
    def accept(self, pressure: float) -> bool:
        """Take a command (clamped to [0, p_max]); a non-finite one is rejected and counted."""
        if not math.isfinite(pressure):
            self.rejected_commands += 1
            self.log('warn', f'non-finite pressure_cmd rejected ({self.rejected_commands} so far)')
            return False
        self.command_pa = min(max(float(pressure), 0.0), self.p_max)
        return True

    def measure(self, imu: bool = True, imu_dt: Optional[float] = None, clock: bool = False) -> SensorSample:
        """The sensor outputs at the current step (IMU measured first, as the node publishes it)."""
        s, phi, s_dot, phi_dot = (float(x) for x in self.model.state)
        x = None
        if imu:
            s_dd, phi_dd = self.model.last_accelerations
            x = self.imu.measure(phi, phi_dot, s_dd, phi_dd, self.dt if imu_dt is None else imu_dt)
        return SensorSample(self.t_ns, clock, x, self.regulator.pressure, s, phi, s_dot, phi_dot,
                            self.model.current_radius, self.model.current_fiber_angle)

    def advance(self) -> None:
        """Regulator and model over one period with the held command."""
        p = self.regulator.step(self.command_pa, self.dt)
        try:
            self.model.step(p, self.dt)
        except ModelDomainError as exc:
            self.model_faults += 1
            if self.model_faults == 1:
                self.log('error', f'FREE model left its domain at {p:.0f} Pa, t = {self.t_ns * 1e-9:.3f} s: {exc}; '
                                  'venting to 0 Pa and restarting the FREE from rest (as a burst FREE replaced); '
                                  'further exits are counted in diagnostics (model_faults), not logged')
            self.regulator.reset(0.0)
            self.command_pa = 0.0
            self.model.reset(state=self.rest_state, time=self.model.time)
        self.k += 1

    def done(self) -> bool:
        """``duration`` reached (logged once)."""
        if self.duration_ns > 0 and self.t_ns >= self.duration_ns:
            if not self.finished:
                self.finished = True
                self.log('info', f'duration {self.duration_ns * 1e-9:g} s reached after {self.k} steps')
            return True
        return False

    # ---------------------------------------------------------------- lockstep
    def sample(self) -> SensorSample:
        """Sensor outputs stamped t_k; from now on the stepper waits for the command t_k."""
        out = self.measure(imu=True, clock=self.k % self.clock_every == 0)
        self.waiting_for = self.t_ns
        return out

    def set_running(self, running: bool) -> Optional[SensorSample]:
        """Run / pause; starting a paused stepper returns the first sample to publish."""
        if running and not self.running:
            self.running = True
            self.log('info', 'sim/run: starting')
            return self.sample()
        if not running:
            self.running = False
        return None

    def command(self, stamp_ns: int, pressure: float) -> Optional[SensorSample]:
        """The controller's reply.  Only the command stamped t_k we wait for advances the
        simulation (others: ignored, stale ones counted); returns the next sample, or None
        (ignored, or the run just finished: see :attr:`finished`)."""
        if self.waiting_for is None or not self.running:
            return None
        if stamp_ns != self.waiting_for:
            self.stale_commands += 1
            return None
        self.accept(pressure)   # a rejected (NaN) command keeps the previous one
        self.waiting_for = None
        self.advance()
        if self.done():
            return None
        return self.sample()


__all__ = ['SensorSample', 'Stepper']
