"""Variense VMU931 emulator: binary data frames, ``var`` commands, status frame."""
from __future__ import annotations

import math
import struct
import time

from free_common.imu_types import euler_zyx_from_quat
from free_common.units import STANDARD_GRAVITY
from free_drivers.emulators.base import DeviceEmulator
from free_drivers.vmu931.protocol import (
    STREAM_ACCEL,
    STREAM_CHARS,
    STREAM_EULER,
    STREAM_GYRO,
    STREAM_HEADING,
    STREAM_MAG,
    STREAM_QUAT,
    data_frame,
    status_frame,
    text_frame,
    vector_frame,
)

_CHAR_STREAM = {v: k for k, v in STREAM_CHARS.items()}


class Vmu931Emulator(DeviceEmulator):
    """STAND-IN for a Variense VMU931 (frame layout: Variense "VMU931 User Guide" §
    "Data frames" / ``vmu_utils.h``; status byte layout and stream bits as in
    ``hardware-facts.md``).

    Output rate ``rate``: 1000 Hz (the device's default output rate; 200 Hz is its
    "low rate", reported in the status frame's low-rate byte).  Each enabled stream
    sends one frame per device millisecond tick, with the device's own uint32 ms
    timestamp (restarting at 0 on power-on, i.e. on every (re)plug); the frames of a
    1 kHz stream go out in bursts of several ms (the emulator thread ticks at ≤ 200 Hz,
    as a USB CDC device fills bulk packets) — byte-for-byte the same stream, without a
    1 kHz Python thread on this 2-core bench.  ``varX`` toggles stream X, ``vars``
    answers a status frame, ``vart``/``varl`` answer text frames like a self-test /
    calibration.  Faults: 'truncate' (half a frame), 'oversize' (wrong size byte),
    'corrupt' (wrong end byte), 'nan' (NaN payload), 'text' (a stray text frame),
    'lost_toggle' (the next stream toggle shows in the status frame but the frames do not
    change — an injected fault for a status that disagrees with the frames actually sent,
    not a documented vendor behaviour)."""

    name = 'vmu931'
    MAX_TICK_HZ = 200.0

    def __init__(self, link_path=None, rate: float = 1000.0, motion=None,
                 streams: int = STREAM_ACCEL | STREAM_GYRO | STREAM_EULER, seed: int = 1):
        super().__init__(link_path, min(float(rate), self.MAX_TICK_HZ), motion, seed)
        self.output_rate = float(rate)
        self.power_on_streams = int(streams)
        self.streams = int(streams)
        self._reported = int(streams)     # what the status frame says (differs after 'lost_toggle')
        self.low_rate = 1 if rate <= 200 else 0
        self.sent = {}                  # frames sent per type char
        self._tick = 0                  # device sample ticks since power-on
        self._power_on_t = None
        self._cmd = bytearray()
        self.commands = []
        self.command_gaps = []          # s between characters of each command (≥ 1 ms needed)
        self._last_char_t = None

    def on_plug(self) -> None:
        self.streams = self.power_on_streams   # settings persist in the device; keep them
        self._reported = self.streams
        self._cmd.clear()
        self._tick = 0
        self._power_on_t = None

    def on_input(self, data: bytes) -> bytes:
        now = time.monotonic()
        for _ in data:       # all bytes of one read arrived together: gap 0 between them
            if self._last_char_t is not None:
                self.command_gaps.append(now - self._last_char_t)
            self._last_char_t = now
        self._cmd += data
        out = b''
        while True:
            i = self._cmd.find(b'var')
            if i < 0:
                del self._cmd[:-2]
                break
            if len(self._cmd) < i + 4:
                del self._cmd[:i]
                break
            c = chr(self._cmd[i + 3])
            del self._cmd[:i + 4]
            self._last_char_t = None           # gaps are measured within a command
            self.commands.append(c)
            if c in _CHAR_STREAM:
                self._reported ^= _CHAR_STREAM[c]
                if not self.take_fault('lost_toggle'):
                    self.streams ^= _CHAR_STREAM[c]
                self.power_on_streams = self.streams
            elif c == 's':
                out += self.status()
            elif c == 't':
                out += text_frame('Self-test started.') + text_frame('Test passed. Your device works fine.')
            elif c == 'l':
                out += text_frame('Calibration started.') + text_frame('Calibration completed.')
        return out

    def status(self) -> bytes:
        return status_frame(0x07, 0x01 | 0x80, self.low_rate, self._reported)

    def frame(self, t: float) -> bytes:
        if self._power_on_t is None:
            self._power_on_t = t
        period = 1.0 / self.output_rate
        out = []
        while self._tick * period <= t - self._power_on_t:      # every device tick up to now
            dev_t = self._tick * period
            self._tick += 1
            out.append(self._frames_at(self._power_on_t + dev_t, int(round(dev_t * 1000))))
            if len(out) > 200:                                   # emulator thread starved
                self._tick = int((t - self._power_on_t) / period) + 1
                break
        return b''.join(out)

    def _frames_at(self, t: float, ts: int) -> bytes:
        q, gyro, accel = self.motion.state(t)
        frames = []
        if self.streams & STREAM_ACCEL:
            frames.append(vector_frame('a', ts, [a / STANDARD_GRAVITY for a in accel]))
        if self.streams & STREAM_GYRO:
            frames.append(vector_frame('g', ts, [math.degrees(w) for w in gyro]))
        if self.streams & STREAM_MAG:
            frames.append(vector_frame('c', ts, [0.22, -0.04, 0.40]))
        if self.streams & STREAM_QUAT:
            frames.append(vector_frame('q', ts, list(q)))
        if self.streams & STREAM_EULER:
            r, p, y = (math.degrees(a) for a in euler_zyx_from_quat(q))
            frames.append(vector_frame('e', ts, [r, p, y]))
        if self.streams & STREAM_HEADING:
            frames.append(vector_frame('h', ts, [math.degrees(euler_zyx_from_quat(q)[2]) % 360.0]))
        if frames and self.take_fault('truncate'):
            frames[-1] = frames[-1][:len(frames[-1]) // 2]
        if frames and self.take_fault('oversize'):
            f = bytearray(frames[0])
            f[1] = 60
            frames[0] = bytes(f) + bytes(40)
        if frames and self.take_fault('corrupt'):
            f = bytearray(frames[0])
            f[-1] = 0x00
            frames[0] = bytes(f)
        if frames and self.take_fault('nan'):
            kind = chr(frames[0][2])
            n = (len(frames[0]) - 8) // 4
            frames[0] = data_frame(kind, struct.pack('>I', ts) + struct.pack(f'>{n}f', *([math.nan] * n)))
        if self.take_fault('text'):
            frames.append(text_frame('Hello from the emulator.'))
        for f in frames:
            k = chr(f[2]) if f and f[0] == 0x01 and len(f) > 2 else 'other'
            self.sent[k] = self.sent.get(k, 0) + 1
        return b''.join(frames)
