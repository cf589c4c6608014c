#!/usr/bin/env python3
"""Run every bench script, print its figures, keep them (``./free bench``).

    ./free bench                      all benchmarks (about 25 minutes on the 2-core bench VM)
    ./free bench realtime recorder    only these (names: model lockstep realtime realtime_load realtime_load_peer
                                      controller_profile controller_floor
                                      recorder bag_read camera_tracker camera_fusion console)
    ./free bench --quick              smoke check of the scripts (.ci/run; < 3 min; figures meaningless)
    ./free bench --markdown docs/benchmarks.md   also refresh that file's "latest run" block

Each script runs as its own process (a private ROS domain, localhost discovery), its output
is echoed and written to ``runs/bench-<time>/<name>.txt``, with the machine and the load
average before and after.  The load matters: the bench VM has 2 cores shared with other
work, and every timing figure here degrades with it — compare runs at similar loads.
Exit code: non-zero if a script failed (not if a target is missed: the scripts say that).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from machine import machine_line  # noqa: E402

# name: (script, args, quick args, what it measures)
BENCHES = {
    'model': ('bench_model.py', [], ['--repeat', '1', '--no-ivp', '--t-end', '3'],
              'pure-Python FREE model, Fig. 6.16 closed loop (target >= 50x real time)'),
    'lockstep': ('bench_lockstep.py', [], ['--quick'],
                 'lockstep with the recorder, composed vs distributed: Fig. 6.16 500 Hz (target >= 5x), '
                 'Figs. 6.17/6.18 2 kHz (>= 2x real time)'),
    'realtime': ('bench_realtime_loop.py', ['--seconds', '30'],
                 ['--seconds', '5', '--priority', '0', '--trigger', 'sample', '--no-recorder-case'],
                 'realtime 500 Hz loop: periods on time, sensor-to-command latency, controller CPU'),
    'realtime_load': ('bench_realtime_loop.py', ['--seconds', '300', '--trigger', 'sample', '--priority', '0',
                                                 '--nice', '-20', '--hogs', '2'],
                      ['--seconds', '5', '--trigger', 'sample', '--priority', '0', '--nice', '-20', '--hogs', '1',
                       '--no-recorder-case'],
                      'realtime 500 Hz, 5 min beside 2 busy processes (load ~2), normal scheduling with '
                      'loop_nice -20, without / with the recorder (target >= 99.5 % on time, p99 <= 2 ms)'),
    'realtime_load_peer': ('bench_realtime_loop.py', ['--seconds', '60', '--trigger', 'sample', '--priority', '0',
                                                      '--hogs', '2', '--no-recorder-case'],
                           ['--seconds', '3', '--trigger', 'sample', '--priority', '0', '--no-recorder-case'],
                           'the peer of realtime_load: the same beside 2 busy processes at nice 0, 60 s'),
    'controller_floor': ('profile_controller.py', ['--seconds', '30', '--floor', '4'],
                         ['--seconds', '3', '--floor', '4'],
                         'the floor of the controller CPU: bench/_floor_controller.py (same hot loop and traffic, '
                         'no control law)'),
    'controller_profile': ('profile_controller.py', ['--seconds', '30', '--cprofile'], ['--seconds', '5'],
                           'realtime 500 Hz controller: CPU per thread, cProfile of its loop thread (target <= 10 %)'),
    'recorder': ('bench_recorder.py', ['--seconds', '10'], ['--seconds', '3', '--storage', 'mcap', '--no-single'],
                 'recorder throughput (target >= 10 000 msg/s, zero loss)'),
    'bag_read': ('bench_bag_read.py', ['--minutes', '10', '--storage', 'both'], ['--minutes', '0.5'],
                 'bag extraction speed (one hour of 500 Hz control in seconds)'),
    'camera_tracker': ('bench_camera_tracker.py', [], ['--frames', '100', '--speed-frames', '100'],
                       'camera tracker on rendered frames: RMS error over 0-80°, frames/s at 640x480 on one core'),
    'camera_fusion': ('bench_camera_fusion.py', [], ['--minutes', '0.5'],
                      '5-min closed loop on fused rotation, IMU drifting 1 °/min (target <= 0.3° vs >= 5°)'),
    'console': ('bench_console.py', ['--seconds', '15'], ['--seconds', '5'],
                'bench console: CPU added to a 500 Hz graph (target <= 5 %), page rate (>= 20/s), 4 FREEs'),
}
MARK_BEGIN = '<!-- run_all:begin -->'
MARK_END = '<!-- run_all:end -->'


def run_one(name: str, quick: bool, out_dir: Path) -> tuple[int, str]:
    script, args, qargs, what = BENCHES[name]
    cmd = [sys.executable, str(HERE / script)] + (qargs if quick else args)
    shown = 'python bench/' + script + ''.join(' ' + a for a in (qargs if quick else args))
    head = [f'## {name}: {what}', f'command: {shown}', f'{machine_line()} (before)']
    print('\n'.join(head), flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=str(ROOT))
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line.rstrip('\n'))
    rc = proc.wait()
    tail = [f'{machine_line()} (after); {time.monotonic() - t0:.0f} s; exit code {rc}']
    print(tail[0], flush=True)
    text = '\n'.join(head + lines + tail)
    (out_dir / f'{name}.txt').write_text(text + '\n')
    return rc, text


def write_markdown(path: Path, sections: list[str], stamp: str) -> None:
    body = (f'{MARK_BEGIN}\n## Latest `./free bench` output ({stamp})\n\n'
            'Raw output of `bench/run_all.py`; the analysis above quotes these runs.\n\n```\n'
            + '\n\n'.join(sections) + f'\n```\n{MARK_END}')
    old = path.read_text() if path.exists() else '# Benchmarks\n'
    if MARK_BEGIN in old and MARK_END in old:
        a, b = old.index(MARK_BEGIN), old.index(MARK_END) + len(MARK_END)
        new = old[:a] + body + old[b:]
    else:
        new = old.rstrip('\n') + '\n\n' + body + '\n'
    path.write_text(new)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('names', nargs='*', help=f'benchmarks to run (default all: {" ".join(BENCHES)})')
    ap.add_argument('--quick', action='store_true', help='short runs')
    ap.add_argument('--out', help='directory for the outputs (default runs/bench-<time>)')
    ap.add_argument('--markdown', help="refresh this Markdown file's latest-run block")
    a = ap.parse_args(argv)
    names = a.names or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        ap.error(f'unknown benchmark(s) {unknown}; choose from {list(BENCHES)}')
    stamp = _dt.datetime.now().strftime('%Y-%m-%d %H:%M')
    out_dir = Path(a.out or ROOT / 'runs' / f'bench-{_dt.datetime.now():%Y%m%d-%H%M%S}')
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f'FREE bench benchmarks, {stamp}; outputs in {out_dir}\n{machine_line()}', flush=True)
    failed, sections = [], []
    for name in names:
        rc, text = run_one(name, a.quick, out_dir)
        sections.append(text)
        if rc != 0:
            failed.append(name)
        print(flush=True)
    (out_dir / 'all.txt').write_text('\n\n'.join(sections) + '\n')
    if a.markdown:
        write_markdown(Path(a.markdown), sections, stamp)
        print(f'updated {a.markdown}')
    if failed:
        print(f'failed: {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
