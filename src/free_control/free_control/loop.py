"""The FREE rotation control loop (thesis ch. 3): one implementation for every closed loop.

Pure Python (no rclpy).  :class:`ControlLoop` is the controller's whole runtime: modes
(waiting for the first sample → active → fault), the zero captured at the first sample,
steps and timed trajectories (pending goals start at their stamp), the sensor-silence
check, the winding sign σ, the first cycle, and PID + reference generation.  Users:

* ``free_control.controller_node`` — a thin adapter: decodes messages, calls these methods,
  encodes what they return;
* :func:`free_control.tuning.verify_nonlinear` — the in-process nonlinear check;
* ``free_analysis.bag.synth.simulate_closed_loop`` — offline runs for tests and tools.

So the three loops give the same commands sample for sample (``test_loop_equivalence``).

Times are integer nanoseconds on the caller's clock (sample stamps in lockstep, the node
clock on the rig), angles rad, pressures Pa (gauge).

Winding handedness is explicit (σ = dφ/dP sign, :func:`free_control.rotation.plant_sign`):
the PID works on the actuated coordinate u = σ·φ, so it always sees a plant whose
rotation grows with pressure — no sign hacks in the gains.

First cycle
-----------
The first control cycle after activation (and after a re-enable) has no previous cycle,
hence no control period: it commands the static feed-forward only (clamped; 0 Pa with
``feedforward_gain`` 0) and the PID starts integrating at the second cycle with the real
period.  This is what the controller node has always done on the rig, and it is the only
choice that does not invent a period: at activation the rig's previous command is
unknown (the driver may have vented) and the time to the next sample is not known yet,
so an integral step ``Ki e dt`` with a guessed dt (what the offline loops used to do
with a PID update at k = 0) has no physical meaning, and a proportional kick before any
rate measurement is exactly what derivative-on-measurement avoids.  In lockstep this makes
the graph one sample "behind" an ideal sampled loop; the offline loops now share it.

Trajectories
------------
A goal (``add_trajectory``) whose start lies in the future is queued and starts at that
time (as joint_trajectory_controller does); start 0 means "now".  A new goal starts from
the current reference, position and rate, so the reference never jumps.  One waypoint
with ``time_from_start`` 0 is a step.

Long control periods
--------------------
A control period much longer than nominal (``long_period_factor`` x ``nominal_period``,
at least :data:`LONG_PERIOD_MIN`; the ordinary scheduling delays of a loaded machine are
shorter and integrated with their real length:
the process was stopped — SIGSTOP, a debugger, a swapped-out machine — or starved) is
not integrated over: the integrator would add ``Ki e dt`` for the whole gap at once and
overshoot (a 1 s SIGSTOP of the controller mid-step: 0.985 rad for a 0.873 rad target).  That cycle uses the
nominal period instead, and it is a bumpless transfer: the PID is re-initialised so that
it continues from the last command (the integral absorbs the change of the P and D terms
over the gap, :meth:`PidController.initialize_output`) — without it the proportional term
of the error the gap left behind (the rig's watchdog vented meanwhile) made the first
command jump (23.7 → 33 kPa after a 1 s SIGSTOP).  The transfer waits for a fresh
rotation: the samples queued during the freeze arrive over the first cycles, oldest first
(and the first cycle may run before any of them is delivered, with the sample taken before
the freeze as the newest), so until a sample received after the freeze is fresh the last
command is held (:meth:`ControlLoop._resume`).  The transfer cycle adds one nominal
period of I (``Ki e T``), not the time the command was held: so the first command after a
freeze is within ``Ki |e| T`` of the last one before it, and ordinary control follows.
Resetting the integral instead would drop the pressure the FREE is holding.  The gap is
counted and logged.

Driver-side saturation
----------------------
The driver has the last word on pressure (its own ``p_max`` may be lower than the
controller's, e.g. lowered live).  With :meth:`ControlLoop.pressure_feedback` (the
measured ``pressure``), a command that stays more than ``saturation_tolerance`` Pa above
the measured pressure for ``saturation_time`` s means the actuator is saturated below the
controller's clamp: while so, the PID's output limit is the measured pressure plus the
tolerance, so its anti-windup stops the integrator there (instead of winding up to its
own limit and stepping to it when the driver's limit is raised again).  It ends when the
PID asks for no more than that; after a raised limit the command follows the regulator up.

Reachable range
---------------
With ``rotation_limits`` (lo, hi) — the rotations the FREE can hold with a pressure in
[0, p_max], relative to its rest (:func:`free_sim.linear.reachable_rotation`; the node
passes them) — a set-point or trajectory waypoint outside is clamped to the range,
counted (:attr:`clamped_targets`) and logged (rate-limited by the caller's ``log``).  Clamped,
not refused: the FREE goes as far as it safely can, as the driver clamps pressure and a
ros2_control joint limiter saturates position commands; a refused set-point would leave
the FREE at a target nobody asked for, and a refused trajectory would lose its in-range
part.  Non-finite targets are refused (counted) as before.

Plant faults
------------
The plant no longer responds as the model says — mode FAULT (the same latch as a silent
sensor: 0 Pa until :meth:`enable`), counted in :attr:`plant_faults`:

* the measured rotation is more than ``range_fault_margin`` outside ``rotation_limits``:
  no static equilibrium exists there, the rotation is running away (past the fold of
  Eq. 2.2, a simulated FREE leaving its model's domain) or the FREE / its sensor failed;
* the command sits at the PID's upper limit (more than 0 Pa, not held by the driver's own
  limit) for ``response_timeout`` s while the rotation moves less than
  ``response_min_motion`` towards the reference from its lowest point (burst, disconnected
  or blocked FREE); the window restarts at a new lowest point and after a freeze.

Zero re-capture
---------------
An IMU's fused heading drifts while the FREE sits at rest.  The rotation zero is taken again
from the next sample after :attr:`ControlLoop.REZERO_AFTER` s at 0 Pa: on :meth:`ControlLoop.enable`
after a vent or fault that long, and while idle (set-point 0, no goal pending, 0 Pa commanded:
:meth:`ControlLoop._idle_rezero`); counted in :attr:`ControlLoop.rezeros`.

Safety: sensor silent longer than ``sensor_timeout`` (confirmed on two consecutive
checks, see :meth:`ControlLoop.sensor_silent`) → mode FAULT, command 0 Pa, logged; control
resumes only after :meth:`ControlLoop.enable`.  In FAULT every sample (:meth:`ControlLoop.cycle`,
one answer each) and every tick with a fresh sample still carries the measured rotation and
the reference control resumes on enable (:meth:`ControlLoop.safe_output`), so the state is
recorded while vented.  The sensor, not the scheduler: a check that
itself ran late does not count the stall as silence (``late_wakeups``), and when samples
arrive after a reception gap their stamps tell whether the IMU was silent or the samples
were late (:meth:`ControlLoop._classify_gap`: ``sensor_gaps`` / ``late_deliveries``, logged).
"""
from __future__ import annotations

import math
from typing import Callable, List, NamedTuple, Optional, Sequence, Tuple

from free_control.pid import PidController, PidGains
from free_control.rotation import RotationEstimator
from free_control.trajectory import ReferenceGenerator

STATE_NAMES = ('error', 'error_rate', 'p_term', 'i_term', 'd_term', 'feedforward',
               'output_unclamped', 'output', 'saturated', 'mode')
MODE_WAITING, MODE_ACTIVE, MODE_FAULT = 0.0, 1.0, 2.0

LONG_PERIOD_MIN = 0.1   # s: a period shorter than this is a scheduling delay, integrated normally

Log = Callable[[str, str], None]      # (level: 'info' | 'warn' | 'error', message)


def _no_log(level: str, msg: str) -> None:
    pass


class ControlOutput(NamedTuple):
    """What one control cycle produces (the node publishes each field on its topic).
    Immutable; a NamedTuple, not a frozen dataclass: built once per sample, 2.1 against 3.1 µs."""

    t_ns: int                 # stamp (the sample's in lockstep)
    pressure: float           # pressure_cmd, Pa
    phi: float                # rotation used for control, rad
    phi_dot: float            # rad/s
    phi_d: float              # reference, rad
    phi_d_dot: float          # rad/s
    state: Tuple[float, ...]  # controller/state, in STATE_NAMES order
    safe: bool = False        # a FAULT output: 0 Pa (phi, phi_d: see ControlLoop.safe_output)
    measured: bool = True     # phi, phi_dot, phi_d are this cycle's: publish rotation / reference too;
    #                           False: no fresh sample (silence, an out-of-band fault), only
    #                           pressure_cmd and controller/state


class ControlLoop:
    """The controller's runtime (see module docstring).

    ``feedforward``: callable phi_d (rad) → static pressure (Pa), used when
    ``gains.feedforward_gain`` > 0 (the node passes free_sim's ``pressure_for_rotation``).
    ``lockstep``: the loop's "now" is the latest sample stamp (set-points and goals start
    there), not the caller's clock.  ``stamp_is_clock``: in lockstep with sim time the
    sample stamp is the clock, and may be ahead of the clock the caller has seen yet.
    """

    def __init__(self, gains: PidGains, sigma: float, feedforward: Optional[Callable[[float], float]] = None,
                 sensor_timeout: float = 0.1, axis: Sequence[float] = (0.0, 0.0, 1.0),
                 lockstep: bool = False, stamp_is_clock: bool = False, log: Optional[Log] = None,
                 nominal_period: Optional[float] = None, long_period_factor: float = 25.0,
                 saturation_tolerance: float = 0.0, saturation_time: float = 0.25,
                 feedback_timeout: float = 0.5,
                 rotation_limits: Optional[Tuple[float, float]] = None, range_fault_margin: float = 1.0,
                 response_timeout: float = 2.0, response_min_motion: float = 0.05):
        if sigma not in (1, -1, 1.0, -1.0):
            raise ValueError(f'sigma must be +1 or -1, got {sigma!r}')
        self.sigma = float(sigma)
        self.pid = PidController(gains)
        self.reference = ReferenceGenerator()
        self.estimator = RotationEstimator(axis=tuple(axis))
        self.feedforward = feedforward
        self.sensor_timeout = float(sensor_timeout)
        self.lockstep = bool(lockstep)
        self.stamp_is_clock = bool(stamp_is_clock)
        self.log = _no_log if log is None else log
        self.pending: List[Tuple[int, List[Tuple[float, float]]]] = []   # (start_ns, waypoints), by start
        self.mode = MODE_WAITING
        self.last_sample_ns: Optional[int] = None   # stamp of the latest sample
        self.last_sample_rx: Optional[int] = None   # caller-clock time it arrived
        self.phi = 0.0
        self.phi_dot = 0.0
        self.last_update_ns: Optional[int] = None
        self.faults = 0
        self.rezeros = 0                  # rotation zero re-captured on enable (REZERO_AFTER)
        self._fault_sample_ns = None      # the last sample's stamp when the current FAULT began
        self.bad_samples = 0
        self.refused_goals = 0
        self._silence_seen = False   # the previous sensor check already saw a silence
        self._last_check_ns: Optional[int] = None   # clock of the previous sensor check
        self._stalled_ns = 0                        # our own stalls since the newest sample
        self._stalled_for: Optional[int] = None      # ... whose rx time this is
        self.nominal_period = None if not nominal_period else float(nominal_period)
        self.long_period_factor = float(long_period_factor)
        self.long_periods = 0        # control periods not integrated over (see module docstring)
        self.saturation_tolerance = float(saturation_tolerance)   # Pa; 0: off
        self.saturation_time = float(saturation_time)
        self.feedback_timeout = float(feedback_timeout)
        self.measured_pressure: Optional[float] = None
        self.measured_rx_ns: Optional[int] = None
        self.last_command: Optional[float] = None
        self._gap_since: Optional[int] = None     # command above measured + tolerance since
        self.driver_saturated = False
        self.driver_saturations = 0
        self.late_wakeups = 0        # checks that found the controller itself had not run for a timeout
        # reception gaps > sensor_timeout, told apart by the samples' own stamps (_classify_gap)
        self.sensor_gaps = 0         # ... the stamps have the gap too: the sensor was silent
        self.late_deliveries = 0     # ... the stamps have none: samples late (scheduling/transport)
        self._silence_fault_ns: Optional[int] = None   # stamp of the last sample before a silence fault
        # reachable range and plant faults (module docstring)
        self.rotation_limits: Optional[Tuple[float, float]] = None
        self.set_rotation_limits(rotation_limits)
        self.range_fault_margin = float(range_fault_margin)    # rad; inf: off
        self.response_timeout = float(response_timeout)        # s; 0: off
        self.response_min_motion = float(response_min_motion)  # rad
        self.clamped_targets = 0
        self.last_fault = ''
        self.plant_faults = 0
        self._stuck_since: Optional[int] = None   # command at its upper limit since (ns) ...
        self._stuck_u0 = 0.0                      # ... with the actuated rotation u = σφ then
        self._resume_since: Optional[int] = None   # a freeze ended then: resume pending (_resume)
        self._idle_since: Optional[int] = None     # idle at 0 Pa, reference 0, since (_idle_rezero)

    # ------------------------------------------------------------ configuration
    def set_gains(self, gains: PidGains) -> None:
        """Live gain change (bumpless: the integral is stored as a term). ValueError if invalid."""
        self.pid.set_gains(gains)

    def set_rotation_limits(self, limits: Optional[Tuple[float, float]]) -> None:
        """The reachable range (lo, hi) in rad relative to the captured zero (None: no limits)."""
        if limits is None:
            self.rotation_limits = None
            return
        lo, hi = (float(x) for x in limits)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f'rotation limits must be finite with lo <= hi, got {limits!r}')
        self.rotation_limits = (lo, hi)

    def clamp_target(self, phi: float, what: str) -> float:
        """``phi`` clamped to :attr:`rotation_limits` (counted and logged when it was outside)."""
        lim = self.rotation_limits
        if lim is None or lim[0] <= phi <= lim[1]:
            return phi
        self.clamped_targets += 1
        c = min(max(phi, lim[0]), lim[1])
        self.log('warn', f'{what} {phi:.6g} rad outside the reachable range [{lim[0]:.3f}, {lim[1]:.3f}] rad: '
                         f'clamped to {c:.3f} rad ({self.clamped_targets} clamped so far)')
        return c

    def now_ns(self, clock_ns: int) -> int:
        """The loop's time: the latest sample stamp in lockstep, else ``clock_ns``."""
        if self.lockstep and self.last_sample_ns is not None:
            return self.last_sample_ns
        return int(clock_ns)

    # ------------------------------------------------------------ commands
    def set_setpoint(self, clock_ns: int, phi_d: float) -> bool:
        """Step to ``phi_d`` (rad) now; a non-finite value is refused (logged, False)."""
        if not math.isfinite(phi_d):
            self.log('warn', 'non-finite rotation_setpoint ignored')
            return False
        phi_d = self.clamp_target(float(phi_d), 'rotation_setpoint')
        self.reference.set_setpoint(self.now_ns(clock_ns) * 1e-9, phi_d)
        return True

    MAX_PENDING = 1000   # queued future goals; beyond, a new one is refused (bounded memory)

    def add_trajectory(self, start_ns: int, waypoints: Sequence[Tuple[float, float]], clock_ns: int,
                       on_reject: Optional[Callable[[str], None]] = None) -> None:
        """Queue a goal: ``waypoints`` [(time_from_start s, phi rad)], starting at ``start_ns``
        (0: now).  Goals due now start at once; a bad goal is refused (counted in
        :attr:`refused_goals`, its reason given to ``on_reject`` or logged)."""
        reject = on_reject or (lambda why: self.log('error', f'rotation_trajectory rejected: {why}'))
        waypoints = [(float(a), float(b)) for a, b in waypoints]
        bad = next((f'waypoint {k} is not finite: ({a!r}, {b!r})' for k, (a, b) in enumerate(waypoints)
                    if not (math.isfinite(a) and math.isfinite(b))), None)
        if bad is None and len(self.pending) >= self.MAX_PENDING:
            bad = f'{len(self.pending)} goals already queued'
        if bad is not None:
            self.refused_goals += 1
            reject(bad)
            return
        waypoints = [(a, self.clamp_target(b, f'rotation_trajectory waypoint {k}'))
                     for k, (a, b) in enumerate(waypoints)]
        self.pending.append((int(start_ns), waypoints))
        self.pending.sort(key=lambda x: x[0])
        self.activate_due(self.now_ns(clock_ns), reject)

    def activate_due(self, now_ns: int, on_reject: Optional[Callable[[str], None]] = None) -> None:
        while self.pending and self.pending[0][0] <= now_ns:
            start, waypoints = self.pending.pop(0)
            t0 = start * 1e-9 if start > 0 else now_ns * 1e-9
            try:
                if len(waypoints) == 1 and waypoints[0][0] == 0.0:
                    self.reference.set_setpoint(t0, waypoints[0][1])
                else:
                    self.reference.set_trajectory(t0, waypoints)
            except ValueError as exc:
                self.refused_goals += 1
                if on_reject is not None:
                    on_reject(str(exc))
                else:
                    self.log('error', f'rotation_trajectory rejected: {exc}')

    # s at 0 Pa (FAULT, with samples arriving) after which re-enabling re-captures the rotation
    # zero: the FREE has deflated to its rest rotation (its pneumatic and mechanical time
    # constants are well below 1 s), while an IMU's fused heading keeps drifting (the BNO055's
    # ~0.1-0.2 deg/s at rest), so the old zero would be off by the drift of the whole run
    REZERO_AFTER = 2.0

    def enable(self) -> str:
        """Leave FAULT (PID reset; active again if a sample was seen). Returns a status text.

        After at least :attr:`REZERO_AFTER` s of samples at 0 Pa, the next sample re-captures
        the rotation zero, as at activation (an estimator that captures its zero itself)."""
        if self.mode == MODE_FAULT:
            self.pid.reset()
            self.mode = MODE_WAITING if self.last_sample_ns is None else MODE_ACTIVE
            vented = (None if self.last_sample_ns is None or self._fault_sample_ns is None
                      else (self.last_sample_ns - self._fault_sample_ns) * 1e-9)
            if vented is not None and vented >= self.REZERO_AFTER and getattr(self.estimator, 'auto_zero', False):
                self.estimator.reset()
                self.mode = MODE_WAITING     # the next sample: zero captured, control active
                self.rezeros += 1
                self.log('info', f'rotation zero re-captured at the next sample: {vented:.1f} s at 0 Pa, the '
                         'FREE is at rest (an IMU heading drifts meanwhile)')
            elif vented is not None:
                self.log('info', f'rotation zero kept: only {vented:.1f} s at 0 Pa (re-captured after '
                         f'{self.REZERO_AFTER:g} s, when the FREE is surely at rest)')
            self.last_command = None
            self.driver_saturated = False
            self._gap_since = None
            # the sensor check did not run in FAULT: its state is from before the fault and
            # must not confirm (or excuse) a silence across it; checking starts over
            self._silence_seen = False
            self._last_check_ns = None
            self.log('info', 're-enabled by request')
        return 'enabled'

    def fault(self, why: str) -> None:
        """Enter FAULT (0 Pa until :meth:`enable`); logged once per fault."""
        if self.mode != MODE_FAULT:
            self.faults += 1
            self.last_fault = why
            self._fault_sample_ns = self.last_sample_ns
            self.log('error', f'{why}: commanding 0 Pa until ~/enable')
        self.mode = MODE_FAULT
        self.pid.reset()
        self.last_command = None
        self.driver_saturated = False
        self._gap_since = None
        self._stuck_since = None
        self._resume_since = None
        self._idle_since = None
        self.last_update_ns = None   # no PID step over the fault's length after enable

    # ------------------------------------------------------------ sensing
    def pressure_feedback(self, rx_ns: int, pressure: float) -> bool:
        """The measured (regulator feedback) pressure, Pa, received at ``rx_ns`` (caller clock)."""
        if not math.isfinite(pressure):
            self.drop_sample('non-finite pressure feedback dropped')
            return False
        self.measured_pressure = float(pressure)
        self.measured_rx_ns = int(rx_ns)
        return True

    def _driver_limit(self, t_ns: int) -> Optional[float]:
        """The output limit the driver imposes now (Pa), or None (not saturated / unknown)."""
        tol = self.saturation_tolerance
        fresh = (self.measured_rx_ns is not None and
                 (t_ns - self.measured_rx_ns) * 1e-9 <= self.feedback_timeout)
        if tol <= 0.0 or not fresh or self.last_command is None:
            self._gap_since = None
            if self.driver_saturated:
                self.driver_saturated = False
            return None
        limit = self.measured_pressure + tol
        if self.driver_saturated:
            return limit
        if self.last_command > limit:
            if self._gap_since is None:
                self._gap_since = t_ns
            elif (t_ns - self._gap_since) * 1e-9 >= self.saturation_time:
                self.driver_saturated = True
                self.driver_saturations += 1
                self.log('warn', f'driver saturated: commanded {self.last_command:.0f} Pa, measured '
                                 f'{self.measured_pressure:.0f} Pa for {self.saturation_time:g} s; '
                                 'integrator held at the driver limit')
                return limit
        else:
            self._gap_since = None
        return None

    def drop_sample(self, why: str, detail: str = '') -> None:
        """Count and log a sample that could not be used (e.g. undecodable); the caller's
        ``log`` rate-limits (the controller node's logs ≤ 1 line/s per reason)."""
        self.bad_samples += 1
        self.log('warn', f'{why}{": " + detail if detail else ""} ({self.bad_samples} bad samples)')

    def imu_sample(self, t_ns: int, q_wxyz: Sequence[float], gyro: Sequence[float], rx_ns: int) -> bool:
        """An IMU sample (orientation quaternion w, x, y, z; gyro rad/s), stamped ``t_ns`` and
        received at ``rx_ns`` (caller clock).  Bad samples are dropped and counted (False)."""
        isfinite = math.isfinite
        try:   # unrolled: once per sample
            qw, qx, qy, qz = q_wxyz
            gx, gy, gz = gyro
            ok = (isfinite(qw) and isfinite(qx) and isfinite(qy) and isfinite(qz) and isfinite(gx)
                  and isfinite(gy) and isfinite(gz) and math.fsum((qw * qw, qx * qx, qy * qy, qz * qz)) >= 1e-6)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            self.drop_sample('bad IMU sample dropped', 'non-finite or zero quaternion / rate')
            return False
        if not self._stamp_ok(t_ns, rx_ns):
            return False
        try:   # the estimator zeroes itself on its first sample (activation)
            phi, phi_dot = self.estimator.update(t_ns * 1e-9, q_wxyz, gyro)
        except ValueError as exc:
            self.drop_sample(f'IMU sample dropped: {exc}')
            return False
        self._accept(t_ns, phi, phi_dot, rx_ns)
        return True

    MAX_STAMP_LEAD_NS = 1_000_000_000   # lockstep + sim time: a sample stamp this far ahead of the clock is bad

    def _stamp_ok(self, t_ns: int, rx_ns: int) -> bool:
        """Lockstep: the sample stamp is the loop's time, so a stamp not after the previous
        sample (a duplicate, one from the past) or far ahead of the clock would freeze the
        PID (no positive period) — dropped.  The timer trigger does not use sample stamps."""
        if not self.lockstep:
            return True
        if self.last_sample_ns is not None and t_ns <= self.last_sample_ns:
            self.drop_sample('IMU sample dropped', f'stamp {t_ns * 1e-9:.6f} s not after the previous sample')
            return False
        if self.stamp_is_clock and t_ns - int(rx_ns) > self.MAX_STAMP_LEAD_NS:
            self.drop_sample('IMU sample dropped', f'stamp {t_ns * 1e-9:.3f} s ahead of the clock '
                             f'{int(rx_ns) * 1e-9:.3f} s')
            return False
        return True

    def rotation_sample(self, t_ns: int, angle: float, rate: float, rx_ns: Optional[int] = None) -> bool:
        """A rotation sample (rad, rad/s about the FREE axis), e.g. a model's state; the same
        zeroing and unwrapping as :meth:`imu_sample`.  ``rx_ns`` defaults to ``t_ns``."""
        try:
            phi, phi_dot = self.estimator.update_angle(t_ns * 1e-9, angle, rate)
        except ValueError as exc:
            self.drop_sample(f'rotation sample dropped: {exc}')
            return False
        self._accept(t_ns, phi, phi_dot, t_ns if rx_ns is None else rx_ns)
        return True

    def _accept(self, t_ns: int, phi: float, phi_dot: float, rx_ns: int) -> None:
        self.phi, self.phi_dot = phi, phi_dot
        prev_t, prev_rx = self.last_sample_ns, self.last_sample_rx
        self.last_sample_ns = int(t_ns)
        # lockstep: the sample stamp *is* sim time, and the caller may see the clock a
        # little behind the samples
        self.last_sample_rx = max(int(rx_ns), int(t_ns)) if self.stamp_is_clock else int(rx_ns)
        if prev_rx is not None and (self.last_sample_rx - prev_rx) * 1e-9 > self.sensor_timeout:
            self._classify_gap(self.last_sample_rx - prev_rx, self.last_sample_ns - prev_t)
        if self.mode == MODE_WAITING:
            self.mode = MODE_ACTIVE
            self.log('info', 'first IMU sample: rotation zero captured, control active')

    def _classify_gap(self, rx_gap_ns: int, stamp_gap_ns: int) -> None:
        """A reception gap longer than ``sensor_timeout`` ended: the sensor, or the scheduler?

        The samples' own stamps say: consecutive samples stamped as far apart as they were
        received mean the sensor produced nothing (silent IMU); stamped less than a timeout
        apart, the sensor was on time and its samples reached the loop late (the controller
        woke up late, or the transport held them).  Logged with both gaps, counted in
        :attr:`sensor_gaps` / :attr:`late_deliveries`; after a silence fault, the log says
        whether that fault was the sensor."""
        rx_gap, stamp_gap = rx_gap_ns * 1e-9, stamp_gap_ns * 1e-9
        fault_note = ''
        if self._silence_fault_ns is not None:
            fault_note = (' — so the sensor fault was the sensor' if stamp_gap > self.sensor_timeout else
                          ' — so the sensor fault was NOT the sensor (samples stamped during the silence '
                          'reached the controller late)')
            self._silence_fault_ns = None
        if stamp_gap > self.sensor_timeout:
            self.sensor_gaps += 1
            self.log('warn', f'IMU gap: consecutive samples stamped {stamp_gap:.3f} s apart (received '
                     f'{rx_gap:.3f} s apart): the sensor was silent ({self.sensor_gaps} sensor gaps so far)'
                     + fault_note)
        else:
            self.late_deliveries += 1
            self.log('warn', f'IMU samples received {rx_gap:.3f} s apart but stamped {stamp_gap:.3f} s apart: '
                     f'late delivery or a late wake-up of the controller (scheduling), not the sensor '
                     f'({self.late_deliveries} late deliveries so far)' + fault_note)

    def sensor_silent(self, clock_ns: int) -> bool:
        """Sensor silent for more than ``sensor_timeout``, seen on two consecutive checks.

        When this process itself was not scheduled for a while (a loaded machine), the
        executor runs the overdue timer *before* the IMU samples that queued up meanwhile,
        so the first check sees a silence that is really our own stall.  Those samples are
        taken right after that callback: silence at the next check too is the sensor's.

        The sensor, not the scheduler: the time this process itself was not scheduled (a
        SIGSTOP, swapping, a loaded machine: two checks more than a timeout apart; checks run
        at least twice per timeout) is not counted as silence — the hot-loop thread may check
        right after such a stall, before the samples that queued up meanwhile are taken.
        Such a late wake-up is counted (``late_wakeups``) and logged with the last sample's
        stamp and reception ages; silence is the time since the newest sample minus our own
        stalls since.  Call once per check (timer tick)."""
        clock_ns = int(clock_ns)
        prev, self._last_check_ns = self._last_check_ns, clock_ns
        if self.last_sample_rx is None:
            return False
        if self._stalled_for != self.last_sample_rx:
            self._stalled_for, self._stalled_ns = self.last_sample_rx, 0
        if prev is not None and (clock_ns - prev) * 1e-9 > self.sensor_timeout:   # checks run every <= timeout/2
            self._stalled_ns += clock_ns - max(prev, self.last_sample_rx)
            self.late_wakeups += 1
            self.log('warn', f'controller woke up {(clock_ns - prev) * 1e-9:.3f} s after its previous check '
                     f'(scheduling, not the sensor): last IMU sample stamped '
                     f'{(clock_ns - (self.last_sample_ns or 0)) * 1e-9:.3f} s ago, '
                     f'received {(clock_ns - self.last_sample_rx) * 1e-9:.3f} s ago; not counted as '
                     f'sensor silence ({self.late_wakeups} late wake-ups so far)')
        silent = (clock_ns - self.last_sample_rx - self._stalled_ns) * 1e-9 > self.sensor_timeout
        confirmed = silent and self._silence_seen
        self._silence_seen = silent
        return confirmed

    def silence_report(self, clock_ns: int) -> str:
        age = (clock_ns - (self.last_sample_rx or 0)) * 1e-9
        stamp_age = (clock_ns - (self.last_sample_ns or 0)) * 1e-9
        return (f'IMU silent for more than {self.sensor_timeout:g} s (sensor fault: last sample received '
                f'{age:.3f} s ago, stamped {stamp_age:.3f} s ago, the controller checking on time; '
                f'{self.bad_samples} bad samples so far)')

    def check_sensor(self, clock_ns: int) -> bool:
        """One sensor check; True when it tripped a fault now."""
        if self.mode == MODE_ACTIVE and self.sensor_silent(clock_ns):
            self.fault(self.silence_report(clock_ns))
            self._silence_fault_ns = self.last_sample_ns   # the next sample's stamp tells (_classify_gap)
            return True
        return False

    # ------------------------------------------------------------ control
    def tick(self, clock_ns: int) -> Optional[ControlOutput]:
        """One period of the timer trigger: sensor check, then control with the newest
        sample; in FAULT the safe output, before the first sample None."""
        self.check_sensor(clock_ns)
        if self.mode == MODE_FAULT:
            return self.safe_output(clock_ns, measured=self._fresh(clock_ns))
        if self.mode != MODE_ACTIVE:
            return None
        return self.control(clock_ns)

    def cycle(self, t_ns: int) -> Optional[ControlOutput]:
        """One cycle of the sample trigger, for the sample stamped ``t_ns`` just accepted:
        the safe output in FAULT (stamped with the sample, so a lockstep simulator steps on,
        vented), else :meth:`control` — exactly one answer per sample in every mode but
        WAITING (None)."""
        if self.mode == MODE_FAULT:
            return self.safe_output(t_ns)
        return self.control(t_ns)

    def _fresh(self, clock_ns: int) -> bool:
        """The newest sample was received at most ``sensor_timeout`` before ``clock_ns``."""
        rx = self.last_sample_rx
        return rx is not None and (int(clock_ns) - rx) * 1e-9 <= self.sensor_timeout

    def _plant_fault(self, why: str) -> None:
        self.plant_faults += 1
        self.fault(f'plant fault: {why}')

    def _out_of_range(self) -> bool:
        """The measured rotation is far outside the reachable range (module docstring)."""
        lim, m = self.rotation_limits, self.range_fault_margin
        if lim is None or lim[0] - m <= self.phi <= lim[1] + m:
            return False
        self._plant_fault(f'rotation {self.phi:.3f} rad is more than {m:g} rad outside the FREE\'s reachable '
                          f'range [{lim[0]:.3f}, {lim[1]:.3f}] rad (no equilibrium there: running away, '
                          f'out of the model\'s domain, or the FREE / its sensor failed)')
        return True

    def _not_responding(self, t_ns: int, r: float, u: float, out: float, driver_limit) -> bool:
        """The command has sat at its upper limit for ``response_timeout`` with the actuated
        rotation ``u`` not moving towards the reference ``r`` (module docstring)."""
        if self.response_timeout <= 0.0:
            return False
        top = self.pid.active_gains.output_max   # (conditional anti-windup stops *at* the limit)
        pushing = out > 0.0 and out >= top - 1e-9 * abs(top) and r > u and driver_limit is None
        if not pushing:
            self._stuck_since = None
            return False
        # (re)start the window from here when it moved enough towards the reference, or fell
        # back (the driver vented meanwhile): the window counts from its lowest point
        if self._stuck_since is None or u - self._stuck_u0 >= self.response_min_motion or u < self._stuck_u0:
            self._stuck_since, self._stuck_u0 = t_ns, u
            return False
        if (t_ns - self._stuck_since) * 1e-9 < self.response_timeout:
            return False
        self._plant_fault(f'{out:.0f} Pa (the upper limit) commanded for {self.response_timeout:g} s and the '
                          f'rotation moved {self.sigma * (u - self._stuck_u0):+.3f} rad, less than '
                          f'{self.response_min_motion:g} rad towards the reference {self.sigma * r:.3f} rad '
                          '(burst, disconnected or blocked FREE?)')
        return True

    def safe_output(self, t_ns: int, measured: bool = True) -> ControlOutput:
        """0 Pa and a state with the mode, so a fault is visible every cycle.

        The measured state keeps flowing while vented: ``phi``/``phi_dot`` are the latest
        sample's (the FREE deflating to rest), and the reference is the one control resumes
        on :meth:`enable` — the last set-point, or the running trajectory sampled at ``t_ns``
        — not a hold at the measurement: the controller tracks nothing in FAULT, and a
        reference that followed the rotation would show a vent as perfect tracking and turn
        a step's flat reference into a ramp.  ``measured`` False: the output carries no
        fresh sample (a fault entered out of band, a silent sensor), so only pressure_cmd
        and controller/state are published; before the first sample phi is 0, meaningless."""
        t_ns = int(t_ns)
        measured = bool(measured) and self.last_sample_ns is not None
        ref = self.reference.sample(t_ns * 1e-9)
        return ControlOutput(t_ns, 0.0, self.phi, self.phi_dot, ref.phi, ref.phi_dot,
                             (0.0,) * 9 + (self.mode,), safe=True, measured=measured)

    def control(self, t_ns: int) -> Optional[ControlOutput]:
        """One control cycle at ``t_ns`` with the latest sample (None unless active)."""
        if self.mode != MODE_ACTIVE:
            return None
        t_ns = int(t_ns)
        if self._out_of_range():
            return self.safe_output(t_ns)
        self.activate_due(t_ns)
        phi_d, phi_d_dot, _ = self.reference.sample(t_ns * 1e-9)
        dt = (t_ns - self.last_update_ns) * 1e-9 if self.last_update_ns is not None else 0.0
        self.last_update_ns = t_ns
        g = self.pid.active_gains
        ff = 0.0
        if g.feedforward_gain > 0.0 and self.feedforward is not None:
            ff = float(self.feedforward(phi_d))
        s = self.sigma
        nominal = self.nominal_period
        if nominal and dt > max(self.long_period_factor * nominal, LONG_PERIOD_MIN):
            self.long_periods += 1
            self.log('warn', f'control period {dt:.3f} s (nominal {nominal:g} s): not integrated over '
                             f'the gap, resumed bumpless from the last command ({self.long_periods} so far)')
            dt = nominal
            self._stuck_since = None            # the plant-response window does not span a freeze
            if self.last_command is not None:   # bumpless transfer, once the samples are fresh
                self._resume_since = t_ns
        if self._resume_since is not None:
            held = self._resume(t_ns, s * phi_d, s * self.phi, ff)
            if held is not None:
                return ControlOutput(t_ns, held, self.phi, self.phi_dot, phi_d, phi_d_dot,
                                     self._state_tuple(self.pid.last_state, held))
            # the transfer cycle: one nominal period of I on top of the last command, not the
            # time the command was held (late wake-ups while the backlog drained; the error
            # over it is that of stale samples)
            dt = nominal
        limit = self._driver_limit(t_ns)
        if dt > 0.0:
            out = self.pid.update(s * phi_d, s * self.phi, dt, setpoint_rate=s * phi_d_dot,
                                  measurement_rate=s * self.phi_dot, feedforward=ff, output_max=limit)
            if self.driver_saturated and self.pid.last_state.output_unclamped <= limit:
                self.driver_saturated = False   # the PID asks for no more than is delivered
                self._gap_since = None
        else:   # first cycle (module docstring): no period yet, feed-forward only
            out = min(max(ff * g.feedforward_gain, g.output_min), g.output_max)
        self.last_command = out
        st = self.pid.last_state
        if dt > 0.0:
            self._idle_rezero(t_ns, out, phi_d, phi_d_dot)
        if dt > 0.0 and self._not_responding(t_ns, s * phi_d, s * self.phi, out, limit):
            return self.safe_output(t_ns)
        return ControlOutput(t_ns, out, self.phi, self.phi_dot, phi_d, phi_d_dot, self._state_tuple(st, st.output))

    def _state_tuple(self, st, out: float) -> Tuple[float, ...]:
        return (st.error, st.error_rate, st.p_term, st.i_term, st.d_term, st.feedforward,
                st.output_unclamped, out, float(st.saturated), self.mode)

    def _idle_rezero(self, t_ns: int, out: float, phi_d: float, phi_d_dot: float) -> None:
        """Idle at zero pressure — reference at rest at 0 (no goal pending) and 0 Pa commanded —
        for :attr:`REZERO_AFTER` s: the FREE is at rest at its zero, so the next sample
        re-captures the rotation zero (the IMU heading's drift is dropped), counted in
        :attr:`rezeros` and logged.  Not while the FREE is held away from rest: any pressure
        restarts the wait."""
        idle = (out <= 0.0 and phi_d == 0.0 and phi_d_dot == 0.0 and not self.pending
                and getattr(self.estimator, 'auto_zero', False))
        if not idle:
            self._idle_since = None
            return
        if self._idle_since is None:
            self._idle_since = t_ns
            return
        if (t_ns - self._idle_since) * 1e-9 >= self.REZERO_AFTER:
            drift = self.phi
            self.estimator.reset()
            self.pid.reset()
            self.rezeros += 1
            self._idle_since = None
            self.log('info', f'rotation zero re-captured at the next sample: idle at 0 Pa for {self.REZERO_AFTER:g} '
                     f's, the FREE at rest (the estimate read {drift:+.4f} rad)')

    RESUME_FRESH_NS = 50_000_000   # a sample received at most this long after its stamp is fresh

    def _resume(self, t_ns: int, r: float, u: float, ff: float) -> Optional[float]:
        """After a freeze: the samples that queued up meanwhile arrive over the first cycles,
        oldest first (the transport's threads were stopped too), and the first cycles may
        even run before any of them is delivered — the newest sample is then the one taken
        before the freeze.  So the rotation is fresh only with a sample *received after the
        freeze ended* (at or after the resume's first cycle) within :data:`RESUME_FRESH_NS`
        of its stamp; at most ``sensor_timeout`` is waited for one.  Until then the last
        command is held (returned); then the PID is re-initialised to continue from it with
        the present error (bumpless transfer) and None is returned."""
        rx, stamp = self.last_sample_rx, self.last_sample_ns
        fresh = (rx is not None and stamp is not None and rx >= self._resume_since
                 and rx - stamp <= self.RESUME_FRESH_NS)
        if not fresh and (t_ns - self._resume_since) * 1e-9 < self.sensor_timeout:
            return self.last_command
        self._resume_since = None
        self.pid.initialize_output(self.last_command, r, u, ff)
        return None


__all__ = ['ControlLoop', 'ControlOutput', 'STATE_NAMES', 'MODE_WAITING', 'MODE_ACTIVE', 'MODE_FAULT']
