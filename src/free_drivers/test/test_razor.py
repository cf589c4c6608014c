"""Razor M0 stock-firmware CSV and Razor AHRS #YPR= parsing (no ROS)."""
import math
import time

import pytest

from free_common.imu_types import euler_zyx_from_quat
from free_common.units import DEG, STANDARD_GRAVITY
from free_drivers.emulators import RazorEmulator, StaticMotion
from free_drivers.line_framer import LineFramer
from free_drivers.razor.protocol import (
    DEFAULT_GROUPS,
    DEFAULT_LAYOUT,
    RazorCsvParser,
    RazorSession,
    YprParser,
    parse_layout,
)
from free_drivers.serial_link import SerialLink

DEFAULT_LINE = '123456, 0.01, -0.02, 1.00, 0.50, -0.25, 0.00, 22.50, -4.10, 40.30'
QUAT_LINE = DEFAULT_LINE + ', 0.9888, 0.0000, 0.0000, 0.1494'


def test_known_layout_and_si_units():
    p = RazorCsvParser(DEFAULT_LAYOUT)
    s = p.parse_line(DEFAULT_LINE)
    assert s.device_time == pytest.approx(123.456)
    assert s.linear_acceleration == pytest.approx((0.01 * STANDARD_GRAVITY, -0.02 * STANDARD_GRAVITY,
                                                   STANDARD_GRAVITY))
    assert s.angular_velocity == pytest.approx((0.5 * DEG, -0.25 * DEG, 0.0))
    assert s.orientation is None
    assert s.extras['magnetic_field_T'] == pytest.approx((22.5e-6, -4.1e-6, 40.3e-6))


def test_parser_needs_the_layout():
    with pytest.raises(ValueError):
        RazorCsvParser('auto')


def test_same_field_count_other_layout_is_never_published_as_this_one():
    # 11 fields: time+accel+mag+quat has the count of time+accel+gyro+quat; only the
    # stated layout decides, a line of another count is dropped, never re-interpreted
    p = RazorCsvParser('time,accel,gyro,quat')
    assert p.parse_line(DEFAULT_LINE) is None and p.drops['field_count'] == 1


def test_raw_mode_integers_are_dropped_as_raw_mode():
    raw = '1000, 16384, -120, 300, 12, -5, 3, 150, -27, 269'
    p = RazorCsvParser(DEFAULT_LAYOUT)
    assert p.parse_line(raw) is None
    assert p.drops['raw_mode'] == 1 and p.last_raw


def test_fixed_layout_checks_field_count_and_quaternion_norm():
    p = RazorCsvParser('time,accel,gyro,mag,quat')
    assert p.parse_line(DEFAULT_LINE) is None and p.drops['field_count'] == 1
    assert p.parse_line(QUAT_LINE).orientation is not None
    assert p.parse_line(DEFAULT_LINE + ', 3.0, 0.0, 0.0, 0.0') is None
    assert p.drops['implausible'] == 1
    with pytest.raises(ValueError):
        parse_layout('accel,time')
    with pytest.raises(ValueError):
        parse_layout('time,bogus')


@pytest.mark.parametrize('line,reason', [
    ('12, 0.1, abc, 0.3', 'garbage'),
    ('1, 2,, 3', 'garbage'),
    ('1, nan, 2, 3', 'garbage'),
    ('1, inf, 2, 3', 'garbage'),
    (',,,,', 'garbage'),
])
def test_garbage_lines_counted(line, reason):
    p = RazorCsvParser(DEFAULT_LAYOUT)
    assert p.parse_line(line) is None
    assert p.drops[reason] == 1


def test_firmware_text_lines_are_messages_not_drops():
    p = RazorCsvParser(DEFAULT_LAYOUT)
    assert p.parse_line('IMU rate set to 10 Hz') is None
    assert p.messages == 1 and p.last_message == 'IMU rate set to 10 Hz' and p.drops.total == 0


def test_line_framer_partial_oversized_and_non_ascii():
    f = LineFramer(max_line=64)
    assert f.feed(b'tail of a line\r\n') == []            # first line after reset: partial
    assert f.drops['partial'] == 1
    data = b'a, 1\r\nb, 2\r'
    assert f.feed(data) == ['a, 1']
    assert f.feed(b'\n') == ['b, 2']
    assert f.feed(b'x' * 100) == [] and f.drops['oversized'] == 1
    assert f.feed(b'more junk\r\nok\r\n') == ['ok']       # rest of the long line discarded
    assert f.feed(b'\xff\xfe, 1\r\n') == [] and f.drops['garbage'] == 1
    f.feed(b'half a li')
    f.reset()
    assert f.drops['partial'] == 2
    assert f.feed(b'ne\r\nnew\r\n') == ['new']


def test_line_framer_byte_by_byte_equals_bulk():
    stream = (b'junk\r\n' + (DEFAULT_LINE + '\r\n').encode() * 3)
    a, b = LineFramer(), LineFramer()
    bulk = a.feed(stream)
    single = [ln for i in range(len(stream)) for ln in b.feed(stream[i:i + 1])]
    assert bulk == single == [DEFAULT_LINE] * 3


def test_ypr_parser_publishes_enu_flu():
    # Razor AHRS: yaw clockwise from north (NED), pitch nose-up, roll right-wing-down (FRD)
    p = YprParser()
    s = p.parse_line('#YPR=30.00,10.00,-5.00')
    roll, pitch, yaw = euler_zyx_from_quat(s.orientation)
    assert math.degrees(yaw) == pytest.approx(90.0 - 30.0, abs=1e-6)       # ENU: CCW from east
    assert math.degrees(pitch) == pytest.approx(-10.0, abs=1e-6)           # FLU: nose-up is -y
    assert math.degrees(roll) == pytest.approx(-5.0, abs=1e-6)
    assert s.angular_velocity is None and s.linear_acceleration is None
    assert p.parse_line('#YPR=1,2') is None and p.drops['field_count'] == 1
    assert p.parse_line('#YPR=999,0,0') is None and p.drops['implausible'] == 1
    assert p.parse_line('#YPR=a,b,c') is None and p.drops['garbage'] == 1
    assert p.parse_line('0.1, 0.2, 0.3') is None and p.drops['garbage'] == 2
    assert p.parse_line('#SYNCH00') is None and p.messages == 1


def test_yprag_rates_and_accel_in_flu_si():
    p = YprParser()
    # at rest, level, turning clockwise seen from above at 0.5 rad/s (FRD z down: +0.5)
    s = p.parse_line('#YPRAG=0.00,0.00,0.00,0.00,0.00,256.00,0.10,0.20,0.50')
    assert s.linear_acceleration == pytest.approx((0.0, 0.0, STANDARD_GRAVITY))
    assert s.angular_velocity == pytest.approx((0.10, -0.20, -0.50))


@pytest.mark.parametrize('flash', [
    ('time', 'accel', 'mag', 'quat'),              # 11 fields, like time+accel+gyro+quat
    ('accel', 'gyro', 'mag', 'heading'),           # 10 fields, like the stock default
    ('time',),
])
def test_session_finds_and_sets_the_layout_by_toggling(tmp_path, flash):
    with RazorEmulator(str(tmp_path / 'tty'), motion=StaticMotion(0.0), layout=flash) as emu:
        link = SerialLink(emu.path, 115200)
        assert link.try_open()
        sess = RazorSession(layout='auto')
        sess.on_connect(link)
        assert sess.layout == DEFAULT_GROUPS == emu.layout
        got = []
        end = time.monotonic() + 20
        while len(got) < 5 and time.monotonic() < end:
            got += sess.poll(link)
        assert got and got[-1].angular_velocity == pytest.approx((0, 0, 0))
        assert got[-1].orientation == pytest.approx((1, 0, 0, 0), abs=1e-3)
        link.close()


def test_session_with_a_stated_layout_writes_nothing(tmp_path):
    with RazorEmulator(str(tmp_path / 'tty'), layout=DEFAULT_GROUPS) as emu:
        link = SerialLink(emu.path, 115200)
        assert link.try_open()
        sess = RazorSession(layout=','.join(DEFAULT_GROUPS))
        sess.on_connect(link)
        end = time.monotonic() + 20
        got = []
        while len(got) < 5 and time.monotonic() < end:
            got += sess.poll(link)
        assert len(got) >= 5 and emu.toggles == []
        link.close()
