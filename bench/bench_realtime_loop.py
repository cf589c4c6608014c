#!/usr/bin/env python3
"""Realtime closed loop at 500 Hz: simulator and controller as separate processes.

Targets: >= 99.5 % of control periods on time; sensor-to-command latency median <= 0.5 ms,
p99 <= 2 ms; controller CPU <= 10 % of one core; no false sensor fault.

The sim graph runs in realtime mode (``free_sim simulator`` + ``free_control controller``,
each its own process, Fast DDS between them, no recorder) while the set-point steps
50°, 20°, 80° every 3 s.  This process is the probe: raw subscriptions to ``imu/data`` and
``pressure_cmd`` record each message's header stamp and its arrival time here (a third
process on the same host; its own callback delay is included in the latencies).

Figures, per controller trigger mode:

``timer`` (the sim graph's realtime default, like the rig): the controller computes on its
    own 500 Hz timer from the newest IMU sample.
    * periods on time: a command stamped (= computed) within half a period of its nominal
      tick; missed ticks count as late.  Lateness = stamp - nominal tick.
    * sensor-to-command latency: command arrival - stamp of the newest IMU sample that had
      arrived before the command was computed.  Includes the sample's wait for the next
      tick (on average half a period: the two timers are not synchronised).
``sample`` (event-driven: one command per IMU sample, stamped with the sample's stamp):
    * periods on time: the command for sample k arrived before the simulator's sample k+1;
    * sensor-to-command latency: command arrival - IMU sample stamp (exact pairing).

Also: the simulator's own tick timing (IMU stamps), DDS one-way latency of imu/data, and
the CPU of each node process (% of one core, /proc/<pid>/stat over the measured window).

    ./free bench realtime                      (all figures: ./free bench)
    python bench/bench_realtime_loop.py [--seconds 30] [--rate 500] [--trigger timer sample]
        [--priority 0 50] [--nice 0 -20] [--hogs 2] [--no-recorder-case]
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import DomainEnv, cpu_seconds, figure, loadavg  # noqa: E402
from machine import machine_line  # noqa: E402

PROBE_PRIORITY = 60   # SCHED_FIFO of the measuring process (nodes use 50 when asked to)
TARGETS = {'on_time_percent': 99.5, 'latency_median_ms': 0.5, 'latency_p99_ms': 2.0, 'controller_cpu_percent': 10.0}


def _slots(stamps_ns: np.ndarray, period_ns: int):
    """(on-time fraction, deviation ns) of a periodic stream of stamps.

    The loop's typical phase P is the circular mean of the stamps modulo T; each stamp
    belongs to the nearest tick of the grid P + kT (deviation within ±T/2).  A period is
    on time when some stamp belongs to it, i.e. the loop ran within half a period of its
    usual time; a callback more than T/2 late lands on the next tick and leaves its own
    period empty (late), a skipped tick leaves it empty too.
    """
    s = np.sort(np.asarray(stamps_ns, dtype=np.int64))
    if s.size < 3:
        return float('nan'), np.zeros(0)
    rel = (s - s[0]) % period_ns
    ang = np.angle(np.mean(np.exp(2j * np.pi * rel / period_ns)))
    phase = s[0] + (ang / (2 * np.pi) * period_ns) % period_ns
    k = np.round((s - phase) / period_ns).astype(np.int64)
    dev = (s - phase) - k * period_ns
    span = int(k.max() - k.min()) + 1
    return np.unique(k).size / span, dev


def _slots_windowed(stamps_ns, period_ns: int, window: int = 500):
    """:func:`_slots` over windows of ``window`` periods (1 s at 500 Hz), combined: the
    stamps (system clock) and the loops' schedules (monotonic clock) drift apart by up to
    ~100 ppm, which over a long run would slide one grid through the stamps."""
    s = np.sort(np.asarray(stamps_ns, dtype=np.int64))
    hit = total = 0.0
    devs = []
    for a in np.arange(s[0], s[-1] + 1, window * period_ns) if s.size else []:
        w = s[(s >= a) & (s < a + window * period_ns)]
        if w.size < 3:
            continue
        frac, dev = _slots(w, period_ns)
        n = int(round((w[-1] - w[0]) / period_ns)) + 1
        hit += frac * n
        total += n
        devs.append(dev)
    return (hit / total if total else float('nan')), (np.concatenate(devs) if devs else np.zeros(0))


def _so_far(log: str, what: str) -> int:
    """The highest '(N <what>)' count in a node log (its lines are rate-limited)."""
    import re
    return max((int(m) for m in re.findall(r'\((\d+) ' + re.escape(what) + r'\)', log)), default=0)


def _dist(x_ns) -> dict:
    x = np.asarray(x_ns, dtype=float) * 1e-6
    if x.size == 0:
        return {'median': math.nan, 'p99': math.nan, 'max': math.nan, 'n': 0}
    return {'median': float(np.median(x)), 'p99': float(np.percentile(x, 99)), 'max': float(x.max()),
            'n': int(x.size)}


class Probe:
    """Measures from outside: a thread blocked on a private wait set with the two
    subscriptions takes each message as it arrives and notes the arrival time (the
    executor is never involved: its ~300 µs per wake-up would be measured as latency).
    Best-effort readers, like an rviz: the nodes' reliable writers send to them but get no
    acknowledgements back, so the probe adds as little work to the loop as possible."""

    def __init__(self, ns: str):
        import struct
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import FluidPressure, Imu
        from std_msgs.msg import Float64

        from free_common import contract
        from free_common.hot_loop import PolledGroup
        self.rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = Node('loop_probe', context=self.ctx)
        self.imu, self.cmd = [], []
        self.recording = False
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        group = PolledGroup()
        subs = [self.node.create_subscription(Imu, f'{ns}/{contract.IMU}', lambda m: None, qos, raw=True,
                                              callback_group=group),
                self.node.create_subscription(FluidPressure, f'{ns}/{contract.PRESSURE_CMD}', lambda m: None, qos,
                                              raw=True, callback_group=group)]
        self.sp = self.node.create_publisher(Float64, f'{ns}/{contract.ROTATION_SETPOINT}', contract.BENCH_QOS)
        self.Float64 = Float64
        self._stop = threading.Event()
        st = struct.Struct('<iI')

        def loop():
            ws = _rclpy.WaitSet(2, 0, 0, 0, 0, 0, self.ctx.handle)
            now = time.time_ns
            outs = (self.imu.append, self.cmd.append)
            while not self._stop.is_set():
                ws.clear_entities()
                for sub in subs:
                    ws.add_subscription(sub.handle)
                ws.wait(50_000_000)
                for sub, out in zip(subs, outs):
                    while True:
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        if self.recording:
                            sec, nsec = st.unpack_from(got[0], 4)
                            out((now(), sec * 1_000_000_000 + nsec))
        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()
        try:   # the instrument must not be the one that is late: above the nodes' priority —
            # its receive threads only; this (main) thread does the bookkeeping, gc, analysis
            from free_common.hot_loop import set_process_fifo
            set_process_fifo(PROBE_PRIORITY)
            os.sched_setscheduler(0, os.SCHED_OTHER | os.SCHED_RESET_ON_FORK, os.sched_param(0))
            self.priority = PROBE_PRIORITY
        except OSError:
            self.priority = 0

    def subscribed(self, topic, name):
        return name in {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def spin(self, seconds: float):
        time.sleep(seconds)

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        if self.priority:
            from free_common.hot_loop import set_process_fifo
            set_process_fifo(0)
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


class Hogs:
    """``n`` CPU-bound processes (a Python busy loop each, nice 0) for the length of a run:
    a reproducible load of about ``n`` beside the graph, instead of whatever else the shared
    machine happens to run."""

    CODE = 'while True:\n    pass'

    def __init__(self, n: int):
        import subprocess
        self.procs = [subprocess.Popen([sys.executable, '-c', self.CODE]) for _ in range(int(n))]

    def close(self):
        for p in self.procs:
            p.kill()
            p.wait()


def run_once(trigger: str, rate: float, seconds: float, tmp: Path, priority: int = 0, record: bool = False,
             on_window=None, slice_us: float = 0.0, nice: int = 0, hogs: int = 0) -> dict:
    """One measured run.  ``on_window(phase, pids)`` (optional) is called with 'start' and
    'end' around the measured window (bench/profile_controller.py reads thread CPU there)."""
    from free_bringup.graph.launcher import GraphRunner, load_config
    from free_bringup.graph.sim import sim_graph
    cfg = load_config(None, 'sim')
    cfg.update(clock_mode='realtime', record=record)
    cfg.setdefault('recorder', {})['bag_path'] = str(tmp / f'bag-{trigger}-{priority}-{record}')
    cfg['simulator'].update(step_rate=rate, imu_rate=rate)
    cfg['controller'].update(rate=rate, trigger=trigger)
    if priority:
        cfg['simulator']['loop_priority'] = cfg['controller']['loop_priority'] = int(priority)
    if nice:
        cfg['simulator']['loop_nice'] = cfg['controller']['loop_nice'] = int(nice)
    ns = '/free0'
    period_ns = int(round(1e9 / rate))
    probe = Probe(ns)
    runner = GraphRunner(sim_graph(cfg), tmp / f'logs-{trigger}-{priority}-{record}')
    load = Hogs(hogs)
    try:
        runner.start()
        deadline = time.monotonic() + 90
        while not (probe.subscribed(f'{ns}/rotation_setpoint', 'controller')
                   and probe.subscribed(f'{ns}/pressure_cmd', 'simulator')):
            if time.monotonic() > deadline or runner.dead_required():
                raise RuntimeError('sim graph did not come up')
            probe.spin(0.1)
        if slice_us:   # experiment: EEVDF slice request on every thread of the two nodes (bench/sched_slice.py)
            from sched_slice import set_process_slice
            for p in runner.procs:
                set_process_slice(p.popen.pid, int(slice_us * 1000))
        probe.spin(2.0)   # warm-up
        t_gc = time.time()
        gc.collect()
        gc.freeze()
        t_gc_end = time.time()
        pids = {p.spec.name: p.popen.pid for p in runner.procs}
        if on_window is not None:
            on_window('start', pids)
        c0 = {n: cpu_seconds(pid) for n, pid in pids.items()}
        w0 = time.monotonic()
        probe.recording = True
        t_rec = time.time()
        steps = [50.0, 20.0, 80.0]
        k = 0
        while time.monotonic() - w0 < seconds:
            probe.sp.publish(probe.Float64(data=math.radians(steps[k % 3])))
            k += 1
            probe.spin(min(3.0, seconds - (time.monotonic() - w0)))
        probe.recording = False
        w1 = time.monotonic()
        c1 = {n: cpu_seconds(pid) for n, pid in pids.items()}
        if on_window is not None:
            on_window('end', pids)
        gc.unfreeze()
        if runner.dead_required():
            raise RuntimeError(f'{runner.dead_required().spec.name} died during the run')
        ctl_log = runner.process('controller').tail(400)
        sim_log = runner.process('simulator').tail(400)
    finally:
        load.close()
        runner.stop()
        probe.close()
    cpu = {n: 100.0 * (c1[n] - c0[n]) / (w1 - w0) for n in pids}
    imu = np.array(probe.imu, dtype=np.int64).reshape(-1, 2)
    cmd = np.array(probe.cmd, dtype=np.int64).reshape(-1, 2)
    imu_arr, imu_st = imu[:, 0], imu[:, 1]
    cmd_arr, cmd_st = cmd[:, 0], cmd[:, 1]
    if os.environ.get('FREE_BENCH_DUMP'):
        np.savez(Path(os.environ['FREE_BENCH_DUMP']) / f'rt-{trigger}-{priority}.npz', imu=imu, cmd=cmd)
    res = {'trigger': trigger, 'record': record, 'loop_priority': int(priority), 'probe_priority': probe.priority,
           'slice_us': slice_us, 'loop_nice': int(nice), 'hogs': int(hogs),
           'rate_hz': rate, 'seconds': w1 - w0, 'load': loadavg(),
           'imu_samples': int(imu.shape[0]), 'commands': int(cmd.shape[0]),
           'cpu_percent': cpu, 'controller_cpu_percent': cpu['controller'],
           'faults_logged': ctl_log.count('IMU silent'),
           # the controller's own verdicts on reception gaps (free_control.loop: the counts in
           # its rate-limited log lines; 0 when none was logged)
           'late_wakeups_logged': _so_far(ctl_log, 'late wake-ups so far'),
           'late_deliveries_logged': _so_far(ctl_log, 'late deliveries so far'),
           'sensor_gaps_logged': _so_far(ctl_log, 'sensor gaps so far'),
           'fault_lines': [ln for ln in ctl_log.splitlines() if 'silent' in ln or 'active' in ln][:5]
           + [ln for ln in sim_log.splitlines() if 'WARN' in ln or 'ERROR' in ln][:5],
           'recording_started_at': t_rec, 'bench_gc': (t_gc, t_gc_end)}
    sim_ok, sim_late = _slots_windowed(imu_st, period_ns)
    res['simulator_ticks_on_time_percent'] = 100.0 * sim_ok
    res['simulator_tick_jitter_ms'] = _dist(np.abs(sim_late))
    res['imu_one_way_ms'] = _dist(imu_arr - imu_st)
    if trigger == 'timer':
        ok, late = _slots_windowed(cmd_st, period_ns)
        res['on_time_percent'] = 100.0 * ok
        res['controller_tick_jitter_ms'] = _dist(np.abs(late))
        order = np.argsort(imu_arr)
        ia, ist = imu_arr[order], imu_st[order]
        j = np.searchsorted(ia, cmd_st, side='right') - 1     # newest sample that had arrived
        valid = j >= 0
        res['latency_ms'] = _dist(cmd_arr[valid] - ist[j[valid]])
        res['command_transport_ms'] = _dist(cmd_arr - cmd_st)
        res['latency_definition'] = ('command arrival - stamp of the newest IMU sample arrived before the '
                                     'command was computed (includes the wait for the controller tick)')
    else:
        by_stamp = dict(zip(cmd_st.tolist(), cmd_arr.tolist()))
        ist = np.sort(imu_st)
        lat, on = [], 0
        for a, b in zip(ist[:-1], ist[1:]):
            arr = by_stamp.get(int(a))
            if arr is not None:
                lat.append(arr - a)
                on += int(arr < b)
        res['on_time_percent'] = 100.0 * on / max(1, ist.size - 1)
        res['commands_missing'] = int(ist.size - 1 - len(lat))
        res['latency_ms'] = _dist(lat)
        res['latency_definition'] = 'command arrival - IMU sample stamp (the command carries the sample stamp)'
    res['on_time_percent'] = float(res['on_time_percent'])
    res['meets'] = {
        'on_time_percent': bool(res['on_time_percent'] >= TARGETS['on_time_percent']),
        'latency_median_ms': bool(res['latency_ms']['median'] <= TARGETS['latency_median_ms']),
        'latency_p99_ms': bool(res['latency_ms']['p99'] <= TARGETS['latency_p99_ms']),
        'controller_cpu_percent': bool(res['controller_cpu_percent'] <= TARGETS['controller_cpu_percent'])}
    return res


def fmt(r: dict) -> str:
    lat = r['latency_ms']
    m = r['meets']

    def ok(k):
        return 'ok' if m[k] else 'MISS'
    lines = [
        f'realtime loop {r["rate_hz"]:g} Hz, trigger={r["trigger"]}, '
        + (f'loop_priority={r["loop_priority"]} (SCHED_FIFO)' if r['loop_priority'] else 'normal scheduling')
        + (f', loop_nice={r["loop_nice"]}' if r.get('loop_nice') else '')
        + (f', beside {r["hogs"]} busy processes' if r.get('hogs') else '')
        + (f', EEVDF slice {r["slice_us"]:g} µs' if r.get('slice_us') else '')
        + (', with the recorder' if r.get('record') else '') + f', {r["seconds"]:.0f} s [load {r["load"]}]',
        f'  control periods on time   {r["on_time_percent"]:7.2f} %   (target >= 99.5)  {ok("on_time_percent")}',
        f'  sensor-to-command latency median {lat["median"]:.3f} ms ({ok("latency_median_ms")}), '
        f'p99 {lat["p99"]:.3f} ms ({ok("latency_p99_ms")}), max {lat["max"]:.2f} ms  (n={lat["n"]})',
        f'  controller CPU            {r["controller_cpu_percent"]:7.1f} %   '
        f'(target <= {TARGETS["controller_cpu_percent"]:g})  '
        f'{ok("controller_cpu_percent")};  simulator CPU {r["cpu_percent"]["simulator"]:.1f} %',
        f'  simulator ticks on time   {r["simulator_ticks_on_time_percent"]:7.2f} %;  imu/data one-way '
        f'median {r["imu_one_way_ms"]["median"]:.3f} / p99 {r["imu_one_way_ms"]["p99"]:.3f} / max '
        f'{r["imu_one_way_ms"]["max"]:.2f} ms']
    if 'controller_tick_jitter_ms' in r:
        d = r['controller_tick_jitter_ms']
        t = r['command_transport_ms']
        lines.append(f'  controller tick jitter    median {d["median"]:.3f} / p99 {d["p99"]:.3f} / max '
                     f'{d["max"]:.2f} ms;  command transport median {t["median"]:.3f} / p99 {t["p99"]:.3f} ms')
    if 'commands_missing' in r:
        lines.append(f'  samples without a command: {r["commands_missing"]}')
    lines.append(f'  sensor faults {r["faults_logged"]}; controller\'s verdicts on reception gaps: '
                 f'{r.get("late_wakeups_logged", 0)} late wake-ups, {r.get("late_deliveries_logged", 0)} late '
                 f'deliveries (scheduling), {r.get("sensor_gaps_logged", 0)} sensor gaps')
    if r['faults_logged']:
        lines.append(f'  controller logged {r["faults_logged"]} sensor fault(s) (recording from '
                     f'{r["recording_started_at"]:.3f}, bench gc {r["bench_gc"][0]:.3f}-{r["bench_gc"][1]:.3f}): '
                     + ' | '.join(r['fault_lines']))
    return '\n'.join(lines)


def case_key(r: dict) -> str:
    """The figure-key prefix of one run: rate, trigger, scheduling, load and recorder."""
    k = f'rt.{r["rate_hz"]:g}.{r["trigger"]}.' + (f'fifo{r["loop_priority"]}' if r['loop_priority'] else 'normal')
    if r.get('loop_nice'):
        k += f'.nice{r["loop_nice"]}'
    if r.get('hogs'):
        k += f'.hogs{r["hogs"]}'
    if r.get('slice_us'):
        k += f'.slice{r["slice_us"]:g}'
    return k + ('.rec' if r.get('record') else '')


def case_label(r: dict) -> str:
    return (f'{r["rate_hz"]:g} Hz, {r["trigger"]} trigger, '
            + (f'SCHED_FIFO {r["loop_priority"]}' if r['loop_priority'] else 'normal scheduling')
            + (f' at nice {r["loop_nice"]}' if r.get('loop_nice') else '')
            + (f', beside {r["hogs"]} busy processes' if r.get('hogs') else '')
            + (f', EEVDF slice {r["slice_us"]:g} µs' if r.get('slice_us') else '')
            + (', with the recorder' if r.get('record') else '') + f', {r["seconds"]:.0f} s')


def figures(r: dict) -> None:
    """The machine-readable figure lines of one run (bench/_common.py ``figure``)."""
    k, lab = case_key(r), case_label(r)
    figure(f'{k}.on_time', f'realtime {lab}: control periods on time', r['on_time_percent'], '%',
           target=('>=', TARGETS['on_time_percent']))
    figure(f'{k}.latency_median', f'realtime {lab}: sensor-to-command latency, median', r['latency_ms']['median'],
           'ms', digits=3, target=('<=', TARGETS['latency_median_ms']))
    figure(f'{k}.latency_p99', f'realtime {lab}: sensor-to-command latency, p99', r['latency_ms']['p99'], 'ms',
           digits=3, target=('<=', TARGETS['latency_p99_ms']))
    figure(f'{k}.controller_cpu', f'realtime {lab}: controller CPU', r['controller_cpu_percent'], '% of a core',
           digits=1, target=('<=', TARGETS['controller_cpu_percent']))
    figure(f'{k}.simulator_on_time', f'realtime {lab}: simulator ticks on time (the controller\'s input)',
           r['simulator_ticks_on_time_percent'], '%')
    figure(f'{k}.sensor_faults', f'realtime {lab}: sensor faults logged (the simulated IMU never stops)',
           r['faults_logged'], '', digits=0, target=('==', 0))
    figure(f'{k}.scheduling_gaps', f'realtime {lab}: reception gaps the controller classed as scheduling',
           r.get('late_wakeups_logged', 0) + r.get('late_deliveries_logged', 0), '', digits=0)


def run(seconds=30.0, rate=500.0, triggers=('timer', 'sample'), priorities=(0, 50), with_recorder=True,
        slice_us=0.0, nices=(0,), hogs=0) -> list:
    out = []
    with DomainEnv(), tempfile.TemporaryDirectory(prefix='bench-rt-') as d:
        cases = [(trig, prio, nice, False) for prio in priorities for nice in (nices if not prio else (0,))
                 for trig in triggers]
        if with_recorder:   # the graph as ./free experiment --clock realtime runs it (all topics recorded)
            cases.append((triggers[-1], priorities[0], nices[-1] if not priorities[0] else 0, True))
        for trig, prio, nice, rec in cases:
            r = run_once(trig, rate, seconds, Path(d), prio, rec, slice_us=slice_us, nice=nice, hogs=hogs)
            print(fmt(r), flush=True)
            figures(r)
            out.append(r)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=30.0)
    ap.add_argument('--rate', type=float, default=500.0)
    ap.add_argument('--trigger', nargs='+', default=['timer', 'sample'], choices=['timer', 'sample'])
    ap.add_argument('--priority', nargs='+', type=int, default=[0, 50],
                    help='loop_priority of simulator and controller (0: normal scheduling; N: SCHED_FIFO N)')
    ap.add_argument('--nice', nargs='+', type=int, default=[0],
                    help='loop_nice of simulator and controller in the normal-scheduling runs (e.g. 0 -20)')
    ap.add_argument('--hogs', type=int, default=0,
                    help='run beside this many CPU-bound processes (a reproducible load of about that much)')
    ap.add_argument('--no-recorder-case', action='store_true', help='skip the run with the recorder')
    ap.add_argument('--slice-us', type=float, default=0.0,
                    help='experiment: EEVDF slice request (µs, SCHED_OTHER) for every node thread '
                         '(bench/sched_slice.py; Linux >= 6.12)')
    ap.add_argument('--json', help='write results here')
    a = ap.parse_args(argv)
    print(machine_line(), flush=True)
    res = run(a.seconds, a.rate, a.trigger, a.priority, not a.no_recorder_case, a.slice_us, tuple(a.nice), a.hogs)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
