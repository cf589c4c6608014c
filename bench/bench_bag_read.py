#!/usr/bin/env python3
"""Benchmark: extracting the control topics of a long 500 Hz recording (the report path's speed).

Generates a synthetic bag (default 10 minutes of 500 Hz control: pressure_cmd, pressure,
imu/data, rotation, reference -- 2500 messages/s, written with rosbags like the recorder)
and times, in the same run and on the same (page-cached) file:

  floor    raw read of the storage file (16 MiB blocks) -- nothing can be faster
  iterate  rosbags Reader.messages() without deserialising (reference point)
  plain    rosbags Reader + typestore.deserialize_cdr per message, fields into numpy
           arrays -- the plain approach a user would write first
  bagio    free_analysis.bag.reader.read_bag(topics) -- the report path

and, for MCAP, the ``mcap`` package's own reader (the file format's reference library):

  mcap_iterate  mcap.reader.make_reader(...).iter_messages(topics): raw record iteration,
                no decoding (the peer of ``iterate``)
  mcap_ros2     the same reader with mcap-ros2-support's DecoderFactory
                (iter_decoded_messages), fields into numpy arrays like ``plain`` -- the
                peer of ``plain`` with the mcap package's own CDR decoder; checked equal

The one-hour figures are the measured ones scaled by 60/minutes (all four methods are
linear in the number of messages).  ``run()`` returns a dict; the script prints a table
and a machine-readable figure line per method (bench/_common.py ``figure``).

    .venv/bin/python bench/bench_bag_read.py [--minutes 10] [--storage mcap|sqlite3|both]
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('free_common', 'free_analysis', 'free_sim', 'free_control'):
    p = ROOT / 'src' / pkg
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from free_analysis.bag import synth as synthbag  # noqa: E402
from free_analysis.bag.reader import read_bag  # noqa: E402
from free_analysis.bag.types import typestore  # noqa: E402

RATE = 500.0
TOPICS = ['/free0/pressure_cmd', '/free0/pressure', '/free0/imu/data', '/free0/rotation', '/free0/reference']


def machine() -> dict:
    cpu = platform.processor() or ''
    try:
        for line in open('/proc/cpuinfo'):
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import rosbags
    return {'nproc': os.cpu_count(), 'cpu': cpu, 'python': platform.python_version(),
            'numpy': np.__version__, 'rosbags': getattr(rosbags, '__version__', '0.11.9'),
            'platform': platform.platform(),
            'load_avg_1min': os.getloadavg()[0] if hasattr(os, 'getloadavg') else None}


def generate(path: Path, minutes: float, storage: str) -> dict:
    n = int(round(minutes * 60 * RATE))
    t = np.arange(n) / RATE
    phi = 0.8 * np.sin(0.5 * t) + 0.01 * np.sin(37 * t)
    phid = 0.4 * np.cos(0.5 * t)
    p = 2e4 * (1.0 + np.sin(0.5 * t))
    t0 = time.perf_counter()
    synthbag.write_series_bag(path, storage=storage, metadata={'experiment': 'bench', 'channel': 0},
                              pressure_cmd=(t, p), pressure=(t, p * 0.98), imu=(t, phi, phid),
                              rotation=(t, phi, phid), reference=(t, phi, 0 * phid))
    return {'messages': 5 * n, 'seconds': time.perf_counter() - t0, 'duration_s': n / RATE}


def floor_read(path: Path) -> float:
    files = [f for f in path.iterdir() if f.suffix in ('.mcap', '.db3')]
    t0 = time.perf_counter()
    total = 0
    for f in files:
        with open(f, 'rb', buffering=0) as fh:
            while True:
                b = fh.read(16 << 20)
                if not b:
                    break
                total += len(b)
    return time.perf_counter() - t0


def rosbags_iterate(path: Path) -> float:
    from rosbags.rosbag2 import Reader
    t0 = time.perf_counter()
    n = 0
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic in TOPICS]
        for _ in r.messages(connections=conns):
            n += 1
    return time.perf_counter() - t0


def plain(path: Path) -> tuple[float, dict]:
    """rosbags Reader + typestore.deserialize_cdr per message, into numpy arrays."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    t0 = time.perf_counter()
    cols: dict = {t: {} for t in TOPICS}
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic in TOPICS]
        for conn, _, raw in r.messages(connections=conns):
            _take(cols[conn.topic], conn.msgtype, ts.deserialize_cdr(raw, conn.msgtype))
    return time.perf_counter() - t0, _arrays(cols)


def _take(c: dict, msgtype: str, m) -> None:
    """The fields the project's reader extracts, from a decoded message ``m`` (any decoder)."""
    c.setdefault('stamp', []).append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
    if msgtype.endswith('FluidPressure'):
        c.setdefault('fluid_pressure', []).append(m.fluid_pressure)
    elif msgtype.endswith('Imu'):
        o, w = m.orientation, m.angular_velocity
        c.setdefault('orientation', []).append((o.x, o.y, o.z, o.w))
        c.setdefault('angular_velocity', []).append((w.x, w.y, w.z))
    else:
        c.setdefault('position', []).append(m.position[0])
        c.setdefault('velocity', []).append(m.velocity[0])


def _arrays(cols: dict) -> dict:
    return {t: {k: np.asarray(v) for k, v in c.items()} for t, c in cols.items()}


def _mcap_file(path: Path) -> Path:
    (f,) = [f for f in path.iterdir() if f.suffix == '.mcap']
    return f


def mcap_iterate(path: Path) -> float:
    """The mcap package's reader, raw records (no decoding)."""
    from mcap.reader import make_reader
    t0 = time.perf_counter()
    n = 0
    with open(_mcap_file(path), 'rb') as fh:
        for _ in make_reader(fh).iter_messages(topics=TOPICS):
            n += 1
    return time.perf_counter() - t0


def mcap_ros2(path: Path) -> tuple[float, dict]:
    """The mcap package's reader + mcap-ros2-support's decoder, fields into numpy arrays."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    t0 = time.perf_counter()
    cols: dict = {t: {} for t in TOPICS}
    with open(_mcap_file(path), 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, _msg, m in reader.iter_decoded_messages(topics=TOPICS):
            _take(cols[channel.topic], schema.name, m)
    return time.perf_counter() - t0, _arrays(cols)


def _have_mcap_ros2() -> bool:
    try:
        import mcap.reader  # noqa: F401
        import mcap_ros2.decoder  # noqa: F401
    except ImportError:
        return False
    return True


def fast(path: Path) -> tuple[float, object]:
    t0 = time.perf_counter()
    bag = read_bag(path, TOPICS)
    return time.perf_counter() - t0, bag


def check_equal(ref: dict, bag) -> None:
    for t in TOPICS:
        td = bag[t]
        assert np.array_equal(ref[t]['stamp'], td.stamp), t
        if 'fluid_pressure' in ref[t]:
            assert np.array_equal(ref[t]['fluid_pressure'], td['fluid_pressure']), t
        elif 'orientation' in ref[t]:
            assert np.array_equal(ref[t]['orientation'][:, 2], td['orientation.z']), t
        else:
            assert np.array_equal(ref[t]['position'], td['rotation']), t


def run(minutes: float = 10.0, storage: str = 'mcap', repeat: int = 1, workdir: str | None = None,
        keep: bool = False) -> dict:
    typestore()
    tmp = Path(tempfile.mkdtemp(prefix='bench-bag-', dir=workdir))
    path = tmp / 'bag'
    try:
        gen = generate(path, minutes, storage)
        size = sum(f.stat().st_size for f in path.iterdir())
        res = {'machine': machine(), 'storage': storage, 'minutes': minutes, 'rate_hz': RATE, 'topics': TOPICS,
               'messages': gen['messages'], 'size_bytes': size, 'generate_s': gen['seconds']}
        floor_read(path)  # warm the page cache for everybody
        with_mcap = storage == 'mcap' and _have_mcap_ros2()
        res['mcap_peer'] = with_mcap
        keys = ('floor', 'iterate', 'plain', 'bagio') + (('mcap_iterate', 'mcap_ros2') if with_mcap else ())
        timings = {k: [] for k in keys}
        ref = bag = mref = None
        for _ in range(max(1, repeat)):
            timings['floor'].append(floor_read(path))
            timings['iterate'].append(rosbags_iterate(path))
            dt, ref = plain(path)
            timings['plain'].append(dt)
            if with_mcap:
                timings['mcap_iterate'].append(mcap_iterate(path))
                dt, mref = mcap_ros2(path)
                timings['mcap_ros2'].append(dt)
            dt, bag = fast(path)
            timings['bagio'].append(dt)
        check_equal(ref, bag)
        if mref is not None:
            check_equal(mref, bag)
        scale = 60.0 / minutes
        for k, v in timings.items():
            best = min(v)
            res[k] = {'seconds': best, 'us_per_msg': best / gen['messages'] * 1e6,
                      'msg_per_s': gen['messages'] / best,
                      'mb_per_s': size / best / 1e6, 'one_hour_s': best * scale}
        res['ratio_plain_over_bagio'] = res['plain']['seconds'] / res['bagio']['seconds']
        res['ratio_bagio_over_floor'] = res['bagio']['seconds'] / res['floor']['seconds']
        if with_mcap:
            res['ratio_mcap_ros2_over_bagio'] = res['mcap_ros2']['seconds'] / res['bagio']['seconds']
        res['equal'] = True
        return res
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def format_result(r: dict) -> str:
    m = r['machine']
    lines = [f'bag read benchmark: {r["minutes"]:g} min of 500 Hz control ({len(r["topics"])} topics, '
             f'{r["messages"]} messages, {r["size_bytes"] / 1e6:.0f} MB, {r["storage"]}); '
             f'one-hour figures scaled x{60 / r["minutes"]:g}',
             f'machine: {m["nproc"]} cores, {m["cpu"]}, Python {m["python"]}, numpy {m["numpy"]}, '
             f'rosbags {m["rosbags"]}, load avg {m["load_avg_1min"] or 0:.2f} (shared machine)',
             '',
             '| method | time (s) | messages/s | µs/message | MB/s | one hour (s) |',
             '|---|---:|---:|---:|---:|---:|']
    names = {'floor': 'raw file read (floor, page cache)', 'iterate': 'rosbags Reader, no deserialize',
             'plain': 'rosbags Reader + deserialize_cdr (plain)',
             'mcap_iterate': 'mcap make_reader().iter_messages, no decoding',
             'mcap_ros2': 'mcap reader + mcap_ros2 DecoderFactory (iter_decoded_messages)',
             'bagio': 'free_analysis.bag.reader.read_bag'}
    for k in ('floor', 'iterate', 'plain', 'mcap_iterate', 'mcap_ros2', 'bagio'):
        if k not in r:
            continue
        x = r[k]
        rate = '—' if k == 'floor' else f'{x["msg_per_s"] / 1e6:.2f} M'
        lines.append(f'| {names[k]} | {x["seconds"]:.3f} | {rate} | {x["us_per_msg"]:.3f} | {x["mb_per_s"]:.0f} | '
                     f'{x["one_hour_s"]:.1f} |')
    lines += ['', f'bagio is {r["ratio_plain_over_bagio"]:.1f}x faster than the plain approach'
                  + (f', {r["ratio_mcap_ros2_over_bagio"]:.1f}x faster than the mcap package\'s own decoder'
                     if 'ratio_mcap_ros2_over_bagio' in r else '')
              + f' and {r["ratio_bagio_over_floor"]:.1f}x the raw-read floor; results identical: {r["equal"]}']
    if r['storage'] == 'mcap' and not r.get('mcap_peer'):
        lines.append('(mcap / mcap-ros2-support not installed: no mcap-package peer)')
    return '\n'.join(lines)


def figures(r: dict) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import figure
    names = {'floor': 'raw read of the file (page cache)', 'iterate': 'rosbags Reader, no deserialising',
             'plain': 'rosbags Reader + deserialize_cdr per message', 'mcap_iterate': 'mcap reader, no decoding',
             'mcap_ros2': 'mcap reader + mcap_ros2 decoder', 'bagio': 'free_analysis read_bag'}
    for k, what in names.items():
        if k in r:
            figure(f'bag.{r["storage"]}.{k}', f'bag extraction, {r["minutes"]:g} min of 500 Hz control '
                   f'({r["messages"] / 1e6:.1f} M messages, {r["storage"]}): {what}', r[k]['seconds'], 's',
                   digits=3 if r[k]['seconds'] < 1 else 2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--storage', choices=['mcap', 'sqlite3', 'both'], default='mcap')
    ap.add_argument('--repeat', type=int, default=1, help='repetitions (best time is reported)')
    ap.add_argument('--workdir', help='directory for the temporary bag (default: system temp)')
    a = ap.parse_args(argv)
    for st in (['mcap', 'sqlite3'] if a.storage == 'both' else [a.storage]):
        r = run(a.minutes, st, a.repeat, a.workdir)
        print(format_result(r), flush=True)
        figures(r)
        print()
    return 0


if __name__ == '__main__':
    sys.exit(main())
