"""Bench console system tests: the page in real headless Chromium (Debian's chromium via
Playwright's ``executable_path``) against a live realtime sim graph over real DDS.

The live test's ROS probe runs in a process of its own (test/ros_probe.py) and checks on
the topics what the page did.  A screenshot of the
running console is saved (``console.png`` in the test's tmp dir; also to
``$FREE_CONSOLE_SCREENSHOT`` when set, which is how docs/console.png was made).
"""
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
from rcl_interfaces.srv import GetParameters
from sensor_msgs.msg import FluidPressure

sys.path.insert(0, os.path.dirname(__file__))
from console_helpers import Probe, Proc, ensure_chromium, wait_until  # noqa: E402

pytestmark = pytest.mark.system
PSI = 6894.757293168
WAIT = 40.0          # generous: a loaded 2-core machine; conditions end waits early


@pytest.fixture(scope='session')
def chromium():
    return ensure_chromium()


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


@pytest.fixture
def browser(chromium):
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium, args=['--no-sandbox', '--disable-gpu'])
        orig = b.new_page

        def new_page(**kw):
            pg = orig(**kw)
            pg.set_default_timeout(WAIT * 1000)            # a loaded shared machine
            pg.set_default_navigation_timeout(3 * WAIT * 1000)
            return pg
        b.new_page = new_page
        yield b
        b.close()


def _start_console(tmp_path, *extra):
    con = Proc(['console', '--port', '0', '--channels', '0', '1', '--runs', str(tmp_path / 'runs'), *extra],
               tmp_path / 'console.log')
    url = con.wait_line('console: serving ', WAIT).split()[-1]
    return con, url


LIVE_TOPICS = {          # the live test's probe (a process of its own: test/ros_probe.py)
    'cmd0': ('/free0/pressure_cmd', 'pressure'),
    'cmd1': ('/free1/pressure_cmd', 'pressure'),
    'meas': ('/free0/pressure', 'pressure'),
    'rot': ('/free0/rotation', 'joints'),            # what the controller measures
    'sim': ('/free0/sim/state', 'joints', 'best_effort'),   # ground truth
}


def _fresh(probe, key, what):
    """The first ``key`` sample that arrives after now (not one taken before)."""
    t0 = time.time()
    got = {}

    def cond():
        e = probe.last(key)
        if e is not None and e[0] > t0:
            got['e'] = e
            return True
        return False
    wait_until(cond, WAIT, what)
    return got['e']


def _sim_deg(probe):
    """The simulated FREE's rotation now (ground truth: sim/state position[1])."""
    return math.degrees(_fresh(probe, 'sim', 'a fresh /free0/sim/state sample')[2][1])


def _rot_deg(probe):
    e = probe.last('rot')
    return math.degrees(e[2][0]) if e else float('nan')


def _readout_deg(page) -> float:
    m = re.search(r'φ=\s*(-?[0-9.]+)°', page.inner_text('body'))
    return float(m.group(1)) if m else float('nan')


def _retry_click(page, fill, button, expect, attempts=3):
    """Fill, click and wait for ``expect`` on the page; a starved page server on a loaded
    machine was seen to drop one click, so the action is repeated (it is idempotent)."""
    for attempt in range(attempts):
        if fill:
            page.get_by_label(fill[0]).fill(fill[1])
        page.get_by_role('button', name=button).click()
        try:
            wait_until(lambda: expect in page.inner_text('body'), WAIT / 2, f'{expect!r} on the page')
            return
        except AssertionError:
            if attempt == attempts - 1:
                raise


def _can_use_sched_fifo() -> bool:
    """Real-time scheduling is permitted here (root or CAP_SYS_NICE), tried in a child process."""
    return subprocess.run([sys.executable, '-c', 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, '
                           'os.sched_param(1))'], capture_output=True).returncode == 0


@pytest.mark.live_console
def test_console_drives_live_sim_graph(ros_domain, tmp_path, browser):
    from ros_probe import RosProbe
    if not _can_use_sched_fifo():
        pytest.skip('the 100 ms vent check needs SCHED_FIFO for the controller, simulator and vent listener '
                    '(root or CAP_SYS_NICE); normally scheduled on a loaded 2-core machine a controller '
                    'was seen to answer the vent after 213 ms')
    (tmp_path / 'runs').mkdir()
    probe = RosProbe(LIVE_TOPICS)
    # Controller and simulator run with their real-time loop priority (loop_priority: SCHED_FIFO for
    # their threads), as a rig's controller does and as a physical plant never pauses: at load 15 on
    # 2 cores a normally scheduled controller was seen off-CPU long enough to publish a non-zero
    # command 213 ms after the click (which no console can shorten), and a normally scheduled
    # realtime simulator stalled 2 s (IMU silent: the controller faulted).  The console's vent
    # listener likewise (vent_priority); its page server and the browser stay normal.
    graph = Proc(['launch', 'sim', '--set', 'clock_mode=realtime', '--set', 'controller.sensor_timeout=5.0',
                  '--set', 'controller.loop_priority=20', '--set', 'simulator.loop_priority=20',
                  '--out', str(tmp_path / 'runs' / 'live')], tmp_path / 'graph.log')
    con = None
    page = None
    try:
        graph.wait_line('sim graph running', 3 * WAIT)
        wait_until(lambda: probe.count('rot') > 50, WAIT, 'the sim graph streaming')
        con, url = _start_console(tmp_path, '--set', 'vent_priority=20')
        page = browser.new_page(viewport={'width': 1400, 'height': 1100})
        page.goto(url)
        page.get_by_role('button', name='VENT ALL').wait_for(timeout=WAIT * 1000)
        page.wait_for_function('() => window.freeLive && window.freeLive.frames > 3')

        rest = _sim_deg(probe)
        _retry_click(page, ('set-point (°)', '40'), 'Send set-point', 'set-point 40')
        # the plot updates: live frames arrive, ECharts draws them, and the rotation series
        # (the chart library's own state) ends at a newer sample each time
        last_x = '() => { const o = getElement(document.querySelector("[data-chart=live]")).chart.getOption(); ' \
                 'const d = o.series[0].data; return d.length ? d[d.length - 1][0] : null; }'
        f0 = page.evaluate('() => [window.freeLive.frames, window.freeLive.rendered]')
        x0 = page.evaluate(last_x)
        wait_until(lambda: page.evaluate(last_x) != x0, WAIT, 'the rotation chart taking new samples')
        wait_until(lambda: all(a > b + 10 for a, b in zip(
            page.evaluate('() => [window.freeLive.frames, window.freeLive.rendered]'), f0)), WAIT,
            'live frames applied and drawn')
        # a set-point typed into the page moves the simulated FREE (checked on the topics)
        wait_until(lambda: abs(_rot_deg(probe) - 40.0) < 3.0, WAIT, 'the FREE at 40° (controller/rotation)')
        assert _sim_deg(probe) - rest > 30.0, 'the simulated FREE (ground truth) did not turn'
        wait_until(lambda: abs(_readout_deg(page) - 40.0) < 3.0, WAIT, 'the readout near 40°')

        # a gain change appears as the controller's parameter
        page.get_by_label('kp').fill('12000')
        page.get_by_role('button', name='Apply gains').click()
        wait_until(lambda: probe.param('/free0/controller', 'kp') == 12000.0, WAIT, 'kp = 12000 on the node')
        # a refused gain shows the node's reason (rclpy's range check); text and NaN are refused
        _retry_click(page, ('kp', '-5'), 'Apply gains', 'controller refused kp=-5')
        body = page.inner_text('body')
        assert 'range' in body.split('controller refused kp=-5')[1][:200].lower(), body
        assert probe.param('/free0/controller', 'kp') == 12000.0
        for bad, why in (('abc', 'is not a number'), ('nan', 'not a finite number')):
            _retry_click(page, ('kp', bad), 'Apply gains', why)
        page.get_by_label('kp').fill('')
        assert con.proc.poll() is None

        # a second tab sees the same state
        page2 = browser.new_page(viewport={'width': 1400, 'height': 1100})
        page2.goto(url)
        page2.get_by_role('button', name='VENT ALL').wait_for(timeout=WAIT * 1000)
        wait_until(lambda: 'set-point 40' in page2.inner_text('body'), WAIT, 'the log in the second tab')

        page.screenshot(path=str(tmp_path / 'console.png'), full_page=True)
        if os.environ.get('FREE_CONSOLE_SCREENSHOT'):
            shutil.copy(tmp_path / 'console.png', os.environ['FREE_CONSOLE_SCREENSHOT'])

        # vent-all: 0 Pa on every pressure_cmd within 100 ms, measured pressure follows, latched
        n_before = probe.count('cmd0')
        assert max(e[2] for e in probe.since('cmd0', n_before - 50)) > 0.5 * PSI   # it was pressurised
        page.evaluate('''() => document.addEventListener('click', e => {
            const b = e.target.closest('button');
            if (b && b.innerText.includes('VENT ALL')) window.__ventClick = Date.now() / 1000; }, true)''')
        page.get_by_role('button', name='VENT ALL').click()
        t_click = page.evaluate('() => window.__ventClick')    # the browser's click event (same host clock)
        wait_until(lambda: 'VENTED' in page2.inner_text('body'), WAIT, 'the second tab showing the latch')
        t_server = float(con.wait_line('console: vent-all at ', WAIT).split()[-1])
        wait_until(lambda: (probe.last('cmd0') or (0,))[0] > t_click + 1.0, WAIT, '1 s of commands after the vent')
        cmds = probe.since('cmd0', n_before)
        # when each command was published (the writer's source timestamp), not its arrival here
        nonzero = [e[3] for e in cmds if e[2] != 0.0]
        last_nonzero = max(nonzero) - t_click if nonzero else float('-inf')
        print(f'vent-all: click→node {(t_server - t_click) * 1e3:.0f} ms; last non-zero pressure_cmd published '
              f'{last_nonzero * 1e3:.0f} ms after the click event; {len(cmds)} commands checked')
        assert last_nonzero <= 0.100, f'non-zero pressure_cmd published {last_nonzero * 1e3:.0f} ms after the click'
        assert any(e[3] > t_click and e[2] == 0.0 for e in probe.since('cmd1', 0)), 'no 0 Pa on /free1'
        wait_until(lambda: probe.last('meas')[2] < 0.05 * PSI, WAIT, 'the measured pressure following (0 Pa)')
        # latched: the page refuses set-points, the controller stays disabled, nothing non-zero
        _retry_click(page, ('set-point (°)', '60'), 'Send set-point', 'vent-all is latched')
        n0 = probe.count('cmd0')
        t0 = time.time()
        wait_until(lambda: probe.count('cmd0') - n0 > 100 and time.time() - t0 > 2.0, WAIT, '2 s of latched commands')
        assert all(e[2] == 0.0 for e in probe.since('cmd0', n0)), 'a non-zero pressure_cmd while latched'
        wait_until(lambda: abs(_sim_deg(probe) - rest) < 5.0, WAIT, 'the vented FREE back at rest')
        assert 'VENTED' in page.inner_text('body')

        # re-arm: the controller runs again (set-point 0 rad), then a set-point works again
        page.get_by_role('button', name='Re-arm').click()
        wait_until(lambda: 're-armed (set-point 0 rad)' in page.inner_text('body'), WAIT, 're-arm')
        # re-arm closes the loop on the controller's own state (a sample after the enable reply)
        assert '/free0: enabled, control active' in page.inner_text('body'), page.inner_text('body')
        # the controller's rotation is the simulated BNO055's (IMU fusion mode: its yaw drifts from the
        # truth, ~0.1°/s in the bag of a slow run), zeroed at the first sample: so the ground truth is
        # checked for following the controller's own measurement over these seconds, not for the
        # absolute 20° (a 150-s run had drifted 10°)
        rot_a = math.degrees(_fresh(probe, 'rot', 'a fresh rotation sample after re-arm')[2][0])
        sim_a = _sim_deg(probe)
        t_a = time.monotonic()
        _retry_click(page, ('set-point (°)', '20'), 'Send set-point', 'set-point 20')
        wait_until(lambda: abs(_rot_deg(probe) - 20.0) < 3.0, WAIT, 'the FREE at 20° after re-arm')
        moved = {}

        def truth_follows():
            # the measurement is the BNO055 stand-in's fused heading, which drifts (< 0.3°/s at
            # rest): the tolerance grows with the time since rot_a, a loaded machine's long waits
            moved['sim'], moved['rot'] = _sim_deg(probe) - sim_a, _rot_deg(probe) - rot_a
            moved['tol'] = 3.0 + 0.3 * (time.monotonic() - t_a)
            return moved['sim'] > 5.0 and abs(moved['sim'] - moved['rot']) < moved['tol']
        try:
            wait_until(truth_follows, WAIT, 'the simulated FREE (ground truth) moving as the controller measured')
        except AssertionError as exc:
            raise AssertionError(f'{exc} (from {rot_a:.1f}° to 20°; last: {moved})') from None
        assert probe.bad() == 0
        assert 'Traceback' not in con.output(), con.output()
        assert 'SCHED_FIFO' not in con.output(), con.output()          # printed only when refused
        ctl_log = (tmp_path / 'runs' / 'live' / 'logs' / 'free0__controller.log').read_text(errors='replace')
        assert 'SCHED_FIFO priority 20' in ctl_log, ctl_log[-2000:]
        sim_log = (tmp_path / 'runs' / 'live' / 'logs' / 'free0__simulator.log').read_text(errors='replace')
        assert 'SCHED_FIFO priority 20' in sim_log, sim_log[-2000:]
    except Exception as exc:  # noqa: BLE001 - AssertionError or Playwright's TimeoutError: add the context
        logs = ''
        for f in sorted((tmp_path / 'runs' / 'live' / 'logs').glob('*.log')):
            logs += f'--- {f.name}\n' + ''.join(f.read_text(errors='replace').splitlines(True)[-8:])
        try:
            body = page.inner_text('body', timeout=10000)[:1500] if page is not None else ''
        except Exception as e2:  # noqa: BLE001 - the page itself may be what failed
            body = f'(page unreadable: {e2})'
        raise AssertionError(f'{type(exc).__name__}: {exc}\n--- page:\n{body}\n{logs}\n--- console:\n'
                             + (con.output()[-1500:] if con else '')) from None
    finally:
        if con is not None:
            con.stop()
        graph.stop()
        probe.close()


def test_runs_tab_lists_metrics_and_opens_curves(ros_domain, tmp_path, browser):
    """A recorded run (bag, metrics.json, plot.png) is listed with its figures; opening it draws its curves."""
    runs = tmp_path / 'runs'
    exp = Proc(['experiment', 'fig6.16', '--out', str(runs / 'fig6_16-test')], tmp_path / 'exp.log')
    exp.proc.wait(240)
    assert exp.proc.returncode == 0, exp.output()
    assert (runs / 'fig6_16-test' / 'metrics.json').exists()
    con, url = _start_console(tmp_path)
    try:
        page = browser.new_page(viewport={'width': 1400, 'height': 1000})
        page.goto(url)
        page.get_by_role('tab', name='Runs').click()
        page.get_by_text('fig6_16-test').wait_for(timeout=WAIT * 1000)
        assert 'step 1' in page.inner_text('body')
        page.get_by_role('button', name='Open').click()
        page.get_by_text('curves from the bag').wait_for(timeout=WAIT * 1000)
        assert page.locator('[_echarts_instance_]').count() >= 3 or page.locator('canvas').count() >= 3
    finally:
        con.stop()


def test_operate_needs_token_beyond_localhost(ros_domain, tmp_path, probe, browser):
    (tmp_path / 'runs').mkdir()
    sp = probe.collect(__import__('std_msgs.msg', fromlist=['Float64']).Float64, '/free0/rotation_setpoint')
    con = Proc(['console', '--bind', '0.0.0.0', '--port', '0', '--channels', '0', '--runs', str(tmp_path / 'runs')],
               tmp_path / 'console.log')
    try:
        port = con.wait_line('console: serving ', WAIT).rsplit(':', 1)[1].strip('/')
        token = con.wait_line('console: operate token: ', WAIT).split()[3]
        url = f'http://127.0.0.1:{port}/'
        page = browser.new_page()
        page.goto(url)
        page.get_by_label('set-point (°)').fill('10')
        page.get_by_role('button', name='Send set-point').click()
        wait_until(lambda: 'set-point refused' in page.inner_text('body'), WAIT, 'refusal without token')
        page.goto(url + '?token=wrong')
        page.get_by_role('button', name='Send set-point').click()
        wait_until(lambda: 'wrong token' in page.inner_text('body'), WAIT, 'refusal with a wrong token')
        time.sleep(0.5)
        assert not sp
        page.goto(url + f'?token={token}')
        page.get_by_role('button', name='Send set-point').click()
        wait_until(lambda: sp, WAIT, 'the set-point with the token')
        assert sp[-1][1].data == pytest.approx(math.radians(30.0))
    finally:
        con.stop()


def test_console_sigkill_leaves_driver_watchdog_unchanged(ros_domain, tmp_path, probe):
    """SIGKILL of the console (vent latched, streaming 0 Pa) changes nothing in the driver's
    safety: it keeps following its commander, and its watchdog still vents when commands stop."""
    import yaml

    from free_common import contract
    root = os.environ.get('FREE_ROOT', os.path.dirname(os.path.dirname(__file__)))
    exe = os.path.join(root, 'ros2_ws', 'install', 'free_drivers', 'lib', 'free_drivers', 'regulator_driver')
    params = tmp_path / 'reg.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'backend': 'simulated', 'autostart': True, 'channels': [0], 'sim_profile': 'ideal',
        'command_timeout': 0.25}}}))
    import subprocess
    reg = subprocess.Popen([exe, '--ros-args', '--params-file', str(params), '-r', '__node:=regulator'],
                           stdout=open(tmp_path / 'reg.log', 'w'), stderr=subprocess.STDOUT, start_new_session=True)
    (tmp_path / 'runs').mkdir()
    con, _url = _start_console(tmp_path)
    try:
        pressure = probe.collect(FluidPressure, '/free0/pressure')
        pub = probe.node.create_publisher(FluidPressure, '/free0/pressure_cmd', contract.BENCH_QOS)
        level = {'p': 3.0 * PSI}
        probe.node.create_timer(0.02, lambda: level['p'] is not None and pub.publish(
            FluidPressure(fluid_pressure=level['p'])))
        wait_until(lambda: pressure and abs(pressure[-1][1].fluid_pressure - 3 * PSI) < 0.05 * PSI, WAIT,
                   'the driver following the commander')
        con.proc.send_signal(signal.SIGKILL)      # the console's own process, by its id
        con.proc.wait(WAIT)
        time.sleep(1.0)
        assert reg.poll() is None, 'driver died with the console'
        assert abs(pressure[-1][1].fluid_pressure - 3 * PSI) < 0.05 * PSI, 'driver changed after the kill'
        level['p'] = None                          # commander stops: the watchdog must vent
        t_stop = time.time()
        wait_until(lambda: pressure[-1][1].fluid_pressure < 50.0, WAIT, 'watchdog venting')
        vented = next(t for t, m in pressure if t > t_stop and m.fluid_pressure < 50.0)
        assert vented - t_stop < 0.25 + 1.5, f'watchdog vented {vented - t_stop:.2f} s after the last command'
        resp = probe.call(GetParameters, '/regulator/get_parameters', GetParameters.Request(names=['command_timeout']))
        assert resp.values[0].double_value == 0.25
    finally:
        con.stop()
        reg.send_signal(signal.SIGINT)
        try:
            reg.wait(15)
        except subprocess.TimeoutExpired:
            reg.kill()
