"""``./free launch sim --console``: the console is started with the graph and stops with it
(real processes: the launcher, its nodes, the page over HTTP)."""
import os
import signal
import sys
import time
import urllib.request

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from console_helpers import Proc, wait_until  # noqa: E402

pytestmark = pytest.mark.system
WAIT = 60.0


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as fh:
                    if int(fh.read().rsplit(')', 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as fh:
            return fh.read().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as fh:
            return fh.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def test_launch_sim_console_serves_page_and_stops_with_graph(ros_domain, tmp_path):
    out = tmp_path / 'runs' / 'live'
    launch = Proc(['launch', 'sim', '--no-record', '--console', '--set', 'console.port=0',
                   '--set', 'console.channels=[0]', '--out', str(out)], tmp_path / 'launch.log')
    try:
        launch.wait_line('sim graph running', WAIT)
        log = out / 'logs' / 'console.log'
        url = {}

        def served():
            for ln in (log.read_text(errors='replace').splitlines() if log.exists() else []):
                if ln.startswith('console: serving '):
                    url['u'] = ln.split()[-1]
                    return True
            return False
        wait_until(served, WAIT, 'the console serving (logs/console.log)')
        assert url['u'].startswith('http://127.0.0.1:'), url      # localhost by default
        body = ''
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url['u'], timeout=10) as resp:
                    assert resp.status == 200
                    body = resp.read().decode(errors='replace')
                break
            except OSError:
                time.sleep(0.5)
        assert 'FREE bench console' in body, body[:500]
        consoles = [p for p in _children(launch.proc.pid) if '__node:=console' in _cmdline(p)]
        assert len(consoles) == 1, [(p, _cmdline(p)) for p in _children(launch.proc.pid)]
        con = consoles[0]
        # SIGINT to the launcher alone (as a terminal's Ctrl-C: the nodes have sessions of their own)
        os.kill(launch.proc.pid, signal.SIGINT)
        assert launch.proc.wait(WAIT) == 0, launch.output()
        wait_until(lambda: not _alive(con), WAIT, 'the console process gone after the launcher stopped')
        with pytest.raises(OSError):
            urllib.request.urlopen(url['u'], timeout=5)
    finally:
        launch.stop()


def test_console_started_first_is_not_taken_for_another_bench(ros_domain, tmp_path):
    """``./free console`` before the graph: its vent publisher on pressure_cmd is the console's,
    not a second bench's, so ``./free launch sim`` starts beside it."""
    con = Proc(['console', '--port', '0', '--channels', '0', '--runs', str(tmp_path / 'runs')],
               tmp_path / 'console.log')
    launch = None
    try:
        con.wait_line('console: serving ', WAIT)
        launch = Proc(['launch', 'sim', '--no-record', '--out', str(tmp_path / 'run')], tmp_path / 'launch.log')
        launch.wait_line('sim graph running', WAIT)
        assert 'another bench' not in launch.output(), launch.output()
    finally:
        if launch is not None:
            launch.stop()
        con.stop()
