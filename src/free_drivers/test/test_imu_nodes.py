"""IMU driver nodes as separate processes against their pty emulators (real rclpy + DDS).

Each driver executable is started from the install space; the emulator runs in this test
process on a pty whose symlink the driver opens.  Checked: streaming with the device's
orientation, REP 145 fields, garbage dropped + counted, unplug → nothing published →
replug → resumes with fresh data only, one "lost" log line, clean SIGTERM exit.

The machine is shared (2 cores, other test runs at the same time): every wait is on a
condition with a generous timeout, and "nothing published" checks use the driver's own
header stamps (taken at reception), not the arrival time at this process.
"""
import math
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Imu

from free_common.imu_types import twist_angle
from free_drivers.emulators import ArduinoEmulator, Bno055Emulator, RazorEmulator, StaticMotion, Vmu931Emulator

pytestmark = pytest.mark.system
WAIT = 30.0      # s: generous, a condition ends the wait as soon as it holds

DEVICES = {
    # exe, emulator factory, faults to inject, rate reported (the Razor M0's DMP heading is
    # relative to its power-on yaw: see RELATIVE)
    'razor': ('razor_imu', lambda p, m: RazorEmulator(p, motion=m, rate=100.0,
                                                      layout=('time', 'accel', 'gyro', 'mag', 'quat')),
              ['corrupt', 'truncate', 'oversize'], True),
    'bno055': ('bno055_imu', lambda p, m: Bno055Emulator(p, motion=m), ['overrun', 'truncate', 'oversize'], True),
    'vmu931': ('vmu931_imu', lambda p, m: Vmu931Emulator(p, motion=m), ['corrupt', 'truncate', 'oversize'], True),
    'arduino': ('arduino_bridge', lambda p, m: ArduinoEmulator(p, motion=m, rate=30.0),
                ['corrupt', 'truncate', 'oversize'], False),
}


RELATIVE = {'razor'}


def _expect(device, angle, power_on_angle):
    return angle - power_on_angle if device in RELATIVE else angle


def _angle(msg: Imu) -> float:
    o = msg.orientation
    return twist_angle((o.w, o.x, o.y, o.z))


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _common_params(port):
    return {'port': port, 'frame_id': 'cap_imu', 'reconnect_min': 0.05, 'reconnect_max': 0.4,
            'data_timeout': 0.5, 'diagnostics_period': 0.25,
            'orientation_covariance': [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4]}


@pytest.mark.parametrize('device', sorted(DEVICES))
def test_stream_garbage_unplug_replug(device, spawn, probe, diag, tmp_path):
    exe, make, faults, has_rate = DEVICES[device]
    link = str(tmp_path / 'ttyIMU')
    motion = StaticMotion(0.3)
    emu = make(link, motion)
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        node = spawn(exe, _common_params(link))
        probe.spin_until(lambda: len(imu) >= 15, WAIT, f'{device} imu/data')
        m = imu[-1][1]
        assert m.header.frame_id == 'cap_imu'
        assert _angle(m) == pytest.approx(_expect(device, 0.3, 0.3), abs=2e-3)
        assert m.orientation_covariance[0] == pytest.approx(1e-4)
        if has_rate:
            assert m.angular_velocity_covariance[0] == 0.0 and m.linear_acceleration.z == \
                pytest.approx(9.81, abs=0.02)
        else:   # the Arduino bridge reports the angle only (REP 145: -1 for unreported fields)
            assert m.angular_velocity_covariance[0] == -1.0 and m.linear_acceleration_covariance[0] == -1.0
        # garbage and broken frames: dropped and counted, streaming goes on
        emu.inject_garbage(b'\x00\x13\x37garbage\xff' * 3)
        for f in faults:
            emu.inject(f)
        n0 = len(imu)
        probe.spin_until(lambda: diag(diags, device).get('drops_total', '0') not in ('0', ''), WAIT,
                         'drops in diagnostics')
        probe.spin_until(lambda: len(imu) > n0 + 10, WAIT, 'stream after garbage')
        assert all(_angle(x) == pytest.approx(_expect(device, 0.3, 0.3), abs=2e-3) for _, x in imu[n0:])
        # unplug: nothing is published while the device is gone
        emu.unplug()
        t_unplug = time.time()
        probe.spin_until(lambda: diag(diags, device).get('connected') == 'False'
                         and int(diag(diags, device).get('open_failures', '0')) >= 1, WAIT,
                         'disconnected + a failed reopen in diagnostics')
        probe.spin_for(1.0)
        late = [x for _, x in imu if _stamp(x) > t_unplug + 0.3]
        assert late == [], f'{len(late)} messages published while unplugged'
        # replug with a new orientation: only fresh data comes out
        motion.fixed = 0.6          # (positive: the Arduino sketch reports |angle|)
        emu.replug()
        t_replug = time.time()
        probe.spin_until(lambda: sum(1 for t, _ in imu if t > t_replug) >= 10, WAIT, 'stream after replug')
        fresh = [x for t, x in imu if t > t_replug]
        assert all(_angle(x) == pytest.approx(_expect(device, 0.6, 0.6), abs=2e-3) for x in fresh)
        assert all(_stamp(x) > t_replug - 0.05 for x in fresh)
        probe.spin_until(lambda: diag(diags, device).get('reconnects') == '1', WAIT, 'reconnects=1')
        log = node.log()
        assert log.count('lost ') == 1, log                # logged once despite several retries
        assert 'Traceback' not in log
        node.signal(signal.SIGTERM)
        assert node.wait(10.0) == 0
    finally:
        emu.stop()


def test_bno055_calibration_status_and_wrong_chip_recovery(spawn, probe, diag, tmp_path):
    link = str(tmp_path / 'ttyBNO')
    emu = Bno055Emulator(link, motion=StaticMotion(0.1), chip_id=0x42, calibration_time=0.5)
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        node = spawn('bno055_imu', _common_params(link))
        probe.spin_until(lambda: 'CHIP_ID is 0x42' in node.log(), WAIT, 'wrong chip id error')
        # diagnostics come once per period and may lag the log under load: wait for them
        probe.spin_until(lambda: int(diag(diags, 'bno055').get('init_failures', '0')) >= 1, WAIT,
                         'init_failures in diagnostics')
        assert imu == [] and node.alive()
        emu.chip_id = 0xA0                        # the right device is plugged in
        emu.unplug()
        emu.replug()
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'stream after the right chip')
        probe.spin_until(lambda: diag(diags, 'bno055').get('calibration_sys') == '3', WAIT,
                         'calibration status in diagnostics')
        d = diag(diags, 'bno055')
        assert d['calibration_gyr'] == '3' and d['sys_status'] == 'sensor fusion running'
        assert node.log().count('CHIP_ID is 0x42') == 1     # identical errors are not repeated
    finally:
        emu.stop()


def test_razor_stock_flash_settings_are_switched_to_the_wanted_groups(spawn, probe, tmp_path):
    link = str(tmp_path / 'ttyRazor')
    motion = StaticMotion(0.2)
    emu = RazorEmulator(link, motion=motion)          # stock flash: time, accel, gyro, mag
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        spawn('razor_imu', _common_params(link))
        probe.spin_until(lambda: len(imu) >= 5, WAIT, 'orientation after the layout is set')
        assert emu.layout == ('time', 'accel', 'gyro', 'quat')
        assert _angle(imu[-1][1]) == pytest.approx(0.0, abs=2e-3)      # yaw 0 at power-on
        motion.fixed = 0.5
        n = len(imu)
        probe.spin_until(lambda: len(imu) > n + 5, WAIT, 'more samples')
        assert _angle(imu[-1][1]) == pytest.approx(0.3, abs=2e-3)      # turned by 0.3 rad
    finally:
        emu.stop()


def test_gyro_bias_removed_after_rest_window(spawn, probe, diag, tmp_path):
    link = str(tmp_path / 'ttyVMU')
    bias = (math.radians(1.5), math.radians(-0.8), math.radians(2.0))
    emu = Vmu931Emulator(link, motion=StaticMotion(0.0, gyro_bias=bias))
    emu.start()
    try:
        imu = probe.collect(Imu, '/imu/data')
        diags = probe.collect(DiagnosticArray, '/diagnostics')
        params = _common_params(link) | {'gyro_bias_duration': 1.0}
        spawn('vmu931_imu', params)
        probe.spin_until(lambda: len(imu) >= 20, WAIT, 'imu/data after the rest window')
        w = imu[-1][1].angular_velocity
        assert (w.x, w.y, w.z) == pytest.approx((0, 0, 0), abs=1e-4)
        probe.spin_until(lambda: diag(diags, 'vmu931').get('rest_calibration') == 'ok', WAIT, 'calibration ok')
        b = [float(x) for x in diag(diags, 'vmu931')['gyro_bias_rad_s'].split()]
        assert b == pytest.approx(list(bias), abs=1e-4)
    finally:
        emu.stop()
