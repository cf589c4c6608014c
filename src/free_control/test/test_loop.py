"""free_control.loop.ControlLoop: zeroing, clamp, handedness, first cycle, goals, faults."""
import math

import pytest

from free_control.loop import MODE_ACTIVE, MODE_FAULT, MODE_WAITING, STATE_NAMES, ControlLoop
from free_control.pid import PidGains

S = 1_000_000_000
MS2 = 2_000_000
P_MAX = 10 * 6894.757293168


def _q(phi):
    return (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))


class Log(list):
    def __call__(self, level, msg):
        self.append((level, msg))


def _loop(sigma=1.0, log=None, **gains):
    g = dict(kp=10342.0, ki=94803.0, output_max=P_MAX)
    g.update(gains)
    return ControlLoop(PidGains(**g), sigma, lockstep=True, log=log)


def _run(loop, t0_ns, n, phi=0.0):
    out = None
    for k in range(n):
        t = t0_ns + k * MS2
        assert loop.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        out = loop.control(t)
    return out


def test_zero_captured_at_activation_and_command_clamped():
    log = Log()
    c = _loop(log=log)
    assert c.mode == MODE_WAITING and c.control(S) is None      # nothing before the first sample
    c.imu_sample(S, _q(0.3), (0.0, 0.0, 0.0), rx_ns=S)         # FREE already twisted 0.3 rad at start
    assert c.mode == MODE_ACTIVE and c.phi == pytest.approx(0.0)
    assert any('zero captured' in m for _, m in log)
    c.set_setpoint(0, math.radians(90.0))
    out = _run(c, S + MS2, 200, phi=0.3)
    assert c.phi == pytest.approx(0.0)
    assert 0.0 < out.pressure <= P_MAX and out.pressure == c.pid.state.output
    assert out.phi_d == pytest.approx(math.radians(90.0)) and len(out.state) == len(STATE_NAMES)
    assert out.state[-1] == MODE_ACTIVE


def test_right_handed_free_is_driven_with_positive_pressure_towards_negative_rotation():
    c = _loop(sigma=-1.0)
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)
    c.set_setpoint(0, math.radians(-30.0))
    c.control(S)
    out = _run(c, S + MS2, 1)
    assert out.pressure > 0.0 and c.pid.state.error > 0.0     # actuated coordinate: σ·(φ_d − φ) > 0


def test_first_cycle_commands_feedforward_only_then_the_pid_runs_with_the_real_period():
    c = ControlLoop(PidGains(kp=1000.0, ki=500.0, output_max=P_MAX, feedforward_gain=0.5), 1.0,
                    feedforward=lambda phi_d: 40000.0 * phi_d, lockstep=True)
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)
    c.set_setpoint(0, 0.2)
    first = c.control(S)
    assert first.pressure == pytest.approx(0.5 * 40000.0 * 0.2) and c.pid.updates == 0
    c.imu_sample(S + 3 * MS2, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S + 3 * MS2)
    second = c.control(S + 3 * MS2)
    assert c.pid.updates == 1 and c.pid.state.dt == pytest.approx(3 * MS2 * 1e-9)
    assert second.pressure == pytest.approx(1000.0 * 0.2 + 500.0 * 0.2 * 0.006 + 4000.0)


def test_pending_goal_starts_at_its_stamp_and_a_zero_time_point_is_a_step():
    c = _loop()
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)
    c.add_trajectory(2 * S, [(1.0, 0.5)], clock_ns=0)           # cubic over 1 s from t = 2 s
    c.add_trajectory(4 * S, [(0.0, -0.1)], clock_ns=0)          # step at t = 4 s
    assert len(c.pending) == 2 and c.control(S).phi_d == 0.0
    mid = c.control(2 * S + S // 2)
    assert mid.phi_d == pytest.approx(0.25) and mid.phi_d_dot == pytest.approx(0.75)
    assert c.control(3 * S).phi_d == pytest.approx(0.5) and len(c.pending) == 1
    assert c.control(4 * S).phi_d == pytest.approx(-0.1) and not c.pending


def test_goal_due_now_uses_the_sample_time_in_lockstep():
    c = _loop()
    c.imu_sample(7 * S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=0)
    c.add_trajectory(0, [(0.0, 0.3)], clock_ns=123)             # start 0: now = the sample stamp
    assert c.reference.command_time == pytest.approx(7.0) and c.control(7 * S).phi_d == pytest.approx(0.3)


def test_bad_goal_and_bad_setpoint_are_refused_and_logged():
    log = Log()
    c = _loop(log=log)
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)
    c.add_trajectory(0, [(1.0, 0.2), (0.5, 0.4)], clock_ns=S)   # times must increase
    assert not c.set_setpoint(S, float('nan'))
    assert c.control(S).phi_d == 0.0
    assert [lvl for lvl, _ in log].count('error') == 1 and any('non-finite' in m for _, m in log)


def test_disable_faults_and_enable_restarts_with_a_first_cycle():
    c = _loop()
    _run(c, S, 10)
    c.fault('disabled by request')
    assert c.mode == MODE_FAULT and c.control(S + 20 * MS2) is None
    assert c.safe_output(0).pressure == 0.0 and c.faults == 1
    c.enable()
    assert c.mode == MODE_ACTIVE and c.last_update_ns is None


def test_sigma_must_be_a_sign():
    with pytest.raises(ValueError, match='sigma'):
        ControlLoop(PidGains(kp=1.0), 0.5)


def test_rotation_samples_are_zeroed_like_imu_samples():
    a, b = _loop(), _loop()
    a.imu_sample(S, _q(0.2), (0.0, 0.0, 0.1), rx_ns=S)
    b.rotation_sample(S, 0.2, 0.1)
    a.imu_sample(S + MS2, _q(0.25), (0.0, 0.0, 0.1), rx_ns=S + MS2)
    b.rotation_sample(S + MS2, 0.25, 0.1)
    assert a.phi == pytest.approx(b.phi, abs=1e-12) and a.phi == pytest.approx(0.05)
    assert a.phi_dot == b.phi_dot == pytest.approx(0.1)


# ---------------------------------------------------------------- pauses, driver saturation
def _timer_loop(log=None, **kw):
    return ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, log=log,
                       nominal_period=0.002, **kw)


def test_a_control_period_far_longer_than_nominal_is_not_integrated_over():
    log = Log()
    c = _timer_loop(log=log)
    _run(c, 0, 3)                                # active, first cycle done
    c.set_setpoint(3 * MS2, 0.5)
    out = c.control(4 * MS2)
    i_before = out.state[STATE_NAMES.index('i_term')]
    # the process was stopped for 1 s: the next cycle must not add Ki * e * 1 s
    t = 4 * MS2 + S
    assert c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)
    out = c.control(t)
    di = out.state[STATE_NAMES.index('i_term')] - i_before
    assert di == pytest.approx(94803.0 * 0.5 * 0.002, rel=1e-6)   # one nominal period, not 1 s
    assert c.long_periods == 1 and any('not integrated over' in m for _, m in log)
    # ordinary periods (and moderate jitter) are integrated normally
    out2 = c.control(t + 3 * MS2)
    assert out2.state[STATE_NAMES.index('i_term')] - out.state[STATE_NAMES.index('i_term')] == \
        pytest.approx(94803.0 * 0.5 * 0.006, rel=1e-6)
    assert c.long_periods == 1


def test_without_a_nominal_period_long_gaps_integrate_as_before():
    c = ControlLoop(PidGains(kp=0.0, ki=100.0, output_max=P_MAX), 1.0)
    _run(c, 0, 2)
    c.set_setpoint(2 * MS2, 1.0)
    c.control(3 * MS2)
    out = c.control(3 * MS2 + S)
    assert out.state[STATE_NAMES.index('i_term')] == pytest.approx(100.0 * (0.004 + 1.0), rel=1e-6)


def _saturate(c, t0, seconds, measured, phi=0.0, out=None):
    t = t0
    while t < t0 + int(seconds * S):
        c.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        c.pressure_feedback(t, measured(out))
        out = c.control(t)
        t += MS2
    return t, out


def test_driver_side_saturation_holds_the_integrator_at_the_measured_pressure():
    log = Log()
    limit = 2.0 * 6894.757293168                    # the driver's p_max, lowered live
    tol = 0.5 * 6894.757293168
    c = _timer_loop(log=log, saturation_tolerance=tol, saturation_time=0.25)
    _run(c, 0, 3)
    c.set_setpoint(3 * MS2, 1.0)                    # far away: the PID wants more than 2 psi
    t, out = _saturate(c, 4 * MS2, 3.0, lambda o: min(limit, o.pressure if o else 0.0))
    assert c.driver_saturated and c.driver_saturations == 1
    assert out.pressure <= limit + tol + 1e-6       # not wound up to its own 10 psi
    # the integrator stopped when the saturation was recognised (not wound up towards 10 psi)
    i_held = out.state[STATE_NAMES.index('i_term')]
    assert i_held <= 94803.0 * 1.0 * (0.25 + 0.1)   # rise above the limit + saturation_time
    t, out = _saturate(c, t, 1.0, lambda o: min(limit, o.pressure), out=out)
    assert out.state[STATE_NAMES.index('i_term')] == pytest.approx(i_held)
    assert any('driver saturated' in m for _, m in log)
    # the driver's limit is restored: the command follows the regulator up, no step to p_max
    t, out = _saturate(c, t, 0.004, lambda o: o.pressure, out=out)
    assert out.pressure <= limit + 3 * tol + 1e-6   # one tolerance per cycle


def test_without_feedback_or_tolerance_the_own_limit_applies():
    limit = 2.0 * 6894.757293168
    for kw, feed in (({'saturation_tolerance': 0.0}, True), ({'saturation_tolerance': 3447.0}, False)):
        # (the rotation is held at 0 for 3 s at full pressure: the plant-response check is off here)
        c = _timer_loop(response_timeout=0.0, **kw)
        _run(c, 0, 3)
        c.set_setpoint(3 * MS2, 1.0)
        t, out = 4 * MS2, None
        for _ in range(1500):
            c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)
            if feed:
                c.pressure_feedback(t, limit)
            out = c.control(t)
            t += MS2
        assert out.pressure == pytest.approx(P_MAX) and not c.driver_saturated


def test_a_regulator_lagging_a_step_is_not_driver_saturation():
    c = _timer_loop(saturation_tolerance=3447.0, saturation_time=0.25)
    _run(c, 0, 3)
    c.set_setpoint(3 * MS2, 1.0)
    p = [0.0]

    def regulator(o):                               # 100 psi/s ramp towards the command
        if o is not None:
            p[0] += max(-1379.0, min(1379.0, o.pressure - p[0]))
        return p[0]
    _saturate(c, 4 * MS2, 1.0, regulator)
    assert c.driver_saturations == 0
    assert c.pid.state.output == pytest.approx(P_MAX)


# ---------------------------------------------------------------- console re-arm
def _tick_run(c, t0_ns, n, period=MS2, phi=0.0):
    outs = []
    for k in range(n):
        t = t0_ns + k * period
        assert c.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        outs.append(c.tick(t))
    return outs


def test_rearm_after_a_long_vent_restores_control_every_time():
    """Vent (disable) → seconds of FAULT with samples flowing → enable: the timer loop
    controls again at once and stays active (no stale sensor-check state across the fault)."""
    log = Log()
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, log=log,
                    nominal_period=0.002, sensor_timeout=2.0)
    t = 0
    for _cycle in range(20):
        _tick_run(c, t, 50)
        t += 50 * MS2
        c.check_sensor(t)                       # a check just before the vent
        c.fault('disabled by request')
        outs = _tick_run(c, t, 3000, period=MS2)   # 6 s latched: 0 Pa every cycle
        assert all(o.safe and o.pressure == 0.0 for o in outs)
        t += 3000 * MS2
        c.enable()
        c.set_setpoint(t, 0.3)
        outs = _tick_run(c, t, 500)
        t += 500 * MS2
        assert c.mode == MODE_ACTIVE and not any(o.safe for o in outs)
        assert outs[-1].pressure > 0.0
    assert c.faults == 20 and c.late_wakeups == 0


def test_a_real_silence_right_after_enable_is_a_sensor_fault_not_a_late_wakeup():
    log = Log()
    c = ControlLoop(PidGains(kp=10342.0), 1.0, log=log, nominal_period=0.002, sensor_timeout=0.5)
    _tick_run(c, 0, 10)
    c.check_sensor(10 * MS2)
    c.fault('disabled by request')
    c.enable()                                  # the IMU stopped meanwhile (last sample at 18 ms)
    t = 5 * S
    c.tick(t)
    c.tick(t + MS2)
    assert c.mode == MODE_FAULT and c.faults == 2 and c.late_wakeups == 0
    assert any('IMU silent' in m for _, m in log)


def test_our_own_stall_is_not_sensor_silence():
    """After a 1 s SIGSTOP of the controller the hot loop checks twice (2 ms apart) before
    the executor takes the queued IMU samples: not a silent IMU (the controller faulted)."""
    c = _timer_loop(log=Log())
    _run(c, 0, 3)
    c.sensor_timeout = 0.5
    t = 4 * MS2
    for k in range(10):                  # checks every 2 ms while samples arrive
        assert not c.check_sensor(t + k * MS2)
    t_stop = t + 9 * MS2
    t = t_stop + S                       # stopped for 1 s
    assert not c.check_sensor(t) and not c.check_sensor(t + MS2) and not c.check_sensor(t + 2 * MS2)
    assert c.mode == MODE_ACTIVE
    # a sensor still silent a timeout after our stall is reported
    k = 3
    while not c.check_sensor(t + k * MS2):
        k += 1
        assert k < 1000
    running = (t_stop - 2 * MS2) + k * MS2     # silence while we ran: before the stop and after it
    assert c.mode == MODE_FAULT and 0.5 * S < running <= 0.5 * S + 3 * MS2


def test_a_dead_sensor_is_found_however_the_checks_jitter():
    """Checks at timeout/2 with jitter (the executor's sensor timer): never taken for stalls."""
    c = _timer_loop(log=Log())
    _run(c, 0, 3)
    c.sensor_timeout = 0.5
    t, last = 4 * MS2, 2 * MS2
    tripped = None
    for _ in range(10):
        t += int(0.26 * S)
        if c.check_sensor(t):
            tripped = t
            break
    assert tripped is not None and (tripped - last) * 1e-9 < 0.5 + 2 * 0.26


# ------------------------------------------------------------------ reachable range, plant faults
LIMITS = (0.0, 2.5)   # rad: what the node passes from free_sim.linear.reachable_rotation


def _stuck_run(c, t0, seconds, phi_of_t):
    out = None
    for k in range(int(seconds / 0.002)):
        t = t0 + k * MS2
        c.imu_sample(t, _q(phi_of_t(k * 0.002)), (0.0, 0.0, 0.0), rx_ns=t)
        out = c.control(t) if c.mode == MODE_ACTIVE else out
    return out


def test_setpoints_and_waypoints_outside_the_reachable_range_are_clamped_and_counted():
    log = Log()
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True, log=log,
                    rotation_limits=LIMITS)
    _run(c, 0, 2)
    assert c.set_setpoint(0, 1e6)
    assert c.reference.target == LIMITS[1] and c.clamped_targets == 1
    assert any(lvl == 'warn' and 'clamped' in m for lvl, m in log)
    assert c.set_setpoint(0, -3.0) and c.reference.target == LIMITS[0] and c.clamped_targets == 2
    assert c.set_setpoint(0, 1.0) and c.reference.target == 1.0 and c.clamped_targets == 2   # inside: as sent
    assert not c.set_setpoint(0, math.inf) and not c.set_setpoint(0, math.nan)   # dropped
    assert c.reference.target == 1.0
    c.add_trajectory(0, [(1.0, 2.0), (2.0, 40.0)], 2 * MS2)
    assert c.reference.target == LIMITS[1] and c.clamped_targets == 3
    assert c.reference.sample(c.reference.command_time + 1.0).phi == pytest.approx(2.0)   # in range: kept


def test_rotation_far_outside_the_reachable_range_is_a_plant_fault():
    log = Log()
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True, log=log,
                    rotation_limits=LIMITS, range_fault_margin=1.0)
    _run(c, 0, 2)
    c.set_setpoint(0, 2.5)
    # overshoot within the margin (ramped: the estimator unwraps): still controlling
    out = _stuck_run(c, 2 * MS2, 1.0, lambda t: 3.4 * t)
    assert c.mode == MODE_ACTIVE and not out.safe
    out = _run(c, 600 * MS2, 1, phi=3.6)       # beyond it: running away / out of the model's domain
    assert c.mode == MODE_FAULT and out.safe and out.pressure == 0.0 and c.plant_faults == 1
    assert any(lvl == 'error' and 'reachable range' in m for lvl, m in log)
    _stuck_run(c, 602 * MS2, 1.0, lambda t: 3.6 * (1.0 - t))   # latched: 0 Pa whatever the rotation does
    assert c.mode == MODE_FAULT and c.control(1200 * MS2) is None
    c.enable()
    out = _run(c, 1300 * MS2, 3, phi=0.0)
    assert c.mode == MODE_ACTIVE and out.pressure > 0.0


def test_full_pressure_without_the_rotation_following_is_a_plant_fault():
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True,
                    response_timeout=2.0, response_min_motion=0.05)
    _run(c, 0, 2)
    c.set_setpoint(0, 1.0)
    _stuck_run(c, 2 * MS2, 5.0, lambda t: 0.0)            # burst / blocked FREE: nothing moves
    assert c.mode == MODE_FAULT and c.plant_faults == 1 and 'commanded' in c.last_fault


def test_a_slow_but_moving_free_at_full_pressure_is_not_a_fault():
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True,
                    response_timeout=2.0, response_min_motion=0.05)
    _run(c, 0, 2)
    c.set_setpoint(0, 1.0)
    out = _stuck_run(c, 2 * MS2, 8.0, lambda t: 0.1 * t)    # 0.1 rad/s: saturated all along, but moving
    assert c.mode == MODE_ACTIVE and c.plant_faults == 0 and out.pressure == pytest.approx(P_MAX)


def test_resume_after_a_freeze_is_bumpless():
    """A 1 s SIGSTOP of the controller mid-step on the rig: meanwhile the driver's watchdog
    vented and the FREE fell back, so the error is much larger on resume.  The first
    command after the freeze must continue from the last one before (it jumped from
    23.7 kPa to 33 kPa: the proportional term of the new error on top of the held
    integral), and the PID then moves on from there at its ordinary pace."""
    from free_sim.imu_model import ImuModel
    from free_sim.lockstep import Stepper
    from free_sim.model import FreeModel, load_parameter_set
    from free_sim.regulator import RegulatorModel
    kp, ki = 10342.0, 94803.0
    c = ControlLoop(PidGains(kp=kp, ki=ki, output_max=P_MAX), 1.0, nominal_period=0.002)
    sim = Stepper(FreeModel(load_parameter_set('thesis_sec6_2_40deg')), RegulatorModel.from_profile('enfield_tr'),
                  ImuModel('ideal'), MS2, P_MAX)

    def tick(k, command=True):
        x = sim.measure()
        c.imu_sample(sim.t_ns, x.imu.orientation, x.imu.angular_velocity, rx_ns=sim.t_ns)
        out = c.control(sim.t_ns) if command else None
        if out is not None:
            sim.accept(out.pressure)
        sim.advance()
        return out

    outs = [tick(k) for k in range(10)]
    c.set_setpoint(sim.t_ns, 0.873)
    while c.phi < 0.5 * 0.873:          # mid-step
        outs.append(tick(0))
    last = outs[-1].pressure
    # frozen for 1 s: no control; the driver's watchdog vents after 0.25 s
    for k in range(500):
        if k == 125:
            sim.accept(0.0)
        tick(k, command=False)
    e_before, e_after = 0.873 - outs[-1].phi, 0.873 - c.phi
    assert kp * (e_after - e_before) > 3000.0      # the freeze left a much larger error behind
    first = tick(0).pressure
    assert abs(first - last) <= ki * e_after * 0.002 + 1.0, (last, first)   # one nominal period of I
    assert c.long_periods == 1
    # afterwards ordinary control: each step bounded by P on the motion plus I over a period
    prev, phi_prev = first, c.phi
    for _ in range(50):
        out = tick(0)
        assert abs(out.pressure - prev) <= kp * abs(c.phi - phi_prev) + ki * abs(0.873 - c.phi) * 0.002 + 1.0
        prev, phi_prev = out.pressure, c.phi


def test_a_free_that_fell_back_and_rises_again_at_full_pressure_is_not_a_fault():
    """Saturated all along: it moves up, falls back (the driver vented), then rises again —
    each part slower than the window needs, but moving from its lowest point."""
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True,
                    response_timeout=2.0, response_min_motion=0.05)
    _run(c, 0, 2)
    c.set_setpoint(0, 2.0)

    def phi(t):   # up 0.04 rad in 1.5 s, back to 0 by 2.0 s, then up at 0.1 rad/s
        return 0.04 * t / 1.5 if t < 1.5 else max(0.0, 0.04 - 0.08 * (t - 1.5)) if t < 2.5 else 0.1 * (t - 2.5)
    _stuck_run(c, 2 * MS2, 4.5, phi)
    assert c.mode == MODE_ACTIVE and c.plant_faults == 0


def test_resume_waits_for_fresh_samples_before_the_bumpless_transfer():
    """After a freeze the samples that queued up meanwhile arrive over the first cycles,
    oldest first: the rotation the loop sees is stale until the newest one is fresh.  The
    transfer must use the fresh rotation, else the P term jumps as the backlog drains."""
    kp, ki = 10342.0, 94803.0
    c = ControlLoop(PidGains(kp=kp, ki=ki, output_max=P_MAX), 1.0, nominal_period=0.002, sensor_timeout=0.5)
    t = 0
    for _ in range(5):
        c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)
        c.control(t)
        t += MS2
    c.set_setpoint(t, 0.873)
    for _ in range(100):                    # mid-step at 0.4 rad, the integrator holding
        c.imu_sample(t, _q(0.4), (0.0, 0.0, 0.0), rx_ns=t)
        last = c.control(t).pressure
        t += MS2
    # frozen 1 s; meanwhile the FREE fell back to 0 (vented after 0.25 s): the samples queue up
    queued = [(t + k * MS2, 0.4 * min(1.0, max(0.0, (175 - k) / 50))) for k in range(500)]
    t += 500 * MS2
    outs = []
    for chunk in range(5):                  # the backlog drains over 5 cycles, 100 samples each
        for stamp, phi in queued[chunk * 100:(chunk + 1) * 100]:
            c.imu_sample(stamp, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        outs.append(c.control(t).pressure)
        t += MS2
    c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)   # fresh
    outs.append(c.control(t).pressure)
    assert c.long_periods == 1
    steps = [b - a for a, b in zip([last] + outs, outs)]
    assert max(abs(d) for d in steps) <= ki * 0.873 * 0.002 + 1.0, (last, outs)   # one period of I at most


def test_resume_before_the_backlog_arrives_and_after_a_late_cycle_is_still_bumpless():
    """The first cycles after a freeze may run before the transport delivers any queued
    sample (its threads were stopped too): the newest sample is then the one taken just
    before the freeze, received on time, but 1 s old.  The loop must not take it for fresh
    (a transfer on it, then the backlog's fallen-back rotation: a P jump of Kp x 0.4 rad).
    And the cycle that finally sees a fresh sample may itself be late (20 ms): the held
    time is not integrated at the old error either."""
    kp, ki = 10342.0, 94803.0
    c = ControlLoop(PidGains(kp=kp, ki=ki, output_max=P_MAX), 1.0, nominal_period=0.002, sensor_timeout=0.5)
    t = 0
    for _ in range(5):
        c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)
        c.control(t)
        t += MS2
    c.set_setpoint(t, 0.873)
    for _ in range(100):                    # mid-step at 0.4 rad
        c.imu_sample(t, _q(0.4), (0.0, 0.0, 0.0), rx_ns=t)
        last = c.control(t).pressure
        t += MS2
    t_freeze = t
    t += 1000 * MS2 // 2                    # frozen 1 s
    outs = [c.control(t).pressure]          # before the backlog: no new sample yet
    t += MS2
    outs.append(c.control(t).pressure)
    t += MS2
    for k in range(0, 450, 90):             # the backlog (FREE fallen back to 0) drains, its
        for j in range(90):                 # newest samples (the last 0.1 s) not delivered yet
            c.imu_sample(t_freeze + (k + j) * MS2, _q(0.0 if k + j > 150 else 0.4), (0.0, 0.0, 0.0), rx_ns=t)
        outs.append(c.control(t).pressure)
        t += MS2
    t += 10 * MS2                           # a late cycle (20 ms) sees the first fresh sample
    c.imu_sample(t, _q(0.0), (0.0, 0.0, 0.0), rx_ns=t)
    outs.append(c.control(t).pressure)
    assert c.long_periods == 1
    steps = [b - a for a, b in zip([last] + outs, outs)]
    # held until the fresh sample, then one nominal period of I at the 0.873 rad error
    assert all(d == 0.0 for d in steps[:-1]), steps
    assert 0.0 < steps[-1] <= ki * 0.873 * 0.002 + 1.0, (last, outs)


def test_enable_after_a_long_vent_recaptures_the_zero_a_short_one_keeps_it():
    """An IMU's heading drifts while the vented FREE sits at rest: after >= REZERO_AFTER s at
    0 Pa the zero is taken again from the next sample (the FREE at rest reads 0); after a
    brief fault the FREE may not have deflated yet, so the zero stays."""
    log = Log()
    c = _loop(log=log)
    _run(c, S, 10, phi=0.0)
    c.fault('disabled by request')
    drift = math.radians(12.0)                    # heading drift accumulated while vented
    n = int(ControlLoop.REZERO_AFTER * 500) + 50
    _run_faulted = [c.imu_sample(S + (10 + k) * MS2, _q(drift * k / n), (0.0, 0.0, 0.0),
                                 rx_ns=S + (10 + k) * MS2) for k in range(1, n + 1)]
    assert all(_run_faulted) and c.mode == MODE_FAULT
    assert c.phi == pytest.approx(drift, abs=1e-6)          # the old zero: the drift shows as rotation
    c.enable()
    assert c.rezeros == 1 and any('zero re-captured' in m for _, m in log)
    t = S + (11 + n) * MS2
    c.imu_sample(t, _q(drift), (0.0, 0.0, 0.0), rx_ns=t)
    assert c.mode == MODE_ACTIVE and c.phi == pytest.approx(0.0, abs=1e-9)

    c2 = _loop(log=Log())
    _run(c2, S, 10, phi=0.0)
    c2.fault('disabled by request')
    _run_faulted = [c2.imu_sample(S + (10 + k) * MS2, _q(0.01 * k), (0.0, 0.0, 0.0), rx_ns=S + (10 + k) * MS2)
                    for k in range(1, 100)]                   # 0.2 s vented
    c2.enable()
    assert c2.rezeros == 0 and c2.mode == MODE_ACTIVE and c2.phi == pytest.approx(0.99, abs=1e-6)


# ---------------------------------------------------------------- state while vented
def _deflation(phi0, t, tau=0.15):
    """A vented FREE relaxing to rest: first order from phi0 (an independent test signal)."""
    return phi0 * math.exp(-t / tau)


def test_vented_lockstep_answers_every_sample_with_the_measured_rotation():
    """VENT ALL (~/enable false): each sample still gets exactly one answer, 0 Pa stamped
    with the sample, whose phi is that sample's rotation (the FREE deflating), and the
    reference stays the set-point control resumes on enable."""
    c = _loop()
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)          # zero captured at rest
    c.set_setpoint(S, 0.7)
    c.fault('disabled by request')
    t0, n, phi0 = S + MS2, 500, 0.7
    for k in range(n):
        t = t0 + k * MS2
        phi = _deflation(phi0, k * MS2 * 1e-9)
        assert c.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        out = c.cycle(t)
        assert out is not None and out.t_ns == t and out.pressure == 0.0 and out.safe
        assert out.measured and out.state[-1] == MODE_FAULT
        assert out.phi == pytest.approx(phi, abs=1e-9)
        assert out.phi_d == 0.7 and out.phi_d_dot == 0.0
    assert out.phi < math.radians(0.1)                           # deflated to rest, and it shows
    assert c.mode == MODE_FAULT


def test_plant_fault_trip_keeps_one_answer_per_sample_and_the_rotation_flowing():
    """A rotation far outside the reachable range trips FAULT inside control(): that sample
    and every later one are answered once, each with its measured rotation."""
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True,
                    rotation_limits=(0.0, 1.0), range_fault_margin=0.2)
    phis = [0.0] * 5 + [1.5] + [1.5 - 0.01 * k for k in range(1, 100)]
    answers = []
    for k, phi in enumerate(phis):
        t = S + k * MS2
        assert c.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        answers.append(c.cycle(t))
    assert c.plant_faults == 1 and c.mode == MODE_FAULT
    assert all(a is not None for a in answers) and len(answers) == len(phis)
    vented = answers[5:]
    assert all(a.safe and a.pressure == 0.0 and a.measured for a in vented)
    assert [a.phi for a in vented] == pytest.approx(phis[5:], abs=1e-9)


def test_vented_timer_ticks_publish_fresh_rotation_and_the_resumed_trajectory():
    """Timer trigger in FAULT: a tick with a fresh sample carries that sample's rotation
    and the running trajectory's reference (corrected Eq. 3.29, sampled at the tick); once
    the sensor is silent the ticks carry no measurement (only 0 Pa and the state)."""
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, sensor_timeout=0.1,
                    nominal_period=0.002)
    c.imu_sample(S, _q(0.0), (0.0, 0.0, 0.0), rx_ns=S)
    tf, phif = 2.0, 0.8
    c.add_trajectory(0, [(tf, phif)], S)                          # starts now (t = 1 s)
    _tick_run(c, S, 50)
    c.fault('disabled by request')
    for k in range(50, 400):
        t = S + k * MS2
        phi = _deflation(0.3, (k - 50) * MS2 * 1e-9)
        assert c.imu_sample(t, _q(phi), (0.0, 0.0, 0.0), rx_ns=t)
        out = c.tick(t)
        tau = k * MS2 * 1e-9
        ref = 3 * phif * tau ** 2 / tf ** 2 - 2 * phif * tau ** 3 / tf ** 3
        ref_rate = 6 * phif * tau / tf ** 2 - 6 * phif * tau ** 2 / tf ** 3
        assert out.safe and out.pressure == 0.0 and out.measured
        assert out.phi == pytest.approx(phi, abs=1e-9)
        assert out.phi_d == pytest.approx(ref, abs=1e-9) and out.phi_d_dot == pytest.approx(ref_rate, abs=1e-9)
    last = S + 399 * MS2
    ages_ms = [15 * k for k in range(1, 26)]                      # no samples for 0.375 s
    silent = [c.tick(last + a * 1_000_000) for a in ages_ms]
    assert all(o.safe and o.pressure == 0.0 for o in silent)
    assert [o.measured for o in silent] == [a < 100 for a in ages_ms]   # sensor_timeout 0.1 s


def test_idle_at_zero_pressure_recaptures_the_drifting_heading_zero():
    """Set-point 0 and 0 Pa: the FREE sits at rest while the IMU's heading drifts away
    (0.2 deg/s, the BNO055's).  After REZERO_AFTER s of that the zero is taken again, so φ
    reads the rest as 0 again instead of the drift of the whole idle time; a FREE held by
    pressure (a set-point) is never re-zeroed."""
    log = Log()
    c = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, nominal_period=0.002, log=log)
    drift = math.radians(0.2)                      # rad/s; heading grows: the PI commands 0 Pa
    n = int(3.0 * ControlLoop.REZERO_AFTER * 500)  # 3 x REZERO_AFTER of idle
    for k in range(n):
        t = k * MS2
        c.imu_sample(t, _q(drift * t * 1e-9), (0.0, 0.0, 0.0), rx_ns=t)
        assert c.control(t).pressure == 0.0
    # re-captured every REZERO_AFTER s: φ never reads more than one period's drift (plus one sample)
    assert c.rezeros >= 2 and any('zero re-captured' in m for _, m in log)
    assert abs(c.phi) <= drift * ControlLoop.REZERO_AFTER + 1e-6
    held = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, nominal_period=0.002)
    held.imu_sample(0, _q(0.0), (0.0, 0.0, 0.0), rx_ns=0)
    held.set_setpoint(0, 0.3)
    for k in range(n):
        t = k * MS2
        held.imu_sample(t, _q(0.3), (0.0, 0.0, 0.0), rx_ns=t)
        held.control(t)
    assert held.rezeros == 0 and held.phi == pytest.approx(0.3)
