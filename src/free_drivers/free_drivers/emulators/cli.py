"""``device_emulator`` / ``python -m free_drivers.emulators``: one pty device emulator as a
process, for system tests and dry runs (a named stand-in, never a rig device).

    device_emulator bno055 --link /tmp/bench/ttyIMU [--motion sine --amplitude 30]

Prints ``ready <path>`` when the pty exists.  Commands on stdin, one per line (answered
``ok <command>`` or ``error <reason>`` on stdout):

    garbage [N]      N random bytes before the next output (default 64)
    inject FAULT [N] arm a fault: truncate, oversize, corrupt (all); nan, text (vmu931);
                     overrun, read_fail, write_fail, silent (bno055)
    unplug / replug  close the pty / a new pty at the same link path
    angle DEG        (static motion) set the reported rotation
    status           print counters
    quit             exit (as do SIGINT and SIGTERM; EOF on stdin does not)
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import threading

from free_drivers.emulators import EMULATORS
from free_drivers.emulators.motion import SineMotion, StaticMotion
from free_drivers.razor.protocol import parse_layout
from free_drivers.vmu931.protocol import streams_mask


def build(args):
    if args.motion == 'sine':
        motion = SineMotion(math.radians(args.amplitude), args.frequency,
                            gyro_bias=tuple(math.radians(b) for b in args.gyro_bias))
    else:
        motion = StaticMotion(math.radians(args.angle),
                              gyro_bias=tuple(math.radians(b) for b in args.gyro_bias))
    kw = dict(link_path=args.link, motion=motion, seed=args.seed)
    if args.device not in ('bno055', 'razor_ahrs') and args.rate:
        kw['rate'] = args.rate
    if args.device == 'razor':
        kw['layout'] = parse_layout(args.layout) or ('time', 'accel', 'gyro', 'mag')
    elif args.device == 'bno055':
        kw['chip_id'] = int(args.chip_id, 0)
    elif args.device == 'vmu931':
        kw['streams'] = streams_mask(args.streams.split(','))
    elif args.device == 'arduino':
        kw['two_fields'] = args.two_fields
        kw['sensor_missing'] = args.sensor_missing
    return EMULATORS[args.device](**kw)


def parser():
    ap = argparse.ArgumentParser(prog='device_emulator', description=__doc__.split('\n\n')[0])
    ap.add_argument('device', choices=sorted(EMULATORS))
    ap.add_argument('--link', required=True, help='symlink path the driver opens (re-pointed on replug)')
    ap.add_argument('--rate', type=float, default=0.0, help='stream rate, Hz (device default if 0)')
    ap.add_argument('--motion', choices=['static', 'sine'], default='static')
    ap.add_argument('--angle', type=float, default=0.0, help='static rotation about z, deg')
    ap.add_argument('--amplitude', type=float, default=20.0, help='sine amplitude, deg')
    ap.add_argument('--frequency', type=float, default=0.2, help='sine frequency, Hz')
    ap.add_argument('--gyro-bias', type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=('X', 'Y', 'Z'),
                    help='gyro bias, deg/s')
    ap.add_argument('--layout', default='time,accel,gyro,mag', help='razor: enabled groups (flash state)')
    ap.add_argument('--chip-id', default='0xA0', help='bno055: CHIP_ID to report')
    ap.add_argument('--streams', default='accel,gyro,euler', help='vmu931: streams enabled at power-on')
    ap.add_argument('--two-fields', action='store_true', help='arduino: trajectory sketch (no millis)')
    ap.add_argument('--sensor-missing', action='store_true', help='arduino: print "Not connected."')
    ap.add_argument('--seed', type=int, default=1)
    return ap


def handle(emu, line: str) -> str:
    parts = line.split()
    if not parts:
        return ''
    cmd, rest = parts[0], parts[1:]
    if cmd == 'garbage':
        emu.inject_garbage(int(rest[0]) if rest else 64)
    elif cmd == 'inject':
        emu.inject(rest[0], int(rest[1]) if len(rest) > 1 else 1)
    elif cmd == 'unplug':
        emu.unplug()
    elif cmd == 'replug':
        emu.replug()
    elif cmd == 'angle':
        if not isinstance(emu.motion, StaticMotion):
            raise ValueError('angle needs --motion static')
        emu.motion.fixed = math.radians(float(rest[0]))
    elif cmd == 'status':
        return (f'ok status frames={emu.frames_sent} received={len(emu.received)} '
                f'plugged={emu.plugged} faults={dict(emu.faults_done)}')
    elif cmd == 'quit':
        return 'quit'
    else:
        raise ValueError(f'unknown command {cmd!r}')
    return f'ok {line.strip()}'


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        emu = build(args)
    except ValueError as exc:
        print(f'error {exc}', flush=True)
        return 2
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())

    def _stdin():
        for line in sys.stdin:
            try:
                ans = handle(emu, line)
            except (ValueError, IndexError) as exc:
                ans = f'error {exc}'
            if ans == 'quit':
                done.set()
                return
            if ans:
                print(ans, flush=True)
        # EOF (e.g. stdin=/dev/null under a launcher): keep running until a signal
    emu.start()
    print(f'ready {emu.path}', flush=True)
    threading.Thread(target=_stdin, daemon=True).start()
    try:
        while not done.wait(0.2):
            pass
    finally:
        emu.stop()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
