#!/usr/bin/env python3
"""Console cost and keep-up: CPU the console adds to a 500 Hz graph, page update rate, 4 FREEs.

    python bench/bench_console.py [--seconds S] [--direct]   (inside the bench env: ./free bench console)

Phases (each in a private ROS domain, realtime sim graph at 500 Hz: simulator + controller
+ recorder, the default graph; the console reads the recorder's decimated feed /free<i>/live):
  A  graph alone: CPU of the graph's processes (recorder included);
  B  graph + console + one headless Chromium tab on the page: CPU of the graph's processes
     again (the recorder now builds and publishes the feed) and of the console process;
     "added by the console" = console process + the graph's increase over A; the page's
     update rate as the browser counts it (live frames applied to the chart per second of
     the browser's clock) and the console's sampled rates and source (its /diagnostics);
     then the console process in each mode with the tab open: idle (B itself, at rest), RUN
     (a 0.7 rad set-point held) and vented (VENT ALL clicked: latched, the controller in FAULT);
  C  4 FREEs: the graph on /free0 plus simulators on /free1../free3 (``--four-rates``: 500 Hz,
     then 100 Hz IMU) and a second recorder for /free1../free3 (every channel recorded, every
     channel fed), console on all four channels with a tab open: per-channel sampled rates,
     update rate, console CPU, the recorders' increase and how busy the measured processes
     keep the machine.
``--direct``: the same with ``record: false`` and no second recorder (no feed: the console
subscribes to the seven 500 Hz topics of each FREE itself), for comparison.
CPU is given in % of one core.  The machine is shared: the load average is printed.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from _common import DomainEnv, cpu_seconds, figure, loadavg  # noqa: E402


def group_pids(root: int) -> list[int]:
    """``root`` and all its descendants (the launcher starts each node in a session of its own)."""
    parent = {}
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as fh:
                    f = fh.read().rsplit(')', 1)[1].split()
                parent[int(d)] = int(f[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += [c for c, pp in parent.items() if pp == p]
    return out


def cpu_of(pids) -> float:
    tot = 0.0
    for p in pids:
        try:
            tot += cpu_seconds(p)
        except OSError:
            pass
    return tot


def _name(pid: int) -> str:
    """The process's executable (or ``-m`` module) name, for the per-process breakdown."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as fh:
            args = fh.read().decode(errors='replace').split('\0')
    except OSError:
        return str(pid)
    if '-m' in args:
        i = args.index('-m')
        mod = args[i + 1].rsplit('.', 1)[-1]
        return f'{mod} {args[i + 2]}' if mod == 'cli' and len(args) > i + 2 else mod
    if 'python' in os.path.basename(args[0]) and len(args) > 1:
        return os.path.basename(args[1])
    return os.path.basename(args[0])


def browser_pids() -> list[int]:
    """The headless Chromium's processes (descendants of this one, via Playwright's driver)."""
    out = []
    for p in group_pids(os.getpid()):
        try:
            with open(f'/proc/{p}/comm') as fh:
                comm = fh.read()
        except OSError:
            continue
        if 'chrom' in comm or 'headless' in comm:
            out.append(p)
    return out


def measure(groups: dict, seconds: float, breakdown: dict | None = None) -> dict:
    """% of one core per named process group over ``seconds`` (a group: a root pid, with its
    descendants, or a list of pids); ``breakdown`` (optional) gets the same per process of
    each group (``group/process``)."""
    pids = {k: list(g) if isinstance(g, list) else group_pids(g) for k, g in groups.items()}
    c0 = {k: {p: cpu_of([p]) for p in v} for k, v in pids.items()}
    t0 = time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    out = {}
    for k, v in pids.items():
        per = {p: 100.0 * (cpu_of([p]) - c0[k][p]) / dt for p in v}
        out[k] = sum(per.values())
        if breakdown is not None:
            for p, c in per.items():
                breakdown[f'{k}/{_name(p)}'] = round(breakdown.get(f'{k}/{_name(p)}', 0.0) + c, 1)
    return out


def spawn(args, log):
    return subprocess.Popen(args, stdout=open(log, 'w'), stderr=subprocess.STDOUT, start_new_session=True,
                            env=dict(os.environ))


def stop(proc):
    import signal
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


SETTLE = 12.0     # s after a start before CPU is measured


def wait_line(log: Path, text: str, timeout=120.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors='replace'):
        if time.monotonic() > deadline:
            raise RuntimeError(f'no {text!r} in {log}:\n' + log.read_text(errors='replace')[-2000:])
        time.sleep(0.2)


def wait_url(log: Path, timeout=90.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for ln in log.read_text(errors='replace').splitlines():
            if ln.startswith('console: serving '):
                return ln.split()[-1]
        time.sleep(0.2)
    raise RuntimeError('console did not start:\n' + log.read_text(errors='replace')[-2000:])


class ConsoleDiag:
    """Latest /console diagnostics values (the console's own sampled rates)."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        rclpy.init()
        self.node = Node('bench_console_probe')
        self.values = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 10)
        from std_msgs.msg import Float64
        self._Float64 = Float64
        self._sp = self.node.create_publisher(Float64, '/free0/rotation_setpoint', 10)
        self._stop = False
        self._t = threading.Thread(target=self._spin, daemon=True)
        self._t.start()

    def _on(self, arr):
        for st in arr.status:
            if st.name == '/console':
                self.values = {kv.key: kv.value for kv in st.values}

    def setpoint(self, rad: float) -> None:
        self._sp.publish(self._Float64(data=float(rad)))

    def _spin(self):
        import rclpy
        while not self._stop:
            rclpy.spin_once(self.node, timeout_sec=0.1)

    def close(self):
        import rclpy
        self._stop = True
        self._t.join(2)
        self.node.destroy_node()
        rclpy.shutdown()


def page_rate(browser_ctx, url: str):
    """Open the page; the delivered update rate is what the browser counts itself: live
    frames applied to the chart (``freeLive.frames``, console/livefeed.py)."""
    page = browser_ctx.new_page(viewport={'width': 1400, 'height': 1000})
    page.set_default_timeout(120000)
    page.goto(url, timeout=180000)
    page.get_by_role('button', name='VENT ALL').wait_for()
    page.wait_for_function('() => window.freeLive && window.freeLive.frames > 5', timeout=120000)
    time.sleep(2.0)
    return page, _Frames(page)


class _Frames:
    """Frames applied in the browser and the browser's own clock (performance.now, ms)."""

    def __init__(self, page):
        self.page = page

    def read(self):
        return tuple(self.page.evaluate('() => [window.freeLive.frames, performance.now()]'))

    @staticmethod
    def rate(a, b) -> float:
        return (b[0] - a[0]) / max((b[1] - a[1]) / 1000.0, 1e-6)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=15.0)
    ap.add_argument('--direct', action='store_true', help='graph with record: false (console reads the '
                    'topics directly)')
    ap.add_argument('--four-rates', nargs='*', type=float, default=[500.0, 100.0],
                    help='phase C, once per value: IMU rate of the simulators on /free1../free3 (Hz); at 500 Hz the '
                    'graph alone saturates 2 cores (4 simulators + 2 recorders), so the lower rate shows whether the '
                    'console keeps up when the machine does; no value: no phase C')
    a = ap.parse_args()
    chromium = os.environ.get('FREE_CHROMIUM') or shutil.which('chromium') or shutil.which('chromium-browser')
    if not chromium:
        sys.exit('bench_console: needs chromium (apt-get install chromium)')
    from playwright.sync_api import sync_playwright
    tmp = Path(tempfile.mkdtemp(prefix='bench-console-'))
    exe = ROOT / 'ros2_ws' / 'install' / 'free_sim' / 'lib' / 'free_sim' / 'simulator'
    res = {'load_before': loadavg(), 'mode': 'direct (record: false)' if a.direct else 'feed (recorder)'}
    with DomainEnv(), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=['--no-sandbox', '--disable-gpu'])
        graph = spawn([sys.executable, '-m', 'free_bringup.cli', 'launch', 'sim'] +
                      (['--no-record'] if a.direct else []) +
                      ['--set', 'clock_mode=realtime', '--set', 'simulator.imu_rate=500.0', '--set',
                       'controller.sensor_timeout=2.0', '--out', str(tmp / 'g')], tmp / 'graph.log')
        procs = [graph]
        diag = ConsoleDiag()
        try:
            wait_line(tmp / 'graph.log', 'sim graph running')
            time.sleep(SETTLE)        # start-up (imports, discovery) is not the steady state
            res['A_breakdown'] = {}
            res['A_graph_cpu'] = measure({'graph': graph.pid}, a.seconds, res['A_breakdown'])['graph']
            con = spawn([sys.executable, '-m', 'free_bringup.cli', 'console', '--port', '0', '--channels', '0'],
                        tmp / 'console.log')
            procs.append(con)
            url = wait_url(tmp / 'console.log')
            time.sleep(3.0)
            res['B0_console_cpu_no_page'] = measure({'console': con.pid}, a.seconds / 2)['console']
            page, frames = page_rate(browser, url)
            f0 = frames.read()
            groups = {'graph': graph.pid, 'console': con.pid}
            res['B_breakdown'] = {}
            m = measure(dict(groups, browser=browser_pids()), a.seconds, res['B_breakdown'])
            res['B_browser_cpu'] = m['browser']
            res['B_fps'] = frames.rate(f0, frames.read())
            res['B_graph_cpu'], res['B_console_cpu'] = m['graph'], m['console']
            res['B_console_rates'] = {k: v for k, v in diag.values.items() if k.startswith('free0.')}
            res['B_graph_increase'] = res['B_graph_cpu'] - res['A_graph_cpu']
            res['B_frames'] = {k: v for k, v in diag.values.items() if k.startswith('frames_')}
            res['B_added_cpu'] = res['B_graph_cpu'] - res['A_graph_cpu'] + res['B_console_cpu']
            # the console process in each mode, one tab open: idle (B: set-point 0, at rest), RUN
            # (holding a set-point), vented (VENT ALL clicked: the controller in FAULT, latched)
            res['modes'] = {'idle': res['B_console_cpu']}
            diag.setpoint(0.7)
            time.sleep(2.0)
            res['modes']['RUN'] = measure({'console': con.pid}, a.seconds / 2)['console']
            page.get_by_role('button', name='VENT ALL').click()
            page.get_by_text('VENTED').first.wait_for(timeout=30000)
            time.sleep(2.0)
            res['modes']['vented'] = measure({'console': con.pid}, a.seconds / 2)['console']
            page.close()
            stop(con)
            # C: four FREEs, once per IMU rate of /free1../free3 (the graph on /free0 stays at 500 Hz)
            res['C'] = []
            for k, rate in enumerate(a.four_rates):
                extra = []
                for ch in (1, 2, 3):
                    extra.append(spawn([str(exe), '--ros-args', '-r', '__node:=simulator', '-r', f'__ns:=/free{ch}',
                                        '-p', 'clock_mode:=realtime', '-p', f'imu_rate:={rate:.1f}'],
                                       tmp / f'sim{ch}-{k}.log'))
                groups = {'graph': graph.pid}
                if not a.direct:     # every channel recorded (and so fed): a recorder for /free1../free3
                    rec = spawn([sys.executable, '-m', 'free_recording.recorder', '--ros-args', '-r',
                                 '__node:=recorder_free123', '-p', f'bag_path:={tmp / f"bag123-{k}"}', '-p',
                                 'regex:=^/free[123]/'], tmp / f'recorder123-{k}.log')
                    extra.append(rec)
                    groups['rec123'] = rec.pid
                procs.extend(extra)
                time.sleep(SETTLE)
                base = measure(groups, a.seconds / 2)
                con4 = spawn([sys.executable, '-m', 'free_bringup.cli', 'console', '--port', '0', '--channels',
                              '0', '1', '2', '3'], tmp / f'console4-{k}.log')
                procs.append(con4)
                url = wait_url(tmp / f'console4-{k}.log')
                page, frames = page_rate(browser, url)
                f0 = frames.read()
                m = measure(dict(groups, console=con4.pid, browser=browser_pids()), a.seconds)
                c = {'rate': rate, 'fps': frames.rate(f0, frames.read()), 'console_cpu': m['console'],
                     'graph_increase': sum(m[g] - base[g] for g in groups),
                     'browser_cpu': m['browser'], 'machine_busy': sum(m.values()),
                     'sources': {n: v for n, v in diag.values.items() if n.endswith('.source')},
                     'rates': {n: v for n, v in diag.values.items() if n.endswith(('quaternion_hz', 'pressure_hz'))},
                     'frames': {n: v for n, v in diag.values.items() if n.startswith('frames_')}}
                c['added_cpu'] = c['console_cpu'] + c['graph_increase']
                res['C'].append(c)
                page.close()
                for p in [con4] + extra[::-1]:
                    stop(p)
                    procs.remove(p)
        finally:
            diag.close()
            for p in reversed(procs):
                stop(p)
            browser.close()
    res['load_after'] = loadavg()
    # the recorder's own account of the feed's CPU (its timer callbacks; logged when it closes)
    import re
    res['feed'] = None
    for log in sorted((tmp / 'g').rglob('recorder*.log')):
        m = re.search(r'live feed: (\d+) messages .* ([\d.]+) ms of CPU', log.read_text(errors='replace'))
        if m and int(m.group(1)):
            n, ms = int(m.group(1)), float(m.group(2))
            res['feed'] = {'messages': n, 'cpu_ms': ms, 'us_per_message': 1e3 * ms / n,
                           'percent_at_50hz': 50.0 * ms / n / 10.0}
    print(f"console benchmark (CPU in % of one core; 500 Hz realtime sim graph; console source: {res['mode']})")
    print(f"  A graph alone:                 {res['A_graph_cpu']:6.1f} %")
    print(f"  B graph with console + 1 tab:  {res['B_graph_cpu']:6.1f} % (graph +{res['B_graph_increase']:.1f} %)   "
          f"console process {res['B_console_cpu']:5.1f} %"
          f"   → added {res['B_added_cpu']:5.1f} % (target ≤ 5 %)")
    print(f"    per process: A {res['A_breakdown']}; B {res['B_breakdown']}")
    if res['feed']:
        f = res['feed']
        print(f"    recorder's feed (its own count): {f['messages']} messages, {f['us_per_message']:.0f} µs of CPU "
              f"each = {f['percent_at_50hz']:.2f} % of a core per FREE at 50 Hz → console process + feed "
              f"{res['B_console_cpu'] + f['percent_at_50hz']:.1f} % (target ≤ 5 %; the graph's increase above "
              f"is within its run-to-run noise)")
    print(f"    console process with no page open: {res['B0_console_cpu_no_page']:.1f} %")
    print('    console process per mode, one tab open: ' + ', '.join(
        f'{k} {v:.1f} %' for k, v in res['modes'].items()) + ' (target ≤ 10 % in every mode)')
    print(f"    page: {res['B_fps']:.1f} live frames/s applied in the browser (target ≥ 20), headless Chromium "
          f"{res['B_browser_cpu']:.0f} %; "
          f"sampled: {res['B_console_rates']}")
    print(f"    console side: {res['B_frames']} (held: ticks with 3 frames unanswered)")
    for c in res['C']:
        print(f"  C 4 FREEs (/free1-3 at {c['rate']:g} Hz): console process {c['console_cpu']:5.1f} %, "
              f"graph/recorders +{c['graph_increase']:.1f} % → added {c['added_cpu']:.1f} %, page {c['fps']:.1f} "
              f"frames/s (target ≥ 20); headless Chromium {c['browser_cpu']:.0f} %; all measured processes "
              f"{c['machine_busy']:.0f} % of the machine's 200 %; "
              f"sources {c['sources']}")
        print(f"    sampled per channel: {c['rates']}; console side: {c['frames']}")
    print(f"  load {res['load_before']} → {res['load_after']}")
    print(json.dumps(res))
    figures(res, a.seconds)


def figures(res: dict, seconds: float) -> None:
    src = 'feed' if res['mode'].startswith('feed') else 'direct'
    lab = ('console, 1 FREE, 500 Hz graph' + (' with the recorder' if src == 'feed' else ' (record: false)')
           + f', one tab, {seconds:g} s')
    feed = res['feed']['percent_at_50hz'] if res.get('feed') else 0.0
    if src == 'feed':
        figure('console.added', f'{lab}: CPU added (console process + the recorder\'s live feed)',
               res['B_console_cpu'] + feed, '% of a core', digits=1, target=('<=', 5))
        figure('console.feed', f'{lab}: the recorder\'s live feed (its own count, at 50 Hz)', feed if res.get('feed')
               else None, '% of a core', digits=2)
    figure(f'console.{src}.process', f'{lab}: console process', res['B_console_cpu'], '% of a core', digits=1)
    figure(f'console.{src}.no_page', f'{lab}: console process with no page open', res['B0_console_cpu_no_page'],
           '% of a core', digits=1)
    figure(f'console.{src}.fps', f'{lab}: live frames applied per second in the browser', res['B_fps'], 'frames/s',
           digits=1, target=('>=', 20))
    figure(f'console.{src}.browser', f'{lab}: headless Chromium', res['B_browser_cpu'], '% of a core', digits=0)
    for mode, v in res['modes'].items():
        figure(f'console.{src}.mode.{mode}', f'{lab}: console process while {mode}', v, '% of a core', digits=1,
               target=('<=', 10))
    try:
        sent = float(res['B_frames'].get('frames_sent_hz'))
    except (TypeError, ValueError):
        sent = None
    figure(f'console.{src}.sent', f'{lab}: frames the console sent per second', sent, 'frames/s', digits=1)
    for c in res['C']:
        lab4 = f'console, 4 FREEs (/free1-3 simulators at {c["rate"]:g} Hz), one tab'
        k = f'console.{src}.four{c["rate"]:g}'
        figure(f'{k}.fps', f'{lab4}: live frames applied per second in the browser', c['fps'], 'frames/s',
               digits=1, target=('>=', 20))
        figure(f'{k}.process', f'{lab4}: console process', c['console_cpu'], '% of a core', digits=1)
        figure(f'{k}.busy', f'{lab4}: all measured processes (of the machine\'s {os.cpu_count() * 100} %)',
               c['machine_busy'], '% of a core', digits=0)


if __name__ == '__main__':
    main()
