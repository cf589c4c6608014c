"""Bosch BNO055 in UART mode (datasheet §4.7): register protocol, init sequence, decoding.

Wire format (``hardware-facts.md``):

* write ``AA 00 reg len data…`` → ``EE status`` (status 01 = write OK)
* read  ``AA 01 reg len``       → ``BB len data…`` or ``EE status``

Status codes: 01 write OK, 02 read fail, 03 write fail, 04 invalid address, 05 write
disabled, 06 wrong start byte, 07 bus over-run (common — retry), 08 max length, 09 min
length, 0A receive timeout.

Pieces: frame builders, :class:`ResponseParser` (incremental, bytes in, responses out,
bad bytes counted), :class:`Bno055Client` (request/response transactions with retries on
over-run and timeouts over any ``link`` with ``write``/``read``/``flush_input``), the init
sequence (CHIP_ID check → CONFIG → UNIT_SEL → NDOF, each verified by reading back) and
:class:`Bno055Session` (one poll = one burst read of accel … quaternion).  No rclpy.

Scaling (page 0, int16 little-endian): quaternion 2^14 LSB = 1, gyro 16 LSB/dps, accel
100 LSB per m/s² (UNIT_SEL = 0x00: m/s², dps, degrees, °C, Windows orientation).
"""
from __future__ import annotations

import math
import struct
import time
from typing import Optional

from free_common.counters import DropCounter
from free_common.imu_types import ImuSample, quat_norm
from free_common.units import DEG

# frame bytes
START = 0xAA
OP_WRITE = 0x00
OP_READ = 0x01
READ_OK = 0xBB
STATUS = 0xEE
MAX_READ_LEN = 128        # the UART protocol's length byte; longer reads are refused here

# status codes
WRITE_SUCCESS = 0x01
READ_FAIL = 0x02
WRITE_FAIL = 0x03
REGMAP_INVALID_ADDRESS = 0x04
REGMAP_WRITE_DISABLED = 0x05
WRONG_START_BYTE = 0x06
BUS_OVER_RUN_ERROR = 0x07
MAX_LENGTH_ERROR = 0x08
MIN_LENGTH_ERROR = 0x09
RECEIVE_CHARACTER_TIMEOUT = 0x0A
STATUS_NAMES = {
    WRITE_SUCCESS: 'WRITE_SUCCESS', READ_FAIL: 'READ_FAIL', WRITE_FAIL: 'WRITE_FAIL',
    REGMAP_INVALID_ADDRESS: 'REGMAP_INVALID_ADDRESS', REGMAP_WRITE_DISABLED: 'REGMAP_WRITE_DISABLED',
    WRONG_START_BYTE: 'WRONG_START_BYTE', BUS_OVER_RUN_ERROR: 'BUS_OVER_RUN_ERROR',
    MAX_LENGTH_ERROR: 'MAX_LENGTH_ERROR', MIN_LENGTH_ERROR: 'MIN_LENGTH_ERROR',
    RECEIVE_CHARACTER_TIMEOUT: 'RECEIVE_CHARACTER_TIMEOUT',
}

# page-0 registers
CHIP_ID = 0x00
CHIP_ID_VALUE = 0xA0
PAGE_ID = 0x07
ACC_DATA = 0x08
MAG_DATA = 0x0E
GYR_DATA = 0x14
EUL_DATA = 0x1A
QUA_DATA = 0x20
CALIB_STAT = 0x35
SYS_STATUS = 0x39
SYS_ERR = 0x3A
UNIT_SEL = 0x3B
OPR_MODE = 0x3D
SYS_TRIGGER = 0x3F
MODE_CONFIG = 0x00
MODE_IMU = 0x08           # datasheet Table 3-5: accel + gyro fusion, no magnetometer (relative yaw)
MODE_NDOF = 0x0C
MODES = {'ndof': MODE_NDOF, 'imu': MODE_IMU}
AXIS_MAP_CONFIG = 0x41    # datasheet §3.4 / Table 4-2: remapped X [1:0], Y [3:2], Z [5:4]; 0x24 = P1 default
AXIS_MAP_SIGN = 0x42      # datasheet §3.4: bit 2 X, bit 1 Y, bit 0 Z sign; 0x00 default
AXIS_MAP_CONFIG_DEFAULT = 0x24
AXIS_MAP_SIGN_DEFAULT = 0x00
FUSION_PERIOD_S = 0.01    # datasheet Table 3-14: fusion data output rate 100 Hz
UNIT_SEL_SI = 0x00        # accel m/s², gyro dps, Euler degrees, temperature °C, Windows
RESET_TRIGGER = 0x20      # SYS_TRIGGER reset: not acknowledged over UART, ~650 ms

DATA_BLOCK_START = ACC_DATA
DATA_BLOCK_LEN = QUA_DATA + 8 - ACC_DATA          # 32 bytes: accel, mag, gyro, euler, quaternion
STATUS_BLOCK_START = CALIB_STAT
STATUS_BLOCK_LEN = SYS_ERR - CALIB_STAT + 1       # 6 bytes: CALIB_STAT … SYS_ERR

QUAT_LSB = 1.0 / (1 << 14)
GYRO_LSB_DPS = 1.0 / 16.0
ACCEL_LSB_MS2 = 1.0 / 100.0
EULER_LSB_DEG = 1.0 / 16.0
MAG_LSB_UT = 1.0 / 16.0
CONFIG_SWITCH_S = 0.019   # ≥19 ms any → CONFIG
FUSION_SWITCH_S = 0.007   # ≥7 ms CONFIG → fusion mode

SYS_STATUS_NAMES = {0: 'idle', 1: 'system error', 2: 'initializing peripherals',
                    3: 'system initialization', 4: 'executing self-test',
                    5: 'sensor fusion running', 6: 'running without fusion'}


def status_name(code: int) -> str:
    return STATUS_NAMES.get(code, f'UNKNOWN_STATUS_0x{code:02X}')


def read_request(reg: int, length: int) -> bytes:
    if not 0 <= reg <= 0x7F:
        raise ValueError(f'BNO055 register 0x{reg:X} out of range')
    if not 1 <= length <= MAX_READ_LEN:
        raise ValueError(f'BNO055 read length {length} out of 1..{MAX_READ_LEN}')
    return bytes((START, OP_READ, reg, length))


def write_request(reg: int, data: bytes) -> bytes:
    data = bytes(data)
    if not 0 <= reg <= 0x7F:
        raise ValueError(f'BNO055 register 0x{reg:X} out of range')
    if not 1 <= len(data) <= MAX_READ_LEN:
        raise ValueError(f'BNO055 write length {len(data)} out of 1..{MAX_READ_LEN}')
    return bytes((START, OP_WRITE, reg, len(data))) + data


def read_response(data: bytes) -> bytes:
    data = bytes(data)
    return bytes((READ_OK, len(data))) + data


def status_response(code: int) -> bytes:
    return bytes((STATUS, code))


class ResponseParser:
    """Incremental parser of BNO055 responses: ``('read', data)`` / ``('status', code)``.

    Bytes before a response start (``BB``/``EE``) are counted as ``garbage``; an ``EE`` with
    an unknown status code as ``bad_status``; a read with length 0 or > 128 as
    ``bad_length`` (the parser re-synchronises on the following byte).  Never raises.
    """

    def __init__(self, drops: DropCounter | None = None):
        self.drops = drops if drops is not None else DropCounter()
        self._buf = bytearray()

    def reset(self) -> int:
        """Drop buffered bytes; returns how many were pending (a truncated response)."""
        n = len(self._buf)
        self._buf.clear()
        return n

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list:
        self._buf += data
        out = []
        buf = self._buf
        i = 0
        while i < len(buf):
            b = buf[i]
            if b == STATUS:
                if i + 1 >= len(buf):
                    break
                code = buf[i + 1]
                if code in STATUS_NAMES:
                    out.append(('status', code))
                    i += 2
                else:
                    self.drops.add('bad_status')
                    i += 1
            elif b == READ_OK:
                if i + 1 >= len(buf):
                    break
                n = buf[i + 1]
                if n == 0 or n > MAX_READ_LEN:
                    self.drops.add('bad_length')
                    i += 1
                    continue
                if i + 2 + n > len(buf):
                    break
                out.append(('read', bytes(buf[i + 2:i + 2 + n])))
                i += 2 + n
            else:
                j = i
                while j < len(buf) and buf[j] not in (STATUS, READ_OK):
                    j += 1
                self.drops.add('garbage', j - i)
                i = j
        del buf[:i]
        return out


class Bno055Error(RuntimeError):
    """A BNO055 transaction failed for good (after retries); the message says why."""


class Bno055StatusError(Bno055Error):
    def __init__(self, code: int, what: str):
        self.code = code
        super().__init__(f'{what}: BNO055 answered status 0x{code:02X} {status_name(code)}')


class Bno055Client:
    """Request/response transactions over ``link`` (``write``, ``read``, ``flush_input``).

    Retries: status 0x07 (bus over-run) and response timeouts are retried up to
    ``retries`` times (counted in ``drops`` as ``status_BUS_OVER_RUN_ERROR`` /
    ``timeout`` / ``truncated``); any other error status raises
    :class:`Bno055StatusError` at once.
    """

    OVERRUN_BACKOFF = (0.01, 0.16)     # s: first wait after EE 07, doubling to this
    OVERRUN_GIVE_UP = 0.6              # s of continuous over-run (bursts last 100–400 ms)

    def __init__(self, link, timeout: float = 0.1, retries: int = 5,
                 drops: DropCounter | None = None, clock=time.monotonic, sleep=time.sleep):
        self.link = link
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.drops = drops if drops is not None else DropCounter()
        self.parser = ResponseParser(self.drops)
        self.clock = clock
        self.sleep = sleep
        self.transactions = 0
        self.overrun_waits = 0

    def _transact(self, request: bytes, what: str):
        """One request, one response (``('read', data)`` or ``('status', code)``) or None."""
        stray = self.link.flush_input()
        if stray:
            self.drops.add('stray', stray)
        if self.parser.reset():
            self.drops.add('truncated')
        self.link.write(request)
        self.transactions += 1
        deadline = self.clock() + self.timeout
        while True:
            data = self.link.read()
            if not getattr(self.link, 'connected', True):
                raise Bno055Error(f'{what}: serial link lost')
            if data:
                got = self.parser.feed(data)
                if got:
                    if len(got) > 1:        # a second response can only be a stray one
                        self.drops.add('unexpected_response', len(got) - 1)
                    return got[0]
            if self.clock() >= deadline:
                self.drops.add('truncated' if self.parser.pending else 'timeout')
                self.parser.reset()
                return None

    def read(self, reg: int, length: int, what: str = '') -> bytes:
        what = what or f'read 0x{reg:02X}+{length}'
        req = read_request(reg, length)
        last = 'no response'
        overrun_since = None
        wait = self.OVERRUN_BACKOFF[0]
        attempt = 0
        while attempt <= self.retries:
            resp = self._transact(req, what)
            if resp is None:
                last = 'no response (timeout)'
                continue
            kind, val = resp
            if kind == 'read':
                if len(val) == length:
                    return val
                self.drops.add('length_mismatch')
                last = f'{len(val)} bytes instead of {length}'
                attempt += 1
                continue
            if val == BUS_OVER_RUN_ERROR:
                # the chip's internal bus is busy (bursts of 100–400 ms): back off instead
                # of hammering it; give up after OVERRUN_GIVE_UP s, not after N fast retries
                self.drops.add('status_BUS_OVER_RUN_ERROR')
                last = 'bus over-run (0x07)'
                now = self.clock()
                overrun_since = now if overrun_since is None else overrun_since
                if now - overrun_since >= self.OVERRUN_GIVE_UP:
                    break
                self.overrun_waits += 1
                self.sleep(wait)
                wait = min(wait * 2.0, self.OVERRUN_BACKOFF[1])
                continue
            self.drops.add('status_' + status_name(val))
            raise Bno055StatusError(val, what)
        raise Bno055Error(f'{what}: gave up ({last})')

    def write(self, reg: int, data, what: str = '') -> None:
        data = bytes([data]) if isinstance(data, int) else bytes(data)
        what = what or f'write 0x{reg:02X}'
        req = write_request(reg, data)
        last = 'no response'
        for _ in range(self.retries + 1):
            resp = self._transact(req, what)
            if resp is None:
                last = 'no response (timeout)'
                continue
            kind, val = resp
            if kind == 'read':
                self.drops.add('unexpected_response')
                last = 'read data instead of a write status'
                continue
            if val == WRITE_SUCCESS:
                return
            if val == BUS_OVER_RUN_ERROR:
                self.drops.add('status_BUS_OVER_RUN_ERROR')
                last = 'bus over-run (0x07)'
                continue
            self.drops.add('status_' + status_name(val))
            raise Bno055StatusError(val, what)
        raise Bno055Error(f'{what}: gave up after {self.retries + 1} attempts ({last})')

    def read_u8(self, reg: int, what: str = '') -> int:
        return self.read(reg, 1, what)[0]

    def initialize(self, unit_sel: int = UNIT_SEL_SI, mode: int = MODE_NDOF,
                   chip_id_attempts: int = 5, axis_map=(AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT)) -> None:
        """CHIP_ID check → CONFIG → UNIT_SEL → axis remap → fusion mode, each write read back."""
        self.write(PAGE_ID, 0x00, 'select register page 0')
        chip = None
        for k in range(chip_id_attempts):
            try:
                chip = self.read_u8(CHIP_ID, 'read CHIP_ID')
                break
            except Bno055Error:
                if k == chip_id_attempts - 1:
                    raise
                self.sleep(0.1)      # still booting (power-on takes ~400-650 ms)
        if chip != CHIP_ID_VALUE:
            raise Bno055Error(f'CHIP_ID is 0x{chip:02X}, expected 0x{CHIP_ID_VALUE:02X}: '
                              'not a BNO055 (or not in UART mode) on this port')
        self.write(OPR_MODE, MODE_CONFIG, 'OPR_MODE ← CONFIG')
        self.sleep(CONFIG_SWITCH_S + 0.006)
        self.write(UNIT_SEL, unit_sel, 'UNIT_SEL')
        got = self.read_u8(UNIT_SEL, 'read back UNIT_SEL')
        if got != unit_sel:
            raise Bno055Error(f'UNIT_SEL reads back 0x{got:02X} after writing 0x{unit_sel:02X}')
        cfg, sign = axis_map
        self.write(AXIS_MAP_CONFIG, cfg, 'AXIS_MAP_CONFIG')
        self.write(AXIS_MAP_SIGN, sign, 'AXIS_MAP_SIGN')
        got = tuple(self.read(AXIS_MAP_CONFIG, 2, 'read back AXIS_MAP_CONFIG/SIGN'))
        if (got[0] & 0x3F, got[1] & 0x07) != (cfg, sign):
            raise Bno055Error(f'axis remap reads back 0x{got[0]:02X}/0x{got[1]:02X} after writing '
                              f'0x{cfg:02X}/0x{sign:02X}')
        self.write(OPR_MODE, mode, f'OPR_MODE ← 0x{mode:02X}')
        self.sleep(FUSION_SWITCH_S + 0.013)
        got = self.read_u8(OPR_MODE, 'read back OPR_MODE') & 0x0F
        if got != mode:
            raise Bno055Error(f'OPR_MODE reads back 0x{got:02X} after writing 0x{mode:02X}')


def decode_data_block(block: bytes) -> ImuSample:
    """The 32-byte burst from ACC_DATA (accel, mag, gyro, Euler, quaternion) → sample."""
    if len(block) != DATA_BLOCK_LEN:
        raise ValueError(f'BNO055 data block must be {DATA_BLOCK_LEN} bytes, got {len(block)}')
    v = struct.unpack('<16h', block)
    accel = tuple(c * ACCEL_LSB_MS2 for c in v[0:3])
    mag = tuple(c * MAG_LSB_UT * 1e-6 for c in v[3:6])
    gyro = tuple(c * GYRO_LSB_DPS * DEG for c in v[6:9])
    euler = tuple(c * EULER_LSB_DEG for c in v[9:12])
    quat = tuple(c * QUAT_LSB for c in v[12:16])
    return ImuSample(orientation=quat, angular_velocity=gyro, linear_acceleration=accel,
                     extras={'magnetic_field_T': mag, 'euler_hrp_deg': euler})


def encode_data_block(accel_ms2, mag_ut, gyro_dps, euler_deg, quat) -> bytes:
    """Inverse of :func:`decode_data_block` (used by the emulator and tests)."""
    def q(vals, lsb):
        return [max(-32768, min(32767, int(round(x / lsb)))) for x in vals]
    return struct.pack('<16h', *q(accel_ms2, ACCEL_LSB_MS2), *q(mag_ut, MAG_LSB_UT),
                       *q(gyro_dps, GYRO_LSB_DPS), *q(euler_deg, EULER_LSB_DEG), *q(quat, QUAT_LSB))


def decode_calib_stat(b: int) -> dict:
    """CALIB_STAT: bits 7-6 system, 5-4 gyro, 3-2 accel, 1-0 mag (0 = uncalibrated … 3)."""
    return {'sys': (b >> 6) & 3, 'gyr': (b >> 4) & 3, 'acc': (b >> 2) & 3, 'mag': b & 3}


def latency_timer_ms(port: str, sysfs: str = '/sys') -> Optional[int]:
    """USB-serial adapter latency timer of ``port`` (ms), from sysfs, or None if it has none.

    FTDI adapters (``ftdi_sio``) hold received bytes up to ``latency_timer`` ms (default 16)
    before sending a USB packet: every BNO055 request/response then takes ≥ that long.
    """
    import os
    try:
        name = os.path.basename(os.path.realpath(port))
    except OSError:
        return None
    for path in (f'{sysfs}/bus/usb-serial/devices/{name}/latency_timer',
                 f'{sysfs}/class/tty/{name}/device/latency_timer'):
        try:
            with open(path) as f:
                return int(f.read().strip())
        except (OSError, ValueError):
            continue
    return None


def latency_advice(port: str, rate: float, sysfs: str = '/sys') -> str:
    """A warning when the adapter latency timer caps the poll ``rate`` (else '')."""
    ms = latency_timer_ms(port, sysfs)
    if ms is None or ms <= 1:
        return ''
    cap = 1000.0 / ms
    if cap >= rate:
        return ''
    import os
    name = os.path.basename(os.path.realpath(port))
    return (f'the USB-serial latency_timer of {name} is {ms} ms: one BNO055 request/response takes '
            f'≥ {ms} ms, so at most ~{cap:.0f} Hz instead of {rate:g} Hz. Fix: echo 1 | sudo tee '
            f'/sys/bus/usb-serial/devices/{name}/latency_timer (or a udev rule '
            f'ATTR{{latency_timer}}="1")')


class Bno055Session:
    """Init on connect, then one burst read per poll at ``rate`` Hz (+ status every second).

    Each sample is stamped with the time of its request (``host_time``), not of the reply.
    The chip updates the fusion data every 10 ms (100 Hz); a block that is byte-identical
    to the previous one and fetched less than 10 ms after it is the same fusion sample
    again: dropped, counted as ``duplicates``.  EE 07 (bus over-run) is backed off in
    :class:`Bno055Client`.  ``mode`` 'imu' (no magnetometer) has a **relative** heading.
    """

    default_baud = 115200

    def __init__(self, rate: float = 100.0, timeout: float = 0.1, retries: int = 5,
                 status_period: float = 1.0, logger=None, clock=time.monotonic, sleep=time.sleep,
                 mode: str = 'ndof', axis_map=(AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT),
                 port: str = ''):
        if not 0.1 <= rate <= 200.0:
            raise ValueError(f'BNO055 poll rate {rate} Hz out of 0.1..200 (fusion output is 100 Hz)')
        if mode not in MODES:
            raise ValueError(f"BNO055 mode must be one of {sorted(MODES)}, got {mode!r}")
        cfg, sign = int(axis_map[0]), int(axis_map[1])
        if not (0 <= cfg <= 0x3F and len({cfg & 3, (cfg >> 2) & 3, (cfg >> 4) & 3}) == 3
                and max(cfg & 3, (cfg >> 2) & 3, (cfg >> 4) & 3) <= 2):
            raise ValueError(f'AXIS_MAP_CONFIG 0x{cfg:02X} must map X, Y, Z to distinct axes (§3.4)')
        if not 0 <= sign <= 7:
            raise ValueError(f'AXIS_MAP_SIGN 0x{sign:02X} out of 0..7 (§3.4)')
        self.mode = mode
        self.axis_map = (cfg, sign)
        self.port = port
        self.rate = float(rate)
        self.period = 1.0 / float(rate)
        self.timeout = timeout
        self.retries = retries
        self.status_period = status_period
        self.logger = logger
        self.clock = clock
        self.sleep = sleep
        self.drops = DropCounter()
        self.client: Optional[Bno055Client] = None
        self.calibration: Optional[dict] = None
        self.sys_status: Optional[int] = None
        self.sys_err: Optional[int] = None
        self.failed_polls = 0
        self.duplicates = 0
        self.latency_warning = ''
        self._last_block = None
        self._last_req = None
        self._next = 0.0
        self._next_status = 0.0

    @property
    def relative_heading(self) -> bool:
        return self.mode == 'imu'

    @property
    def heading_reference(self) -> str:
        if self.mode == 'imu':
            return 'relative (IMU mode: no magnetometer, yaw 0 at the mode switch)'
        return 'absolute (NDOF: magnetic north once the magnetometer is calibrated)'

    def on_connect(self, link) -> None:
        """Raises :class:`Bno055Error` if the chip does not come up (the node retries)."""
        self.client = Bno055Client(link, self.timeout, self.retries, self.drops, self.clock, self.sleep)
        self.client.initialize(mode=MODES[self.mode], axis_map=self.axis_map)
        self._next = self.clock()
        self._next_status = self._next
        self._last_block = None
        if self.port:
            self.latency_warning = latency_advice(self.port, self.rate)
            if self.latency_warning:
                self._warn(self.latency_warning)
        if self.logger is not None:
            self.logger.info(f'BNO055: CHIP_ID 0xA0, UNIT_SEL 0x00 (m/s², dps), axis map '
                             f'0x{self.axis_map[0]:02X}/0x{self.axis_map[1]:02X}, '
                             f'{self.mode.upper()} fusion mode')

    def poll(self, link) -> list:
        now = self.clock()
        if now < self._next:
            self.sleep(min(self._next - now, self.period))
            return []
        self._next = max(self._next + self.period, now)
        out = []
        t_req = self.clock()
        try:
            block = self.client.read(DATA_BLOCK_START, DATA_BLOCK_LEN, 'read data block')
        except Bno055Error as exc:   # e.g. READ_FAIL: counted, the next cycle tries again
            if not getattr(link, 'connected', True):
                return []            # unplugged: the link has logged it, the node reconnects
            self.failed_polls += 1
            self._warn(str(exc))
        else:
            dup = (block == self._last_block and self._last_req is not None
                   and t_req - self._last_req < FUSION_PERIOD_S)
            if dup:
                self.duplicates += 1
            else:
                self._last_block, self._last_req = block, t_req
                s = decode_data_block(block)
                n = quat_norm(s.orientation)
                if not math.isfinite(n) or abs(n - 1.0) > 0.05:
                    self.drops.add('invalid_quaternion')   # e.g. all zero before fusion settles
                else:
                    s.orientation = tuple(c / n for c in s.orientation)
                    s.host_time = t_req
                    out.append(s)
        if self.clock() >= self._next_status:
            self._next_status = self.clock() + self.status_period
            try:
                st = self.client.read(STATUS_BLOCK_START, STATUS_BLOCK_LEN, 'read status block')
                self.calibration = decode_calib_stat(st[0])
                self.sys_status, self.sys_err = st[4], st[5]
            except Bno055Error as exc:
                if getattr(link, 'connected', True):
                    self._warn(str(exc))
        return out

    def _warn(self, msg):
        if self.logger is not None:
            self.logger.warning(msg)

    def status(self) -> dict:
        d = {'failed_polls': self.failed_polls, 'duplicates': self.duplicates, 'mode': self.mode,
             'axis_map': f'0x{self.axis_map[0]:02X}/0x{self.axis_map[1]:02X}'}
        if self.latency_warning:
            d['latency_warning'] = self.latency_warning
        if self.calibration is not None:
            d.update({f'calibration_{k}': v for k, v in self.calibration.items()})
        if self.sys_status is not None:
            d['sys_status'] = SYS_STATUS_NAMES.get(self.sys_status, str(self.sys_status))
            d['sys_err'] = self.sys_err
        if self.client is not None:
            d['transactions'] = self.client.transactions
            d['overrun_waits'] = self.client.overrun_waits
        return d
