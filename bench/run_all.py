#!/usr/bin/env python3
"""Run every bench script, print its figures, keep them (``./free bench``).

    ./free bench                      all benchmarks (about 25 minutes on the 2-core bench VM)
    ./free bench realtime recorder    only these (names: model lockstep main_job realtime realtime_load
                                      realtime_load_peer controller_floor controller_profile
                                      recorder bag_read camera_tracker camera_fusion continuum fea console)
    ./free bench --quick              smoke check of the scripts (.ci/run; < 3 min; figures meaningless)
    ./free bench --markdown docs/benchmarks.md   also regenerate that file from this run's figures
    ./free bench --render runs/bench-<time> --markdown docs/benchmarks.md   regenerate it from a kept run
    ./free bench --render runs/bench-A runs/bench-B --markdown ...   the same; B's scripts replace A's
                                      (e.g. a script re-run alone after it failed; the table says so)

Each script runs as its own process (a private ROS domain, localhost discovery), its output
is echoed and written to ``runs/bench-<time>/<name>.txt``, with the machine and the load
average before and after.  The load matters: the bench VM has 2 cores shared with other
work, and every timing figure degrades with it; that is why each figure of the table is
given beside a peer or floor measured in the same run.
Exit code: non-zero if a script failed (not if a target is missed: the table says that).

Figure lines.  Beside its human output each script prints one line per figure (helper:
``bench/_common.py`` ``figure``)::

    FIGURE<TAB>{"key": "rt.500.sample.normal.on_time", "label": "...", "value": 99.59,
                "unit": "%", "digits": 2, "target": [">=", 99.5]}

``key`` names the case (unique within a run), ``value`` is a number (null: not measured),
``target`` (optional) is ``[op, bound]`` with op ``>=``, ``<=`` or ``==``.  This script
collects them from every script it runs into ``figures.json`` in the output directory.
``TABLE`` below decides which figures are rows of docs/benchmarks.md and which figures are
each row's peers or floors; a row or peer whose figure this run did not produce is shown
as not measured, never filled in from elsewhere.  The figures not in the table stay in
``figures.json`` and the scripts' outputs.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from _common import FIGURE_PREFIX  # noqa: E402
from machine import machine_line  # noqa: E402

# name: (script, args, quick args, what it measures)
BENCHES = {
    'model': ('bench_model.py', [], ['--repeat', '1', '--no-ivp', '--t-end', '3'],
              'pure-Python FREE model, Fig. 6.16 closed loop (target >= 50x real time)'),
    'lockstep': ('bench_lockstep.py', [], ['--quick'],
                 'lockstep with the recorder, composed vs distributed: Fig. 6.16 500 Hz (target >= 5x), '
                 'Figs. 6.17/6.18 2 kHz (>= 2x real time)'),
    'main_job': ('bench_main_job.py', ['--repeat', '3'], ['--repeat', '1'],
                 'the README main job as typed, ./free experiment fig6.16, Enter to the printed table '
                 '(goal <= 4 s composed, <= 8 s distributed)'),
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
    'continuum': ('bench_continuum.py', [], ['--designs', '20', '--no-dask'],
                  'continuum FREE design study: designs/s serial and on a Dask LocalCluster of 1 / 2 workers '
                  '(goal: 10 000 designs < 2 min, speed-up >= 1.8x)'),
    'fea': ('bench_fea.py', [], ['--p-max-psi', '1'],
            'open FEA (felupe, neo-Hookean + truss fibres) of the 40° FREE beside the continuum model'),
    'console': ('bench_console.py', ['--seconds', '15'], ['--seconds', '5'],
                'bench console: CPU added to a 500 Hz graph (target <= 5 %), page rate (>= 20/s), 4 FREEs'),
}

# The table of docs/benchmarks.md: (bench, row label, figure key, [(peer or floor label, figure key), ...]).
# A label starting with "floor:" is a floor (what no implementation on this stack beats), else a peer.
RT = 'rt.500.sample.normal'
RT_LOAD = 'rt.500.sample.normal.nice-20.hogs2'
TABLE = [
    ('model', 'FREE model alone, Fig. 6.16 PI loop at 500 Hz (pure Python, best of 3 runs)', 'model.rtf',
     [('scipy `solve_ivp` RK45, one call per step', 'model.solve_ivp_rtf')]),
    ('main_job', '`./free experiment fig6.16` (composed default), Enter to the printed table',
     'main_job.fig6_16.composed', [('`--distributed`', 'main_job.fig6_16.distributed')]),
    ('main_job', 'of which start-up + stop + report (total minus the experiment)', 'main_job.fig6_16.composed.rest',
     [('`--distributed`', 'main_job.fig6_16.distributed.rest')]),
    ('lockstep', 'lockstep Fig. 6.16 (500 Hz, 9 s), composed, with the recorder', 'lockstep.fig6_16.composed.rec',
     [('distributed (a process per node)', 'lockstep.fig6_16.distributed.rec')]),
    ('lockstep', 'lockstep Fig. 6.17 (2 kHz, 9 s), composed, with the recorder', 'lockstep.fig6_17.composed.rec',
     [('distributed', 'lockstep.fig6_17.distributed.rec')]),
    ('lockstep', 'lockstep Fig. 6.18 (2 kHz, 9 s), composed, with the recorder', 'lockstep.fig6_18.composed.rec',
     [('distributed', 'lockstep.fig6_18.distributed.rec')]),
    ('realtime', 'realtime 500 Hz, 30 s, timer trigger, normal scheduling: periods on time',
     'rt.500.timer.normal.on_time', [('SCHED_FIFO 50', 'rt.500.timer.fifo50.on_time')]),
    ('realtime', 'realtime 500 Hz, 30 s, sample trigger, normal scheduling: periods on time', f'{RT}.on_time',
     [('SCHED_FIFO 50', 'rt.500.sample.fifo50.on_time'),
      ('floor: simulator ticks on time', f'{RT}.simulator_on_time')]),
    ('realtime', 'same: sensor-to-command latency, median', f'{RT}.latency_median',
     [('SCHED_FIFO 50', 'rt.500.sample.fifo50.latency_median')]),
    ('realtime', 'same: sensor-to-command latency, p99', f'{RT}.latency_p99',
     [('SCHED_FIFO 50', 'rt.500.sample.fifo50.latency_p99')]),
    ('realtime', 'same, with the recorder (all topics): periods on time', f'{RT}.rec.on_time',
     [('without the recorder', f'{RT}.on_time')]),
    ('realtime', 'controller CPU, 500 Hz, sample trigger, normal scheduling', f'{RT}.controller_cpu',
     [('floor: `bench/_floor_controller.py` (same hot loop and 4 publishes, no control law)',
       'controller.floor4.cpu')]),
    ('realtime_load', 'realtime 500 Hz, 5 min beside 2 busy processes, `loop_nice: -20`: periods on time',
     f'{RT_LOAD}.on_time', [('nice 0 beside the same 2 busy processes, 60 s', 'rt.500.sample.normal.hogs2.on_time'),
                            ('floor: simulator ticks on time', f'{RT_LOAD}.simulator_on_time')]),
    ('realtime_load', 'same: sensor-to-command latency, p99', f'{RT_LOAD}.latency_p99',
     [('nice 0, 60 s', 'rt.500.sample.normal.hogs2.latency_p99')]),
    ('realtime_load', 'same, with the recorder: periods on time', f'{RT_LOAD}.rec.on_time',
     [('without the recorder', f'{RT_LOAD}.on_time')]),
    ('realtime_load', 'same: sensor faults logged (the simulated IMU never stops: any is false)',
     f'{RT_LOAD}.sensor_faults', [('reception gaps the controller classed as scheduling',
                                   f'{RT_LOAD}.scheduling_gaps')]),
    ('recorder', 'recorder, 20 topics × 500 Hz, MCAP: messages recorded per second', 'recorder.mcap.20x500.rate',
     [('sqlite3', 'recorder.sqlite3.20x500.rate')]),
    ('recorder', 'same: messages lost', 'recorder.mcap.20x500.lost',
     [('sqlite3', 'recorder.sqlite3.20x500.lost'), ('1 topic × 10 kHz, MCAP', 'recorder.mcap.1x10000.lost')]),
    ('recorder', 'same: recorder CPU', 'recorder.mcap.20x500.cpu', [('sqlite3', 'recorder.sqlite3.20x500.cpu')]),
    ('bag_read', 'bag extraction, 10 min of 500 Hz control (1.5 M messages), MCAP: `read_bag`', 'bag.mcap.bagio',
     [('rosbags + `deserialize_cdr`', 'bag.mcap.plain'), ('`mcap` reader + `mcap_ros2` decoder', 'bag.mcap.mcap_ros2'),
      ('floor: raw read of the file', 'bag.mcap.floor')]),
    ('bag_read', 'same, sqlite3: `read_bag`', 'bag.sqlite3.bagio',
     [('rosbags + `deserialize_cdr`', 'bag.sqlite3.plain'), ('floor: raw read of the file', 'bag.sqlite3.floor')]),
    ('camera_tracker', 'camera tracker, rendered frames over 0–80°, calibrated from images: rotation RMS',
     'camera.images.rot_rms', [('exact calibration', 'camera.exact.rot_rms')]),
    ('camera_tracker', 'same: extension RMS', 'camera.images.ext_rms', [('exact calibration', 'camera.exact.ext_rms')]),
    ('camera_tracker', 'camera tilted 5°, cap-plane pose from images: rotation RMS', 'camera.tilt5.plane.rot_rms',
     [('tilt ignored', 'camera.tilt5.ignored.rot_rms')]),
    ('camera_tracker', 'camera tracker speed, 640×480 on one core (CPU time)', 'camera.fps_cpu',
     [('wall time (drops with the load)', 'camera.fps_wall')]),
    ('camera_fusion', '5 min closed loop on fused rotation, IMU drifting 1 °/min: final error', 'fusion.fused',
     [('floor: the loop on the IMU alone (the accumulated drift)', 'fusion.imu_only')]),
    ('console', 'console, 1 FREE, 500 Hz graph with the recorder, one tab: CPU added (console + live feed)',
     'console.added', [('console process with no page open', 'console.feed.no_page'),
                       ("the recorder's live feed alone", 'console.feed')]),
    ('console', 'same: console process while vented (latched, controller in FAULT), one tab',
     'console.feed.mode.vented', [('while RUN (holding a set-point)', 'console.feed.mode.RUN'),
                                  ('idle (at rest)', 'console.feed.mode.idle')]),
    ('console', 'same: live frames applied per second in the browser', 'console.feed.fps',
     [('frames the console sent', 'console.feed.sent')]),
    ('console', 'console, 4 FREEs (simulators on /free1–3 at 500 Hz): frames per second in the browser',
     'console.feed.four500.fps', [('/free1–3 at 100 Hz', 'console.feed.four100.fps'),
                                  ('all measured processes (2 cores = 200 %)', 'console.feed.four500.busy')]),
    ('console', 'same: console process CPU', 'console.feed.four500.process', [('1 FREE', 'console.feed.process')]),
]

OPS = {'>=': ('≥', lambda v, b: v >= b), '<=': ('≤', lambda v, b: v <= b), '==': ('=', lambda v, b: v == b)}

HEADER = """# Benchmarks

Current figures of the bench's benchmarks (`bench/*.py`), from one run of `./free bench` on
the machine named under the table (a script re-run on its own is named there).  This file is
generated: regenerate it with

    ./free bench --markdown docs/benchmarks.md      (about 25 minutes; rewrites this file)

Each figure stands beside a peer or floor measured in the same run, because on this shared
2-core machine absolute timings move with the load (see *Method*).  Earlier figures are in
the git history of this file; the raw output of every script of a run is kept in
`runs/bench-<time>/` (`<name>.txt`, `figures.json`).
"""

METHOD = """## Method

* **One run, one machine.**  `bench/run_all.py` runs the scripts one after another, each as
  its own process in a private ROS domain with localhost discovery.  The machine is shared
  with other work, so the load average is recorded before and after each script (above).
* **Why peers, floors, ratios and distributions.**  On 2 cores shared with other jobs an
  absolute timing moves with the load, by 2× and more between runs.  So each figure is
  judged beside a peer measured in the same run (composed vs distributed lockstep, normal
  scheduling vs SCHED_FIFO, nice −20 vs nice 0 beside the same busy processes, MCAP vs
  sqlite3) or a floor that no implementation on this stack can beat (the simulator's own
  ticks for the controller's timing, a controller without control law for its CPU, a raw
  file read for bag extraction, the uncorrected drift for the IMU alone).  Timing is given
  as fractions over thousands of periods and as distributions (median, p99), not means: on
  a loaded machine a mean is set by a few preempted periods.  Compare runs at similar loads.
* **Model**: `FreeModel.step` timed alone in the Fig. 6.16 PI loop (2 ms zero-order-hold
  steps, RK4 substeps ≤ 100 µs), best of 3 runs (the least disturbed, as `timeit` does);
  the peer replays the same pressure sequence with one scipy `solve_ivp` call per step.
* **Lockstep**: the thesis experiment through the real graph with the recorder (the
  experiment front end), real-time factor = simulated time / wall time from the run's
  `timing.json`.  Composed: simulator, controller and recorder in one process, the
  experiments' lockstep default; distributed: a process per node over Fast DDS.
* **Realtime**: the realtime sim graph (simulator and controller as two processes over
  Fast DDS); the bench process is the probe, a thread at SCHED_FIFO 60 on a private wait
  set with best-effort readers that stamps every `imu/data` and `pressure_cmd` arrival.
  *On time*, sample trigger: the command for IMU sample k arrives before sample k+1; timer
  trigger: the command is computed within half a period of the loop's usual phase (1-s
  windows: the stamps' system clock and the loops' monotonic schedule drift apart).
  *Latency*: command arrival − IMU sample stamp.  With the timer trigger it includes the
  wait for the controller's tick (0–2 ms, the phase between two free-running clocks), so
  the latency rows use the sample trigger.  *CPU*: `/proc/<pid>/stat` over the measured
  window, % of one core.  *Busy processes*: Python busy loops at nice 0 beside the graph,
  a reproducible load of about 2.  *Sensor faults*: the simulated IMU never stops, so any
  fault is false; reception gaps the controller classed as scheduling are given beside.
* **Controller floor**: the controller replaced by `bench/_floor_controller.py`: the same
  hot loop and traffic (a wake-up per IMU sample, take pressure, 4 publishes) without the
  control law, i.e. what any controller of this graph pays in rclpy + Fast DDS.
  `./free bench controller_profile` gives the controller's CPU per thread and a cProfile
  of its loop thread (kept in its output, not in the table: cProfile inflates the CPU).
* **Recorder**: `bench/blaster.py` publishes numbered messages (reliable, keep-last 1000)
  to the real recorder node; the bag is read back, lost = sent − distinct sequence numbers.
* **Bag extraction**: a synthetic 10-minute bag of the five control topics at 500 Hz, page
  cached; the best time of each method; every method's arrays checked equal to `read_bag`'s.
* **Camera**: frames rendered by the simulated camera with known truth (tilt, blur, noise,
  lighting, 5 % occlusions), seeded, so the accuracy rows are the same on any machine;
  speed in frames per second of CPU time on one core (`cv2.setNumThreads(1)`).  Fusion: an
  in-process closed loop (model, PI, IMU with a 1 °/min gyro bias, the camera chain rendered
  and tracked) in simulated time, independent of the load.
* **Console**: the default sim graph at 500 Hz with the recorder, whose decimated feed
  `/free0/live` the console reads; a headless Chromium tab counts the live frames it
  applies per second of its own clock; CPU of the console process from `/proc` plus the
  recorder's own count of the feed's CPU.  4 FREEs adds simulators on `/free1–3` and a
  second recorder, which saturates the 2 cores at 500 Hz; the 100 Hz peer shows whether the
  console keeps up when the machine does.
"""


def shown_command(name: str, quick: bool = False) -> str:
    script, args, qargs, _what = BENCHES[name]
    return 'python bench/' + script + ''.join(' ' + a for a in (qargs if quick else args))


def parse_figures(lines, bench: str) -> list[dict]:
    out = []
    for line in lines:
        if line.startswith(FIGURE_PREFIX):
            try:
                rec = json.loads(line[len(FIGURE_PREFIX):])
            except json.JSONDecodeError:
                continue
            rec['bench'] = bench
            out.append(rec)
    return out


def run_one(name: str, quick: bool, out_dir: Path) -> dict:
    script, args, qargs, what = BENCHES[name]
    cmd = [sys.executable, str(HERE / script)] + (qargs if quick else args)
    load0 = os.getloadavg()
    head = [f'## {name}: {what}', f'command: {shown_command(name, quick)}', f'{machine_line()} (before)']
    print('\n'.join(head), flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=str(ROOT))
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line.rstrip('\n'))
    rc = proc.wait()
    seconds = time.monotonic() - t0
    tail = [f'{machine_line()} (after); {seconds:.0f} s; exit code {rc}']
    print(tail[0], flush=True)
    (out_dir / f'{name}.txt').write_text('\n'.join(head + lines + tail) + '\n')
    return {'name': name, 'command': shown_command(name, quick), 'rc': rc, 'seconds': seconds,
            'load_before': list(load0), 'load_after': list(os.getloadavg()), 'figures': parse_figures(lines, name)}


def machine_description() -> str:
    cpu = 'unknown CPU'
    try:
        for line in open('/proc/cpuinfo'):
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version
        rclpy = f'rclpy {version("rclpy")}'
    except Exception:   # a system ROS without dist-info: say which distro
        rclpy = f'ROS 2 {os.environ.get("ROS_DISTRO", "?")}'
    return (f'{os.cpu_count()} cores, {cpu}, Linux {platform.release()}, Python {platform.python_version()}, '
            f'{rclpy}, {os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")}')


def _num(v: float, digits: int) -> str:
    """A number with ``digits`` decimals; thousands grouped by a thin space from 10 000 on."""
    return f'{v:,.{digits}f}'.replace(',', '\u202f') if abs(v) >= 10000 else f'{v:.{digits}f}'


def _with_unit(num: str, unit: str) -> str:
    if not unit:
        return num
    return f'{num}{unit}' if unit[0] in '×°' else f'{num} {unit}'


def _fmt_value(f: dict | None) -> str:
    if f is None or f.get('value') is None:
        return 'not measured in this run'
    return _with_unit(_num(f['value'], int(f.get('digits', 2))), f.get('unit', ''))


def _fmt_target(f: dict | None) -> str:
    if f is None or not f.get('target'):
        return '—'
    op, bound = f['target']
    sym, test = OPS[op]
    b = _num(bound, 0) if float(bound).is_integer() else f'{bound:g}'
    t = f'{sym} {_with_unit(b, f.get("unit", ""))}'
    if f.get('value') is None:
        return t
    return t + (': met' if test(f['value'], bound) else ': **missed**')


def merge_runs(metas: list[dict]) -> dict:
    """The first run, with each script that a later run has replaced by that run's (marked
    ``separate``: the table says it was run on its own)."""
    meta = dict(metas[0], runs=[dict(r) for r in metas[0]['runs']])
    for later in metas[1:]:
        for r in later['runs']:
            r = dict(r, separate=True)
            names = [x['name'] for x in meta['runs']]
            if r['name'] in names:
                meta['runs'][names.index(r['name'])] = r
            else:
                meta['runs'].append(r)
    return meta


def render_markdown(meta: dict) -> str:
    figs = {}
    for r in meta['runs']:
        for f in r['figures']:
            figs[f['key']] = f
    runs = {r['name']: r for r in meta['runs']}
    rows = ['| figure | value | peer or floor (same run) | target | command |', '|---|---|---|---|---|']
    missing = []
    for bench, label, key, peers in TABLE:
        f = figs.get(key)
        if (f is None or f.get('value') is None or any(figs.get(k) is None for _t, k in peers)) \
                and bench not in missing:
            missing.append(bench)
        peer = '; '.join(f'{txt}: {_fmt_value(figs.get(k))}' for txt, k in peers) or '—'
        cmd = f'`./free bench {bench}` (`{shown_command(bench)}`)'
        rows.append(f'| {label} | {_fmt_value(f)} | {peer} | {_fmt_target(f)} | {cmd} |')
    la = meta['load_before'], meta['load_after']
    per = ', '.join(f'{r["name"]} {r["load_before"][0]:.1f} → {r["load_after"][0]:.1f}' for r in meta['runs'])
    separate = [r['name'] for r in meta['runs'] if r.get('separate')]
    out = [HEADER, '## Current figures', '', *rows, '',
           f'Machine: {meta["machine"]}.  Load average (1/5/15 min) before the run '
           f'{la[0][0]:.2f} {la[0][1]:.2f} {la[0][2]:.2f}, after {la[1][0]:.2f} {la[1][1]:.2f} {la[1][2]:.2f}; '
           f'the run took {meta["seconds"] / 60:.0f} min.  Load (1 min) before → after each script: {per}.', '']
    if separate:
        out += [f'Run on its own after the full run (its figures and peers all come from that run; its load is '
                f'the one above): {", ".join(f"`./free bench {n}`" for n in separate)}.', '']
    failed = [r['name'] for r in meta['runs'] if r['rc'] != 0]
    not_run = [n for n in BENCHES if n not in runs]
    if failed:
        out += [f'Exited non-zero (a target check failed, or the script stopped; the figures it printed are '
                f'above): {", ".join(failed)}.', '']
    if not_run:
        out += [f'Not run this time: {", ".join(not_run)}.', '']
    if missing:
        out += ['Figures marked "not measured in this run" are missing from this run; '
                + ', '.join(f'`./free bench {b}`' for b in missing) + ' would measure them.', '']
    out.append(METHOD)
    return '\n'.join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('names', nargs='*', help=f'benchmarks to run (default all: {" ".join(BENCHES)})')
    ap.add_argument('--quick', action='store_true', help='short runs (smoke check; never written to a Markdown file)')
    ap.add_argument('--out', help='directory for the outputs (default runs/bench-<time>)')
    ap.add_argument('--markdown', help="regenerate this Markdown file (docs/benchmarks.md) from the run's figures")
    ap.add_argument('--render', metavar='RUN_DIR', nargs='+',
                    help='run nothing: regenerate --markdown from RUN_DIR/figures.json of earlier runs (a script '
                         'in a later RUN_DIR replaces the same script of an earlier one)')
    a = ap.parse_args(argv)
    if a.render:
        if not a.markdown:
            ap.error('--render needs --markdown FILE')
        metas = [json.loads((Path(d) / 'figures.json').read_text()) for d in a.render]
        for d, m in zip(a.render, metas):
            if m.get('quick'):
                ap.error(f'{d} is a --quick run: its figures are not for the docs')
        Path(a.markdown).write_text(render_markdown(merge_runs(metas)))
        print(f'wrote {a.markdown} from {" ".join(a.render)}')
        return 0
    if a.quick and a.markdown:
        ap.error('--quick figures are meaningless: not written to a Markdown file')
    names = a.names or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        ap.error(f'unknown benchmark(s) {unknown}; choose from {list(BENCHES)}')
    out_dir = Path(a.out or ROOT / 'runs' / f'bench-{_dt.datetime.now():%Y%m%d-%H%M%S}')
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f'FREE bench benchmarks; outputs in {out_dir}\n{machine_line()}', flush=True)
    meta = {'machine': machine_description(), 'quick': a.quick, 'load_before': list(os.getloadavg()), 'runs': []}
    t0 = time.monotonic()
    for name in names:
        meta['runs'].append(run_one(name, a.quick, out_dir))
        print(flush=True)
        meta['load_after'], meta['seconds'] = list(os.getloadavg()), time.monotonic() - t0
        (out_dir / 'figures.json').write_text(json.dumps(meta, indent=1, ensure_ascii=False) + '\n')
    (out_dir / 'all.txt').write_text('\n\n'.join((out_dir / f'{n}.txt').read_text() for n in names))
    n_fig = sum(len(r['figures']) for r in meta['runs'])
    print(f'{n_fig} figures in {out_dir / "figures.json"}')
    if a.markdown:
        Path(a.markdown).write_text(render_markdown(meta))
        print(f'wrote {a.markdown}')
    failed = [r['name'] for r in meta['runs'] if r['rc'] != 0]
    if failed:
        print(f'failed: {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
