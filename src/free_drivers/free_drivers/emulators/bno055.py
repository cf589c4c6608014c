"""Bosch BNO055 UART-mode emulator: register map, request framing, real status codes."""
from __future__ import annotations

import math
import time

from free_common.imu_types import euler_zyx_from_quat
from free_drivers.bno055 import protocol as B
from free_drivers.emulators.base import DeviceEmulator

_WRITABLE = {B.PAGE_ID, B.UNIT_SEL, B.OPR_MODE, 0x3E, B.SYS_TRIGGER, 0x40, 0x41, 0x42} | set(range(0x55, 0x6B))
_ANY_MODE = {B.PAGE_ID, B.OPR_MODE, B.SYS_TRIGGER, 0x3E}
_RX_TIMEOUT = 0.03          # s of silence inside a request → RECEIVE_CHARACTER_TIMEOUT


class Bno055Emulator(DeviceEmulator):
    """Answers ``AA 00 reg len data`` / ``AA 01 reg len`` like the chip:
    ``EE 01`` write OK, ``BB len data`` read OK, else ``EE status`` — 04 address beyond the
    map, 05 write to a read-only register, 06 wrong start byte, 08 register map length
    exceeded, 09 length 0, 0A request cut short (30 ms silence).  Configuration registers
    are only written in CONFIG mode (acknowledged but ignored otherwise: the driver reads
    them back).  SYS_TRIGGER 0x20 resets (no answer, 650 ms of silence).

    Fusion data change only every 10 ms (datasheet Table 3-14: 100 Hz fusion output): a
    faster poll reads the same sample again.  AXIS_MAP_CONFIG/SIGN (0x41/0x42, §3.4) are
    stored (CONFIG mode only) and read back; the remap is not applied to the data.

    Faults (``inject``): 'overrun' (answer EE 07), 'overrun_burst' (every request answered
    EE 07 for 100–400 ms, the chip's internal bus being busy; requests in bursts are
    counted in ``burst_requests``, burst time in ``burst_seconds``), 'read_fail' (EE 02), 'write_fail'
    (EE 03), 'silent' (no answer), 'truncate' (half an answer), 'oversize' (read answer
    with 4 extra bytes), 'garbage' via :meth:`inject_garbage`.  ``chip_id`` other than 0xA0
    emulates a wrong device."""

    name = 'bno055'
    streaming = False

    def __init__(self, link_path=None, motion=None, chip_id: int = B.CHIP_ID_VALUE,
                 calibration_time: float = 3.0, seed: int = 1):
        super().__init__(link_path, 0.0, motion, seed)
        self.chip_id = chip_id
        self.calibration_time = calibration_time
        self._rx = bytearray()
        self._rx_t = 0.0
        self.requests = []            # (op, reg, len) of every well-formed request
        self.burst_requests = 0
        self.burst_seconds = 0.0
        self._burst_until = 0.0
        self.reset_registers()

    def reset_registers(self) -> None:
        r = bytearray(0x80)
        r[B.CHIP_ID] = self.chip_id
        r[0x01], r[0x02], r[0x03] = 0xFB, 0x32, 0x0F      # ACC, MAG, GYR ids
        r[0x04], r[0x05], r[0x06] = 0x11, 0x03, 0x15      # SW rev, bootloader
        r[B.UNIT_SEL] = 0x80
        r[B.OPR_MODE] = B.MODE_CONFIG
        r[0x41], r[0x42] = 0x24, 0x00
        self.regs = r
        self._fusion_since = None
        self._booting_until = 0.0
        self._slot = None

    def on_plug(self) -> None:
        self.reset_registers()
        self._rx.clear()

    @property
    def mode(self) -> int:
        return self.regs[B.OPR_MODE] & 0x0F

    def _refresh_data(self) -> None:
        r = self.regs
        if self.mode == B.MODE_CONFIG or self._fusion_since is None:
            r[B.CALIB_STAT] = 0
            r[B.SYS_STATUS] = 0
            return
        slot = int((time.monotonic() - self._fusion_since) / 0.01)
        if slot == self._slot:
            return                            # same 10 ms fusion sample as last read
        self._slot = slot
        q, gyro, accel = self.motion.state()
        roll, pitch, yaw = (math.degrees(a) for a in euler_zyx_from_quat(q))
        block = B.encode_data_block(accel, (22.5, -4.1, 40.3), [math.degrees(w) for w in gyro],
                                    (yaw % 360.0, roll, pitch), q)
        r[B.ACC_DATA:B.ACC_DATA + len(block)] = block
        lvl = min(3, int(3 * (time.monotonic() - self._fusion_since) / max(self.calibration_time, 1e-3)))
        r[B.CALIB_STAT] = (lvl << 6) | (3 << 4) | (lvl << 2) | lvl
        r[B.SYS_STATUS] = 5
        r[B.SYS_ERR] = 0

    def _answer_fault(self, kind: str, normal: bytes) -> bytes:
        now = time.monotonic()
        if now >= self._burst_until and self.take_fault('overrun_burst'):
            d = self.rng.uniform(0.1, 0.4)
            self._burst_until = now + d
            self.burst_seconds += d
        if now < self._burst_until:
            self.burst_requests += 1
            return B.status_response(B.BUS_OVER_RUN_ERROR)
        if self.take_fault('silent'):
            return b''
        if self.take_fault('overrun'):
            return B.status_response(B.BUS_OVER_RUN_ERROR)
        if kind == 'read' and self.take_fault('read_fail'):
            return B.status_response(B.READ_FAIL)
        if kind == 'write' and self.take_fault('write_fail'):
            return B.status_response(B.WRITE_FAIL)
        if self.take_fault('truncate'):
            return normal[:max(1, len(normal) // 2)]
        if kind == 'read' and self.take_fault('oversize'):
            data = normal[2:] + bytes(4)
            return B.read_response(data)
        return normal

    def on_input(self, data: bytes) -> bytes:
        now = time.monotonic()
        if now < self._booting_until:
            return b''
        self._rx += data
        self._rx_t = now
        out = bytearray()
        while self._rx:
            if self._rx[0] != B.START:
                j = self._rx.find(bytes((B.START,)))
                del self._rx[:len(self._rx) if j < 0 else j]
                out += B.status_response(B.WRONG_START_BYTE)
                continue
            if len(self._rx) < 4:
                break
            op, reg, n = self._rx[1], self._rx[2], self._rx[3]
            if op == B.OP_READ:
                del self._rx[:4]
                out += self._read(reg, n)
            elif op == B.OP_WRITE:
                if n == 0:
                    del self._rx[:4]
                    out += B.status_response(B.MIN_LENGTH_ERROR)
                    continue
                if len(self._rx) < 4 + n:
                    break
                payload = bytes(self._rx[4:4 + n])
                del self._rx[:4 + n]
                out += self._write(reg, payload)
            else:                             # unknown operation byte: drop the header
                del self._rx[:4]
                out += B.status_response(B.WRONG_START_BYTE)
        return bytes(out)

    def on_idle(self, now: float) -> bytes:
        if self._rx and now - self._rx_t > _RX_TIMEOUT:
            self._rx.clear()
            return B.status_response(B.RECEIVE_CHARACTER_TIMEOUT)
        return b''

    def _read(self, reg: int, n: int) -> bytes:
        self.requests.append(('read', reg, n))
        if n == 0:
            return self._answer_fault('read', B.status_response(B.MIN_LENGTH_ERROR))
        if reg >= 0x80:
            return self._answer_fault('read', B.status_response(B.REGMAP_INVALID_ADDRESS))
        if reg + n > 0x80:
            return self._answer_fault('read', B.status_response(B.MAX_LENGTH_ERROR))
        self._refresh_data()
        return self._answer_fault('read', B.read_response(bytes(self.regs[reg:reg + n])))

    def _write(self, reg: int, payload: bytes) -> bytes:
        self.requests.append(('write', reg, len(payload)))
        if reg + len(payload) > 0x80:
            return self._answer_fault('write', B.status_response(B.MAX_LENGTH_ERROR))
        for k in range(len(payload)):
            if reg + k not in _WRITABLE:
                return self._answer_fault('write', B.status_response(B.REGMAP_WRITE_DISABLED))
        ans = self._answer_fault('write', B.status_response(B.WRITE_SUCCESS))
        if ans != B.status_response(B.WRITE_SUCCESS):
            return ans
        for k, v in enumerate(payload):
            a = reg + k
            if a == B.SYS_TRIGGER and v & 0x20:
                self.reset_registers()
                self._booting_until = time.monotonic() + 0.65
                return b''                    # reset is not acknowledged over UART
            if a == B.OPR_MODE:
                was = self.mode
                self.regs[a] = v & 0x0F
                if (v & 0x0F) != B.MODE_CONFIG and was == B.MODE_CONFIG:
                    self._fusion_since = time.monotonic()
                elif (v & 0x0F) == B.MODE_CONFIG:
                    self._fusion_since = None
                continue
            if a not in _ANY_MODE and self.mode != B.MODE_CONFIG:
                continue                      # acknowledged, ignored outside CONFIG
            self.regs[a] = v
        return ans
