"""Variense VMU931 over USB CDC: binary frames, big-endian payloads, stream toggling.

Frames (``hardware-facts.md``; Variense ``vmu_utils.h`` / the MPL-2.0 ``vmu931`` C
library by B. Meglicki were used to cross-check sizes):

* data ``01 size type payload… 04`` — ``size`` counts the whole frame;
  ``a`` accel (g), ``g`` gyro (dps), ``c`` mag, ``e`` Euler (deg): uint32 ms + 3 float32
  (20 bytes); ``q`` quaternion w,x,y,z: uint32 + 4 float32 (24); ``h`` heading: uint32 +
  1 float32 (12); ``s`` status: sensors, resolution, low-rate bytes + uint32 stream mask
  (11 bytes, no timestamp).
* text ``02 size type text… 03`` (calibration / self-test messages).

Commands are ASCII ``var`` + one char; stream chars toggle, so the driver reads the
status first and toggles only the streams that differ, with ≥ 1 ms between characters.
No rclpy here.
"""
from __future__ import annotations

import math
import struct
import time
from typing import Optional

from free_common.counters import DropCounter
from free_common.imu_types import ImuSample, quat_norm
from free_common.units import DEG, STANDARD_GRAVITY
from free_drivers.device_clock import DeviceClock

DATA_START, DATA_END = 0x01, 0x04
TEXT_START, TEXT_END = 0x02, 0x03
FRAME_SIZE = {ord('a'): 20, ord('g'): 20, ord('c'): 20, ord('e'): 20, ord('q'): 24,
              ord('h'): 12, ord('s'): 11}
MAX_FRAME = 255

STREAM_ACCEL = 0x01
STREAM_GYRO = 0x02
STREAM_QUAT = 0x04
STREAM_MAG = 0x08
STREAM_EULER = 0x10
STREAM_HEADING = 0x40
STREAM_CHARS = {STREAM_ACCEL: 'a', STREAM_GYRO: 'g', STREAM_QUAT: 'q', STREAM_MAG: 'c',
                STREAM_EULER: 'e', STREAM_HEADING: 'h'}
STREAM_NAMES = {'accel': STREAM_ACCEL, 'gyro': STREAM_GYRO, 'quat': STREAM_QUAT,
                'mag': STREAM_MAG, 'euler': STREAM_EULER, 'heading': STREAM_HEADING}
SENSORS = {0x01: 'accel', 0x02: 'gyro', 0x04: 'mag'}
INTER_CHAR_DELAY = 0.002     # s; the firmware needs ≥ 1 ms between command characters
POST_COMMAND_DELAY = 0.2     # s; the device may not answer right after commands


def command(char: str) -> bytes:
    if len(char) != 1:
        raise ValueError('VMU931 commands are var + one character')
    return b'var' + char.encode('ascii')


def streams_mask(names) -> int:
    mask = 0
    for n in names:
        key = n.strip().lower()
        if key not in STREAM_NAMES:
            raise ValueError(f'unknown VMU931 stream {n!r}; streams: {", ".join(STREAM_NAMES)}')
        mask |= STREAM_NAMES[key]
    return mask


def toggles_needed(current: int, wanted: int) -> list:
    """Command chars that turn stream mask ``current`` into ``wanted`` (toggle only diffs)."""
    diff = (current ^ wanted) & sum(STREAM_CHARS)
    return [STREAM_CHARS[bit] for bit in sorted(STREAM_CHARS) if diff & bit]


def data_frame(kind: str, payload: bytes) -> bytes:
    size = len(payload) + 4
    return bytes((DATA_START, size, ord(kind))) + payload + bytes((DATA_END,))


def text_frame(text: str, kind: str = 't') -> bytes:
    body = text.encode('ascii', 'replace')[:MAX_FRAME - 4]
    return bytes((TEXT_START, len(body) + 4, ord(kind))) + body + bytes((TEXT_END,))


def vector_frame(kind: str, timestamp_ms: int, values) -> bytes:
    return data_frame(kind, struct.pack('>I', int(timestamp_ms) & 0xFFFFFFFF) +
                      struct.pack(f'>{len(values)}f', *values))


def status_frame(sensors: int, resolution: int, low_rate: int, streams: int) -> bytes:
    return data_frame('s', struct.pack('>BBBI', sensors, resolution, low_rate, streams))


class VmuStatus:
    def __init__(self, sensors: int, resolution: int, low_rate: int, streams: int):
        self.sensors, self.resolution, self.low_rate, self.streams = sensors, resolution, low_rate, streams

    def as_dict(self) -> dict:
        return {'sensors': ','.join(n for b, n in SENSORS.items() if self.sensors & b) or 'none',
                'resolution': f'0x{self.resolution:02X}',
                'output_rate_hz': 200 if self.low_rate else 1000,
                'streams': ','.join(n for n, b in STREAM_NAMES.items() if self.streams & b) or 'none'}


class FrameParser:
    """Incremental VMU931 frame parser: bytes in, ``(type_char, value)`` tuples out.

    Values: ``(t_ms, (x, y, z))`` for a/g/c/e, ``(t_ms, (w, x, y, z))`` for q,
    ``(t_ms, h)`` for h, :class:`VmuStatus` for s, ``str`` for text frames (type 'text').
    Drops (counted, parser resynchronises on the next byte): ``garbage`` (bytes outside
    any frame), ``bad_length`` (size not the one of its type), ``bad_end`` (wrong end
    byte: truncated or corrupted frame), ``unknown_type``, ``nan``.  Never raises.
    """

    def __init__(self, drops: DropCounter | None = None):
        self.drops = drops if drops is not None else DropCounter()
        self._buf = bytearray()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list:
        self._buf += data
        buf = self._buf
        out = []
        i = 0
        n = len(buf)
        garbage = 0
        while i < n:
            b = buf[i]
            if b not in (DATA_START, TEXT_START):
                garbage += 1
                i += 1
                continue
            if i + 3 > n:
                break
            size, kind = buf[i + 1], buf[i + 2]
            if b == DATA_START:
                want = FRAME_SIZE.get(kind)
                if want is None:
                    self.drops.add('unknown_type')
                    i += 1
                    continue
                if size != want:
                    self.drops.add('bad_length')
                    i += 1
                    continue
            elif size < 4:
                self.drops.add('bad_length')
                i += 1
                continue
            if i + size > n:
                break
            end = buf[i + size - 1]
            if end != (DATA_END if b == DATA_START else TEXT_END):
                self.drops.add('bad_end')
                i += 1
                continue
            frame = bytes(buf[i:i + size])
            i += size
            if garbage:
                self.drops.add('garbage', garbage)
                garbage = 0
            decoded = self._decode(frame)
            if decoded is not None:
                out.append(decoded)
        if garbage:
            self.drops.add('garbage', garbage)
        del buf[:i]
        if len(buf) > 4 * MAX_FRAME:        # cannot happen with a valid stream; bound memory
            self.drops.add('oversized', len(buf))
            buf.clear()
        return out

    def _decode(self, frame: bytes):
        if frame[0] == TEXT_START:
            return ('text', frame[3:-1].decode('ascii', 'replace'))
        kind = chr(frame[2])
        payload = frame[3:-1]
        if kind == 's':
            sensors, res, low, streams = struct.unpack('>BBBI', payload)
            return ('s', VmuStatus(sensors, res, low, streams))
        t = struct.unpack('>I', payload[:4])[0]
        vals = struct.unpack(f'>{(len(payload) - 4) // 4}f', payload[4:])
        if not all(math.isfinite(v) for v in vals):
            self.drops.add('nan')
            return None
        if kind == 'h':
            return ('h', (t, vals[0]))
        return (kind, (t, vals))


class VmuConfigError(RuntimeError):
    pass


class Vmu931Session:
    """Status → toggle differing streams → verify; then samples on each quaternion frame.

    A sample combines the latest quaternion with the latest gyro and accel frames whose
    device time is within ``pair_window`` ms of it (otherwise that field is unreported).
    Without the quaternion stream the sample is emitted on gyro frames.  ``max_rate``
    decimates the device rate (1 kHz, or 200 Hz in low-rate mode — the status frame's
    low-rate byte) for publishing, on a fixed grid of device time: at most ``max_rate``
    samples per second, evenly spaced (1 kHz → 200 Hz keeps every 5th frame), counted
    as ``decimated`` (not a drop).  A repeated device timestamp is a ``duplicate``.

    ``streams_configured`` is reported only when the status frame matches the wanted
    streams **and** the frames that then arrive (over ``VERIFY_MS`` of device time) are
    exactly those streams; a mismatch is logged once.  Stamps come from the device's
    millisecond timestamps mapped to the host clock (:class:`DeviceClock`).
    """

    VERIFY_MS = 200

    default_baud = 115200

    def __init__(self, streams=('accel', 'gyro', 'quat'), max_rate: float = 200.0,
                 pair_window_ms: float = 20.0, status_timeout: float = 0.5, logger=None,
                 clock=time.monotonic, sleep=time.sleep):
        self.wanted = streams_mask(streams)
        if not self.wanted & (STREAM_QUAT | STREAM_GYRO):
            raise ValueError('VMU931 streams must include quat or gyro')
        self.min_interval = 1.0 / max_rate if max_rate > 0 else 0.0
        self.pair_window_ms = pair_window_ms
        self.status_timeout = status_timeout
        self.logger = logger
        self.clock = clock
        self.sleep = sleep
        self.drops = DropCounter()
        self.parser = FrameParser(self.drops)
        self.status_info: Optional[VmuStatus] = None
        self.decimated = 0
        self.texts = 0
        self.last_text = ''
        self.config_ok = False        # the status frame says the wanted streams are on
        self.frames_ok = False        # ... and the arriving frames agree
        self.duplicates = 0
        self.device_clock = DeviceClock()
        self._last = {}
        self._next_emit = None
        self._last_trigger_t = None
        self._seen = 0
        self._seen_from = None
        self._verify_logged = False

    # ---- configuration
    def _send(self, link, char: str) -> None:
        link.write(command(char), inter_char_delay=INTER_CHAR_DELAY)

    def request_status(self, link) -> Optional[VmuStatus]:
        for _ in range(3):
            self._send(link, 's')
            deadline = self.clock() + self.status_timeout
            while self.clock() < deadline:
                if not getattr(link, 'connected', True):
                    raise VmuConfigError('serial link lost while reading the VMU931 status')
                for kind, val in self.parser.feed(link.read()):
                    if kind == 's':
                        self.status_info = val
                        return val
                    if kind == 'text':
                        self._text(val)
        return None

    def on_connect(self, link) -> None:
        self.parser.reset()
        self._last.clear()
        self._next_emit = None
        self._last_trigger_t = None
        self.config_ok = False
        self.frames_ok = False
        self._seen = 0
        self._seen_from = None
        self._verify_logged = False
        self.device_clock.reset()
        st = self.request_status(link)
        if st is None:
            raise VmuConfigError('VMU931 sent no status frame (is this a VMU931?)')
        for _attempt in range(2):
            chars = toggles_needed(st.streams, self.wanted)
            if not chars:
                self.config_ok = True
                break
            for c in chars:
                self._send(link, c)
            self.sleep(POST_COMMAND_DELAY)
            st = self.request_status(link)
            if st is None:
                raise VmuConfigError('VMU931 sent no status frame after stream toggling')
        if not self.config_ok and self.logger is not None:
            self.logger.warning(f'VMU931 streams are {VmuStatus(0, 0, 0, st.streams).as_dict()["streams"]}'
                                f' after toggling, wanted {VmuStatus(0, 0, 0, self.wanted).as_dict()["streams"]}')
        if self.logger is not None:
            self.logger.info(f'VMU931 status: {st.as_dict()}')

    def _text(self, text: str) -> None:
        self.texts += 1
        self.last_text = text.strip()[:120]

    # ---- streaming
    def poll(self, link) -> list:
        data = link.read()
        if not data:
            return []
        return self.feed(data, self.clock())

    def _verify(self, kind: str, t_ms: int) -> None:
        if self.frames_ok or self._verify_logged:
            return
        bit = STREAM_NAMES.get({'a': 'accel', 'g': 'gyro', 'q': 'quat', 'c': 'mag', 'e': 'euler',
                                'h': 'heading'}.get(kind, ''), 0)
        if self._seen_from is None:
            self._seen_from = t_ms
        self._seen |= bit
        if (t_ms - self._seen_from) % 2**32 < self.VERIFY_MS:
            return
        if self._seen == self.wanted and self.config_ok:
            self.frames_ok = True
            return
        self._verify_logged = True
        names = VmuStatus(0, 0, 0, self._seen).as_dict()['streams']
        want = VmuStatus(0, 0, 0, self.wanted).as_dict()['streams']
        said = VmuStatus(0, 0, 0, self.status_info.streams).as_dict()['streams'] \
            if self.status_info is not None else 'nothing'
        if self.logger is not None:
            self.logger.warning(f'VMU931 frames arriving are {names}, wanted {want} (status frame said '
                                f'{said}): streams not configured — check the device / reconnect')

    def feed(self, data: bytes, rx_time: float | None = None) -> list:
        rx = self.clock() if rx_time is None else rx_time
        out = []
        quat_streamed = bool(self.status_info is None or self.status_info.streams & STREAM_QUAT) \
            and bool(self.wanted & STREAM_QUAT)
        for kind, val in self.parser.feed(data):
            if kind == 'text':
                self._text(val)
                continue
            if kind == 's':
                self.status_info = val
                continue
            self._last[kind] = val
            self._verify(kind, val[0])
            trigger = 'q' if quat_streamed else 'g'
            if kind != trigger:
                continue
            t_ms = val[0]
            if self._last_trigger_t is not None and t_ms == self._last_trigger_t:
                self.duplicates += 1
                continue
            self._last_trigger_t = t_ms
            host_t = self.device_clock.host_time(t_ms * 1e-3, rx)
            if not self._due(t_ms):
                self.decimated += 1
                continue
            sample = self._sample(t_ms, need_orientation=trigger == 'q')
            if sample is not None:
                sample.host_time = host_t
                out.append(sample)
        return out

    def _due(self, t_ms: int) -> bool:
        """Fixed decimation grid in device time: at most ``max_rate`` per second, evenly."""
        step = self.min_interval * 1000.0
        if step <= 0.0:
            return True
        if self._next_emit is None:
            self._next_emit = float(t_ms) + step
            return True
        ahead = ((t_ms - self._next_emit + 2**31) % 2**32) - 2**31      # ms, wrap-safe
        if ahead < -1e-6:
            return False
        # next slot on the grid; after a gap (lost frames, reconnect) restart from here
        self._next_emit = (self._next_emit + step) if ahead < step else float(t_ms) + step
        self._next_emit %= 2**32
        return True

    def _fresh(self, kind, t_ms):
        v = self._last.get(kind)
        if v is None or abs(((t_ms - v[0] + 2**31) % 2**32) - 2**31) > self.pair_window_ms:
            return None
        return v[1]

    def _sample(self, t_ms: int, need_orientation: bool) -> Optional[ImuSample]:
        s = ImuSample(device_time=t_ms * 1e-3)
        q = self._fresh('q', t_ms)
        if q is not None:
            n = quat_norm(q)
            if abs(n - 1.0) <= 0.05:
                s.orientation = tuple(c / n for c in q)
            elif need_orientation:
                self.drops.add('invalid_quaternion')
                return None
        g = self._fresh('g', t_ms)
        if g is not None:
            s.angular_velocity = tuple(w * DEG for w in g)
        a = self._fresh('a', t_ms)
        if a is not None:
            s.linear_acceleration = tuple(x * STANDARD_GRAVITY for x in a)
        e = self._fresh('e', t_ms)
        if e is not None:
            s.extras['euler_deg'] = tuple(e)
        return s

    def status(self) -> dict:
        d = {'streams_configured': self.config_ok and self.frames_ok,
             'status_streams_ok': self.config_ok, 'decimated': self.decimated,
             'duplicates': self.duplicates, 'device_clock_resets': self.device_clock.resets,
             'device_texts': self.texts, 'last_device_text': self.last_text}
        if self.status_info is not None:
            d.update({f'device_{k}': v for k, v in self.status_info.as_dict().items()})
        return d
