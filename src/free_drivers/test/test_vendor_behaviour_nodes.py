"""Real-device behaviours, over the installed driver executables on a pty.

Each emulator models the vendor's own firmware / datasheet behaviour (see the emulator
docstrings for the source); each test is a behaviour of the real device that a driver
written against the protocol summary alone gets wrong.
The machine is shared and loaded: waits are on conditions with generous timeouts, and
timing checks use the drivers' header stamps (device clock / request time), with margins.
"""
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Imu

from free_common.imu_types import euler_zyx_from_quat
from free_drivers.emulators import (
    ConstantRateMotion,
    RazorAhrsEmulator,
    RazorEmulator,
    StaticMotion,
    Vmu931Emulator,
)
from free_drivers.vmu931.protocol import STREAM_ACCEL, STREAM_GYRO, STREAM_QUAT

pytestmark = pytest.mark.system
WAIT = 40.0


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _params(port, **kw):
    return {'port': port, 'frame_id': 'cap_imu', 'reconnect_min': 0.05, 'reconnect_max': 0.4,
            'data_timeout': 0.5, 'diagnostics_period': 0.25} | kw


def test_rest_calibration_refuses_a_steady_rotation(spawn, probe, diag, tmp_path):
    """A constant 20 °/s has zero gyro variance: it must not become the "bias"."""
    link = str(tmp_path / 'ttyVMU')
    rate = math.radians(20.0)
    emu = Vmu931Emulator(link, motion=ConstantRateMotion(rate),
                         streams=STREAM_ACCEL | STREAM_GYRO | STREAM_QUAT)
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        node = spawn('vmu931_imu', _params(link, gyro_bias_duration=1.0))
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'imu/data after the rest window')
        w = imu[-1][1].angular_velocity
        assert w.z == pytest.approx(rate, abs=math.radians(0.5))      # still turning at 20 °/s
        probe.spin_until(lambda: 'not at rest' in diag(diags, 'vmu931').get('rest_calibration', ''),
                         WAIT, 'refused rest window in diagnostics')
        d = diag(diags, 'vmu931')
        assert d['rest_calibration_rejections'] == '1'
        assert 'previous bias kept' in d['rest_calibration']
        assert 'not at rest' in node.log() and 'Traceback' not in node.log()
    finally:
        emu.stop()


def test_vmu931_1khz_stream_is_published_at_most_max_rate_evenly(spawn, probe, diag, tmp_path):
    link = str(tmp_path / 'ttyVMU')
    emu = Vmu931Emulator(link, rate=1000.0, motion=StaticMotion(0.2),
                         streams=STREAM_ACCEL | STREAM_GYRO | STREAM_QUAT)
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        spawn('vmu931_imu', _params(link, max_rate=200.0))
        probe.spin_until(lambda: len(imu) >= 700, WAIT * 2, '700 messages')
        stamps = [_stamp(m) for _, m in imu[100:700]]
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        # at most max_rate (a 20 % slack would let 250 Hz through); device-clock
        # stamps make this independent of how the host read the bursts
        assert 190.0 <= rate <= 202.0, rate
        # evenly: every 5th 1 ms frame.  A stamp may shift by the transport-latency jitter
        # when the device-clock offset estimate steps down, so allow a few outliers
        even = sum(1 for g in gaps if abs(g - 0.005) < 0.0003)
        assert even >= 0.95 * len(gaps), sorted(gaps)[:10]
        probe.spin_until(lambda: diag(diags, 'vmu931').get('streams_configured') == 'True', WAIT,
                         'streams verified against the arriving frames')
        d = diag(diags, 'vmu931')
        assert d['device_output_rate_hz'] == '1000' and int(d['decimated']) > 0
    finally:
        emu.stop()


def test_vmu931_status_that_disagrees_with_the_frames_is_not_configured(spawn, probe, diag, tmp_path):
    link = str(tmp_path / 'ttyVMU')
    # power-on streams lack the quaternion; the driver's 'varq' is lost on the wire but the
    # status frame then reports the quaternion on: only the arriving frames tell the truth
    emu = Vmu931Emulator(link, rate=200.0, motion=StaticMotion(0.2), streams=STREAM_ACCEL | STREAM_GYRO)
    emu.inject('lost_toggle', 1)
    emu.start()
    try:
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        node = spawn('vmu931_imu', _params(link))
        probe.spin_until(lambda: 'frames arriving are' in node.log(), WAIT, 'mismatch warning')
        probe.spin_until(lambda: diag(diags, 'vmu931').get('status_streams_ok') is not None, WAIT,
                         'vmu931 diagnostics')
        d = diag(diags, 'vmu931')
        assert d['status_streams_ok'] == 'True' and d['streams_configured'] == 'False'
    finally:
        emu.stop()


def _q(msg):
    o = msg.orientation
    return (o.w, o.x, o.y, o.z)


@pytest.mark.parametrize('mode', ['ypr', 'yprag'])
def test_razor_ahrs_ned_output_is_published_enu_flu(mode, spawn, probe, tmp_path):
    """The FREE turns counter-clockwise seen from above (ENU yaw +) at 0.3 rad/s."""
    link = str(tmp_path / 'ttyAHRS')
    rate = 0.3
    emu = RazorAhrsEmulator(link, motion=ConstantRateMotion(rate, angle=0.4), mode=mode)
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        spawn('razor_imu', _params(link, format='ypr'))
        # the rate over >= 1 s of stamps after the first 20 samples: lines the emulator wrote
        # while the driver was still starting arrive as one burst (once: 0.57 rad/s measured
        # over the first 30 samples)
        probe.spin_until(lambda: len(imu) >= 20 and _stamp(imu[-1][1]) - _stamp(imu[20 if len(imu) > 20 else -1][1])
                         >= 1.0, WAIT, 'imu/data')
        m0, m1 = imu[20][1], imu[-1][1]
        yaw0 = euler_zyx_from_quat(_q(m0))[2]
        yaw1 = euler_zyx_from_quat(_q(m1))[2]
        # ENU yaw grows with a CCW turn (publishing 90° − yaw would turn it the other way)
        dt = _stamp(m1) - _stamp(m0)
        assert (yaw1 - yaw0) / dt == pytest.approx(rate, rel=0.25)
        roll, pitch, _ = euler_zyx_from_quat(_q(m1))
        assert abs(roll) < 0.01 and abs(pitch) < 0.01
        if mode == 'yprag':
            w, a = m1.angular_velocity, m1.linear_acceleration
            assert w.z == pytest.approx(rate, abs=0.01) and abs(w.x) < 0.01 and abs(w.y) < 0.01
            assert a.z == pytest.approx(9.81, abs=0.05)
            assert m1.angular_velocity_covariance[0] != -1.0
    finally:
        emu.stop()


def test_razor_m0_ambiguous_flash_layout_never_publishes_mag_as_gyro(spawn, probe, diag, tmp_path):
    """time+accel+mag+quat has the field count of time+accel+gyro+quat: a driver that
    guesses from the count publishes the magnetometer (22.5, -4.1, 40.3 µT) as angular velocity."""
    link = str(tmp_path / 'ttyRazor')
    emu = RazorEmulator(link, motion=StaticMotion(0.0), layout=('time', 'accel', 'mag', 'quat'))
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        node = spawn('razor_imu', _params(link))
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'imu/data')
        for _, m in imu:
            w = m.angular_velocity
            assert (w.x, w.y, w.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
        assert emu.layout == ('time', 'accel', 'gyro', 'quat')
        assert 'found by toggling' in node.log()
        probe.spin_until(lambda: 'heading' in diag(diags, 'razor'), WAIT, 'razor diagnostics')
        d = diag(diags, 'razor')
        assert d['heading'].startswith('relative')
        assert imu[-1][1].orientation_covariance[8] > 1.0       # yaw: relative, not absolute
    finally:
        emu.stop()


def test_razor_m0_paused_and_raw_mode_are_recovered_and_said(spawn, probe, tmp_path):
    link = str(tmp_path / 'ttyRazor')
    emu = RazorEmulator(link, motion=StaticMotion(0.0), layout=('time', 'accel', 'gyro', 'quat'),
                        calculated=False, logging=False)      # flash: raw mode, log paused
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        node = spawn('razor_imu', _params(link))
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'imu/data')
        log = node.log()
        assert 'paused' in log and 'raw mode' in log and 'Traceback' not in log
        assert emu.logging and emu.calculated
        a = imu[-1][1].linear_acceleration
        assert a.z == pytest.approx(9.81, abs=0.05)
    finally:
        emu.stop()


def test_razor_m0_host_stall_keeps_the_device_sample_spacing(spawn, probe, tmp_path):
    link = str(tmp_path / 'ttyRazor')
    emu = RazorEmulator(link, rate=100.0, motion=StaticMotion(0.0),
                        layout=('time', 'accel', 'gyro', 'quat'))
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        spawn('razor_imu', _params(link, layout='time,accel,gyro,quat'))
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'imu/data')
        emu.inject('stall', 40)           # 0.4 s of samples arrive in one read
        n = len(imu)
        probe.spin_until(lambda: emu.faults_done['stall'] >= 40 and len(imu) > n + 60, WAIT,
                         'samples after the stall')
        stamps = [_stamp(m) for _, m in imu[5:]]
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        # 100 Hz by the device clock: the 40 stalled samples keep their 10 ms spacing (stamped on
        # reception they would share one stamp: ~40 gaps of ~0).  A few short gaps are allowed
        # where the latency envelope (DeviceClock's offset) steps down on a loaded host.
        short = [g for g in gaps if g < 0.002]
        assert len(short) <= 3, (len(short), sorted(gaps)[:8])
        assert 0.009 < sorted(gaps)[len(gaps) // 2] < 0.011
    finally:
        emu.stop()


def test_bno055_overrun_bursts_are_backed_off_and_duplicates_dropped(spawn, probe, diag, tmp_path):
    from free_drivers.emulators import Bno055Emulator, SineMotion
    link = str(tmp_path / 'ttyBNO')
    emu = Bno055Emulator(link, motion=SineMotion(0.3, 0.5))
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        spawn('bno055_imu', _params(link, rate=200.0, axis_map_config=0x21, axis_map_sign=0x04))
        probe.spin_until(lambda: len(imu) >= 50, WAIT, 'imu/data')
        assert emu.regs[0x41] == 0x21 and emu.regs[0x42] == 0x04        # remap written in CONFIG
        emu.inject('overrun_burst', 3)
        probe.spin_until(lambda: emu.faults_done['overrun_burst'] >= 3, WAIT, 'three EE 07 bursts')
        n = len(imu)
        probe.spin_until(lambda: len(imu) > n + 50, WAIT, 'stream after the bursts')
        # re-sending at once through a burst runs at hundreds of requests/s; back-off keeps it far lower
        assert emu.burst_requests / emu.burst_seconds < 100.0, (emu.burst_requests, emu.burst_seconds)
        # polled at 200 Hz, the chip's 100 Hz fusion samples come twice: never published twice
        ms = [m for _, m in imu]
        dups = [(a, b) for a, b in zip(ms, ms[1:])
                if _q(a) == _q(b) and _stamp(b) - _stamp(a) < 0.0095]
        assert dups == []
        probe.spin_until(lambda: int(diag(diags, 'bno055').get('duplicates', '0')) > 0, WAIT,
                         'duplicates counted')
    finally:
        emu.stop()
