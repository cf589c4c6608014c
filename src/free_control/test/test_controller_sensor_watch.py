"""The control loop's sensor-silence fault without timing: the loop is given the clock,
the silence is made by ageing the last reception time."""
import pytest

from free_control.loop import MODE_ACTIVE, MODE_FAULT, ControlLoop
from free_control.pid import PidGains

S = 1_000_000_000
Q0 = (1.0, 0.0, 0.0, 0.0)


def _loop(**kw):
    return ControlLoop(PidGains(kp=10342.0, ki=94803.0), 1.0, sensor_timeout=0.1, **kw)


def _age(loop):
    """The clock time at which the last sample looks 5 timeouts old."""
    return loop.last_sample_rx + int(5 * loop.sensor_timeout * S)


def test_own_stall_is_not_a_sensor_fault():
    """After this process stalls, the overdue tick runs before the queued samples: no fault."""
    c = _loop()
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    assert c.mode == MODE_ACTIVE
    late = _age(c)                                # looks silent: the samples are still queued
    assert c.tick(late).safe is False
    assert c.mode == MODE_ACTIVE
    c.imu_sample(2 * S, Q0, (0.0, 0.0, 0.0), rx_ns=late)   # the queued sample arrives
    c.tick(late)
    c.tick(late + 1000)
    assert c.mode == MODE_ACTIVE and c.faults == 0


def test_silent_sensor_faults_on_the_next_tick():
    c = _loop()
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    late = _age(c)
    c.tick(late)
    assert c.mode == MODE_ACTIVE
    out = c.tick(late + 1000)                        # still nothing: the sensor really is silent
    assert c.mode == MODE_FAULT and c.faults == 1
    assert out.safe and out.pressure == 0.0 and out.state[-1] == MODE_FAULT
    c.imu_sample(2 * S, Q0, (0.0, 0.0, 0.0), rx_ns=late + 2000)   # latched until enable
    assert c.tick(late + 3000).pressure == 0.0
    assert c.mode == MODE_FAULT and c.faults == 1
    assert c.enable() == 'enabled' and c.mode == MODE_ACTIVE
    first = c.tick(late + 4000)                      # first cycle after enable: no PID step yet
    assert not first.safe and first.pressure == 0.0 and c.pid.updates == 0


def test_sample_trigger_check_confirms_too():
    c = _loop(lockstep=True)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    late = _age(c)
    assert not c.check_sensor(late)
    assert c.mode == MODE_ACTIVE
    assert c.check_sensor(late + 1000)
    assert c.mode == MODE_FAULT


def test_lockstep_stamp_is_the_clock_when_the_caller_lags():
    c = _loop(lockstep=True, stamp_is_clock=True)
    c.imu_sample(5 * S, Q0, (0.0, 0.0, 0.0), rx_ns=4 * S)   # the caller's /clock still says 4 s
    assert c.last_sample_rx == 5 * S
    assert not c.check_sensor(5 * S) and not c.check_sensor(5 * S)


@pytest.mark.parametrize('bad', [(float('nan'), 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)])
def test_bad_samples_do_not_count_as_alive(bad):
    c = _loop()
    assert not c.imu_sample(1 * S, bad, (0.0, 0.0, 0.0), rx_ns=1 * S)
    assert c.bad_samples == 1 and c.last_sample_rx is None and not c.check_sensor(100 * S)


def _logged():
    logs = []
    return logs, lambda level, msg: logs.append((level, msg))


def test_late_wakeup_of_the_controller_is_not_a_sensor_fault():
    """The checks themselves stopped (this process not scheduled for 0.24 s, the samples
    queued meanwhile): the overdue checks run back to back before the samples are taken."""
    logs, log = _logged()
    c = _loop(log=log)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    assert not c.check_sensor(1 * S + S // 20)          # on time: 50 ms after the sample
    stall = 1 * S + S // 20 + int(0.24 * S)             # the next check wakes up 0.24 s late
    assert not c.check_sensor(stall)
    assert not c.check_sensor(stall + 1000)             # ... and the one right behind it
    assert c.mode == MODE_ACTIVE and c.faults == 0 and c.late_wakeups == 1
    assert any(lv == 'warn' and 'woke up 0.240 s after its previous check' in m and 'not the sensor' in m
               for lv, m in logs), logs
    c.imu_sample(1 * S + S // 2, Q0, (0.0, 0.0, 0.0), rx_ns=stall + 2000)   # the queued samples
    assert not c.check_sensor(stall + S // 20)
    assert c.mode == MODE_ACTIVE and c.faults == 0


def test_silent_imu_with_the_controller_on_time_is_a_sensor_fault():
    """The checks run every 50 ms on time and no sample comes: the IMU is silent."""
    logs, log = _logged()
    c = _loop(log=log)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    tripped = [c.check_sensor(1 * S + k * S // 20) for k in range(1, 5)]   # 50, 100, 150, 200 ms
    assert tripped == [False, False, False, True]       # silent at 150 ms, confirmed at 200 ms
    assert c.mode == MODE_FAULT and c.faults == 1 and c.late_wakeups == 0
    errors = [m for lv, m in logs if lv == 'error']
    assert len(errors) == 1 and 'IMU silent' in errors[0] and 'sensor fault' in errors[0]
    assert 'checking on time' in errors[0] and 'stamped 0.200 s ago' in errors[0]


def test_reception_gap_with_continuous_stamps_is_a_late_delivery():
    """Samples stamped 2 ms apart but received 0.3 s apart: the sensor was on time, the
    controller (or the transport) was late — logged as such, not counted as a sensor gap."""
    logs, log = _logged()
    c = _loop(log=log)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    c.imu_sample(1 * S + 2_000_000, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S + int(0.3 * S))
    assert c.late_deliveries == 1 and c.sensor_gaps == 0 and c.mode == MODE_ACTIVE
    warn = [m for lv, m in logs if lv == 'warn']
    assert len(warn) == 1 and 'received 0.300 s apart but stamped 0.002 s apart' in warn[0]
    assert 'not the sensor' in warn[0]


def test_reception_gap_with_the_same_gap_in_the_stamps_is_the_sensor():
    logs, log = _logged()
    c = _loop(log=log)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    c.imu_sample(1 * S + int(0.3 * S), Q0, (0.0, 0.0, 0.0), rx_ns=1 * S + int(0.3 * S) + 500_000)
    assert c.sensor_gaps == 1 and c.late_deliveries == 0
    warn = [m for lv, m in logs if lv == 'warn']
    assert len(warn) == 1 and 'stamped 0.300 s apart' in warn[0] and 'the sensor was silent' in warn[0]


def test_short_reception_gaps_are_not_classified():
    logs, log = _logged()
    c = _loop(log=log)
    for k in range(5):     # 40 ms apart, under the 0.1 s timeout
        c.imu_sample(1 * S + k * 2_000_000, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S + k * 40_000_000)
    assert c.sensor_gaps == c.late_deliveries == 0 and not [m for lv, m in logs if lv == "warn"]


@pytest.mark.parametrize('stamp_gap_s,verdict', [(0.004, 'was NOT the sensor'), (0.5, 'was the sensor')])
def test_after_a_silence_fault_the_next_stamp_says_whether_it_was_the_sensor(stamp_gap_s, verdict):
    logs, log = _logged()
    c = _loop(log=log)
    c.imu_sample(1 * S, Q0, (0.0, 0.0, 0.0), rx_ns=1 * S)
    assert [c.check_sensor(1 * S + k * S // 20) for k in range(1, 5)][-1]     # fault at 200 ms
    assert c.mode == MODE_FAULT
    c.imu_sample(1 * S + int(stamp_gap_s * S), Q0, (0.0, 0.0, 0.0), rx_ns=1 * S + int(0.25 * S))
    assert c.mode == MODE_FAULT                                                 # still latched
    warn = [m for lv, m in logs if lv == 'warn']
    assert len(warn) == 1 and f'so the sensor fault {verdict}' in warn[0], warn
