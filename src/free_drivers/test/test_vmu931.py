"""VMU931 binary frames, parser drops, stream toggling (no ROS)."""
import math
import struct
import time

import pytest

from free_common.imu_types import twist_angle
from free_drivers.emulators import StaticMotion, Vmu931Emulator
from free_drivers.serial_link import SerialLink
from free_drivers.vmu931 import protocol as V


def test_frame_sizes_and_big_endian_payload():
    a = V.vector_frame('a', 0x01020304, [1.0, -2.0, 0.5])
    assert len(a) == 20 and a[0] == 0x01 and a[1] == 20 and a[2] == ord('a') and a[-1] == 0x04
    assert a[3:7] == b'\x01\x02\x03\x04'
    assert a[7:11] == struct.pack('>f', 1.0)
    assert len(V.vector_frame('q', 1, [1, 0, 0, 0])) == 24
    assert len(V.vector_frame('h', 1, [90.0])) == 12
    s = V.status_frame(7, 0x81, 1, V.STREAM_QUAT | V.STREAM_GYRO)
    assert len(s) == 11 and s[3:] == bytes([7, 0x81, 1, 0, 0, 0, 6, 4])
    assert V.text_frame('Hi')[:3] == bytes([0x02, 6, ord('t')]) and V.text_frame('Hi')[-1] == 0x03


def test_parser_decodes_every_type():
    p = V.FrameParser()
    stream = (V.vector_frame('a', 10, [0.0, 0.0, 1.0]) + V.vector_frame('g', 10, [1.0, 2.0, 3.0]) +
              V.vector_frame('c', 10, [0.1, 0.2, 0.3]) + V.vector_frame('e', 10, [1.0, 2.0, 3.0]) +
              V.vector_frame('q', 10, [1.0, 0.0, 0.0, 0.0]) + V.vector_frame('h', 10, [45.0]) +
              V.status_frame(7, 0x81, 0, 0x07) + V.text_frame('Calibration completed.'))
    out = p.feed(stream)
    kinds = [k for k, _ in out]
    assert kinds == ['a', 'g', 'c', 'e', 'q', 'h', 's', 'text']
    assert out[1][1] == (10, (1.0, 2.0, 3.0))
    assert out[5][1] == (10, 45.0)
    assert out[6][1].streams == 0x07 and out[6][1].as_dict()['output_rate_hz'] == 1000
    assert out[7][1] == 'Calibration completed.'
    assert p.drops.total == 0


def test_parser_partial_frames_across_feeds_and_byte_by_byte():
    frame = V.vector_frame('g', 5, [1.0, 2.0, 3.0])
    p = V.FrameParser()
    got = []
    for i in range(len(frame) * 3):
        got += p.feed((frame * 3)[i:i + 1])
    assert len(got) == 3 and p.drops.total == 0


@pytest.mark.parametrize('mutate,reason', [
    (lambda f: b'\x55\xaa\x00' + f, 'garbage'),
    (lambda f: f[:1] + bytes([21]) + f[2:], 'bad_length'),     # size byte wrong (oversized)
    (lambda f: f[:-1] + b'\x00', 'bad_end'),                  # corrupted end byte
    (lambda f: f[:2] + b'z' + f[3:], 'unknown_type'),
    (lambda f: V.data_frame('g', struct.pack('>I', 1) + struct.pack('>3f', math.nan, 0, 0)), 'nan'),
])
def test_parser_drops_and_resynchronises(mutate, reason):
    good = V.vector_frame('g', 5, [1.0, 2.0, 3.0])
    p = V.FrameParser()
    out = p.feed(mutate(good) + good)
    assert p.drops[reason] >= 1
    assert out and out[-1] == ('g', (5, (1.0, 2.0, 3.0)))


def test_truncated_frame_followed_by_good_frames():
    good = V.vector_frame('a', 1, [0.0, 0.0, 1.0])
    p = V.FrameParser()
    out = p.feed(good[:9] + good + good)
    assert [k for k, _ in out] == ['a', 'a']
    assert p.drops.total >= 1


def test_toggles_only_what_differs():
    cur = V.STREAM_ACCEL | V.STREAM_GYRO | V.STREAM_EULER
    want = V.streams_mask(['accel', 'gyro', 'quat'])
    assert V.toggles_needed(cur, want) == ['q', 'e']
    assert V.toggles_needed(want, want) == []
    assert V.command('s') == b'vars'
    with pytest.raises(ValueError):
        V.streams_mask(['bogus'])


def test_session_reads_status_then_toggles_differing_streams(tmp_path):
    with Vmu931Emulator(str(tmp_path / 'tty'), motion=StaticMotion(-0.25)) as emu:
        link = SerialLink(emu.path, 115200)
        assert link.try_open()
        # command pacing measured where it is made, at the writes (the emulator's reads can
        # bunch characters together when its thread is descheduled on a loaded machine)
        writes, real_write = [], link._port.write
        link._port.write = lambda b: (writes.append((time.monotonic(), bytes(b))), real_write(b))[1]
        s = V.Vmu931Session(['accel', 'gyro', 'quat'], max_rate=100.0)
        s.on_connect(link)
        assert s.config_ok and emu.streams == V.streams_mask(['accel', 'gyro', 'quat'])
        assert emu.commands == ['s', 'q', 'e', 's']
        assert all(len(b) == 1 for _, b in writes) and b''.join(b for _, b in writes) == b'varsvarqvarevars'
        gaps = [t1 - t0 for (t0, _), (t1, _) in zip(writes, writes[1:])]
        assert min(gaps) >= 0.001                      # ≥ 1 ms between command characters
        got = []
        emu.inject('truncate')
        emu.inject('corrupt')
        emu.inject('nan')
        emu.inject('text')
        emu.inject_garbage(20)
        end = time.monotonic() + 30.0
        while len(got) < 60 and time.monotonic() < end:
            got += s.poll(link)
        # 200 Hz device decimated to 100 Hz, judged on the device's own clock (20 % slack)
        assert len(got) >= 60 and s.decimated > 0
        dev = [x.device_time for x in got]
        assert min(b - a for a, b in zip(dev, dev[1:])) >= 0.8 * 0.01 - 1e-9
        assert twist_angle(got[-1].orientation) == pytest.approx(-0.25, abs=1e-5)
        assert got[-1].linear_acceleration == pytest.approx((0, 0, 9.80665), abs=1e-4)
        assert s.drops['nan'] == 1 and s.drops.total >= 3 and s.texts == 1
        link.close()
        # second connection: already configured -> only the status request
        emu.commands.clear()
        link2 = SerialLink(emu.path, 115200)
        link2.try_open()
        V.Vmu931Session(['accel', 'gyro', 'quat']).on_connect(link2)
        assert emu.commands == ['s']
        link2.close()


def test_session_without_status_frame_raises(tmp_path):
    from free_drivers.emulators import PtyPort
    port = PtyPort(str(tmp_path / 'silent'))
    port.open()
    try:
        link = SerialLink(port.path, 115200)
        link.try_open()
        with pytest.raises(V.VmuConfigError, match='no status'):
            V.Vmu931Session(status_timeout=0.05).on_connect(link)
        link.close()
    finally:
        port.close()
