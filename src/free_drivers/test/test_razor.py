"""Razor M0 stock-firmware CSV and Razor AHRS #YPR= parsing (no ROS)."""
import math

import pytest

from free_common.units import DEG, STANDARD_GRAVITY
from free_drivers.imu_types import quat_from_euler_zyx
from free_drivers.line_framer import LineFramer
from free_drivers.razor import (
    DEFAULT_LAYOUT,
    RazorCsvParser,
    RazorSession,
    YprParser,
    infer_layouts,
    parse_layout,
    split_fields,
)

DEFAULT_LINE = '123456, 0.01, -0.02, 1.00, 0.50, -0.25, 0.00, 22.50, -4.10, 40.30'
QUAT_LINE = DEFAULT_LINE + ', 0.9888, 0.0000, 0.0000, 0.1494'


def test_default_layout_and_si_units():
    p = RazorCsvParser()
    s = p.parse_line(DEFAULT_LINE)
    assert p.layout == DEFAULT_LAYOUT and not p.ambiguous
    assert s.device_time == pytest.approx(123.456)
    assert s.linear_acceleration == pytest.approx((0.01 * STANDARD_GRAVITY, -0.02 * STANDARD_GRAVITY,
                                                   STANDARD_GRAVITY))
    assert s.angular_velocity == pytest.approx((0.5 * DEG, -0.25 * DEG, 0.0))
    assert s.orientation is None
    assert s.extras['magnetic_field_T'] == pytest.approx((22.5e-6, -4.1e-6, 40.3e-6))


def test_quaternion_layout_normalised():
    p = RazorCsvParser()
    s = p.parse_line(QUAT_LINE)
    assert p.layout == DEFAULT_LAYOUT + ('quat',)
    assert math.sqrt(sum(c * c for c in s.orientation)) == pytest.approx(1.0)
    assert s.orientation[3] == pytest.approx(0.1494 / math.hypot(0.9888, 0.1494))


def test_decimals_disambiguate_equal_field_counts():
    # 11 fields: time+accel+gyro+quat (4-decimal quaternion) vs time+accel+gyro+mag+heading
    quat = '5, 0.01, 0.02, 1.00, 0.10, 0.20, 0.30, 0.7071, 0.0000, 0.0000, 0.7071'
    head = '5, 0.01, 0.02, 1.00, 0.10, 0.20, 0.30, 0.70, 0.00, 0.00, 0.71'
    assert RazorCsvParser().parse_line(quat) and infer_layouts(*split_fields(quat))[0] == \
        ('time', 'accel', 'gyro', 'quat')
    assert infer_layouts(*split_fields(head))[0] == ('time', 'accel', 'gyro', 'mag', 'heading')


def test_euler_and_heading_layout_keeps_firmware_angles_out_of_orientation():
    line = '7, 0.9888, 0.0000, 0.0000, 0.1494, 0.00, 0.00, 17.19, 17.19'
    p = RazorCsvParser()
    s = p.parse_line(line)
    assert p.layout == ('time', 'quat', 'euler', 'heading')
    assert s.extras['firmware_euler_deg'] == (0.0, 0.0, 17.19)
    assert s.orientation is not None


def test_raw_mode_integers_are_not_mistaken_for_calculated_values():
    raw = '1000, 16384, -120, 300, 12, -5, 3, 150, -27, 269'
    p = RazorCsvParser()
    assert p.parse_line(raw) is None
    assert p.drops['unknown_layout'] == 1


def test_learned_layout_misfits_are_dropped_then_relearned():
    p = RazorCsvParser()
    assert p.parse_line(DEFAULT_LINE)
    bad = '123456, 0.01, -0.02, 99.00, 0.50, -0.25, 0.00, 22.50, -4.10, 40.30'  # 99 g
    for _ in range(p.RELEARN_AFTER - 1):
        assert p.parse_line(bad) is None
    assert p.drops['implausible'] == p.RELEARN_AFTER - 1
    assert p.parse_line(DEFAULT_LINE) is not None


def test_fixed_layout_checks_field_count_and_plausibility():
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
    p = RazorCsvParser()
    assert p.parse_line(line) is None
    assert p.drops[reason] == 1


def test_firmware_text_lines_are_messages_not_drops():
    p = RazorCsvParser()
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


def test_ypr_parser():
    p = YprParser()
    s = p.parse_line('#YPR=90.00,10.00,-5.00')
    q = quat_from_euler_zyx(90 * DEG, 10 * DEG, -5 * DEG)
    assert s.orientation == pytest.approx(q)
    assert s.angular_velocity is None and s.linear_acceleration is None
    assert p.parse_line('#YPR=1,2') is None and p.drops['field_count'] == 1
    assert p.parse_line('#YPR=999,0,0') is None and p.drops['implausible'] == 1
    assert p.parse_line('#YPR=a,b,c') is None and p.drops['garbage'] == 1
    assert p.parse_line('0.1, 0.2, 0.3') is None and p.drops['garbage'] == 2
    assert p.parse_line('#SYNCH00') is None and p.messages == 1


class FakeLink:
    def __init__(self, chunks=()):
        self.chunks = list(chunks)
        self.written = []
        self.connected = True

    def read(self):
        return self.chunks.pop(0) if self.chunks else b''

    def write(self, data, inter_char_delay=0.0):
        self.written.append(bytes(data))
        return True

    def flush_input(self):
        return 0


def test_session_sends_q_once_when_quaternion_missing_and_gives_up():
    t = [0.0]
    lines = [b'\r\n'] + [(DEFAULT_LINE + '\r\n').encode()] * 30
    link = FakeLink(lines)
    s = RazorSession(clock=lambda: t[0])
    s.on_connect(link)
    for _ in range(31):
        s.poll(link)
    assert link.written == [b'q']
    t[0] = 10.0
    link.chunks = [(DEFAULT_LINE + '\r\n').encode()] * 20
    for _ in range(20):
        s.poll(link)
    assert link.written == [b'q']            # gave up: no second toggle (it would undo the first)
    assert s._toggle_gave_up


def test_session_does_not_toggle_when_quaternion_present_or_disabled():
    link = FakeLink([b'\r\n'] + [(QUAT_LINE + '\r\n').encode()] * 20)
    s = RazorSession()
    s.on_connect(link)
    out = [x for _ in range(21) for x in s.poll(link)]
    assert len(out) == 20 and link.written == []
    link2 = FakeLink([b'\r\n'] + [(DEFAULT_LINE + '\r\n').encode()] * 20)
    s2 = RazorSession(enable_quaternion=False)
    s2.on_connect(link2)
    for _ in range(21):
        s2.poll(link2)
    assert link2.written == []
