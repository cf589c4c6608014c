"""BNO055 UART register protocol: frames, parser, client retries, init, emulator status codes."""
import math
import os
import select
import struct
import time

import pytest

from free_common.imu_types import twist_angle
from free_drivers.bno055 import protocol as B
from free_drivers.emulators import Bno055Emulator, StaticMotion
from free_drivers.serial_link import SerialLink


def test_frame_builders_are_byte_exact():
    assert B.read_request(0x00, 1) == bytes.fromhex('AA 01 00 01')
    assert B.read_request(B.DATA_BLOCK_START, B.DATA_BLOCK_LEN) == bytes.fromhex('AA 01 08 20')
    assert B.write_request(B.OPR_MODE, b'\x0c') == bytes.fromhex('AA 00 3D 01 0C')
    assert B.read_response(b'\xa0') == bytes.fromhex('BB 01 A0')
    assert B.status_response(B.WRITE_SUCCESS) == bytes.fromhex('EE 01')
    for bad in ((0x80, 1), (0, 0), (0, 129)):
        with pytest.raises(ValueError):
            B.read_request(*bad)
    with pytest.raises(ValueError):
        B.write_request(0x3D, b'')


def test_status_codes_and_names():
    assert {c: B.status_name(c) for c in range(1, 11)} == {
        1: 'WRITE_SUCCESS', 2: 'READ_FAIL', 3: 'WRITE_FAIL', 4: 'REGMAP_INVALID_ADDRESS',
        5: 'REGMAP_WRITE_DISABLED', 6: 'WRONG_START_BYTE', 7: 'BUS_OVER_RUN_ERROR',
        8: 'MAX_LENGTH_ERROR', 9: 'MIN_LENGTH_ERROR', 10: 'RECEIVE_CHARACTER_TIMEOUT'}
    assert B.status_name(0x42).startswith('UNKNOWN')


def test_response_parser_incremental_and_drops():
    p = B.ResponseParser()
    assert p.feed(b'\xbb') == [] and p.feed(b'\x02\x01') == [] and p.pending == 3
    assert p.feed(b'\x02') == [('read', b'\x01\x02')]
    assert p.feed(b'\x00\x11\xee\x07') == [('status', 7)]
    assert p.drops['garbage'] == 2
    assert p.feed(b'\xee\x42\xee\x01') == [('status', 1)]       # 0x42 is no status code
    assert p.drops['bad_status'] == 1
    assert p.feed(b'\xbb\x00\xee\x02') == [('status', 2)]       # length 0 read
    assert p.drops['bad_length'] == 1
    assert p.feed(b'\xbb\x05\x01') == [] and p.reset() == 3


def test_data_block_scaling_round_trip():
    q = (math.cos(0.2), 0.0, 0.0, math.sin(0.2))
    raw = B.encode_data_block((0.1, -0.2, 9.81), (20.0, 0.0, -40.0), (1.5, -3.0, 10.0), (90.0, 1.0, -2.0), q)
    ints = struct.unpack('<16h', raw)
    assert ints[0:3] == (10, -20, 981)                     # 100 LSB per m/s²
    assert ints[6:9] == (24, -48, 160)                     # 16 LSB per dps
    assert ints[12] == round(q[0] * 16384)                 # 2^14 LSB = 1
    s = B.decode_data_block(raw)
    assert s.linear_acceleration == pytest.approx((0.1, -0.2, 9.81))
    assert s.angular_velocity == pytest.approx(tuple(math.radians(v) for v in (1.5, -3.0, 10.0)))
    assert s.orientation == pytest.approx(q, abs=1 / 16384)
    with pytest.raises(ValueError):
        B.decode_data_block(raw[:-1])


def test_calib_stat_decoding():
    assert B.decode_calib_stat(0b11_10_01_00) == {'sys': 3, 'gyr': 2, 'acc': 1, 'mag': 0}


class ScriptedLink:
    """Answers each request with the next scripted response (bytes or None = silence)."""

    def __init__(self, script):
        self.script = list(script)
        self.requests = []
        self._out = b''
        self.connected = True

    def flush_input(self):
        n, self._out = len(self._out), b''
        return n

    def write(self, data, inter_char_delay=0.0):
        self.requests.append(bytes(data))
        nxt = self.script.pop(0) if self.script else None
        self._out = nxt or b''

    def read(self):
        out, self._out = self._out, b''
        return out


def client(script, retries=3):
    t = [0.0]

    def clock():
        t[0] += 0.01
        return t[0]
    return B.Bno055Client(ScriptedLink(script), timeout=0.05, retries=retries, clock=clock,
                          sleep=lambda s: None)


def test_read_retries_over_run_then_succeeds():
    c = client([B.status_response(7), B.status_response(7), B.read_response(b'\xa0')])
    assert c.read_u8(B.CHIP_ID) == 0xA0
    assert c.drops['status_BUS_OVER_RUN_ERROR'] == 2
    assert len(c.link.requests) == 3


def test_over_run_beyond_retries_gives_up():
    c = client([B.status_response(7)] * 500, retries=2)
    with pytest.raises(B.Bno055Error, match='over-run'):
        c.read(B.CHIP_ID, 1)
    # EE 07 is waited out with back-off for OVERRUN_GIVE_UP s (not N instant retries)
    assert c.overrun_waits >= 3 and len(c.link.requests) == c.overrun_waits + 1


@pytest.mark.parametrize('code', [2, 3, 4, 5, 6, 8, 9, 10])
def test_error_statuses_raise_at_once_with_name(code):
    c = client([B.status_response(code)])
    with pytest.raises(B.Bno055StatusError) as ei:
        c.read(B.CHIP_ID, 1, 'read CHIP_ID')
    assert ei.value.code == code and B.status_name(code) in str(ei.value)
    assert len(c.link.requests) == 1
    c2 = client([B.status_response(code)])
    with pytest.raises(B.Bno055StatusError):
        c2.write(B.OPR_MODE, 0x0C)


def test_timeout_truncation_and_length_mismatch_are_retried():
    c = client([None, b'\xbb\x02\x01', b'\xbb\x02\x01\x02', b'\x00\x00\xbb\x01\x07'])
    assert c.read(B.OPR_MODE, 1) == b'\x07'
    assert c.drops['timeout'] == 1 and c.drops['truncated'] == 1
    assert c.drops['length_mismatch'] == 1 and c.drops['garbage'] == 2


def test_write_expects_write_success():
    c = client([B.status_response(1)])
    c.write(B.UNIT_SEL, 0)
    assert c.link.requests == [bytes.fromhex('AA 00 3B 01 00')]
    c = client([B.read_response(b'\x00'), B.status_response(1)])
    c.write(B.UNIT_SEL, 0)
    assert c.drops['unexpected_response'] == 1


def test_initialize_sequence_and_checks():
    ok = [B.status_response(1), B.read_response(b'\xa0'), B.status_response(1), B.status_response(1),
          B.read_response(b'\x00'), B.status_response(1), B.status_response(1),
          B.read_response(b'\x24\x00'), B.status_response(1), B.read_response(b'\x0c')]
    c = client(ok)
    c.initialize()
    assert c.link.requests == [bytes.fromhex(h) for h in (
        'AA 00 07 01 00', 'AA 01 00 01', 'AA 00 3D 01 00', 'AA 00 3B 01 00', 'AA 01 3B 01',
        'AA 00 41 01 24', 'AA 00 42 01 00', 'AA 01 41 02', 'AA 00 3D 01 0C', 'AA 01 3D 01')]
    wrong = client([B.status_response(1), B.read_response(b'\x55')])
    with pytest.raises(B.Bno055Error, match='CHIP_ID is 0x55'):
        wrong.initialize()
    unit = client(ok[:4] + [B.read_response(b'\x80')])
    with pytest.raises(B.Bno055Error, match='UNIT_SEL reads back 0x80'):
        unit.initialize()


# ------------------------------------------------------------------ against the pty emulator
@pytest.fixture
def emu(tmp_path):
    e = Bno055Emulator(str(tmp_path / 'ttyBNO'), motion=StaticMotion(0.4), calibration_time=0.3)
    e.start()
    yield e
    e.stop()


def raw_exchange(emu, data: bytes, expect: int = 0, wait=0.15, timeout=30.0) -> bytes:
    """Send raw bytes to the emulator through its pty slave, collect the answer: until
    ``expect`` bytes came (or ``timeout``; the emulator thread may be slow on a loaded
    machine), then ``wait`` s more for anything surplus."""
    fd = os.open(emu.path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, data)
        out = b''
        end = time.monotonic() + timeout
        while len(out) < expect and time.monotonic() < end:
            r, _, _ = select.select([fd], [], [], 0.02)
            if r:
                out += os.read(fd, 256)
        end = time.monotonic() + wait
        while time.monotonic() < end:
            r, _, _ = select.select([fd], [], [], 0.02)
            if r:
                out += os.read(fd, 256)
        return out
    finally:
        os.close(fd)


@pytest.mark.parametrize('request_hex,answer_hex', [
    ('AA 01 00 01', 'BB 01 A0'),                 # read CHIP_ID
    ('AA 00 3B 01 00', 'EE 01'),                 # write UNIT_SEL in CONFIG
    ('AA 00 00 01 00', 'EE 05'),                 # CHIP_ID is read-only
    ('55', 'EE 06'),                             # wrong start byte
    ('AA 07 00 01', 'EE 06'),                    # unknown operation
    ('AA 01 7F 02', 'EE 08'),                    # beyond the register map
    ('AA 01 80 01', 'EE 04'),                    # invalid address
    ('AA 01 00 00', 'EE 09'),                    # length 0
    ('AA 00 3B 00', 'EE 09'),
    ('AA 01', 'EE 0A'),                          # request cut short
])
def test_emulator_answers_with_real_status_codes(emu, request_hex, answer_hex):
    answer = bytes.fromhex(answer_hex)
    assert raw_exchange(emu, bytes.fromhex(request_hex), expect=len(answer)).hex(' ').upper() == answer_hex


def test_emulator_config_registers_only_in_config_mode_and_reset(emu):
    assert raw_exchange(emu, bytes.fromhex('AA 00 3D 01 0C'), 2) == b'\xee\x01'
    assert raw_exchange(emu, bytes.fromhex('AA 00 3B 01 00'), 2) == b'\xee\x01'   # acked …
    assert raw_exchange(emu, bytes.fromhex('AA 01 3B 01'), 3) == b'\xbb\x01\x80'  # … but ignored
    assert raw_exchange(emu, bytes.fromhex('AA 00 3F 01 20'), wait=0.3) == b''    # reset: no answer


def test_session_against_emulator_with_injected_faults(emu):
    link = SerialLink(emu.path, 115200)
    assert link.try_open()
    s = B.Bno055Session(rate=100.0, timeout=0.5, retries=4)   # generous: a shared, loaded machine
    emu.inject('overrun', 2)
    s.on_connect(link)
    assert emu.mode == B.MODE_NDOF and emu.regs[B.UNIT_SEL] == 0x00
    assert s.drops['status_BUS_OVER_RUN_ERROR'] == 2
    got = []
    emu.inject('overrun', 1)
    emu.inject('truncate', 1)
    emu.inject('oversize', 1)
    emu.inject('silent', 1)
    emu.inject_garbage(b'\x00\x11\x22\x33')
    end = time.monotonic() + 30.0
    while len(got) <= 20 and time.monotonic() < end:
        got += s.poll(link)
    link.close()
    assert len(got) > 20
    assert twist_angle(got[-1].orientation) == pytest.approx(0.4, abs=1e-3)
    d = s.drops.as_dict()
    assert d['status_BUS_OVER_RUN_ERROR'] == 3 and d['length_mismatch'] >= 1
    assert d['truncated'] + d.get('timeout', 0) >= 2 and d['garbage'] >= 4
    assert s.calibration is not None and s.status()['sys_status'] == 'sensor fusion running'


def test_session_read_fail_is_counted_and_streaming_continues(emu):
    link = SerialLink(emu.path, 115200)
    link.try_open()
    s = B.Bno055Session(rate=100.0, timeout=0.5)
    s.on_connect(link)
    emu.inject('read_fail', 1)
    got = []
    end = time.monotonic() + 30.0
    while len(got) <= 10 and time.monotonic() < end:
        got += s.poll(link)
    link.close()
    assert s.failed_polls == 1 and s.drops['status_READ_FAIL'] == 1 and len(got) > 10


def test_wrong_chip_id_fails_initialisation(tmp_path):
    with Bno055Emulator(str(tmp_path / 'tty'), chip_id=0x42) as e:
        link = SerialLink(e.path, 115200)
        link.try_open()
        with pytest.raises(B.Bno055Error, match='CHIP_ID is 0x42'):
            B.Bno055Session(timeout=0.5).on_connect(link)
        link.close()


def test_latency_timer_warning_names_the_cap_and_the_fix(tmp_path):
    from free_drivers.bno055.protocol import latency_advice, latency_timer_ms
    dev = tmp_path / 'sys' / 'bus' / 'usb-serial' / 'devices' / 'ttyUSB7'
    dev.mkdir(parents=True)
    (dev / 'latency_timer').write_text('16\n')
    port = tmp_path / 'ttyUSB7'
    port.write_text('')
    assert latency_timer_ms(str(port), str(tmp_path / 'sys')) == 16
    msg = latency_advice(str(port), 100.0, str(tmp_path / 'sys'))
    assert '16 ms' in msg and '~62 Hz' in msg and 'latency_timer' in msg and 'echo 1' in msg
    (dev / 'latency_timer').write_text('1\n')
    assert latency_advice(str(port), 100.0, str(tmp_path / 'sys')) == ''
    assert latency_timer_ms(str(tmp_path / 'ttyACM0'), str(tmp_path / 'sys')) is None
