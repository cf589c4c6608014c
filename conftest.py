"""Shared pytest fixtures for FREE bench (unit and system tests).

System tests run nodes as separate processes over real DDS.  Each test gets its own
``ROS_DOMAIN_ID`` (allocated with an exclusive lock file so concurrent pytest runs on one
host never share a domain) and localhost-only discovery.
"""
import os
import shutil
import subprocess
import tempfile
import time

import pytest

try:
    from free_common import dds
except ImportError:   # pytest run without the workspace sourced: its node tests fail on their own
    dds = None
else:
    dds.apply()   # probes in the test process and every node a test starts: the bench's DDS profile

_DOMAIN_DIR = os.path.join(tempfile.gettempdir(), 'free-bench-domains')
DOMAIN_COOLDOWN = 30.0   # s


def _allocate_domain():
    os.makedirs(_DOMAIN_DIR, exist_ok=True)
    start = (os.getpid() * 7) % 100
    for k in range(100):
        dom = 1 + (start + k) % 100
        path = os.path.join(_DOMAIN_DIR, str(dom))
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            # in use, recently released (its graph may still be shutting down), or stale?
            try:
                text = open(path).read().strip()
                if text.startswith('released '):
                    if time.time() - float(text.split()[1]) < DOMAIN_COOLDOWN:
                        continue
                    raise ValueError('cooled down')
                pid = int(text or 0)
                os.kill(pid, 0)
                continue
            except (ValueError, IndexError, ProcessLookupError, PermissionError, FileNotFoundError):
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    pass
                continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        return dom, path
    raise RuntimeError('no free ROS_DOMAIN_ID')


def pytest_collection_modifyitems(config, items):
    """A test that joins a ROS 2 domain (DDS: nodes in this process or as processes) is a
    ``system`` test, marked or not: ``-m "not system"`` leaves the pure-Python tests."""
    system = pytest.mark.system
    for item in items:
        names = getattr(item, 'fixturenames', ())
        if ('ros_domain' in names or 'module_ros_domain' in names) and not item.get_closest_marker('system'):
            item.add_marker(system)
    if hasattr(config, 'workerinput') or _xdist_workers(config):   # a worker, or the controller
        _longest_first(items)


def _xdist_workers(config) -> int:
    try:
        return int(config.getoption('numprocesses') or 0)
    except (ValueError, TypeError):   # no xdist, or -n auto/logical before it is resolved
        return 0 if config.getoption('numprocesses', None) in (None, 0, '0') else 1


def _longest_first(items):
    """Parallel run (``-n``, ``--dist loadfile``: a file's tests on one worker): the files
    whose tests start graphs go first, the browser test's file first of all, so that the
    many short pure-Python files fill the workers' ends instead of one long file running
    alone at the end of the run."""
    rank = {}
    for item in items:
        r = 0 if item.get_closest_marker('live_console') else 1 if item.get_closest_marker('system') else 2
        f = item.nodeid.split('::', 1)[0]
        rank[f] = min(rank.get(f, 2), r)
    order = {id(it): k for k, it in enumerate(items)}
    items.sort(key=lambda it: (rank[it.nodeid.split('::', 1)[0]], order[id(it)]))


def pytest_configure(config):
    """A parallel worker (pytest-xdist) gets a ROS domain of its own for the tests that do
    not ask for one (``ros_domain``): pure tests that start a node process never meet
    another worker's.  Allocated like the fixture's (1-100, a lock file naming this worker's
    pid, free again once the worker is gone): domains above 101 put DDS ports in Linux's
    ephemeral range."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    if worker.startswith('gw'):
        dom, _path = _allocate_domain()
        os.environ['ROS_DOMAIN_ID'] = str(dom)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def _domain(monkeypatch):
    dom, path = _allocate_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(dom))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    try:
        yield dom
    finally:
        # not reused for DOMAIN_COOLDOWN s: a test's graph that is still shutting down must
        # not meet the next test's graph (which would refuse it as a second bench)
        try:
            with open(path, 'w') as fh:
                fh.write(f'released {time.time():.3f}')
        except OSError:
            pass


@pytest.fixture
def ros_domain(monkeypatch):
    """An isolated ROS 2 domain for this test: returns the domain id (also in os.environ)."""
    yield from _domain(monkeypatch)


@pytest.fixture(scope='module')
def module_ros_domain():
    """An isolated ROS 2 domain shared by a module's tests, for a graph (or runs) that several
    tests of the module look at: started once, not once per test."""
    mp = pytest.MonkeyPatch()
    try:
        yield from _domain(mp)
    finally:
        mp.undo()


@pytest.fixture
def rclpy_context(ros_domain):
    """An initialised rclpy context on the test's own domain (for in-process node tests)."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


@pytest.fixture
def tmpfs(tmp_path):
    """``mount(size_kb, ro=False) -> Path``: a private tmpfs (a tiny or read-only file system for
    disk-full / unwritable cases), unmounted afterwards.  Skips, saying why, without root and
    mount(8) — then those cases are not covered (the closing notes list it)."""
    made = []

    def _mount(size_kb: int, ro: bool = False):
        if os.geteuid() != 0 or shutil.which('mount') is None:
            pytest.skip('needs root and mount(8) to create a tiny / read-only file system')
        d = tmp_path / f'fs{len(made)}'
        d.mkdir()
        opts = f'size={int(size_kb)}k' + (',ro' if ro else '')
        r = subprocess.run(['mount', '-t', 'tmpfs', '-o', opts, 'tmpfs', str(d)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f'cannot mount a tmpfs here: {r.stderr.strip()}')
        made.append(d)
        return d
    yield _mount
    for d in reversed(made):
        subprocess.run(['umount', '-l', str(d)], capture_output=True)


def _fill(d, check: bool = False):
    """Fill the file system of ``d`` to the last byte; returns the filler file.  ``check``:
    assert that not even 4 kB more fit."""
    filler = d / 'filler'
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for block in (1 << 20, 65536, 4096, 1):
            try:
                while True:
                    os.write(fd, b'\0' * block)
            except OSError:
                pass
    finally:
        os.close(fd)
    if check:
        with pytest.raises(OSError):
            (d / 'probe').write_bytes(b'\0' * 4096)
        (d / 'probe').unlink(missing_ok=True)
    return filler


@pytest.fixture
def fill_disk():
    """``fill(d, check=False) -> filler``: fill the (tmpfs) file system of ``d`` to the last byte."""
    return _fill
