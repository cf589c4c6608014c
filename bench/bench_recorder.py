#!/usr/bin/env python3
"""Recorder throughput (target: >= 10 000 messages/s sustained, zero loss).

A publisher process (bench/blaster.py) sends numbered sensor_msgs/FluidPressure messages
on TOPICS topics at RATE Hz each (default 20 x 500 Hz = 10 000 msg/s: the shape of the
bench's own traffic, many topics at the control rate), with the bench's QoS (reliable,
keep-last 1000).  The real recorder node (free_recording recorder, separate process)
records them with ``log_time: receive``; afterwards the bag is read back and each topic's
sequence numbers are checked: lost = sent - recorded (also: duplicates, gaps).
Reported: sustained rate, loss, recorder CPU (% of one core, /proc/<pid>/stat) during
the blast, and the recorder's lag (receive log time - publish stamp: median, p99, max).

    ./free bench recorder                     (all figures: ./free bench)
    python bench/bench_recorder.py [--topics 20] [--rate 500] [--seconds 10] [--storage mcap sqlite3]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from _common import DomainEnv, cpu_seconds, figure, loadavg  # noqa: E402
from machine import machine_line  # noqa: E402

HERE = Path(__file__).resolve().parent


def _recorder_exe() -> str:
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix('free_recording'), 'lib', 'free_recording', 'recorder')


def run_once(topics: int, rate: float, seconds: float, storage: str, tmp: Path, depth: int = 1000) -> dict:
    names = [f'/bench/t{i}' for i in range(topics)]
    bag = tmp / f'bag-{storage}-{topics}x{rate:g}'
    params = tmp / f'rec-{storage}.yaml'
    params.write_text(yaml.safe_dump({'/recorder': {'ros__parameters': {
        'bag_path': str(bag), 'storage': storage, 'topics': names, 'log_time': 'receive',
        'discovery_period': 0.1}}}))
    log = open(tmp / f'recorder-{storage}.log', 'wb')
    rec = subprocess.Popen([_recorder_exe(), '--ros-args', '--params-file', str(params)],
                           stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    blast = subprocess.Popen([sys.executable, str(HERE / 'blaster.py'), str(topics), str(rate), str(seconds),
                              '--depth', str(depth)], stdout=subprocess.PIPE, text=True)
    def next_json():
        """The blaster's next JSON line (Fast DDS may print its own log lines to stdout too)."""
        for line in blast.stdout:
            if line.startswith('{'):
                return json.loads(line)
        return {'error': f'blaster exited with {blast.wait()}'}
    try:
        first = next_json()
        if 'start' not in first:
            raise RuntimeError(f'blaster failed: {first}')
        c0, w0 = cpu_seconds(rec.pid), time.monotonic()
        result = next_json()
        if 'sent' not in result:
            raise RuntimeError(f'blaster failed: {result}')
        c1, w1 = cpu_seconds(rec.pid), time.monotonic()
        blast.wait(60)
        time.sleep(0.5)
        rec.send_signal(signal.SIGINT)
        rec.wait(60)
    finally:
        for p in (blast, rec):
            if p.poll() is None:
                p.kill()
                p.wait()
        log.close()
    from free_analysis.bag.reader import read_bag
    b = read_bag(bag)
    recorded, lost, dups, lags = 0, 0, 0, []
    for name in names:
        td = b.topic(name) if hasattr(b, 'topic') else b.get(name)
        if td is None or not len(td):
            lost += result['per_topic']
            continue
        seq = np.asarray(td['fluid_pressure']).astype(np.int64)
        recorded += seq.size
        dups += seq.size - np.unique(seq).size
        lost += result['per_topic'] - np.unique(seq).size
        lags.append((td.log_time - td.stamp) * 1e-9)
    lag = np.sort(np.concatenate(lags)) if lags else np.zeros(0)
    return {'storage': storage, 'topics': topics, 'rate_per_topic': rate, 'sent': result['sent'],
            'recorded': int(recorded), 'lost': int(lost), 'duplicates': int(dups),
            'publish_rate': result['rate'], 'seconds': result['seconds'],
            'recorder_cpu_percent': 100.0 * (c1 - c0) / (w1 - w0),
            'publisher_cpu_percent': result['cpu_percent'],
            'lag_median_ms': float(np.median(lag) * 1e3) if lag.size else float('nan'),
            'lag_p99_ms': float(np.percentile(lag, 99) * 1e3) if lag.size else float('nan'),
            'lag_max_ms': float(lag.max() * 1e3) if lag.size else float('nan'),
            'bag_mb': sum(f.stat().st_size for f in bag.iterdir()) / 1e6, 'load': loadavg()}


def fmt(r: dict) -> str:
    ok = 'PASS' if r['lost'] == 0 and r['duplicates'] == 0 and r['publish_rate'] >= 0.99 * r['topics'] * r[
        'rate_per_topic'] else 'FAIL'
    return (f'{r["storage"]:7} {r["topics"]:3d} x {r["rate_per_topic"]:6.0f} Hz: {r["publish_rate"]:8.0f} msg/s '
            f'for {r["seconds"]:.1f} s, recorded {r["recorded"]}/{r["sent"]}, lost {r["lost"]}, '
            f'dup {r["duplicates"]}; recorder CPU {r["recorder_cpu_percent"]:.0f} % of a core, lag median '
            f'{r["lag_median_ms"]:.2f} / p99 {r["lag_p99_ms"]:.1f} / max {r["lag_max_ms"]:.1f} ms  '
            f'[load {r["load"]}]  {ok}')


def figures(r: dict) -> None:
    k = f'recorder.{r["storage"]}.{r["topics"]}x{r["rate_per_topic"]:g}'
    lab = f'recorder, {r["topics"]} topic{"s" if r["topics"] > 1 else ""} × {r["rate_per_topic"]:g} Hz, {r["storage"]}'
    figure(f'{k}.rate', f'{lab}: messages recorded per second', r['recorded'] / max(r['seconds'], 1e-9), 'msg/s',
           digits=0, target=('>=', 10000) if r['topics'] * r['rate_per_topic'] >= 10000 else None)
    figure(f'{k}.lost', f'{lab}: messages lost (of {r["sent"]} sent)', r['lost'], '', digits=0, target=('==', 0))
    figure(f'{k}.cpu', f'{lab}: recorder CPU', r['recorder_cpu_percent'], '% of a core', digits=0)
    figure(f'{k}.lag_p99', f'{lab}: receive lag p99', r['lag_p99_ms'], 'ms', digits=1)


def run(topics=20, rate=500.0, seconds=10.0, storages=('mcap', 'sqlite3'), extra=((1, 10000.0, 10000),)) -> list:
    out = []
    with DomainEnv(), tempfile.TemporaryDirectory(prefix='bench-rec-') as d:
        for storage in storages:
            r = run_once(topics, rate, seconds, storage, Path(d))
            print(fmt(r), flush=True)
            figures(r)
            out.append(r)
        for t, rt, depth in extra:   # one topic at 10 kHz (writer history 1 s)
            r = run_once(t, rt, seconds, 'mcap', Path(d), depth=depth)
            print(fmt(r), flush=True)
            figures(r)
            out.append(r)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--topics', type=int, default=20)
    ap.add_argument('--rate', type=float, default=500.0, help='per topic, Hz')
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--storage', nargs='+', default=['mcap', 'sqlite3'])
    ap.add_argument('--no-single', action='store_true', help='skip the 1 topic x 10 kHz case')
    ap.add_argument('--json', help='write results here')
    a = ap.parse_args(argv)
    print(machine_line(), flush=True)
    res = run(a.topics, a.rate, a.seconds, a.storage, () if a.no_single else ((1, 10000.0, 10000),))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0 if all(r['lost'] == 0 for r in res) else 1


if __name__ == '__main__':
    sys.exit(main())
