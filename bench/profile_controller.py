#!/usr/bin/env python3
"""Where the realtime controller's CPU goes: per thread, and a cProfile of its loop thread.

Runs the realtime sim graph of ``bench_realtime_loop.py`` (simulator + controller as
separate processes over DDS, the bench process as probe) with the controller started
through ``bench/_profiled_node.py``, which records the loop thread's id and, with
``--cprofile``, profiles that thread (cProfile adds its own overhead to every Python call:
use the run without it for the CPU figures, the one with it for the breakdown).

Figures: controller CPU over the measured window split into the hot-loop thread (the
per-sample work: take, decode, control, encode, publish), the executor (main) thread
(diagnostics, sensor-check timer, parameters) and the rest (Fast DDS's receive, event and
flow-control threads); per control period in µs; with ``--cprofile`` the loop thread's top
functions by own time, µs per period.

    python bench/profile_controller.py [--seconds 30] [--trigger sample] [--cprofile] [--record] [--floor 1|4]

``--floor N`` replaces the controller by ``bench/_floor_controller.py`` (same hot loop, same
traffic, no control law): the rclpy + Fast DDS floor the controller's CPU is compared with.
"""
from __future__ import annotations

import argparse
import json
import os
import pstats
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_realtime_loop as rt  # noqa: E402
from _common import CLK_TCK, DomainEnv, figure  # noqa: E402
from machine import machine_line  # noqa: E402


def thread_cpu(pid: int) -> dict:
    """{tid: (comm, cpu seconds)} of every thread of ``pid``."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as fh:
                raw = fh.read()
        except OSError:
            continue
        comm = raw[raw.index('(') + 1:raw.rindex(')')]
        f = raw.rsplit(')', 1)[1].split()
        out[int(tid)] = (comm, (int(f[11]) + int(f[12])) / CLK_TCK)
    return out


def profiled_command_for(orig, wrapper: Path, floor: int = 0):
    """``floor`` > 0: the controller replaced by bench/_floor_controller.py (that many publishes)."""
    def command_for(spec, params_dir):
        cmd = orig(spec, params_dir)
        if spec.name == 'controller':
            if floor:
                cmd = [str(HERE / '_floor_controller.py'), '--publishes', str(floor)] + cmd[cmd.index('--ros-args'):]
            cmd = [sys.executable, str(wrapper)] + cmd
        return cmd
    return command_for


def run(seconds: float, trigger: str, rate: float, cprofile: bool, record: bool, priority: int, top: int,
        floor: int = 0) -> dict:
    from free_bringup.graph import launcher
    with DomainEnv(), tempfile.TemporaryDirectory(prefix='bench-prof-') as d:
        pdir = Path(d) / 'profile'
        os.environ['FREE_PROFILE_DIR'] = str(pdir)
        os.environ['FREE_PROFILE_CPROFILE'] = '1' if cprofile else '0'
        orig = launcher.command_for
        launcher.command_for = profiled_command_for(orig, HERE / '_profiled_node.py', floor)
        win = {}

        def on_window(phase, pids):
            win[phase] = thread_cpu(pids['controller'])
        try:
            res = rt.run_once(trigger, rate, seconds, Path(d), priority, record, on_window=on_window)
        finally:
            launcher.command_for = orig
            os.environ.pop('FREE_PROFILE_DIR', None)
        start = json.loads((pdir / 'control_loop.start.json').read_text())
        loop_tid, pid = start['native_id'], start['pid']
        t0, t1 = win['start'], win['end']
        per = {tid: (t1[tid][0], t1[tid][1] - t0.get(tid, ('', 0.0))[1]) for tid in t1}
        span = res['seconds']
        periods = rate * span
        groups = {'loop thread': 0.0, 'executor (main) thread': 0.0, 'other threads (Fast DDS)': 0.0}
        names = {}
        for tid, (comm, cpu) in per.items():
            key = 'loop thread' if tid == loop_tid else 'executor (main) thread' if tid == pid else \
                'other threads (Fast DDS)'
            groups[key] += cpu
            if key.startswith('other'):
                names[comm] = names.get(comm, 0.0) + cpu
        res['threads_cpu_percent'] = {k: 100.0 * v / span for k, v in groups.items()}
        res['threads_us_per_period'] = {k: 1e6 * v / periods for k, v in groups.items()}
        res['dds_threads_cpu_percent'] = {k: 100.0 * v / span for k, v in sorted(names.items(), key=lambda x: -x[1])}
        if cprofile and (pdir / 'control_loop.pstats').exists():
            st = pstats.Stats(str(pdir / 'control_loop.pstats'))
            rows = []
            for (fn, line, name), (_cc, nc, tt, ct, _callers) in st.stats.items():
                rows.append((tt, ct, nc, f'{Path(fn).name}:{line}({name})' if line else name))
            rows.sort(reverse=True)
            # per control period: / calls of the per-period entry point (the probe may miss commands)
            entry = '_on_imu' if trigger == 'sample' else '_tick'
            n_cmd = max(1, max((nc for (fn, _line, name), (_cc, nc, *_r) in st.stats.items()
                                if name == entry and fn.endswith('controller_node.py')), default=1))
            res['cprofile_top'] = [{'function': r[3], 'calls_per_period': r[2] / n_cmd,
                                    'own_us_per_period': 1e6 * r[0] / n_cmd, 'cum_us_per_period': 1e6 * r[1] / n_cmd}
                                   for r in rows[:top]]
            res['cprofile_total_us_per_period'] = 1e6 * st.total_tt / n_cmd
            res['cprofile_periods'] = n_cmd
            res['cprofile_note'] = ('thread CPU time (time.thread_time_ns) of the whole loop thread incl. start-up; '
                                    'per period = / calls of the control entry point')
        return res


def fmt(res: dict) -> str:
    lines = [rt.fmt(res), '  controller CPU by thread (% of a core; µs per control period):']
    for k, v in res['threads_cpu_percent'].items():
        lines.append(f'    {k:28s} {v:6.1f} %  {res["threads_us_per_period"][k]:7.1f} µs')
    lines.append('    Fast DDS threads by name: ' + ', '.join(f'{k} {v:.1f} %' for k, v in
                                                          list(res['dds_threads_cpu_percent'].items())[:6]))
    if 'cprofile_top' in res:
        lines.append(f'  cProfile of the loop thread (thread CPU time, with cProfile overhead; '
                     f'{res["cprofile_periods"]} periods), '
                     f'{res["cprofile_total_us_per_period"]:.0f} µs per period in all; top by own time:')
        lines.append(f'    {"own µs":>7s} {"cum µs":>7s} {"calls":>6s}  function')
        for r in res['cprofile_top']:
            lines.append(f'    {r["own_us_per_period"]:7.1f} {r["cum_us_per_period"]:7.1f} '
                         f'{r["calls_per_period"]:6.2f}  {r["function"]}')
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=30.0)
    ap.add_argument('--rate', type=float, default=500.0)
    ap.add_argument('--trigger', default='sample', choices=['timer', 'sample'])
    ap.add_argument('--priority', type=int, default=0)
    ap.add_argument('--record', action='store_true', help='with the recorder (all topics)')
    ap.add_argument('--cprofile', action='store_true', help='cProfile the loop thread')
    ap.add_argument('--top', type=int, default=25)
    ap.add_argument('--floor', type=int, choices=[1, 4], default=0,
                    help='replace the controller by bench/_floor_controller.py with 1 or 4 publishes per '
                         'period (the rclpy + Fast DDS floor of its traffic)')
    ap.add_argument('--json')
    a = ap.parse_args(argv)
    print(machine_line(), flush=True)
    res = run(a.seconds, a.trigger, a.rate, a.cprofile, a.record, a.priority, a.top, a.floor)
    if a.floor:
        print(f'FLOOR: the controller replaced by bench/_floor_controller.py --publishes {a.floor} '
              '(wake per IMU sample, take pressure, publish; no control law)')
    print(fmt(res), flush=True)
    what = (f'floor{a.floor}' if a.floor else 'cprofile' if a.cprofile else 'controller') + ('.rec' if a.record else '')
    who = (f'floor of the controller (bench/_floor_controller.py, {a.floor} publish{"es" if a.floor > 1 else ""} '
           'per period, no control law)' if a.floor else 'controller' + (' under cProfile' if a.cprofile else ''))
    where = f'{a.rate:g} Hz, {a.trigger} trigger, {res["seconds"]:.0f} s'
    figure(f'controller.{what}.cpu', f'{who}: CPU, {where}', res['controller_cpu_percent'], '% of a core', digits=1)
    for k, v in res['threads_us_per_period'].items():
        figure(f'controller.{what}.{k.split()[0]}_us', f'{who}: {k}, per control period, {where}', v, 'µs',
               digits=0)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
